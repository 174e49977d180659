"""Offscreen MP4 video of the snake (frames from snake_mj.render.scene, H.264 through imageio-ffmpeg)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from analytic.gaits import AnyGait
from analytic.robot import Robot
from analytic.trajectory import Trajectory
from analytic.validation import require_positive
from snake_mj.render.gl import choose_gl_backend
from snake_mj.render.scene import MODES, PANE_LABELS, check_size, render_frames
from snake_mj.studies.store import artefact_ok, atomic_output, check_output_file


def default_trajectory(engine: str, robot: Robot, gait: AnyGait, periods: float) -> Trajectory:
    """``periods`` periods of ``gait`` from the paper's initial condition (Section 3), by either engine."""
    if engine == "mujoco":
        from snake_mj.mujoco_engine.sim import simulate

        return simulate(robot, gait, periods)
    if engine == "analytic":
        from analytic.hybrid import initial_state, simulate

        return simulate(robot, gait, 0.0, periods * gait.period, initial_state(robot, gait)).trajectory
    raise ValueError(f"unknown engine {engine!r}; choose 'mujoco' or 'analytic'")


MAX_SPEED = 100.0  # times real time: beyond it a period is a few frames
MAX_FRAMES = 20_000  # ~11 min of video at 30 fps: anything longer is almost surely a typo in omega


def render_video(robot: Robot, gait: AnyGait, periods: float, out_path: str | Path, *, mode: str = "mujoco",
                 fps: float = 30.0, width: int = 640, height: int = 480, mujoco_traj: Trajectory | None = None,
                 analytic_traj: Trajectory | None = None, camera: str = "fit", shadows: bool = False,
                 speed: float = 1.0) -> dict:
    """Write an H.264 MP4 of ``gait`` on ``robot`` for ``periods`` periods, played at ``speed`` times real time
    (1: real time; 0.25: four times slower, so a 0.63 s period at 10 rad/s lasts 2.5 s on screen).

    mode: "mujoco" (the physics run), "analytic" (the hybrid model replayed kinematically) or
        "side-by-side" (left MuJoCo, right analytic; the frame is 2 * width wide).
    width, height: size of one pane [px], even. fps: frames per second of the video; the simulation is sampled
        every speed / fps seconds.
    mujoco_traj, analytic_traj: precomputed runs to show (default: simulated here, from the
        paper's initial condition at t = 0); frames cover their overlap, at most ``periods`` periods.
    camera: "fit" or "follow", shadows: shadow maps on (see :func:`render_frames`).
    Returns {"path", "frames", "width", "height", "fps", "speed", "mode", "backend", "t0", "t1", "wall_s"}.
    """
    if mode not in MODES:
        raise ValueError(f"unknown render mode {mode!r}; choose one of {', '.join(MODES)}")
    if Path(out_path).suffix.lower() != ".mp4":
        raise ValueError(f"--out must name an .mp4 file, got {str(out_path)!r}")
    periods = require_positive("periods", periods)
    fps = require_positive("fps", fps)
    speed = require_positive("speed", speed)
    if speed > MAX_SPEED:
        raise ValueError(f"speed must be at most {MAX_SPEED:g} (times real time), got {speed:g}")
    sim_fps = fps / speed  # frames per second of simulated time
    engines = {"mujoco": ["mujoco"], "analytic": ["analytic"], "side-by-side": ["mujoco", "analytic"]}[mode]
    check_size(width, height, len(engines))
    out_path = check_output_file(out_path)
    n_frames = periods * gait.period * sim_fps
    if n_frames > MAX_FRAMES:
        raise ValueError(f"{periods:g} periods at omega = {gait.omega:g} rad/s, {fps:g} fps and speed {speed:g} is "
                         f"{n_frames:,.0f} frames (cap {MAX_FRAMES:,}): fewer --periods, a higher --omega or --speed, "
                         "or a lower --fps")
    start = time.perf_counter()
    given = {"mujoco": mujoco_traj, "analytic": analytic_traj}
    trajs = [given[e] if given[e] is not None else default_trajectory(e, robot, gait, periods) for e in engines]
    panes = [(PANE_LABELS[e], tr) for e, tr in zip(engines, trajs)]
    t0 = max(float(tr.t[0]) for tr in trajs)
    t1 = min(min(float(tr.t[-1]) for tr in trajs), t0 + periods * gait.period)
    if t1 < t0:
        raise ValueError("the trajectories to show do not overlap in time")
    backend = choose_gl_backend()
    size = (width * len(panes), height)
    frames = render_frames(robot, panes, fps=sim_fps, width=width, height=height, t0=t0, t1=t1, camera=camera,
                           backend=backend, shadows=shadows)
    with atomic_output(out_path) as tmp:  # a killed render leaves the old file (or none), never a broken MP4
        n = _encode(frames, tmp, size, fps)
        if not artefact_ok(tmp, "mp4"):  # ffmpeg exited without error but wrote no whole MP4: keep the old file
            raise RuntimeError(f"the video encoder wrote no valid MP4 for {out_path} ({n} frames sent)")
    return {"path": str(out_path), "frames": n, "width": size[0], "height": size[1], "fps": fps, "speed": speed,
            "mode": mode,
            "backend": backend, "t0": t0, "t1": t1, "wall_s": time.perf_counter() - start}


def _encode(frames: Iterator[np.ndarray], path: Path, size: tuple[int, int], fps: float) -> int:
    """Write ``frames`` to ``path`` as H.264 MP4 (the format named: the temp name has no .mp4); the count."""
    import imageio_ffmpeg

    writer = imageio_ffmpeg.write_frames(str(path), size, fps=fps, codec="libx264", pix_fmt_out="yuv420p",
                                         macro_block_size=2, quality=7,
                                         output_params=["-movflags", "+faststart", "-f", "mp4"])
    writer.send(None)  # start ffmpeg
    n = 0
    try:
        for frame in frames:
            writer.send(frame)
            n += 1
    finally:
        frames.close()
        writer.close()
    return n


