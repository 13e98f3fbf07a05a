"""The MuJoCo plant against the kinematic plant: one scripted drive, two simulations.

A :class:`ValidationScript` is a list of :class:`Segment` s, each a body-velocity target
held for a while (straight, sideways, diagonal, rotation, arc, reversal, stop) or a
steering step at rest. :func:`script_commands` turns it into the wheel commands a policy
sends at the control rate: the body velocity ramps from one target to the next along a
straight line in velocity space at the robot's ``max_body_accel`` (a realigning segment
first stops, turns the wheels at rest and only then accelerates), and eq. (5)
(:func:`mpc4wis.model.inverse_kinematics`, policy ``"basic"``) gives every tick's steering
angles and drive speeds; a wheel whose contact velocity vanishes keeps its last angle.

:func:`compare_plants` steps a :class:`~mpc4wis.sim.plant.Plant` and a
:class:`~mpc4wis.sim.mujoco_plant.MujocoPlant` with the same commands and returns a
:class:`PlantComparison`: both trajectories, their divergence, both scrub integrals, the
steering step response of both, and summary numbers per segment. Pure mathematics: no
file I/O; :meth:`PlantComparison.plot` draws it (matplotlib, imported lazily).

Definitions
-----------
* position divergence: ``|xy_mujoco - xy_kinematic|`` in [m]; yaw divergence:
  ``yaw_mujoco - yaw_kinematic`` wrapped to (-π, π] [rad]. Both accumulate over the script
  (a segment inherits the divergence of the ones before it; ``growth`` is its own share).
* step response, per wheel, on the angle normalised as ``y = (θ - θ(0)) / (θ_cmd - θ(0))``
  with ``θ(0)`` the actual angle when the step is commanded: rise time from ``y = 0.1``
  to ``y = 0.9``, settling time from the step to the moment after which ``|y - 1|`` stays
  within 2 %, overshoot ``max(y) - 1`` (at least 0). Crossings are interpolated linearly
  between control ticks. Settled to the command, not to the final value: a servo with a
  steady-state error beyond 2 % never settles (None). The summary takes the slowest wheel.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from mpc4wis.errors import ConfigurationError, check_fields, check_positive
from mpc4wis.geometry import FloatArray, compose_pose, invert_pose, wrap_angles
from mpc4wis.model import (
    SINGULAR_SPEED_M_S,
    Robot,
    WheelCommand,
    contact_velocities,
    inverse_kinematics,
)
from mpc4wis.sim.plant import Plant, PlantSettings

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from mpc4wis.sim.mujoco_plant import MujocoPlantSettings

__all__ = [
    "PlantComparison",
    "ScriptCommands",
    "Segment",
    "SegmentSummary",
    "StepMetrics",
    "ValidationScript",
    "compare_plants",
    "script_commands",
    "step_metrics",
    "validation_script",
]

#: The step-response thresholds: rise from 10 % to 90 %, settled within 2 %.
RISE_LIMITS = (0.1, 0.9)
SETTLING_BAND = 0.02
#: A realigning segment holds the wheels at rest this long beyond the steering ramp [s].
ALIGN_SETTLE_S = 0.2
#: Tolerance of the limit checks on a script (body velocity, steering range).
_TOL = 1e-9


def _ro(values: Any, dtype: Any = np.float64) -> Any:
    out = np.array(values, dtype=dtype)
    out.setflags(write=False)
    return out


# ---------------------------------------------------------------------------------------
# The script
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Segment:
    """One piece of a validation script.

    Parameters
    ----------
    name
        A label (unique within a script).
    duration_s
        Duration in [s], a whole number of control periods.
    velocity
        Target body velocity ``(vx, vy, wz)`` in [m/s, m/s, rad/s], reached from the
        previous segment's by a straight-line ramp at the robot's ``max_body_accel``.
    steer_step_rad
        None: a motion segment. A number: a steering step at rest instead, of this size in
        [rad], on every wheel from the angle commanded at the end of the previous segment
        (drive speeds zero; ``velocity`` must be zero and the robot at rest).
    realign
        Stop first (at the acceleration limits), turn the wheels at rest to the target's
        angles (at ``Robot.max_steer_rate_rad_s``, then :data:`ALIGN_SETTLE_S` more) and
        only then accelerate, as a drive with limited steering changes from one kind of
        motion to another without dragging its wheels. False: ramp straight from the
        previous velocity (wheels turn, and may flip, while moving).
    """

    name: str
    duration_s: float
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    steer_step_rad: float | None = None
    realign: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigurationError(f"name: a segment needs a non-empty name, got {self.name!r}")
        check_fields(self, positive=("duration_s",))
        try:
            velocity = tuple(float(v) for v in self.velocity)
        except (TypeError, ValueError) as exc:
            raise ConfigurationError(
                f"velocity: segment {self.name!r} needs 3 numbers (vx, vy, wz), "
                f"got {self.velocity!r}"
            ) from exc
        if len(velocity) != 3 or not all(math.isfinite(v) for v in velocity):
            raise ConfigurationError(
                f"velocity: segment {self.name!r} needs 3 finite numbers (vx, vy, wz), "
                f"got {self.velocity!r}"
            )
        object.__setattr__(self, "velocity", velocity)
        step = self.steer_step_rad
        if step is not None:
            if isinstance(step, bool) or not isinstance(step, int | float):
                raise ConfigurationError(
                    f"steer_step_rad: segment {self.name!r}: expected a number, got {step!r}"
                )
            if not math.isfinite(step) or step == 0.0:
                raise ConfigurationError(
                    f"steer_step_rad: segment {self.name!r}: a step must be finite and "
                    f"non-zero, got {step!r}"
                )
            if any(velocity):
                raise ConfigurationError(
                    f"velocity: segment {self.name!r} is a steering step at rest; give it "
                    f"velocity (0, 0, 0), got {velocity}"
                )
            object.__setattr__(self, "steer_step_rad", float(step))
        if not isinstance(self.realign, bool):
            raise ConfigurationError(
                f"realign: segment {self.name!r}: expected True or False, got {self.realign!r}"
            )

    @property
    def is_step(self) -> bool:
        """True for a steering step at rest."""
        return self.steer_step_rad is not None


@dataclass(frozen=True)
class ValidationScript:
    """Segments driven one after the other at a control period.

    Parameters
    ----------
    segments
        The segments in order; at most one steering step.
    dt_s
        Control period in [s] (0.01: 100 Hz).
    """

    segments: tuple[Segment, ...]
    dt_s: float = 0.01

    def __post_init__(self) -> None:
        segments = tuple(self.segments)
        object.__setattr__(self, "segments", segments)
        check_fields(self, positive=("dt_s",))
        if not segments:
            raise ConfigurationError("segments: a script needs at least one segment")
        if not all(isinstance(s, Segment) for s in segments):
            raise ConfigurationError("segments: every entry must be a Segment")
        names = [s.name for s in segments]
        if len(set(names)) != len(names):
            raise ConfigurationError(f"segments: names must be unique, got {names}")
        if sum(s.is_step for s in segments) > 1:
            raise ConfigurationError(
                "segments: at most one steering step per script (its response is the one "
                "the comparison measures); split the script"
            )
        for s in segments:
            ticks = s.duration_s / self.dt_s
            if round(ticks) < 1 or abs(ticks - round(ticks)) > 1e-6:
                raise ConfigurationError(
                    f"duration_s: segment {s.name!r} lasts {s.duration_s} s, not a whole "
                    f"number of {self.dt_s} s control periods"
                )

    @property
    def ticks(self) -> NDArray[np.intp]:
        """(S,) control ticks of each segment."""
        return np.array([round(s.duration_s / self.dt_s) for s in self.segments], dtype=np.intp)

    @property
    def duration_s(self) -> float:
        """Total duration in [s]."""
        return float(self.ticks.sum() * self.dt_s)


def validation_script(hold_s: float = 3.0, dt_s: float = 0.01) -> ValidationScript:
    """Return the standard script: every kind of motion of a 4WIS drive once.

    forward (0.3 m/s); sideways (0.3 m/s), diagonal (0.2, 0.2 m/s), pure rotation
    (0.5 rad/s) and an arc (0.3 m/s with 0.4 rad/s), each after stopping and turning the
    wheels at rest; straight again (ramped from the arc while moving), a reversal through
    zero to -0.3 m/s, a stop, and a steering step of 90° at rest.

    Parameters
    ----------
    hold_s
        Duration of a motion segment in [s]; the realigning ones last 1 s longer (their
        stop and turn), the stop 1 s and the step ``max(1, 2 hold_s / 3)`` s. Rounded to
        control periods.
    dt_s
        Control period in [s].
    """
    if not (isinstance(hold_s, int | float) and math.isfinite(hold_s) and hold_s > 0):
        raise ConfigurationError(f"hold_s: must be a positive duration, got {hold_s!r}")
    dt_s = check_positive(dt_s, "dt_s")

    def ticks(duration_s: float) -> float:
        return max(1, round(duration_s / dt_s)) * dt_s

    hold, turn = ticks(hold_s), ticks(hold_s + 1.0)
    return ValidationScript(
        (
            Segment("forward", hold, (0.3, 0.0, 0.0)),
            Segment("sideways", turn, (0.0, 0.3, 0.0), realign=True),
            Segment("diagonal", turn, (0.2, 0.2, 0.0), realign=True),
            Segment("rotation", turn, (0.0, 0.0, 0.5), realign=True),
            Segment("arc", turn, (0.3, 0.0, 0.4), realign=True),
            Segment("straight", hold, (0.3, 0.0, 0.0)),
            Segment("reversal", hold, (-0.3, 0.0, 0.0)),
            Segment("stop", ticks(1.0), (0.0, 0.0, 0.0)),
            Segment(
                "steer step", ticks(max(1.0, 2.0 * hold_s / 3.0)), steer_step_rad=0.5 * math.pi
            ),
        ),
        dt_s=dt_s,
    )


@dataclass(frozen=True)
class ScriptCommands:
    """A script as the control ticks' commands (arrays read-only).

    Attributes
    ----------
    t_s
        (K,) start time of each tick in [s]; tick ``k`` holds its command over
        ``[t_k, t_k + dt_s)``.
    velocity
        (K, 3) commanded body velocity in [m/s, m/s, rad/s].
    steer_rad, speed_rad_s
        (K, N) wheel commands: steering angles [rad], drive speeds [rad/s].
    segment
        (K,) index of each tick's segment.
    boundaries_s
        (S + 1,) segment start times and the script's end in [s].
    names
        The segments' names.
    dt_s
        Control period in [s].
    step_segment
        Index of the steering-step segment, None without one.
    initial_steer_rad
        (N,) steering angles at t = 0 (0 clipped into each range, as the plants start).
    """

    t_s: FloatArray
    velocity: FloatArray
    steer_rad: FloatArray
    speed_rad_s: FloatArray
    segment: NDArray[np.intp]
    boundaries_s: FloatArray
    names: tuple[str, ...]
    dt_s: float
    step_segment: int | None
    initial_steer_rad: FloatArray

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def command(self, k: int) -> WheelCommand:
        """Return tick ``k``'s :class:`~mpc4wis.model.WheelCommand`."""
        return WheelCommand(self.steer_rad[k], self.speed_rad_s[k])

    def reference_pose(self) -> FloatArray:
        """Return the (K + 1, 3) pose of the commanded body velocity, from the origin.

        The ideal drive: the commanded velocity integrated with the midpoint heading of
        every tick; row ``k`` is the pose at ``t_k`` (the last one at the script's end).
        """
        dt = self.dt_s
        wz = self.velocity[:, 2]
        yaw = np.concatenate([[0.0], np.cumsum(wz * dt)])
        mid = yaw[:-1] + 0.5 * dt * wz
        c, s = np.cos(mid), np.sin(mid)
        vx, vy = self.velocity[:, 0], self.velocity[:, 1]
        x = np.concatenate([[0.0], np.cumsum((vx * c - vy * s) * dt)])
        y = np.concatenate([[0.0], np.cumsum((vx * s + vy * c) * dt)])
        return np.stack([x, y, wrap_angles(yaw)], axis=1)


def _ramp(v0: FloatArray, v1: FloatArray, n: int, dt: float, accel: FloatArray) -> FloatArray:
    """Return (n, 3) velocities from ``v0`` towards ``v1`` on a straight line in velocity space.

    Each axis stays within its acceleration limit ``accel``; tick ``k`` (0-based) holds the
    velocity reached ``(k + 1) dt`` after the start, exactly ``v1`` once the ramp is over.
    """
    delta = v1 - v0
    ramp_s = float(np.max(np.abs(delta) / accel))
    tau = np.arange(1, n + 1, dtype=np.float64) * dt
    frac = np.ones(n) if ramp_s == 0.0 else np.minimum(1.0, tau / ramp_s)
    v: FloatArray = v0 + frac[:, None] * delta
    v[frac >= 1.0] = v1
    return v


def _forward_fill(values: FloatArray, valid: NDArray[np.bool_], first: FloatArray) -> FloatArray:
    """Return ``values`` (K, N) with every invalid entry replaced by the last valid one above.

    Entries before a column's first valid one take ``first`` (N,).
    """
    k = np.arange(values.shape[0])[:, None]
    last = np.maximum.accumulate(np.where(valid, k, -1), axis=0)
    cols = np.broadcast_to(np.arange(values.shape[1]), values.shape)
    filled = values[np.maximum(last, 0), cols]
    out: FloatArray = np.where(last >= 0, filled, first)
    return out


def _wheel_commands(
    robot: Robot, velocity: FloatArray, previous: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Return eq. (5)'s steering (K, N) and speeds for ``velocity`` (K, 3).

    A wheel whose contact velocity vanishes keeps its last angle (``previous`` (N,) before
    the first tick) at zero speed.
    """
    command = inverse_kinematics(robot, velocity, "basic")
    moving = np.linalg.norm(contact_velocities(robot, velocity), axis=-1) >= SINGULAR_SPEED_M_S
    steer = _forward_fill(np.asarray(command.steer_rad), moving, previous)
    speed: FloatArray = np.where(moving, command.speed_rad_s, 0.0)
    return steer, speed


def _segment_commands(
    robot: Robot,
    seg: Segment,
    n: int,
    dt: float,
    v0: FloatArray,
    steer0: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Return one segment's (n, 3) velocities and (n, N) steering angles and drive speeds.

    ``v0`` and ``steer0`` are the velocity and the steering angles commanded at the end of
    the previous segment.
    """
    lo = np.asarray(robot.steer_min_rad, dtype=np.float64)
    hi = np.asarray(robot.steer_max_rad, dtype=np.float64)
    accel = np.asarray(robot.max_body_accel, dtype=np.float64)
    wheels = robot.n_wheels
    if seg.steer_step_rad is not None:
        if np.any(v0 != 0.0):
            raise ConfigurationError(
                f"segments: the steering step {seg.name!r} must start at rest, but the body "
                f"velocity is {tuple(v0.round(6).tolist())} when it begins; put a segment "
                "with velocity (0, 0, 0), long enough to stop, before it"
            )
        target = steer0 + seg.steer_step_rad
        if np.any(target < lo - _TOL) or np.any(target > hi + _TOL):
            raise ConfigurationError(
                f"steer_step_rad: the step {seg.name!r} takes the wheels from "
                f"{np.degrees(steer0).round(1).tolist()} deg to "
                f"{np.degrees(target).round(1).tolist()} deg, outside their steering ranges; "
                "make it smaller or precede it by another heading"
            )
        return np.zeros((n, 3)), np.tile(target, (n, 1)), np.zeros((n, wheels))
    target_v = np.asarray(seg.velocity, dtype=np.float64)
    limit = np.asarray(robot.max_body_velocity, dtype=np.float64)
    if np.any(np.abs(target_v) > limit + _TOL):
        raise ConfigurationError(
            f"velocity: segment {seg.name!r} asks for {tuple(target_v.tolist())}, beyond the "
            f"robot's max_body_velocity {tuple(limit.tolist())}"
        )
    if not seg.realign or not np.any(target_v):
        velocity = _ramp(v0, target_v, n, dt, accel)
        steer, speed = _wheel_commands(robot, velocity, steer0)
        return velocity, steer, speed
    # Stop, turn the wheels at rest to the target's angles, then accelerate.
    stop_n = math.ceil(float(np.max(np.abs(v0) / accel)) / dt - 1e-9)
    stopping = _ramp(v0, np.zeros(3), stop_n, dt, accel)
    steer_stop, speed_stop = _wheel_commands(robot, stopping, steer0)
    at_rest = steer_stop[-1] if stop_n else steer0
    goal, _ = _wheel_commands(robot, target_v[None], at_rest)
    turn = float(np.max(np.abs(goal[0] - at_rest)))
    align_n = (
        0 if turn < 1e-9 else math.ceil((turn / robot.max_steer_rate_rad_s + ALIGN_SETTLE_S) / dt)
    )
    go_n = n - stop_n - align_n
    if go_n < 1:
        raise ConfigurationError(
            f"duration_s: segment {seg.name!r} needs more than {(stop_n + align_n) * dt:.2f} s "
            f"to stop and turn its wheels by up to {math.degrees(turn):.0f} deg; make it "
            "longer"
        )
    going = _ramp(np.zeros(3), target_v, go_n, dt, accel)
    steer_go, speed_go = _wheel_commands(robot, going, goal[0])
    velocity = np.concatenate([stopping, np.zeros((align_n, 3)), going])
    steer = np.concatenate([steer_stop, np.tile(goal[0], (align_n, 1)), steer_go])
    speed = np.concatenate([speed_stop, np.zeros((align_n, wheels)), speed_go])
    return velocity, steer, speed


def script_commands(robot: Robot, script: ValidationScript) -> ScriptCommands:
    """Return the wheel commands of ``script`` for ``robot`` at the script's control rate.

    Parameters
    ----------
    robot
        The drive.
    script
        The segments.

    Returns
    -------
    ScriptCommands
        Every tick's body velocity and wheel command.

    Raises
    ------
    ConfigurationError
        A target beyond ``Robot.max_body_velocity``, a steering step that does not start at
        rest or would leave a wheel's steering range, a realigning segment too short to
        stop and turn its wheels.
    """
    if not isinstance(robot, Robot):
        raise ConfigurationError(f"robot: expected a Robot, got {type(robot)!r}")
    if not isinstance(script, ValidationScript):
        raise ConfigurationError(f"script: expected a ValidationScript, got {type(script)!r}")
    ticks = script.ticks
    dt = script.dt_s
    rest = np.clip(0.0, robot.steer_min_rad, robot.steer_max_rad).astype(np.float64)
    v0, steer0 = np.zeros(3), rest
    parts: list[tuple[FloatArray, FloatArray, FloatArray]] = []
    for seg, n in zip(script.segments, ticks.tolist(), strict=True):
        part = _segment_commands(robot, seg, n, dt, v0, steer0)
        parts.append(part)
        v0, steer0 = part[0][-1], part[1][-1]
    velocity, steer, speed = (np.concatenate(p) for p in zip(*parts, strict=True))
    step_index = next((j for j, s in enumerate(script.segments) if s.is_step), None)
    return ScriptCommands(
        t_s=_ro(np.arange(int(ticks.sum())) * dt),
        velocity=_ro(velocity),
        steer_rad=_ro(steer),
        speed_rad_s=_ro(speed),
        segment=_ro(np.repeat(np.arange(len(ticks)), ticks), np.intp),
        boundaries_s=_ro(np.concatenate([[0], np.cumsum(ticks)]) * dt),
        names=tuple(s.name for s in script.segments),
        dt_s=dt,
        step_segment=step_index,
        initial_steer_rad=_ro(rest),
    )


# ---------------------------------------------------------------------------------------
# Step response
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StepMetrics:
    """A steering step response, its slowest wheel.

    Attributes
    ----------
    rise_time_s
        10-90 % rise time in [s]; None if some wheel never reaches 90 %.
    settling_time_s
        Time from the step until every wheel stays within 2 % of the commanded step, in
        [s]; None if some wheel is outside the band at the end.
    overshoot
        Largest overshoot as a fraction of the step (0: none).
    final_error_rad
        Largest ``|θ - θ_cmd|`` at the end in [rad].
    """

    rise_time_s: float | None
    settling_time_s: float | None
    overshoot: float
    final_error_rad: float

    def to_dict(self) -> dict[str, float | None]:
        """Return the numbers as JSON-friendly data."""
        return {
            "rise_time_s": self.rise_time_s,
            "settling_time_s": self.settling_time_s,
            "overshoot": self.overshoot,
            "final_error_rad": self.final_error_rad,
        }


def _first_crossing(t: FloatArray, y: FloatArray, level: float) -> FloatArray:
    """Return each column's first time ``y >= level``, interpolated (NaN: never)."""
    above = y >= level
    idx = np.argmax(above, axis=0)
    cols = np.arange(y.shape[1])
    hit = above[idx, cols]
    prev = np.maximum(idx - 1, 0)
    y0, y1 = y[prev, cols], y[idx, cols]
    span = np.where(y1 > y0, y1 - y0, 1.0)
    frac = np.where(idx > 0, np.clip((level - y0) / span, 0.0, 1.0), 0.0)
    out: FloatArray = np.where(hit, t[prev] + frac * (t[idx] - t[prev]), np.nan)
    return out


def step_metrics(t_s: FloatArray, angle_rad: FloatArray, command_rad: FloatArray) -> StepMetrics:
    """Return the step metrics of a steering response (see the module's definitions).

    Parameters
    ----------
    t_s
        (M,) times from the step in [s] (``t_s[0] = 0``: the step is commanded).
    angle_rad
        (M, N) actual steering angles [rad].
    command_rad
        (N,) commanded angles after the step [rad].
    """
    t = np.asarray(t_s, dtype=np.float64)
    theta = np.asarray(angle_rad, dtype=np.float64)
    target = np.asarray(command_rad, dtype=np.float64)
    if t.ndim != 1 or theta.shape[:1] != t.shape or theta.ndim != 2 or len(t) < 2:
        raise ConfigurationError(
            f"angle_rad: expected (M, N) angles at M >= 2 times, got {theta.shape} "
            f"against {t.shape}"
        )
    size = target - theta[0]
    if np.any(np.abs(size) < 1e-9):
        raise ConfigurationError("command_rad: the step has zero size for some wheel")
    y = (theta - theta[0]) / size
    lo, hi = _first_crossing(t, y, RISE_LIMITS[0]), _first_crossing(t, y, RISE_LIMITS[1])
    rise = hi - lo
    err = np.abs(y - 1.0)
    outside = err > SETTLING_BAND
    last = len(t) - 1 - np.argmax(outside[::-1], axis=0)  # last sample outside the band
    cols = np.arange(y.shape[1])
    nxt = np.minimum(last + 1, len(t) - 1)
    e0, e1 = err[last, cols], err[nxt, cols]
    frac = np.clip((e0 - SETTLING_BAND) / np.where(e0 > e1, e0 - e1, 1.0), 0.0, 1.0)
    settle = np.where(last < len(t) - 1, t[last] + frac * (t[nxt] - t[last]), np.nan)
    settle = np.where(outside.any(axis=0), settle, 0.0)
    overshoot = float(max(0.0, float(np.max(y)) - 1.0))

    def worst(values: FloatArray) -> float | None:
        return None if np.isnan(values).any() else float(np.max(values))

    return StepMetrics(
        rise_time_s=worst(rise),
        settling_time_s=worst(settle),
        overshoot=overshoot,
        final_error_rad=float(np.max(np.abs(theta[-1] - target))),
    )


# ---------------------------------------------------------------------------------------
# The comparison
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SegmentSummary:
    """The two plants over one segment.

    Attributes
    ----------
    name
        The segment's name.
    start_s, end_s
        Its time span in [s].
    divergence_m
        Position divergence at its end in [m] (accumulated since t = 0).
    growth_m
        Position divergence at its end minus at its start in [m].
    max_divergence_m
        Largest position divergence within it in [m].
    yaw_divergence_rad
        Yaw divergence (MuJoCo minus kinematic) at its end in [rad].
    relative_error_m, relative_yaw_error_rad
        The segment's own share: each plant's motion over the segment in its own frame at
        the segment's start (the relative pose ``start⁻¹ ∘ end``), and the MuJoCo motion in
        the kinematic one's frame, its distance [m] and its angle [rad] (the relative pose
        error of odometry benchmarks, free of the divergence inherited from before).
    scrub_kinematic_m, scrub_mujoco_m
        Scrub of each plant within the segment in [m].
    """

    name: str
    start_s: float
    end_s: float
    divergence_m: float
    growth_m: float
    max_divergence_m: float
    yaw_divergence_rad: float
    relative_error_m: float
    relative_yaw_error_rad: float
    scrub_kinematic_m: float
    scrub_mujoco_m: float

    def to_dict(self) -> dict[str, Any]:
        """Return the numbers as JSON-friendly data."""
        return {
            "name": self.name,
            "start_s": self.start_s,
            "end_s": self.end_s,
            "divergence_m": self.divergence_m,
            "growth_m": self.growth_m,
            "max_divergence_m": self.max_divergence_m,
            "yaw_divergence_deg": math.degrees(self.yaw_divergence_rad),
            "relative_error_m": self.relative_error_m,
            "relative_yaw_error_deg": math.degrees(self.relative_yaw_error_rad),
            "scrub_kinematic_m": self.scrub_kinematic_m,
            "scrub_mujoco_m": self.scrub_mujoco_m,
        }


@dataclass(frozen=True)
class PlantComparison:
    """Both plants driven by one script (arrays read-only; sample ``k`` at ``t_s[k]``).

    Attributes
    ----------
    robot
        The drive.
    seed
        The seed of both plants.
    commands
        The script's ticks (:class:`ScriptCommands`).
    t_s
        (K + 1,) sample times in [s]: the start and after every tick.
    reference_pose, kinematic_pose, mujoco_pose
        (K + 1, 3) poses ``(x, y, yaw)`` [m, m, rad] of the commanded velocity integrated
        (the ideal drive), of :class:`~mpc4wis.sim.plant.Plant` and of
        :class:`~mpc4wis.sim.mujoco_plant.MujocoPlant`.
    divergence_m
        (K + 1,) position divergence ``|xy_mujoco - xy_kinematic|`` in [m].
    yaw_divergence_rad
        (K + 1,) yaw divergence, MuJoCo minus kinematic, wrapped [rad].
    kinematic_scrub_m, mujoco_scrub_m
        (K + 1,) each plant's integrated scrub in [m].
    kinematic_steer_rad, mujoco_steer_rad
        (K + 1, N) each plant's steering angles [rad].
    step_t_s
        (M,) times from the steering step in [s] (empty without one).
    step_command_rad, step_kinematic_rad, step_mujoco_rad
        (M, N) the commanded angle in force from each of these times on and both plants'
        angles over the steering-step segment [rad].
    segments
        One :class:`SegmentSummary` per segment.
    max_divergence_m, max_yaw_divergence_rad
        Largest position divergence [m] and largest absolute yaw divergence [rad].
    scrub_kinematic_m, scrub_mujoco_m
        Total scrub of each plant in [m].
    scrub_ratio
        MuJoCo's total scrub over the kinematic plant's (None when that is zero).
    step_kinematic, step_mujoco
        The steering step's :class:`StepMetrics` of each plant (None without a step).
    """

    robot: Robot
    seed: int
    commands: ScriptCommands
    t_s: FloatArray
    reference_pose: FloatArray
    kinematic_pose: FloatArray
    mujoco_pose: FloatArray
    divergence_m: FloatArray
    yaw_divergence_rad: FloatArray
    kinematic_scrub_m: FloatArray
    mujoco_scrub_m: FloatArray
    kinematic_steer_rad: FloatArray
    mujoco_steer_rad: FloatArray
    step_t_s: FloatArray
    step_command_rad: FloatArray
    step_kinematic_rad: FloatArray
    step_mujoco_rad: FloatArray
    segments: tuple[SegmentSummary, ...]
    max_divergence_m: float
    max_yaw_divergence_rad: float
    scrub_kinematic_m: float
    scrub_mujoco_m: float
    scrub_ratio: float | None
    step_kinematic: StepMetrics | None
    step_mujoco: StepMetrics | None
    settings: dict[str, Any] = field(default_factory=dict, compare=False)

    def segment(self, name: str) -> SegmentSummary:
        """Return the summary of the segment called ``name``."""
        for s in self.segments:
            if s.name == name:
                return s
        raise ConfigurationError(
            f"name: no segment {name!r}; the script has {[s.name for s in self.segments]}"
        )

    def summary(self) -> dict[str, Any]:
        """Return the summary numbers as JSON-friendly data (no arrays)."""
        return {
            "robot": self.robot.name,
            "seed": self.seed,
            "duration_s": float(self.t_s[-1]),
            "dt_s": self.commands.dt_s,
            "max_divergence_m": self.max_divergence_m,
            "max_yaw_divergence_deg": math.degrees(self.max_yaw_divergence_rad),
            "scrub_kinematic_m": self.scrub_kinematic_m,
            "scrub_mujoco_m": self.scrub_mujoco_m,
            "scrub_ratio": self.scrub_ratio,
            "step_kinematic": None
            if self.step_kinematic is None
            else self.step_kinematic.to_dict(),
            "step_mujoco": None if self.step_mujoco is None else self.step_mujoco.to_dict(),
            "segments": [s.to_dict() for s in self.segments],
            "settings": self.settings,
        }

    def plot(self, axes: Any = None) -> Figure:
        """Draw paths, divergence, scrub and the steering step (matplotlib, imported lazily).

        Parameters
        ----------
        axes
            Four axes; None = a new figure (no pyplot: safe on any backend).

        Returns
        -------
        matplotlib.figure.Figure
            The figure drawn on.
        """
        from mpc4wis.io.plotting import plot_plant_comparison

        return plot_plant_comparison(self, axes=axes)


def compare_plants(
    robot: Robot,
    script: ValidationScript,
    kinematic_settings: PlantSettings | None = None,
    mujoco_settings: MujocoPlantSettings | None = None,
    seed: int = 0,
) -> PlantComparison:
    """Drive a kinematic and a MuJoCo plant with ``script``'s commands and compare them.

    Parameters
    ----------
    robot
        The drive.
    script
        The segments (:func:`validation_script` for the standard one).
    kinematic_settings
        The :class:`~mpc4wis.sim.plant.Plant`'s settings (None = defaults, with noise).
    mujoco_settings
        The :class:`~mpc4wis.sim.mujoco_plant.MujocoPlant`'s settings (None = defaults).
    seed
        Seed of both plants' noise.

    Returns
    -------
    PlantComparison
        Trajectories, divergence, scrub, the step response and their summary.

    Raises
    ------
    ConfigurationError
        A bad script (see :func:`script_commands`) or bad settings.
    mpc4wis.sim.mujoco_plant.MujocoUnavailableError
        ``mujoco`` is not installed.
    """
    from mpc4wis.sim.mujoco_plant import MujocoPlant, MujocoPlantSettings

    commands = script_commands(robot, script)
    kin_settings = PlantSettings() if kinematic_settings is None else kinematic_settings
    mj_settings = MujocoPlantSettings() if mujoco_settings is None else mujoco_settings
    plants: tuple[Plant | MujocoPlant, ...] = (
        Plant(robot, kin_settings, seed=seed),
        MujocoPlant(robot, mj_settings, seed=seed),
    )
    k_total, n = len(commands), robot.n_wheels
    pose = np.empty((2, k_total + 1, 3))
    steer = np.empty((2, k_total + 1, n))
    scrub = np.empty((2, k_total + 1))
    dt = commands.dt_s
    for p, plant in enumerate(plants):
        state = plant.state
        pose[p, 0], steer[p, 0], scrub[p, 0] = state.pose, state.steer_rad, state.scrub_m
        for k in range(k_total):
            state = plant.step(commands.command(k), dt)
            pose[p, k + 1], steer[p, k + 1], scrub[p, k + 1] = (
                state.pose,
                state.steer_rad,
                state.scrub_m,
            )
    t = np.arange(k_total + 1) * dt
    divergence = np.hypot(pose[1, :, 0] - pose[0, :, 0], pose[1, :, 1] - pose[0, :, 1])
    yaw_div = wrap_angles(pose[1, :, 2] - pose[0, :, 2])
    # Segment j spans samples first[j] .. first[j + 1] (its start and its end state).
    first = np.concatenate([[0], np.cumsum(script.ticks)])
    rel = compose_pose(invert_pose(pose[:, first[:-1]]), pose[:, first[1:]])  # (2, S, 3)
    rel_err = compose_pose(invert_pose(rel[0]), rel[1])  # (S, 3)
    segments = []
    for i, name in enumerate(commands.names):
        a, b = int(first[i]), int(first[i + 1])
        segments.append(
            SegmentSummary(
                name=name,
                start_s=float(t[a]),
                end_s=float(t[b]),
                divergence_m=float(divergence[b]),
                growth_m=float(divergence[b] - divergence[a]),
                max_divergence_m=float(divergence[a : b + 1].max()),
                yaw_divergence_rad=float(yaw_div[b]),
                relative_error_m=float(np.hypot(rel_err[i, 0], rel_err[i, 1])),
                relative_yaw_error_rad=float(rel_err[i, 2]),
                scrub_kinematic_m=float(scrub[0, b] - scrub[0, a]),
                scrub_mujoco_m=float(scrub[1, b] - scrub[1, a]),
            )
        )
    j = commands.step_segment
    if j is None:
        step_t = np.zeros(0)
        step_cmd = step_kin = step_mj = np.zeros((0, n))
        metrics: tuple[StepMetrics | None, StepMetrics | None] = (None, None)
    else:
        a, b = int(first[j]), int(first[j + 1])
        step_t = t[a : b + 1] - t[a]
        cmd = commands.steer_rad[a:b]
        step_cmd = np.vstack([cmd, cmd[-1:]])
        step_kin, step_mj = steer[0, a : b + 1], steer[1, a : b + 1]
        metrics = (
            step_metrics(step_t, step_kin, cmd[0]),
            step_metrics(step_t, step_mj, cmd[0]),
        )
    total_kin, total_mj = float(scrub[0, -1]), float(scrub[1, -1])
    return PlantComparison(
        robot=robot,
        seed=int(seed),
        commands=commands,
        t_s=_ro(t),
        reference_pose=_ro(commands.reference_pose()),
        kinematic_pose=_ro(pose[0]),
        mujoco_pose=_ro(pose[1]),
        divergence_m=_ro(divergence),
        yaw_divergence_rad=_ro(yaw_div),
        kinematic_scrub_m=_ro(scrub[0]),
        mujoco_scrub_m=_ro(scrub[1]),
        kinematic_steer_rad=_ro(steer[0]),
        mujoco_steer_rad=_ro(steer[1]),
        step_t_s=_ro(step_t),
        step_command_rad=_ro(step_cmd),
        step_kinematic_rad=_ro(step_kin),
        step_mujoco_rad=_ro(step_mj),
        segments=tuple(segments),
        max_divergence_m=float(divergence.max()),
        max_yaw_divergence_rad=float(np.abs(yaw_div).max()),
        scrub_kinematic_m=total_kin,
        scrub_mujoco_m=total_mj,
        scrub_ratio=total_mj / total_kin if total_kin > 0.0 else None,
        step_kinematic=metrics[0],
        step_mujoco=metrics[1],
        settings={
            "kinematic": asdict(kin_settings),
            "mujoco": asdict(mj_settings),
        },
    )
