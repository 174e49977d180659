"""Reproduction of the paper's analytic results: Figs. 2-13 as PNG and a table of every stated number.

Everything is computed by the analytic engine; sweeps are cached as CSV (resumable) in OUT/sweeps.
Frequencies are located by root-finding on the engine (snake_mj.studies.frequencies), not read off a grid.
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

from analytic import RobotParams, preset_gait
from analytic.dynamics import no_slip_forces
from analytic.kinematics import (
    det_wb,
    kinematic_body_velocity,
    kinematic_period_motion,
    singular_curves,
    wheel_positions,
)
from analytic.periodic import periodic_solution
from analytic.torque_input import paper_appendix_c
from snake_mj.report.plotting import WHEEL_COLORS, save, subplots
from snake_mj.studies.engines import PeriodicPoint
from snake_mj.studies.frequencies import characteristic_frequencies, frequency_xtol
from snake_mj.studies.store import atomic_output
from snake_mj.studies.sweep import atomic_write_text, frange, run_sweep

AUTO = -1.0  # Row.tol: use last_digit_unit(paper)
PAPER_G = 10.0  # the gravity the paper's numbers imply (see the table's notes)


def last_digit_unit(printed: str) -> float:
    """One unit of the last printed digit: "0.0273" -> 1e-4, "6.6" -> 0.1, "194.5" -> 0.1, "2" -> 1.

    The table's agreement rule: a number printed with n digits is trusted to +-1 unit of its last
    digit (rounding gives +-0.5; the rest allows for ode45's default tolerances and for values read
    off the paper's plotted grids). One rule for every row, fixed before comparing.
    """
    num = printed.split()[-1].lstrip("~≈<>")
    return 10.0 ** -(len(num.split(".")[1])) if "." in num else 1.0


@dataclass
class Row:
    quantity: str
    paper: str
    ours: float | None
    ours_g10: float | None
    tol: float | None
    note: str
    verdict: str | None = None  # for qualitative claims: set by hand, with the evidence in the note

    def __post_init__(self) -> None:
        if self.tol == AUTO:
            self.tol = last_digit_unit(self.paper)

    def status(self) -> str:
        if self.verdict:
            return self.verdict
        if self.tol is None or self.ours is None:
            return "info"
        p = float(self.paper.split()[-1].lstrip("~≈<>"))
        best = min(abs(v - p) for v in (self.ours, self.ours_g10) if v is not None)
        if abs(self.ours - p) <= self.tol:
            return "match"
        return "match (g=10)" if best <= self.tol else "differs"


def _sweep(out: Path, name: str, engine_fn, params, key="omega", jobs=1) -> list[dict]:
    rows = run_sweep(engine_fn, params, out / "sweeps" / f"{name}.csv", key=key, jobs=jobs,
                     label=f"paper: sweep analytic {name}")
    return [_parse(r) for r in rows]


def _parse(r: dict) -> dict:
    out = dict(r)
    for k, v in r.items():
        if k in ("error", "method", "floquet", "stable"):
            continue
        if k == "converged":
            out[k] = str(v).lower() == "true"
            continue
        try:
            out[k] = float(v)
        except (TypeError, ValueError):
            out[k] = math.nan
    out["slip_percent"] = [out.get(f"slip_percent_{i}", math.nan) for i in range(3)]
    return out


def _robot_shape_axes(ax, q, robot, **kw):
    """Draw the robot (three links, wheels as short bars across each link) at configuration q."""
    r = wheel_positions(q, robot)
    th, p1, p2 = q[2], q[3], q[4]
    heads = [th, th - p1, th + p2]
    halves = [robot.h, robot.l, robot.l]
    for i in range(3):
        e = np.array([math.cos(heads[i]), math.sin(heads[i])])
        a, b = r[i] - halves[i] * e, r[i] + halves[i] * e
        ax.plot([a[0], b[0]], [a[1], b[1]], "-", color="k", lw=3, **kw)
        n = np.array([-e[1], e[0]]) * 0.02
        ax.plot([r[i][0] - n[0], r[i][0] + n[0]], [r[i][1] - n[1], r[i][1] + n[1]], "-",
                color=WHEEL_COLORS[i], lw=5)


def fig2(out: Path) -> Path:
    fig, axs = subplots(1, 3, figsize=(13, 4.2))
    ax = axs[0]
    for eta, c in ((0.5, "tab:blue"), (1.0, "k"), (1.5, "tab:red"), (2.0, "tab:green")):
        for k, (p1, p2) in enumerate(singular_curves(eta)):
            ax.plot(np.degrees(p1), np.degrees(p2), "--" if k == 0 else "-", color="gray" if k == 0 else c,
                    label=f"eta = {eta}" if k == 1 else None)
    ax.set(xlabel="phi1 [deg]", ylabel="phi2 [deg]", title="(a) singular shapes det W_b = 0",
           xlim=(-180, 180), ylim=(-180, 180))
    ax.legend(fontsize=8)
    robot = RobotParams(h=0.15, m0=0.255)
    p1 = math.radians(65)
    p2 = brentq(lambda p: det_wb(p1, p, robot), math.radians(180), math.radians(200))
    for ax, phi2, title in ((axs[1], p1, "(b) symmetric, phi2 = 65 deg"),
                            (axs[2], p2, f"(c) asymmetric, phi2 = {math.degrees(p2):.1f} deg")):
        _robot_shape_axes(ax, np.array([0, 0, 0, p1, phi2]), robot)
        ax.set_aspect("equal")
        ax.set_title(title + " (eta = 1.5)")
    return save(fig, out / "fig02_singularities.png")


def fig3(out: Path, robot: RobotParams) -> Path:
    fig, axs = subplots(1, 3, figsize=(13, 4))
    for name, ls in (("circle", "-"), ("ellipse", "--")):
        g = preset_gait(name, 1.0)
        t = np.linspace(0, g.period, 400)
        q = g.shape(t)[0]
        axs[0].plot(q[0], q[1], ls, label=name)
    lim = [-1.1, 1.1]
    axs[0].plot(lim, lim, ":", color="gray", label="phi1 = phi2")
    axs[0].set(xlabel="phi1", ylabel="phi2", title="(a) gaits", aspect="equal")
    axs[0].legend(fontsize=8)
    for ax, name in ((axs[1], "ellipse"), (axs[2], "circle")):
        g = preset_gait(name, 1.0)
        t = np.linspace(0, g.period, 2001)
        nrm = []
        for tk in t:
            qs, qds, _ = g.shape(tk)
            try:
                qdb = kinematic_body_velocity(np.r_[0, 0, 0, qs], qds, robot)
                nrm.append(math.sqrt((qdb[0] ** 2 + qdb[1] ** 2) / robot.l**2 + qdb[2] ** 2))
            except ArithmeticError:
                nrm.append(math.nan)
        ax.semilogy(t, nrm)
        ax.set(xlabel="t [s]", ylabel="|qdot_b| (normalised)", title=f"({'b' if name == 'ellipse' else 'c'}) {name}")
    return save(fig, out / "fig03_kinematic_velocity.png")


def _drifting_forces(robot, gait, t_eval, rtol=1e-3, atol=1e-6):
    """Lambda along the all-stick dynamics (Eq. 16) integrated with ode45-like default tolerances and
    no constraint projection: the integrator's drift off W qdot = 0 is amplified near det W_b = 0."""
    from scipy.integrate import solve_ivp

    from analytic.body_dynamics import BodyDynamics
    from analytic.hybrid import initial_state

    bd = BodyDynamics(robot, gait)

    def f(t, y):
        return np.r_[y[3:], bd.evaluate(t, y, (0, 0, 0))[0]]

    sol = solve_ivp(f, (0, float(t_eval.max())), initial_state(robot, gait), method="RK45", rtol=rtol, atol=atol,
                    dense_output=True)
    return np.array([bd.evaluate(tk, sol.sol(tk), (0, 0, 0))[1] for tk in t_eval])


def circle_crossing_forces(robot: RobotParams) -> dict:
    """Max |lambda| near the circle gait's singular crossing (omega = 1, t_c = pi/4): exact no-slip
    motion vs the same dynamics integrated with ode45's default tolerances (paper Fig. 4)."""
    g = preset_gait("circle", 1.0)
    tc = math.pi / 4
    d = np.array([1e-2, 1e-3, 1e-4])
    exact = np.abs(no_slip_forces(robot, g, tc - d)[0]).max(axis=1)
    drift = np.abs(_drifting_forces(robot, g, tc - d)).max(axis=1)
    return {"before_crossing_s": d.tolist(), "exact_max_abs_lambda": exact.tolist(),
            "ode45_default_max_abs_lambda": drift.tolist()}


def fig4(out: Path, robot: RobotParams) -> Path:
    """Circle gait at omega = 1 near the singular crossing t_c = pi/4 (paper Fig. 4).

    On the exact no-slip motion the forces and torques stay finite through the crossing (the force
    component along the null direction of W_b^T vanishes as fast as det W_b); the paper's unbounded
    growth is reproduced by integrating Eq. 16 with ode45's default tolerances, whose drift off the
    constraints is amplified by the near-singular system.
    """
    g = preset_gait("circle", 1.0)
    ts = math.pi / 4
    t = ts + np.concatenate([-np.geomspace(0.05, 2e-4, 120), np.geomspace(2e-4, 0.05, 120)])
    lam, tau = no_slip_forces(robot, g, t)
    tb = ts - np.geomspace(0.05, 2e-4, 120)
    lam_drift = _drifting_forces(robot, g, tb)
    fig, axs = subplots(1, 2, figsize=(12, 4.2))
    for i in range(3):
        axs[0].plot(t, lam[:, i], color=WHEEL_COLORS[i], label=f"lambda{i}, exact no-slip motion")
        axs[0].plot(tb, lam_drift[:, i], ":", color=WHEEL_COLORS[i], label=f"lambda{i}, ode45 default tolerances")
    for i in range(2):
        axs[1].plot(t, tau[:, i], label=f"tau{i + 1}")
    for ax, yl in ((axs[0], "lambda [N]"), (axs[1], "tau [N m]")):
        ax.axvline(ts, ls=":", color="gray")
        ax.set(xlabel="t [s]", ylabel=yl)
        ax.legend(fontsize=7)
    axs[0].set_yscale("symlog", linthresh=0.01)
    axs[0].set_title("(a) constraint forces, circle gait, omega = 1")
    axs[1].set_title("(b) joint torques (exact no-slip motion)")
    return save(fig, out / "fig04_circle_forces.png")


def _time_plots(ax_lam, ax_v, tr, robot, title):
    t = tr.t - tr.t[0]
    for i in range(3):
        ax_lam.plot(t, tr.lam[:, i], color=WHEEL_COLORS[i], label=f"lambda{i}")
        ax_lam.axhline(robot.friction_bounds[i], ls="-.", color=WHEEL_COLORS[i], lw=0.7)
        ax_lam.axhline(-robot.friction_bounds[i], ls="-.", color=WHEEL_COLORS[i], lw=0.7)
        if ax_v is not None:
            ax_v.plot(t, tr.slip_velocity[:, i], color=WHEEL_COLORS[i], label=f"v{i}")
    ax_lam.set(xlabel="t - t0 [s]", ylabel="lambda [N]", title=title)
    ax_lam.legend(fontsize=8)
    if ax_v is not None:
        ax_v.set(xlabel="t - t0 [s]", ylabel="v [m/s]", title="slip velocities")
        ax_v.legend(fontsize=8)


def _path(robot, gait, periods):
    from analytic.hybrid import initial_state, simulate

    run = simulate(robot, gait, 0, periods * gait.period, initial_state(robot, gait))
    return run.trajectory


def fig5_to_8(out: Path, robot: RobotParams) -> list[Path]:
    paths = []
    g2 = preset_gait("shifted-circle", 2.0)
    fig, axs = subplots(1, 3, figsize=(14, 4))
    t = np.linspace(0, g2.period, 300)
    q = g2.shape(t)[0]
    axs[0].plot(q[0], q[1])
    axs[0].plot([-1.2, 1.2], [-1.2, 1.2], "--", color="gray")
    axs[0].set(xlabel="phi1", ylabel="phi2", title="(a) shifted circle gait", aspect="equal")
    tr = _path(robot, g2, 7)
    axs[1].plot(tr.q[:, 0] / robot.l, tr.q[:, 1] / robot.l, ":")
    k = np.searchsorted(tr.t, np.arange(8) * g2.period - 1e-12)
    axs[1].plot(tr.q[k, 0] / robot.l, tr.q[k, 1] / robot.l, "x")
    axs[1].set(xlabel="x / l", ylabel="y / l", title="(b) r0(t), 7 periods, omega = 2", aspect="equal")
    _time_plots(axs[2], None, periodic_solution(robot, g2).trajectory, robot, "(c) lambda_i, omega = 2")
    paths.append(save(fig, out / "fig05_shifted_circle_w2.png"))

    fig, axs = subplots(1, 2, figsize=(11, 4))
    res = periodic_solution(robot, preset_gait("shifted-circle", 3.6))
    _time_plots(axs[0], None, res.trajectory, robot, "(a) lambda_i, omega = 3.6")
    axs[1].plot(res.trajectory.t - res.trajectory.t[0], res.trajectory.slip_velocity[:, 0], color=WHEEL_COLORS[0])
    axs[1].set(xlabel="t - t0 [s]", ylabel="v0 [m/s]", title="(b) slip velocity of wheel 0")
    paths.append(save(fig, out / "fig06_shifted_circle_w3.6.png"))

    g10 = preset_gait("shifted-circle", 10.0)
    res = periodic_solution(robot, g10)
    fig, axs = subplots(1, 2, figsize=(11, 4))
    _time_plots(axs[0], axs[1], res.trajectory, robot, "lambda_i, omega = 10 (periodic)")
    paths.append(save(fig, out / "fig07_shifted_circle_w10.png"))

    tr = _path(robot, g10, 8)
    fig, ax = subplots(figsize=(6, 5))
    ax.plot(tr.q[:, 0] / robot.l, tr.q[:, 1] / robot.l, ":")
    k = np.searchsorted(tr.t, np.arange(9) * g10.period - 1e-12)
    ax.plot(tr.q[k, 0] / robot.l, tr.q[k, 1] / robot.l, "x")
    w = tr.window(7 * g10.period, 8 * g10.period)
    from analytic.metrics import mean_heading

    thb = mean_heading(w)
    p0 = w.q[0, :2] / robot.l
    d = (w.q[-1, :2] - w.q[0, :2]) / robot.l
    ax.annotate("", p0 + d, p0, arrowprops=dict(arrowstyle="->", color="tab:red"))
    ax.annotate("", p0 + 0.5 * np.array([math.cos(thb), math.sin(thb)]), p0,
                arrowprops=dict(arrowstyle="->", color="tab:blue"))
    ax.set(xlabel="x / l", ylabel="y / l", title="r0(t), omega = 10: Delta r0 (red), e_bar (blue)", aspect="equal")
    paths.append(save(fig, out / "fig08_shifted_circle_w10_path.png"))
    return paths


def fig9(out: Path, rows: list[dict], freqs: dict) -> Path:
    om = np.array([r["omega"] for r in rows])
    fig, axs = subplots(2, 3, figsize=(14, 7.5))
    axs = axs.ravel()
    for i in range(3):
        axs[0].plot(om, [r["slip_percent"][i] for r in rows], ".-", color=WHEEL_COLORS[i], label=f"wheel {i}")
    axs[0].set(ylabel="slip time [%]", title="(a) slip percentage")
    axs[0].legend(fontsize=8)
    series = [("delta_d_over_l", "(b) Delta d / l"), ("mean_speed", "(c) mean speed [m/s]"),
              ("kappa", "(d) kappa = l Delta theta / Delta d"), ("d_p_over_l", "(e) d_p / l"),
              ("gamma", "(f) gamma [rad]")]
    for ax, (k, title) in zip(axs[1:], series):
        ax.plot(om, [r[k] for r in rows], ".-")
        ax.set(title=title)
    for key, ax in (("max_delta_d", axs[1]), ("max_kappa", axs[3]), ("reversal", axs[4])):
        if freqs.get(key):
            ax.axvline(freqs[key], ls=":", color="gray")
    axs[4].axhline(0, color="k", lw=0.5)
    bad = [r["omega"] for r in rows if not r["converged"] or r.get("error")]
    for ax in axs:
        ax.set_xlabel("omega [rad/s]")
        for w in bad:
            ax.axvline(w, color="red", alpha=0.3)
    return save(fig, out / "fig09_shifted_circle_sweep.png")


def fig_floquet(out: Path, sweeps: dict[str, list[dict]]) -> Path:
    """|Floquet multipliers| of the periodic orbits along each frequency sweep (issue 5; no paper figure)."""
    from snake_mj.report.plotting import plot_floquet

    fig, axs = subplots(1, len(sweeps), figsize=(6 * len(sweeps), 4))
    for ax, (name, rows) in zip(np.atleast_1d(axs), sweeps.items()):
        plot_floquet(ax, [r for r in rows if r.get("floquet")])
        ax.set(title=f"{name}: |Floquet multipliers| (< 1: stable)", xlabel="omega [rad/s]")
    return save(fig, out / "fig09g_floquet.png")


def fig10(out: Path, robot: RobotParams) -> Path:
    g = preset_gait("ellipse", 4.8)
    res = periodic_solution(robot, g)
    tr = res.trajectory
    fig, axs = subplots(1, 3, figsize=(15, 4))
    _time_plots(axs[0], axs[1], tr, robot, "(a) lambda_i, ellipse, omega = 4.8")
    d = tr.q[:, 3] - tr.q[:, 4]
    for k in np.flatnonzero(np.sign(d[1:]) != np.sign(d[:-1])):
        for ax in axs[:2]:
            ax.axvline(tr.t[k] - tr.t[0], ls=":", color="gray")
    path = _path(robot, g, 6)
    axs[2].plot(path.q[:, 0] / robot.l, path.q[:, 1] / robot.l, ":")
    axs[2].set(xlabel="x / l", ylabel="y / l", title="(d) r0(t)", aspect="equal")
    return save(fig, out / "fig10_ellipse_w4.8.png")


def fig11(out: Path, rows: list[dict]) -> Path:
    om = np.array([r["omega"] for r in rows])
    fig, axs = subplots(1, 3, figsize=(14, 4))
    for i in range(3):
        axs[0].plot(om, [r["slip_percent"][i] for r in rows], ".-", color=WHEEL_COLORS[i], label=f"wheel {i}")
    axs[0].legend(fontsize=8)
    axs[0].set(title="(a) slip percentage")
    axs[1].plot(om, [r["delta_d_over_l"] for r in rows], ".-")
    axs[1].set(title="(b) Delta d / l")
    axs[2].plot(om, [r["mean_speed"] for r in rows], ".-")
    axs[2].set(title="(c) mean speed [m/s]")
    for ax in axs:
        ax.set_xlabel("omega [rad/s]")
    return save(fig, out / "fig11_ellipse_sweep.png")


def fig12(out: Path, circ: list[dict], ell: list[dict]) -> Path:
    fig, axs = subplots(1, 2, figsize=(11, 4))
    b = [r["beta"] for r in ell]
    for i in range(3):
        axs[0].plot(b, [r["slip_percent"][i] for r in ell], ".-", color=WHEEL_COLORS[i], label=f"wheel {i}")
    axs[0].set(xscale="log", xlabel="beta [rad]", ylabel="slip time [%]", title="(a) ellipse slip, omega = 0.3")
    axs[0].legend(fontsize=8)
    axs[1].loglog([r["beta"] for r in circ], [r["delta_d_over_l"] for r in circ], ".-", label="shifted circle")
    axs[1].loglog(b, [r["delta_d_over_l"] for r in ell], ".-", label="ellipse")
    axs[1].set(xlabel="beta [rad]", ylabel="Delta d / l", title="(b) net displacement per period")
    axs[1].legend(fontsize=8)
    return save(fig, out / "fig12_amplitude.png")


def fig13(out: Path) -> tuple[Path, float | None]:
    run = paper_appendix_c(t_end=0.8)
    fig, axs = subplots(1, 3, figsize=(14, 4))
    axs[0].plot(run.t, run.q[:, 3], label="phi1")
    axs[0].plot(run.t, run.q[:, 4], label="phi2")
    axs[1].plot(run.t, run.qd[:, 3], label="phi1dot")
    axs[1].plot(run.t, -run.qd[:, 4], label="-phi2dot")
    axs[2].plot(run.t, np.linalg.norm(run.qd, axis=1))
    for ax, title in zip(axs, ("(a) joint angles", "(b) joint velocities", "(c) |qdot|")):
        if run.t_singular:
            ax.axvline(run.t_singular, ls=":", color="gray")
        ax.set(xlabel="t [s]", title=title)
    axs[0].legend(fontsize=8)
    axs[1].legend(fontsize=8)
    return save(fig, out / "fig13_torque_input.png"), run.t_singular


AMPLITUDE_BETAS = [round(float(b), 6) for b in np.geomspace(0.003, 0.5 * math.pi, 22)]


def reproduce(out: Path, jobs: int = 2, step: float = 0.1, robot: RobotParams | None = None) -> dict:
    """Write figures, sweeps and the paper table under ``out``; return the table as a dict.

    ``robot`` defaults to the paper's; another robot gives the same figures and table for it (the
    paper's numbers then no longer apply, and the table says so).
    """
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    robot = robot or RobotParams()
    robot10 = replace(robot, g=PAPER_G)
    figs = [fig2(out), fig3(out, robot), fig4(out, robot)]
    figs += fig5_to_8(out, robot)
    figs.append(fig10(out, robot))

    sc = PeriodicPoint("analytic", robot, preset_gait("shifted-circle", 2.0))
    sc_rows = _sweep(out, "analytic_shifted-circle", sc, frange(2.0, 10.0, step, "--step"), jobs=jobs)
    # the hybrid model's lattice, as every study of it (one value per frequency in the report: frequencies.py)
    sc_freq = characteristic_frequencies(sc, sc_rows, xtol=frequency_xtol("analytic"))
    figs.append(fig9(out, sc_rows, sc_freq))
    el = PeriodicPoint("analytic", robot, preset_gait("ellipse", 3.0))
    el_rows = _sweep(out, "analytic_ellipse", el, frange(3.0, 5.2, step / 2, "--step"), jobs=jobs)
    figs.append(fig11(out, el_rows))
    figs.append(fig_floquet(out, {"shifted circle": sc_rows, "ellipse": el_rows}))
    amp_c = PeriodicPoint("analytic", robot, preset_gait("amplitude-shifted-circle", 0.3, beta=0.1), param="beta")
    amp_e = PeriodicPoint("analytic", robot, preset_gait("amplitude-ellipse", 0.3, beta=0.1), param="beta")
    c_rows = _sweep(out, "analytic_amplitude-shifted-circle", amp_c, AMPLITUDE_BETAS, key="beta", jobs=jobs)
    e_rows = _sweep(out, "analytic_amplitude-ellipse", amp_e, AMPLITUDE_BETAS, key="beta", jobs=jobs)
    figs.append(fig12(out, c_rows, e_rows))
    f13, t_s = fig13(out)
    figs.append(f13)

    rows = paper_rows(robot, robot10, sc_freq, c_rows, e_rows, t_s, amp_c, amp_e)
    failed = sum(1 for r in sc_rows + el_rows + c_rows + e_rows if not r["converged"] or r.get("error"))
    table = {"rows": [r.__dict__ | {"status": r.status()} for r in rows], "frequencies": sc_freq,
             "failed_points": failed, "wall_s": time.perf_counter() - t_start,
             "figures": [p.name for p in figs]}
    if robot != RobotParams():
        table["warning"] = f"robot differs from the paper's ({robot}): the paper's numbers do not apply"
    atomic_write_text(out / "paper_table.json", json.dumps(table, indent=1, allow_nan=False))
    atomic_write_text(out / "paper_table.md", ("" if robot == RobotParams() else f"**{table['warning']}**\n\n")
                      + table_markdown(rows))
    with atomic_output(out / "paper_table.csv") as tmp, tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["quantity", "paper", "ours_g9.81", "ours_g10", "status", "note"])
        for r in rows:
            w.writerow([r.quantity, r.paper, r.ours, r.ours_g10, r.status(), r.note])
    return table


def _m(robot, gait, omega, beta=None):
    return periodic_solution(robot, preset_gait(gait, omega, beta=beta)).metrics


def _off(value: float, printed: float) -> str:
    """'+5 %' style: how far ``value`` lies from the paper's printed number, relative."""
    return f"{100 * (value / printed - 1):+.0f} %"


def paper_rows(robot, robot10, sc_freq, c_rows, e_rows, t_s, amp_c, amp_e) -> list[Row]:
    s10 = math.sqrt(PAPER_G / robot.g)  # frequencies scale with sqrt(g) (tests: test_g_is_a_frequency_scale)
    m36, m36g = _m(robot, "shifted-circle", 3.6), _m(robot10, "shifted-circle", 3.6)
    m10, m10g = _m(robot, "shifted-circle", 10.0), _m(robot10, "shifted-circle", 10.0)
    m2 = _m(robot, "shifted-circle", 2.0)
    me, meg = _m(robot, "ellipse", 4.8), _m(robot10, "ellipse", 4.8)

    def fr(k):
        v = sc_freq.get(k)
        return (v, v * s10) if v is not None else (None, None)

    # Amplitude crossover: Delta d of ellipse = shifted circle, root-found in beta.
    def diff(b):
        return amp_e(b)["delta_d_over_l"] - amp_c(b)["delta_d_over_l"]

    bs = [r["beta"] for r in c_rows]
    dd = [e["delta_d_over_l"] - c["delta_d_over_l"] for c, e in zip(c_rows, e_rows)]
    cross = None
    for a, b, fa, fb in zip(bs, bs[1:], dd, dd[1:]):
        if fa * fb < 0:
            cross = brentq(diff, a, b, xtol=1e-6)
            break
    small = [r for r in c_rows if r["beta"] <= 0.1]
    slope = float(np.polyfit(np.log([r["beta"] for r in small]), np.log([r["delta_d_over_l"] for r in small]), 1)[0])
    ell_small_slip = e_rows[0]["slip_percent"][0]
    p1 = math.radians(65)
    rb = RobotParams(h=0.15)
    phi2c = math.degrees(brentq(lambda p: det_wb(p1, p, rb), math.radians(180), math.radians(200)))
    g10 = "with g = 10 m/s^2"
    cc = circle_crossing_forces(robot)
    exact = kinematic_period_motion(robot, preset_gait("shifted-circle", 2.0))
    kin = math.hypot(exact[0], exact[1]) / robot.l
    return [
        Row("Delta d / l, shifted circle, omega = 2 (no slip; Sec. 3)", "0.52", m2.delta_d_over_l,
            None, AUTO, f"exact kinematic value (Eq. 6, independent of omega and g) is {kin:.4f}: the printed 0.52 "
            f"is {100 * (0.52 / kin - 1):.1f} % high (rounded up?); snake compare checks it on the MuJoCo engine"),
        Row("Delta d / l, shifted circle, omega = 3.6", "0.54", m36.delta_d_over_l, m36g.delta_d_over_l, AUTO, ""),
        Row("Delta theta [rad], omega = 3.6", "0.0273", m36.delta_theta, m36g.delta_theta, AUTO,
            f"{_off(m36.delta_theta, 0.0273)} off with g = 9.81; {g10} it matches to the printed digit, as at "
            "omega = 10: the paper evidently used g = 10"),
        Row("rho / l = Delta d / Delta theta, omega = 3.6", "19.6", m36.delta_d_over_l / m36.delta_theta,
            m36g.delta_d_over_l / m36g.delta_theta, AUTO, "follows from the two rows above"),
        Row("Delta d / l, shifted circle, omega = 10", "0.37", m10.delta_d_over_l, m10g.delta_d_over_l, AUTO, ""),
        Row("Delta theta [rad], omega = 10", "0.0161", m10.delta_theta, m10g.delta_theta, AUTO,
            f"{_off(m10.delta_theta, 0.0161)} off with g = 9.81; {g10} it matches"),
        Row("Delta d / l, ellipse, omega = 4.8", "4.6", me.delta_d_over_l, meg.delta_d_over_l, AUTO, ""),
        Row("Delta theta [rad], ellipse, omega = 4.8", "0", me.delta_theta, meg.delta_theta, 1e-6,
            "zero by the gait's symmetry about 0, also with slip; tolerance 1e-6 rad (integration error)"),
        Row("slip onset omega [rad/s] (Fig. 9a)", "2.7", *fr("slip_onset"), AUTO,
            "bisection on the engine; wheel 0 first (exactly omega_ref sqrt(mu N / max|lambda_0|))"),
        Row("all wheels slip above omega [rad/s] (Fig. 9a)", "9.4", *fr("all_slip_onset"), AUTO,
            "onset of side-wheel slip, by bisection"),
        Row("full slip: wheel 0 slips >= 99.5 % of the period above omega [rad/s]", "< 6.6",
            *fr("center_full_slip"), None, "paper: the reversal lies 'slightly beyond' this point"),
        Row("reversal of net motion, d_p = 0, omega [rad/s] (Fig. 9e)", "≈ 6.6", *fr("reversal"), AUTO,
            "root of d_p(omega) on the 1e-4 rad/s lattice (studies.frequencies). Ours comes *before* wheel 0 "
            "slips all period, not after; the paper's "
            "'≈ 6.6' reads its plotted grid. snake compare locates it on the MuJoCo engine too"),
        Row("maximum curvature kappa at omega [rad/s] (Fig. 9d)", "6.28", *fr("max_kappa"), AUTO,
            "golden-section search on the 1e-4 rad/s lattice, then the parabola's vertex"),
        Row("maximum Delta d at omega [rad/s] (Fig. 9b)", "(figure only)", *fr("max_delta_d"), None, ""),
        Row("amplitude crossover beta [rad], omega = 0.3 (Fig. 12b)", "~ 1.2", cross, None, AUTO,
            "Brent root of Delta d_ellipse - Delta d_circle; no slip in the circle gait, so g enters only "
            "through the ellipse's slip"),
        Row("slope of log Delta d vs log beta, shifted circle, small beta", "2", slope, None, 0.05,
            "Delta d ~ beta^2 (Sec. 5.3), least-squares fit over beta <= 0.1; tolerance 0.05 on an integer exponent"),
        Row(f"ellipse wheel-0 slip % at the smallest beta = {e_rows[0]['beta']:.3g} (Fig. 12a)", "100",
            ell_small_slip, None, AUTO, "slip % falls with amplitude; only wheel 0 slips, as the paper says"),
        Row("Fig. 4: max |lambda_i| [N] 1e-4 s before the circle gait's singular crossing (omega = 1)",
            "unbounded", cc["exact_max_abs_lambda"][2], None, None,
            f"exact no-slip motion: {cc['exact_max_abs_lambda'][0]:.4f} / {cc['exact_max_abs_lambda'][1]:.4f} / "
            f"{cc['exact_max_abs_lambda'][2]:.4f} N at 1e-2 / 1e-3 / 1e-4 s before t_c: finite (the force along "
            "the null direction of W_b^T vanishes as fast as det W_b; checked by two computations). The same "
            "dynamics integrated with ode45's default tolerances gives "
            + " / ".join(f"{v:.3g}" for v in cc["ode45_default_max_abs_lambda"])
            + " N: the paper's 'unbounded' forces are its integrator's drift amplified near det W_b = 0",
            verdict="differs"),
        Row("Appendix C: time of reaching phi1 = phi2 [s]", "0.49", t_s, None, AUTO,
            "needs tau = 0.05 N m; the paper prints 0.05 N.mm, which would take "
            + ("-" if t_s is None else f"{t_s * math.sqrt(1000.0):.1f} s")
            + " (from rest, t scales exactly as tau^-1/2: M qddot + B(qdot^2) = tau is invariant under "
            "t -> s t, tau -> tau / s^2)"),
        Row("Fig. 2c: asymmetric singular phi2 [deg] (eta = 1.5, phi1 = 65 deg)", "194.5", phi2c, None, AUTO, ""),
    ]


def table_markdown(rows: list[Row]) -> str:
    def f(v):
        return "-" if v is None else (f"{v:.4g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.2e}")

    lines = ["| quantity | paper | ours (g = 9.81) | ours (g = 10) | status | note |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r.quantity} | {r.paper} | {f(r.ours)} | {f(r.ours_g10)} | {r.status()} | {r.note} |")
    return "\n".join(lines) + "\n"
