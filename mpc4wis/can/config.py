"""CAN configuration of a drive: node id, direction and gear ratio per axis, and the timeouts.

The configuration lives in the optional ``[can]`` table of the robot TOML file (the same
file :meth:`mpc4wis.model.Robot.from_toml` reads; the model ignores this table). Every key
is optional; a per-axis key takes one value per wheel or a single value for all wheels::

    [can]
    steer_node_ids = [0, 1, 2, 3]      # steering axis of each wheel (wheel order of [[wheels]])
    drive_node_ids = [4, 5, 6, 7]      # drive axis of each wheel
    steer_direction = 1                # +1 or -1: sign of motor revolutions per wheel radian
    drive_direction = [1, 1, -1, -1]   # e.g. right-hand hub motors mounted mirrored
    steer_gear_ratio = 1.0             # motor revolutions per steering-shaft revolution
    drive_gear_ratio = 1.0             # motor revolutions per wheel revolution
    steer_offset_deg = 0.0             # steering angle at motor position 0
    control_rate_hz = 100.0
    feedback_timeout_s = 0.03          # 3 encoder periods
    heartbeat_timeout_s = 0.35
    ...

Without the table the paper robot's layout applies: steering nodes 0..N-1 and drive nodes
N..2N-1, all directions +1, gear ratio 1 (the drives report wheel revolutions).

Motor and wheel quantities are related by (``g`` the gear ratio, ``d`` the direction)::

    motor_rev   = d * g * (steer_rad - offset_rad) / (2 pi)       steering axes
    motor_rev_s = d * g * speed_rad_s / (2 pi)                    drive axes
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from mpc4wis.errors import ConfigurationError, check_fields, check_integer
from mpc4wis.geometry import FloatArray
from mpc4wis.model import Robot

__all__ = [
    "CONTROL_RATE_RANGE_HZ",
    "AxisConfig",
    "CanSettings",
    "load_can_settings",
    "load_robot_file",
]


_TWO_PI = 2.0 * math.pi
#: Largest node id of the CAN Simple id scheme (6 bits above the 5-bit command id).
MAX_NODE_ID = 0x3F
#: The loop's rate range [Hz]. Below it the stop ramp and the drives' watchdog feed are too
#: coarse. Above it the loop misses its deadlines: one cycle's own work (feedback, odometry,
#: a stack step, eight set-points) takes about 0.9-1.8 ms of CPU at p99; at 200 Hz that is
#: a third of the period, at 500 Hz 70 % and at 1 kHz more than the period.
CONTROL_RATE_RANGE_HZ = (10.0, 200.0)
#: Longest stale-feedback timeout [s]: a longer one drives blind for that long.
MAX_FEEDBACK_TIMEOUT_S = 0.25
#: Longest missing-heartbeat timeout [s].
MAX_HEARTBEAT_TIMEOUT_S = 2.0
#: The drives' watchdog must span this many control periods (jitter must not trip it).
MIN_WATCHDOG_PERIODS = 3
#: Longest drive watchdog [s]: a hung host lets the robot drive on for that long.
MAX_DRIVE_WATCHDOG_S = 1.0
#: Longest controlled stop [s] and arm wait [s].
MAX_STOP_TIMEOUT_S = 10.0
MAX_ARM_TIMEOUT_S = 30.0


@dataclass(frozen=True)
class AxisConfig:
    """One motor controller axis on the bus.

    Parameters
    ----------
    node_id
        CAN Simple node id, 0..63.
    direction
        +1 or -1: the sign between motor revolutions and the wheel's angle or speed.
    gear_ratio
        Motor revolutions per output revolution (steering shaft or wheel), > 0.
    offset_rad
        Output angle in [rad] at motor position 0 (steering axes; 0 for drive axes).
    """

    node_id: int
    direction: int = 1
    gear_ratio: float = 1.0
    offset_rad: float = 0.0

    def __post_init__(self) -> None:
        if isinstance(self.node_id, bool) or not isinstance(self.node_id, int):
            raise ConfigurationError(f"node_id: expected an integer, got {self.node_id!r}")
        if not 0 <= self.node_id <= MAX_NODE_ID:
            raise ConfigurationError(
                f"node_id: {self.node_id} is outside 0..{MAX_NODE_ID}; CAN Simple ids have 6 bits"
            )
        if self.direction not in (1, -1):
            raise ConfigurationError(f"direction: must be +1 or -1, got {self.direction!r}")
        if not (math.isfinite(self.gear_ratio) and self.gear_ratio > 0):
            raise ConfigurationError(
                f"gear_ratio: must be a positive finite number, got {self.gear_ratio!r}"
            )
        if not math.isfinite(self.offset_rad):
            raise ConfigurationError(f"offset_rad: must be finite, got {self.offset_rad!r}")

    @property
    def rev_per_rad(self) -> float:
        """Signed motor revolutions per output radian."""
        return self.direction * self.gear_ratio / _TWO_PI


@dataclass(frozen=True)
class CanSettings:
    """Axes, rates and fault thresholds of the CAN loop (see the module docstring for TOML).

    Parameters
    ----------
    steer_axes, drive_axes
        One :class:`AxisConfig` per wheel, in the robot's wheel order.
    control_rate_hz
        Rate of the real-time loop in [Hz].
    encoder_period_s
        Period at which every drive sends ``Get_Encoder_Estimates`` in [s].
    heartbeat_period_s
        Period at which every drive sends ``Heartbeat`` in [s].
    feedback_timeout_s
        An axis whose newest encoder estimate is older than this is stale in [s]
        (default three encoder periods).
    heartbeat_timeout_s
        An axis without a heartbeat for this long is missing in [s].
    drive_watchdog_s
        Command watchdog of the drives in [s]: an armed axis that receives no set-point for
        this long disarms itself with ``WATCHDOG_TIMER_EXPIRED`` (configured on the real
        drives; used by the simulated ones).
    arm_timeout_s
        Longest wait in [s] for every axis to report closed-loop control after arming.
    stop_timeout_s
        Longest controlled stop in [s]; the loop disarms when it is exceeded.
    stop_decel_m_s2
        Rim deceleration of a controlled stop in [m/s²]; None = the smaller linear limit
        of ``Robot.max_body_accel``.
    max_error_frames
        This many CAN error frames within ``error_window_s`` count as a bus fault.
    error_window_s
        Window in [s] for counting error frames.
    max_send_failures
        This many consecutive failed sends count as a bus fault.
    max_feedback_latency_s
        Longest round trip [s] of the latency probe (an endpoint read answered by each
        drive, see :meth:`~mpc4wis.can.driver.DriveBus.probe_latency`); a longer one means
        the feedback arrives late however regularly it arrives.
    latency_probe_period_s
        Period [s] of the latency probe (every axis once per period).
    disarm_confirm_s
        After the disarm, every axis must report IDLE within this time [s]; the axes that
        do not are sent ``Estop``.
    endpoints_file
        ODrive's ``flat_endpoints.json`` of the drives' firmware (path relative to the
        robot file): the endpoint ids through which the loop reads each axis's watchdog
        before arming and probes the feedback latency. None = unknown (the simulated
        drives bring their own table).

    Rates and timeouts are checked against each other (the loop's rate within
    :data:`CONTROL_RATE_RANGE_HZ`, the feedback timeout at least one control period and at
    most :data:`MAX_FEEDBACK_TIMEOUT_S`, the drives' watchdog at least
    :data:`MIN_WATCHDOG_PERIODS` control periods and at most :data:`MAX_DRIVE_WATCHDOG_S`,
    ...); a violation raises :class:`~mpc4wis.errors.ConfigurationError` naming the keys.
    """

    steer_axes: tuple[AxisConfig, ...]
    drive_axes: tuple[AxisConfig, ...]
    control_rate_hz: float = 100.0
    encoder_period_s: float = 0.01
    heartbeat_period_s: float = 0.1
    feedback_timeout_s: float = 0.03
    heartbeat_timeout_s: float = 0.35
    drive_watchdog_s: float = 0.1
    arm_timeout_s: float = 1.0
    stop_timeout_s: float = 1.0
    stop_decel_m_s2: float | None = None
    max_error_frames: int = 5
    error_window_s: float = 1.0
    max_send_failures: int = 3
    max_feedback_latency_s: float = 0.015
    latency_probe_period_s: float = 0.1
    disarm_confirm_s: float = 0.3
    endpoints_file: str | None = None
    _node_index: dict[int, int] = field(init=False, repr=False, compare=False)
    _steer_scale: FloatArray = field(init=False, repr=False, compare=False)
    _steer_offset: FloatArray = field(init=False, repr=False, compare=False)
    _drive_scale: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        steer, drive = tuple(self.steer_axes), tuple(self.drive_axes)
        object.__setattr__(self, "steer_axes", steer)
        object.__setattr__(self, "drive_axes", drive)
        if len(steer) != len(drive) or len(steer) < 2:
            raise ConfigurationError(
                f"steer_axes / drive_axes: expected one steering and one drive axis per wheel "
                f"(at least 2 wheels), got {len(steer)} and {len(drive)}"
            )
        ids = [a.node_id for a in (*steer, *drive)]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise ConfigurationError(
                f"steer_node_ids / drive_node_ids: node id(s) {dup} are used twice; "
                "give every axis its own node id"
            )
        check_fields(
            self,
            positive=(
                "control_rate_hz",
                "encoder_period_s",
                "heartbeat_period_s",
                "feedback_timeout_s",
                "heartbeat_timeout_s",
                "drive_watchdog_s",
                "arm_timeout_s",
                "stop_timeout_s",
                "error_window_s",
                "max_feedback_latency_s",
                "latency_probe_period_s",
                "disarm_confirm_s",
            ),
            prefix="[can].",
        )
        if self.stop_decel_m_s2 is not None and not (
            math.isfinite(self.stop_decel_m_s2) and self.stop_decel_m_s2 > 0
        ):
            raise ConfigurationError(
                f"[can].stop_decel_m_s2: must be positive, got {self.stop_decel_m_s2!r}"
            )
        check_integer(self.max_error_frames, "[can].max_error_frames")
        check_integer(self.max_send_failures, "[can].max_send_failures")
        if self.feedback_timeout_s < self.encoder_period_s:
            raise ConfigurationError(
                f"[can].feedback_timeout_s ({self.feedback_timeout_s}) is shorter than one "
                f"encoder period ({self.encoder_period_s}); make it at least 2-3 periods"
            )
        if self.heartbeat_timeout_s < self.heartbeat_period_s:
            raise ConfigurationError(
                f"[can].heartbeat_timeout_s ({self.heartbeat_timeout_s}) is shorter than one "
                f"heartbeat period ({self.heartbeat_period_s}); make it at least 2-3 periods"
            )
        self._cross_check()
        object.__setattr__(self, "_node_index", {node: i for i, node in enumerate(ids)})
        for name, values in (
            ("_steer_scale", [a.rev_per_rad for a in steer]),
            ("_steer_offset", [a.offset_rad for a in steer]),
            ("_drive_scale", [a.rev_per_rad for a in drive]),
        ):
            array = np.array(values, dtype=np.float64)
            array.setflags(write=False)
            object.__setattr__(self, name, array)

    def _cross_check(self) -> None:
        """Check the rates and timeouts against each other and against their limits."""
        lo, hi = CONTROL_RATE_RANGE_HZ
        rate, period = self.control_rate_hz, 1.0 / self.control_rate_hz
        checks = (
            (
                lo <= rate <= hi,
                f"[can].control_rate_hz ({rate:g}) must lie in {lo:g}..{hi:g} Hz: slower "
                "feeds the drives' watchdog and ramps a stop too coarsely, faster cannot keep "
                "its deadlines in Python",
            ),
            (
                period <= self.feedback_timeout_s <= MAX_FEEDBACK_TIMEOUT_S,
                f"[can].feedback_timeout_s ({self.feedback_timeout_s:g} s) must lie between one "
                f"control period ({period:g} s = 1 / [can].control_rate_hz) and "
                f"{MAX_FEEDBACK_TIMEOUT_S:g} s (longer drives blind for that long)",
            ),
            (
                self.heartbeat_timeout_s <= MAX_HEARTBEAT_TIMEOUT_S,
                f"[can].heartbeat_timeout_s ({self.heartbeat_timeout_s:g} s) must be at most "
                f"{MAX_HEARTBEAT_TIMEOUT_S:g} s",
            ),
            (
                MIN_WATCHDOG_PERIODS * period <= self.drive_watchdog_s <= MAX_DRIVE_WATCHDOG_S,
                f"[can].drive_watchdog_s ({self.drive_watchdog_s:g} s) must lie between "
                f"{MIN_WATCHDOG_PERIODS} control periods ({MIN_WATCHDOG_PERIODS * period:g} s at "
                f"[can].control_rate_hz = {rate:g}; shorter trips on jitter) and "
                f"{MAX_DRIVE_WATCHDOG_S:g} s (a hung host lets the robot drive on that long)",
            ),
            (
                2.0 * period <= self.stop_timeout_s <= MAX_STOP_TIMEOUT_S,
                f"[can].stop_timeout_s ({self.stop_timeout_s:g} s) must lie between two control "
                f"periods ({2.0 * period:g} s) and {MAX_STOP_TIMEOUT_S:g} s",
            ),
            (
                self.heartbeat_period_s <= self.arm_timeout_s <= MAX_ARM_TIMEOUT_S,
                f"[can].arm_timeout_s ({self.arm_timeout_s:g} s) must lie between one heartbeat "
                f"period ([can].heartbeat_period_s = {self.heartbeat_period_s:g} s) and "
                f"{MAX_ARM_TIMEOUT_S:g} s",
            ),
            (
                self.disarm_confirm_s >= self.heartbeat_period_s,
                f"[can].disarm_confirm_s ({self.disarm_confirm_s:g} s) must be at least one "
                f"heartbeat period ([can].heartbeat_period_s = {self.heartbeat_period_s:g} s): "
                "the IDLE state is confirmed by a heartbeat",
            ),
            (
                self.latency_probe_period_s >= period,
                f"[can].latency_probe_period_s ({self.latency_probe_period_s:g} s) must be at "
                f"least one control period ({period:g} s)",
            ),
        )
        for ok, message in checks:
            if not ok:
                raise ConfigurationError(message)

    def check_robot(self, robot: Robot) -> None:
        """Check the stop against the robot: the ramp from full speed fits the timeout.

        Raises
        ------
        ConfigurationError
            When a controlled stop from the robot's largest wheel speed would always end by
            ``stop_timeout_s`` instead of at rest.
        """
        ramp_s = robot.max_wheel_speed_rad_s / self.stop_decel_rad_s2(robot)
        if ramp_s > self.stop_timeout_s:
            raise ConfigurationError(
                f"[can].stop_timeout_s ({self.stop_timeout_s:g} s) is shorter than a controlled "
                f"stop from full speed ({ramp_s:.3g} s at [can].stop_decel_m_s2 = "
                f"{self.stop_decel_rad_s2(robot) * robot.wheel_radius_m:g} m/s²): raise it or "
                "the deceleration"
            )

    # -- derived -----------------------------------------------------------------------------
    @property
    def n_wheels(self) -> int:
        """Number of wheels N."""
        return len(self.steer_axes)

    @property
    def axes(self) -> tuple[AxisConfig, ...]:
        """All 2N axes: the steering axes (index 0..N-1), then the drive axes (N..2N-1)."""
        return (*self.steer_axes, *self.drive_axes)

    @property
    def node_ids(self) -> tuple[int, ...]:
        """Node id of every axis in :attr:`axes` order."""
        return tuple(a.node_id for a in self.axes)

    @property
    def period_s(self) -> float:
        """Control period in [s]."""
        return 1.0 / self.control_rate_hz

    def axis_index(self, node_id: int) -> int | None:
        """Return the index in :attr:`axes` of ``node_id``, or None when it is not configured."""
        return self._node_index.get(node_id)

    def is_steer_node(self, node_id: int) -> bool:
        """Return True when ``node_id`` is a steering axis."""
        index = self._node_index.get(node_id)
        return index is not None and index < self.n_wheels

    def stop_decel_rad_s2(self, robot: Robot) -> float:
        """Return the wheel deceleration of a controlled stop in [rad/s²]."""
        rim = self.stop_decel_m_s2
        if rim is None:
            rim = float(min(robot.max_body_accel[0], robot.max_body_accel[1]))
        return rim / robot.wheel_radius_m

    def stop_cycles_bound(self, robot: Robot, speed_rad_s: float | None = None) -> int:
        """Return the most control cycles a controlled stop takes from ``speed_rad_s``.

        The loop scales every drive set-point down linearly at :meth:`stop_decel_rad_s2`
        (fastest wheel) and disarms in the cycle after the set-points reach zero, and never
        later than :attr:`stop_timeout_s`. ``speed_rad_s`` defaults to the robot's largest
        wheel speed.
        """
        speed = robot.max_wheel_speed_rad_s if speed_rad_s is None else abs(speed_rad_s)
        ramp = math.ceil(speed / (self.stop_decel_rad_s2(robot) * self.period_s) - 1e-9)
        timeout = math.ceil(self.stop_timeout_s / self.period_s - 1e-9)
        return min(ramp, timeout) + 2

    def stop_time_bound_s(
        self, robot: Robot, speed_rad_s: float | None = None, gap_s: float | None = None
    ) -> float:
        """Return the longest controlled stop [s] from ``speed_rad_s`` to the disarm.

        The ramp (at :meth:`stop_decel_rad_s2`, never longer than :attr:`stop_timeout_s`)
        plus two cycle gaps: the cycle that sends the zero set-points and the one that
        disarms. ``gap_s`` is the largest gap between two cycles (default: one period; an
        overloaded loop's is longer).
        """
        speed = robot.max_wheel_speed_rad_s if speed_rad_s is None else abs(speed_rad_s)
        ramp = min(speed / self.stop_decel_rad_s2(robot), self.stop_timeout_s)
        return ramp + 2.0 * (self.period_s if gap_s is None else max(gap_s, self.period_s))

    # -- conversions -------------------------------------------------------------------------
    def steer_to_motor_rev(self, steer_rad: ArrayLike) -> FloatArray:
        """(N,) steering angles [rad] -> motor positions [rev]."""
        out: FloatArray = (np.asarray(steer_rad, dtype=np.float64) - self._steer_offset) * (
            self._steer_scale
        )
        return out

    def motor_rev_to_steer(self, position_rev: ArrayLike) -> FloatArray:
        """(N,) motor positions [rev] -> steering angles [rad]."""
        out: FloatArray = (
            np.asarray(position_rev, dtype=np.float64) / self._steer_scale + self._steer_offset
        )
        return out

    def steer_rate_to_motor_rev_s(self, steer_rate_rad_s: ArrayLike) -> FloatArray:
        """(N,) steering rates [rad/s] -> motor velocities [rev/s]."""
        out: FloatArray = np.asarray(steer_rate_rad_s, dtype=np.float64) * self._steer_scale
        return out

    def speed_to_motor_rev_s(self, speed_rad_s: ArrayLike) -> FloatArray:
        """(N,) wheel speeds [rad/s] -> motor velocities [rev/s]."""
        out: FloatArray = np.asarray(speed_rad_s, dtype=np.float64) * self._drive_scale
        return out

    def motor_rev_s_to_speed(self, velocity_rev_s: ArrayLike) -> FloatArray:
        """(N,) motor velocities [rev/s] -> wheel speeds [rad/s]."""
        out: FloatArray = np.asarray(velocity_rev_s, dtype=np.float64) / self._drive_scale
        return out

    # -- constructors ------------------------------------------------------------------------
    @classmethod
    def default(cls, robot: Robot, **overrides: Any) -> CanSettings:
        """Return the paper robot's layout: steering nodes 0..N-1, drive nodes N..2N-1."""
        n = robot.n_wheels
        return cls(
            steer_axes=tuple(AxisConfig(node_id=i) for i in range(n)),
            drive_axes=tuple(AxisConfig(node_id=n + i) for i in range(n)),
            **overrides,
        )

    @classmethod
    def from_mapping(
        cls, table: Mapping[str, Any] | None, robot: Robot, source: str = "[can]"
    ) -> CanSettings:
        """Build the settings from a parsed ``[can]`` table (None = the defaults)."""
        from mpc4wis.schema import Document

        if table is None:
            return cls.default(robot)
        return cls.from_document(Document("robot file", source, "", {"can": table}), robot)

    @classmethod
    def from_document(cls, document: Any, robot: Robot) -> CanSettings:
        """Build the settings from the ``[can]`` table of a parsed robot file."""
        from mpc4wis.schema import CanTable, validate

        table = document.data.get("can")
        if table is None:
            return cls.default(robot)
        spec = validate(CanTable, document, table, ("can",))
        n = robot.n_wheels

        def per_wheel(key: str, default: list[Any]) -> list[Any]:
            values = getattr(spec, key)
            if values is None:
                return default
            if len(values) == 1:
                return list(values) * n
            if len(values) != n:
                raise document.error(
                    ("can", key),
                    f"expected {n} values (one per wheel) or one value, got {len(values)}",
                )
            return list(values)

        steer_ids = per_wheel("steer_node_ids", list(range(n)))
        drive_ids = per_wheel("drive_node_ids", list(range(n, 2 * n)))
        steer_dir = per_wheel("steer_direction", [1] * n)
        drive_dir = per_wheel("drive_direction", [1] * n)
        steer_gear = per_wheel("steer_gear_ratio", [1.0] * n)
        drive_gear = per_wheel("drive_gear_ratio", [1.0] * n)
        offsets = per_wheel("steer_offset_deg", [0.0] * n)
        kwargs = {
            k: v
            for k, v in spec.model_dump(exclude_none=True).items()
            if k not in CanTable.per_wheel_keys
        }
        if spec.endpoints_file is not None:
            # relative to the robot file, so that the pair can move together
            base = Path(document.source).parent if document.source else Path(".")
            endpoints = base / spec.endpoints_file
            if not endpoints.is_file():
                raise document.error(
                    ("can", "endpoints_file"),
                    f"no file {str(endpoints)!r}; give the flat_endpoints.json of the drives' "
                    "firmware (ODrive publishes one per firmware release)",
                )
            kwargs["endpoints_file"] = str(endpoints)
        try:
            steer = tuple(
                AxisConfig(
                    int(steer_ids[i]),
                    int(steer_dir[i]),
                    float(steer_gear[i]),
                    math.radians(float(offsets[i])),
                )
                for i in range(n)
            )
            drive = tuple(
                AxisConfig(int(drive_ids[i]), int(drive_dir[i]), float(drive_gear[i]))
                for i in range(n)
            )
            settings = cls(steer_axes=steer, drive_axes=drive, **kwargs)
            settings.check_robot(robot)
            return settings
        except ConfigurationError as exc:
            # a message "[can].key: ..." names its key: point at that key's line
            message = str(exc).removeprefix("[can].")
            key = message.split(":", 1)[0]
            loc = ("can", key) if key in CanTable.model_fields else ("can",)
            raise document.error(loc, message) from exc

    @classmethod
    def from_toml(cls, path: str | Path, robot: Robot) -> CanSettings:
        """Read the ``[can]`` table of a robot file (the defaults when it has none)."""
        return load_can_settings(path, robot)


def load_robot_file(path: str | Path | None) -> tuple[Robot, CanSettings]:
    """Return the robot of a robot file and its CAN settings, reading the file once.

    None = the paper robot with the default CAN layout.

    Raises
    ------
    ConfigurationError
        When the file cannot be read, or its robot or ``[can]`` tables are wrong.
    """
    from mpc4wis.schema import read_toml

    if path is None:
        robot = Robot.paper()
        return robot, CanSettings.default(robot)
    document = read_toml(path, "robot file")
    robot = Robot.from_document(document)
    return robot, CanSettings.from_document(document, robot)


def load_can_settings(path: str | Path | None, robot: Robot) -> CanSettings:
    """Return the CAN settings of a robot file (the paper layout when ``path`` is None).

    Raises
    ------
    ConfigurationError
        When the file cannot be read or the ``[can]`` table is wrong.
    """
    from mpc4wis.schema import read_toml

    if path is None:
        return CanSettings.default(robot)
    return CanSettings.from_document(read_toml(path, "robot file"), robot)
