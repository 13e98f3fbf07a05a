"""The loop's per-cycle checks: the all-good shortcut never hides what the checks find."""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Iterator
from typing import Any

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc4wis.can.config import CanSettings
from mpc4wis.can.driver import DriveBus, FeedbackSnapshot
from mpc4wis.can.loop import CanLoop, FaultKind, velocity_stack
from mpc4wis.can.protocol import AxisState
from mpc4wis.can.sources import ScriptedSource, Segment
from mpc4wis.flip_manager import FlipManager
from mpc4wis.model import Robot

#: Against the wall clock (loops, threads, processes): run apart from parallel tests.
pytestmark = pytest.mark.realtime

PAPER = Robot.paper()
# wheel 3 steers without limits (a range of 2π): its angle is never out of range
MIXED = dataclasses.replace(
    PAPER,
    steer_min_rad=np.array([*PAPER.steer_min_rad[:3], -math.pi]),
    steer_max_rad=np.array([*PAPER.steer_max_rad[:3], math.pi]),
)
_channels = itertools.count()


def _loop(robot: Robot) -> Iterator[CanLoop]:
    can_settings = CanSettings.default(robot)
    bus = can.Bus(interface="virtual", channel=f"test-checks-{next(_channels)}")
    drives = DriveBus(bus, can_settings, own_bus=True)  # never started: nothing is received
    source = ScriptedSource([Segment(1.0, 0.0, 0.0, 0.0)])
    stack = velocity_stack(robot, source, can_settings, FlipManager(robot))
    try:
        yield CanLoop(robot, drives, stack)
    finally:
        drives.close()


@pytest.fixture(scope="module", params=[PAPER, MIXED], ids=["paper", "unlimited wheel"])
def loop(request: pytest.FixtureRequest) -> Iterator[CanLoop]:
    yield from _loop(request.param)


def _near(bound: float, odd: bool = True) -> st.SearchStrategy[float]:
    """Values at, just inside and just outside ``bound`` (either sign), and NaN / inf."""
    edges = [bound, math.nextafter(bound, math.inf), math.nextafter(bound, -math.inf)]
    special = [math.nan, math.inf] if odd else []
    return st.sampled_from([*edges, *(-x for x in edges), 0.0, *special]) | st.floats(
        -2.0 * abs(bound) - 1.0, 2.0 * abs(bound) + 1.0
    )


GROUPS = ("steer", "speed", "fb", "hb", "err", "state", "misses", "late", "d_steer", "d_speed")


@st.composite
def cycles(draw: Any, loop: CanLoop) -> tuple[FeedbackSnapshot, float, Any]:
    """A snapshot and a previous feedback with quantities near the checks' bounds.

    Either one group of quantities (the steering angles, the feedback ages, ...) is near
    its bound and the others are usual, or every group is: the first finds the edges of
    each check one at a time, the second their combinations. Angles and speeds are
    finite, as decoded float32 estimates are; ages may be anything.
    """
    robot, c, n = loop.robot, loop.can, loop.robot.n_wheels
    m = 2 * n
    target = draw(st.sampled_from([None, *GROUPS, "every"]))

    def vector(group: str, size: int, values: st.SearchStrategy[float], usual: float) -> Any:
        if target not in (group, "every"):
            return np.full(size, usual)
        return np.array([draw(st.just(usual) | values) for _ in range(size)])

    def counts(group: str, size: int, choices: list[int], usual: int) -> Any:
        if target not in (group, "every"):
            return np.full(size, usual, dtype=np.int64)
        return np.array([draw(st.sampled_from(choices)) for _ in range(size)], dtype=np.int64)

    w = robot.max_wheel_speed_rad_s
    steer = np.full(n, 0.1)
    if target in ("steer", "every"):
        steer = np.array(
            [
                draw(
                    st.just(0.1)
                    | _near(float(robot.steer_max_rad[i]) + 0.35, odd=False)
                    | _near(math.pi, odd=False)
                )
                for i in range(n)
            ]
        )
    speed = vector("speed", n, _near(2.0 * w + 1.0, odd=False), 1.0)
    fb = vector("fb", m, _near(c.feedback_timeout_s), 0.005)
    hb = vector("hb", m, _near(c.heartbeat_timeout_s), 0.05)
    err = counts("err", m, [0, 0, 0, 0x20], 0)
    state = counts("state", m, [8, 8, 8, int(AxisState.IDLE)], 8)
    probes = draw(st.booleans())
    snap = FeedbackSnapshot(
        t_s=10.0,
        steer_rad=steer,
        speed_rad_s=speed,
        feedback_age_s=fb,
        heartbeat_age_s=hb,
        axis_error=err,
        axis_state=state,
        latency_s=np.full(m, 0.002) if probes else None,
        probe_misses=counts("misses", m, [0, 0, 2, 3, 4], 0) if probes else None,
        late_probes=counts("late", m, [0, 0, 1, 2, 3], 0) if probes else None,
    )
    previous = None
    if draw(st.booleans()):
        dt = draw(st.sampled_from([0.0, loop.period_s, 0.013, 0.05]))
        jump = 3.0 * robot.max_steer_rate_rad_s * max(dt, loop.period_s) + 0.35
        d_steer = vector("d_steer", n, _near(jump, odd=False), 0.0)
        d_speed = vector("d_speed", n, _near(w, odd=False), 0.0)
        previous = (10.0 - dt, steer - d_steer, speed - d_speed)
    return snap, 10.0, previous


def _run_check(loop: CanLoop, snap: FeedbackSnapshot, now: float, previous: Any) -> Any:
    events: list[tuple[Any, ...]] = []

    def event(
        kind: FaultKind, t: float, nodes: Any = (), detail: str = "", age: Any = None
    ) -> None:
        events.append((kind, t, tuple(int(x) for x in nodes), detail, age))

    result = loop._check(snap, now, event, set(), previous)
    return result, events


@settings(max_examples=400, deadline=None)
@given(data=st.data())
def test_the_shortcut_changes_no_outcome(loop: CanLoop, data: st.DataObject) -> None:
    snap, now, previous = data.draw(cycles(loop))
    fast = _run_check(loop, snap, now, previous)
    full = loop._nominal
    try:
        loop._nominal = lambda *args: False  # type: ignore[method-assign]
        slow = _run_check(loop, snap, now, previous)
    finally:
        loop._nominal = full  # type: ignore[method-assign]
    assert repr(fast) == repr(slow)  # repr: an age may be NaN
    if loop._nominal(snap, previous):
        assert fast == ((False, False), [])


def test_the_usual_cycle_takes_the_shortcut(loop: CanLoop) -> None:
    n, m = loop.robot.n_wheels, 2 * loop.robot.n_wheels
    snap = FeedbackSnapshot(
        t_s=10.0,
        steer_rad=np.full(n, 0.2),
        speed_rad_s=np.full(n, 3.0),
        feedback_age_s=np.full(m, 0.004),
        heartbeat_age_s=np.full(m, 0.05),
        axis_error=np.zeros(m, dtype=np.int64),
        axis_state=np.full(m, 8, dtype=np.int64),
        latency_s=np.full(m, 0.001),
        probe_misses=np.zeros(m, dtype=np.int64),
        late_probes=np.ones(m, dtype=np.int64),
    )
    previous = (9.99, np.full(n, 0.21), np.full(n, 2.9))
    assert loop._nominal(snap, previous)
    assert loop._nominal(snap, None)
    assert _run_check(loop, snap, 10.0, previous) == ((False, False), [])
    late = dataclasses.replace(snap, late_probes=np.full(m, 2, dtype=np.int64))
    assert not loop._nominal(late, previous)
    (fast, slow), events = _run_check(loop, late, 10.0, previous)
    assert (fast, slow) == (False, True)
    assert [e[0] for e in events] == [FaultKind.LATE_FEEDBACK]
