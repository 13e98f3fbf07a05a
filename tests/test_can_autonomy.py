"""Autonomous goal missions on the real-time loop: simulated drives in a simulated world.

Every run drives a tiny world built here (an empty room, a goal 1-2 m ahead, the "follow"
planner) against :class:`~mpc4wis.can.sim_drives.SimulatedDrives` on a virtual bus, with
the world's localisation as the pose source, and asserts the loop's reactions to the
faults of autonomy (a planner that raises or stops answering, a pose jump, a goal the
progress monitor gives up on, no pose before arming) with bounds on the loop's monotonic
clock. A run takes 2-6 s.
"""

from __future__ import annotations

import itertools
import math
import os
import time
from collections.abc import Callable, Iterator
from types import SimpleNamespace
from typing import Any

import can
import numpy as np
import pytest

from mpc4wis.can.autonomy import StatusLine, mission_summary
from mpc4wis.can.config import CanSettings
from mpc4wis.can.driver import DriveBus
from mpc4wis.can.loop import (
    CanLoop,
    CycleInfo,
    FaultKind,
    LoopPhase,
    LoopReport,
    LoopSettings,
    SafetyEvent,
    goal_stack,
    run_virtual,
)
from mpc4wis.can.protocol import HOST_TO_DRIVE, AxisState, Cmd, Codec
from mpc4wis.can.sim_drives import SimulatedDrives
from mpc4wis.errors import BusFaultError
from mpc4wis.executors import PlanningExecutor
from mpc4wis.model import Robot
from mpc4wis.navigator import NavigatorSummary, Plan, PlanRequest, StackStats
from mpc4wis.planning.costmap import Costmap, OccupancyGrid
from mpc4wis.planning.interfaces import Goal
from mpc4wis.planning.progress import ProgressSettings
from mpc4wis.planning.registry import make_flip_manager
from mpc4wis.pose import PoseFix, PoseSource
from mpc4wis.sim.robot_world import SimWorld
from mpc4wis.sim.scenarios import Scenario
from mpc4wis.stack import NavigationStack, StackSettings

#: Against the wall clock (loops, threads, processes): run apart from parallel tests.
pytestmark = pytest.mark.realtime

ROBOT = Robot.paper()
#: The shared-host timeouts of tests/test_can_loop.py: the simulated drives, the planner
#: thread and the loop share two cores with other processes.
SETTINGS = CanSettings.default(ROBOT, feedback_timeout_s=0.08, max_feedback_latency_s=0.07)
#: Slack for thread scheduling and virtual-bus delivery in wall-clock bounds [s].
SLACK_S = 0.06
PLANNER = "follow"
CODEC = Codec()
_channels = itertools.count()


# -- the world ---------------------------------------------------------------------------------
def room(goal_x_m: float = 1.0, wall: bool = False) -> Scenario:
    """An empty room, the robot at the origin, one goal (at rest) ``goal_x_m`` ahead.

    ``wall``: a wall across the whole room between the robot and the goal (unreachable).
    """
    grid = OccupancyGrid.empty((-1.5, -1.5, 3.5, 1.5), 0.05, border_m=0.1)
    if wall:
        grid = grid.with_rectangles([[1.2, -1.5, 1.4, 1.5]])
    return Scenario(
        "room",
        Costmap(grid),
        np.zeros(3),
        (Goal(goal_x_m, 0.0, stop=True),),
        time_limit_s=20.0,
        nominal_travel_time_s=3.0,
        jitter_m=0.0,
    )


def stack_for(
    world: SimWorld,
    executor: str = "thread",
    *,
    plan_stale_s: float | None = None,
    plan_timeout_s: float = 2.0,
    progress: ProgressSettings | None = None,
) -> NavigationStack:
    settings = StackSettings(
        control_rate_hz=SETTINGS.control_rate_hz,
        plan_rate_hz=5.0,
        executor=executor,
        plan_stale_s=plan_stale_s,
        plan_timeout_s=plan_timeout_s,
        progress=ProgressSettings() if progress is None else progress,
    )
    return NavigationStack(
        ROBOT,
        make_flip_manager(PLANNER, ROBOT),
        PLANNER,
        goals=world.world.goals,
        costmap=world.world.costmap,
        settings=settings,
    )


# -- wrappers that inject faults -----------------------------------------------------------
class FaultyExecutor:
    """Delegates to the stack's executor; from mission time ``after_s`` on its ``poll``
    returns a plan with ``error`` set (``mode="error"``) or nothing (``mode="silent"``)."""

    def __init__(self, inner: PlanningExecutor, after_s: float, mode: str) -> None:
        self.inner = inner
        self.name = inner.name
        self.after_s = after_s
        self.mode = mode
        self.t_s = 0.0
        self.injected_at_s: float | None = None  # mission time of the first faulty poll

    def start(self, warm_up: PlanRequest | None = None) -> None:
        self.inner.start(warm_up)

    def reset(self) -> None:
        self.inner.reset()
        self.t_s = 0.0

    def submit(self, request: PlanRequest) -> None:
        self.t_s = request.t_s
        self.inner.submit(request)

    def poll(self) -> Plan | None:
        plan = self.inner.poll()
        if self.t_s < self.after_s:
            return plan
        if self.injected_at_s is None:
            self.injected_at_s = self.t_s
        if self.mode == "silent":
            return None
        return Plan(self.t_s, np.full(3, np.nan), None, -1, error="RuntimeError: injected")

    def summary(self) -> NavigatorSummary:
        return self.inner.summary()

    def close(self) -> None:
        self.inner.close()


def break_executor(stack: NavigationStack, after_s: float, mode: str) -> FaultyExecutor:
    assert stack.executor is not None
    faulty = FaultyExecutor(stack.executor, after_s, mode)
    stack.executor = faulty
    return faulty


class JumpingSource:
    """A pose source whose fixes jump ``offset`` once ``jumping`` is set."""

    def __init__(self, inner: PoseSource, offset: tuple[float, float, float]) -> None:
        self.inner = inner
        self.offset = np.asarray(offset, dtype=np.float64)
        self.jumping = False
        self.jumped_at: float | None = None  # clock of the first shifted fix

    def poll(self, now_s: float) -> list[PoseFix]:
        fixes = self.inner.poll(now_s)
        if not self.jumping:
            return fixes
        if fixes and self.jumped_at is None:
            self.jumped_at = now_s
        return [PoseFix(f.stamp_s, f.pose + self.offset, f.covariance) for f in fixes]

    def close(self) -> None:
        self.inner.close()


class SilentSource:
    """A pose source that never has a fix (the localisation is not running)."""

    def poll(self, now_s: float) -> list[PoseFix]:
        return []

    def close(self) -> None:
        pass


# -- a rig: the world's simulated drives, the host's DriveBus and a sniffer --------------------
class Sniffer:
    """A third node on the bus that records every frame in bus order."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.frames: list[tuple[float, can.Message]] = []
        self.notifier = can.Notifier(bus, [self._on], timeout=0.05)

    def _on(self, msg: can.Message) -> None:
        self.frames.append((time.perf_counter(), msg))

    def host_frames(self) -> list[tuple[float, Any]]:
        out = []
        for t, msg in list(self.frames):
            if msg.is_error_frame:
                continue
            try:
                frame = CODEC.decode(msg)
            except Exception:
                continue
            if frame.cmd in HOST_TO_DRIVE:
                out.append((t, frame))
        return out


class Rig:
    def __init__(self, scenario: Scenario) -> None:
        channel = f"test-autonomy-{os.getpid()}-{next(_channels)}"
        self.world = SimWorld(scenario, ROBOT, seed=0)
        self.sim = SimulatedDrives(
            can.Bus(interface="virtual", channel=channel, receive_own_messages=False),
            ROBOT,
            SETTINGS,
            self.world.physics,
            own_bus=True,
            watchdog_s=SETTINGS.drive_watchdog_s,
        )
        self.sniffer = Sniffer(
            can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        )
        host = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.drives = DriveBus(host, SETTINGS, own_bus=True)
        self.sim.start()
        self.drives.start()
        self.loop: CanLoop | None = None

    def run(
        self,
        stack: NavigationStack,
        *,
        pose_source: PoseSource | None = None,
        hook: Callable[[CycleInfo], None] | None = None,
        duration_s: float = 15.0,
        pose_wait_s: float = 5.0,
        status: Callable[[str], None] | None = None,
    ) -> LoopReport:
        self.loop = CanLoop(
            ROBOT,
            self.drives,
            stack,
            LoopSettings(install_signal_handlers=False, record_trace=True),
            cycle_hook=hook,
            endpoints=self.sim.endpoints,
            pose_source=self.world.pose_source() if pose_source is None else pose_source,
            status=status,
            pose_wait_s=pose_wait_s,
        )
        report = self.loop.run(duration_s)
        time.sleep(0.1)  # anything sent late would reach the sniffer by now
        return report

    def idle_at(self, since: float) -> float:
        """When the last axis went idle (or latched an error) after ``since`` (inf: never)."""
        latest = -math.inf
        for node in SETTINGS.node_ids:
            times = [
                t
                for t, what in self.sim.axis_events(node)
                if t >= since and (what == "idle" or what.startswith("error"))
            ]
            if not times:
                return math.inf
            latest = max(latest, times[0])
        return latest

    def close(self) -> None:
        self.drives.close()
        self.sim.close()
        self.sniffer.notifier.stop()
        self.sniffer.bus.shutdown()


@pytest.fixture
def make_rig() -> Iterator[Callable[[Scenario], Rig]]:
    rigs: list[Rig] = []

    def make(scenario: Scenario) -> Rig:
        rigs.append(Rig(scenario))
        return rigs[-1]

    yield make
    for r in rigs:
        r.close()


def event_of(report: LoopReport, kind: FaultKind) -> SafetyEvent:
    found = [e for e in report.events if e.kind is kind]
    assert found, f"no {kind} in {report.format_text()}"
    return found[0]


def assert_nothing_after_disarm(rig: Rig, report: LoopReport) -> None:
    """After the IDLE requests of the disarm the host sent nothing (but an escalation's
    ``Estop``), and it never tried to."""
    assert report.final_phase is LoopPhase.DISARMED
    assert report.counters.blocked_after_disarm == 0
    frames = [f for _, f in rig.sniffer.host_frames()]
    idle = [
        i
        for i, f in enumerate(frames)
        if f.cmd is Cmd.SET_AXIS_STATE and f.signals["Axis_Requested_State"] == AxisState.IDLE
    ]
    assert idle, "no disarm on the bus"
    after = frames[min(idle) :]
    n_axes = len(SETTINGS.node_ids)
    assert {f.node_id for f in after[:n_axes]} == set(SETTINGS.node_ids)
    assert all(
        (f.cmd is Cmd.SET_AXIS_STATE and f.signals["Axis_Requested_State"] == AxisState.IDLE)
        or f.cmd is Cmd.ESTOP
        for f in after
    ), [f.cmd for f in after]


def assert_controlled_stop_in_bound(rig: Rig, report: LoopReport, event: SafetyEvent) -> None:
    """A controlled stop from ``event``; disarmed and every axis idle within the bound."""
    assert event.reaction == "controlled_stop"
    assert report.stop_cycle == event.cycle
    assert report.disarm_t_s is not None and report.stop_speed_rad_s is not None
    gap = max(report.stats.period_max_s, SETTINGS.period_s)
    bound = SETTINGS.stop_time_bound_s(ROBOT, report.stop_speed_rad_s, gap)
    assert 0.0 < report.disarm_t_s - event.t_s <= bound + 1e-9
    t_event = report.started_at_s + event.t_s
    assert rig.idle_at(t_event) - t_event <= bound + SLACK_S
    assert set(rig.sim.axis_states().values()) == {AxisState.IDLE}
    assert_nothing_after_disarm(rig, report)


def speed_at(report: LoopReport, t_s: float) -> float:
    """The measured planar speed [m/s] in the last cycle at or before loop time ``t_s``."""
    assert report.trace is not None
    k = int(np.searchsorted(report.trace["t_s"], t_s, side="right")) - 1
    return float(np.hypot(*report.trace["v_meas"][k, :2]))


def moving_when(report: LoopReport, t_s: float) -> None:
    assert speed_at(report, t_s) > 0.1, "the robot was not driving when the fault hit"


# -- a mission to its goal ---------------------------------------------------------------------
@pytest.mark.parametrize("executor", ["thread", "process"])
def test_an_autonomous_run_reaches_its_goal(executor: str) -> None:
    world = SimWorld(room(1.0), ROBOT, seed=0)
    stack = goal_stack(
        ROBOT, PLANNER, world.world.goals, world.world.costmap, SETTINGS, executor=executor
    )
    lines: list[str] = []
    run = run_virtual(
        ROBOT,
        stack,
        can_settings=SETTINGS,
        duration_s=15.0,
        loop_settings=LoopSettings(install_signal_handlers=False),
        physics=world.physics,
        pose_source=world.pose_source(),
        status=lines.append,
    )
    report = run.report
    assert report.faults == (), report.format_text()
    assert report.events[0].kind is FaultKind.MISSION_FINISHED
    assert report.events[-1].kind is FaultKind.DISARMED
    m = report.mission
    assert m["reached"] is True and m["goal_failure"] is None
    assert m["goals_reached"] == m["n_goals"] == 1
    assert m["executor"] == executor and m["plans"] > 3
    assert m["discontinuities"] == report.controller["discontinuities"]
    assert m["wheel_flips"] == report.controller["wheel_flips"]
    assert m["planner_fault"] is None and m["stale_plans"] == 0
    assert m["pose_fixes"]["accepted"] > 5 and m["pose_fixes"]["jumps"] == 0
    # travel time: from the start of the mission to the plan that saw the goal reached,
    # before the loop's end (~1 m at 0.5 m/s; 12 s on a very loaded host)
    finished = report.events[0].t_s
    assert 1.0 < m["travel_time_s"] <= finished + 1e-9
    assert m["travel_time_s"] < 12.0
    metrics = world.metrics()
    assert metrics["collisions"] == 0
    goal = world.world.goals[0]
    assert math.hypot(run.true_pose[0] - goal.x_m, run.true_pose[1] - goal.y_m) < (
        goal.xy_tolerance_m + 0.05
    )
    assert set(run.sim_axis_states.values()) == {AxisState.IDLE}
    assert report.counters.blocked_after_disarm == 0
    # the operator's line: about once a second, with the goal and the planner's p99
    assert len(lines) >= 1
    for line in lines:
        assert "goal 1/1" in line and "planner p99" in line, line
    assert len(lines) <= math.ceil(finished) + 1


# -- planner faults ----------------------------------------------------------------------------
def test_a_planner_exception_stops_the_robot(make_rig: Callable[[Scenario], Rig]) -> None:
    rig = make_rig(room(2.0))
    stack = stack_for(rig.world)
    faulty = break_executor(stack, after_s=1.0, mode="error")
    report = rig.run(stack)
    event = event_of(report, FaultKind.PLANNER_FAULT)
    assert faulty.injected_at_s is not None
    assert "planner failed" in event.detail and "injected" in event.detail
    assert report.mission["planner_fault"] == event.detail
    assert not report.mission["reached"]
    moving_when(report, event.t_s - SETTINGS.period_s)
    assert_controlled_stop_in_bound(rig, report, event)
    assert [e.kind for e in report.faults] == [FaultKind.PLANNER_FAULT]


def test_a_stale_plan_slows_down_then_stops(make_rig: Callable[[Scenario], Rig]) -> None:
    rig = make_rig(room(2.0))
    stale_s, timeout_s = 0.3, 1.2
    stack = stack_for(rig.world, plan_stale_s=stale_s, plan_timeout_s=timeout_s)
    faulty = break_executor(stack, after_s=1.0, mode="silent")
    report = rig.run(stack)
    event = event_of(report, FaultKind.STALE_PLAN)
    assert faulty.injected_at_s is not None
    assert stack.stale_plans >= 1 and report.mission["stale_plans"] >= 1
    assert event.detail.startswith("stale plan")
    assert report.mission["planner_fault"] == event.detail
    # The last plan answered a request at most one planning period before the injection;
    # the timeout counts from that request (mission time = loop time - arming time).
    assert report.trace is not None
    phases = list(report.trace["phase"])
    t_run0 = float(report.trace["t_s"][phases.index(LoopPhase.RUNNING.value)])
    t_inject = t_run0 + faulty.injected_at_s
    period = 1.0 / stack.settings.plan_rate_hz
    gap = max(report.stats.period_max_s, SETTINGS.period_s)
    assert t_inject - period + timeout_s - gap <= event.t_s <= t_inject + timeout_s + SLACK_S
    # moving when the planner fell silent, at rest (slowed down by the stack) before the
    # timeout: a stop ramp from 0.5 m/s at 1 m/s^2 takes 0.5 s of the 0.9 s between
    # the staleness bound and the timeout
    moving_when(report, t_inject)
    assert speed_at(report, event.t_s) < 0.05
    assert report.stop_speed_rad_s is not None and report.stop_speed_rad_s < 1.0
    assert_controlled_stop_in_bound(rig, report, event)


# -- pose jump ---------------------------------------------------------------------------------
def test_a_pose_jump_stops_the_robot(make_rig: Callable[[Scenario], Rig]) -> None:
    rig = make_rig(room(2.0))
    source = JumpingSource(rig.world.pose_source(), (1.0, 0.0, 0.0))
    state: dict[str, float] = {}

    def hook(info: CycleInfo) -> None:
        if info.phase is LoopPhase.RUNNING and "first" not in state:
            state["first"] = info.t_s
        if "first" in state and info.t_s >= state["first"] + 1.0 and not source.jumping:
            source.jumping = True
            state["t"] = info.t_s

    report = rig.run(stack_for(rig.world), pose_source=source, hook=hook)
    event = event_of(report, FaultKind.POSE_JUMP)
    assert "t" in state and source.jumped_at is not None
    distance = float(event.detail.split("a pose fix ")[1].split(" m")[0])
    assert 0.8 < distance < 1.2  # the 1 m shift, plus the localisation's noise
    # detected in the cycle that took the first shifted fix (pose fixes come at 10 Hz,
    # 50 ms late)
    assert state["t"] < event.t_s <= state["t"] + 0.1 + 0.05 + SLACK_S
    assert report.mission["pose_fixes"]["jumps"] >= 1
    # the jump was reported, not applied: the estimate stays where the robot is
    assert abs(report.pose[0] - rig.world.true_pose()[0]) < 0.3
    moving_when(report, event.t_s - SETTINGS.period_s)
    assert_controlled_stop_in_bound(rig, report, event)


# -- goal unreachable ----------------------------------------------------------------------
def test_an_unreachable_goal_stops_with_the_reason(make_rig: Callable[[Scenario], Rig]) -> None:
    rig = make_rig(room(2.5, wall=True))
    progress = ProgressSettings(window_s=0.8, recovery_time_s=0.5)
    report = rig.run(stack_for(rig.world, progress=progress))
    event = event_of(report, FaultKind.GOAL_UNREACHABLE)
    assert event.detail.startswith("goal 0: no progress")
    assert "replan, flip, back-off, rotate" in event.detail
    m = report.mission
    assert m["goal_failure"] == event.detail
    assert not m["reached"] and m["goals_reached"] == 0
    assert rig.world.metrics()["collisions"] == 0
    assert_controlled_stop_in_bound(rig, report, event)


class FinishedExecutor:
    """An executor whose first plan says the mission is over: the goal failed."""

    name = "thread"

    def __init__(self, failure: str | None) -> None:
        self.failure = failure
        self.t_s: float | None = None

    def start(self, warm_up: PlanRequest | None = None) -> None:
        pass

    def reset(self) -> None:
        self.t_s = None

    def submit(self, request: PlanRequest) -> None:
        self.t_s = request.t_s

    def poll(self) -> Plan | None:
        if self.t_s is None:
            return None
        return Plan(self.t_s, np.zeros(3), None, 0, finished=True, goal_failure=self.failure)

    def summary(self) -> NavigatorSummary:
        # what a navigator that failed its goal reports (the stack's stats after close())
        return NavigatorSummary(StackStats(finished_at_s=self.t_s, goal_failure=self.failure))

    def close(self) -> None:
        pass


def test_mission_summary_of_a_failed_goal(make_rig: Callable[[Scenario], Rig]) -> None:
    rig = make_rig(room(1.0))
    stack = stack_for(rig.world)
    assert stack.executor is not None
    stack.executor.close()
    stack.executor = FinishedExecutor("goal 0: blocked (test)")
    report = rig.run(stack)
    event = event_of(report, FaultKind.GOAL_UNREACHABLE)
    assert event.detail == "goal 0: blocked (test)"
    assert event.t_s < 1.0  # the first plan
    summary = mission_summary(stack, report.run_time_s)
    assert summary["goal_failure"] == "goal 0: blocked (test)"
    assert summary["reached"] is False and summary["goals_reached"] == 0
    assert report.mission["goal_failure"] == "goal 0: blocked (test)"
    assert_nothing_after_disarm(rig, report)


# -- no pose, no arming ------------------------------------------------------------------------
def test_no_pose_fix_refuses_to_arm(make_rig: Callable[[Scenario], Rig]) -> None:
    rig = make_rig(room(1.0))
    stack = stack_for(rig.world)
    t0 = time.perf_counter()
    with pytest.raises(BusFaultError, match="refusing to arm: no pose"):
        rig.run(stack, pose_source=SilentSource(), pose_wait_s=0.3)
    waited = time.perf_counter() - t0
    assert 0.3 <= waited < 0.3 + 2.0
    for node in SETTINGS.node_ids:
        assert "closed loop" not in [what for _, what in rig.sim.axis_events(node)]
    frames = [f for _, f in rig.sniffer.host_frames()]
    assert not [
        f
        for f in frames
        if f.cmd is Cmd.SET_AXIS_STATE
        and f.signals["Axis_Requested_State"] == AxisState.CLOSED_LOOP_CONTROL
    ]
    assert not [f for f in frames if f.cmd in (Cmd.SET_INPUT_VEL, Cmd.SET_INPUT_POS)]
    assert set(rig.sim.axis_states().values()) == {AxisState.IDLE}


# -- the operator's line -----------------------------------------------------------------------
def test_status_line_about_once_a_second() -> None:
    goals = (Goal(1.0, 0.0), Goal(2.0, 0.0, stop=True))
    stack = SimpleNamespace(
        goals=goals,
        goal_index=1,
        goal=goals[1],
        plan_latencies_s=[],
        stale_plans=2,
    )
    lines: list[str] = []
    status = StatusLine(lines.append)
    works: list[float] = []
    for k in range(551):  # 5.5 s at 100 Hz
        works.append(0.002)
        stack.plan_latencies_s.append(0.010 + 0.001 * (k % 3))
        status.maybe(k * 0.01, stack, np.array([0.5, 0.0, 0.0]), works, 0)  # type: ignore[arg-type]
    assert len(lines) == 5
    for line in lines:
        assert "goal 2/2 1.50 m to go" in line
        assert "planner p99 12.0 ms" in line and "stale plans 2" in line
        assert "loop p99 2.00 ms" in line and "faults 0" in line


def test_status_line_after_a_stall_writes_one_line() -> None:
    goals = (Goal(1.0, 0.0, stop=True),)
    stack = SimpleNamespace(
        goals=goals, goal_index=0, goal=goals[0], plan_latencies_s=[0.01], stale_plans=0
    )
    lines: list[str] = []
    status = StatusLine(lines.append)
    status.maybe(0.0, stack, np.zeros(3), [0.002], 0)  # type: ignore[arg-type]
    status.maybe(1.0, stack, np.zeros(3), [0.002], 0)  # type: ignore[arg-type]
    assert len(lines) == 1
    # the host stalls 3 s: one line when it is back, the next about a second later
    status.maybe(5.0, stack, np.zeros(3), [0.002], 0)  # type: ignore[arg-type]
    status.maybe(5.01, stack, np.zeros(3), [0.002], 0)  # type: ignore[arg-type]
    assert len(lines) == 2
