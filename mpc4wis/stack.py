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
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc4wis.errors import ConfigurationError, check_fields, check_flags, check_integer
from mpc4wis.executors import EXECUTORS, PlanningExecutor, make_executor
from mpc4wis.flip_manager import FlipManager
from mpc4wis.footprint import Footprint
from mpc4wis.geometry import FloatArray
from mpc4wis.model import Robot, WheelCommand
from mpc4wis.navigator import (
    FilterNavigator,
    FilterSpec,
    MissionUpdate,
    Navigator,
    NavigatorSpec,
    NavigatorSummary,
    Plan,
    PlanRequest,
    StackStats,
    _Schedule,
    goal_reached,
)
from mpc4wis.planning.costmap import Costmap
from mpc4wis.planning.global_planner import GlobalPlanner
from mpc4wis.planning.interfaces import CostmapLike, Goal, LocalPlanner
from mpc4wis.planning.progress import ProgressMonitor, ProgressSettings
from mpc4wis.velocity_filter import VelocityFilter

__all__ = [
    "NavigationStack",
    "PlanRequest",
    "Sensing",
    "StackSettings",
    "StackStats",
    "VelocitySource",
    "goal_reached",
]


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
    executor
        Where the local planner runs (:data:`mpc4wis.executors.EXECUTORS`): ``"inline"``
        in the step (the simulator: a step waits for its plan), ``"thread"`` or
        ``"process"`` beside the control loop (the robot: the loop never waits).
    plan_stale_s
        Beside the loop, a plan older than this [s] (counted from the request it answers)
        is stale: the stack scales the last planned velocity down to rest (a positive
        scale keeps it inside its smooth set) and counts the episode. None: three
        planning periods, at least 0.3 s.
    plan_timeout_s
        Beside the loop, no fresh plan for this long [s] makes :attr:`NavigationStack.fault`
        (the loop then stops the robot and disarms).
    hold
        Once every goal is reached (or one is given up), wait at rest for new goals
        (:meth:`NavigationStack.update_mission`) instead of ending the mission; the stack
        may then start without goals (a ROS 2 navigator waiting for ``/goal_pose``).
    max_goals
        End the mission once this many goals are reached (with ``hold``), or None.
    """

    control_rate_hz: float = 100.0
    plan_rate_hz: float = 5.0
    global_rate_hz: float = 1.0
    velocity_rate_hz: float | None = None
    footprint_radius_m: float | None = None
    rest_speed_m_s: float = 0.03
    rest_yaw_rate_rad_s: float = 0.05
    progress: ProgressSettings = field(default_factory=ProgressSettings)
    executor: str = "inline"
    plan_stale_s: float | None = None
    plan_timeout_s: float = 2.0
    hold: bool = False
    max_goals: int | None = None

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
        check_fields(
            self,
            positive=("velocity_rate_hz", "footprint_radius_m", "plan_stale_s"),
            optional=True,
        )
        check_fields(self, positive=("plan_timeout_s",))
        check_flags(self, ("hold",))
        if self.max_goals is not None:
            check_integer(self.max_goals, "max_goals", minimum=1)
        if self.executor not in EXECUTORS:
            raise ConfigurationError(
                f"executor: expected one of {', '.join(EXECUTORS)}, got {self.executor!r}"
            )
        if self.stale_after_s >= self.plan_timeout_s:
            raise ConfigurationError(
                f"plan_timeout_s: {self.plan_timeout_s} s must exceed the staleness bound "
                f"({self.stale_after_s:g} s): a stale plan first slows the robot down"
            )
        if self.plan_stale_s is not None and self.plan_stale_s < 1.0 / self.plan_rate_hz:
            raise ConfigurationError(
                f"plan_stale_s: {self.plan_stale_s} s is shorter than one planning period "
                f"({1.0 / self.plan_rate_hz:g} s); every plan would be stale"
            )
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

    @property
    def stale_after_s(self) -> float:
        """Age [s] beyond which a plan is stale (:attr:`plan_stale_s` or its default)."""
        if self.plan_stale_s is not None:
            return self.plan_stale_s
        return max(3.0 / self.plan_rate_hz, 0.3)


class NavigationStack:
    """Global planner -> local planner -> flip manager, stepped at the control rate.

    Parameters
    ----------
    robot
        The drive.
    flip_manager
        The motion controller (its policy and settings).
    local_planner
        The local planner (goal missions): a planner object, or a registry name or
        :class:`~mpc4wis.planning.registry.PlannerParams` (the ``"process"`` executor
        needs one of these: the planner is built in the planning process).
    goals
        The goals in order (goal missions).
    costmap
        The map the planners see (goal missions).
    global_planner
        The global planner on ``costmap`` (None: one is built for it).
    velocity_source
        A source of body-velocity commands (velocity missions; then no planner, goals or
        map).
    velocity_filter
        A velocity mission's steering-limit filter
        (:class:`~mpc4wis.velocity_filter.VelocityFilter`): each command of the source
        comes out inside the smooth set of the present wheels or as a deliberate flip.
        None: the commands go to the flip manager as they are. With the ``"thread"`` or
        ``"process"`` executor the filter runs there, beside the loop (the process builds
        its own from the filter's robot and settings); plans then go stale as a planner's
        do.
    settings
        Rates, goal bookkeeping and where the planner runs.

    Attributes
    ----------
    goal_index
        Index of the active goal (the number of goals once all are reached).
    footprint
        The collision footprint the planners check with.
    pose_estimate, odometry
        The pose estimate and odometry velocity of the last planning request.
    velocity_planned
        The last body-velocity command of the planner or source (NaN after a failure).
    fault
        Beside the loop: why planning can no longer be trusted (the planner raised, its
        process died, no fresh plan for ``plan_timeout_s``), else None.
    stale_plans
        Episodes in which the newest plan went stale (the robot was slowed to rest).
    plan_latencies_s
        Beside the loop: time from each request to its plan's arrival in [s].
    """

    def __init__(
        self,
        robot: Robot,
        flip_manager: FlipManager,
        local_planner: LocalPlanner | str | Any | None = None,
        *,
        goals: Sequence[Goal] = (),
        costmap: CostmapLike | None = None,
        global_planner: GlobalPlanner | None = None,
        velocity_source: VelocitySource | None = None,
        velocity_filter: VelocityFilter | None = None,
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
        s = self.settings
        self.goals = tuple(goals)
        self.velocity_source = velocity_source
        if velocity_filter is not None:
            if velocity_source is None:
                raise ConfigurationError(
                    "velocity_filter: filters the commands of a velocity source; give one"
                )
            if velocity_filter.robot != robot:
                raise ConfigurationError("velocity_filter: it was built for another robot")
        self.velocity_filter = velocity_filter
        radius = s.footprint_radius_m
        self.footprint = robot.footprint if radius is None else Footprint.circle(radius)
        self.navigator: Navigator | None = None
        self.executor: PlanningExecutor | None = None
        if velocity_source is not None:
            if local_planner is not None or self.goals or costmap is not None:
                raise ConfigurationError(
                    "velocity_source: a velocity mission has no planner, goals or map; "
                    "give either a velocity source or a local planner with goals"
                )
            if velocity_filter is not None and s.executor != "inline":
                self.executor = self._filtering(velocity_filter)
        else:
            self.navigator, self.executor = self._planning(local_planner, costmap, global_planner)
        self.costmap = costmap
        self._plan = _Schedule(s.velocity_rate_hz if velocity_source else s.plan_rate_hz)
        self._inline = s.executor == "inline"
        self._started = False
        self._summary: NavigatorSummary | None = None
        self._built = False
        self._last_update: MissionUpdate | None = None
        self._serial = 0
        self.reset()
        self._built = True

    def _planning(
        self,
        local_planner: Any,
        costmap: CostmapLike | None,
        global_planner: GlobalPlanner | None,
    ) -> tuple[Navigator | None, PlanningExecutor]:
        """Build the navigator (or its recipe) and the executor that runs it."""
        s = self.settings
        options: dict[str, Any] = {
            "global_rate_hz": s.global_rate_hz,
            "footprint": self.footprint,
            "rest_speed_m_s": s.rest_speed_m_s,
            "rest_yaw_rate_rad_s": s.rest_yaw_rate_rad_s,
            "progress": s.progress,
            "hold": s.hold,
        }
        by_name = isinstance(local_planner, str) or _is_params(local_planner)
        if s.executor == "process":
            if not by_name:
                raise ConfigurationError(
                    "local_planner: the 'process' executor builds the planner in its own "
                    "process; give a registry name or PlannerParams, not a planner object"
                )
            if not isinstance(costmap, Costmap) or not (self.goals or s.hold):
                raise ConfigurationError(
                    "goals / costmap: a goal mission needs at least one goal and a Costmap"
                )
            spec = NavigatorSpec(self.robot, local_planner, self.goals, costmap, options)
            return None, make_executor("process", spec=spec)
        if by_name:
            from mpc4wis.planning.registry import make_planner

            local_planner = make_planner(local_planner, self.robot)
        navigator = Navigator(
            self.robot,
            local_planner,
            self.goals,
            costmap,  # type: ignore[arg-type]  # Navigator refuses None with a clear message
            global_planner=global_planner,
            **options,
        )
        return navigator, make_executor(s.executor, navigator)

    def _filtering(self, velocity_filter: VelocityFilter) -> PlanningExecutor:
        """Return the executor that runs the velocity filter beside the loop."""
        if self.settings.executor == "process":
            spec = FilterSpec(self.robot, velocity_filter.settings)
            return make_executor("process", spec=spec)
        return make_executor("thread", FilterNavigator(velocity_filter))

    # -- state ----------------------------------------------------------------------------
    def prepare(self, warm_up: PlanRequest | None = None) -> None:
        """Start the planner's executor (a thread or a process: built, prepared, warm).

        Call it before the drives arm; :meth:`step` starts an executor that was not.
        ``warm_up`` is a request planned once and forgotten (first-call costs). A velocity
        filter builds its tracker pieces here.
        """
        if self.velocity_filter is not None and self.executor is None and not self._started:
            self.velocity_filter.prepare()
            self._started = True
        if self.executor is None or self._started:
            return
        self.executor.start(warm_up)
        self._started = True

    def close(self) -> None:
        """Stop the planner's thread or process (its final statistics are kept)."""
        if self.executor is not None:
            self.executor.close()
            if not self._inline:
                self._summary = self.executor.summary()
            self._started = False

    def reset(self, steer_rad: ArrayLike | None = None) -> None:
        """Start the mission again; the wheels stand at ``steer_rad``."""
        self.flip_manager.reset(steer_rad=steer_rad)
        if self.velocity_filter is not None:
            self.velocity_filter.reset()
        if self.executor is not None and self._built:  # a new navigator starts reset
            self.executor.reset()
        self._plan.reset()
        self._stats = StackStats()
        self._summary = None
        self._goal_index = 0
        self.finished = False
        self.pose_estimate = np.zeros(3)
        self.odometry = np.zeros(3)
        self.velocity_planned = np.zeros(3)
        self._requested: NDArray[np.int8] | None = None
        self._plan_t_s = 0.0
        self._stale_since: float | None = None
        self._stale_scale_rate = 0.0
        self.fault: str | None = None
        self.stale_plans = 0
        self.stale_time_s = 0.0
        self.plan_latencies_s: list[float] = []
        # goals given while running are part of the mission: a reset (the loop resets the
        # stack when the drives are ready) hands the newest update to the planner again
        self._last_filtered = np.zeros(3)
        #: A filtered velocity mission: the filter's answers by kind (passed, tracked,
        #: flip_requests, stops).
        self.filter_statuses: Counter[str] = Counter()
        self._update: MissionUpdate | None = self._last_update
        self._update_t_s = math.inf

    @property
    def stats(self) -> StackStats:
        """:class:`StackStats` of the mission so far.

        Planning in the step: the navigator's. Beside the loop: what the plans that arrived
        told (goal times, planner times, the end), and the navigator's own complete
        statistics once :meth:`close` has stopped it.
        """
        if self.navigator is not None and self._inline:
            return self.navigator.stats
        if self._summary is not None:
            return self._summary.stats
        return self._stats

    @property
    def goal_index(self) -> int:
        """Index of the active goal (the number of goals once all are reached)."""
        if self.navigator is not None and self._inline:
            return self.navigator.goals_reached
        return self._goal_index

    @property
    def progress(self) -> ProgressMonitor:
        """The progress monitor (for a planner in this process)."""
        if self.navigator is None:
            raise ConfigurationError(
                "progress: the planner runs in another process (or there is none); use "
                "summary() for its recoveries"
            )
        return self.navigator.progress

    def summary(self) -> NavigatorSummary:
        """Return the planning's statistics, recoveries and guard stops (any executor)."""
        if self._summary is not None:
            return self._summary
        if self.executor is not None:
            return self.executor.summary()
        return NavigatorSummary(self._stats)

    @property
    def local_planner(self) -> LocalPlanner | None:
        """The local planner (None in a velocity mission or when it runs in a process)."""
        return None if self.navigator is None else self.navigator.local_planner

    @property
    def global_planner(self) -> GlobalPlanner | None:
        """The global planner (None in a velocity mission or when it runs in a process)."""
        return None if self.navigator is None else self.navigator.global_planner

    @property
    def last_command(self) -> FloatArray:
        """The last velocity the planners were told was commanded."""
        return np.zeros(3) if self.navigator is None else self.navigator.last_command

    @property
    def path(self) -> FloatArray | None:
        """The present global path (None before the first plan or out of this process)."""
        return None if self.navigator is None else self.navigator.path

    @property
    def goal(self) -> Goal | None:
        """The active goal (None in a velocity mission or once every goal is reached)."""
        index = self.goal_index
        return self.goals[index] if index < len(self.goals) else None

    def update_mission(self, goals: Sequence[Goal], path: ArrayLike | None = None) -> None:
        """Replace the remaining goals (a new ``/goal_pose``, a ``/plan`` and its end).

        The planner takes them with its next request (wherever it runs); the robot goes at
        once, also when it was holding at rest.

        Parameters
        ----------
        goals
            The new goals in order (at least one).
        path
            (M, 2) a path to the last goal to follow instead of planning one, or None.
        """
        if self.velocity_source is not None:
            raise ConfigurationError("update_mission: a velocity mission has no goals")
        self._serial += 1
        arr = None if path is None else np.asarray(path, dtype=np.float64)
        update = MissionUpdate(tuple(goals), arr, self._serial)
        self._update = self._last_update = update
        self._update_t_s = math.inf  # the time of the first request that carries it
        self.goals = self.goals[: self.goal_index] + update.goals
        self.finished = False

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
        limit = self.settings.max_goals
        if limit is not None and self.goal_index >= limit:
            self._finish(t_s)
            return None
        if self._plan.due(t_s):
            self.pose_estimate = np.asarray(sensing.pose(t_s), dtype=np.float64)
            self.odometry = np.asarray(sensing.velocity(t_s), dtype=np.float64)
            if self.velocity_source is not None:
                if not self._ask_source(t_s):
                    self._finish(t_s)
                    return None
            else:
                if not self._started:
                    self.prepare()
                assert self.executor is not None
                branches = self.flip_manager.branches
                if self._update is not None:
                    self._update_t_s = min(self._update_t_s, t_s)
                request = PlanRequest(
                    t_s, self.pose_estimate, self.odometry, branches, self._update
                )
                self.executor.submit(request)
                if self._inline:
                    self._update = None
        if self.executor is not None:
            plan = self.executor.poll()
            if plan is not None and not self._take(plan, t_s):
                return None
        velocity = self.velocity_planned
        if self.executor is not None and not self._inline:
            velocity = self._fresh(t_s)
        return self.flip_manager.step(
            t_s,
            velocity,
            steer_rad,
            speed_rad_s,
            self.settings.control_period_s,
            self._requested,
        )

    def _finish(self, t_s: float) -> None:
        self.finished = True
        self.stats.finished_at_s = t_s

    def _ask_source(self, t_s: float) -> bool:
        assert self.velocity_source is not None
        out = self.velocity_source(t_s, self.pose_estimate.copy(), self.odometry.copy())
        if out is None:
            return False
        self.velocity_planned = np.asarray(out, dtype=np.float64)
        fm = self.flip_manager
        if self.velocity_filter is not None and self.executor is not None:
            if not self._started:
                self.prepare()
            command = np.array(self.velocity_planned)
            self.velocity_planned = self._last_filtered  # until the filter answers
            self.executor.submit(
                PlanRequest(
                    t_s,
                    self.pose_estimate,
                    self.odometry,
                    fm.branches,
                    command=command,
                    commanded=fm.commanded_velocity,
                )
            )
        elif self.velocity_filter is not None:
            cmd = self.velocity_filter.filter(
                t_s, self.velocity_planned, fm.commanded_velocity, fm.branches
            )
            self.velocity_planned = np.array(cmd.velocity)
            self._requested = np.array(cmd.branches, dtype=np.int8) if cmd.flip else None
            self.filter_statuses[_status_kind(cmd.status)] += 1
        return True

    def _take(self, plan: Plan, t_s: float) -> bool:
        """Adopt ``plan``; return False once the mission is over."""
        if plan.error is not None:
            self.fault = f"planner failed: {plan.error}"
            self.velocity_planned = np.full(3, np.nan)
            self._requested = None
            return True
        if self._update is not None and plan.t_s >= self._update_t_s:
            self._update = None  # the planner has it: it answered a request carrying it
        if not self._inline:
            self.plan_latencies_s.append(max(0.0, t_s - plan.t_s))
            reached = plan.goal_index - self._goal_index
            self._stats.goal_times_s.extend([plan.t_s] * max(0, reached))
            self._stats.planner_times_s.append(plan.planner_time_s)
            self._goal_index = plan.goal_index
            self._plan_t_s = plan.t_s
            if self._stale_since is not None:
                self.stale_time_s += t_s - self._stale_since
                self._stale_since = None
        if plan.finished:
            self.finished = True
            self._stats.finished_at_s = plan.t_s
            self._stats.goal_failure = plan.goal_failure
            if plan.goal_failure is not None:
                self.velocity_planned = np.zeros(3)
            return False
        self.velocity_planned = plan.velocity
        self._requested = plan.branches
        if self.velocity_filter is not None:
            self._last_filtered = plan.velocity
            self.filter_statuses[_status_kind(plan.status)] += 1
        return True

    def _fresh(self, t_s: float) -> FloatArray:
        """Return the planned velocity, scaled down to rest while the newest plan is stale."""
        s = self.settings
        age = t_s - self._plan_t_s
        if age <= s.stale_after_s:
            return self.velocity_planned
        v = self.velocity_planned
        if self._stale_since is None:
            self._stale_since = t_s
            self.stale_plans += 1
            # the slowest stop the robot's acceleration allows on every axis, as one scale
            accel = np.maximum(np.asarray(self.robot.max_body_accel, dtype=np.float64), 1e-6)
            finite = np.where(np.isfinite(v), np.abs(v), 0.0)
            ramp_s = float(np.max(finite / accel))
            self._stale_scale_rate = 1.0 / ramp_s if ramp_s > 0 else math.inf
        if age > s.plan_timeout_s and self.fault is None:
            self.fault = f"stale plan: no plan for {age:.2f} s (timeout {s.plan_timeout_s:g} s)"
        elapsed = t_s - self._stale_since
        scale = max(0.0, 1.0 - elapsed * self._stale_scale_rate)
        out: FloatArray = v * scale
        return out


def _status_kind(status: str) -> str:
    """Return the kind of a velocity filter's answer: passed, flip_requests, stops, tracked."""
    kinds = {"passed": "passed", "flip-request": "flip_requests", "stop": "stops"}
    return kinds.get(status, "tracked")


def _is_params(value: object) -> bool:
    from mpc4wis.planning.registry import PlannerParams

    return isinstance(value, PlannerParams)
