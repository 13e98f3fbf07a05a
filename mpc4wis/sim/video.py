"""A finished closed-loop run as an MP4 video, rendered offscreen with MuJoCo.

:func:`render_video` replays a run's log (true pose, measured steering angles, wheel
speeds) into the MJCF model of :func:`~mpc4wis.sim.mujoco_plant.build_mjcf`: no physics
is stepped, each frame sets the joint positions and renders. It works for a run on either
plant, the kinematic one included. Frames are sampled at the video's rate (linear
interpolation between log rows; the heading unwrapped), the wheels' spin angles are the
integrals of the logged wheel speeds, so the wheels roll as they did. The encoder is
H.264 when PyAV's FFmpeg has one, else MPEG-4 part 2.

Offscreen rendering
-------------------
MuJoCo picks its OpenGL backend once, when ``mujoco`` is first imported, from the
environment variable ``MUJOCO_GL`` (``egl``: a GPU's or Mesa's EGL, no display needed;
``osmesa``: software; ``glfw``, the default: needs a display). :func:`prefer_offscreen_gl`
sets ``MUJOCO_GL=egl`` on a Linux machine without a display when the variable is unset
and mujoco is not imported yet; :func:`video_unavailable_reason` calls it, then tries a
tiny renderer. Call that check before the run: it fails fast, and it chooses the backend
before the MuJoCo plant imports mujoco.
"""

from __future__ import annotations

import math
import os
import sys
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from fractions import Fraction
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, get_args

import numpy as np
from numpy.typing import NDArray

from mpc4wis.errors import (
    ConfigurationError,
    Mpc4wisError,
    check_fields,
    check_flags,
    check_integer,
)
from mpc4wis.geometry import FloatArray
from mpc4wis.model import Robot

if TYPE_CHECKING:
    from mpc4wis.planning.costmap import OccupancyGrid
    from mpc4wis.planning.interfaces import Goal
    from mpc4wis.sim.mujoco_plant import MujocoPlantSettings
    from mpc4wis.sim.result import RunLog, RunResult

# The MuJoCo plant and the run's result (and what they import: the kinematic plant, the
# flip manager, scipy) are imported where they are used: this module stays cheap to
# import, so that a command line or a test session can call prefer_offscreen_gl before
# anything imports mujoco.

__all__ = [
    "CameraMode",
    "VideoSettings",
    "VideoUnavailableError",
    "frame_times",
    "prefer_offscreen_gl",
    "render_video",
    "replay_joints",
    "replay_qpos",
    "video_mjcf",
    "video_unavailable_reason",
]

CameraMode = Literal["follow", "overview"]

#: Encoders tried in this order: H.264 (two implementations), then MPEG-4 part 2.
_CODECS = ("libx264", "libopenh264", "mpeg4")

_INSTALL_GL = (
    "offscreen rendering needs EGL or OSMesa: set MUJOCO_GL=egl (a GPU driver or Mesa's "
    "libEGL, e.g. apt install libegl1) or MUJOCO_GL=osmesa (apt install libosmesa6) "
    "before mujoco is first imported"
)


class VideoUnavailableError(Mpc4wisError):
    """A video cannot be rendered here (no offscreen OpenGL, no mujoco, no PyAV)."""


@dataclass(frozen=True)
class VideoSettings:
    """Size, rate, camera and time base of a rendered run.

    Parameters
    ----------
    fps
        Frame rate of the video in [frames/s].
    width, height
        Frame size in [px]; even numbers (H.264's 4:2:0 chroma halves both).
    camera
        ``"follow"``: a camera looking down at the chassis at an angle, moving with it
        (fixed orientation: the map's x axis to the right); ``"overview"``: the whole map
        from straight above.
    speed_up
        Simulated time per video time: 1 is real time, 4 shows 4 s of the run per second
        of video (every 4th frame-time of the run).
    max_duration_s
        Longest video in [s] of video time (the run's beginning); None = the whole run.
    show_goals
        Draw each goal as a translucent disc of its position tolerance.
    high_quality
        Shadows and 4× multisampling (anti-aliasing); on a software renderer (Mesa's
        llvmpipe behind EGL) about four times slower.
    follow_distance_m
        Distance in [m] of the follow camera from the chassis; None = from the robot's
        size (five footprint radii, at least 1.5 m).
    """

    fps: int = 30
    width: int = 640
    height: int = 480
    camera: CameraMode = "follow"
    speed_up: float = 1.0
    max_duration_s: float | None = None
    show_goals: bool = True
    high_quality: bool = False
    follow_distance_m: float | None = None

    def __post_init__(self) -> None:
        check_integer(self.fps, "fps")
        if self.fps > 240:
            raise ConfigurationError(f"fps: at most 240 frames/s, got {self.fps}")
        for key in ("width", "height"):
            value = check_integer(getattr(self, key), key, minimum=16)
            if value % 2 or value > 4096:
                raise ConfigurationError(
                    f"{key}: must be an even number of pixels from 16 to 4096 (H.264's "
                    f"4:2:0 chroma halves it), got {value}"
                )
        if self.camera not in get_args(CameraMode):
            raise ConfigurationError(
                f"camera: expected 'follow' or 'overview', got {self.camera!r}"
            )
        check_fields(self, positive=("speed_up",))
        check_fields(self, positive=("max_duration_s", "follow_distance_m"), optional=True)
        check_flags(self, ("show_goals", "high_quality"))


# ---------------------------------------------------------------------------------------
# Availability
# ---------------------------------------------------------------------------------------
def prefer_offscreen_gl() -> str | None:
    """Choose MuJoCo's EGL backend on a headless Linux machine, before mujoco is imported.

    Sets ``MUJOCO_GL=egl`` only when the variable is unset, the platform is Linux, there
    is no display (neither ``DISPLAY`` nor ``WAYLAND_DISPLAY``) and ``mujoco`` is not
    imported yet.

    Returns
    -------
    str or None
        ``MUJOCO_GL`` as it is now (None: unset, MuJoCo's default backend).
    """
    # MuJoCo reads MUJOCO_GL once, when it is first imported; afterwards a change has no
    # effect (and would misreport the backend in use), so an imported mujoco is left as
    # it is. Its default, GLFW, needs a display; EGL renders without one (on a GPU or on
    # Mesa's software rasteriser), which is what a headless machine has. macOS and
    # Windows render offscreen with their defaults (CGL, WGL).
    current = os.environ.get("MUJOCO_GL")
    if current or "mujoco" in sys.modules or not sys.platform.startswith("linux"):
        return current or None
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return None
    os.environ["MUJOCO_GL"] = "egl"
    return "egl"


def _import_mujoco() -> Any:
    """Return the mujoco module (the offscreen backend preferred), or raise."""
    prefer_offscreen_gl()
    try:
        import mujoco
    except ImportError as exc:
        raise VideoUnavailableError(
            "a video needs the mujoco package: pip install '.[mujoco]' (or pip install "
            "'mujoco>=3.2')"
        ) from exc
    except RuntimeError as exc:  # an invalid MUJOCO_GL is refused at import
        raise VideoUnavailableError(f"{exc}; {_INSTALL_GL}") from exc
    return mujoco


def _import_av() -> Any:
    """Return the av module (PyAV), or raise."""
    try:
        import av
    except ImportError as exc:
        raise VideoUnavailableError(
            "writing an MP4 needs PyAV: pip install '.[mujoco]' (or pip install 'av>=12')"
        ) from exc
    return av


def _open_renderer(mujoco: Any, model: Any, height: int, width: int) -> Any:
    """Return ``mujoco.Renderer(model, height, width)`` that has drawn a frame, or raise.

    A failing OpenGL backend raises anything from ``mujoco.FatalError`` to PyOpenGL's
    errors, and GLFW warns before it fails; all of it becomes one line of
    :class:`VideoUnavailableError`.
    """
    renderer = None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            renderer = mujoco.Renderer(model, height, width)
            renderer.update_scene(mujoco.MjData(model))
            renderer.render()
        except Exception as exc:
            if renderer is not None:
                renderer.close()
            notes = [*dict.fromkeys(str(w.message) for w in caught)]
            detail = " ".join(" | ".join([*notes, f"{type(exc).__name__}: {exc}"]).split())
            if len(detail) > 240:
                detail = detail[:237] + "..."
            backend = os.environ.get("MUJOCO_GL")
            if backend:
                why = f"MUJOCO_GL is {backend}"
            else:
                why = "MUJOCO_GL was unset when mujoco was imported (GLFW, which needs a display)"
            raise VideoUnavailableError(f"{_INSTALL_GL}; here {why}: {detail}") from exc
    return renderer


_PROBE_MJCF = '<mujoco><worldbody><geom type="sphere" size="0.1"/></worldbody></mujoco>'


def video_unavailable_reason() -> str | None:
    """Return None when videos can be rendered here, else what is missing and the fix.

    Imports mujoco (the offscreen backend preferred, see :func:`prefer_offscreen_gl`) and
    PyAV, finds an MP4 encoder and renders one tiny frame.

    Returns
    -------
    str or None
        None, or a one-line message naming what to install or set.
    """
    try:
        mujoco = _import_mujoco()
        _codec(_import_av())
        _open_renderer(mujoco, mujoco.MjModel.from_xml_string(_PROBE_MJCF), 16, 16).close()
    except VideoUnavailableError as exc:
        return str(exc)
    return None


@cache
def _codec(av: Any) -> str:
    """Return the first encoder of :data:`_CODECS` that opens in ``av`` (PyAV)."""
    for name in _CODECS:
        try:
            ctx = av.CodecContext.create(name, "w")
            ctx.width, ctx.height, ctx.pix_fmt = 16, 16, "yuv420p"
            ctx.time_base = Fraction(1, 30)
            ctx.open()
        except Exception:  # not in this FFmpeg build, or it cannot open
            continue
        return name
    raise VideoUnavailableError(
        "PyAV's FFmpeg has no H.264 or MPEG-4 encoder: pip install --force-reinstall "
        "'av>=12' (its wheels include them)"
    )


# ---------------------------------------------------------------------------------------
# The scene (pure)
# ---------------------------------------------------------------------------------------
def video_mjcf(
    robot: Robot,
    grid: OccupancyGrid | None = None,
    goals: Sequence[Goal] = (),
    plant_settings: MujocoPlantSettings | None = None,
    *,
    width: int = 640,
    height: int = 480,
    high_quality: bool = False,
) -> str:
    """Return the MJCF of :func:`build_mjcf` dressed for a video.

    Adds a checked floor (0.5 m squares, so that motion shows with the follow camera), a
    bar across each wheel (so that it is seen to roll), a heading mark at the chassis's
    front, a translucent disc per goal (its position tolerance), softer lights, a more
    transparent chassis (the wheels and their steering angles show through it) and an
    offscreen framebuffer of at least ``width`` × ``height``. The additions are visual
    only: they collide with nothing and weigh nothing.

    Parameters
    ----------
    robot
        The drive.
    grid
        The scenario's occupancy grid (its obstacles as boxes); None = an empty floor.
    goals
        Goals to mark.
    plant_settings
        Chassis height and wheel width (None = the plant's defaults).
    width, height
        Smallest offscreen framebuffer in [px].
    high_quality
        Shadows and 4× multisampling (else neither).
    """
    from mpc4wis.sim.mujoco_plant import MujocoPlantSettings, build_mjcf

    s = MujocoPlantSettings() if plant_settings is None else plant_settings
    root = ET.fromstring(build_mjcf(robot, s, grid))
    visual = ET.SubElement(root, "visual")
    ET.SubElement(visual, "global", offwidth=str(max(640, width)), offheight=str(max(480, height)))
    ET.SubElement(visual, "quality", shadowsize="2048", offsamples="4" if high_quality else "0")
    ET.SubElement(
        visual,
        "headlight",
        ambient="0.35 0.35 0.35",
        diffuse="0.3 0.3 0.3",
        specular="0.05 0.05 0.05",
    )
    for light in root.iter("light"):
        light.set("diffuse", "0.55 0.55 0.55")
        light.set("specular", "0.1 0.1 0.1")
        light.set("castshadow", "true" if high_quality else "false")
    asset = _child(root, "asset")
    ET.SubElement(
        asset,
        "texture",
        name="video_floor",
        type="2d",
        builtin="checker",
        rgb1="0.86 0.86 0.82",
        rgb2="0.72 0.72 0.68",
        width="64",
        height="64",
    )
    ET.SubElement(
        asset,
        "material",
        name="video_floor",
        texture="video_floor",
        texrepeat="1 1",
        texuniform="true",
        specular="0.05",
        shininess="0",
    )
    worldbody = _child(root, "worldbody")
    floor = _named(root, "geom", "floor")
    floor.attrib.pop("rgba", None)
    floor.set("material", "video_floor")
    _named(root, "geom", "chassis").set("rgba", "0.2 0.4 0.85 0.35")
    visual_only = {"contype": "0", "conaffinity": "0", "group": "1", "mass": "0"}
    for k, goal in enumerate(goals):
        ET.SubElement(
            worldbody,
            "geom",
            name=f"video_goal{k}",
            type="cylinder",
            size=f"{float(goal.xy_tolerance_m):.6g} 0.002",
            pos=f"{float(goal.x_m):.6g} {float(goal.y_m):.6g} 0.003",
            rgba="0.1 0.7 0.2 0.5",
            attrib=dict(visual_only),
        )
    radius = float(robot.wheel_radius_m)
    for i in range(robot.n_wheels):
        ET.SubElement(
            _named(root, "body", f"wheel{i}"),
            "geom",
            name=f"video_spoke{i}",
            type="box",
            size=f"{0.85 * radius:.6g} {0.5 * s.wheel_width_m + 0.002:.6g} {0.12 * radius:.6g}",
            rgba="0.95 0.65 0.1 1",
            attrib=dict(visual_only),
        )
    front = float(np.max(np.asarray(robot.footprint.hull_m)[:, 0])) + robot.footprint.margin_m
    mark = min(0.08, 0.3 * front) if front > 0 else 0.05
    ET.SubElement(
        _named(root, "body", "chassis"),
        "geom",
        name="video_heading",
        type="box",
        size=f"{mark:.6g} {0.4 * mark:.6g} 0.004",
        pos=f"{front - mark:.6g} 0 {s.chassis_height_m + 0.005:.6g}",
        rgba="0.9 0.15 0.1 1",
        attrib=dict(visual_only),
    )
    return ET.tostring(root, encoding="unicode") + "\n"


def _child(root: ET.Element, tag: str) -> ET.Element:
    found = root.find(tag)
    return ET.SubElement(root, tag) if found is None else found


def _named(root: ET.Element, tag: str, name: str) -> ET.Element:
    found = root.find(f".//{tag}[@name='{name}']")
    if found is None:  # build_mjcf names every one of these
        raise Mpc4wisError(f"the robot's MJCF has no {tag} named {name!r}")
    return found


# ---------------------------------------------------------------------------------------
# The replay (pure)
# ---------------------------------------------------------------------------------------
def frame_times(t_s: FloatArray, settings: VideoSettings) -> FloatArray:
    """Return the simulated time of every frame in [s].

    Frames are ``speed_up / fps`` apart in simulated time from the log's first row to its
    last (or until ``max_duration_s`` of video); the first frame shows the first row.

    Parameters
    ----------
    t_s
        (K,) the log's times in [s], increasing, K >= 1.
    settings
        Frame rate, speed-up and longest duration.

    Returns
    -------
    ndarray
        (F,) times in [s], F = floor(duration × fps) + 1 with duration the video's length
        in [s].
    """
    t = np.asarray(t_s, dtype=np.float64)
    span = float(t[-1] - t[0])
    duration = span / settings.speed_up
    if settings.max_duration_s is not None:
        duration = min(duration, settings.max_duration_s)
    n = math.floor(duration * settings.fps + 1e-9) + 1
    out: FloatArray = t[0] + np.arange(n) * (settings.speed_up / settings.fps)
    return out


def _interp_rows(t: FloatArray, values: FloatArray, times: FloatArray) -> FloatArray:
    """Return the rows of ``values`` (K, M) interpolated linearly at ``times`` (F,)."""
    if len(t) == 1:
        return np.repeat(values[:1], len(times), axis=0)
    i = np.clip(np.searchsorted(t, times, side="right") - 1, 0, len(t) - 2)
    gap = t[i + 1] - t[i]
    w = np.clip((times - t[i]) / np.where(gap > 0, gap, 1.0), 0.0, 1.0)[:, None]
    return values[i] * (1.0 - w) + values[i + 1] * w


def replay_joints(log: RunLog, times_s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Return the pose, steering angles and wheel spin angles of a log at ``times_s``.

    Parameters
    ----------
    log
        The run's log (true pose, measured steering angles and wheel speeds).
    times_s
        (F,) simulated times in [s] (clamped into the log's span).

    Returns
    -------
    pose : ndarray
        (F, 3) ``(x, y, yaw)`` in [m, m, rad] (the yaw unwrapped before interpolating).
    steer : ndarray
        (F, N) steering angles in [rad].
    spin : ndarray
        (F, N) wheel rotation angles in [rad]: the wheel speeds integrated over time
        (trapezoids between rows; the first row's speed held from t = 0).
    """
    t = np.asarray(log.t_s, dtype=np.float64)
    times = np.asarray(times_s, dtype=np.float64)
    pose = np.array(log.pose, dtype=np.float64)
    pose[:, 2] = np.unwrap(pose[:, 2])
    speed = np.asarray(log.speed_rad_s, dtype=np.float64)
    spin = np.empty_like(speed)
    spin[0] = speed[0] * max(float(t[0]), 0.0)
    if len(t) > 1:
        steps = 0.5 * (speed[1:] + speed[:-1]) * np.diff(t)[:, None]
        spin[1:] = spin[0] + np.cumsum(steps, axis=0)
    rows = _interp_rows(t, np.hstack([pose, log.steer_rad, spin]), times)
    n = speed.shape[1]
    return rows[:, :3], rows[:, 3 : 3 + n], rows[:, 3 + n :]


def replay_qpos(model: Any, robot: Robot, log: RunLog, times_s: FloatArray) -> FloatArray:
    """Return the joint positions of ``model`` at ``times_s`` replayed from ``log``.

    Parameters
    ----------
    model
        A ``mujoco.MjModel`` of :func:`build_mjcf` or :func:`video_mjcf` for ``robot``.
    robot
        The drive that ran.
    log
        The run's log.
    times_s
        (F,) simulated times in [s].

    Returns
    -------
    ndarray
        (F, nq): the free joint ``base`` at the logged position, at the axles' height
        (the wheel radius) and turned by the logged yaw about the vertical; ``steer{i}``
        at the steering angles, ``drive{i}`` at the spin angles of :func:`replay_joints`.
    """
    return _joint_qpos(_import_mujoco(), model, robot, *replay_joints(log, times_s))


def _joint_qpos(
    mujoco: Any,
    model: Any,
    robot: Robot,
    pose: FloatArray,
    steer: FloatArray,
    spin: FloatArray,
) -> FloatArray:
    """Return the (F, nq) joint positions of the poses, steering and spin angles."""
    from mpc4wis.sim.mujoco_plant import free_joint_qpos

    def adr(name: str) -> int:
        joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if joint < 0:
            raise ConfigurationError(f"model: no joint {name!r}; build it with video_mjcf")
        return int(model.jnt_qposadr[joint])

    n = robot.n_wheels
    q = np.tile(np.asarray(model.qpos0, dtype=np.float64), (len(pose), 1))
    base = adr("base")
    q[:, base : base + 7] = free_joint_qpos(pose, float(robot.wheel_radius_m))
    q[:, [adr(f"steer{i}") for i in range(n)]] = steer
    q[:, [adr(f"drive{i}") for i in range(n)]] = spin
    return q


def _camera_path(
    settings: VideoSettings,
    robot: Robot,
    grid: OccupancyGrid | None,
    xy: FloatArray,
    fovy_deg: float,
) -> tuple[float, float, FloatArray]:
    """Return the camera's elevation [deg], distance [m] and (F, 3) look-at points [m].

    ``xy`` (F, 2) is the chassis's position in each frame; ``fovy_deg`` the model's
    vertical field of view.
    """
    if settings.camera == "follow":
        distance = settings.follow_distance_m or max(
            1.5, 5.0 * robot.footprint.circumscribed_radius_m
        )
        lookat = np.column_stack([xy, np.full(len(xy), float(robot.wheel_radius_m))])
        return -45.0, distance, lookat
    if grid is not None:
        x0, y0, x1, y1 = grid.bounds_m
    else:
        (x0, y0), (x1, y1) = xy.min(axis=0) - 1.0, xy.max(axis=0) + 1.0
    tan_half = math.tan(math.radians(0.5 * fovy_deg))
    aspect = settings.width / settings.height
    fit = max(0.5 * (y1 - y0) / tan_half, 0.5 * (x1 - x0) / (tan_half * aspect))
    centre = np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.0])
    return -90.0, 1.08 * fit + 0.5, np.tile(centre, (len(xy), 1))


# ---------------------------------------------------------------------------------------
# Rendering
# ---------------------------------------------------------------------------------------
def _inputs(
    run: RunResult | RunLog,
    robot: Robot | None,
    grid: OccupancyGrid | None,
    goals: Sequence[Goal] | None,
) -> tuple[RunLog, Robot, OccupancyGrid | None, tuple[Goal, ...]]:
    """Return the log, the robot, the grid and the goals of a run (arguments first)."""
    from mpc4wis.sim.result import RunLog, RunResult

    if isinstance(run, RunResult):
        log = run.log
        if log is None:
            raise ConfigurationError(
                "run: the result has no log; run it with RunSettings(log=True) (the default)"
            )
        robot = run.robot if robot is None else robot
        if grid is None and run.world is not None:
            grid = run.world.costmap.grid
        goals = run.goals if goals is None else goals
    elif isinstance(run, RunLog):
        log = run
    else:
        raise ConfigurationError(f"run: expected a RunResult or a RunLog, got {type(run)!r}")
    if not isinstance(robot, Robot):
        raise ConfigurationError(
            f"robot: expected the Robot that ran (pass robot=; a bare RunLog does not carry "
            f"it), got {robot!r}"
        )
    if len(log) == 0:
        raise ConfigurationError("run: the log is empty; there is nothing to render")
    if log.steer_rad.shape != (len(log), robot.n_wheels):
        raise ConfigurationError(
            f"robot: the log has {log.steer_rad.shape[1]} wheels, the robot "
            f"{robot.n_wheels}; pass the robot that ran"
        )
    if not (np.all(np.isfinite(log.pose)) and np.all(np.diff(log.t_s) >= 0)):
        raise ConfigurationError("run: the log's poses must be finite and its times increasing")
    return log, robot, grid, tuple(goals or ())


def render_video(
    run: RunResult | RunLog,
    path: str | os.PathLike[str],
    settings: VideoSettings | None = None,
    *,
    robot: Robot | None = None,
    grid: OccupancyGrid | None = None,
    goals: Sequence[Goal] | None = None,
    plant_settings: MujocoPlantSettings | None = None,
    progress: bool = False,
) -> Path:
    """Render a finished run to an MP4 file, offscreen.

    Parameters
    ----------
    run
        The run's :class:`RunResult` (with its log; it carries the robot, the map and the
        goals) or its :class:`RunLog` (then pass ``robot``, and ``grid`` and ``goals`` to
        see them).
    path
        The video file to write (an MP4 container whatever its suffix); its directory
        must exist. Written to a temporary file beside it, then renamed.
    settings
        Size, rate, camera and time base (None = :class:`VideoSettings` defaults).
    robot, grid, goals
        Override what the result carries (needed with a bare log: ``robot``).
    plant_settings
        Chassis height and wheel width of the drawn robot (None = the MuJoCo plant's
        defaults).
    progress
        Show a tqdm progress bar over the frames on stderr.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    VideoUnavailableError
        No offscreen OpenGL, no mujoco, no PyAV or no encoder (the message says what to
        install or set).
    ConfigurationError
        A result without a log, a log without a robot, a robot of another wheel count, a
        missing directory, bad settings.
    """
    settings = VideoSettings() if settings is None else settings
    if not isinstance(settings, VideoSettings):
        raise ConfigurationError(f"settings: expected VideoSettings, got {type(settings)!r}")
    log, robot, grid, goals = _inputs(run, robot, grid, goals)
    out = Path(path)
    if not out.parent.is_dir():
        raise ConfigurationError(f"path: the directory {str(out.parent)!r} does not exist")
    mujoco = _import_mujoco()
    av = _import_av()
    codec = _codec(av)

    show = goals if settings.show_goals else ()
    xml = video_mjcf(
        robot,
        grid,
        show,
        plant_settings,
        width=settings.width,
        height=settings.height,
        high_quality=settings.high_quality,
    )
    model = mujoco.MjModel.from_xml_string(xml)
    times = frame_times(log.t_s, settings)
    pose, steer, spin = replay_joints(log, times)
    qpos = _joint_qpos(mujoco, model, robot, pose, steer, spin)
    elevation, distance, lookat = _camera_path(
        settings, robot, grid, pose[:, :2], float(model.vis.global_.fovy)
    )
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.azimuth = 90.0  # looking along +y: the map's x axis to the right
    camera.elevation = elevation
    camera.distance = distance
    renderer = _open_renderer(mujoco, model, settings.height, settings.width)
    partial = out.with_name(f".{out.name}.part")
    try:
        frames = _frames(mujoco, renderer, model, qpos, camera, lookat)
        _write_mp4(av, codec, partial, settings, frames, len(qpos), progress)
        os.replace(partial, out)
    finally:
        renderer.close()
        partial.unlink(missing_ok=True)
    return out


def _frames(
    mujoco: Any,
    renderer: Any,
    model: Any,
    qpos: FloatArray,
    camera: Any,
    lookat: FloatArray,
) -> Iterator[NDArray[np.uint8]]:
    """Yield the (H, W, 3) RGB image of every frame (one buffer, overwritten)."""
    data = mujoco.MjData(model)
    buffer = np.empty((renderer.height, renderer.width, 3), dtype=np.uint8)
    for q, target in zip(qpos, lookat, strict=True):
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        camera.lookat[:] = target
        renderer.update_scene(data, camera=camera)
        renderer.render(out=buffer)
        yield buffer


def _write_mp4(
    av: Any,
    codec: str,
    path: Path,
    settings: VideoSettings,
    frames: Iterable[NDArray[np.uint8]],
    total: int,
    progress: bool,
) -> None:
    """Encode ``frames`` (RGB images of the settings' size) into the MP4 file ``path``."""
    options = {"crf": "23", "preset": "veryfast"} if codec == "libx264" else {}
    bar = _progress_bar(total, progress)
    try:
        with av.open(str(path), mode="w", format="mp4") as container:
            stream = container.add_stream(codec, rate=settings.fps, options=options)
            stream.width, stream.height = settings.width, settings.height
            stream.pix_fmt = "yuv420p"
            if codec != "libx264":  # MPEG-4 part 2's default bit rate is too low
                pixels = settings.width * settings.height * settings.fps
                stream.bit_rate = int(max(4e5, 0.15 * pixels))
            for image in frames:
                container.mux(stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")))
                if bar is not None:
                    bar.update(1)
            container.mux(stream.encode(None))
    finally:
        if bar is not None:
            bar.close()


def _progress_bar(total: int, enabled: bool) -> Any:
    """Return a tqdm bar over frames on stderr, or None."""
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="frame", file=sys.stderr, leave=False)
