"""Continuation along sweeps and maps (issue 21): each fixed point started from its neighbours' must be the
orbit the cold start from the paper's initial condition reaches (same Delta d, Delta theta, slip % and section
mode to Newton's accuracy), whatever the order of the points; the audit catches a run that kept another branch;
the points run on threads where the engine's kernels release the GIL, on processes otherwise."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from analytic import RobotParams, preset_gait
from snake_mj.studies import executor
from snake_mj.studies.engines import PeriodicPoint, predict, releases_gil
from snake_mj.studies.executor import PointPool, continued_calls, runs_of, use_threads
from snake_mj.studies.sweep import frange, run_sweep


def _results(fn, points, jobs=1) -> dict:
    with PointPool(fn, jobs, quiet=True) as pool:
        return {p: (res, err) for p, res, err in pool.results(points)}


def _compare(gait: str, omegas: list[float]) -> list:
    """(omega, what differs) for every point where the continued sweep and the cold starts disagree."""
    robot = RobotParams()
    cold = _results(PeriodicPoint("analytic", robot, preset_gait(gait, omegas[0]), continuation=False), omegas)
    warm = _results(PeriodicPoint("analytic", robot, preset_gait(gait, omegas[0])), omegas)
    bad, continued = [], 0
    for w in omegas:
        (a, ea), (b, eb) = cold[w], warm[w]
        if a is None or b is None:
            bad.append((w, ea, eb))
            continue
        continued += b.get("branch") == "continued"
        if not (a["converged"] and b["converged"]):
            bad.append((w, "not converged", a["converged"], b["converged"]))
        elif a["section_mode"] != b["section_mode"]:
            bad.append((w, "section mode", a["section_mode"], b["section_mode"]))
        elif (abs(a["delta_d_over_l"] - b["delta_d_over_l"]) > 1e-9 or abs(a["delta_theta"] - b["delta_theta"]) > 1e-9
              or max(abs(x - y) for x, y in zip(a["slip_percent"], b["slip_percent"])) > 1e-7):
            bad.append((w, a["delta_d_over_l"] - b["delta_d_over_l"], a["delta_theta"] - b["delta_theta"]))
    assert continued >= len(omegas) // 2, "most points should have been continued, not started cold"
    return bad


def test_continued_sweep_reaches_the_cold_starts_orbits_on_the_shifted_circle():
    """Hybrid model, shifted circle over 2..10 rad/s (no slip, then one slipping wheel: both kinds of section
    state): every continued point equals the cold start's orbit - Delta d / l and Delta theta to 1e-9, slip % to
    1e-7 points, the same section mode."""
    assert _compare("shifted-circle", frange(2.0, 10.0, 0.25)) == []


@pytest.mark.slow
@pytest.mark.parametrize("gait,lo,hi", [("shifted-circle", 9.3, 10.0), ("ellipse", 3.0, 5.2)])
def test_continued_dense_sweeps_reach_the_cold_starts_orbits(gait, lo, hi):
    """The dense sweeps where the paper's ode45 left gaps (several stick-slip events at once; tests/
    test_dense_sweeps.py): continuation changes no point's orbit, to the tolerances above."""
    assert _compare(gait, frange(lo, hi, 0.01)) == []


def test_the_predictor_extrapolates_a_quadratic_branch_exactly():
    """Newton's start from three fixed points of one section mode is the quadratic through them (exact for a
    quadratic branch xi(omega)); two give the secant, one the point itself, a mode change the last point."""
    f = lambda w: np.array([1.0 + w * w, -w, 0.5 * w])  # noqa: E731
    hist = tuple((w, f(w), (0, 1, 0)) for w in (1.0, 1.5, 2.25))
    xi, mode, _ = predict(hist, 3.0)
    assert mode == (0, 1, 0) and np.allclose(xi, f(3.0), atol=1e-12)
    xi, _, _ = predict(hist[-2:], 3.0)
    assert np.allclose(xi, f(2.25) + (0.75 / 0.75) * (f(2.25) - f(1.5)))
    assert predict(((2.0, f(2.0), (0, 0, 0)), (2.5, f(2.5), (1, 0, 0))), 3.0)[1] == (1, 0, 0)
    assert np.allclose(predict(((2.0, f(2.0), (0, 0, 0)), (2.5, f(2.5), (1, 0, 0))), 3.0)[0], f(2.5))
    assert predict((), 3.0) is None
    # a map's points: (x, y) pairs along y extrapolate in y; pairs that change both coordinates do not
    hist2 = (((0.1, 1.0), f(1.0), (0,)), ((0.1, 2.0), f(2.0), (0,)))
    assert np.allclose(predict(hist2, (0.1, 3.0))[0], 2 * f(2.0) - f(1.0))
    assert np.allclose(predict(hist2, (0.2, 3.0))[0], f(2.0))


class _TwoBranches:
    """A point function with two orbits: the cold start reaches branch "A" below 0.5 and from 0.8 on and "B"
    between; a continued point keeps its start's branch (as Newton does near a coexisting orbit)."""

    continues = True

    def continue_from(self, p, start):
        branch = start if start is not None else ("B" if 0.5 <= p < 0.8 else "A")
        return {"delta_d_over_l": (1.0 if branch == "A" else -1.0) * p, "delta_theta": 0.0,
                "slip_percent": [0.0]}, branch


def test_the_audit_recomputes_a_run_that_kept_another_branch():
    """A run whose continuation kept branch A while the cold start reaches B at its end is solved cold again
    at every point, so the values equal the cold ones whatever the runs; runs that end on the cold start's
    branch are kept."""
    fn = _TwoBranches()
    ps = [k / 10 for k in range(10)]
    done = continued_calls(fn, tuple(ps[:7]))  # 0.0 .. 0.6: starts on A, the cold start gives B at 0.6
    vals = [o[1]["delta_d_over_l"] for o, _ in done]
    assert vals == [fn.continue_from(p, None)[0]["delta_d_over_l"] for p in ps[:7]]
    assert all(o[1].get("continuation_audit") for o, _ in done[1:])
    kept = continued_calls(fn, tuple(ps[:4]))  # ends on A, as the cold start does: kept as continued
    assert not any(o[1].get("continuation_audit") for o, _ in kept)


def test_runs_of_neighbours_cover_every_point_once_in_order():
    """Runs are sorted neighbours (a map's pairs along y for each x), every point exactly once."""
    pts = [0.3, 0.1, 0.2, 0.5, 0.4]
    assert runs_of(pts, 2) == [(0.1, 0.2), (0.3, 0.4), (0.5,)]
    grid = [(x, y) for y in (2.0, 1.0) for x in (0.2, 0.1)]
    assert runs_of(grid, 2) == [((0.1, 1.0), (0.1, 2.0)), ((0.2, 1.0), (0.2, 2.0))]


def test_compiled_engines_run_on_threads_and_mujoco_on_processes(monkeypatch):
    """The embedded cluster runs the compiled engines' points on threads (their kernels are compiled nogil),
    MuJoCo's on worker processes; SNAKE_DASK_WORKERS overrides, and a bad value is refused by name."""
    robot, gait = RobotParams(), preset_gait("shifted-circle", 4.0)
    monkeypatch.delenv(executor.WORKERS_ENV, raising=False)
    assert releases_gil("analytic") and releases_gil("timestep") and not releases_gil("mujoco")
    assert not releases_gil("analytic", "transient") and not releases_gil("smooth")  # scipy drives these
    assert use_threads(PeriodicPoint("analytic", robot, gait)) and not use_threads(PeriodicPoint("mujoco", robot, gait))
    monkeypatch.setenv(executor.WORKERS_ENV, "processes")
    assert not use_threads(PeriodicPoint("analytic", robot, gait))
    monkeypatch.setenv(executor.WORKERS_ENV, "forks")
    with pytest.raises(ValueError, match="SNAKE_DASK_WORKERS"):
        use_threads(PeriodicPoint("analytic", robot, gait))


def test_a_threaded_sweep_writes_what_one_job_writes(tmp_path, monkeypatch):
    """Two worker threads and one job give the same CSV (the same runs of neighbours, so the same numbers to
    the bit), apart from each point's wall time."""
    monkeypatch.delenv(executor.WORKERS_ENV, raising=False)
    fn = PeriodicPoint("analytic", RobotParams(), preset_gait("ellipse", 3.0))
    ws = frange(3.0, 6.0, 0.1)
    run_sweep(fn, ws, tmp_path / "one.csv", jobs=1, progress=False)
    run_sweep(fn, ws, tmp_path / "two.csv", jobs=2, progress=False)
    rows = []
    for name in ("one.csv", "two.csv"):
        with (tmp_path / name).open() as f:
            rows.append([{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(f)])
    assert len(rows[0]) == len(ws) and rows[0] == rows[1]


def test_newton_takes_its_neighbours_jacobian_and_reaches_the_same_fixed_points(monkeypatch):
    """A continued point's Newton starts with its neighbours' dP (info["section_jacobian"], extrapolated along the
    branch: a chord step, analytic.poincare._newton's jac0) instead of forward differences: on a run of slipping
    shifted-circle points (one admissible direction or more, Newton at every point) the fixed points are those
    found with fresh Jacobians - Delta d / l, Delta theta to 1e-10, Floquet multipliers to 1e-7, the same modes -
    and the run integrates fewer periods. Fails if the Jacobian is not handed on (equal counts) or a chord step
    stops Newton short of its target (the differences)."""
    import snake_mj.studies.engines as engines

    robot, omegas = RobotParams(), tuple(frange(9.0, 9.3, 0.025))
    fn = PeriodicPoint("analytic", robot, preset_gait("shifted-circle", omegas[0]))
    chord = [o[1] for o, _ in continued_calls(fn, omegas)]
    real_predict = engines.predict
    monkeypatch.setattr(engines, "predict", lambda h, v: (lambda s: None if s is None else s[:2])(real_predict(h, v)))
    fresh = [o[1] for o, _ in continued_calls(fn, omegas)]
    assert all(r is not None and r["method"] == "fixed-point-newton" for r in chord + fresh)
    for a, b in zip(chord, fresh):
        assert a["section_mode"] == b["section_mode"]
        assert abs(a["delta_d_over_l"] - b["delta_d_over_l"]) < 1e-10
        assert abs(a["delta_theta"] - b["delta_theta"]) < 1e-10
        mu_a = sorted(abs(complex(*m)) if isinstance(m, list) else abs(m) for m in a["floquet"])
        mu_b = sorted(abs(complex(*m)) if isinstance(m, list) else abs(m) for m in b["floquet"])
        assert np.allclose(mu_a, mu_b, rtol=0, atol=1e-7)
    assert sum(r["periods"] for r in chord) < sum(r["periods"] for r in fresh)
