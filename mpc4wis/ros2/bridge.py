"""The robot's ROS 2 face: topics in feed the stack, the loop's cycles go out as topics.

Three pieces, each usable alone with a :class:`~mpc4wis.ros2.participant.Ros2Participant`:

:class:`CmdVelSource`
    A :class:`~mpc4wis.stack.VelocitySource` from a ``geometry_msgs/TwistStamped`` (or
    plain ``Twist``) subscription, with a dead-man timeout.
:class:`Ros2PoseSource`
    A :class:`~mpc4wis.pose.PoseSource` from ``geometry_msgs/PoseWithCovarianceStamped``
    (AMCL's ``/amcl_pose``; ``/initialpose`` as well, whose first message can be the
    start pose).
:class:`LoopPublisher`
    A cycle hook of :class:`~mpc4wis.can.loop.CanLoop` that publishes, at their rates,
    ``/odom`` (nav_msgs/Odometry in ``odom → base_link``, REP-105, with the fusion's
    covariance), ``/tf`` (``odom → base_link``, and ``map → odom`` when a localisation is
    fused), ``/tf_static`` once (``base_link`` → each wheel's ``<wheel>_steer_link``),
    ``/joint_states`` (the 2N joints with positions and velocities), ``/cmd_vel`` (the
    command the wheels are asked to realise, TwistStamped), ``/diagnostics`` (loop
    statistics and safety events) and ``/discontinuity_events``. The odometry and the
    joints are a :class:`~mpc4wis.can.odometry.WheelOdometry`'s: shared with a
    :class:`~mpc4wis.can.recording.LoopRecorder`, the topics and the recording agree.

Stamps are wall-clock (ROS time): a header stamp is the UNIX time at which the loop's
cycle ran. A fix's stamp is taken back onto the loop's monotonic clock by its age.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from mpc4wis.can.odometry import WheelOdometry, WheelState
from mpc4wis.errors import ConfigurationError, check_fields, check_flags
from mpc4wis.geometry import FloatArray, compose_pose, invert_pose
from mpc4wis.model import Robot
from mpc4wis.pose import PoseFix
from mpc4wis.ros2 import convert
from mpc4wis.ros2 import messages as msg

if TYPE_CHECKING:
    from mpc4wis.can.loop import CanLoop, CycleInfo
    from mpc4wis.ros2.participant import Ros2Participant

__all__ = ["BridgeSettings", "CmdVelSource", "LoopPublisher", "Ros2PoseSource", "WallClock"]

_OK, _WARN, _ERROR = msg.DiagnosticStatus.OK, msg.DiagnosticStatus.WARN, msg.DiagnosticStatus.ERROR


@dataclass(frozen=True)
class BridgeSettings:
    """Topic names, frames and rates of the ROS 2 bridge.

    Parameters
    ----------
    cmd_vel_in
        The velocity commands taken (``filter`` mode: a controller's output remapped here).
    cmd_vel
        Where the command the wheels realise is published.
    stamped
        Commands are ``TwistStamped`` (ros2_control, Nav2 since Jazzy); False: ``Twist``.
    cmd_timeout_s
        Dead man: without a command for this long [s] the source asks for rest.
    odom_rate_hz, joint_rate_hz, diagnostics_rate_hz
        Publication rates in [Hz] (each at most the loop's rate).
    odom_frame, base_frame, map_frame
        REP-105 frame names.
    """

    cmd_vel_in: str = "/cmd_vel_in"
    cmd_vel: str = "/cmd_vel"
    odom: str = "/odom"
    joint_states: str = "/joint_states"
    diagnostics: str = "/diagnostics"
    discontinuities: str = "/discontinuity_events"
    pose: str = "/amcl_pose"
    initial_pose: str = "/initialpose"
    stamped: bool = True
    cmd_timeout_s: float = 0.5
    odom_rate_hz: float = 50.0
    joint_rate_hz: float = 50.0
    diagnostics_rate_hz: float = 1.0
    odom_frame: str = "odom"
    base_frame: str = "base_link"
    map_frame: str = "map"

    def __post_init__(self) -> None:
        check_fields(
            self,
            positive=("cmd_timeout_s", "odom_rate_hz", "joint_rate_hz", "diagnostics_rate_hz"),
        )
        check_flags(self, ("stamped",))
        for name in ("cmd_vel_in", "cmd_vel", "odom", "joint_states", "diagnostics", "pose"):
            topic = getattr(self, name)
            if not (isinstance(topic, str) and topic.startswith("/") and len(topic) > 1):
                raise ConfigurationError(
                    f"{name}: a ROS 2 topic name starting with '/', got {topic!r}"
                )


class WallClock:
    """Maps the loop's monotonic time onto wall-clock (UNIX) time, fixed at creation.

    Parameters
    ----------
    monotonic
        The loop's clock in [s] (``time.perf_counter``).
    """

    def __init__(self, monotonic: Callable[[], float] = time.perf_counter) -> None:
        self.monotonic = monotonic
        self._offset_s = time.time() - monotonic()

    def wall_s(self, monotonic_s: float) -> float:
        """Return the UNIX time of a monotonic time in [s]."""
        return monotonic_s + self._offset_s

    def monotonic_s(self, wall_s: float) -> float:
        """Return the monotonic time of a UNIX time in [s]."""
        return wall_s - self._offset_s


class CmdVelSource:
    """The newest velocity command of a ROS 2 topic (a stack's velocity source).

    Parameters
    ----------
    participant
        The DDS participant.
    settings
        Topic, message type and dead-man timeout.
    clock
        Monotonic clock in [s] at which commands are stamped on arrival.
    wall
        The wall clock by which a TwistStamped's header stamp becomes a monotonic time:
        a command's age counts from its stamp (from its arrival when it has none).

    Attributes
    ----------
    received, timeouts
        Commands taken; times the dead man stopped the robot.
    queries
        ``(time, stamp)`` of the last 1,000 times the stack asked [s, monotonic]: the stamp
        of the command it was given (None before the first, or after the dead man).
    """

    def __init__(
        self,
        participant: Ros2Participant,
        settings: BridgeSettings | None = None,
        clock: Callable[[], float] = time.perf_counter,
        wall: WallClock | None = None,
    ) -> None:
        self.settings = BridgeSettings() if settings is None else settings
        self.wall = WallClock(clock) if wall is None else wall
        kind: Any = msg.TwistStamped if self.settings.stamped else msg.Twist
        self._sub: Any = participant.subscriber(self.settings.cmd_vel_in, kind)
        self._clock = clock
        self._command = np.zeros(3)
        self._last_rx_s: float | None = None
        self._timed_out = False
        self.received = 0
        self.timeouts = 0
        self.queries: deque[tuple[float, float | None]] = deque(maxlen=1000)
        self._stamp_s: float | None = None

    def poll(self) -> None:
        """Take every command that arrived (the newest wins)."""
        taken = self._sub.take()
        if not taken:
            return
        now = self._clock()
        newest = taken[-1]
        v = np.asarray(convert.twist_from_msg(newest), dtype=np.float64)
        if np.all(np.isfinite(v)):
            self._command = v
            self._last_rx_s = now
            self._timed_out = False
            self._stamp_s = now
            if isinstance(newest, msg.TwistStamped):
                stamped = convert.seconds(newest.header.stamp)
                if stamped > 0.0:  # a publisher that stamps: the age counts from there
                    self._stamp_s = min(now, self.wall.monotonic_s(stamped))
        self.received += len(taken)

    def __call__(self, t_s: float, pose: FloatArray, velocity: FloatArray) -> ArrayLike | None:
        """Return the newest command, or rest once the dead man has expired."""
        self.poll()
        now = self._clock()
        if self._last_rx_s is None or now - self._last_rx_s > self.settings.cmd_timeout_s:
            if not self._timed_out and self._last_rx_s is not None:
                self.timeouts += 1
            self._timed_out = True
            self.queries.append((now, None))
            return np.zeros(3)
        self.queries.append((now, self._stamp_s))
        return self._command.copy()

    def stats(self) -> dict[str, int]:
        """Return the counters."""
        return {"received": self.received, "timeouts": self.timeouts}

    def close(self) -> None:
        """Stop listening."""
        self._sub.close()


class Ros2PoseSource:
    """Pose fixes from ``PoseWithCovarianceStamped`` topics (a :class:`PoseSource`).

    Parameters
    ----------
    participant
        The DDS participant.
    topics
        The pose topics (default AMCL's ``/amcl_pose`` and RViz's ``/initialpose``).
    wall
        The wall clock of the loop, by which a message's stamp becomes a monotonic time.

    Attributes
    ----------
    received, refused
        Messages taken; messages whose pose or covariance was unusable (NaN, not PSD).
    """

    def __init__(
        self,
        participant: Ros2Participant,
        topics: Sequence[str] = ("/amcl_pose", "/initialpose"),
        wall: WallClock | None = None,
    ) -> None:
        if not topics:
            raise ConfigurationError("topics: name at least one pose topic")
        self._subs = [participant.subscriber(t, msg.PoseWithCovarianceStamped) for t in topics]
        self.wall = WallClock() if wall is None else wall
        self.received = 0
        self.refused = 0

    def poll(self, now_s: float) -> list[PoseFix]:
        """Return the fixes that arrived since the last poll, oldest first."""
        fixes: list[PoseFix] = []
        for sub in self._subs:
            for m in sub.take():
                self.received += 1
                stamp_s = self.wall.monotonic_s(convert.seconds(m.header.stamp))
                try:
                    fixes.append(convert.pose_fix_from_msg(m, min(stamp_s, now_s)))
                except ConfigurationError:
                    self.refused += 1
        fixes.sort(key=lambda f: f.stamp_s)
        return fixes

    def close(self) -> None:
        """Stop listening."""
        for sub in self._subs:
            sub.close()


class _Rate:
    """Due at most once per period of a rate, on the loop's time."""

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / rate_hz
        self._next = -math.inf

    def due(self, t_s: float) -> bool:
        if t_s + 1e-9 < self._next:
            return False
        self._next = max(self._next + self.period_s, t_s)
        return True


class LoopPublisher:
    """A cycle hook that publishes the loop's state as ROS 2 topics (see the module).

    Parameters
    ----------
    participant
        The DDS participant.
    robot
        The drive (wheel names and mounting positions).
    loop
        The loop whose events, cycle works and fusion are published (may be given later
        with :meth:`attach`, before the run).
    settings
        Topics, frames and rates.
    wall
        The wall clock (shared with a :class:`Ros2PoseSource`).
    extra_diagnostics
        Called at the diagnostics rate for further key-value pairs (e.g. the filter's
        counters).
    wheels
        The run's joints and wheel odometry, shared with the other hooks that write them
        (a :class:`~mpc4wis.can.recording.LoopRecorder`); None: this publisher's own.

    Attributes
    ----------
    counts
        Messages published per topic.
    errors, last_error
        Cycles whose publishing raised, and the newest exception as text: a publishing
        fault never stops the loop (the robot's safety does not depend on its topics), it
        is counted, reported on ``/diagnostics`` and in the run's report.
    """

    def __init__(
        self,
        participant: Ros2Participant,
        robot: Robot,
        loop: CanLoop | None = None,
        settings: BridgeSettings | None = None,
        wall: WallClock | None = None,
        extra_diagnostics: Callable[[], dict[str, Any]] | None = None,
        wheels: WheelOdometry | None = None,
    ) -> None:
        self.robot = robot
        self.wheels = WheelOdometry(robot) if wheels is None else wheels
        self.loop = loop
        self.settings = s = BridgeSettings() if settings is None else settings
        self.wall = WallClock() if wall is None else wall
        self.extra_diagnostics = extra_diagnostics
        p = participant
        self._odom = p.publisher(s.odom, msg.Odometry)
        self._tf = p.publisher("/tf", msg.TFMessage, "tf")
        self._tf_static = p.publisher("/tf_static", msg.TFMessage, "tf_static")
        self._joints = p.publisher(s.joint_states, msg.JointState, "sensor_data")
        cmd_type = msg.TwistStamped if s.stamped else msg.Twist
        self._cmd = p.publisher(s.cmd_vel, cmd_type)
        self._diag = p.publisher(s.diagnostics, msg.DiagnosticArray)
        self._events = p.publisher(s.discontinuities, msg.DiscontinuityEvent)
        self._rates = {
            "odom": _Rate(s.odom_rate_hz),
            "joints": _Rate(s.joint_rate_hz),
            "diagnostics": _Rate(s.diagnostics_rate_hz),
        }
        names = robot.wheel_names
        self._joint_names = [f"{w}_steer" for w in names] + [f"{w}_drive" for w in names]
        self._events_seen = 0
        self._safety_seen = 0
        self._goals_seen: int | None = None
        self.counts: dict[str, int] = {}
        self.errors = 0
        self.last_error: str | None = None
        self._static_sent = False

    def attach(self, loop: CanLoop) -> None:
        """Publish this loop's events, statistics and fusion."""
        self.loop = loop

    # -- the hook ---------------------------------------------------------------------------
    def __call__(self, info: CycleInfo) -> None:
        """Publish what is due after one cycle (an exception is counted, not raised)."""
        try:
            self._publish(info)
        except Exception as exc:  # the loop must not stop for a topic
            self.errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"

    def _publish(self, info: CycleInfo) -> None:
        if self.loop is None:
            self.loop = info.loop
        now = time.perf_counter()
        stamp = self.wall.wall_s(now)  # the header stamps: wall-clock time [s]
        wheels = self.wheels.update(info)
        if not self._static_sent:
            self._send_static(stamp)
        self._send_command(stamp, now)
        if self._rates["odom"].due(info.t_s):
            self._send_odometry(stamp, wheels, info.pose)
        if self._rates["joints"].due(info.t_s):
            positions = np.concatenate([wheels.steer_rad, wheels.drive_rad])
            velocities = np.concatenate([wheels.steer_rate_rad_s, wheels.speed_rad_s])
            m = convert.joint_state(stamp, self._joint_names, positions, velocities)
            self._write(self._joints, "joint_states", m)
        self._send_discontinuities(stamp)
        goals = None if self.loop is None else self.loop.stack.goal_index
        # a goal reached is news at once (a ROS 2 node waits for it to send the next)
        if self._rates["diagnostics"].due(info.t_s) or goals != self._goals_seen:
            self._goals_seen = goals
            self._send_diagnostics(stamp, info)

    def _write(self, pub: Any, key: str, message: Any) -> None:
        pub.write(message)
        self.counts[key] = self.counts.get(key, 0) + 1

    def _send_static(self, stamp: float) -> None:
        s = self.settings
        transforms = [
            convert.transform_stamped(s.base_frame, f"{name}_steer_link", stamp, x, y, 0.0)
            for name, (x, y) in zip(
                self.robot.wheel_names, self.robot.wheel_positions_m, strict=True
            )
        ]
        self._write(self._tf_static, "tf_static", msg.TFMessage(transforms=transforms))
        self._static_sent = True

    def _send_command(self, stamp: float, now: float) -> None:
        if self.loop is None:
            return
        v = np.asarray(self.loop.stack.flip_manager.commanded_velocity, dtype=np.float64)
        vx, vy, wz = (float(c) for c in v)
        m: Any = convert.twist_stamped(stamp, vx, vy, wz, self.settings.base_frame)
        if not self.settings.stamped:
            m = m.twist
        self._write(self._cmd, "cmd_vel", m)

    def _send_odometry(self, stamp: float, wheels: WheelState, pose: FloatArray) -> None:
        """Publish the wheel odometry and ``/tf`` (``map → odom``: ``pose ∘ odom⁻¹``)."""
        s = self.settings
        sensing = None if self.loop is None else self.loop.sensing
        if sensing is None or not sensing.fusion.initialised:
            return
        odom, v = wheels.odom_pose, wheels.velocity
        m = convert.odometry(
            stamp,
            odom,
            v,
            sensing.fusion.covariance,
            _twist_covariance(v),
            frame_id=s.odom_frame,
            child_frame_id=s.base_frame,
        )
        self._write(self._odom, "odom", m)
        transforms = [convert.transform_stamped(s.odom_frame, s.base_frame, stamp, *odom)]
        if sensing.source is not None:
            mx, my, myaw = (float(c) for c in compose_pose(pose, invert_pose(odom)))
            transforms.append(
                convert.transform_stamped(s.map_frame, s.odom_frame, stamp, mx, my, myaw)
            )
        self._write(self._tf, "tf", msg.TFMessage(transforms=transforms))

    def _send_discontinuities(self, stamp: float) -> None:
        if self.loop is None:
            return
        events = self.loop.stack.flip_manager.events
        for ev in events[self._events_seen :]:
            m = convert.discontinuity_event(
                stamp, ev.wheels, ev.from_branches, ev.to_branches, ev.velocity, ev.cause
            )
            self._write(self._events, "discontinuity_events", m)
        self._events_seen = len(events)

    def _send_diagnostics(self, stamp: float, info: CycleInfo) -> None:
        statuses = [self._loop_status(info)]
        if self.loop is not None:
            for ev in self.loop.events[self._safety_seen :]:
                level = _ERROR if ev.reaction != "none" else _OK
                values = {"t_s": f"{ev.t_s:.3f}", "cycle": str(ev.cycle), "detail": ev.detail}
                statuses.append(
                    convert.Diagnostic(
                        "mpc4wis: safety", level, f"{ev.kind.value}: {ev.reaction}", "", values
                    )
                )
            self._safety_seen = len(self.loop.events)
        self._write(self._diag, "diagnostics", convert.diagnostic_array(stamp, statuses))

    def _loop_status(self, info: CycleInfo) -> Any:
        values: dict[str, Any] = {"cycle": info.cycle, "phase": info.phase.value}
        level = _OK
        if self.loop is not None:
            works = self.loop.works_s[-100:]
            if works:
                values["work_p99_ms"] = f"{1e3 * float(np.quantile(works, 0.99)):.3f}"
            stack = self.loop.stack
            values["stale_plans"] = stack.stale_plans
            if stack.velocity_source is None:
                values["goals_reached"] = stack.goal_index
            values["discontinuities"] = stack.flip_manager.discontinuities
            if stack.fault is not None or any(ev.reaction != "none" for ev in self.loop.events):
                level = _WARN
        if self.errors:
            values["publish_errors"] = self.errors
            values["last_publish_error"] = self.last_error
            level = _WARN
        if self.extra_diagnostics is not None:
            values.update(self.extra_diagnostics())
        strings = {k: str(v) for k, v in values.items()}
        return convert.Diagnostic("mpc4wis: loop", level, info.phase.value, "", strings)


def _twist_covariance(v: FloatArray) -> FloatArray:
    """Return a diagonal twist covariance [(m/s)², (m/s)², (rad/s)²]: 2 % of speed + a floor.

    Wheel odometry's velocity error grows with speed (slip, scrub); the floor keeps a
    robot at rest from claiming a perfect twist.
    """
    speed = float(np.hypot(v[0], v[1]))
    sd_xy = 0.002 + 0.02 * speed
    sd_w = 0.005 + 0.02 * abs(float(v[2]))
    return np.diag([sd_xy**2, sd_xy**2, sd_w**2])
