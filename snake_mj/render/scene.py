"""Offscreen frames of the snake: MuJoCo physics, analytic playback, or both side by side, on one scene.

Every pane is a kinematic replay of a Trajectory in models/snake.xml: the joints x, y, theta,
phi_1 .. phi_{N-1} take the sampled q (paper coordinates, Section 2), mj_forward places the bodies, and
MuJoCo's OpenGL renderer draws them. So the "MuJoCo physics" pane shows a recorded
snake_mj.mujoco_engine.sim run and the "analytic" pane the hybrid model's solution (Sections 4-5), on one
scene, one camera and one clock: the two robots move together or visibly apart.

Overlays:
  - the path of r0 (the middle link's centre) up to the frame time, a dark line on the floor;
  - an arrow at each wheel while it slips (Eq. 18-19), along sign(v_i) u_i (v_i of Eq. 3, u_i of
    Eq. 2); wheel 0 red, wheel 1 blue, wheel 2 green (WHEEL_RGBA for longer chains);
  - a floor grid (0.1 m) and a text box: pane label, time, omega.
The path, arrows and grid are MuJoCo user geoms in the scene (mjv_initGeom / mjv_connector), not
image-space drawing: they are projected by the same camera, occluded by the robot where they
should be, and need no camera maths here. Text is drawn with MuJoCo's own font (mjr_overlay)
into the same framebuffer before it is read back: no extra dependency, no per-pixel Python.

GL backend: MUJOCO_GL is read once, when ``mujoco`` is first imported
(mujoco/rendering/classic/gl_context.py), and the model code imports mujoco long before a video
is asked for. So instead of ``mujoco.Renderer`` (whose context class is frozen at import time),
this module picks a backend with :func:`choose_gl_backend` and creates that backend's GLContext
(mujoco.egl / mujoco.osmesa / mujoco.glfw) and an MjrContext itself. That also lets one
framebuffer hold two viewports (side-by-side mode) and carry the text overlay.
"""


from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from analytic.kinematics import lateral_directions, wheel_positions
from analytic.robot import Robot
from analytic.trajectory import Trajectory
from analytic.validation import require_positive
from snake_mj.render.gl import INSTALL_HINT, RenderBackendError, choose_gl_backend, gl_context_class

MODES = ("mujoco", "analytic", "side-by-side")
#: Slip-arrow colour of wheel i (RGBA): wheel 0 red, wheel 1 blue, wheel 2 green, then for longer chains
#: orange, purple, cyan, brown, grey.
WHEEL_RGBA = ((0.9, 0.1, 0.1, 1.0), (0.1, 0.3, 0.95, 1.0), (0.1, 0.7, 0.2, 1.0), (0.95, 0.55, 0.05, 1.0),
              (0.55, 0.2, 0.75, 1.0), (0.1, 0.75, 0.8, 1.0), (0.5, 0.3, 0.15, 1.0), (0.35, 0.35, 0.35, 1.0))
WHEEL_COLOUR_NAMES = ("red", "blue", "green", "orange", "purple", "cyan", "brown", "grey")
PANE_LABELS = {"mujoco": "MuJoCo physics", "analytic": "analytic (hybrid model)"}

_TRACE_Z = 0.002       # path and grid height above the floor [m] (no z-fighting with the plane)
_ARROW_Z = 0.03        # slip arrows float above the links [m]
_GRID_STEP = 0.1       # floor grid spacing [m]
_MAX_TRACE = 1500      # path segments per pane at most (decimated beyond)
_MAX_GRID = 120        # grid lines at most
_V_EPS = 1e-6          # |v_i| [m/s] below which the slip direction comes from the friction force



# -- pure helpers: time grid, sampling, slip arrows, camera -----------------------------------------


def frame_times(t0: float, t1: float, fps: float) -> np.ndarray:
    """Real-time frame clock: t0, t0 + 1/fps, ... up to t1 (inclusive within a tolerance)."""
    require_positive("fps", fps)
    if not t1 >= t0:
        raise ValueError(f"need t1 >= t0, got [{t0}, {t1}]")
    n = int(math.floor((t1 - t0) * fps + 1e-9)) + 1
    return t0 + np.arange(n) / fps


@dataclass(frozen=True)
class Samples:
    """A Trajectory at frame times: q interpolated; slip data from the sample whose interval holds t.

    q: (F, 5); slipping: (F, 3) bool; slip_velocity, lam: (F, 3).
    """

    t: np.ndarray
    q: np.ndarray
    slipping: np.ndarray
    slip_velocity: np.ndarray
    lam: np.ndarray


def sample_trajectory(traj: Trajectory, times: np.ndarray) -> Samples:
    """Sample ``traj`` at ``times`` (clamped to its span).

    q is linearly interpolated (continuous). Flags are piecewise constant with sample k's value on
    [t_k, t_k+1) (the Trajectory convention), so the sample taken is the last with t_k <= t: at a
    duplicated event time that is the post-event side.
    """
    times = np.asarray(times, dtype=float)
    q = np.column_stack([np.interp(times, traj.t, traj.q[:, j]) for j in range(5)])
    k = np.clip(np.searchsorted(traj.t, times, side="right") - 1, 0, len(traj.t) - 1)
    return Samples(times, q, traj.slipping[k].astype(bool), traj.slip_velocity[k], traj.lam[k])


@dataclass(frozen=True)
class SlipArrow:
    """An arrow at a slipping wheel: its index, its position r_i (2,) and unit slip direction (2,)."""

    wheel: int
    start: np.ndarray
    direction: np.ndarray


def slip_arrows(q: np.ndarray, slipping: np.ndarray, slip_velocity: np.ndarray, lam: np.ndarray,
                robot: Robot) -> list[SlipArrow]:
    """Arrows for the wheels that slip at one sample: direction sign(v_i) u_i (Eq. 2-3).

    Right at a slip onset v_i is still ~0; kinetic friction then opposes the coming slip, so the
    direction is -sign(lambda_i) u_i. A slipping wheel with neither sign defined gets no arrow.
    """
    pos, u = wheel_positions(q, robot), lateral_directions(q, robot)
    out = []
    for i in range(robot.n_links):
        if not slipping[i]:
            continue
        s = np.sign(slip_velocity[i]) if abs(slip_velocity[i]) > _V_EPS else -np.sign(lam[i])
        if s != 0:
            out.append(SlipArrow(i, pos[i], s * u[i]))
    return out


@dataclass(frozen=True)
class CameraPose:
    """A free camera: look-at point (3,), distance [m], azimuth and elevation [deg]."""

    lookat: np.ndarray
    distance: float
    azimuth: float = 90.0     # looking along +y: world x to the right of the image
    elevation: float = -60.0  # from above, at an angle


def _fit_distance(radius: float, aspect: float, fovy_deg: float) -> float:
    """Distance at which a sphere of ``radius`` fills the narrower field of view."""
    half_y = math.radians(fovy_deg) / 2.0
    half = min(half_y, math.atan(math.tan(half_y) * aspect))
    return radius / math.sin(half)


def camera_poses(points: np.ndarray, aspect: float, fovy_deg: float, *, mode: str = "fit",
                 follow: np.ndarray | None = None, span: float = 0.0) -> list[CameraPose] | CameraPose:
    """Camera(s) that show the robot.

    fit: one fixed camera on the bounding box of ``points`` (M, 2): every wheel position of the run,
         so the whole path and the robot stay in view.
    follow: one camera per row of ``follow`` (F, 2): look-at points (the period-averaged r0, so the
         view does not shake at the gait frequency), framing a disc of diameter ``span`` (the robot).
    """
    if mode == "fit":
        lo, hi = points.min(axis=0), points.max(axis=0)
        centre = np.r_[(lo + hi) / 2.0, 0.0]
        radius = 0.5 * float(np.hypot(*(hi - lo))) + 0.05
        return CameraPose(centre, _fit_distance(radius, aspect, fovy_deg))
    if mode == "follow":
        if follow is None:
            raise ValueError("camera mode 'follow' needs look-at points")
        d = _fit_distance(0.5 * span + 0.1, aspect, fovy_deg)
        return [CameraPose(np.r_[p, 0.0], d) for p in follow]
    raise ValueError(f"unknown camera mode {mode!r}; choose 'fit' or 'follow'")


def _moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average along axis 0, edges held (for a steady follow camera)."""
    if window <= 1:
        return x
    from scipy.ndimage import uniform_filter1d

    return uniform_filter1d(x, size=window, axis=0, mode="nearest")


def _trace_points(traj: Trajectory, t0: float, t1: float, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """r0 on a grid ~4 points per frame (capped): the path drawn so far, finer than the frame clock."""
    n = int(min(_MAX_TRACE, max(2, 4 * n_frames)))
    t = np.linspace(t0, t1, n)
    return t, np.column_stack([np.interp(t, traj.t, traj.q[:, j]) for j in (0, 1)])


# -- the GL side ------------------------------------------------------------------------------------


#: The arguments mjv_initGeom gets for every decoration (mjv_connector then sets size, position and frame).
_ZERO3 = np.zeros(3)
_EYE9 = np.eye(3).ravel()


class OffscreenScene:
    """One GL context, MjrContext and MjvScene over a row of ``panes`` viewports of width x height."""

    def __init__(self, model, width: int, height: int, panes: int, backend: str, shadows: bool = False) -> None:
        import mujoco

        self.mj, self.model = mujoco, model
        self.width, self.height, self.panes = width, height, panes
        total = width * panes
        # The framebuffer must hold every pane; our own compiled copy of the model may be widened.
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, total)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        try:
            self.gl = gl_context_class(backend)(total, height)
            self.gl.make_current()
        except Exception as exc:  # any GL failure (missing library, no device) gets one clear message
            raise RenderBackendError(f"MUJOCO_GL={backend}: cannot create an OpenGL context ({exc}); "
                                     f"{INSTALL_HINT}") from exc
        scale = (mujoco.mjtFontScale.mjFONTSCALE_50 if height < 240 else
                 mujoco.mjtFontScale.mjFONTSCALE_100 if height < 600 else mujoco.mjtFontScale.mjFONTSCALE_150)
        try:
            self.con = mujoco.MjrContext(model, scale)
        except mujoco.FatalError as exc:  # e.g. a framebuffer beyond this GL's limit
            self.close()
            raise ValueError(f"MuJoCo cannot make a {total} x {height} px offscreen frame ({exc}): use a smaller "
                             "--width / --height") from None
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.con)
        self.scene = mujoco.MjvScene(model, maxgeom=model.ngeom + 2 * _MAX_GRID + 2 * _MAX_TRACE + 64)
        # Shadow maps cost ~5x the frame time on a software rasteriser (llvmpipe: 15 vs 85 fps at 640x480).
        self.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        self.option = mujoco.MjvOption()
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.full = mujoco.MjrRect(0, 0, total, height)
        self._rgb = np.empty((height, total, 3), dtype=np.uint8)

    def close(self) -> None:
        """Free the MjrContext, then the GL context (in that order, with the context current)."""
        if getattr(self, "con", None) is not None:
            self.gl.make_current()
            self.con.free()
            self.con = None
        if getattr(self, "gl", None) is not None:
            self.gl.free()
            self.gl = None

    def __enter__(self) -> OffscreenScene:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # Scene building.

    def _add(self, kind, rgba: np.ndarray, width: float, a: np.ndarray, b: np.ndarray) -> bool:
        """One connector geom from a to b (float64 (3,) arrays; rgba float32 (4,)); False when the scene is full."""
        scn = self.scene
        if scn.ngeom >= scn.maxgeom:
            return False  # full: drop decorations rather than fail a video
        g = scn.geoms[scn.ngeom]
        self.mj.mjv_initGeom(g, kind, _ZERO3, _ZERO3, _EYE9, rgba)
        self.mj.mjv_connector(g, kind, width, a, b)
        scn.ngeom += 1
        return True

    def add_polyline(self, xy: np.ndarray, rgba, px: float, z: float = _TRACE_Z) -> None:
        """A line through the points xy (N, 2) at height z; px is its width in pixels.

        The points are lifted to 3D once, not per segment: a video's traces and floor grid are ~600 segments a
        frame, and building each segment's arrays took 40 % of a video's time (cProfile)."""
        line, colour = self.mj.mjtGeom.mjGEOM_LINE, np.asarray(rgba, dtype=np.float32)
        xy = np.asarray(xy, dtype=float)
        pts = np.empty((len(xy), 3))
        pts[:, :2], pts[:, 2] = xy, z
        for k in range(len(pts) - 1):
            if not self._add(line, colour, px, pts[k], pts[k + 1]):
                return

    def add_arrow(self, start: np.ndarray, direction: np.ndarray, length: float, rgba) -> None:
        a = np.r_[np.asarray(start, float), _ARROW_Z]
        self._add(self.mj.mjtGeom.mjGEOM_ARROW, np.asarray(rgba, dtype=np.float32), 0.008, a,
                  a + np.r_[np.asarray(direction, float), 0.0] * length)

    def render_pane(self, index: int, data, pose: CameraPose, decorate, text: tuple[str, str],
                    legend: str = "") -> None:
        """Draw one pane: the model in ``data``, then ``decorate(self)``'s user geoms, then text."""
        mj, cam = self.mj, self.camera
        cam.lookat[:] = pose.lookat
        cam.distance, cam.azimuth, cam.elevation = pose.distance, pose.azimuth, pose.elevation
        mj.mjv_updateScene(self.model, data, self.option, None, cam, mj.mjtCatBit.mjCAT_ALL, self.scene)
        decorate(self)
        rect = mj.MjrRect(index * self.width, 0, self.width, self.height)
        mj.mjr_render(rect, self.scene, self.con)
        mj.mjr_overlay(mj.mjtFont.mjFONT_NORMAL, mj.mjtGridPos.mjGRID_TOPLEFT, rect, text[0], text[1], self.con)
        if legend:  # at the top: a browser draws its video controls over the bottom of the frame
            mj.mjr_overlay(mj.mjtFont.mjFONT_NORMAL, mj.mjtGridPos.mjGRID_TOPRIGHT, rect, legend, "", self.con)

    def read(self) -> np.ndarray:
        """The framebuffer as an (H, W, 3) uint8 image, top row first (a new array)."""
        self.mj.mjr_readPixels(self._rgb, None, self.full, self.con)
        return np.flipud(self._rgb).copy()


def _grid_lines(lo: np.ndarray, hi: np.ndarray) -> list[np.ndarray]:
    """Floor grid segments covering [lo, hi] (2,) on multiples of the grid step (coarsened if many)."""
    step = _GRID_STEP
    while (hi - lo).sum() / step > _MAX_GRID:
        step *= 2
    xs = np.arange(math.floor(lo[0] / step), math.ceil(hi[0] / step) + 1) * step
    ys = np.arange(math.floor(lo[1] / step), math.ceil(hi[1] / step) + 1) * step
    return ([np.array([[x, ys[0]], [x, ys[-1]]]) for x in xs]
            + [np.array([[xs[0], y], [xs[-1], y]]) for y in ys])


# -- frames and video -------------------------------------------------------------------------------


def render_frames(robot: Robot, panes: Sequence[tuple[str, Trajectory]], *, fps: float = 30.0,
                  width: int = 640, height: int = 480, t0: float | None = None, t1: float | None = None,
                  camera: str = "fit", backend: str | None = None, shadows: bool = False) -> Iterator[np.ndarray]:
    """Frames (H, W * len(panes), 3) uint8 of one or more trajectories replayed side by side, in real time.

    panes: (label, Trajectory) pairs, drawn left to right with one shared camera and clock.
    t0, t1: the time span (default: where all trajectories overlap); frames at t0 + k / fps.
    camera: "fit" (fixed, the whole path in view) or "follow" (tracks the period-averaged r0).
    backend: a MUJOCO_GL value (default: :func:`choose_gl_backend`). shadows: draw shadow maps (slow without a GPU).
    A generator: the GL context lives while it is iterated and is freed when it finishes or is closed.
    """
    from snake_mj.mujoco_engine.model import build_model  # noqa: I001 (first: it imports mujoco with SIGINT blocked)
    import mujoco

    if not panes:
        raise ValueError("render_frames needs at least one (label, Trajectory) pane")
    check_size(width, height)
    start = max(float(tr.t[0]) for _, tr in panes) if t0 is None else float(t0)
    end = min(float(tr.t[-1]) for _, tr in panes) if t1 is None else float(t1)
    times = frame_times(start, end, fps)
    samples = [sample_trajectory(tr, times) for _, tr in panes]
    traces = [_trace_points(tr, start, end, len(times)) for _, tr in panes]
    wheels = np.concatenate([np.concatenate([wheel_positions(q, robot) for q in s.q]) for s in samples])
    span = 4.0 / 3.0 * float(np.sum(robot.half_lengths))  # 2/3 of the chain's length: 2 (h + l) for the paper
    r0_avg = np.mean([s.q[:, :2] for s in samples], axis=0)
    period = panes[0][1].period
    follow = _moving_average(r0_avg, round(period * fps)) if camera == "follow" else None
    poses = camera_poses(wheels[:, :2], width / height, 45.0, mode=camera, follow=follow, span=span)
    pad = 3.0 * span if camera == "follow" else 0.3  # the grid must reach past the view's far edge
    grid = _grid_lines(wheels.min(axis=0) - pad, wheels.max(axis=0) + pad)
    omega = 2.0 * math.pi / period
    arrow_len = 0.8 * robot.l
    legend_text = "slip: " + ", ".join(f"wheel {i} {WHEEL_COLOUR_NAMES[i]}" for i in range(robot.n_links))

    backend = backend or choose_gl_backend()
    model = build_model(robot)
    floor = model.geom("floor").id
    model.geom_rgba[floor] = (0.55, 0.6, 0.65, 1.0)  # mid-tone floor: light lines and arrows stand out
    joints = ("x", "y", "theta") + tuple(f"phi{j}" for j in range(1, robot.n_links))
    qadr = np.array([model.joint(n).qposadr[0] for n in joints])
    datas = [mujoco.MjData(model) for _ in panes]
    with OffscreenScene(model, width, height, len(panes), backend, shadows) as scene:
        for f, t in enumerate(times):
            pose = poses[f] if isinstance(poses, list) else poses
            for p, ((label, _), s, (tt, xy), data) in enumerate(zip(panes, samples, traces, datas)):
                data.qpos[qadr] = s.q[f]
                mujoco.mj_forward(model, data)
                path = np.vstack([xy[tt < t], s.q[f, :2]])
                arrows = slip_arrows(s.q[f], s.slipping[f], s.slip_velocity[f], s.lam[f], robot)

                def decorate(sc: OffscreenScene, path=path, arrows=arrows) -> None:
                    for seg in grid:
                        sc.add_polyline(seg, (0.8, 0.83, 0.86, 1.0), 1.0, z=_TRACE_Z / 2)
                    sc.add_polyline(path, (0.05, 0.05, 0.05, 1.0), 2.0)
                    for a in arrows:
                        sc.add_arrow(a.start, a.direction, arrow_len, WHEEL_RGBA[a.wheel])

                text = (f"{label}\nt\nomega", f"\n{t:.2f} s\n{omega:.3g} rad/s")
                legend = legend_text if p == 0 else ""
                scene.render_pane(p, data, pose, decorate, text, legend)
            yield scene.read()


#: Largest side of a whole frame [px]: within every OpenGL's offscreen buffer we met (llvmpipe: 16384)
#: and H.264's largest level (8192 x 4320).
MAX_FRAME_PX = 8192


def check_size(width: int, height: int, panes: int = 1) -> None:
    # H.264 in yuv420p needs even sizes; refusing odd ones beats ffmpeg silently rescaling.
    for name, v in (("width", width), ("height", height)):
        if not isinstance(v, int) or v < 16 or v % 2:
            raise ValueError(f"{name} must be an even integer >= 16, got {v!r}")
    for name, v in (("width", width * panes), ("height", height)):
        if v > MAX_FRAME_PX:
            per = f" ({panes} panes of --width {width})" if name == "width" and panes > 1 else ""
            raise ValueError(f"--{name}: the frame would be {v:,} px {name}{per}; the limit is {MAX_FRAME_PX:,} px "
                             "per side (the MuJoCo offscreen buffer and H.264)")
