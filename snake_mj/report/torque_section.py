"""The torque-input figure (Fig. 13's panels for both engines) and the report's paragraph on Appendix C."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from analytic.torque_hybrid import TorqueTrajectory
from snake_mj.report.document import esc
from snake_mj.studies.engines import ENGINE_PROSE


def torque_figure(trajs: dict[str, TorqueTrajectory], out: Path) -> Path:
    """Fig. 13's panels for each engine (hybrid solid, MuJoCo dashed): phi1, phi2; body velocities; joint rates
    phi1dot, -phi2dot; wheel forces lambda_i with +-mu_i N_i; |qdot|; the crossing phi1 = phi2 marked."""
    from snake_mj.report.plotting import WHEEL_COLORS, legend_below, save, subplots

    fig, axs = subplots(2, 3, figsize=(15, 9.5))
    axs = axs.ravel()
    style = {"analytic": "-", "mujoco": "--"}
    for eng, tr in trajs.items():
        ls, tag = style[eng], "hybrid" if eng == "analytic" else "MuJoCo"
        axs[0].plot(tr.t, tr.q[:, 3], ls, color="tab:blue", label=f"phi1 ({tag})")
        axs[0].plot(tr.t, tr.q[:, 4], ls, color="tab:orange", label=f"phi2 ({tag})")
        for c, (k, name) in enumerate(((0, "xdot [m/s]"), (1, "ydot [m/s]"), (2, "thetadot [rad/s]"))):
            axs[1].plot(tr.t, tr.qd[:, k], ls, color=f"C{c}", label=f"{name} ({tag})")
        axs[2].plot(tr.t, tr.qd[:, 3], ls, color="tab:blue", label=f"phi1dot ({tag})")
        axs[2].plot(tr.t, -tr.qd[:, 4], ls, color="tab:orange", label=f"-phi2dot ({tag})")
        for i in range(tr.lam.shape[1]):
            axs[3].plot(tr.t, tr.lam[:, i], ls, color=WHEEL_COLORS[i % 3], label=f"lambda_{i} ({tag})")
        axs[4].plot(tr.t, np.linalg.norm(tr.qd, axis=1), ls, color="k", label=tag)
        for i in range(tr.slipping.shape[1]):
            axs[5].step(tr.t, i + 0.8 * tr.slipping[:, i], ls, where="post", color=WHEEL_COLORS[i % 3],
                        label=f"wheel {i} ({tag})")
    first = next(iter(trajs.values()))
    for i in range(first.lam.shape[1]):
        b = first.mus[i] * first.normal[0, i]
        axs[3].axhline(b, color=WHEEL_COLORS[i % 3], lw=0.6, ls=":")
        axs[3].axhline(-b, color=WHEEL_COLORS[i % 3], lw=0.6, ls=":")
    titles = ("(a) joint angles [rad]", "(b) body velocities [m/s, rad/s]", "(c) joint rates [rad/s]",
              "(d) wheel forces lambda_i [N] (dotted: +-mu_i N_i)", "(e) |qdot| (Fig. 13c; m/s and rad/s mixed)",
              "(f) slipping (wheel i: i + 0.8 while slipping)")
    for ax, title in zip(axs, titles):
        for eng, tr in trajs.items():
            if tr.t_singular is not None:
                ax.axvline(tr.t_singular, ls=":" if eng == "analytic" else "-.", color="gray", lw=0.8)
        ax.set(xlabel="t [s]", title=title)
        legend_below(ax, fontsize=6, ncol=2, bbox_to_anchor=(0.5, -0.2))
    return save(fig, out / "torque_input.png")


def torque_study(out: Path, robot, mu_no_slip: float = 10.0) -> dict:
    """Appendix C's constant torques from its start in both engines: at the robot's mu (slip allowed) and at
    ``mu_no_slip`` (every wheel sticks: the paper's own no-slip setting); writes OUT/torque_*.png."""
    from dataclasses import replace

    from analytic.torque_hybrid import APPENDIX_C_TAU, TorqueInput
    from snake_mj.studies.torque import run_torque

    torques = TorqueInput.constant(APPENDIX_C_TAU)
    runs = {}
    for label, rob in (("paper mu", robot), ("no slip", replace(robot, mu0=mu_no_slip, mu1=mu_no_slip,
                                                                     mu2=mu_no_slip))):
        res, trajs = run_torque("both", rob, torques, 0.8)
        res["figure"] = str(torque_figure(trajs, out / ("torque_" + label.replace(" ", "_"))))
        runs[label] = res
    return {"runs": runs, "mu_no_slip": mu_no_slip}


def torque_section(doc, st: dict) -> None:
    """The report's paragraph on torque input (Appendix C); every number from ``st`` (:func:`torque_study`)."""
    doc.heading("Torque input (Appendix C)", 3)
    rows = []
    for label, r in st["runs"].items():
        ts = r["t_singular"]
        e = r["engines"]
        agree = r.get("agreement")  # a fraction in the JSON, in % here like every relative difference
        rows.append([label, ", ".join(f"{m:g}" for m in sorted(set(r["mu"]))), ts.get("analytic"), ts.get("mujoco"),
                     None if agree is None else 100 * agree,
                     " / ".join(f"{x:.1f}" for x in e["analytic"]["slip_percent"]),
                     " / ".join(f"{x:.1f}" for x in e["mujoco"]["slip_percent"]),
                     "; ".join(f"{ENGINE_PROSE.get(eng, eng)}: " + ("yes" if x.get("physical", True) else
                                             f"NO (max |phi| {max(x['max_abs_phi']):.2f} rad > pi)")
                               for eng, x in e.items())])
    doc.table(["run", "mu", "t_singular hybrid [s]", "t_singular MuJoCo [s]", "t_singular rel. difference [%]",
               "slip % hybrid", "MuJoCo friction at the cone [% of the run]", "links apart (|phi_j| < pi)"], rows)
    flagged = [f"{esc(label)}, {'the hybrid model' if eng == 'analytic' else 'MuJoCo'}: {esc(x['validity'])}"
               for label, r in st["runs"].items() for eng, x in r["engines"].items() if not x.get("physical", True)]
    if flagged:
        doc.para("**Outside the model's physical range** (these runs are shown for what the equations do, not as "
                 "the robot's motion): " + "; ".join(flagged) + ".")
    doc.para("Torque input has no gait frequency to scale a motion floor by, so MuJoCo's column here is its "
             "friction-at-the-cone count (friction within 0.1 % of the Coulomb bound), not slip as motion.")
    ns = st["runs"]["paper mu"].get("no_slip") or {}
    if ns:
        ratio = ", ".join(f"{100 * x:.0f}" for x in ns["coulomb_ratio"])  # friction usage, in % as everywhere
        need = ", ".join(f"{x:.3f}" for x in ns["mu_needed"])
        verdict = ("holds" if ns["holds"] else
                   f"does not hold: max |lambda_i| / (mu_i N_i) = {ratio} % along its own run (from t = "
                   f"{ns['first_violation_t']:.3g} s), sticking would need mu >= {need}")
        doc.para(f"Appendix C drives the robot with constant torques tau1 = tau2 = 0.05 N m from phi1 = -phi2 = pi/4 "
                 f"at rest and assumes no slip; at the paper's friction that assumption {verdict}.")
    bits = []
    for label, r in st["runs"].items():
        for eng, e in r["engines"].items():
            name = "the torque-input hybrid model" if eng == "analytic" else "MuJoCo (motors instead of servos)"
            if e["t_singular"] is None:
                bits.append(f"{esc(label)}: {name} does not reach phi1 = phi2 within {r['t_end']:g} s")
            else:
                bits.append(f"{esc(label)}: {name} reaches phi1 = phi2 at {e['t_singular']:.5g} s with "
                            + ("bounded" if e["bounded"] else "UNBOUNDED") + " velocities and forces ("
                            + (f"body speed up to {e['max_body_speed']:.3g} m/s, joint rates up to "
                               f"{e['max_joint_rate']:.3g} rad/s" if "max_body_speed" in e else
                               f"max |qdot| {e['max_qdot']:.3g}")
                            + f", max |lambda| {e['max_abs_lambda']:.3g} N)")
    doc.bullets(bits)
    for label, r in st["runs"].items():
        doc.image(Path(r["figure"]), f"Torque input, {esc(label)}, against t [s] (hybrid model solid, MuJoCo dashed): "
                                     "(a) "
                                     "joint angles, (b) body velocities, (c) joint rates, (d) wheel forces within "
                                     "+-mu_i N_i, (e) |qdot|, (f) which wheels slip; vertical lines: phi1 = phi2 "
                                     "reached (dotted: hybrid model, dash-dot: MuJoCo)")
