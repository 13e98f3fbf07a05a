"""The navigation stack: rates as schedules on any clock, both missions, failures, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from mpc4wis.errors import ConfigurationError, SolverError
from mpc4wis.flip_manager import FlipManager
from mpc4wis.model import Robot
from mpc4wis.planning.costmap import Costmap, OccupancyGrid
from mpc4wis.planning.global_planner import GlobalPlanner
from mpc4wis.planning.interfaces import Goal, PlannerContext, PlannerOutput
from mpc4wis.stack import NavigationStack, Sensing, StackSettings, goal_reached

#: Against the wall clock (loops, threads, processes): run apart from parallel tests.
pytestmark = pytest.mark.realtime

PAPER = Robot.paper()
OPEN = Costmap(OccupancyGrid.empty((-3.0, -3.0, 3.0, 3.0), 0.05, border_m=0.1))
STILL = np.zeros(4)


class Fixed:
    """A Sensing that reports a fixed pose and velocity and counts the questions."""

    def __init__(self, pose=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0)) -> None:
        self.pose_value = np.array(pose, dtype=float)
        self.velocity_value = np.array(velocity, dtype=float)
        self.asked: list[float] = []

    def pose(self, t_s: float) -> np.ndarray:
        self.asked.append(t_s)
        return self.pose_value.copy()

    def velocity(self, t_s: float) -> np.ndarray:
        return self.velocity_value.copy()


class Recorder:
    """A planner that answers a constant velocity and records when it was asked."""

    name = "recorder"

    def __init__(self, velocity=(0.1, 0.0, 0.0), error: Exception | None = None) -> None:
        self.velocity = np.array(velocity, dtype=float)
        self.error = error
        self.times: list[float] = []
        self.resets = 0

    def reset(self, robot: Robot) -> None:
        self.resets += 1
        self.times = []

    def plan(self, context: PlannerContext) -> PlannerOutput:
        self.times.append(context.t_s)
        if self.error is not None:
            raise self.error
        return PlannerOutput(velocity=self.velocity, solve_time_s=1e-4)


class CountingGlobal(GlobalPlanner):
    def __init__(self, costmap: Costmap) -> None:
        super().__init__(costmap)
        self.times: list[float] = []

    def plan(self, start_xy, goal_xy, t_s=None):  # type: ignore[no-untyped-def, override]
        self.times.append(t_s)
        return super().plan(start_xy, goal_xy, t_s=t_s)


AHEAD = (Goal(2.0, 0.0, stop=True),)


def goal_stack(planner=None, goals=AHEAD, **settings) -> NavigationStack:
    return NavigationStack(
        PAPER,
        FlipManager(PAPER),
        planner or Recorder(),
        goals=goals,
        costmap=OPEN,
        global_planner=CountingGlobal(OPEN),
        settings=StackSettings(**settings),
    )


def test_a_simulated_clock_plans_at_every_due_time() -> None:
    stack, sensing = goal_stack(), Fixed()
    planner, gplanner = stack.local_planner, stack.global_planner
    for k in range(301):  # 3 s at 100 Hz
        assert stack.step(k / 100.0, STILL, STILL, sensing) is not None
    assert planner.times == pytest.approx(np.arange(16) * 0.2)
    assert gplanner.times == pytest.approx([0.0, 1.0, 2.0, 3.0])
    assert sensing.asked == planner.times  # sensing is asked only when planning


def test_a_jittery_wall_clock_never_plans_twice_for_one_due_time() -> None:
    stack, sensing = goal_stack(), Fixed()
    planner = stack.local_planner
    rng = np.random.default_rng(0)
    times = np.arange(200) * 0.01 + rng.uniform(-0.003, 0.003, 200)
    times = np.concatenate([np.maximum.accumulate(np.clip(times, 0.0, None)), [3.5, 3.51]])
    for t in times:
        stack.step(float(t), STILL, STILL, sensing)
    planned = np.array(planner.times)
    # one plan per 0.2 s window, the first at or after each due time ...
    due = np.arange(10) * 0.2
    first = [float(times[np.argmax(times >= d - 1e-8)]) for d in due]
    assert planned[:10] == pytest.approx(first)
    # ... and a gap of 1.5 s costs one plan, not seven
    assert planned[10:] == pytest.approx([3.5])


def test_a_velocity_mission_follows_its_source_and_ends_with_it() -> None:
    answers = iter([(0.2, 0.0, 0.0)] * 5 + [None])
    seen: list[float] = []

    def source(t_s, pose, velocity):
        seen.append(t_s)
        return next(answers)

    stack = NavigationStack(PAPER, FlipManager(PAPER), velocity_source=source)
    sensing = Fixed()
    commands = [stack.step(k / 100.0, STILL, STILL, sensing) for k in range(7)]
    assert all(c is not None for c in commands[:5])
    assert commands[5] is None and commands[6] is None  # over, and stays over
    assert stack.finished and stack.stats.finished_at_s == pytest.approx(0.05)
    assert seen == pytest.approx(np.arange(6) / 100.0)  # every step, no more after the end
    assert np.array_equal(stack.velocity_planned, [0.2, 0.0, 0.0])


def test_a_velocity_source_can_have_its_own_rate() -> None:
    calls: list[float] = []

    def source(t_s, pose, velocity):
        calls.append(t_s)
        return (0.0, 0.0, 0.0)

    stack = NavigationStack(
        PAPER,
        FlipManager(PAPER),
        velocity_source=source,
        settings=StackSettings(velocity_rate_hz=10.0),
    )
    for k in range(100):
        stack.step(k / 100.0, STILL, STILL, Fixed())
    assert calls == pytest.approx(np.arange(10) * 0.1)


def test_goals_are_taken_in_order_and_the_last_needs_rest() -> None:
    goals = (Goal(0.0, 0.0), Goal(0.0, 0.0, stop=True))
    stack = goal_stack(goals=goals)
    moving = Fixed(velocity=(0.2, 0.0, 0.0))
    assert stack.step(0.0, STILL, STILL, moving) is not None  # first reached, last not at rest
    assert stack.goal_index == 1 and stack.stats.goal_times_s == [0.0]
    assert stack.step(0.2, STILL, STILL, Fixed()) is None  # at rest now: done
    assert stack.goal_index == 2 and stack.stats.finished_at_s == pytest.approx(0.2)
    assert len(stack.stats.paths) == 1


def test_a_failing_planner_is_counted_and_stops_the_robot() -> None:
    stack = goal_stack(Recorder(error=SolverError("no solution")))
    for k in range(40):
        stack.step(k / 100.0, STILL, STILL, Fixed())
    assert stack.stats.planner_failures == 2
    assert np.isnan(stack.velocity_planned).all()
    assert np.array_equal(stack.last_command, np.zeros(3))  # the planners see a stop
    assert stack.flip_manager.invalid_commands == 40


def test_reset_starts_the_mission_again() -> None:
    stack = goal_stack()
    for k in range(50):
        stack.step(k / 100.0, STILL, STILL, Fixed())
    resets = stack.local_planner.resets
    stack.reset(steer_rad=np.full(4, 0.1))
    assert stack.local_planner.resets == resets + 1
    assert stack.stats.planner_times_s == [] and stack.goal_index == 0
    stack.step(0.0, STILL, STILL, Fixed())
    assert stack.local_planner.times == [0.0]


def test_the_sim_sensing_is_a_sensing() -> None:
    assert isinstance(Fixed(), Sensing)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"velocity_source": lambda t, p, v: None}, "velocity_source"),
        ({"goals": ()}, "goals"),
        ({"local": object()}, "local_planner"),
    ],
)
def test_missions_must_be_whole(kwargs, match) -> None:
    local = kwargs.pop("local", Recorder())
    goals = kwargs.pop("goals", (Goal(1.0, 0.0),))
    with pytest.raises(ConfigurationError, match=match):
        NavigationStack(PAPER, FlipManager(PAPER), local, goals=goals, costmap=OPEN, **kwargs)


def test_settings_and_parts_are_checked() -> None:
    with pytest.raises(ConfigurationError, match=r"plan_rate_hz.*faster than the control rate"):
        StackSettings(plan_rate_hz=200.0)
    with pytest.raises(ConfigurationError, match="control_rate_hz"):
        StackSettings(control_rate_hz=0.0)
    other = Robot.rectangular(steer_min_deg=-150, steer_max_deg=150)
    with pytest.raises(ConfigurationError, match="flip_manager: it was built for another robot"):
        NavigationStack(PAPER, FlipManager(other), velocity_source=lambda t, p, v: None)
    with pytest.raises(ConfigurationError, match="global_planner"):
        NavigationStack(
            PAPER, FlipManager(PAPER), Recorder(), goals=(Goal(1.0, 0.0),), costmap=object()
        )


def test_goal_reached_checks_position_heading_and_rest() -> None:
    goal = Goal(1.0, 0.0, yaw_rad=0.5, xy_tolerance_m=0.1, yaw_tolerance_rad=0.1)
    here = np.array([1.05, 0.0, 0.55])
    still = np.zeros(3)
    assert goal_reached(goal, here, still, False, 0.03, 0.05)
    assert not goal_reached(goal, here + np.array([0.2, 0, 0]), still, False, 0.03, 0.05)
    assert not goal_reached(goal, here + np.array([0, 0, 0.2]), still, False, 0.03, 0.05)
    assert not goal_reached(goal, here, np.array([0.1, 0, 0]), True, 0.03, 0.05)
    wrapped = np.array([1.0, 0.0, 0.5 - 2 * np.pi])
    assert goal_reached(goal, wrapped, still, True, 0.03, 0.05)


class Answering:
    """An executor stand-in: the plans arrive when the test says so."""

    name = "thread"

    def __init__(self) -> None:
        self.requests: list = []
        self.ready: list = []

    def start(self, warm_up=None) -> None:  # type: ignore[no-untyped-def]
        self.started = True

    def reset(self) -> None:
        self.requests, self.ready = [], []

    def submit(self, request) -> None:  # type: ignore[no-untyped-def]
        self.requests.append(request)

    def poll(self):  # type: ignore[no-untyped-def]
        return self.ready.pop() if self.ready else None

    def summary(self):  # type: ignore[no-untyped-def]
        from mpc4wis.navigator import NavigatorSummary, StackStats

        return NavigatorSummary(StackStats())

    def close(self) -> None:
        pass


def answered(velocity=(0.3, 0.0, 0.0), **settings) -> tuple[NavigationStack, Answering]:  # type: ignore[no-untyped-def]
    stack = goal_stack(executor="thread", **settings)
    fake = Answering()
    stack.executor = fake
    stack._started = True
    return stack, fake


def plan_for(request, velocity=(0.3, 0.0, 0.0), goal_index=0):  # type: ignore[no-untyped-def]
    from mpc4wis.navigator import Plan

    return Plan(request.t_s, np.array(velocity, float), None, goal_index)


def test_beside_the_loop_a_step_never_waits_for_its_plan() -> None:
    stack, fake = answered()
    stack.step(0.0, STILL, STILL, Fixed())
    assert len(fake.requests) == 1 and np.array_equal(stack.velocity_planned, np.zeros(3))
    fake.ready.append(plan_for(fake.requests[0]))
    stack.step(0.03, STILL, STILL, Fixed())  # the plan arrives 30 ms after its request
    assert np.array_equal(stack.velocity_planned, [0.3, 0.0, 0.0])
    assert stack.plan_latencies_s == pytest.approx([0.03])
    assert stack.stats.planner_times_s == [0.0]  # the navigator's own time, reported by its plan


def test_a_stale_plan_slows_the_robot_to_rest_then_faults() -> None:
    stack, fake = answered(plan_stale_s=0.3, plan_timeout_s=1.0)
    stack.step(0.0, STILL, STILL, Fixed())
    fake.ready.append(plan_for(fake.requests[0]))
    scales = []
    for k in range(1, 120):
        t = k / 100.0
        stack.step(t, STILL, STILL, Fixed())
        scales.append(stack._fresh(t)[0] / 0.3)
    scales_arr = np.array(scales)
    t = np.arange(1, 120) / 100.0
    assert np.all(scales_arr[t <= 0.3] == 1.0)  # fresh: followed as planned
    late = scales_arr[t > 0.3]
    assert np.all(np.diff(late) <= 1e-12) and late[-1] == 0.0  # down to rest, monotonically
    # one episode; the ramp takes the robot's acceleration: 0.3 m/s at max_body_accel
    assert stack.stale_plans == 1
    ramp = 0.3 / PAPER.max_body_accel[0]
    assert np.all(late[t[t > 0.3] > 0.3 + ramp + 0.011] == 0.0)
    assert stack.fault is not None and stack.fault.startswith("stale plan")
    fresh = plan_for(fake.requests[-1])
    fake.ready.append(fresh)
    stack.step(1.2, STILL, STILL, Fixed())
    assert stack.stale_time_s > 0.0


def test_a_planner_error_in_a_plan_is_the_stacks_fault() -> None:
    from mpc4wis.navigator import Plan

    stack, fake = answered()
    stack.step(0.0, STILL, STILL, Fixed())
    fake.ready.append(Plan(0.0, np.full(3, np.nan), None, -1, error="RuntimeError: broken"))
    stack.step(0.01, STILL, STILL, Fixed())
    assert stack.fault == "planner failed: RuntimeError: broken"
    assert np.isnan(stack.velocity_planned).all()


def test_a_plan_that_finishes_the_mission_ends_it_at_its_request_time() -> None:
    from mpc4wis.navigator import Plan

    stack, fake = answered()
    stack.step(0.0, STILL, STILL, Fixed())
    fake.ready.append(Plan(0.0, np.zeros(3), None, 1, finished=True))
    assert stack.step(0.05, STILL, STILL, Fixed()) is None
    assert stack.finished and stack.stats.finished_at_s == 0.0
    assert stack.goal_index == 1 and stack.stats.goal_times_s == [0.0]


def test_a_thread_executor_plans_beside_the_step() -> None:
    import time

    stack = goal_stack(executor="thread")
    stack.prepare()
    try:
        t0 = time.monotonic()
        k = 0
        while not stack.plan_latencies_s and time.monotonic() - t0 < 5.0:
            stack.step(k / 100.0, STILL, STILL, Fixed())
            k += 1
            time.sleep(0.002)
        assert stack.plan_latencies_s and np.array_equal(stack.velocity_planned, [0.1, 0, 0])
    finally:
        stack.close()


@pytest.mark.parametrize(
    ("settings", "match"),
    [
        ({"executor": "fork"}, "executor: expected one of inline, thread, process"),
        ({"plan_stale_s": 0.1}, "plan_stale_s: 0.1 s is shorter than one planning period"),
        ({"plan_stale_s": 1.0, "plan_timeout_s": 0.5}, "plan_timeout_s: 0.5 s must exceed"),
    ],
)
def test_planning_beside_the_loop_is_checked(settings, match) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ConfigurationError, match=match):
        StackSettings(**settings)


def test_a_planning_process_needs_a_planner_by_name() -> None:
    with pytest.raises(ConfigurationError, match="registry name or PlannerParams"):
        goal_stack(executor="process")
    stack = NavigationStack(
        PAPER,
        FlipManager(PAPER),
        "follow",
        goals=AHEAD,
        costmap=OPEN,
        settings=StackSettings(executor="process"),
    )
    assert stack.local_planner is None and stack.navigator is None  # built in the process
    with pytest.raises(ConfigurationError, match="another process"):
        _ = stack.progress


def test_new_goals_ride_every_request_until_a_plan_answers_one_that_carried_them() -> None:
    stack, fake = answered(hold=True)
    sensing = Fixed()
    stack.step(0.0, STILL, STILL, sensing)
    fake.ready.append(plan_for(fake.requests[0]))
    stack.step(0.01, STILL, STILL, sensing)
    stack.update_mission([Goal(1.0, 1.0, stop=True)], path=[[0.0, 0.0], [1.0, 1.0]])
    assert stack.goals == (Goal(1.0, 1.0, stop=True),)  # the remaining goals replaced
    for k in range(1, 4):  # three requests, no plan yet: each carries the update
        stack.step(0.2 * k, STILL, STILL, sensing)
        assert fake.requests[-1].update is not None and fake.requests[-1].update.serial == 1
    fake.ready.append(plan_for(fake.requests[1]))  # answers an older request than the last
    stack.step(0.7, STILL, STILL, sensing)
    stack.step(0.8, STILL, STILL, sensing)
    assert fake.requests[-1].update is None  # the planner has it
    np.testing.assert_array_equal(fake.requests[1].update.path, [[0.0, 0.0], [1.0, 1.0]])


def test_a_holding_stack_waits_at_rest_then_drives_to_new_goals() -> None:
    stack = goal_stack(goals=(), hold=True)
    sensing = Fixed()
    for k in range(50):
        assert stack.step(k / 100.0, STILL, STILL, sensing) is not None
    assert not stack.finished and stack.local_planner.times == []
    assert np.array_equal(stack.velocity_planned, np.zeros(3))
    stack.update_mission([Goal(2.0, 0.0, stop=True)])
    stack.step(0.6, STILL, STILL, sensing)
    assert np.array_equal(stack.velocity_planned, [0.1, 0.0, 0.0]) and stack.goal is not None
    sensing.pose_value = np.array([2.0, 0.0, 0.0])
    for k in range(61, 130):
        assert stack.step(k / 100.0, STILL, STILL, sensing) is not None
    assert stack.goal_index == 1 and not stack.finished and stack.goal is None
    with pytest.raises(ConfigurationError, match="a velocity mission has no goals"):
        NavigationStack(
            PAPER, FlipManager(PAPER), velocity_source=lambda t, p, v: None
        ).update_mission([Goal(1.0, 0.0)])


def test_goals_given_before_a_reset_are_handed_to_the_planner_again() -> None:
    stack, fake = answered(hold=True)
    stack.update_mission([Goal(1.0, 1.0, stop=True)])
    stack.reset()  # the loop resets the stack once the drives are ready
    stack.step(0.0, STILL, STILL, Fixed())
    update = fake.requests[-1].update
    assert update is not None and update.goals == (Goal(1.0, 1.0, stop=True),)


@pytest.mark.parametrize("executor", ["thread", "process"])
def test_a_velocity_filter_beside_the_loop_answers_the_newest_command(executor: str) -> None:
    import time

    from mpc4wis.constraints import in_smooth_set
    from mpc4wis.velocity_filter import VelocityFilter

    def teleop(t_s: float, pose: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        return np.array([-0.3, 0.25, 0.0])  # 140°: past the wheels' 130°

    s = StackSettings(velocity_rate_hz=20.0, executor=executor)
    vf = VelocityFilter(PAPER)
    stack = NavigationStack(
        PAPER, FlipManager(PAPER), velocity_source=teleop, velocity_filter=vf, settings=s
    )
    stack.prepare()
    try:
        t0, k = time.monotonic(), 0
        while len(stack.plan_latencies_s) < 5 and time.monotonic() - t0 < 20.0:
            stack.step(k / 100.0, STILL, STILL, Fixed())
            k += 1
            time.sleep(0.01)
        assert len(stack.plan_latencies_s) >= 5
        assert sum(stack.filter_statuses.values()) >= 5
        assert set(stack.filter_statuses) <= {"passed", "tracked", "flip_requests", "stops"}
        v = stack.velocity_planned
        flipped = stack._requested is not None
        assert flipped or in_smooth_set(PAPER, v, stack.flip_manager.branches, margin=-1e-9)
    finally:
        stack.close()
