"""`snake optimize --over`: the best Eq. 9 gait in a box - a global search that respects the joint limit,
never reports an infeasible or failed point as a value, and beats the preset it starts from."""

from __future__ import annotations

import json
import math

import pytest

from analytic import RobotParams, preset_gait
from snake_mj.cli.main import main
from snake_mj.studies.gait_optimize import JOINT_LIMIT, GaitObjective, joint_excess, parse_bounds, parse_over


def test_optimum_beats_the_preset_and_respects_the_joint_limit(capsys):
    """Over beta1, beta2 of the shifted circle at omega = 2 (no slip: Delta d grows with the amplitudes), a small
    search finds more Delta d than the preset's, inside the box and the joint limit, with a converged orbit,
    and reports the other engine, the best preset and the no-slip optimum."""
    assert main(["optimize", "--over", "beta1,beta2", "--budget", "40", "--jobs", "1", "--omega-min", "2",
                 "--omega-max", "3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    preset = GaitObjective("analytic", RobotParams(), preset_gait("shifted-circle", 2.0), ())((0, []))
    assert out["converged"] and out["value"] > preset["delta_d_over_l"] and out["value"] == out["delta_d_over_l"]
    assert "delta_d" not in out  # one name for Delta d / l in every command (issue 20)
    assert 0 <= out["beta1"] <= 0.3 * math.pi and 0 <= out["beta2"] <= 0.3 * math.pi
    assert abs(out["alpha1"]) + out["beta1"] <= JOINT_LIMIT + 1e-12
    assert out["omega"] == 2.0 and set(out) >= {"other_engine", "best_preset", "no_slip_optimum", "floquet"}
    assert out["evaluations"] >= 40


def test_infeasible_gaits_get_the_penalty_not_a_value():
    """A gait beyond |alpha_j| + beta_j <= 0.6 pi is never simulated: it costs the penalty, flagged infeasible."""
    obj = GaitObjective("analytic", RobotParams(), preset_gait("shifted-circle", 2.0), ("alpha1", "beta1"))
    g = obj.gait([-0.5 * math.pi, 0.3 * math.pi])
    assert joint_excess(g) == pytest.approx(0.2 * math.pi)
    res = obj((0, [-0.5 * math.pi, 0.3 * math.pi]))
    assert res["infeasible"] and res["cost"] > 100


@pytest.mark.parametrize("over, bounds, word", [
    ("alpha1,speed", None, "--over"), ("alpha1", "alpha1=1:0", "--bounds"), ("alpha1", "beta1=0:1", "--bounds"),
    ("omega,beta1", "omega=-1:2", "--bounds")])
def test_bad_search_options_are_refused(over, bounds, word):
    """Unknown parameters, empty or foreign bounds and a non-positive omega are ValueErrors naming the option."""
    with pytest.raises(ValueError, match=word):
        parse_bounds(bounds, parse_over(over))


def test_an_optimum_on_the_box_edge_and_an_unbounded_no_slip_value_are_flagged():
    """Issue 20, item 4: an optimum whose omega sits on the box's lower bound (the report's 1.019 on a box from 1)
    or whose amplitudes fill the joint limit is named as the box's edge, an interior one is not; a shape that
    passes a singular configuration (the circle gait crosses det W_b = 0) has singular margin ~0, the shifted
    circle does not, so a no-slip 'optimum' there is flagged as unbounded rather than quoted."""
    from analytic.gaits import Gait
    from snake_mj.studies.gait_optimize import DEFAULT_BOUNDS, SINGULAR_SHARE, box_edges, singular_margin

    over = ("alpha1", "alpha2", "beta1", "beta2", "omega")
    edge = Gait(alpha1=0.1, alpha2=0.1, beta1=0.5, beta2=0.2, omega=1.019)  # 0.2 % of the omega range from 1
    assert box_edges(edge, over, DEFAULT_BOUNDS) == ["omega = 1.019 at its lower bound 1"]
    limit = Gait(alpha1=-1.0, alpha2=0.1, beta1=JOINT_LIMIT - 1.0, beta2=0.2, omega=5.0)
    assert box_edges(limit, over, DEFAULT_BOUNDS) == [f"|alpha1| + beta1 = {JOINT_LIMIT:.4g} at the joint limit "
                                                      f"{JOINT_LIMIT:.4g}"]
    assert box_edges(Gait(alpha1=0.1, alpha2=0.1, beta1=0.5, beta2=0.2, omega=5.0), over, DEFAULT_BOUNDS) == []
    assert box_edges(edge, ("beta1", "beta2"), DEFAULT_BOUNDS) == []  # omega not searched: not the search's edge
    assert singular_margin(RobotParams(), preset_gait("circle", 2.0)) < 1e-12
    assert singular_margin(RobotParams(), preset_gait("shifted-circle", 2.0)) > 10 * SINGULAR_SHARE
