"""The report's videos: MuJoCo beside the hybrid model's kinematic playback, a few gaits (``VIDEOS``).

:class:`ReportVideos` starts them and :meth:`ReportVideos.result` collects them. Where the embedded dask cluster has
worker processes they are rendered there, one task a video, while the report draws its figures. This module stays
light (no matplotlib), since the workers import it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from analytic.robot import RobotParams
from snake_mj.studies.executor import safe_call
from snake_mj.studies.store import artefact_ok

#: (gait, omega, periods): slowed, one period shows a stick-slip cycle (two at 10 rad/s, where wheel 0 slips all
#: period and the side wheels' short slips repeat); the circle just above its slip onset is its slowest orbit and
#: MuJoCo's largest gap.
VIDEOS = (("shifted-circle", 2.0, 1), ("shifted-circle", 3.6, 1), ("shifted-circle", 10.0, 2), ("ellipse", 4.8, 1),
          ("circle", 6.0, 1))
#: The tiny grid's one video: short and small (a test that videos are made and embedded, not a result).
TINY_VIDEOS = (("shifted-circle", 10.0, 1),)
#: Seconds a gait period lasts at least in the report's videos (slow motion below it: 10 rad/s is 0.63 s), and their
#: frame rate: at 3 s and 30 fps the five videos (then 1, 2, 3, 2, 2 periods) took 2.3x the frames of real time and
#: the report 5:07 (software GL, ~40 ms a frame here); 2.5 s at 24 fps was 1.5x and 5:01; with one period where
#: slowed they are fewer frames than the real-time videos were (375 against 398).
VIDEO_PERIOD_S = 2.5
VIDEO_FPS = 24.0


@dataclass(frozen=True)
class VideoTask:
    """One report video as a point function (picklable): ``p`` = (gait, omega, periods, path, speed, tiny) -> the
    path written. ``backend``: the GL backend this process chose (a worker then probes nothing)."""

    robot: RobotParams
    backend: str

    def __call__(self, p: tuple) -> dict:
        import os

        from analytic.gaits import preset_gait
        from snake_mj.render.video import render_video

        gait, w, periods, path, speed, tiny = p
        os.environ["MUJOCO_GL"] = self.backend  # choose_gl_backend in render_frames returns it at once
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        render_video(self.robot, preset_gait(gait, w), periods, path, mode="side-by-side", width=160 if tiny else 480,
                     height=120 if tiny else 360, camera="follow", speed=speed, fps=VIDEO_FPS)
        return {"path": str(path)}


class ReportVideos:
    """The report's side-by-side videos (MuJoCo left, the hybrid model's playback right), started by the constructor
    and collected by :meth:`result`; failures are reported, not hidden.

    Where the embedded dask cluster has worker processes (``jobs`` > 1, no --scheduler: README, videos stay on this
    machine), the videos to make are rendered there, each a task, while this process draws the figures: the five
    took 20.3 s one after the other and 15.4 s in two processes (software GL has threads of its own). Otherwise
    :meth:`result` renders them here, one after the other. Use as a context manager: leaving on an error stops
    the workers (the job stops now).
    """

    def __init__(self, out: Path, robot: RobotParams, grid: str = "default", jobs: int = 1,
                 wanted: bool = True) -> None:
        from analytic.gaits import preset_gait
        from snake_mj.studies.executor import PointPool, shared_scheduler, use_threads

        self.robot, self.problems, self.pool, self.calls, self.plan = robot, [], None, {}, []
        if not wanted:
            self.problems = ["videos not requested (--no-videos)"]
            return
        tiny = grid == "tiny"
        for gait, w, periods in TINY_VIDEOS if tiny else VIDEOS:
            speed = min(1.0, preset_gait(gait, w).period / VIDEO_PERIOD_S)  # a period lasts >= VIDEO_PERIOD_S on screen
            # what the video shows is in its name, so a cached one made with other settings is not reused
            name = f"{gait}_w{w:g}_p{periods:g}{'_tiny' if tiny else ''}_x{speed:.3g}_f{VIDEO_FPS:g}.mp4"
            path = out / "videos" / name
            self.plan.append((gait, w, periods, str(path), speed, tiny))
        try:
            import snake_mj.render.video  # noqa: F401 - rendering needs GL: say why it is missing
            from snake_mj.render.gl import choose_gl_backend

            backend = choose_gl_backend()
        except Exception as exc:
            self.problems, self.plan = [f"videos skipped: {type(exc).__name__}: {exc}"], []
            return
        self.task = VideoTask(robot, backend)
        todo = [v for v in self.plan if not artefact_ok(v[3])]  # a missing, empty or cut MP4 is made again
        if jobs > 1 and len(todo) > 1 and shared_scheduler() is None and not use_threads(self.task):
            import concurrent.futures as cf

            self.pool = PointPool(self.task, min(jobs, len(todo)), quiet=True).__enter__()
            # PointPool.call waits for its task: one waiting thread per video, the rendering in the workers
            self._waiting = cf.ThreadPoolExecutor(len(todo), thread_name_prefix="snake-video")
            self.calls = {v: self._waiting.submit(self.pool.call, v) for v in todo}

    def __enter__(self) -> ReportVideos:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self.pool is not None:
            self.pool.__exit__(exc_type, exc, tb)  # on an error: cancels the tasks and stops the workers
            self._waiting.shutdown(wait=exc_type is None, cancel_futures=True)
            self.pool = None

    def result(self) -> tuple[list[tuple[Path, str]], list[str]]:
        """(path, caption) of every video made, and what failed."""
        made, problems = [], list(self.problems)
        for v in self.plan:
            gait, w, periods, path, speed, _ = v
            if v in self.calls:
                _, _, err = self.calls[v].result()
            elif not artefact_ok(path):
                _, _, err = safe_call(self.task, v)
            else:
                err = ""
            if err:
                problems.append(f"video {Path(path).name} failed: {err}")
                continue
            slow = f", slowed {1 / speed:.1f}x" if speed < 1 else ""
            made.append((Path(path), f"{gait}, omega = {w:g} rad/s, {periods} period(s){slow}: MuJoCo (left) and "
                                     "the hybrid model played back kinematically (right), the camera following the "
                                     "robot; arrows mark slipping wheels"))
        return made, problems


def make_videos(out: Path, robot: RobotParams, grid: str = "default",
                jobs: int = 1) -> tuple[list[tuple[Path, str]], list[str]]:
    """The report's videos made now (:class:`ReportVideos`): (path, caption) of each, and what failed."""
    with ReportVideos(out, robot, grid, jobs) as videos:
        return videos.result()
