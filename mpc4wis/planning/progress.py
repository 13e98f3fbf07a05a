"""Progress monitoring and recovery around any local planner: no stall, no creep.

:class:`ProgressMonitor` watches the distance still to go to the active goal (the length
of the global path from the robot, plus the heading error weighted by
``yaw_weight_m_per_rad`` for a goal with a heading). When it has not shrunk by
``progress_m`` within ``window_s``, the robot is stalled and the monitor runs the next
recovery of a fixed order (:data:`RECOVERIES`):

1. ``replan``: the local planner forgets its state and the global path is planned again;
2. ``flip``: at rest, flip to the branch vector whose smooth set holds the direction
   towards the path ahead most deeply;
3. ``back-off``: drive slowly in the direction that frees the footprint most;
4. ``rotate``: turn on the spot towards the path's direction.

Progress after a recovery starts the order again. When every recovery has run and the
robot still does not progress, the goal fails with the reason (the mission stops there:
it never creeps on). Independently, :meth:`ProgressMonitor.guard` stops any command whose
short constant-velocity prediction brings the robot's footprint into an obstacle it is
not already touching.

The monitor is pure: it reads a :class:`~mpc4wis.planning.interfaces.PlannerContext` and
returns what to do; :class:`~mpc4wis.stack.NavigationStack` runs it around the planner.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from mpc4wis.errors import ConfigurationError, check_fields
from mpc4wis.geometry import FloatArray, Polyline, rollout, wrap_angle, wrap_angles
from mpc4wis.model import Robot
from mpc4wis.planning.interfaces import PlannerContext, PlannerOutput

__all__ = [
    "RECOVERIES",
    "ProgressMonitor",
    "ProgressSettings",
    "Recovery",
    "best_branches",
    "distance_to_go",
    "free_direction",
]

#: The recoveries, in the order they are tried.
RECOVERIES: tuple[str, ...] = ("replan", "flip", "back-off", "rotate")


@dataclass(frozen=True)
class ProgressSettings:
    """Parameters of the progress monitor.

    Parameters
    ----------
    enabled
        Watch progress and recover (False: the planner alone; the guard stays on).
    window_s
        The robot is stalled when the distance to go has not shrunk by ``progress_m``
        within this time [s].
    progress_m
        Smallest decrease of the distance to go [m] that counts as progress.
    yaw_weight_m_per_rad
        A heading error counts this much distance [m/rad] (goals with a heading).
    recovery_time_s
        Longest time one recovery drives [s] (a flip ends when the wheels have switched).
    backoff_distance_m, backoff_speed_m_s
        The back-off drives this far [m] at this speed [m/s].
    rotate_rad, rotate_rate_rad_s
        The rotation turns by at most this angle [rad] at this yaw rate [rad/s].
    guard
        Stop a command whose prediction over ``guard_horizon_s`` [s] brings the footprint
        into an obstacle (that it does not already touch).
    guard_horizon_s
        Prediction horizon of the guard [s].
    """

    enabled: bool = True
    window_s: float = 8.0
    progress_m: float = 0.1
    yaw_weight_m_per_rad: float = 0.3
    recovery_time_s: float = 4.0
    backoff_distance_m: float = 0.3
    backoff_speed_m_s: float = 0.1
    rotate_rad: float = math.pi / 2
    rotate_rate_rad_s: float = 0.5
    guard: bool = True
    guard_horizon_s: float = 0.4

    def __post_init__(self) -> None:
        check_fields(
            self,
            positive=(
                "window_s",
                "progress_m",
                "recovery_time_s",
                "backoff_distance_m",
                "backoff_speed_m_s",
                "rotate_rad",
                "rotate_rate_rad_s",
                "guard_horizon_s",
            ),
            non_negative=("yaw_weight_m_per_rad",),
        )
        for key in ("enabled", "guard"):
            if not isinstance(getattr(self, key), bool):
                raise ConfigurationError(f"{key}: expected true or false")


@dataclass
class Recovery:
    """One recovery the monitor started.

    Attributes
    ----------
    kind
        One of :data:`RECOVERIES`.
    goal_index
        The goal it was run for.
    t_s
        When it started [s].
    pose
        (3,) the pose estimate then.
    """

    kind: str
    goal_index: int
    t_s: float
    pose: FloatArray = field(repr=False)


def distance_to_go(context: PlannerContext, yaw_weight_m_per_rad: float) -> float:
    """Return the length [m] of the global path still ahead plus the weighted heading error."""
    pose = np.asarray(context.pose, dtype=np.float64)
    goal = context.goal
    path = np.asarray(context.path, dtype=np.float64)
    straight = float(np.hypot(*(goal.xy - pose[:2])))
    if path.ndim == 2 and path.shape[0] >= 2 and path.shape[1] == 2:
        line = Polyline(path)
        ahead = max(line.length_m - line.arc_of(pose[:2]), 0.0)
        # the path ends at the goal; off its end the straight distance is the better measure
        remaining = max(ahead, straight) if ahead < 1e-6 else ahead
    else:
        remaining = straight
    if goal.yaw_rad is not None:
        remaining += yaw_weight_m_per_rad * abs(wrap_angle(float(goal.yaw_rad) - pose[2]))
    return remaining


def best_branches(
    robot: Robot, body_angles_rad: ArrayLike, present: ArrayLike | None = None
) -> tuple[int, ...]:
    """Return the branch vector that translates along body directions most deeply.

    Per wheel, the branch (+1 forward, -1 reversed) whose wheel angles for pure
    translations at ``body_angles_rad`` (one angle or several) stay farthest inside the
    steering range (the largest smallest clearance over the angles). The clearance of a
    vector is the minimum over its wheels, so this is the best of all 2^N vectors. A
    wheel without limits keeps its ``present`` branch (forward when none is given).
    """
    lo, hi = robot.steer_min_rad[:, None], robot.steer_max_rad[:, None]
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    a = np.asarray(body_angles_rad, dtype=np.float64).reshape(1, -1)
    forward = np.min(half - np.abs(wrap_angles(a - centre)), axis=1)
    reverse = np.min(half - np.abs(wrap_angles(a - math.pi - centre)), axis=1)
    best = np.where(forward >= reverse, 1, -1)
    keep = np.ones(robot.n_wheels) if present is None else np.asarray(present).reshape(-1)
    best = np.where(robot.unlimited, keep, best)
    return tuple(int(b) for b in best)


class ProgressMonitor:
    """Watch progress towards the goal; recover in a fixed order; fail the goal at last.

    Parameters
    ----------
    settings
        The monitor's parameters.

    Attributes
    ----------
    recoveries
        Every recovery started so far (:class:`Recovery`).
    failure
        Why the goal failed, or None.
    guard_stops
        Planning cycles whose command the guard replaced by a stop.
    """

    def __init__(self, settings: ProgressSettings | None = None) -> None:
        self.settings = ProgressSettings() if settings is None else settings
        if not isinstance(self.settings, ProgressSettings):
            raise ConfigurationError(
                f"settings: expected ProgressSettings, got {type(self.settings)!r}"
            )
        self.reset()

    def reset(self) -> None:
        """Forget everything (a new mission)."""
        self.recoveries: list[Recovery] = []
        self.failure: str | None = None
        self.guard_stops = 0
        self._goal = -1
        self._best = math.inf
        self._t_best = 0.0
        self._stage = 0
        self._active: Recovery | None = None
        self._target: FloatArray | None = None
        self._flip_to: tuple[int, ...] | None = None

    # -- progress ---------------------------------------------------------------------------
    def _observe(self, context: PlannerContext, goal_index: int) -> bool:
        """Update the best distance to go; return True when the robot is stalled."""
        s = self.settings
        to_go = distance_to_go(context, s.yaw_weight_m_per_rad)
        if goal_index != self._goal:
            self._goal, self._stage, self._active = goal_index, 0, None
            self._best, self._t_best = to_go, context.t_s
            return False
        if to_go < self._best - s.progress_m:
            self._best, self._t_best = to_go, context.t_s
            if self._active is None:
                self._stage = 0  # progress: the next stall starts the order again
            return False
        return context.t_s - self._t_best >= s.window_s - 1e-9

    def step(self, context: PlannerContext, goal_index: int) -> str | None:
        """Return what to do this cycle: None (plan), a recovery name, or ``"fail"``.

        ``"replan"`` asks the caller to reset the local planner and plan the global path
        again (then plan as usual); the other recoveries' commands come from
        :meth:`command`.
        """
        if self.failure is not None:
            return "fail"
        stalled = self._observe(context, goal_index)
        if self._active is not None:
            if not self._finished(context):
                return self._active.kind
            self._end(context)
            return None
        if not (self.settings.enabled and stalled):
            return None
        while self._stage < len(RECOVERIES):
            kind = RECOVERIES[self._stage]
            self._stage += 1
            if self._start(kind, context, goal_index):
                return kind
        self.failure = (
            f"goal {goal_index}: no progress of {self.settings.progress_m:g} m within "
            f"{self.settings.window_s:g} s after the recoveries {', '.join(RECOVERIES)} "
            f"(still {self._best:.2f} m to go)"
        )
        return "fail"

    def _start(self, kind: str, context: PlannerContext, goal_index: int) -> bool:
        """Start a recovery; False when it cannot help here (then the next one is tried)."""
        pose = np.asarray(context.pose, dtype=np.float64)
        self._target, self._flip_to = None, None
        if kind == "flip":
            wanted = best_branches(context.robot, _travel(context) - float(pose[2]))
            if wanted == tuple(int(b) for b in np.asarray(context.branches).reshape(-1)):
                return False
            self._flip_to = wanted
        elif kind == "back-off":
            direction = free_direction(context)
            if direction is None:
                return False
            self._target = direction
        elif kind == "rotate":
            turn = wrap_angle(_travel(context) - float(pose[2]))
            turn = float(np.clip(turn, -self.settings.rotate_rad, self.settings.rotate_rad))
            if abs(turn) < 0.05 or not _rotation_free(context, turn):
                return False
            self._target = np.array([float(pose[2]) + turn])
        record = Recovery(kind, goal_index, context.t_s, pose.copy())
        self.recoveries.append(record)
        self._active = None if kind == "replan" else record
        if kind == "replan":
            self._t_best = context.t_s  # a fresh window for the re-planned reference
        return True

    def _finished(self, context: PlannerContext) -> bool:
        active = self._active
        assert active is not None
        s = self.settings
        if context.t_s - active.t_s >= s.recovery_time_s - 1e-9:
            return True
        pose = np.asarray(context.pose, dtype=np.float64)
        if active.kind == "flip":
            now = tuple(int(b) for b in np.asarray(context.branches).reshape(-1))
            return now == self._flip_to
        if active.kind == "back-off":
            moved = float(np.hypot(*(pose[:2] - active.pose[:2])))
            return moved >= s.backoff_distance_m or self._command_blocked(context)
        assert self._target is not None
        return abs(wrap_angle(float(self._target[0]) - float(pose[2]))) < 0.05

    def _command_blocked(self, context: PlannerContext) -> bool:
        v = self.command(context)
        return bool(np.allclose(v.velocity, 0.0))

    def _end(self, context: PlannerContext) -> None:
        """End the active recovery: the planner gets a fresh window from here."""
        self._active = None
        self._best = distance_to_go(context, self.settings.yaw_weight_m_per_rad)
        self._t_best = context.t_s

    # -- commands ---------------------------------------------------------------------------
    def command(self, context: PlannerContext) -> PlannerOutput:
        """Return the command of the active recovery (a stop when there is none)."""
        s = self.settings
        active = self._active
        pose = np.asarray(context.pose, dtype=np.float64)
        info: dict[str, object] = {"status": f"recovery-{active.kind}" if active else "stop"}
        v = np.zeros(3)
        branches = None
        if active is not None and active.kind == "flip":
            assert self._flip_to is not None
            # a creep along the travel direction that the new branches realise
            body = _travel(context) - float(pose[2])
            v = 0.02 * np.array([math.cos(body), math.sin(body), 0.0])
            branches = np.array(self._flip_to, dtype=np.int8)
        elif active is not None and active.kind == "back-off":
            assert self._target is not None
            c, sn = math.cos(pose[2]), math.sin(pose[2])
            world = s.backoff_speed_m_s * self._target
            v = np.array([c * world[0] + sn * world[1], -sn * world[0] + c * world[1], 0.0])
        elif active is not None and active.kind == "rotate":
            assert self._target is not None
            err = wrap_angle(float(self._target[0]) - float(pose[2]))
            v = np.array([0.0, 0.0, math.copysign(min(s.rotate_rate_rad_s, 2 * abs(err)), err)])
        v = self._guarded(context, v)
        return PlannerOutput(velocity=v, branches=branches, info=info)

    # -- the guard --------------------------------------------------------------------------
    def guard(self, context: PlannerContext, velocity: FloatArray) -> FloatArray:
        """Return ``velocity``, or a stop when it would drive the footprint into an obstacle."""
        if not self.settings.guard:
            return velocity
        out = self._guarded(context, velocity)
        if out is not velocity:
            self.guard_stops += 1
        return out

    def _guarded(self, context: PlannerContext, velocity: FloatArray) -> FloatArray:
        v = np.asarray(velocity, dtype=np.float64)
        if not np.all(np.isfinite(v)) or not np.any(v):
            return velocity
        pose = np.asarray(context.pose, dtype=np.float64)
        times = np.linspace(0.0, self.settings.guard_horizon_s, 5)
        poses = rollout(pose, v, times)[0]
        gap = context.footprint.clearance(context.costmap, poses)
        # contact ahead, and deeper than now: stop (leaving a contact is allowed)
        if np.any((gap[1:] < 0.0) & (gap[1:] < gap[0] - 1e-6)):
            return np.zeros(3)
        return velocity


def _travel(context: PlannerContext) -> float:
    """World direction [rad] from the robot to the path 0.6 m ahead (or to the goal)."""
    pose = np.asarray(context.pose, dtype=np.float64)
    path = np.asarray(context.path, dtype=np.float64)
    target = context.goal.xy
    if path.ndim == 2 and path.shape[0] >= 2:
        line = Polyline(path)
        target = line.point_at(line.arc_of(pose[:2]) + 0.6)
    d = target - pose[:2]
    if float(np.hypot(*d)) < 1e-3:
        return float(context.goal.yaw_rad if context.goal.yaw_rad is not None else pose[2])
    return math.atan2(d[1], d[0])


def free_direction(context: PlannerContext, step_m: float = 0.1) -> FloatArray | None:
    """Return the world unit vector (2,) that frees the footprint most, or None.

    The best of 16 directions for a step of ``step_m`` [m] at the present heading; None
    when no step clears the footprint by at least 1 mm more than now.
    """
    pose = np.asarray(context.pose, dtype=np.float64)
    angles = np.linspace(-math.pi, math.pi, 16, endpoint=False)
    step = step_m
    trial = np.column_stack(
        [
            pose[0] + step * np.cos(angles),
            pose[1] + step * np.sin(angles),
            np.full(angles.size, pose[2]),
        ]
    )
    here = float(context.footprint.clearance(context.costmap, pose[None])[0])
    gap = context.footprint.clearance(context.costmap, trial)
    best = int(np.argmax(gap))
    if gap[best] <= here + 1e-3:
        return None
    return np.array([math.cos(angles[best]), math.sin(angles[best])])


def _rotation_free(context: PlannerContext, turn_rad: float) -> bool:
    """Return True when turning by ``turn_rad`` on the spot keeps the footprint clear."""
    pose = np.asarray(context.pose, dtype=np.float64)
    yaws = pose[2] + np.linspace(0.0, turn_rad, 9)
    poses = np.column_stack([np.full(9, pose[0]), np.full(9, pose[1]), yaws])
    gap = context.footprint.clearance(context.costmap, poses)
    return bool(np.all((gap >= 0.0) | (gap >= gap[0] - 1e-6)))
