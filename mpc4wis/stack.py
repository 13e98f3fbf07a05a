"""The navigation stack: global planner -> local planner -> flip manager, at their rates.

One :class:`NavigationStack` runs in every world: the simulator's loop
(:func:`mpc4wis.sim.runner.run_closed_loop`) and the CAN loop on the robot
(:class:`mpc4wis.can.loop.CanLoop`) call :meth:`NavigationStack.step` once per control
period with the time, the measured wheel state and a :class:`Sensing` source (pose estimate
and odometry), and send the :class:`~mpc4wis.model.WheelCommand` it returns. A world keeps
only what differs: its plant or bus, its clock, its logging and its safety reactions. ::

    goals ─► global planner (1 Hz) ─► local planner (5 Hz) ─► flip manager (100 Hz) ─► wheels
                 ▲                          ▲
                 └──── Sensing: pose estimate (localisation), odometry velocity ────┘

The stack has two missions. **Goals**: it takes the goals in order (a goal is reached
when the estimated pose is within its tolerance, and at rest where the goal asks for a
stop), plans a path to the active goal on the costmap, replans at the global rate and
asks the local planner for a body velocity at the planning rate. **Velocity commands**:
a :class:`VelocitySource` (a script, a callable, a UDP stream of JSON commands) supplies the
body velocity at its rate instead. In both, the flip manager turns the latest body
velocity into wheel commands at every step. :meth:`NavigationStack.step` returns None
when the mission is over (every goal reached, or the source finished).

Rates are schedules on the time the world passes in, so a simulated clock and a wall
clock work alike: a planner runs at the first step at or after each of its due times
(``k / rate``), and a late step never makes it run twice.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc4wis.errors import ConfigurationError, InfeasibleProblemError, SolverError, check_fields
from mpc4wis.flip_manager import FlipManager
from mpc4wis.footprint import Footprint
from mpc4wis.geometry import FloatArray, wrap_angle
from mpc4wis.model import Robot, WheelCommand
from mpc4wis.planning.costmap import Costmap
from mpc4wis.planning.global_planner import GlobalPlanner
from mpc4wis.planning.interfaces import CostmapLike, Goal, LocalPlanner, PlannerContext
from mpc4wis.planning.progress import ProgressMonitor, ProgressSettings

__all__ = [
    "NavigationStack",
    "Sensing",
    "StackSettings",
    "StackStats",
    "VelocitySource",
    "goal_reached",
]


#: A due time counts as reached this long before it [s] (rounding of k / rate).
_DUE_EPS_S = 1e-8


@runtime_checkable
class Sensing(Protocol):
    """Where the stack's planners get the robot's state from (asked at planning times)."""

    def pose(self, t_s: float) -> FloatArray:
        """Return the estimated world pose ``(x, y, yaw)`` in [m, m, rad] at ``t_s``."""
        ...

    def velocity(self, t_s: float) -> FloatArray:
        """Return the odometry body velocity ``(vx, vy, wz)`` at ``t_s``."""
        ...


class VelocitySource(Protocol):
    """A source of body-velocity commands in place of the planners."""

    def __call__(self, t_s: float, pose: FloatArray, velocity: FloatArray) -> ArrayLike | None:
        """Return ``(vx, vy, wz)`` for time ``t_s``, or None when finished."""
        ...


@dataclass(frozen=True)
class StackSettings:
    """Rates and goal bookkeeping of the stack.

    Parameters
    ----------
    control_rate_hz
        Rate of :meth:`NavigationStack.step` (the flip manager) in [Hz].
    plan_rate_hz
        Rate of the local planner in [Hz].
    global_rate_hz
        Rate of the global replanning in [Hz] (a new goal is always planned at once).
    velocity_rate_hz
        Rate at which a velocity source is asked in [Hz]; None = every step.
    footprint_radius_m
        None: the robot's own footprint (:attr:`mpc4wis.model.Robot.footprint`) is passed
        to the planners; a radius in [m]: a circle of that radius instead.
    rest_speed_m_s, rest_yaw_rate_rad_s
        Odometry below both counts as at rest (for goals that need a stop).
    progress
        The progress monitor's settings (stall detection, recoveries, the guard).
    """

    control_rate_hz: float = 100.0
    plan_rate_hz: float = 5.0
    global_rate_hz: float = 1.0
    velocity_rate_hz: float | None = None
    footprint_radius_m: float | None = None
    rest_speed_m_s: float = 0.03
    rest_yaw_rate_rad_s: float = 0.05
    progress: ProgressSettings = field(default_factory=ProgressSettings)

    def __post_init__(self) -> None:
        check_fields(
            self,
            positive=(
                "control_rate_hz",
                "plan_rate_hz",
                "global_rate_hz",
                "rest_speed_m_s",
                "rest_yaw_rate_rad_s",
            ),
        )
        check_fields(self, positive=("velocity_rate_hz", "footprint_radius_m"), optional=True)
        for key in ("plan_rate_hz", "global_rate_hz", "velocity_rate_hz"):
            rate = getattr(self, key)
            if rate is not None and rate > self.control_rate_hz * (1.0 + 1e-12):
                raise ConfigurationError(
                    f"{key}: {rate} Hz is faster than the control rate "
                    f"({self.control_rate_hz} Hz); lower it"
                )

    @property
    def control_period_s(self) -> float:
        """The control period in [s]."""
        return 1.0 / self.control_rate_hz


@dataclass
class StackStats:
    """What the stack did so far (reset by :meth:`NavigationStack.reset`).

    Attributes
    ----------
    goal_times_s
        Time at which each reached goal was reached.
    paths
        The first global path planned towards each goal.
    planner_times_s
        Wall time of every local-planner call in [s].
    solve_times_s
        The planners' own ``PlannerOutput.solve_time_s`` of every successful call in [s].
    planner_failures
        Local-planner calls that raised a solver or infeasibility error (each a stop).
    global_plan_failures
        Global plans that found no path.
    finished_at_s
        Time at which the mission ended (every goal reached, the source finished, or a
        goal failed).
    goal_failure
        Why the mission stopped at a goal it could not reach, or None.
    """

    goal_times_s: list[float] = field(default_factory=list)
    paths: list[FloatArray] = field(default_factory=list)
    planner_times_s: list[float] = field(default_factory=list)
    solve_times_s: list[float] = field(default_factory=list)
    planner_failures: int = 0
    global_plan_failures: int = 0
    finished_at_s: float | None = None
    goal_failure: str | None = None


class _Schedule:
    """Due times ``k / rate`` on the time the world passes in."""

    def __init__(self, rate_hz: float | None) -> None:
        self.period_s = 0.0 if rate_hz is None else 1.0 / rate_hz
        self._k = 0

    def reset(self) -> None:
        self._k = 0

    def due(self, t_s: float) -> bool:
        """Return True when a due time has come, and move on past ``t_s``."""
        if self.period_s == 0.0:
            return True  # every step
        if t_s < self._k * self.period_s - _DUE_EPS_S:
            return False
        self._k += 1
        while self._k * self.period_s <= t_s + _DUE_EPS_S:
            self._k += 1
        return True


def goal_reached(
    goal: Goal,
    pose: FloatArray,
    velocity: FloatArray,
    last: bool,
    rest_speed_m_s: float,
    rest_yaw_rate_rad_s: float,
) -> bool:
    """Return True when the estimated ``pose`` satisfies ``goal`` (at rest where required)."""
    dx, dy = pose[0] - goal.x_m, pose[1] - goal.y_m
    if dx * dx + dy * dy > goal.xy_tolerance_m**2:
        return False
    heading = goal.yaw_rad
    if heading is not None and abs(wrap_angle(float(pose[2]) - heading)) > goal.yaw_tolerance_rad:
        return False
    if goal.stop or last:
        speed = math.hypot(float(velocity[0]), float(velocity[1]))
        return speed <= rest_speed_m_s and abs(velocity[2]) <= rest_yaw_rate_rad_s
    return True


class NavigationStack:
    """Global planner -> local planner -> flip manager, stepped at the control rate.

    Parameters
    ----------
    robot
        The drive.
    flip_manager
        The motion controller (its policy and settings).
    local_planner
        The local planner (goal missions).
    goals
        The goals in order (goal missions).
    costmap
        The map the planners see (goal missions).
    global_planner
        The global planner on ``costmap`` (None: one is built for it).
    velocity_source
        A source of body-velocity commands (velocity missions; then no planner, goals or
        map).
    settings
        Rates and goal bookkeeping.

    Attributes
    ----------
    stats
        :class:`StackStats` of the mission so far.
    goal_index
        Index of the active goal (the number of goals once all are reached).
    footprint
        The collision footprint the planners check with.
    pose_estimate, odometry
        The pose estimate and odometry velocity the planners last saw.
    velocity_planned
        The last body-velocity command of the planner or source (NaN after a failure).
    """

    def __init__(
        self,
        robot: Robot,
        flip_manager: FlipManager,
        local_planner: LocalPlanner | None = None,
        *,
        goals: Sequence[Goal] = (),
        costmap: CostmapLike | None = None,
        global_planner: GlobalPlanner | None = None,
        velocity_source: VelocitySource | None = None,
        settings: StackSettings | None = None,
    ) -> None:
        self.robot = robot
        self.flip_manager = flip_manager
        self.settings = StackSettings() if settings is None else settings
        if not isinstance(self.settings, StackSettings):
            raise ConfigurationError(f"settings: expected StackSettings, got {type(settings)!r}")
        if not isinstance(flip_manager, FlipManager):
            raise ConfigurationError(
                f"flip_manager: expected a FlipManager, got {type(flip_manager)!r}"
            )
        if flip_manager.robot != robot:
            raise ConfigurationError("flip_manager: it was built for another robot")
        self.goals = tuple(goals)
        self.velocity_source = velocity_source
        if velocity_source is not None:
            if local_planner is not None or self.goals or costmap is not None:
                raise ConfigurationError(
                    "velocity_source: a velocity mission has no planner, goals or map; "
                    "give either a velocity source or a local planner with goals"
                )
        else:
            if local_planner is None or not isinstance(local_planner, LocalPlanner):
                raise ConfigurationError(
                    f"local_planner: expected a LocalPlanner (name, reset(robot), "
                    f"plan(context)), got {local_planner!r}"
                )
            if not self.goals or costmap is None:
                raise ConfigurationError(
                    "goals / costmap: a goal mission needs at least one goal and a costmap"
                )
        self.local_planner = local_planner
        self.costmap = costmap
        if velocity_source is None and global_planner is None:
            if not isinstance(costmap, Costmap):
                raise ConfigurationError("global_planner: give one, or a Costmap to build one on")
            global_planner = GlobalPlanner(costmap)  # replanned on the stack's schedule
        self.global_planner = global_planner
        s = self.settings
        radius = s.footprint_radius_m
        self.footprint = robot.footprint if radius is None else Footprint.circle(radius)
        self._plan = _Schedule(s.velocity_rate_hz if velocity_source else s.plan_rate_hz)
        self._global = _Schedule(self.settings.global_rate_hz)
        self.progress = ProgressMonitor(s.progress)
        self.reset()

    # -- state ----------------------------------------------------------------------------
    def reset(self, steer_rad: ArrayLike | None = None) -> None:
        """Start the mission again; the wheels stand at ``steer_rad``."""
        self.flip_manager.reset(steer_rad=steer_rad)
        if self.local_planner is not None:
            self.local_planner.reset(self.robot)
        self._plan.reset()
        self._global.reset()
        self.progress.reset()
        self.stats = StackStats()
        self.goal_index = 0
        self.finished = False
        self.pose_estimate = np.zeros(3)
        self.odometry = np.zeros(3)
        self.velocity_planned = np.zeros(3)
        self.last_command = np.zeros(3)
        self.path: FloatArray | None = None
        self._path_goal = -1
        self._requested: NDArray[np.int8] | None = None

    @property
    def goal(self) -> Goal | None:
        """The active goal (None in a velocity mission or once every goal is reached)."""
        return self.goals[self.goal_index] if self.goal_index < len(self.goals) else None

    # -- the step -------------------------------------------------------------------------
    def step(
        self, t_s: float, steer_rad: ArrayLike, speed_rad_s: ArrayLike, sensing: Sensing
    ) -> WheelCommand | None:
        """Run whatever is due at ``t_s`` and return the wheel command of this period.

        Parameters
        ----------
        t_s
            Time since the mission started in [s] (non-decreasing).
        steer_rad, speed_rad_s
            (N,) measured steering angles [rad] and drive speeds [rad/s].
        sensing
            The pose estimate and odometry, asked when a planner is due.

        Returns
        -------
        WheelCommand or None
            The command, or None when the mission is over (then nothing was stepped).
        """
        if self.finished:
            return None
        if self._plan.due(t_s):
            self.pose_estimate = np.asarray(sensing.pose(t_s), dtype=np.float64)
            self.odometry = np.asarray(sensing.velocity(t_s), dtype=np.float64)
            if self.velocity_source is not None:
                more = self._ask_source(t_s)
            else:
                more = self._navigate(t_s)
            if not more:
                self.finished = True
                self.stats.finished_at_s = t_s
                return None
        return self.flip_manager.step(
            t_s,
            self.velocity_planned,
            steer_rad,
            speed_rad_s,
            self.settings.control_period_s,
            self._requested,
        )

    def _ask_source(self, t_s: float) -> bool:
        assert self.velocity_source is not None
        out = self.velocity_source(t_s, self.pose_estimate.copy(), self.odometry.copy())
        if out is None:
            return False
        self.velocity_planned = np.asarray(out, dtype=np.float64)
        return True

    def _navigate(self, t_s: float) -> bool:
        """Goal bookkeeping, global and local planning; False once every goal is reached."""
        s, goals, stats = self.settings, self.goals, self.stats
        n_goals = len(goals)
        while self.goal_index < n_goals and goal_reached(
            goals[self.goal_index],
            self.pose_estimate,
            self.odometry,
            self.goal_index == n_goals - 1,
            s.rest_speed_m_s,
            s.rest_yaw_rate_rad_s,
        ):
            stats.goal_times_s.append(t_s)
            self.goal_index += 1
        if self.goal_index >= n_goals:
            return False
        goal = goals[self.goal_index]
        self._global_plan(t_s, goal)
        assert self.local_planner is not None and self.costmap is not None
        assert self.path is not None
        context = PlannerContext(
            t_s=t_s,
            pose=self.pose_estimate,
            velocity=self.odometry,
            last_command=self.last_command,
            path=self.path,
            goal=goal,
            costmap=self.costmap,
            robot=self.robot,
            branches=self.flip_manager.branches,
            footprint=self.footprint,
        )
        action = self.progress.step(context, self.goal_index)
        if action == "fail":
            stats.goal_failure = self.progress.failure
            self.velocity_planned = np.zeros(3)
            return False
        if action == "replan":
            self.local_planner.reset(self.robot)
            self._global_plan(t_s, goal, force=True)
            context = replace(context, path=self.path)
        t0 = time.perf_counter()
        if action in (None, "replan"):
            try:
                out = self.local_planner.plan(context)
            except (SolverError, InfeasibleProblemError):
                out = None
            if out is not None:
                guarded = self.progress.guard(context, np.asarray(out.velocity, dtype=float))
                if guarded is not out.velocity:
                    out = replace(out, velocity=guarded, branches=None)
        else:
            out = self.progress.command(context)
        stats.planner_times_s.append(time.perf_counter() - t0)
        if out is None:
            stats.planner_failures += 1
            self.velocity_planned = np.full(3, np.nan)
            self._requested = None
        else:
            v = np.asarray(out.velocity, dtype=np.float64).reshape(-1)
            if v.shape != (3,):
                raise ConfigurationError(
                    f"planner {self.local_planner.name!r}: velocity must be (vx, vy, wz), got "
                    f"shape {v.shape}"
                )
            self.velocity_planned = v
            self._requested = None if out.branches is None else np.asarray(out.branches)
            stats.solve_times_s.append(float(out.solve_time_s))
        v = self.velocity_planned
        self.last_command = v if np.isfinite(v).all() else np.zeros(3)
        return True

    def _global_plan(self, t_s: float, goal: Goal, force: bool = False) -> None:
        """Plan a path to ``goal``: at once for a new goal or ``force``, else at the rate."""
        new_goal = self._path_goal != self.goal_index
        if not (self._global.due(t_s) or new_goal or force):
            return
        assert self.global_planner is not None
        try:
            self.path = self.global_planner.plan(self.pose_estimate[:2], goal.xy, t_s=t_s)
        except InfeasibleProblemError:
            self.stats.global_plan_failures += 1
            if new_goal:  # a straight line, so that the planner has something to follow
                self.path = np.vstack([self.pose_estimate[:2], goal.xy])
        if new_goal:
            assert self.path is not None
            self.stats.paths.append(np.array(self.path))
            self._path_goal = self.goal_index
