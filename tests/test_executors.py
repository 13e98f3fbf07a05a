"""Planning executors: inline, thread and process; newest request wins; errors come back."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest

from mpc4wis.errors import ConfigurationError
from mpc4wis.executors import (
    EXECUTORS,
    PLANNER_NICENESS,
    InlinePlanning,
    ProcessPlanning,
    ThreadPlanning,
    make_executor,
)
from mpc4wis.model import Robot
from mpc4wis.navigator import Navigator, NavigatorSpec, Plan, PlanRequest
from mpc4wis.planning.costmap import Costmap, OccupancyGrid
from mpc4wis.planning.interfaces import Goal, PlannerContext, PlannerOutput

#: Against the wall clock (loops, threads, processes): run apart from parallel tests.
pytestmark = pytest.mark.realtime

PAPER = Robot.paper()
OPEN = Costmap(OccupancyGrid.empty((-3.0, -3.0, 3.0, 3.0), 0.05, border_m=0.1))
GOALS = (Goal(2.0, 0.0, stop=True),)


class Slow:
    """A planner that takes ``delay_s`` per plan and answers the request's time as vx."""

    name = "slow"

    def __init__(self, delay_s: float = 0.0, fail_at_s: float | None = None) -> None:
        self.delay_s = delay_s
        self.fail_at_s = fail_at_s
        self.seen: list[float] = []

    def reset(self, robot: Robot) -> None:
        self.seen = []

    def plan(self, context: PlannerContext) -> PlannerOutput:
        self.seen.append(context.t_s)
        if self.fail_at_s is not None and context.t_s >= self.fail_at_s:
            raise RuntimeError("the planner broke")
        time.sleep(self.delay_s)
        return PlannerOutput(velocity=np.array([0.1, 0.0, 0.0]), solve_time_s=1e-4)


def request(t_s: float, x: float = 0.0) -> PlanRequest:
    return PlanRequest(t_s, np.array([x, 0.0, 0.0]), np.zeros(3), np.ones(4, dtype=np.int8))


def navigator(planner) -> Navigator:  # type: ignore[no-untyped-def]
    return Navigator(PAPER, planner, GOALS, OPEN)


def wait_plan(executor, timeout_s: float = 10.0) -> Plan:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        plan = executor.poll()
        if plan is not None:
            return plan
        time.sleep(0.002)
    raise AssertionError("no plan arrived")


def test_inline_plans_in_submit_and_hands_each_plan_over_once() -> None:
    ex = InlinePlanning(navigator(Slow()))
    ex.start()
    ex.submit(request(0.0))
    plan = ex.poll()
    assert plan is not None and plan.t_s == 0.0 and plan.velocity[0] == pytest.approx(0.1)
    assert ex.poll() is None
    assert ex.summary().stats.planner_times_s  # the navigator's own statistics


def test_a_thread_plans_the_newest_request_and_never_blocks_submit() -> None:
    planner = Slow(delay_s=0.05)
    ex = ThreadPlanning(navigator(planner))
    ex.start()
    try:
        t0 = time.perf_counter()
        for k in range(5):
            ex.submit(request(0.01 * k))
        assert time.perf_counter() - t0 < 0.04  # five submits, no wait for a plan
        plans = []
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and (not plans or plans[-1].t_s < 0.04):
            plan = ex.poll()
            if plan is not None:
                plans.append(plan)
            time.sleep(0.005)
        # at most the first request was being planned; those queued behind it collapsed
        assert len(planner.seen) <= 2 and planner.seen[-1] == pytest.approx(0.04)
        assert plans[-1].t_s == pytest.approx(0.04)
    finally:
        ex.close()


def test_a_planner_exception_in_a_thread_comes_back_as_a_plan() -> None:
    ex = ThreadPlanning(navigator(Slow(fail_at_s=0.0)))
    ex.start()
    try:
        ex.submit(request(0.2))
        plan = wait_plan(ex)
        assert plan.error is not None and "RuntimeError: the planner broke" in plan.error
        assert np.isnan(plan.velocity).all() and plan.t_s == 0.2
    finally:
        ex.close()


def test_a_thread_must_be_started_and_reset_drops_the_old_mission() -> None:
    ex = ThreadPlanning(navigator(Slow(delay_s=0.05)))
    with pytest.raises(ConfigurationError, match="start"):
        ex.submit(request(0.0))
    ex.start()
    try:
        ex.submit(request(0.0))
        ex.reset()  # while the plan of the old mission is being made
        time.sleep(0.15)
        assert ex.poll() is None
        ex.submit(request(1.0))
        assert wait_plan(ex).t_s == 1.0
    finally:
        ex.close()


def spec(planner: str = "follow") -> NavigatorSpec:
    return NavigatorSpec(PAPER, planner, GOALS, OPEN, {"global_rate_hz": 1.0})


def test_a_process_plans_what_the_same_navigator_plans_here() -> None:
    ex = ProcessPlanning(spec())
    ex.start(warm_up=request(0.0))
    try:
        assert ex.pid is not None and ex.pid != os.getpid()
        ex.submit(request(0.0, x=0.3))
        remote = wait_plan(ex)
        here = spec().build()
        local = here.plan(request(0.0, x=0.3))
        assert np.array_equal(remote.velocity, local.velocity)
        assert remote.goal_index == local.goal_index == 0 and remote.error is None
    finally:
        ex.close()
    stats = ex.summary().stats  # the final statistics came back before the process ended
    assert len(stats.planner_times_s) == 1 and len(stats.paths) == 1


def test_a_dead_planning_process_is_reported_once() -> None:
    ex = ProcessPlanning(spec())
    ex.start()
    try:
        assert ex.pid is not None
        os.kill(ex.pid, signal.SIGKILL)
        deadline = time.monotonic() + 5.0
        plan = None
        while plan is None and time.monotonic() < deadline:
            plan = ex.poll()
            time.sleep(0.01)
        assert plan is not None and plan.error is not None and "exited" in plan.error
        assert ex.poll() is None
    finally:
        ex.close()


def test_a_planner_that_cannot_be_built_fails_start_with_the_reason() -> None:
    ex = ProcessPlanning(spec("no-such-planner"))
    with pytest.raises(ConfigurationError, match="no-such-planner"):
        ex.start()


def test_a_planning_process_does_not_outlive_its_parent(tmp_path) -> None:
    script = tmp_path / "parent.py"
    script.write_text(
        textwrap.dedent(
            """
            import sys, time
            from mpc4wis.executors import ProcessPlanning
            from mpc4wis.model import Robot
            from mpc4wis.navigator import NavigatorSpec
            from mpc4wis.planning.costmap import Costmap, OccupancyGrid
            from mpc4wis.planning.interfaces import Goal

            if __name__ == "__main__":
                grid = OccupancyGrid.empty((-3.0, -3.0, 3.0, 3.0), 0.05, border_m=0.1)
                spec = NavigatorSpec(Robot.paper(), "follow", (Goal(2.0, 0.0),), Costmap(grid))
                ex = ProcessPlanning(spec)
                ex.start()
                print(ex.pid, flush=True)
                time.sleep(60)
            """
        )
    )
    parent = subprocess.Popen(
        [sys.executable, str(script)], stdout=subprocess.PIPE, text=True, cwd=os.getcwd()
    )
    try:
        assert parent.stdout is not None
        child = int(parent.stdout.readline())
        parent.kill()
        parent.wait()
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and _alive(child):
            time.sleep(0.05)
        assert not _alive(child)
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
        if parent.stdout is not None:
            parent.stdout.close()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie has gone, only not yet reaped
        return f.read().split()[2] != "Z"


@pytest.mark.parametrize("name", EXECUTORS)
def test_make_executor_builds_every_executor(name: str) -> None:
    ex = make_executor(name, navigator(Slow()), spec())
    assert ex.name == name
    ex.close()


def test_make_executor_names_what_is_missing() -> None:
    with pytest.raises(ConfigurationError, match="executor: expected one of"):
        make_executor("fork", navigator(Slow()))
    with pytest.raises(ConfigurationError, match="needs a NavigatorSpec"):
        make_executor("process", navigator(Slow()))
    with pytest.raises(ConfigurationError, match="needs a navigator or a spec"):
        make_executor("thread")


def test_threads_do_not_leak() -> None:
    before = threading.active_count()
    ex = ThreadPlanning(navigator(Slow()))
    ex.start()
    ex.close()
    assert threading.active_count() == before


@pytest.mark.skipif(not hasattr(os, "SCHED_BATCH"), reason="SCHED_BATCH is Linux's")
def test_a_planning_process_is_niced_and_does_not_preempt_the_loop() -> None:
    ex = ProcessPlanning(spec())
    ex.start()
    try:
        assert ex.pid is not None
        assert os.sched_getscheduler(ex.pid) == os.SCHED_BATCH
        assert os.getpriority(os.PRIO_PROCESS, ex.pid) >= min(PLANNER_NICENESS, 19)
        ex.submit(request(0.0, x=0.3))
        assert wait_plan(ex).error is None  # the pipe's poll object sees the plan
    finally:
        ex.close()
