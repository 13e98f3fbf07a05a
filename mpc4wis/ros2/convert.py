"""Pure conversions between our arrays and ROS 2 messages (no I/O).

Conventions. Poses are planar ``(x, y, yaw)`` in [m, m, rad] (REP-103: x forward, y left,
yaw counter-clockwise about z); body velocities ``(vx, vy, wz)`` in [m/s, m/s, rad/s] in
the body frame, as ROS's ``Twist`` of ``cmd_vel`` and of ``Odometry`` (whose twist is in
``child_frame_id``). A ROS 6x6 pose or twist covariance is row-major over
``(x, y, z, roll, pitch, yaw)``; our 3x3 ones are over ``(x, y, yaw)`` and take its rows
and columns 0, 1 and 5. Times are seconds on the clock the messages are stamped with;
``builtin_interfaces/Time`` splits them into whole seconds and nanoseconds.

Occupancy grids. ROS's ``nav_msgs/OccupancyGrid`` holds ``width x height`` cells row-major
from the cell at ``info.origin`` (its lower-left corner) along +x, rows along +y: the
layout of :class:`mpc4wis.planning.costmap.OccupancyGrid`, whose row 0 is the bottom. A
cell is -1 (unknown) or an occupancy probability 0..100; on reading, a cell is free when
``0 <= value < free_below`` and occupied otherwise (unknown too: a planner must not drive
into space nobody has seen), as :mod:`mpc4wis.io.ros_map` reads map images.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from mpc4wis.errors import ConfigurationError, check_finite
from mpc4wis.geometry import FloatArray, wrap_angle
from mpc4wis.planning.costmap import OccupancyGrid
from mpc4wis.pose import PoseFix, check_covariance
from mpc4wis.ros2 import messages as m

__all__ = [
    "FREE_BELOW",
    "FREE_VALUE",
    "OCCUPIED_VALUE",
    "UNKNOWN_VALUE",
    "UNOBSERVED_VARIANCE",
    "Diagnostic",
    "covariance3",
    "covariance6",
    "diagnostic_array",
    "discontinuity_event",
    "joint_state",
    "occupancy_grid_from_msg",
    "occupancy_grid_to_msg",
    "odometry",
    "path_msg",
    "path_to_xy",
    "pose_fix_from_msg",
    "pose_from_msg",
    "pose_stamped",
    "quaternion_from_yaw",
    "seconds",
    "stamp",
    "transform_stamped",
    "twist_from_msg",
    "twist_stamped",
    "yaw_from_quaternion",
]

#: Variance put on the unobserved z, roll and pitch of a planar 6x6 covariance [m², rad²]
#: (as ``diff_drive_controller`` and robot_localization's 2-D mode do: "unknown").
UNOBSERVED_VARIANCE = 1e6
#: Rows and columns of ``(x, y, yaw)`` in ROS's ``(x, y, z, roll, pitch, yaw)``.
_PLANAR = np.array([0, 1, 5])
_UNOBSERVED = np.array([2, 3, 4])
#: Cell values of a ROS occupancy grid written here, and the unknown value.
OCCUPIED_VALUE = 100
FREE_VALUE = 0
UNKNOWN_VALUE = -1
#: A read cell is free below this value (``map_server``'s ``free_thresh`` 0.196 in percent).
FREE_BELOW = 20
#: Significant digits of a float32 that survive a decimal round trip (C's ``FLT_DIG``).
_FLOAT32_DIGITS = 6
_INT32_MAX = 2**31 - 1


# -- time ----------------------------------------------------------------------------------
def stamp(t_s: float) -> m.Time:
    """Return ``t_s`` [s] as a ``builtin_interfaces/Time`` (nanoseconds rounded).

    Raises
    ------
    ConfigurationError
        For a time that is not finite or outside ROS's int32 seconds.
    """
    t = check_finite(t_s, "t_s")
    sec = math.floor(t)
    nanosec = round((t - sec) * 1e9)
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    if not -(2**31) <= sec <= _INT32_MAX:
        raise ConfigurationError(
            f"t_s: {t} s is outside builtin_interfaces/Time's int32 seconds; stamp with a "
            "time after 1901 and before 2038 (e.g. seconds since the epoch or since boot)"
        )
    return m.Time(sec=sec, nanosec=nanosec)


def seconds(time: m.Time) -> float:
    """Return a ``builtin_interfaces/Time`` in [s]."""
    return time.sec + time.nanosec * 1e-9


def _header(t_s: float, frame_id: str) -> m.Header:
    if not isinstance(frame_id, str):
        raise ConfigurationError(f"frame_id: expected a string, got {frame_id!r}")
    return m.Header(stamp=stamp(t_s), frame_id=frame_id)


# -- rotations -----------------------------------------------------------------------------
def quaternion_from_yaw(yaw: float) -> m.Quaternion:
    """Return the rotation by ``yaw`` [rad] about z as a unit quaternion (``w >= 0``)."""
    half = 0.5 * wrap_angle(check_finite(yaw, "yaw"))
    return m.Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half))


def yaw_from_quaternion(q: m.Quaternion) -> float:
    """Return the yaw [rad] in (-π, π] of a quaternion (of any norm; the z-y-x Euler yaw).

    Raises
    ------
    ConfigurationError
        For a zero quaternion (no rotation at all), e.g. an unset ``orientation``.
    """
    x, y, z, w = q.x, q.y, q.z, q.w
    if x * x + y * y + z * z + w * w == 0.0:
        raise ConfigurationError(
            "orientation: a zero quaternion is no rotation; set w = 1 for the identity"
        )
    # homogeneous in q (w² + x² - y² - z² is 1 - 2(y² + z²) for a unit q): any norm works
    return wrap_angle(math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z))


# -- covariances ---------------------------------------------------------------------------
def covariance6(cov3: ArrayLike, name: str = "covariance") -> list[float]:
    """Return a 3x3 ``(x, y, yaw)`` covariance as ROS's row-major 6x6 (36 numbers).

    The unobserved z, roll and pitch get :data:`UNOBSERVED_VARIANCE` and no correlation.
    """
    c3 = check_covariance(cov3, name)
    c6 = np.zeros((6, 6))
    c6[np.ix_(_PLANAR, _PLANAR)] = c3
    c6[_UNOBSERVED, _UNOBSERVED] = UNOBSERVED_VARIANCE
    return [float(v) for v in c6.ravel()]


def covariance3(cov6: Sequence[float]) -> FloatArray:
    """Return the ``(x, y, yaw)`` block (3, 3) of ROS's row-major 6x6 covariance (a copy)."""
    c6 = np.asarray(cov6, dtype=np.float64)
    if c6.shape != (36,):
        raise ConfigurationError(
            f"covariance: expected ROS's 36 numbers (6x6 row-major), got shape {c6.shape}"
        )
    return c6.reshape(6, 6)[np.ix_(_PLANAR, _PLANAR)].copy()


# -- poses and velocities ------------------------------------------------------------------
def _pose3(pose: ArrayLike, name: str) -> tuple[float, float, float]:
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ConfigurationError(
            f"{name}: expected finite (x, y, yaw) [m, m, rad], got {np.asarray(pose).tolist()}"
        )
    return float(p[0]), float(p[1]), float(p[2])


def _velocity3(velocity: ArrayLike, name: str) -> tuple[float, float, float]:
    v = np.asarray(velocity, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ConfigurationError(
            f"{name}: expected finite (vx, vy, wz) [m/s, m/s, rad/s], "
            f"got {np.asarray(velocity).tolist()}"
        )
    return float(v[0]), float(v[1]), float(v[2])


def _pose(x: float, y: float, yaw: float) -> m.Pose:
    return m.Pose(m.Point(x=x, y=y, z=0.0), quaternion_from_yaw(yaw))


def pose_stamped(
    t_s: float, x: float, y: float, yaw: float, frame_id: str = "map"
) -> m.PoseStamped:
    """Return the planar pose ``(x, y, yaw)`` [m, m, rad] in ``frame_id`` at ``t_s`` [s]."""
    px, py, pyaw = _pose3((x, y, yaw), "pose")
    return m.PoseStamped(_header(t_s, frame_id), _pose(px, py, pyaw))


def pose_from_msg(msg: m.PoseStamped | m.Pose) -> tuple[float, float, float]:
    """Return ``(x, y, yaw)`` [m, m, rad] of a pose (z, roll and pitch are dropped)."""
    pose = msg.pose if isinstance(msg, m.PoseStamped) else msg
    return pose.position.x, pose.position.y, yaw_from_quaternion(pose.orientation)


def pose_fix_from_msg(msg: m.PoseWithCovarianceStamped, stamp_s: float) -> PoseFix:
    """Return a localiser's pose (e.g. AMCL's ``/amcl_pose``) as a :class:`PoseFix`.

    Parameters
    ----------
    msg
        The pose with its 6x6 covariance; the ``(x, y, yaw)`` block is kept.
    stamp_s
        When the pose was true on the consumer's monotonic clock [s] (the message's
        stamp is on the sender's clock; translating it is the caller's business).
    """
    return PoseFix(
        stamp_s=stamp_s,
        pose=np.array(pose_from_msg(msg.pose.pose)),
        covariance=covariance3(msg.pose.covariance),
    )


def twist_from_msg(msg: m.Twist | m.TwistStamped) -> tuple[float, float, float]:
    """Return ``(vx, vy, wz)`` [m/s, m/s, rad/s] of a twist (z, roll and pitch dropped)."""
    twist = msg.twist if isinstance(msg, m.TwistStamped) else msg
    return twist.linear.x, twist.linear.y, twist.angular.z


def _twist(vx: float, vy: float, wz: float) -> m.Twist:
    return m.Twist(m.Vector3(x=vx, y=vy), m.Vector3(z=wz))


def twist_stamped(
    t_s: float, vx: float, vy: float, wz: float, frame_id: str = "base_link"
) -> m.TwistStamped:
    """Return the body velocity ``(vx, vy, wz)`` [m/s, m/s, rad/s] at ``t_s`` [s]."""
    return m.TwistStamped(_header(t_s, frame_id), _twist(*_velocity3((vx, vy, wz), "velocity")))


def odometry(
    t_s: float,
    pose: ArrayLike,
    velocity: ArrayLike,
    pose_cov3: ArrayLike,
    twist_cov3: ArrayLike,
    frame_id: str = "odom",
    child_frame_id: str = "base_link",
) -> m.Odometry:
    """Return an odometry message: pose in ``frame_id``, velocity in ``child_frame_id``.

    Parameters
    ----------
    t_s
        Stamp [s].
    pose
        (3,) ``(x, y, yaw)`` [m, m, rad] of ``child_frame_id`` in ``frame_id``.
    velocity
        (3,) body velocity ``(vx, vy, wz)`` [m/s, m/s, rad/s].
    pose_cov3, twist_cov3
        (3, 3) covariances over ``(x, y, yaw)`` [m², m², rad²] and ``(vx, vy, wz)``
        [m²/s², m²/s², rad²/s²]. They fill the planar rows and columns of ROS's 6x6; z,
        roll and pitch (and their rates) get :data:`UNOBSERVED_VARIANCE` (1e6), the
        "unknown" of a planar robot that ``diff_drive_controller`` and
        robot_localization's 2-D mode use, so a fusing filter ignores those axes.
    frame_id, child_frame_id
        The odometry frame and the body frame.
    """
    x, y, yaw = _pose3(pose, "pose")
    vx, vy, wz = _velocity3(velocity, "velocity")
    if not isinstance(child_frame_id, str):
        raise ConfigurationError(f"child_frame_id: expected a string, got {child_frame_id!r}")
    return m.Odometry(
        header=_header(t_s, frame_id),
        child_frame_id=child_frame_id,
        pose=m.PoseWithCovariance(_pose(x, y, yaw), covariance6(pose_cov3, "pose_cov3")),
        twist=m.TwistWithCovariance(_twist(vx, vy, wz), covariance6(twist_cov3, "twist_cov3")),
    )


def transform_stamped(
    parent: str, child: str, t_s: float, x: float, y: float, yaw: float
) -> m.TransformStamped:
    """Return the planar transform of ``child`` in ``parent`` [m, m, rad] at ``t_s`` [s]."""
    if not isinstance(child, str) or not child:
        raise ConfigurationError(f"child: expected a frame name, got {child!r}")
    px, py, pyaw = _pose3((x, y, yaw), "transform")
    return m.TransformStamped(
        header=_header(t_s, parent),
        child_frame_id=child,
        transform=m.Transform(m.Vector3(x=px, y=py), quaternion_from_yaw(pyaw)),
    )


def joint_state(
    t_s: float, names: Sequence[str], positions: ArrayLike, velocities: ArrayLike
) -> m.JointState:
    """Return joint positions [rad or m] and velocities [rad/s or m/s] (no efforts).

    Raises
    ------
    ConfigurationError
        When ``names``, ``positions`` and ``velocities`` differ in length, or a value is
        not finite.
    """
    labels = [names] if isinstance(names, str) else list(names)
    pos = np.asarray(positions, dtype=np.float64).ravel()
    vel = np.asarray(velocities, dtype=np.float64).ravel()
    if not len(labels) == pos.size == vel.size:
        raise ConfigurationError(
            f"positions, velocities: expected one of each per name ({len(labels)}), got "
            f"{pos.size} and {vel.size}"
        )
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
        raise ConfigurationError("positions, velocities: must be finite numbers")
    if not all(isinstance(n, str) and n for n in labels):
        raise ConfigurationError(f"names: expected non-empty joint names, got {labels!r}")
    return m.JointState(
        header=_header(t_s, ""),
        name=labels,
        position=pos.tolist(),
        velocity=vel.tolist(),
    )


# -- paths ---------------------------------------------------------------------------------
def path_to_xy(msg: m.Path) -> FloatArray:
    """Return the positions (M, 2) [m] of a path's poses (in its header's frame)."""
    xy = np.array([(p.pose.position.x, p.pose.position.y) for p in msg.poses], dtype=np.float64)
    return xy.reshape(-1, 2)


def path_msg(t_s: float, poses: ArrayLike, frame_id: str = "map") -> m.Path:
    """Return a path of planar poses (M, 3) ``(x, y, yaw)`` [m, m, rad], all stamped ``t_s``."""
    p = np.asarray(poses, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
        raise ConfigurationError(
            f"poses: expected finite (M, 3) rows of (x, y, yaw) [m, m, rad], got shape {p.shape}"
        )
    header = _header(t_s, frame_id)
    return m.Path(
        header=header,
        poses=[
            m.PoseStamped(m.Header(header.stamp, frame_id), _pose(x, y, yaw))
            for x, y, yaw in p.tolist()
        ],
    )


# -- occupancy grids -----------------------------------------------------------------------
def occupancy_grid_from_msg(msg: m.OccupancyGrid, free_below: int = FREE_BELOW) -> OccupancyGrid:
    """Return a ROS occupancy grid (e.g. ``/map``) as our :class:`OccupancyGrid`.

    Parameters
    ----------
    msg
        The grid; its origin must not be rotated.
    free_below
        A cell is free when ``0 <= value < free_below``, occupied otherwise (unknown,
        -1, included); in 1..101.

    Raises
    ------
    ConfigurationError
        For data of the wrong length, a rotated origin, a bad ``free_below`` or a grid our
        occupancy grid refuses (too small or too large).
    """
    if (
        isinstance(free_below, bool)
        or not isinstance(free_below, int)
        or not 1 <= free_below <= 101
    ):
        raise ConfigurationError(
            f"free_below: expected an integer occupancy in 1..101, got {free_below!r}"
        )
    info = msg.info
    width, height = int(info.width), int(info.height)
    data = np.asarray(msg.data, dtype=np.int8)
    if data.size != width * height:
        raise ConfigurationError(
            f"data: an occupancy grid of {width} x {height} cells needs {width * height} "
            f"values, got {data.size}"
        )
    q = info.origin.orientation
    if abs(yaw_from_quaternion(q)) > 1e-9 or abs(q.x) > 1e-9 or abs(q.y) > 1e-9:
        raise ConfigurationError(
            "info.origin.orientation: a rotated occupancy grid is not supported; publish the "
            "map with an identity orientation (x, y axes along the world's)"
        )
    # float32 on the wire: keep the decimal value the map was written with (0.05, not
    # 0.0500000007...).
    resolution = float(f"{float(np.float32(info.resolution)):.{_FLOAT32_DIGITS}g}")
    values = data.reshape(height, width)
    free = (values >= 0) & (values < free_below)
    origin = np.array([info.origin.position.x, info.origin.position.y])
    return OccupancyGrid(~free, resolution, origin)


def occupancy_grid_to_msg(
    grid: OccupancyGrid, t_s: float, frame_id: str = "map"
) -> m.OccupancyGrid:
    """Return our grid as ROS's: occupied cells 100, free 0, origin at cell (0, 0).

    The resolution travels as a float32 (0.05 m arrives as 0.0500000007 m);
    :func:`occupancy_grid_from_msg` restores its six significant digits.
    """
    header = _header(t_s, frame_id)
    height, width = grid.shape
    values = np.where(grid.occupied, OCCUPIED_VALUE, FREE_VALUE).astype(np.int8)
    x0, y0 = (float(v) for v in grid.origin_m)
    info = m.MapMetaData(
        map_load_time=header.stamp,
        resolution=float(np.float32(grid.resolution_m)),
        width=width,
        height=height,
        origin=_pose(x0, y0, 0.0),
    )
    return m.OccupancyGrid(header=header, info=info, data=values.ravel().tolist())


# -- diagnostics and events ----------------------------------------------------------------
@dataclass(frozen=True)
class Diagnostic:
    """One ``diagnostic_msgs/DiagnosticStatus``.

    Parameters
    ----------
    name
        What is diagnosed, e.g. ``"mpc4wis: steering"``.
    level
        ``DiagnosticStatus.OK`` (0), ``WARN`` (1), ``ERROR`` (2) or ``STALE`` (3).
    message
        One line of explanation.
    hardware_id
        The device, or empty.
    values
        Key-value pairs (values already formatted, with units).
    """

    name: str
    level: int
    message: str = ""
    hardware_id: str = ""
    values: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        status = m.DiagnosticStatus
        levels = (status.OK, status.WARN, status.ERROR, status.STALE)
        if isinstance(self.level, bool) or self.level not in levels:
            raise ConfigurationError(
                f"level: expected DiagnosticStatus.OK, WARN, ERROR or STALE (0..3), "
                f"got {self.level!r}"
            )
        for key in ("name", "message", "hardware_id"):
            if not isinstance(getattr(self, key), str):
                raise ConfigurationError(f"{key}: expected a string, got {getattr(self, key)!r}")
        object.__setattr__(self, "values", {str(k): str(v) for k, v in self.values.items()})


def diagnostic_array(t_s: float, statuses: Iterable[Diagnostic]) -> m.DiagnosticArray:
    """Return the statuses as one ``/diagnostics`` message stamped ``t_s`` [s]."""
    return m.DiagnosticArray(
        header=_header(t_s, ""),
        status=[
            m.DiagnosticStatus(
                level=s.level,
                name=s.name,
                message=s.message,
                hardware_id=s.hardware_id,
                values=[m.KeyValue(k, v) for k, v in s.values.items()],
            )
            for s in statuses
        ],
    )


def discontinuity_event(
    t_s: float,
    wheels: ArrayLike,
    from_branches: ArrayLike,
    to_branches: ArrayLike,
    velocity: ArrayLike,
    cause: str,
    frame_id: str = "base_link",
) -> m.DiscontinuityEvent:
    """Return a steering-discontinuity event.

    Parameters
    ----------
    t_s
        When it happened [s].
    wheels
        (K,) indices of the wheels that had to flip.
    from_branches, to_branches
        (N,) the whole branch vectors before and after, one entry per wheel of the robot
        (+1 forward / -1 reversed; small signed integers, int8), as
        :class:`~mpc4wis.flip_manager.DiscontinuityEvent` holds them.
    velocity
        (3,) body velocity ``(vx, vy, wz)`` [m/s, m/s, rad/s] at the event, carried in the
        message's ``Vector3`` as ``(x, y, z)``.
    cause
        Why (free text).
    frame_id
        The body frame.
    """
    w = np.asarray(wheels)
    fb = np.asarray(from_branches)
    tb = np.asarray(to_branches)
    for name, arr, lo, hi in (
        ("wheels", w, 0, _INT32_MAX),
        ("from_branches", fb, -128, 127),
        ("to_branches", tb, -128, 127),
    ):
        if arr.ndim != 1 or (arr.size and not np.issubdtype(arr.dtype, np.integer)):
            raise ConfigurationError(f"{name}: expected a 1-D array of integers, got {arr!r}")
        if arr.size and (arr.min() < lo or arr.max() > hi):
            raise ConfigurationError(f"{name}: values must lie in {lo}..{hi}, got {arr.tolist()}")
    if fb.size != tb.size or (w.size and int(w.max()) >= fb.size):
        raise ConfigurationError(
            f"from_branches, to_branches: expected one branch vector each of the robot's "
            f"wheels, the flipped wheels {w.tolist()} among them; got {fb.size} and {tb.size}"
        )
    if not isinstance(cause, str):
        raise ConfigurationError(f"cause: expected a string, got {cause!r}")
    vx, vy, wz = _velocity3(velocity, "velocity")
    return m.DiscontinuityEvent(
        header=_header(t_s, frame_id),
        wheels=[int(v) for v in w],
        from_branches=[int(v) for v in fb],
        to_branches=[int(v) for v in tb],
        velocity=m.Vector3(x=vx, y=vy, z=wz),
        cause=cause,
    )
