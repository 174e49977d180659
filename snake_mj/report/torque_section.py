"""The torque-input figure (Fig. 13's panels for both engines) and the report's paragraph on Appendix C."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from analytic.torque_hybrid import TorqueTrajectory


def torque_figure(trajs: dict[str, TorqueTrajectory], out: Path) -> Path:
    """Fig. 13's panels for each engine (hybrid solid, MuJoCo dashed): phi1, phi2; body velocities; joint rates
    phi1dot, -phi2dot; wheel forces lambda_i with +-mu_i N_i; |qdot|; the crossing phi1 = phi2 marked."""
    from snake_mj.report.plotting import WHEEL_COLORS, save, subplots

    fig, axs = subplots(2, 3, figsize=(15, 7.5))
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
    titles = ("(a) joint angles [rad]", "(b) body velocities", "(c) joint rates [rad/s]",
              "(d) wheel forces lambda_i [N] (dotted: +-mu_i N_i)", "(e) |qdot| (Fig. 13c)",
              "(f) slipping (wheel i: i + 0.8 while slipping)")
    for ax, title in zip(axs, titles):
        for eng, tr in trajs.items():
            if tr.t_singular is not None:
                ax.axvline(tr.t_singular, ls=":" if eng == "analytic" else "-.", color="gray", lw=0.8)
        ax.set(xlabel="t [s]", title=title)
        ax.legend(fontsize=6)
    return save(fig, out / "torque_input.png")
