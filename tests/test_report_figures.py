"""Captions say what the figures draw (issue 20, item 5: 'a "dotted" line that is dashed'): every caption, legend
or title of the report and the paper reproduction that names a line style ("solid", "dashed", "dotted",
"dash-dot") is checked here against the line the figure function draws. Each figure is built from a small
synthetic input with its module's ``save`` replaced by one that keeps the Figure (no PNG written, no engine run),
and the named lines' styles are read back (Line2D.get_linestyle(): '-', '--', ':', '-.'; a contour's linestyles).
A test fails when either side changes alone."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

SOLID, DASHED, DOTTED, DASH_DOT = "-", "--", ":", "-."


@pytest.fixture
def keep(monkeypatch):
    """keep(module, name="save") -> list that receives every Figure the module would have saved."""
    figs: list = []

    def patch(module, name: str = "save") -> list:
        def capture(fig, path):
            if fig.get_layout_engine() is None:  # what plotting.save does: its layout, then the text and lines
                fig.tight_layout()
            fig.canvas.draw()
            figs.append(fig)
            return Path(path)

        monkeypatch.setattr(module, name, capture)
        return figs

    yield patch
    for f in figs:
        plt.close(f)


def _lines(ax, label: str | None = None) -> list:
    return [ln for ln in ax.get_lines() if label is None or label in str(ln.get_label())]


def _vertical(ax, x: float) -> list:
    return [ln for ln in ax.get_lines() if len(ln.get_xdata()) == 2 and np.allclose(ln.get_xdata(), x)
            and not np.allclose(*ln.get_ydata())]


def _horizontal(ax, y: float) -> list:
    return [ln for ln in ax.get_lines() if len(ln.get_ydata()) == 2 and np.allclose(ln.get_ydata(), y)
            and not np.allclose(*ln.get_xdata())]


def _styles(lines) -> set[str]:
    return {ln.get_linestyle() for ln in lines}


def test_map_boundaries_are_the_styles_the_captions_name(keep, tmp_path):
    """The map's suptitle and the report's map captions: dashed (white) slip onset, dotted (white) all wheels slip,
    a solid black reversal d_p = 0."""
    import snake_mj.report.maps as maps
    from snake_mj.report.studies_section import _map_caption

    figs = keep(maps)
    rows = []
    for w in (2.0, 3.0, 4.0, 5.0):
        for mu in (0.1, 0.2, 0.3):
            n_slip = min(3, max(0, int(w - 10 * mu)))  # 0 .. 3 wheels slip across the grid
            rows.append({"omega": w, "mu": mu, "converged": "True", "error": "", "delta_d_over_l": 0.5,
                         "mean_speed": 0.1, "d_p_over_l": 3.5 - w, "floquet": "[0.5]",
                         **{f"slip_percent_{i}": 50.0 if i < n_slip else 0.0 for i in range(3)}})
    paths = maps.map_figures(rows, "omega", "mu", tmp_path)
    assert len(figs) == 2
    for fig, path in zip(figs, paths):
        assert "dashed: slip onset, dotted: all wheels slip" in fig._suptitle.get_text()
        cap = _map_caption(path, "omega", "mu")
        assert "dashed white: slip onset" in cap and "dotted white: every wheel slips" in cap
        contours = {c.get_label(): c for ax in fig.axes for c in ax.collections if hasattr(c, "linestyles")}
        want = {"slip onset": (DASHED, "w"), "all wheels slip": (DOTTED, "w"), "reversal d_p = 0": (SOLID, "k")}
        assert set(contours) == set(want), contours.keys()
        for label, (ls, colour) in want.items():
            c = contours[label]
            assert c.linestyles == ls, (label, c.linestyles)
            assert matplotlib.colors.same_color(c.get_edgecolor()[0], colour), label


def test_circle_bifurcation_figure_draws_the_onset_dashed_and_unresolved_wheels_as_gaps(keep, tmp_path):
    """The circle gait's caption: dashed slip onset and dotted |mu| = 1; MuJoCo's circles are its own slip %, none
    (NaN) for a wheel it cannot resolve, never 0; the legends off the data."""
    import snake_mj.report.circle_section as cs
    from snake_mj.report.document import Document

    figs = keep(cs)

    def pt(w, dd, slip, floquet):
        return {"omega": w, "delta_d_over_l": dd, "delta_theta": 0.0, "slip_percent": slip, "converged": True,
                "error": "", "floquet": floquet, "periods": 3, "slip_percent_common": [max(0.0, s - 1) for s in slip]}

    hybrid = [pt(3.0, 5.2, [0.0] * 3, [0.0] * 3), pt(6.0, 4.0, [30.0, 90.0, 5.0], [0.7, 0, 0]),
              pt(8.0, 2.5, [100.0, 100.0, 20.0], [0.3, 0, 0])]
    mj = [dict(hybrid[1], delta_d_over_l=3.9), dict(hybrid[0], slip_percent=[None, 0.0, 0.0])]
    study = {"hybrid": hybrid, "mujoco": mj, "searches": [], "others": [],
             "onset": {"omega": 5.5, "from_omega": 3.0, "friction_usage": [0.3, 0.29, 0.29], "wheels": [0],
                       "check": {}},
             "continuation": None, "mujoco_match": [], "failed": [], "wall_s": 1.0,
             "computed": 0}
    fig_path = cs.bifurcation_figure(study, tmp_path / "circle.png")
    (fig,) = figs
    assert "(slip onset 5.5000 rad/s dashed)" in fig._suptitle.get_text()
    for ax in fig.axes:
        assert _styles(_vertical(ax, 5.5)) == {DASHED}
    (w0,) = _lines(fig.axes[1], "MuJoCo wheel 0")
    y = list(w0.get_ydata())
    assert y[0] == 30.0 and np.isnan(y[1])
    assert _styles(_lines(fig.axes[2], "|mu| = 1")) == {DOTTED}
    _legends_off_the_data(fig)  # issue 29: the slip panel's legend covered its curves
    doc = Document("t")
    cs.circle_section(doc, study, fig_path)
    cap = next(b[2] for b in doc.blocks if b[0] == "img")
    assert "dashed: slip onset" in cap and "dotted: |mu| = 1 (right)" in cap


def _torque_trajectory(engine: str, t_singular: float):
    from analytic.torque_hybrid import TorqueTrajectory

    t = np.linspace(0.0, 0.5, 6)
    q = np.zeros((6, 5))
    q[:, 3], q[:, 4] = np.linspace(0.8, 0.0, 6), np.linspace(-0.8, 0.0, 6)
    lam = np.full((6, 3), 0.01)
    slipping = np.zeros((6, 3), bool)
    return TorqueTrajectory(t, q, q.copy(), lam, np.full((6, 3), 1.0), slipping, np.zeros((6, 3)), np.zeros((6, 2)),
                            np.full(3, 0.2), t_singular, None, engine)


def test_torque_figure_hybrid_solid_mujoco_dashed_bounds_and_crossings_as_captioned(keep, tmp_path):
    """The torque caption and panel titles: the hybrid model solid, MuJoCo dashed, +-mu_i N_i dotted, the crossing
    phi1 = phi2 dotted for the hybrid model and dash-dot for MuJoCo; the legends off the data."""
    import snake_mj.report.plotting as plotting
    from snake_mj.report.document import Document
    from snake_mj.report.torque_section import torque_figure, torque_section

    figs = keep(plotting)
    torque_figure({"analytic": _torque_trajectory("analytic", 0.3), "mujoco": _torque_trajectory("mujoco", 0.35)},
                  tmp_path)
    (fig,) = figs
    axs = fig.axes
    for ax in axs:
        assert _lines(ax, "(hybrid)") or _lines(ax, "hybrid")
        hyb = [ln for ln in ax.get_lines() if "hybrid" in str(ln.get_label())]
        mj = [ln for ln in ax.get_lines() if "MuJoCo" in str(ln.get_label())]
        assert hyb and mj
        assert _styles(hyb) == {SOLID} and _styles(mj) == {DASHED}, ax.get_title()
        assert _styles(_vertical(ax, 0.3)) == {DOTTED} and _styles(_vertical(ax, 0.35)) == {DASH_DOT}
    assert "(dotted: +-mu_i N_i)" in axs[3].get_title()
    bound = 0.2 * 1.0
    assert _styles(_horizontal(axs[3], bound)) == {DOTTED} and _styles(_horizontal(axs[3], -bound)) == {DOTTED}
    _legends_off_the_data(fig)
    engine = {"t_singular": 0.3, "bounded": True, "max_qdot": 1.0, "max_abs_lambda": 0.01,
              "slip_percent": [0.0] * 3}
    doc = Document("t")
    torque_section(doc, {"mu_no_slip": 10.0, "runs": {"paper mu": {
        "t_singular": {"analytic": 0.3, "mujoco": 0.35}, "mu": [0.2] * 3, "agreement": 0.5 / 3, "t_end": 0.8,
        "figure": "x.png", "engines": {"analytic": engine, "mujoco": dict(engine, t_singular=0.35)}}}})
    cap = next(b[2] for b in doc.blocks if b[0] == "img")
    assert "(hybrid model solid, MuJoCo dashed)" in cap and "(dotted: hybrid model, dash-dot: MuJoCo)" in cap


def test_ladder_normal_forces_mujoco_solid_hybrid_dashed(keep, tmp_path):
    """The normal-force caption: MuJoCo solid, the hybrid model with coupled normal forces dashed."""
    import snake_mj.report.ladder_section as ls

    figs = keep(ls)
    tr = {"t_over_T": [0.0, 0.5, 1.0], "ratio": [[1.0, 0.9, 1.1]] * 3}
    recs = [{"omega": 4.0, "rung": r, "mujoco": tr, "hybrid_coupled": tr} for r in ("b0.4", "b0.8")]
    ls.normal_force_figure({"normal_forces": recs}, tmp_path / "nf.png")
    (fig,) = figs
    lines = [ln for ax in fig.axes for ln in ax.get_lines()]
    mj = [ln for ln in lines if ln.get_linestyle() == SOLID]
    hyb = [ln for ln in lines if ln.get_linestyle() == DASHED]
    assert len(mj) == len(hyb) == len(lines) // 2 == 6
    assert all("MuJoCo" in ln.get_label() for ln in fig.axes[0].get_lines() if ln.get_linestyle() == SOLID)
    assert all("hybrid, coupled" in ln.get_label() for ln in fig.axes[0].get_lines() if ln.get_linestyle() == DASHED)


def _legends_off_the_data(fig) -> None:
    """Every legend of ``fig`` lies outside every axes' plotting area (no overlap of their window extents)."""
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    boxes = [ax.get_window_extent(r) for ax in fig.axes]
    legends = [lg for lg in (ax.get_legend() for ax in fig.axes) if lg is not None] + list(fig.legends)
    assert legends
    for lg in legends:
        lb = lg.get_window_extent(r)
        assert not any(lb.overlaps(b) for b in boxes), "a legend covers an axes"


def test_headline_figure_has_every_sweep_of_the_headline_few_curves_a_panel_legends_outside(keep, tmp_path):
    """The headline figure draws every sweep the headline table counts (the paper's gaits, the circle study and the
    longer chains; issue 29: the circle gait that set the headline's worst value was missing), each curve the
    sweep's MuJoCo - hybrid Delta d in %, at most five curves a panel, legends outside the axes, the +-1 % lines
    dotted as the caption says."""
    import snake_mj.report.headline_section as hs
    from snake_mj.report.document import Document

    figs = keep(hs)
    pts = [{"omega": w, "difference": {"delta_d_rel": 0.002 * w}} for w in (2.0, 4.0)]
    bpts = [{"beta": b, "difference": {"delta_d_rel": -0.001}} for b in (0.1, 0.3)]
    cmps = {"shifted-circle": {"param": "omega", "points": pts, "summary": {"points": 2, "failed": 0}},
            "ellipse": {"param": "omega", "points": pts, "summary": {"points": 2, "failed": 0}},
            "amplitude-ellipse": {"param": "beta", "points": bpts, "summary": {"points": 2, "failed": 0}}}
    chains = {n: {"points": pts, "summary": {"points": 2, "failed": 0}} for n in (2, 4, 5)}
    circle = {"mujoco_match": [{"omega": 4.0, "delta_d_rel": -0.0166, "slip_diff": [0.0]},
                               {"omega": 6.0, "delta_d_rel": 0.01, "slip_diff": [0.0]}]}
    sweeps = hs.headline_sweeps(cmps, chains, circle)
    assert {s[0] for s in sweeps} == {r.sweep for r in hs.headline_rows(cmps, chains, circle)}
    hs.headline_figure(sweeps, tmp_path / "d.png")
    (fig,) = figs
    drawn = {}
    for ax in fig.axes:
        assert "[%]" in ax.get_ylabel()
        assert _styles(_horizontal(ax, 1.0)) == {DOTTED} and _styles(_horizontal(ax, -1.0)) == {DOTTED}
        curves = [ln for ln in ax.get_lines() if not str(ln.get_label()).startswith("_")]
        assert len(curves) <= 5
        drawn.update({ln.get_label(): ln for ln in curves})
    assert set(drawn) == {s[0] for s in sweeps}
    assert np.allclose(drawn["circle gait (the circle study)"].get_ydata(), [-1.66, 1.0])
    _legends_off_the_data(fig)
    doc = Document("t")
    hs.headline_section(doc, [], tmp_path / "d.png")
    cap = next(b[2] for b in doc.blocks if b[0] == "img")
    assert "inside the dotted lines the engines agree to 1 %" in cap


def test_ladder_figure_small_multiples_of_distinguishable_curves(keep, tmp_path):
    """Issue 29: the ladder figure drew nine near-identical colour curves a panel. Now a row per group of rungs,
    at most five curves a panel, every curve of a panel a different colour and marker, every rung drawn, legends
    outside the axes."""
    import snake_mj.report.ladder_section as ls

    figs = keep(ls)
    names = ["ideal", "a", "b0.05", "b0.1", "b0.2", "b0.4", "c", "d", "e"]

    def entry(k):
        return {"points": [{"omega": w, "converged": True, "error": "", "delta_d_over_l": 0.5 + 0.01 * k,
                            "d_p_over_l": 0.1 * k, "slip_percent": [10.0, 1.0, 1.0],
                            "slip_percent_common": [9.0, 0.5, 0.5]} for w in (2.0, 6.0)]}

    ladder = {"gaits": {"shifted-circle": {"hybrid": {"paper": entry(-1)},
                                           "rungs": {n: entry(k) for k, n in enumerate(names)}}}}
    ls.ladder_figure(ladder, "shifted-circle", tmp_path / "l.png")
    (fig,) = figs
    seen = set()
    for ax in fig.axes:
        curves = [ln for ln in ax.get_lines() if not str(ln.get_label()).startswith("_")]
        assert 2 <= len(curves) <= 5
        looks = {(ln.get_color(), ln.get_marker(), ln.get_linestyle()) for ln in curves}
        assert len(looks) == len(curves)
        seen |= {str(ln.get_label()).removeprefix("MuJoCo ") for ln in curves}
    assert set(names) <= seen
    _legends_off_the_data(fig)


def test_smooth_convergence_one_percent_line_dashed_on_a_percent_axis(keep, tmp_path):
    """The smooth figure's caption: the 1 % line dashed; the relative error is in % (the report's convention), so
    the line sits at 1 and a point's height is 100 |rel_error|."""
    import snake_mj.report.smooth_section as ss

    figs = keep(ss)
    pts = [{"slip_velocity": v, "delta_d_over_l": 1.0, "rel_error": 20 * v, "slip_error": 1e3 * v, "converged": True}
           for v in (1e-3, 1e-4)]
    ss.convergence_figure({"law": "coulomb", "full": False, "notes": [], "wall_s": 1.0, "cases": [
        {"gait": "g", "omega": 2.0, "hybrid_delta_d_over_l": 1.0, "points": pts, "rate": 1.0, "slip_rate": 1.0,
         "vs_at_1pct": None, "vs_at_1pct_extrapolated": False}]}, tmp_path / "s.png")
    (fig,) = figs
    a0 = fig.axes[0]
    one = _lines(a0, "1 %")
    assert len(one) == 1 and _styles(one) == {DASHED} and np.allclose(one[0].get_ydata(), 1.0)
    (curve,) = [ln for ln in a0.get_lines() if ln is not one[0]]
    assert np.allclose(curve.get_ydata(), [2.0, 0.2]) and "[%]" in a0.get_ylabel()
    src = Path(__file__).resolve().parents[1] / "snake_mj" / "report" / "build.py"
    assert "the 1 % line dashed" in src.read_text()  # the caption build.py writes under the figure


def test_arbiter_first_order_guide_dotted(keep, tmp_path):
    """The three-method figure's caption: dotted, the first-order guide; its error axis in %."""
    import snake_mj.report.arbiter_section as arb

    figs = keep(arb)
    lv = [{"steps_per_period": n, "delta_d_over_l": 1.0 + 1.0 / n} for n in (512, 1024, 2048)]
    arb.convergence_figure({"cases": [{"case": "c", "hybrid": {"compiled": {"delta_d_over_l": 1.0}},
                                       "timestep": {"levels": lv}}]}, tmp_path / "a.png")
    (fig,) = figs
    (ax,) = fig.axes
    assert _styles(_lines(ax, "slope -1")) == {DOTTED}
    (case,) = _lines(ax, "c")
    assert np.allclose(case.get_ydata(), [100 / 512, 100 / 1024, 100 / 2048]) and "[%]" in ax.get_ylabel()


def test_geometry_engines_figure_stokes_dashed_no_slip_solid(keep, tmp_path):
    """The geometric view's caption: blue, the exact no-slip motion (solid); green dashed, the Stokes estimate."""
    import snake_mj.report.geometry_section as geo_sec

    figs = keep(geo_sec, "save_figure")
    st = SimpleNamespace(crosses_singular=False, delta_x_over_l=0.3, delta_y_over_l=0.4)
    rows = [{"gait": "shifted-circle", "crosses_singular": False, "stokes": st,
             "no_slip": SimpleNamespace(delta_d_over_l=0.51)}]
    side = [{"omega": w, "converged": True, "error": "", "delta_d_over_l": 0.5} for w in (2.0, 3.0)]
    geo_sec.engines_figure(rows, {"shifted-circle": {"analytic": side, "mujoco": side}}, tmp_path / "g.png")
    (fig,) = figs
    (ax,) = fig.axes
    (stokes,) = _lines(ax, "Stokes")
    (exact,) = _lines(ax, "no slip")
    assert stokes.get_linestyle() == DASHED and np.allclose(stokes.get_ydata(), 0.5)
    assert matplotlib.colors.same_color(stokes.get_color(), "tab:green")
    assert exact.get_linestyle() == SOLID and matplotlib.colors.same_color(exact.get_color(), "tab:blue")


def test_paper_fig9_marks_its_frequencies_with_dotted_verticals(keep, tmp_path):
    """Fig. 9's caption (build.PAPER_FIGURES): dotted verticals at the largest Delta d, the largest kappa and the
    reversal; red: failed points."""
    import snake_mj.paper.reproduce as rep
    from snake_mj.report.build import PAPER_FIGURES

    figs = keep(rep)
    rows = [{"omega": w, "slip_percent": [10.0, 0.0, 0.0], "delta_d_over_l": 1.0, "mean_speed": 0.1, "kappa": 0.01,
             "d_p_over_l": 5.0 - w, "gamma": 0.1, "converged": w != 4.0, "error": ""} for w in (2.0, 3.0, 4.0, 5.0)]
    rep.fig9(tmp_path, rows, {"max_delta_d": 3.1, "max_kappa": 3.3, "reversal": 3.5})
    (fig,) = figs
    axs = fig.axes
    for ax, w in ((axs[1], 3.1), (axs[3], 3.3), (axs[4], 3.5)):
        assert _styles(_vertical(ax, w)) == {DOTTED}
    assert all(_vertical(ax, 4.0) and all(matplotlib.colors.same_color(ln.get_color(), "red")
                                          for ln in _vertical(ax, 4.0)) for ax in axs)
    cap = dict(PAPER_FIGURES)["fig09_shifted_circle_sweep.png"]
    assert "dotted verticals: the largest Delta d, the largest kappa and the reversal d_p = 0" in cap
    assert "red: failed or not converged points" in cap



def test_the_ladders_side_wheel_slip_is_a_gap_wherever_a_wheel_is_unresolved():
    """The ladder's side-wheel slip panel: NaN (a gap) where either side wheel is unresolved, whatever its place
    (max([5.0, nan]) is 5.0 but max([nan, 5.0]) is nan), else the larger one."""
    import math

    from snake_mj.report.ladder_section import _max_or_gap

    assert math.isnan(_max_or_gap([None, 5.0])) and math.isnan(_max_or_gap([5.0, None]))
    assert _max_or_gap([2.0, 5.0]) == 5.0
