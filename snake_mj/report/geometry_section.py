"""The report's "geometric view": the kinematic snake as geometric mechanics (analytic.geometry).

``geometry_figures(fig_dir, robot)`` draws the local connection and the constraint curvature over the shape
space (phi1, phi2), with the singular curves (Eq. 7) and the paper's three gaits, in the body frame and in
the minimum-perturbation frame (Hatton & Choset 2011); ``geometry_section(out_dir, robot)`` draws them into
out_dir/figures and returns the Markdown of the section: the figures with captions, a table per paper gait
of the Stokes estimate against the exact no-slip motion (Eq. 6), and the hybrid model's Delta d against
omega with the frequency where the no-slip (geometric) prediction departs from it by more than 5 %
(brentq). Its subsection "Geometric gait design" (analytic.geometry_design) draws the curvature-optimal loop on the
curvature map beside the singular crossings of the circle and the ellipse (classified by Eq. 8), and tabulates the
optimum's and the shifted circle's Delta d through the hybrid model as omega rises. Every number in the text
comes from the computation. Every file is written atomically.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

from analytic import geometry as geo
from analytic import geometry_design as design
from analytic.gaits import preset_gait
from analytic.kinematics import singular_curves
from snake_mj.report.plotting import subplots
from snake_mj.studies.store import atomic_output

#: The paper's gaits drawn on every shape-space figure (Eq. 9; Sections 5.1-5.2).
PAPER_GAITS = ("shifted-circle", "ellipse", "circle")
GAIT_STYLES = {"shifted-circle": ("k", "-"), "ellipse": ("tab:purple", "--"), "circle": ("tab:green", ":")}
#: Departure of the no-slip prediction from the hybrid model's Delta d that the section locates.
DEPARTURE = 0.05
#: Frequencies [rad/s] at which the design subsection runs the optimum and the shifted circle through the hybrid model.
DESIGN_OMEGAS = (1.0, 2.0, 3.0, 4.0, 6.0, 8.0)
COMPONENTS = (("x", "l / rad", "l / rad^2"), ("y", "l / rad", "l / rad^2"), ("theta", "rad / rad", "rad / rad^2"))


def save_figure(fig, path: Path) -> Path:
    """Save a matplotlib figure as PNG atomically (a temp name beside ``path``, then os.replace)."""
    import matplotlib.pyplot as plt

    path = Path(path)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


def _overlays(ax, robot, lim: tuple[float, float, float, float]) -> None:
    """Singular curves (Eq. 7) and the paper's gaits (Eq. 9) on a shape-space axes, clipped to ``lim``."""
    curves = singular_curves(robot.h / robot.l)  # many short pieces: drawn as one line, NaN-separated
    xs = np.concatenate([np.r_[p1, np.nan] for p1, _ in curves])
    ys = np.concatenate([np.r_[p2, np.nan] for _, p2 in curves])
    ax.plot(xs, ys, color="red", lw=1.2, label="singular: det W_b = 0 (Eq. 7)")
    t = np.linspace(0.0, 2 * math.pi, 400)
    for name in PAPER_GAITS:
        g = preset_gait(name, 1.0)
        q = g.shape(t)[0]
        col, ls = GAIT_STYLES[name]
        ax.plot(q[0], q[1], color=col, ls=ls, lw=1.6, label=name)
        q0 = g.shape(0.0)[0]
        ax.plot(q0[0], q0[1], "o", color=col, ms=4)
    ax.set_xlim(lim[0], lim[1])
    ax.set_ylim(lim[2], lim[3])
    ax.set_xlabel("phi1 [rad]")
    ax.set_ylabel("phi2 [rad]")
    ax.set_aspect("equal")


def _extent(P: np.ndarray) -> tuple[float, float, float, float]:
    """imshow's extent for the node grid P (n2, n1, 2): half a cell beyond the outer nodes."""
    d1, d2 = P[0, 1, 0] - P[0, 0, 0], P[1, 0, 1] - P[0, 0, 1]
    return (P[0, 0, 0] - d1 / 2, P[0, -1, 0] + d1 / 2, P[0, 0, 1] - d2 / 2, P[-1, 0, 1] + d2 / 2)


def _connection_figure(path: Path, P: np.ndarray, A: np.ndarray, robot, title: str) -> Path:
    """Three panels (x, y, theta rows of A): background log10 of the row's magnitude, arrows its direction."""
    l = robot.length_scale  # noqa: E741
    lim = (P[0, 0, 0], P[0, -1, 0], P[0, 0, 1], P[-1, 0, 1])
    fig, axes = subplots(1, 3, figsize=(16, 5.4))
    sub = max(1, P.shape[0] // 20)
    for k, (ax, (name, unit, _)) in enumerate(zip(axes, COMPONENTS)):
        row = A[..., k, :] / (l if k < 2 else 1.0)
        mag = np.hypot(row[..., 0], row[..., 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            lg = np.log10(np.where(mag > 0, mag, np.nan))
        zero = not np.nanmax(mag, initial=0.0) > 1e-9 * float(np.nanmedian(np.abs(A[..., :2, :] / l)))
        if zero:
            lg = np.zeros_like(mag)
            ax.text(0.5, 0.03, f"A_{name} = 0 identically here", transform=ax.transAxes, ha="center", fontsize=9)
        finite = lg[np.isfinite(lg)]
        lo, hi = np.percentile(finite, [2, 98]) if finite.size else (0.0, 1.0)
        im = ax.imshow(lg, origin="lower", extent=_extent(P), cmap="viridis", vmin=lo, vmax=max(hi, lo + 1e-9),
                       interpolation="nearest")
        cb = fig.colorbar(im, ax=ax, shrink=0.8)
        cb.set_label(f"log10 |A_{name}| [log10({unit})]")
        with np.errstate(invalid="ignore", divide="ignore"):
            u, v = row[..., 0] / mag, row[..., 1] / mag
        s = (slice(None, None, sub), slice(None, None, sub))
        if not zero:
            ax.quiver(P[s][..., 0], P[s][..., 1], u[s], v[s], color="white", scale=28, width=0.004)
        _overlays(ax, robot, lim)
        ax.set_title(f"A_{name} = row {name} of A: direction (arrows), magnitude (colour)", fontsize=9)
    axes[0].legend(fontsize=7, loc="lower right")
    fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)


def _curvature_figure(path: Path, P: np.ndarray, D: np.ndarray, robot, title: str) -> Path:
    """Three heat maps of D (x / l, y / l, theta), colour clipped at the 95th percentile of |D| (D ~ 1/det^2)."""
    l = robot.length_scale  # noqa: E741
    lim = (P[0, 0, 0], P[0, -1, 0], P[0, 0, 1], P[-1, 0, 1])
    fig, axes = subplots(1, 3, figsize=(16, 5.4))
    for k, (ax, (name, _, unit)) in enumerate(zip(axes, COMPONENTS)):
        d = D[..., k] / (l if k < 2 else 1.0)
        finite = np.abs(d[np.isfinite(d)])
        cap = float(np.percentile(finite, 95)) if finite.size else 1.0
        cap = cap if cap > 0 else 1.0
        im = ax.imshow(np.clip(d, -cap, cap), origin="lower", extent=_extent(P), cmap="RdBu_r", vmin=-cap, vmax=cap,
                       interpolation="nearest")
        cb = fig.colorbar(im, ax=ax, shrink=0.8)
        cb.set_label(f"D_{name} [{unit}] (clipped at +-{cap:.3g})")
        _overlays(ax, robot, lim)
        ax.set_title(f"D_{name}: net {name} per unit enclosed area (counter-clockwise)", fontsize=9)
    axes[0].legend(fontsize=7, loc="lower right")
    fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)


def geometry_figures(fig_dir: Path, robot, n: int = 121, frame=None) -> dict[str, Path]:
    """The four shape-space figures (connection and curvature; body frame over [-pi, pi]^2, the shifted circle's
    minimum-perturbation frame ``frame`` (default: analytic.geometry.gait_frame of it) over its domain) into
    ``fig_dir``; returns {name: path}."""
    fig_dir = Path(fig_dir)
    ax = np.linspace(-math.pi, math.pi, n)
    P = np.stack(np.meshgrid(ax, ax), axis=-1)
    D, A, _ = geo.curvature_field(robot, P)
    if frame is None:
        frame = geo.gait_frame(robot, preset_gait("shifted-circle", 1.0))
    Pm = np.stack(np.meshgrid(frame.phi1, frame.phi2), axis=-1)
    eta = robot.h / robot.l
    out = {
        "connection_body": _connection_figure(
            fig_dir / "geometry_connection_body.png", P, A, robot,
            f"Local connection A (xi = -A phidot, Eq. 6) in the body frame of the middle link, eta = {eta:.3g}: "
            "it blows up on the singular curves (red); A_y = 0 because the middle wheel sits at the frame's origin"),
        "curvature_body": _curvature_figure(
            fig_dir / "geometry_curvature_body.png", P, D, robot,
            "Constraint curvature D = -dA + [A_1, A_2] (Hatton & Choset 2011) in the body frame: the net motion of a "
            "small gait ~ the integral of D over the area it encloses; D_y is the Lie bracket alone"),
        "connection_min": _connection_figure(
            fig_dir / "geometry_connection_minpert.png", Pm, frame.A_new, robot,
            "Local connection in the minimum-perturbation frame around the shifted circle (least squares over "
            f"this square): integral of |A|^2 {frame.cost_body:.3g} in the body frame -> {frame.cost_new:.3g}"),
        "curvature_min": _curvature_figure(
            fig_dir / "geometry_curvature_minpert.png", Pm, frame.D_new, robot,
            "Constraint curvature in the minimum-perturbation frame, D' = Ad_{h^-1} D: its area integral over the "
            "shifted circle is the better estimate of that frame's net motion"),
    }
    return out


def engines_figure(rows: list[dict], cmps: dict, path: Path) -> Path | None:
    """Delta d / l against omega per paper gait: the Stokes estimate and the exact no-slip motion (Eq. 6; both
    omega-independent lines, where they exist), the hybrid model (line) and MuJoCo (circles) from the report's
    sweeps ``cmps`` ({gait: {"analytic": [point dicts], "mujoco": [...]}}, omega sweeps; ``engine_sweeps`` makes
    them from the report's comparisons and circle study). None when no gait of ``rows`` has a sweep."""
    gaits = [r for r in rows if r["gait"] in cmps]
    if not gaits:
        return None
    fig, axs = subplots(1, len(gaits), figsize=(4.6 * len(gaits), 3.8), squeeze=False)
    for ax, r in zip(axs[0], gaits):
        sweeps = cmps[r["gait"]]
        for side, style, label in (("analytic", "-", "hybrid model"), ("mujoco", "o", "MuJoCo")):
            ok = sorted((p["omega"], p["delta_d_over_l"]) for p in sweeps[side]
                         if p.get("converged") and not p.get("error") and p.get("delta_d_over_l") is not None)
            ax.plot([w for w, _ in ok], [d for _, d in ok], style, ms=4,
                    mfc="none" if side == "mujoco" else None, label=label,
                    color="k" if side == "analytic" else "tab:orange")
        st, ns = r["stokes"], r["no_slip"]
        if ns is not None:
            ax.axhline(ns.delta_d_over_l, color="tab:blue", lw=1.2, label="no slip (Eq. 6, exact)")
        if not st.crosses_singular:
            ax.axhline(math.hypot(st.delta_x_over_l, st.delta_y_over_l), color="tab:green", ls="--", lw=1.2,
                       label="Stokes estimate")
        ax.set(xlabel="omega [rad/s]", ylabel="Delta d / l", title=r["gait"]
               + (" (crosses the singular set)" if r["crosses_singular"] else ""))
        ax.legend(fontsize=7)
    return save_figure(fig, path)


def engine_sweeps(cmps: dict, circle_study: dict | None) -> dict:
    """{gait: {"analytic": [...], "mujoco": [...]}} of the paper gaits' omega sweeps: the comparisons' points
    (agreement.json) and the circle study's two sweeps."""
    out = {}
    for g, c in cmps.items():
        if g in PAPER_GAITS and c.get("param") == "omega":
            out[g] = {side: [dict(p[side], omega=p["omega"]) for p in c["points"]] for side in ("analytic", "mujoco")}
    if circle_study is not None:
        out["circle"] = {"analytic": circle_study["hybrid"], "mujoco": circle_study["mujoco"]}
    return out


def gait_rows(robot, frame=None) -> list[dict]:
    """Per paper gait: Stokes estimate and exact no-slip motion, body and minimum-perturbation frames (``frame``:
    the shifted circle's, reused for it)."""
    rows = []
    for name in PAPER_GAITS:
        g = preset_gait(name, 1.0)
        r = geo.analyse_gait(robot, g, frame=frame if name == "shifted-circle" else None)
        row = {"gait": name, "crosses_singular": r.crosses_singular, "stokes": r.stokes, "no_slip": r.no_slip,
               "no_slip_error": r.no_slip_error, "stokes_min": r.stokes_min, "no_slip_min": r.no_slip_min,
               "crossings": r.stokes.crossings}
        rows.append(row)
    return rows


def hybrid_departure(robot, gait_name: str, no_slip_dd: float, omegas) -> dict:
    """The hybrid model's Delta d / l at ``omegas`` (snake_mj.studies.engines.run_periodic, analytic engine) and the
    first frequency where |Delta d_hybrid / Delta d_no-slip - 1| reaches DEPARTURE, by brentq between the first two
    grid points that bracket it (None when no bracket is found on the grid)."""
    from snake_mj.studies.engines import run_periodic

    base = preset_gait(gait_name, 1.0)
    cache: dict[float, float] = {}
    slip: dict[float, float] = {}

    def dd(w: float) -> float:
        if w not in cache:
            m = run_periodic("analytic", robot, base.with_omega(w)).metrics
            cache[w], slip[w] = float(m.delta_d_over_l), float(max(m.slip_percent))
        return cache[w]

    def f(w: float) -> float:
        return abs(dd(w) / no_slip_dd - 1.0) - DEPARTURE

    pts = [(float(w), dd(float(w))) for w in omegas]
    root = None
    for (w0, _), (w1, _) in zip(pts, pts[1:]):
        if f(w0) < 0 <= f(w1):
            root = float(brentq(f, w0, w1, xtol=1e-4))
            break
    stays = root is not None and all(f(w) >= 0 for w, _ in pts if w > root)
    return {"points": pts, "stays_departed": stays, "slip_percent": [slip[w] for w, _ in pts], "omega_departure": root,
            "delta_d_at_departure": None if root is None else dd(root), "evaluations": len(cache)}


def _singular_lines(ax, robot) -> None:
    curves = singular_curves(robot.h / robot.l)
    xs = np.concatenate([np.r_[p1, np.nan] for p1, _ in curves])
    ys = np.concatenate([np.r_[p2, np.nan] for _, p2 in curves])
    ax.plot(xs, ys, color="red", lw=1.2, label="singular: det W_b = 0 (Eq. 7)")


def _loop_xy(gait, n: int = 400) -> np.ndarray:
    return np.asarray(gait.shape(np.linspace(0.0, gait.period, n))[0])


def design_figure(path: Path, robot, opt: design.OptimalLoop, n: int = 121) -> tuple[Path, dict]:
    """Two panels over the curvature map D_x / l: (a) the circle's and the ellipse's crossings of the singular set
    (analytic.geometry.singular_crossings), each marked with whether Eq. 8's range condition holds there; (b) the
    curvature-optimal loop ``opt`` with its amplitude bound, its clearance contour and the shifted circle. Returns
    (path, {gait name: crossings})."""
    lim = 1.25 * opt.phi_max
    grids = []
    for half in (math.pi, lim):  # (a) the whole square, (b) the bound's neighbourhood, each at n x n
        ax1d = np.linspace(-half, half, n)
        P = np.stack(np.meshgrid(ax1d, ax1d), axis=-1)
        D, _, det = geo.curvature_field(robot, P)
        grids.append((P, D[..., 0] / robot.length_scale, np.abs(det) / (robot.h + robot.l)))
    # colour scale from the shapes away from the singular line (D ~ 1/det^2 dominates any percentile near it)
    far = np.concatenate([d[(rel >= 0.3) & np.isfinite(d)] for _, d, rel in grids])
    cap = float(np.percentile(np.abs(far), 98)) if far.size else 1.0
    crossings = {name: geo.singular_crossings(robot, preset_gait(name, 1.0)) for name in ("circle", "ellipse")}
    fig, axes = subplots(1, 2, figsize=(14, 6.2))
    for ax, (P, d, _) in zip(axes, grids):
        im = ax.imshow(np.clip(d, -cap, cap), origin="lower", extent=_extent(P), cmap="RdBu_r", vmin=-cap, vmax=cap,
                       interpolation="nearest")
        _singular_lines(ax, robot)
        ax.set_xlabel("phi1 [rad]")
        ax.set_ylabel("phi2 [rad]")
        ax.set_aspect("equal")
    fig.colorbar(im, ax=list(axes), shrink=0.8).set_label(f"D_x [l / rad^2] (clipped at +-{cap:.3g})")
    P, _, rel = grids[1]
    ax = axes[0]
    for name, marker in (("circle", "o"), ("ellipse", "X")):
        col, ls = GAIT_STYLES[name]
        q = _loop_xy(preset_gait(name, 1.0))
        ax.plot(q[0], q[1], color=col, ls=ls, lw=1.6, label=name)
        for k, c in enumerate(crossings[name]):
            lab = f"{name} crosses: Eq. 8 " + ("holds (finite no-slip motion)" if c.bounded else
                                               "fails (unbounded no-slip motion: stick-slip takes over)")
            ax.plot(c.phi1, c.phi2, marker, color=col, ms=10, mec="k", label=lab if k == 0 else None)
            ax.annotate("Eq. 8 holds" if c.bounded else "Eq. 8 fails", (c.phi1, c.phi2),
                        xytext=(10, -14) if c.bounded else (-72, 6), textcoords="offset points", fontsize=8, color="k")
    ax.set_xlim(-math.pi, math.pi)
    ax.set_ylim(-math.pi, math.pi)
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title("(a) singular gaits: where the circle and the ellipse cross det W_b = 0", fontsize=9)
    ax = axes[1]
    pm, c = opt.phi_max, opt.clearance
    ax.plot([-pm, pm, pm, -pm, -pm], [-pm, -pm, pm, pm, -pm], color="0.3", ls="--", lw=1,
            label=f"bound |phi_j| <= {pm:.4g} rad")
    ax.contour(P[..., 0], P[..., 1], rel, levels=[c], colors="tab:orange",
               linewidths=0.8, linestyles=":")
    ax.plot([], [], color="tab:orange", ls=":", lw=0.8, label=f"clearance |det W_b| / (h + l) = {c:.3g}")
    q = _loop_xy(design.reference_gait(pm))
    ax.plot(q[0], q[1], color="k", lw=1.6,
            label=f"shifted circle: no-slip Dd/l {opt.reference_no_slip.delta_d_over_l:.3f}")
    q = _loop_xy(opt.gait)
    ax.plot(q[0], q[1], color="tab:orange", lw=2.4,
            label=f"curvature-optimal: no-slip Dd/l {opt.no_slip.delta_d_over_l:.3f}")
    q0 = opt.gait.shape(0.0)[0]
    ax.plot(q0[0], q0[1], "o", color="tab:orange", ms=5)
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title("(b) the curvature-optimal first-order loop within the bound", fontsize=9)
    fig.suptitle("Constraint curvature D_x (body frame) with the singular curves: singular crossings and the "
                 "geometric optimum", fontsize=10)
    import matplotlib.pyplot as plt

    path = Path(path)
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path, crossings


def design_survival(robot, opt: design.OptimalLoop, omegas=DESIGN_OMEGAS) -> list[dict]:
    """The optimum's and the shifted circle's (scaled to the same bound) Delta d / l and most slipping wheel
    [% of T] through the hybrid model (snake_mj.studies.engines.run_periodic, analytic engine) at ``omegas``."""
    from snake_mj.studies.engines import run_periodic

    rows = []
    for w in omegas:
        a = run_periodic("analytic", robot, opt.gait.with_omega(float(w))).metrics
        b = run_periodic("analytic", robot, design.reference_gait(opt.phi_max, float(w))).metrics
        rows.append({"omega": float(w), "opt": float(a.delta_d_over_l), "opt_slip": float(max(a.slip_percent)),
                     "ref": float(b.delta_d_over_l), "ref_slip": float(max(b.slip_percent))})
    return rows


def _ws(ws: list[float]) -> str:
    return ", ".join(f"{w:g}" for w in ws)


def survival_sentence(opt: design.OptimalLoop, rows: list[dict]) -> str:
    """One sentence, from the numbers, on how much of the geometric optimum survives friction."""
    ns_o, ns_r = opt.no_slip.delta_d_over_l, opt.reference_no_slip.delta_d_over_l
    ratio = [r["opt"] / ns_o for r in rows]
    ahead = [r["omega"] for r in rows if r["opt"] > r["ref"]]
    behind = [r["omega"] for r in rows if r["opt"] <= r["ref"]]
    k = int(np.argmin(ratio))
    worst = rows[k]
    stick = [r["omega"] for r in rows if r["opt_slip"] == 0.0]
    txt = (f"Without slip the curvature-optimal loop moves {100 * opt.gain:.1f} % farther than the shifted circle"
           + (f" (and the hybrid model reproduces that at omega = {_ws(stick)} rad/s, where no wheel slips)"
              if stick else "")
           + f"; through the hybrid model it keeps {100 * min(ratio):.0f} to {100 * max(ratio):.0f} % of its "
           f"no-slip Delta d (its magnitude) on omega = {_ws([r['omega'] for r in rows])} rad/s, ")
    if ahead and behind:
        txt += f"stays ahead of the shifted circle at omega = {_ws(ahead)} rad/s and falls behind it at {_ws(behind)}"
    elif ahead:
        txt += "and stays ahead of the shifted circle at every one of them"
    else:
        txt += "and falls behind the shifted circle at every one of them"
    txt += (f"; its worst is omega = {worst['omega']:g} rad/s, Delta d / l = {worst['opt']:.4f} "
            f"({100 * ratio[k]:.0f} % of its no-slip value) against the shifted circle's {worst['ref']:.4f} "
            f"({100 * worst['ref'] / ns_r:.0f} % of its own).")
    return txt


def design_blocks(out_dir: Path, robot, hybrid: bool, omegas=DESIGN_OMEGAS) -> list[tuple]:
    """The blocks of the subsection "Geometric gait design" (module docstring)."""
    opt = design.cached_optimal_loop(robot)
    path, crossings = design_figure(Path(out_dir) / "figures" / "geometry_design.png", robot, opt)
    p = opt.params
    spread = max(opt.no_slip.delta_d_over_l - s.delta_d_over_l for s in opt.starts if s.feasible)
    st = opt.stokes
    blocks: list[tuple] = [("h3", "Geometric gait design")]
    active = [name for name, on in (("the amplitude box", opt.extent >= opt.phi_max * (1 - 1e-6)),
                                    ("the clearance contour", opt.loop_clearance <= opt.clearance * (1 + 1e-3))) if on]
    blocks.append(("p", "The no-slip loop of largest displacement per cycle (analytic.geometry_design): among "
                   "first-order loops phi1 = alpha1 + beta1 sin(omega t), phi2 = alpha2 + beta2 sin(omega t + psi) "
                   f"(Eq. 9 is psi = pi/2) within |phi_j(t)| <= {opt.phi_max:.4f} rad (the shifted circle's extent) "
                   f"and at least the shifted circle's clearance |det W_b| / (h + l) >= {opt.clearance:.4f} from the "
                   f"singular set, SLSQP maximises the exact no-slip Delta d / l (Eq. 6) from {len(opt.starts)} "
                   f"deterministic starts, which all end within {spread:.1e} of the best. The optimum: alpha = "
                   f"({p[0]:.4f}, {p[1]:.4f}), beta = ({p[2]:.4f}, {p[3]:.4f}) rad, psi = {p[4]:.4f} rad; no-slip "
                   f"Delta d / l = {opt.no_slip.delta_d_over_l:.4f} against the shifted circle's "
                   f"{opt.reference_no_slip.delta_d_over_l:.4f} ({100 * opt.gain:+.1f} %), Delta theta = "
                   f"{opt.no_slip.delta_theta:.2e} rad; its Stokes estimate is Delta d / l = "
                   f"{math.hypot(st.delta_x_over_l, st.delta_y_over_l):.4f}. "
                   + (f"It touches {' and '.join(active)}. " if active else "Neither bound is active. ")
                   + "A loop may not come arbitrarily close to the singular line: A ~ 1 / det W_b, and the no-slip "
                   "motion grows without bound as a loop runs closer along it, where Eq. 8 fails (docs/geometry.md)."))
    cap = ("Left: the circle's and the ellipse's crossings of the singular line, marked with Eq. 8's range condition "
           "(analytic.geometry.singular_crossings): " + "; ".join(
               f"{name} at phi1 = phi2 = " + ", ".join(f"{c.phi1:.4f}" for c in cr) + " rad, Eq. 8 "
               + ("holds (residual " if all(c.bounded for c in cr) else "fails (residual ")
               + ", ".join(f"{c.range_residual:.1e}" for c in cr) + ")" for name, cr in crossings.items())
           + " - where it holds the no-slip motion stays finite (the circle), where it fails the no-slip body "
           "velocity is unbounded and only stick-slip (the hybrid model) gives the motion (the ellipse). Right: "
           "the curvature-optimal loop within its amplitude box and clearance contour, beside the shifted circle.")
    blocks.append(("img", path, cap))
    if hybrid:
        rows = design_survival(robot, opt, omegas)
        ns_o, ns_r = opt.no_slip.delta_d_over_l, opt.reference_no_slip.delta_d_over_l
        blocks.append(("table", ["omega [rad/s]", "optimal: hybrid Dd/l", "optimal: % of no-slip",
                                 "optimal: most slipping wheel [% of T]", "shifted circle: hybrid Dd/l",
                                 "shifted circle: % of no-slip", "shifted circle: most slipping wheel [% of T]"],
                       [[f"{r['omega']:g}", f"{r['opt']:.4f}", f"{100 * r['opt'] / ns_o:.1f}", f"{r['opt_slip']:.1f}",
                         f"{r['ref']:.4f}", f"{100 * r['ref'] / ns_r:.1f}", f"{r['ref_slip']:.1f}"] for r in rows]))
        blocks.append(("p", survival_sentence(opt, rows)))
    return blocks


def _fmt(v, spec: str = ".4f") -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def geometry_section(out_dir: Path, robot, omegas=(1.0, 2.0, 3.0, 4.0, 5.0, 6.0), hybrid: bool = True,
                     doc=None, design_omegas=DESIGN_OMEGAS, design: bool = True, cmps: dict | None = None) -> str:
    """Draw the figures into out_dir/figures and return the Markdown of "## The geometric view". With ``doc`` (a
    snake_mj.report.document.Document) the same heading, paragraphs, tables and images are appended to it too.
    ``hybrid``: add the hybrid model's Delta d against ``omegas`` and the 5 % departure frequency (shifted circle),
    and the design subsection's table of the optimum and the shifted circle against ``design_omegas``.
    ``design``: the geometric gait design subsection at all (the report's tiny grid leaves it out: its optimisation
    is tested on its own, tests/test_geometry_design.py). ``cmps``: the report's comparison sweeps; with them, the
    geometric predictions, the hybrid model and MuJoCo against omega per gait, and (with ``hybrid``) the circle
    gait's 5 % departure frequency too."""
    out_dir = Path(out_dir)
    frame = geo.gait_frame(robot, preset_gait("shifted-circle", 1.0))
    figs = geometry_figures(out_dir / "figures", robot, frame=frame)
    rows = gait_rows(robot, frame)
    blocks: list[tuple] = [("h", "The geometric view")]
    blocks.append(("p", "With all three wheels sticking the snake is a kinematic system (Eq. 6): its body velocity "
                   "in its own frame is xi = -A(phi) phidot, with the local connection A = W_b^-1 W_s of the no-slip "
                   "constraints (Eq. 4-5) at theta = 0 (Hatton & Choset 2011)."))
    blocks.append(("p", "The net motion of a gait is then "
                   "geometric - independent of omega - and, to second order in the gait's size, the integral over "
                   "the enclosed area of the constraint curvature D = -dA + [A_1, A_2] (Stokes' theorem plus the "
                   "Lie bracket of SE(2)); the rotation is exact. Both diverge on the singular curves of Eq. 7, "
                   "so a loop that crosses or encloses them has no Stokes estimate (docs/geometry.md)."))
    blocks.append(("img", figs["connection_body"], "Local connection in the body frame: see how its magnitude "
                   "grows without bound towards the red singular curves, which the circle and ellipse cross and the "
                   "shifted circle avoids; the y row vanishes (the middle wheel is at the frame's origin)."))
    blocks.append(("img", figs["curvature_body"], "Constraint curvature in the body frame: the colour under a "
                   "loop, summed with the loop's orientation (Eq. 9 loops with beta > 0 run clockwise), is its net "
                   "motion. D_x and D_y are symmetric and D_theta antisymmetric about the line phi2 = -phi1 (the "
                   "front-back reversal of the chain), so a loop centred on that line, like the shifted circle, "
                   "does not turn."))
    blocks.append(("details", "The same in the minimum-perturbation frame"))
    blocks.append(("img", figs["connection_min"], "Local connection in the minimum-perturbation frame around the "
                   f"shifted circle: the integral of |A|^2 over the square falls from {frame.cost_body:.3g} to "
                   f"{frame.cost_new:.3g} (translations in units of l)."))
    blocks.append(("img", figs["curvature_min"], "Constraint curvature in the minimum-perturbation frame."))
    blocks.append(("/details",))
    l_rows = []
    for r in rows:
        st, ns = r["stokes"], r["no_slip"]
        dd_st = math.hypot(st.delta_x_over_l, st.delta_y_over_l) if not st.crosses_singular else None
        l_rows.append([r["gait"], "yes" if r["crosses_singular"] else "no",
                       _fmt(None if st.crosses_singular else st.delta_x_over_l),
                       _fmt(None if st.crosses_singular else st.delta_y_over_l),
                       _fmt(None if st.crosses_singular else st.delta_theta), _fmt(dd_st),
                       _fmt(ns.delta_x_over_l if ns else None), _fmt(ns.delta_y_over_l if ns else None),
                       _fmt(ns.delta_theta if ns else None), _fmt(ns.delta_d_over_l if ns else None)])
    blocks.append(("table", ["gait", "crosses singular", "Stokes Dx/l", "Stokes Dy/l", "Stokes Dtheta",
                             "Stokes Dd/l", "no-slip Dx/l", "no-slip Dy/l", "no-slip Dtheta", "no-slip Dd/l"],
                   l_rows))
    notes = []
    for r in rows:
        st, ns = r["stokes"], r["no_slip"]
        if st.crosses_singular:
            kinds = ", ".join(f"t = {c.t:.4g} s at phi1 = phi2 = {c.phi1:.4g} rad "
                              f"({'Eq. 8 holds' if c.bounded else 'Eq. 8 fails'})" if abs(c.phi1 - c.phi2) < 1e-9
                              else f"t = {c.t:.4g} s ({'Eq. 8 holds' if c.bounded else 'Eq. 8 fails'})"
                              for c in r["crossings"])
            tail = (f"the no-slip motion is finite (Delta d / l = {ns.delta_d_over_l:.4f})" if ns else
                    "the no-slip body velocity is unbounded, so there is no no-slip motion to compare")
            notes.append(f"{r['gait']}: crosses the singular set at {kinds}; no Stokes estimate, and {tail}.")
        elif ns is not None:
            err = math.hypot(st.delta_x_over_l - ns.log[0], st.delta_y_over_l - ns.log[1])
            sm, nm = r["stokes_min"], r["no_slip_min"]
            err_m = math.hypot(sm.delta_x_over_l - nm.log[0], sm.delta_y_over_l - nm.log[1])
            notes.append(f"{r['gait']}: the Stokes estimate of the translation misses the exact no-slip motion "
                         f"(exponential coordinates) by {err:.4f} l in the body frame and by {err_m:.2g} l in the "
                         f"minimum-perturbation frame ({err / err_m:.3g} times less); Delta theta agrees to "
                         f"{abs(st.delta_theta - ns.delta_theta):.1e} rad (exact by Stokes).")
    blocks.append(("ul", notes))
    eng_fig = engines_figure(rows, cmps, out_dir / "figures" / "geometry_vs_engines.png") if cmps else None
    if eng_fig is not None:
        blocks.append(("img", eng_fig, "Where friction breaks the geometric prediction: Delta d / l against omega, the "
                       "omega-independent geometric values (blue: exact no-slip motion; green dashed: Stokes estimate, "
                       "where the loop avoids the singular set) beside the hybrid model (black) and MuJoCo "
                       "(orange): they agree until the wheels start to slip. The ellipse has neither (its no-slip "
                       "motion is unbounded: Eq. 8 fails at its crossings)."))
        circle = next((r for r in rows if r["gait"] == "circle" and r["no_slip"] is not None), None)
        if hybrid and circle is not None:
            dep_c = hybrid_departure(robot, "circle", circle["no_slip"].delta_d_over_l, (4.0, 5.0, 5.5, 6.0, 7.0))
            if dep_c["omega_departure"] is not None:
                blocks.append(("p", f"The circle gait keeps its exact no-slip Delta d / l = "
                               f"{circle['no_slip'].delta_d_over_l:.4f} through its singular crossings (Eq. 8 holds) "
                               f"and departs from it by {100 * DEPARTURE:g} % at omega = "
                               f"{dep_c['omega_departure']:.3f} rad/s (brentq, {dep_c['evaluations']} orbits), "
                               "above its slip onset (the circle gait's section): the geometric view fails once the "
                               "stick-slip "
                               "dynamics has begun, as it should."))
    if hybrid:
        ns_sc = rows[0]["no_slip"]
        dep = hybrid_departure(robot, "shifted-circle", ns_sc.delta_d_over_l, omegas)
        blocks.append(("table", ["omega [rad/s]", "hybrid Delta d / l", "no-slip Delta d / l", "difference [%]",
                                 "hybrid: most slipping wheel [% of T]"],
                       [[f"{w:g}", f"{d:.4f}", f"{ns_sc.delta_d_over_l:.4f}",
                         f"{100 * (d / ns_sc.delta_d_over_l - 1):+.2f}", f"{sl:.1f}"]
                        for (w, d), sl in zip(dep["points"], dep["slip_percent"])]))
        if dep["omega_departure"] is None:
            txt = (f"On omega = {', '.join(f'{w:g}' for w, _ in dep['points'])} rad/s the hybrid model's Delta d of "
                   f"the shifted circle never departs from the no-slip value by {100 * DEPARTURE:g} % after agreeing "
                   "within it, so no departure frequency is located.")
        else:
            w0, s0 = dep["points"][0][0], dep["slip_percent"][0]
            txt = (f"The hybrid model (analytic engine, periodic orbit) follows the geometric (no-slip) prediction "
                   f"Delta d / l = {ns_sc.delta_d_over_l:.4f} of the shifted circle at low frequency (at omega = "
                   f"{w0:g} rad/s its most slipping wheel slips {s0:.1f} % of the period); it departs from it by "
                   f"{100 * DEPARTURE:g} % at omega = "
                   f"{dep['omega_departure']:.3f} rad/s (brentq, {dep['evaluations']} periodic orbits), where Delta "
                   f"d / l = {dep['delta_d_at_departure']:.4f}" + (
                       f"; at every grid frequency above it the departure exceeds {100 * DEPARTURE:g} %: there the "
                       "geometric view no longer predicts the motion." if dep["stays_departed"] else
                       f"; above it the difference falls below {100 * DEPARTURE:g} % again at some grid frequency."))
        blocks.append(("p", txt))
    if design:
        blocks += design_blocks(out_dir, robot, hybrid, design_omegas)
    md = _markdown(blocks, out_dir)
    if doc is not None:
        for b in blocks:
            if b[0] == "h":
                doc.heading(b[1])
            elif b[0] == "h3":
                doc.heading(b[1], level=3)
            elif b[0] == "p":
                doc.para(b[1])
            elif b[0] == "ul":
                doc.bullets(b[1])
            elif b[0] == "table":
                doc.table(b[1], b[2])
            elif b[0] == "img":
                doc.image(b[1], b[2])
            elif b[0] in ("details", "/details"):
                doc.blocks.append(b)  # the Document's own fold: <details> in both of its writers
    return md


def _markdown(blocks: list[tuple], base: Path) -> str:
    out = []
    for b in blocks:
        if b[0] == "h":
            out += [f"## {b[1]}", ""]
        elif b[0] == "h3":
            out += [f"### {b[1]}", ""]
        elif b[0] == "p":
            out += [b[1], ""]
        elif b[0] == "ul":
            out += [f"- {x}" for x in b[1]] + [""]
        elif b[0] == "table":
            out += ["| " + " | ".join(b[1]) + " |", "|" + "---|" * len(b[1])]
            out += ["| " + " | ".join(str(c) for c in r) + " |" for r in b[2]] + [""]
        elif b[0] == "img":
            rel = Path(b[1]).resolve().relative_to(base.resolve()).as_posix()
            out += [f"![{b[2]}]({rel})", "", f"*{b[2]}*", ""]
        elif b[0] == "details":
            out += [f"<details><summary>{b[1]}</summary>", ""]
        elif b[0] == "/details":
            out += ["</details>", ""]
    return "\n".join(out)
