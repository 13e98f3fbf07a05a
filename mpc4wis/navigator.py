"""The planning half of the navigation stack: goals, global and local planning.

A :class:`Navigator` turns one :class:`PlanRequest` (the time, the pose estimate, the
odometry and the wheels' branches) into one :class:`Plan` (the body velocity to follow,
the branch vector the planner wants, the goal bookkeeping). It holds everything the
planners need (goals, costmap, global planner, local planner, progress monitor) and
nothing of the control loop, so that it can run in the control loop's step, in a thread
beside it or in a process of its own (:mod:`mpc4wis.executors`); :class:`NavigatorSpec` is
the picklable recipe that builds one anywhere.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mpc4wis.errors import ConfigurationError, InfeasibleProblemError, SolverError
from mpc4wis.footprint import Footprint
from mpc4wis.geometry import FloatArray, wrap_angle
from mpc4wis.model import Robot
from mpc4wis.planning.costmap import Costmap
from mpc4wis.planning.global_planner import GlobalPlanner
from mpc4wis.planning.interfaces import CostmapLike, Goal, LocalPlanner, PlannerContext
from mpc4wis.planning.progress import ProgressMonitor, ProgressSettings
from mpc4wis.velocity_filter import VelocityFilter, VelocityFilterSettings

__all__ = [
    "FilterNavigator",
    "FilterSpec",
    "MissionUpdate",
    "Navigator",
    "NavigatorSpec",
    "NavigatorSummary",
    "Plan",
    "PlanRequest",
    "StackStats",
    "goal_reached",
]


@dataclass
class StackStats:
    """What the stack did so far (reset by :meth:`Navigator.reset`).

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


@dataclass(frozen=True)
class MissionUpdate:
    """New goals for a running mission (a goal from ROS 2's ``/goal_pose``, a ``/plan``).

    Attributes
    ----------
    goals
        The goals that replace the remaining ones (the first is active at once).
    path
        (M, 2) a path to follow in [m] instead of planning one (ending at the last
        goal), or None: the global planner plans on the costmap.
    serial
        Its number in the mission: a navigator takes an update once, and an older one
        never after a newer (requests beside the loop may carry it more than once).
    """

    goals: tuple[Goal, ...]
    path: FloatArray | None = None
    serial: int = 0

    def __post_init__(self) -> None:
        goals = tuple(self.goals)
        if not goals or not all(isinstance(g, Goal) for g in goals):
            raise ConfigurationError("goals: a mission update needs at least one Goal")
        object.__setattr__(self, "goals", goals)
        if self.path is not None:
            path = np.array(self.path, dtype=np.float64)
            if path.ndim != 2 or path.shape[1] != 2 or len(path) < 2:
                raise ConfigurationError(
                    f"path: expected (M, 2) points with M >= 2, got shape {path.shape}"
                )
            if not np.all(np.isfinite(path)):
                raise ConfigurationError("path: every point must be finite")
            path.flags.writeable = False
            object.__setattr__(self, "path", path)


@dataclass(frozen=True)
class PlanRequest:
    """What a planning cycle starts from.

    Attributes
    ----------
    t_s
        Mission time of the request in [s].
    pose
        (3,) estimated world pose ``(x, y, yaw)`` in [m, m, rad].
    odometry
        (3,) odometry body velocity ``(vx, vy, wz)`` in [m/s, m/s, rad/s].
    branches
        (N,) the wheels' branches (+1 forward, -1 reversed) when the request was made.
    update
        New goals (and path) to take before planning, or None.
    command
        A filtered velocity mission: the source's command ``(vx, vy, wz)`` to filter
        (None: rest).
    commanded
        A filtered velocity mission: the flip manager's present command (None: rest).
    """

    t_s: float
    pose: FloatArray
    odometry: FloatArray
    branches: NDArray[np.int8]
    update: MissionUpdate | None = None
    command: FloatArray | None = None
    commanded: FloatArray | None = None


@dataclass(frozen=True)
class Plan:
    """The answer to one :class:`PlanRequest`.

    Attributes
    ----------
    t_s
        Mission time of the request it answers in [s] (its age counts from there).
    velocity
        (3,) body velocity to follow (NaN after a planner failure: the flip manager stops).
    branches
        (N,) branch vector the planner asks for, or None.
    goal_index
        Index of the active goal after this cycle (the number of goals once all are
        reached).
    finished
        True when the mission is over (every goal reached, or a goal failed).
    goal_failure
        Why a goal could not be reached, or None.
    planner_time_s
        Wall time of the cycle's planning in [s].
    error
        The exception of a planner that raised, as text (a planner in a thread or a process
        cannot raise into the control loop), or None.
    status
        What made the velocity, when the planner says (the velocity filter: ``"passed"``,
        ``"flip-request"``, ``"stop"`` or its tracker's status), else empty.
    """

    t_s: float
    velocity: FloatArray
    branches: NDArray[np.int8] | None
    goal_index: int
    finished: bool = False
    goal_failure: str | None = None
    planner_time_s: float = 0.0
    error: str | None = None
    status: str = ""


@dataclass(frozen=True)
class NavigatorSummary:
    """What a navigator did over a mission (sent back by a planning process at its end).

    Attributes
    ----------
    stats
        The navigator's :class:`StackStats`.
    recoveries
        The kinds of the progress monitor's recoveries, in order.
    guard_stops
        Planned commands the collision guard replaced by a stop.
    """

    stats: StackStats
    recoveries: tuple[str, ...] = ()
    guard_stops: int = 0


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


class _Schedule:
    """Due times ``k / rate`` on the time the world passes in."""

    #: A due time counts as reached this long before it [s] (rounding of k / rate).
    EPS_S = 1e-8

    def __init__(self, rate_hz: float | None) -> None:
        self.period_s = 0.0 if rate_hz is None else 1.0 / rate_hz
        self._k = 0

    def reset(self) -> None:
        self._k = 0

    def due(self, t_s: float) -> bool:
        """Return True when a due time has come, and move on past ``t_s``."""
        if self.period_s == 0.0:
            return True  # every step
        if t_s < self._k * self.period_s - self.EPS_S:
            return False
        self._k += 1
        while self._k * self.period_s <= t_s + self.EPS_S:
            self._k += 1
        return True


class Navigator:
    """Goals, global planner and local planner: one :class:`Plan` per :class:`PlanRequest`.

    Parameters
    ----------
    robot
        The drive.
    local_planner
        The local planner.
    goals
        The goals in order (at least one).
    costmap
        The map the planners see.
    global_planner
        The global planner on ``costmap`` (None: one is built for it).
    global_rate_hz
        Rate of the global replanning in [Hz] (a new goal is always planned at once).
    footprint
        The collision footprint the planners check with.
    rest_speed_m_s, rest_yaw_rate_rad_s
        Odometry below both counts as at rest (for goals that need a stop).
    progress
        The progress monitor's settings.
    hold
        Once every goal is reached, wait at rest for new goals (a :class:`MissionUpdate`)
        instead of ending the mission; with ``hold`` the navigator may start without goals.

    Attributes
    ----------
    stats
        :class:`StackStats` of the mission so far.
    goal_index
        Index of the active goal.
    path
        The present global path, or None before the first plan.
    last_command
        The last velocity the planners were told was commanded.
    """

    def __init__(
        self,
        robot: Robot,
        local_planner: LocalPlanner,
        goals: Sequence[Goal],
        costmap: CostmapLike,
        *,
        global_planner: GlobalPlanner | None = None,
        global_rate_hz: float = 1.0,
        footprint: Footprint | None = None,
        rest_speed_m_s: float = 0.03,
        rest_yaw_rate_rad_s: float = 0.05,
        progress: ProgressSettings | None = None,
        hold: bool = False,
    ) -> None:
        if local_planner is None or not isinstance(local_planner, LocalPlanner):
            raise ConfigurationError(
                f"local_planner: expected a LocalPlanner (name, reset(robot), "
                f"plan(context)), got {local_planner!r}"
            )
        self.goals = tuple(goals)
        self.hold = bool(hold)
        if (not self.goals and not self.hold) or costmap is None:
            raise ConfigurationError(
                "goals / costmap: a goal mission needs at least one goal and a costmap"
            )
        if global_planner is None:
            if not isinstance(costmap, Costmap):
                raise ConfigurationError("global_planner: give one, or a Costmap to build one on")
            global_planner = GlobalPlanner(costmap)  # replanned on the navigator's schedule
        self.robot = robot
        self.local_planner = local_planner
        self.costmap = costmap
        self.global_planner = global_planner
        self.footprint = robot.footprint if footprint is None else footprint
        self.rest_speed_m_s = rest_speed_m_s
        self.rest_yaw_rate_rad_s = rest_yaw_rate_rad_s
        self._global = _Schedule(global_rate_hz)
        self.progress = ProgressMonitor(ProgressSettings() if progress is None else progress)
        self.reset()

    def reset(self) -> None:
        """Start the mission again (the local planner forgets its state)."""
        self.local_planner.reset(self.robot)
        self._global.reset()
        self.progress.reset()
        self.stats = StackStats()
        self.goal_index = 0
        self.last_command = np.zeros(3)
        self.path: FloatArray | None = None
        self._path_goal = -1
        self._external_path: FloatArray | None = None
        self._goal_base = 0  # goals of earlier updates reached before the present ones
        self._idle = False  # holding: the present goal was given up
        self._serial = -1  # the newest update taken

    def update(self, update: MissionUpdate) -> None:
        """Replace the remaining goals (and the path) with ``update``'s; go at once."""
        if not isinstance(update, MissionUpdate):
            raise ConfigurationError(
                f"update: expected a MissionUpdate, got {type(update).__name__}"
            )
        self._serial = update.serial
        self._goal_base += self.goal_index
        self.goals = update.goals
        self.goal_index = 0
        self._external_path = update.path
        self.path = None
        self._path_goal = -1
        self.progress.reset()
        self.stats.finished_at_s = None
        self.stats.goal_failure = None
        self._idle = False

    @property
    def goals_reached(self) -> int:
        """Goals reached over the whole mission (every update's)."""
        return self._goal_base + self.goal_index

    def summary(self) -> NavigatorSummary:
        """Return the mission's statistics, recoveries and guard stops."""
        return NavigatorSummary(
            self.stats,
            tuple(r.kind for r in self.progress.recoveries),
            self.progress.guard_stops,
        )

    # -- one planning cycle ---------------------------------------------------------------
    def plan(self, request: PlanRequest) -> Plan:
        """Goal bookkeeping, global and local planning for ``request``."""
        if request.update is not None and request.update.serial > self._serial:
            self.update(request.update)
        t_s, stats, goals = request.t_s, self.stats, self.goals
        n_goals = len(goals)
        while self.goal_index < n_goals and goal_reached(
            goals[self.goal_index],
            request.pose,
            request.odometry,
            self.goal_index == n_goals - 1,
            self.rest_speed_m_s,
            self.rest_yaw_rate_rad_s,
        ):
            stats.goal_times_s.append(t_s)
            self.goal_index += 1
        if self.hold and (self.goal_index >= n_goals or self._idle):
            self.last_command = np.zeros(3)  # at rest, waiting for goals
            return Plan(t_s, np.zeros(3), None, self.goals_reached)
        if self.goal_index >= n_goals:
            return self._finish(t_s, np.zeros(3), None)
        goal = goals[self.goal_index]
        self._global_plan(t_s, request.pose, goal)
        assert self.path is not None
        context = PlannerContext(
            t_s=t_s,
            pose=request.pose,
            velocity=request.odometry,
            last_command=self.last_command,
            path=self.path,
            goal=goal,
            costmap=self.costmap,
            robot=self.robot,
            branches=request.branches,
            footprint=self.footprint,
            upcoming=goals[self.goal_index + 1 :],
        )
        action = self.progress.step(context, self.goal_index)
        if action == "fail":
            stats.goal_failure = self.progress.failure
            if self.hold:  # give the goal up, wait for another
                self._idle = True
                self.last_command = np.zeros(3)
                return Plan(t_s, np.zeros(3), None, self.goals_reached)
            return self._finish(t_s, np.zeros(3), self.progress.failure)
        if action == "replan":
            self.local_planner.reset(self.robot)
            self._global_plan(t_s, request.pose, goal, force=True)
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
        elapsed = time.perf_counter() - t0
        stats.planner_times_s.append(elapsed)
        if out is None:
            stats.planner_failures += 1
            velocity: FloatArray = np.full(3, np.nan)
            requested = None
        else:
            velocity = np.asarray(out.velocity, dtype=np.float64).reshape(-1)
            if velocity.shape != (3,):
                raise ConfigurationError(
                    f"planner {self.local_planner.name!r}: velocity must be (vx, vy, wz), got "
                    f"shape {velocity.shape}"
                )
            requested = None if out.branches is None else np.asarray(out.branches)
            stats.solve_times_s.append(float(out.solve_time_s))
        self.last_command = velocity if np.isfinite(velocity).all() else np.zeros(3)
        return Plan(t_s, velocity, requested, self.goals_reached, planner_time_s=elapsed)

    def _finish(self, t_s: float, velocity: FloatArray, failure: str | None) -> Plan:
        self.stats.finished_at_s = t_s
        index = self.goals_reached
        return Plan(t_s, velocity, None, index, finished=True, goal_failure=failure)

    def _global_plan(self, t_s: float, pose: FloatArray, goal: Goal, force: bool = False) -> None:
        """Plan a path to ``goal``: at once for a new goal or ``force``, else at the rate."""
        new_goal = self._path_goal != self.goal_index
        if not (self._global.due(t_s) or new_goal or force):
            return
        if self._external_path is not None and self.goal_index == len(self.goals) - 1:
            # a path given with the goals (ROS 2's /plan): followed as it is, not replanned
            self.path = self._external_path
            if new_goal:
                self.stats.paths.append(np.array(self.path))
                self._path_goal = self.goal_index
            return
        try:
            self.path = self.global_planner.plan(pose[:2], goal.xy, t_s=t_s)
        except InfeasibleProblemError:
            self.stats.global_plan_failures += 1
            if new_goal:  # a straight line, so that the planner has something to follow
                self.path = np.vstack([pose[:2], goal.xy])
        if new_goal:
            assert self.path is not None
            self.stats.paths.append(np.array(self.path))
            self._path_goal = self.goal_index


@dataclass(frozen=True)
class NavigatorSpec:
    """A picklable recipe of a :class:`Navigator` (for a planning thread or process).

    Parameters
    ----------
    robot
        The drive.
    planner
        A registry name or :class:`~mpc4wis.planning.registry.PlannerParams` (built with
        :func:`~mpc4wis.planning.registry.make_planner` where the navigator runs).
    goals
        The goals in order.
    costmap
        The map the planners see.
    options
        Keyword arguments of :class:`Navigator` (``global_rate_hz``, ``footprint``,
        ``rest_speed_m_s``, ``rest_yaw_rate_rad_s``, ``progress``).
    """

    robot: Robot
    planner: Any
    goals: tuple[Goal, ...]
    costmap: Costmap
    options: dict[str, Any] = field(default_factory=dict)

    def build(self) -> Navigator:
        """Build the navigator (its planner prepared by its first reset)."""
        from mpc4wis.planning.registry import make_planner

        local = make_planner(self.planner, self.robot)
        return Navigator(self.robot, local, self.goals, self.costmap, **self.options)


class FilterNavigator:
    """A velocity filter behind the navigator's interface (its calls beside the loop).

    Each :class:`PlanRequest` carries the source's command and the flip manager's; the
    :class:`Plan` is the filter's answer (its branch vector when it asks for a flip).
    """

    def __init__(self, velocity_filter: VelocityFilter) -> None:
        self.velocity_filter = velocity_filter
        self.stats = StackStats()

    def plan(self, request: PlanRequest) -> Plan:
        """Filter the request's command."""
        zero = np.zeros(3)
        command = zero if request.command is None else request.command
        commanded = zero if request.commanded is None else request.commanded
        out = self.velocity_filter.filter(request.t_s, command, commanded, request.branches)
        self.stats.planner_times_s.append(out.solve_time_s)
        branches = np.array(out.branches, dtype=np.int8) if out.flip else None
        velocity = np.array(out.velocity)
        return Plan(
            request.t_s,
            velocity,
            branches,
            0,
            planner_time_s=out.solve_time_s,
            status=out.status,
        )

    def reset(self) -> None:
        """Forget the filter's state."""
        self.velocity_filter.reset()
        self.stats = StackStats()

    def summary(self) -> NavigatorSummary:
        """Return the filter calls' times (no goals, recoveries or guard stops)."""
        return NavigatorSummary(self.stats)


@dataclass(frozen=True)
class FilterSpec:
    """A picklable recipe of a :class:`FilterNavigator` (for a filtering process)."""

    robot: Robot
    settings: VelocityFilterSettings | None = None

    def build(self) -> FilterNavigator:
        """Build the filter with every branch vector's pieces prepared."""
        velocity_filter = VelocityFilter(self.robot, self.settings)
        velocity_filter.prepare()
        return FilterNavigator(velocity_filter)
