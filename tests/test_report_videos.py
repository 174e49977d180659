"""The report's videos (snake_mj.report.videos.ReportVideos): on the embedded cluster's worker processes while the
report draws its figures, or one after the other here; the same files either way, and failures reported."""

from __future__ import annotations

import hashlib

import pytest

from analytic import RobotParams
from snake_mj.render.gl import RenderBackendError, choose_gl_backend
from snake_mj.report import videos
from snake_mj.studies.executor import shutdown

TWO_TINY = (("shifted-circle", 10.0, 1), ("ellipse", 4.8, 0.25))


@pytest.fixture
def gl_backend(monkeypatch) -> str:
    import os

    monkeypatch.setenv("MUJOCO_GL", os.environ.get("MUJOCO_GL", ""))
    try:
        return choose_gl_backend()
    except RenderBackendError as exc:
        pytest.skip(f"no OpenGL backend can be initialised here: {exc}")


def _digests(made) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p, _ in made}


@pytest.mark.slow
def test_videos_rendered_on_worker_processes_are_the_ones_rendered_here(tmp_path, monkeypatch, gl_backend):
    """Two tiny videos on 2 worker processes (one task each, started before the figures would be drawn) and the
    same two rendered one after the other in this process: both made, byte for byte the same MP4s, none failed;
    a second run reuses them (nothing left to render, no pool started)."""
    monkeypatch.setattr(videos, "TINY_VIDEOS", TWO_TINY)
    robot = RobotParams()
    try:
        with videos.ReportVideos(tmp_path / "workers", robot, "tiny", jobs=2) as job:
            assert job.pool is not None and len(job.calls) == 2  # the worker path was taken
            made_workers, problems = job.result()
        assert problems == [] and len(made_workers) == 2
    finally:
        shutdown()
    made_here, problems = videos.make_videos(tmp_path / "here", robot, "tiny", jobs=1)
    assert problems == [] and len(made_here) == 2
    assert _digests(made_workers) == _digests(made_here)
    with videos.ReportVideos(tmp_path / "workers", robot, "tiny", jobs=2) as again:
        assert again.pool is None and again.calls == {}
        assert [p for p, _ in again.result()[0]] == [p for p, _ in made_workers]


def test_a_video_that_fails_is_a_problem_not_an_exception(tmp_path, monkeypatch, gl_backend):
    """A video whose rendering raises is reported as failed with its reason (the report says so), and the others
    are still made; --no-videos renders nothing and says so."""
    monkeypatch.setattr(videos, "TINY_VIDEOS", (("shifted-circle", 10.0, 1), ("shifted-circle", 10.0, 0.0)))
    made, problems = videos.make_videos(tmp_path, RobotParams(), "tiny", jobs=1)
    assert len(made) == 1 and len(problems) == 1
    assert problems[0].startswith("video shifted-circle_w10_p0_tiny") and "periods" in problems[0]
    job = videos.ReportVideos(tmp_path / "none", RobotParams(), "tiny", jobs=2, wanted=False)
    assert job.result() == ([], ["videos not requested (--no-videos)"]) and not (tmp_path / "none").exists()
