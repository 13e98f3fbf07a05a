import dataclasses
import math
import os
import sys
import warnings
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from mpc4wis.errors import ConfigurationError, Mpc4wisError
from mpc4wis.sim.mujoco_plant import build_mjcf
from mpc4wis.sim.result import RunLog
from mpc4wis.sim.runner import run_closed_loop
from mpc4wis.sim.video import (
    VideoSettings,
    VideoUnavailableError,
    frame_times,
    prefer_offscreen_gl,
    render_video,
    replay_joints,
    replay_qpos,
    video_mjcf,
    video_unavailable_reason,
)

REASON = video_unavailable_reason()
needs_video = pytest.mark.skipif(
    REASON is not None, reason=f"videos cannot be rendered here: {REASON}"
)
SMALL = VideoSettings(fps=10, width=160, height=120)


@pytest.fixture(scope="module")
def run():
    return run_closed_loop("rectangle", "follow", seed=0, time_limit_s=3.0)


def _decode(path):
    av = pytest.importorskip("av")
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        info = {
            "codec": stream.codec_context.name,
            "rate": stream.average_rate,
            "size": (stream.codec_context.width, stream.codec_context.height),
        }
        frames = [f.to_ndarray(format="rgb24").astype(np.int16) for f in container.decode(stream)]
    return np.stack(frames), info


def _log(t, pose, steer, speed):
    t = np.asarray(t, dtype=float)
    k, n = np.shape(steer)
    z3, zn = np.zeros((k, 3)), np.zeros((k, n))
    return RunLog(
        t_s=t,
        pose=np.asarray(pose, dtype=float),
        pose_estimate=z3,
        velocity_planned=z3,
        velocity_commanded=z3,
        velocity_actual=z3,
        steer_rad=np.asarray(steer, dtype=float),
        speed_rad_s=np.asarray(speed, dtype=float),
        steer_command_rad=zn,
        speed_command_rad_s=zn,
        flip_state=np.zeros(k, dtype=np.int8),
        goal_index=np.zeros(k, dtype=np.int16),
        clearance_m=np.zeros(k),
    )


# -- availability ---------------------------------------------------------------------------
def test_videos_render_in_ci():
    if REASON is not None and not os.environ.get("CI"):
        pytest.skip(f"videos cannot be rendered here: {REASON}")
    assert REASON is None, REASON  # CI has EGL: the rendering tests must not be skipped there
    assert video_unavailable_reason() is None  # again, after renderers came and went


def _failing_renderer(*args, **kwargs):
    warnings.warn("X11: The DISPLAY environment variable is missing", UserWarning, stacklevel=2)
    raise RuntimeError("no OpenGL context could be made")


def test_a_renderer_that_cannot_start_gives_one_readable_error(monkeypatch, tmp_path, run):
    mujoco = pytest.importorskip("mujoco")
    monkeypatch.setattr(mujoco, "Renderer", _failing_renderer)
    reason = video_unavailable_reason()  # the warning is part of the message, not raised
    assert reason is not None
    assert reason.startswith("offscreen rendering needs EGL or OSMesa: set MUJOCO_GL=egl")
    assert "DISPLAY environment variable is missing" in reason
    assert "RuntimeError: no OpenGL context could be made" in reason
    assert "\n" not in reason
    with pytest.raises(VideoUnavailableError) as info:
        render_video(run, tmp_path / "run.mp4", SMALL)
    assert str(info.value) == reason
    assert isinstance(info.value, Mpc4wisError)
    assert list(tmp_path.iterdir()) == []


def test_without_pyav_the_message_says_what_to_install(monkeypatch, tmp_path, run):
    pytest.importorskip("mujoco")
    monkeypatch.setitem(sys.modules, "av", None)  # import av raises ImportError
    reason = video_unavailable_reason()
    assert reason is not None and "PyAV" in reason and "pip install" in reason
    with pytest.raises(VideoUnavailableError, match="PyAV"):
        render_video(run, tmp_path / "run.mp4", SMALL)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="EGL is chosen on Linux only")
def test_egl_is_preferred_only_headless_and_before_mujoco_is_imported(monkeypatch):
    for name in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.setenv(name, "x")  # restored (or removed again) afterwards
        monkeypatch.delenv(name)
    if "mujoco" in sys.modules:
        monkeypatch.delitem(sys.modules, "mujoco")
    monkeypatch.setenv("DISPLAY", ":0")
    assert prefer_offscreen_gl() is None and "MUJOCO_GL" not in os.environ
    monkeypatch.delenv("DISPLAY")
    monkeypatch.setitem(sys.modules, "mujoco", object())
    assert prefer_offscreen_gl() is None and "MUJOCO_GL" not in os.environ
    monkeypatch.delitem(sys.modules, "mujoco")
    assert prefer_offscreen_gl() == "egl" and os.environ["MUJOCO_GL"] == "egl"
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    assert prefer_offscreen_gl() == "osmesa"


# -- settings and inputs ---------------------------------------------------------------------
@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("fps", 0),
        ("fps", 12.5),
        ("fps", 1000),
        ("width", 161),
        ("width", 8),
        ("height", 10000),
        ("camera", "side"),
        ("speed_up", 0.0),
        ("speed_up", math.inf),
        ("max_duration_s", -1.0),
        ("show_goals", "yes"),
        ("high_quality", 1),
        ("follow_distance_m", 0.0),
    ],
)
def test_bad_settings_name_the_field(field, value):
    with pytest.raises(ConfigurationError, match=rf"^{field}:"):
        VideoSettings(**{field: value})


def test_bad_inputs_are_refused_before_rendering(tmp_path, run):
    with pytest.raises(ConfigurationError, match=r"^robot:"):
        render_video(run.log, tmp_path / "a.mp4", SMALL)
    with pytest.raises(ConfigurationError, match=r"^run: the result has no log"):
        render_video(dataclasses.replace(run, log=None), tmp_path / "a.mp4", SMALL)
    with pytest.raises(ConfigurationError, match=r"^path: the directory"):
        render_video(run, tmp_path / "missing" / "a.mp4", SMALL)
    with pytest.raises(ConfigurationError, match=r"^settings:"):
        render_video(run, tmp_path / "a.mp4", {"fps": 10})
    with pytest.raises(ConfigurationError, match=r"^run:"):
        render_video(run.log.pose, tmp_path / "a.mp4", SMALL)
    assert list(tmp_path.iterdir()) == []


# -- the replay (pure) -----------------------------------------------------------------------
def test_frame_times_follow_the_rate_the_speed_up_and_the_longest_duration():
    t = np.arange(1, 301) / 100.0  # 0.01 .. 3.00 s, as the runner logs 3 s at 100 Hz
    times = frame_times(t, VideoSettings(fps=10))
    assert len(times) == 30 and times[0] == 0.01
    np.testing.assert_allclose(np.diff(times), 0.1)
    fast = frame_times(t, VideoSettings(fps=10, speed_up=4.0))
    assert len(fast) == 8
    np.testing.assert_allclose(np.diff(fast), 0.4)
    assert len(frame_times(t, VideoSettings(fps=10, max_duration_s=1.0))) == 11
    assert len(frame_times(t, VideoSettings(fps=10, speed_up=2.0, max_duration_s=1.0))) == 11
    assert len(frame_times(t[:1], VideoSettings())) == 1


def test_replay_interpolates_the_heading_across_pi_and_integrates_the_wheel_speeds():
    log = _log(
        t=[0.5, 1.0, 1.5],
        pose=[[0.0, 0.0, 3.0], [1.0, 0.0, -3.0], [2.0, 1.0, -2.9]],
        steer=[[0.0, 0.2], [0.4, 0.2], [0.4, -0.2]],
        speed=[[2.0, -1.0], [2.0, -1.0], [2.0, -1.0]],
    )
    times = np.array([0.0, 0.75, 1.25, 2.0])  # clamped outside the log
    pose, steer, spin = replay_joints(log, times)
    np.testing.assert_allclose(pose[:, 0], [0.0, 0.5, 1.5, 2.0])
    np.testing.assert_allclose(pose[1, 2], 0.5 * (3.0 + (2 * math.pi - 3.0)))  # through pi
    np.testing.assert_allclose(steer[1], [0.2, 0.2])
    np.testing.assert_allclose(steer[2], [0.4, 0.0])
    # constant speeds: the spin angle is speed × time (the first row's speed from t = 0)
    np.testing.assert_allclose(spin[1:3], np.outer([0.75, 1.25], [2.0, -1.0]))


def test_the_dressing_is_visual_only(run):
    mujoco = pytest.importorskip("mujoco")
    grid = run.world.costmap.grid
    plain = mujoco.MjModel.from_xml_string(build_mjcf(run.robot, None, grid))
    xml = video_mjcf(run.robot, grid, run.goals, width=1280, height=720)
    dressed = mujoco.MjModel.from_xml_string(xml)
    root = ET.fromstring(xml)
    names = [g.get("name") or "" for g in root.iter("geom")]
    assert sum(n.startswith("video_goal") for n in names) == len(run.goals)
    assert sum(n.startswith("video_spoke") for n in names) == run.robot.n_wheels
    np.testing.assert_allclose(dressed.body_mass, plain.body_mass)
    np.testing.assert_allclose(dressed.body_inertia, plain.body_inertia)
    colliding = (dressed.geom_contype | dressed.geom_conaffinity) != 0
    assert colliding.sum() == ((plain.geom_contype | plain.geom_conaffinity) != 0).sum()
    assert (dressed.vis.global_.offwidth, dressed.vis.global_.offheight) == (1280, 720)
    assert dressed.vis.quality.offsamples == 0 and not dressed.light_castshadow.any()
    fine = mujoco.MjModel.from_xml_string(video_mjcf(run.robot, grid, high_quality=True))
    assert fine.vis.quality.offsamples == 4 and fine.light_castshadow.all()


def test_replayed_joints_put_chassis_and_wheels_where_the_log_says(run):
    mujoco = pytest.importorskip("mujoco")
    robot, log = run.robot, run.log
    model = mujoco.MjModel.from_xml_string(video_mjcf(robot))
    data = mujoco.MjData(model)
    times = log.t_s[[0, 57, 150, -1]]  # log rows: no interpolation
    rows = np.searchsorted(log.t_s, times)
    qpos = replay_qpos(model, robot, log, times)
    assert qpos.shape == (4, model.nq)
    for q, k in zip(qpos, rows, strict=True):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        x, y, yaw = log.pose[k]
        chassis = data.body("chassis")
        np.testing.assert_allclose(chassis.xpos, [x, y, robot.wheel_radius_m], atol=1e-12)
        c, s = math.cos(yaw), math.sin(yaw)
        wheels = np.asarray(robot.wheel_positions_m) @ np.array([[c, s], [-s, c]]) + [x, y]
        for i in range(robot.n_wheels):
            frame = data.body(f"steer{i}")
            np.testing.assert_allclose(frame.xpos[:2], wheels[i], atol=1e-9)
            heading = math.atan2(frame.xmat[3], frame.xmat[0])  # the body's x axis
            assert math.isclose(
                math.remainder(heading - yaw - log.steer_rad[k, i], 2 * math.pi), 0, abs_tol=1e-9
            )
    spin = qpos[:, [model.joint(f"drive{i}").qposadr[0] for i in range(robot.n_wheels)]]
    assert np.all(np.diff(spin, axis=0) > 0)  # the wheels roll forwards: they drove forwards


# -- rendering -------------------------------------------------------------------------------
@needs_video
def test_follow_video_has_a_frame_per_tick_of_the_rate_and_moves(tmp_path, run):
    path = render_video(run, str(tmp_path / "run.mp4"), SMALL)
    assert path == tmp_path / "run.mp4" and path.stat().st_size > 0
    assert [p.name for p in tmp_path.iterdir()] == ["run.mp4"]  # no temporary file left
    frames, info = _decode(path)
    duration_s = float(run.log.t_s[-1])
    assert abs(len(frames) - duration_s * SMALL.fps) <= 1
    assert len(frames) == len(frame_times(run.log.t_s, SMALL))
    assert info["size"] == (160, 120) and frames.shape[1:] == (120, 160, 3)
    assert info["rate"] == 10 and info["codec"] in ("h264", "mpeg4")
    assert np.abs(frames[-1] - frames[0]).max() > 0
    # the camera moves with the robot over a checked floor: no two frames alike
    changed = np.abs(np.diff(frames, axis=0)).reshape(len(frames) - 1, -1).max(axis=1)
    assert np.all(changed > 0), changed


@needs_video
def test_overview_video_keeps_the_map_still_and_shows_the_robot_moving(tmp_path, run):
    settings = dataclasses.replace(SMALL, camera="overview", speed_up=2.0, max_duration_s=1.0)
    frames, _ = _decode(render_video(run, tmp_path / "overview.mp4", settings))
    assert len(frames) == 11  # 1 s of video at 10 frames/s showing 2 s of the run
    moved = np.abs(frames[-1] - frames[0]).max(axis=2) > 40
    assert 0 < moved.mean() < 0.05  # a small robot moved; the map stayed where it was


@needs_video
def test_a_bare_log_renders_with_its_robot_and_shows_progress(tmp_path, run, capsys):
    settings = VideoSettings(fps=10, width=32, height=32, max_duration_s=0.2)
    path = render_video(run.log, tmp_path / "log.mp4", settings, robot=run.robot, progress=True)
    frames, _ = _decode(path)
    assert frames.shape == (3, 32, 32, 3)
    assert "frame" in capsys.readouterr().err


@needs_video
def test_a_failure_while_encoding_leaves_no_file(monkeypatch, tmp_path, run):
    import av

    calls = []

    def from_ndarray(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise RuntimeError("disk full")
        return original(*args, **kwargs)

    original = av.VideoFrame.from_ndarray
    monkeypatch.setattr(av.VideoFrame, "from_ndarray", from_ndarray)
    with pytest.raises(RuntimeError, match="disk full"):
        render_video(run, tmp_path / "run.mp4", SMALL)
    assert list(tmp_path.iterdir()) == []


@needs_video
def test_without_an_h264_encoder_the_video_is_mpeg4(monkeypatch, tmp_path, run):
    from mpc4wis.sim import video

    # an FFmpeg build without H.264: the first encoder in the list does not exist
    monkeypatch.setattr(video, "_CODECS", ("no-such-h264-encoder", "mpeg4"))
    video._codec.cache_clear()  # the encoder is chosen once per process
    try:
        settings = dataclasses.replace(SMALL, max_duration_s=0.5)
        frames, info = _decode(render_video(run, tmp_path / "run.mp4", settings))
    finally:
        video._codec.cache_clear()
    assert info["codec"] == "mpeg4" and len(frames) == 6
