"""Offscreen rendering (snake_mj/render/): backend selection, slip-arrow logic, MP4 output."""

from __future__ import annotations

import argparse
import json
import math
import os

import numpy as np
import pytest

from analytic import RobotParams, preset_gait
from analytic.kinematics import lateral_directions, wheel_positions
from analytic.trajectory import Trajectory
from snake_mj.render import gl, scene, video
from snake_mj.render.gl import RenderBackendError, choose_gl_backend
from snake_mj.render.scene import frame_times, sample_trajectory, slip_arrows


@pytest.fixture
def gl_backend(monkeypatch) -> str:
    """A working GL backend for this test (skipped, with the reason, only if none at all initialises).

    MUJOCO_GL is restored afterwards: choose_gl_backend writes the probed choice into os.environ.
    """
    monkeypatch.setenv("MUJOCO_GL", os.environ.get("MUJOCO_GL", ""))
    try:
        return choose_gl_backend()
    except RenderBackendError as exc:
        pytest.skip(f"no OpenGL backend can be initialised here: {exc}")


def _read_mp4(path) -> tuple[dict, list[np.ndarray]]:
    import imageio_ffmpeg

    gen = imageio_ffmpeg.read_frames(str(path))
    meta = next(gen)
    w, h = meta["size"]
    return meta, [np.frombuffer(b, dtype=np.uint8).reshape(h, w, 3) for b in gen]


def _red_pixels(img: np.ndarray) -> int:
    r, g, b = (img[..., k].astype(int) for k in range(3))
    return int(np.sum((r > 170) & (g < 80) & (b < 80)))


# -- backend selection ------------------------------------------------------------------------------


def test_user_mujoco_gl_is_respected(monkeypatch):
    """A MUJOCO_GL set by the user is returned as is and nothing is probed."""
    monkeypatch.setenv("MUJOCO_GL", "OSMesa")

    def probe(backend):
        raise AssertionError("must not probe when MUJOCO_GL is set")

    assert choose_gl_backend(probe=probe) == "osmesa"


def test_unknown_user_mujoco_gl_is_a_clear_error(monkeypatch):
    """A MUJOCO_GL that cannot render offscreen (e.g. 'disabled') is refused with the valid choices."""
    monkeypatch.setenv("MUJOCO_GL", "disabled")
    with pytest.raises(RenderBackendError, match="egl, osmesa"):
        choose_gl_backend(probe=lambda b: (True, ""))


def test_probe_order_egl_then_osmesa(monkeypatch):
    """Without MUJOCO_GL, egl is tried first, then osmesa; the first that works is chosen and exported."""
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    tried = []

    def probe(backend):
        tried.append(backend)
        return backend == "osmesa", "no EGL device"

    assert choose_gl_backend(probe=probe) == "osmesa"
    assert tried == ["egl", "osmesa"]
    assert os.environ["MUJOCO_GL"] == "osmesa"


def test_no_backend_is_a_clear_error(monkeypatch):
    """When every probe fails the error names each backend's failure and the packages to install."""
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    with pytest.raises(RenderBackendError) as exc:
        choose_gl_backend(probe=lambda b: (False, f"{b} is broken"))
    msg = str(exc.value)
    assert "MUJOCO_GL=egl: egl is broken" in msg and "MUJOCO_GL=osmesa: osmesa is broken" in msg
    assert "apt-get install" in msg and "libosmesa6" in msg
    assert "MUJOCO_GL" not in os.environ


def test_real_probe_reports_failure():
    """The subprocess probe returns (False, reason) for a backend mujoco rejects, without raising."""
    ok, why = gl.probe_gl_backend("nonsense")
    assert not ok and "MUJOCO_GL" in why


# -- pure helpers -----------------------------------------------------------------------------------


def test_slip_arrows_direction_and_selection(robot):
    """Only slipping wheels get arrows, at r_i, along sign(v_i) u_i; at onset (v_i = 0) along -sign(lambda_i) u_i."""
    q = np.array([0.1, -0.2, 0.3, 0.5, -0.4])
    u, pos = lateral_directions(q), wheel_positions(q, robot)
    arrows = slip_arrows(q, np.array([True, False, True]), np.array([0.1, 0.2, -0.05]), np.zeros(3), robot)
    assert [a.wheel for a in arrows] == [0, 2]
    np.testing.assert_allclose(arrows[0].direction, u[0])
    np.testing.assert_allclose(arrows[1].direction, -u[2])
    np.testing.assert_allclose(arrows[1].start, pos[2])
    onset = slip_arrows(q, np.array([False, True, True]), np.zeros(3), np.array([0.0, 0.3, 0.0]), robot)
    assert [a.wheel for a in onset] == [1]  # wheel 2: neither v nor lambda gives a direction
    np.testing.assert_allclose(onset[0].direction, -u[1])
    assert slip_arrows(q, np.zeros(3, bool), np.ones(3), np.ones(3), robot) == []


def test_sampling_at_frame_times():
    """Frames are real time (t0 + k/fps); q is interpolated, flags follow the left-point rule at events."""
    np.testing.assert_allclose(frame_times(0.0, 0.5, 10.0), np.arange(6) / 10.0)
    t = np.array([0.0, 0.2, 0.2, 0.4])  # an event at t = 0.2: pre- and post-event samples
    q = np.outer(t, np.ones(5))
    slipping = np.array([[0, 0, 0], [0, 0, 0], [1, 0, 0], [1, 0, 0]], bool)
    v = np.array([[0, 0, 0], [0, 0, 0], [0.5, 0, 0], [0.6, 0, 0]], float)
    traj = Trajectory(t, q, q, np.zeros((4, 3)), v, slipping, period=0.4)
    s = sample_trajectory(traj, np.array([0.1, 0.2, 0.3]))
    np.testing.assert_allclose(s.q[:, 0], [0.1, 0.2, 0.3])
    assert s.slipping[:, 0].tolist() == [False, True, True]
    np.testing.assert_allclose(s.slip_velocity[:, 0], [0.0, 0.5, 0.5])


# -- rendering --------------------------------------------------------------------------------------


def test_render_video_mp4_frames_and_size(tmp_path, robot, gl_backend):
    """One period at omega = 10 written as MP4 at 160x120, 20 fps: frame count, size and content read back."""
    gait = preset_gait("shifted-circle", 10.0)
    out = tmp_path / "snake.mp4"
    info = video.render_video(robot, gait, 1, out, mode="mujoco", fps=20, width=160, height=120)
    expected = math.floor(gait.period * 20 + 1e-9) + 1
    assert info["frames"] == expected == 13
    assert (info["width"], info["height"], info["backend"]) == (160, 120, gl_backend)
    meta, frames = _read_mp4(out)
    assert meta["size"] == (160, 120) and meta["codec"] == "h264"
    assert len(frames) == expected
    assert all(f.std() > 5 for f in frames)  # not blank: robot, grid and text drawn


def test_slow_motion_samples_the_simulation_more_densely(tmp_path, robot, gl_backend):
    """Issue 20: --speed 0.25 plays one 0.63 s period (omega = 10) in 2.5 s: at 20 fps that is 4x the frames of
    real time (floor(T * 80) + 1 = 51), each a distinct sim time, and the result says the speed; speeds <= 0, NaN
    or beyond MAX_SPEED are refused before any work."""
    gait = preset_gait("shifted-circle", 10.0)
    info = video.render_video(robot, gait, 1, tmp_path / "slow.mp4", mode="mujoco", fps=20, width=160, height=120,
                              speed=0.25)
    assert info["frames"] == math.floor(gait.period * 80 + 1e-9) + 1 == 51 and info["speed"] == 0.25
    assert len(_read_mp4(tmp_path / "slow.mp4")[1]) == 51
    for bad in (0.0, -1.0, float("nan"), 1e3):
        with pytest.raises(ValueError, match="speed"):
            video.render_video(robot, gait, 1, tmp_path / "x.mp4", speed=bad)


def test_slip_arrow_drawn_only_while_slipping(robot, gl_backend):
    """Wheel 0 slips all period at omega = 10 (Fig. 9a): a red arrow is in the frame; with no slip, none is."""
    from analytic.hybrid import initial_state, simulate

    gait = preset_gait("shifted-circle", 10.0)
    traj = simulate(robot, gait, 0.0, 0.1 * gait.period, initial_state(robot, gait)).trajectory
    assert traj.slipping[:, 0].all()
    kw = dict(fps=10, width=320, height=240, t0=0.05, t1=0.05)
    (slipping,) = list(scene.render_frames(robot, [("analytic", traj)], **kw))
    traj.slipping[:] = False
    (sticking,) = list(scene.render_frames(robot, [("analytic", traj)], **kw))
    assert slipping.shape == (240, 320, 3)
    assert _red_pixels(slipping) > 20 and _red_pixels(sticking) == 0


def test_render_command_side_by_side(tmp_path, capsys, gl_backend):
    """`snake render --engine both` (registered by add_render_command) writes a 2-pane MP4 and prints JSON."""
    from snake_mj.cli.studies import add_render_command

    parser = argparse.ArgumentParser()
    add_render_command(parser.add_subparsers())
    out = tmp_path / "both.mp4"
    args = parser.parse_args(["render", "--engine", "both", "--gait", "shifted-circle", "--omega", "10",
                              "--periods", "0.5", "--out", str(out), "--fps", "20", "--width", "160",
                              "--height", "120"])
    assert args.fn(args) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["mode"] == "side-by-side" and (info["width"], info["height"]) == (320, 120)
    meta, frames = _read_mp4(out)
    assert meta["size"] == (320, 120) and len(frames) == info["frames"] == 7


def test_render_video_rejects_bad_arguments(tmp_path):
    """Unknown modes and odd frame sizes (H.264 yuv420p needs even ones) fail before any work."""
    gait = preset_gait("shifted-circle", 10.0)
    with pytest.raises(ValueError, match="mode"):
        video.render_video(RobotParams(), gait, 1, tmp_path / "x.mp4", mode="physics")
    with pytest.raises(ValueError, match="width"):
        video.render_video(RobotParams(), gait, 1, tmp_path / "x.mp4", width=161)


def test_a_polyline_is_one_line_geom_per_segment_at_its_height_and_stops_when_the_scene_is_full(gl_backend):
    """add_polyline lifts the points to height z once and adds one line connector per segment, from point k to
    k + 1 (mjv_connector puts a line's pos at its start and its length in size[2]), in the given colour; a full
    scene drops the rest of the line rather than fail the video."""
    from snake_mj.mujoco_engine.model import build_model

    model = build_model(RobotParams())
    xy = np.array([[0.0, 0.0], [0.1, 0.0], [0.1, 0.2], [-0.05, 0.2]])
    with scene.OffscreenScene(model, 64, 48, 1, gl_backend) as sc:
        sc.scene.ngeom = 0
        sc.add_polyline(xy, (0.1, 0.2, 0.3, 1.0), 2.0, z=0.004)
        assert sc.scene.ngeom == 3
        for k in range(3):
            g = sc.scene.geoms[k]
            assert g.type == sc.mj.mjtGeom.mjGEOM_LINE
            np.testing.assert_allclose(g.pos, [*xy[k], 0.004], atol=1e-12)
            np.testing.assert_allclose(g.size[2], np.linalg.norm(xy[k + 1] - xy[k]), atol=1e-6)
            np.testing.assert_allclose(g.rgba, [0.1, 0.2, 0.3, 1.0], atol=1e-7)
        sc.scene.ngeom = sc.scene.maxgeom - 1
        sc.add_polyline(xy, (0.1, 0.2, 0.3, 1.0), 2.0)  # room for one segment of three
        assert sc.scene.ngeom == sc.scene.maxgeom
