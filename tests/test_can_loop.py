"""The real-time loop end to end over a virtual bus: a scripted flip, every fault, the CLI."""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import signal
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from mpc4wis.can import loop as can_loop
from mpc4wis.can.bus import open_bus
from mpc4wis.can.config import CanSettings
from mpc4wis.can.driver import DriveBus
from mpc4wis.can.loop import (
    REACTIONS,
    CanLoop,
    CycleInfo,
    CycleStats,
    FaultKind,
    LoopPhase,
    LoopReport,
    LoopSettings,
    SafetyEvent,
    run_virtual,
    set_realtime_priority,
    velocity_stack,
)
from mpc4wis.can.protocol import HOST_TO_DRIVE, AxisState, Cmd, Codec
from mpc4wis.can.sim_drives import SimulatedDrives
from mpc4wis.can.sources import ScriptedSource, Segment
from mpc4wis.cli import main as cli_main
from mpc4wis.cli import robot as robot_cli
from mpc4wis.constraints import in_smooth_set
from mpc4wis.errors import BusFaultError, ConfigurationError
from mpc4wis.flip_manager import FlipManager
from mpc4wis.model import Robot, WheelCommand
from mpc4wis.planning.costmap import Costmap, OccupancyGrid
from mpc4wis.planning.interfaces import Goal
from mpc4wis.planning.registry import make_flip_manager, make_planner
from mpc4wis.sim.plant import Plant, PlantSettings
from mpc4wis.stack import NavigationStack

#: Against the wall clock (loops, threads, processes): run apart from parallel tests.
pytestmark = pytest.mark.realtime

ROBOT = Robot.paper()
#: The paper layout with a feedback timeout of 8 encoder periods instead of 3: the tests run
#: on a shared 2-core machine where another process can stall ours for a few tens of ms,
#: and a spurious stale-feedback stop would hide the fault under test. Every bound below is
#: computed from these settings, so the reactions are checked exactly as for the default.
#: The latency bound of the rigs: the simulated drives answer from this process's threads,
#: and on a loaded 2-core host their round trips reached 45 ms (real drives: ~1 ms).
SETTINGS = CanSettings.default(ROBOT, feedback_timeout_s=0.08, max_feedback_latency_s=0.07)
PERIOD_S = SETTINGS.period_s
CODEC = Codec()
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
_channels = itertools.count()
#: Slack for thread scheduling and virtual-bus delivery in wall-clock bounds [s].
DELIVERY_SLACK_S = 0.01


# -- a rig: simulated drives, the host's DriveBus and a sniffer on one virtual channel --------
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


class FlakyBus(can.BusABC):  # type: ignore[misc]
    """Wraps a bus; its sends fail once ``failing`` is set (a dead adapter or bus-off)."""

    def __init__(self, inner: can.BusABC) -> None:
        super().__init__(channel="flaky")
        self.inner = inner
        self.failing = False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.failing:
            raise can.CanOperationError("bus-off")
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inner.recv(timeout), False

    def shutdown(self) -> None:
        super().shutdown()
        self.inner.shutdown()


class Rig:
    def __init__(self, settings: CanSettings = SETTINGS, flaky: bool = False) -> None:
        channel = f"test-loop-{os.getpid()}-{next(_channels)}"
        self.settings = settings
        host = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.host_bus: can.BusABC = FlakyBus(host) if flaky else host
        self.sim = SimulatedDrives(
            can.Bus(interface="virtual", channel=channel, receive_own_messages=False),
            ROBOT,
            settings,
            plant_settings=PlantSettings.noiseless(),
            own_bus=True,
            watchdog_s=settings.drive_watchdog_s,
        )
        self.sniffer = Sniffer(
            can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        )
        self.drives = DriveBus(self.host_bus, settings, own_bus=True)
        self.sim.start()
        self.drives.start()
        self.controller = FlipManager(ROBOT)
        self.loop: CanLoop | None = None

    def run(
        self,
        source: Any,
        hook: Callable[[CycleInfo], None] | None = None,
        duration_s: float | None = None,
        signals: bool = False,
        controller: Any = None,
        allow_no_watchdog: bool = False,
    ) -> LoopReport:
        self.loop = CanLoop(
            ROBOT,
            self.drives,
            velocity_stack(ROBOT, source, self.settings, controller or self.controller),
            LoopSettings(
                install_signal_handlers=signals,
                record_trace=True,
                allow_no_watchdog=allow_no_watchdog,
            ),
            cycle_hook=hook,
            endpoints=self.sim.endpoints,
        )
        report = self.loop.run(duration_s)
        time.sleep(0.1)  # anything sent late would reach the sniffer by now
        return report

    def close(self) -> None:
        self.drives.close()
        self.sim.close()
        self.sniffer.notifier.stop()
        self.sniffer.bus.shutdown()


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig()
    yield r
    r.close()


def inject_at(
    cycles_after_start: int, action: Callable[[], float | None]
) -> tuple[Callable[[CycleInfo], None], dict[str, float]]:
    """A cycle hook that runs ``action`` once, that many cycles into RUNNING."""
    state: dict[str, float] = {}
    first: list[int] = []

    def hook(info: CycleInfo) -> None:
        if info.phase is LoopPhase.RUNNING and not first:
            first.append(info.cycle)
        if first and "t" not in state and info.cycle >= first[0] + cycles_after_start:
            t = action()
            state["t"] = time.perf_counter() if t is None else t
            state["cycle"] = info.cycle

    return hook, state


FORWARD = [Segment(2.5, 0.3, 0.0, 0.0)]


def event_of(report: LoopReport, kind: FaultKind) -> SafetyEvent:
    found = [e for e in report.events if e.kind is kind]
    assert found, f"no {kind} in {report.events}"
    return found[0]


def assert_nothing_after_disarm(rig: Rig, report: LoopReport) -> None:
    """The last host frames are the IDLE requests, and nothing follows them.

    Nothing but the escalation: an ``Estop`` to the axes that did not confirm IDLE.
    """
    frames = [f for _, f in rig.sniffer.host_frames()]
    assert report.final_phase is LoopPhase.DISARMED
    estops = [e for e in report.events if e.kind is FaultKind.ESTOP]
    if estops:
        nodes = estops[0].nodes
        assert [f.cmd for f in frames[-len(nodes) :]] == [Cmd.ESTOP] * len(nodes)
        assert {f.node_id for f in frames[-len(nodes) :]} == set(nodes)
        frames = frames[: -len(nodes)]
    n_axes = len(rig.settings.node_ids)
    tail = frames[-n_axes:]
    assert [f.cmd for f in tail] == [Cmd.SET_AXIS_STATE] * n_axes
    assert {f.signals["Axis_Requested_State"] for f in tail} == {AxisState.IDLE}
    assert {f.node_id for f in tail} == set(rig.settings.node_ids)
    idle_requests = [
        i
        for i, f in enumerate(frames)
        if f.cmd is Cmd.SET_AXIS_STATE and f.signals["Axis_Requested_State"] == AxisState.IDLE
    ]
    assert min(idle_requests) == len(frames) - n_axes
    # The bus refuses anything later.
    before = len(rig.sniffer.host_frames())
    assert rig.drives.send_command(WheelCommand(np.zeros(4), np.ones(4))) == 0
    time.sleep(0.05)
    assert len(rig.sniffer.host_frames()) == before


def drive_setpoints(rig: Rig, since_cycle_t: float) -> list[float]:
    """Largest |Input_Vel| of every burst of drive set-points sent after a time.

    A burst starts at the first drive axis: the sniffer may stamp a burst's frames on
    either side of the time (a loaded host), and the rest of that one is not a burst.
    """
    first = rig.settings.drive_axes[0].node_id  # the order the set-points go out in
    out = []
    burst: list[float] = []
    for t, f in rig.sniffer.host_frames():
        if t < since_cycle_t or f.cmd is not Cmd.SET_INPUT_VEL:
            continue
        if not burst and f.node_id != first:
            continue
        burst.append(abs(f.signals["Input_Vel"]))
        if len(burst) == 4:
            out.append(max(burst))
            burst = []
    return out


def assert_controlled_stop(rig: Rig, report: LoopReport, event: SafetyEvent) -> None:
    assert event.reaction == "controlled_stop"
    assert report.stop_cycle == event.cycle
    assert report.disarm_cycle is not None and report.stop_speed_rad_s is not None
    assert report.stop_speed_rad_s > 1.0  # the robot was moving when the fault hit
    bound = SETTINGS.stop_cycles_bound(ROBOT, report.stop_speed_rad_s)
    assert 1 <= report.disarm_cycle - event.cycle <= bound
    # Drive set-points ramp down monotonically to zero before the disarm.
    ramp = drive_setpoints(rig, report.started_at_s + event.t_s - 1e-4)
    assert len(ramp) >= 3
    assert all(b <= a + 1e-6 for a, b in itertools.pairwise(ramp))
    assert ramp[-1] == pytest.approx(0.0, abs=1e-6)
    assert_nothing_after_disarm(rig, report)


def assert_stop_all(rig: Rig, report: LoopReport, event: SafetyEvent) -> None:
    assert event.reaction == "stop_all"
    assert report.stop_cycle == event.cycle
    # Zero set-points in the detection cycle, disarm in the next: at most 2 periods.
    assert report.disarm_cycle == event.cycle + 1


# -- sources -------------------------------------------------------------------------------
def test_example_commands_include_a_flip() -> None:
    script = ScriptedSource.from_toml(EXAMPLES / "commands.toml")
    v = np.stack([s.velocity for s in script.segments])
    ones = np.ones(4, dtype=np.int8)
    moving = [s for s in v if np.any(s)]
    # Some commanded velocity is outside the smooth set of the all-forward branches that
    # the first segments use: following the script needs a flip.
    assert in_smooth_set(ROBOT, moving[0], ones)
    assert not np.all([in_smooth_set(ROBOT, s, ones) for s in moving])
    assert script.duration_s == pytest.approx(6.5)


def test_scripted_source() -> None:
    script = ScriptedSource([Segment(1.0, 0.2), Segment(0.5, 0.0, 0.1, 0.3)])
    np.testing.assert_allclose(script.velocity_at(0.5), [0.2, 0, 0])
    np.testing.assert_allclose(script.velocity_at(1.2), [0, 0.1, 0.3])
    assert script.velocity_at(1.5) is None
    assert script(1.6, np.zeros(3), np.zeros(3)) is None
    looping = ScriptedSource(script.segments, repeat=True)
    np.testing.assert_allclose(looping.velocity_at(1.5 + 0.25), [0.2, 0, 0])
    np.testing.assert_allclose(ScriptedSource([Segment(2.0, 0.5)]).ideal_pose(), [1.0, 0, 0])
    # A quarter circle: radius v / w.
    quarter = ScriptedSource([Segment(math.pi, 0.2, 0.0, 0.5)]).ideal_pose()
    np.testing.assert_allclose(quarter, [0.4, 0.4, math.pi / 2], atol=1e-6)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "at least one"),
        ("[[segments]]\nvx = 1.0\n", "duration_s"),
        ("[[segments]]\nduration_s = -1.0\n", "duration_s"),
        ("[[segments]]\nduration_s = 1.0\nvz = 2.0\n", r"line 3: segments\[0\]\.vz: unknown key"),
        ("[other]\nx = 1\n", "segments"),
        ("[[segments]\n", "not valid TOML"),
    ],
)
def test_bad_command_files(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "c.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigurationError, match=match):
        ScriptedSource.from_toml(path)


def test_cycle_stats_and_priority_message() -> None:
    stats = CycleStats.from_samples(
        [0.01] * 99 + [0.02],
        [0.001] * 100,
        [0.0] * 100,
        misses=1,
        skipped=0,
        nominal_period_s=0.01,
    )
    assert stats.cycles == 100 and stats.period_p50_s == pytest.approx(0.01)
    assert stats.period_max_s == pytest.approx(0.02)
    assert "deadline misses 1" in stats.format_text()
    message = set_realtime_priority(10)
    assert "SCHED_FIFO" in message
    if "granted" in message:  # pragma: no cover - only with CAP_SYS_NICE
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    with pytest.raises(ConfigurationError, match="realtime_priority"):
        LoopSettings(realtime_priority=0)
    assert REACTIONS[FaultKind.AXIS_ERROR] == "stop_all"


# -- end to end ------------------------------------------------------------------------------
def offline_reference(script: ScriptedSource, extra_s: float = 0.5) -> np.ndarray:
    """The same script, controller and plant without the bus (commands applied at once)."""
    plant = Plant(ROBOT, PlantSettings.noiseless())
    controller = FlipManager(ROBOT)
    controller.reset(np.array(plant.state.steer_rad))
    t = 0.0
    while (v := script.velocity_at(t)) is not None:
        s = plant.state
        plant.step(controller.step(t, v, s.steer_rad, s.speed_rad_s, PERIOD_S), PERIOD_S)
        t += PERIOD_S
    for _ in range(round(extra_s / PERIOD_S)):
        plant.step(WheelCommand(np.array(plant.state.steer_rad), np.zeros(4)), PERIOD_S)
    return np.array(plant.state.pose)


def test_scripted_flip_reaches_the_expected_pose(rig: Rig) -> None:
    script = ScriptedSource.from_toml(EXAMPLES / "commands.toml")
    report = rig.run(script)
    time.sleep(0.2)
    true_pose = rig.sim.pose
    expected = offline_reference(script)
    assert report.faults == ()
    assert [e.kind for e in report.events] == [FaultKind.MISSION_FINISHED, FaultKind.DISARMED]
    # The flip happened: one stop-and-reposition, all four wheels to the reversed branch.
    assert rig.controller.discontinuities == 1
    assert rig.controller.wheel_flips == 4
    # Expected pose: the same run without the bus. The bus adds at most one encoder period
    # of feedback age and one control period of command latency (<= 20 ms); each of the
    # ~6 velocity changes and the end of the flip's repositioning can shift by that much,
    # i.e. <= 0.3 m/s * 20 ms = 6 mm each, and the turn by 0.5 rad/s * 20 ms = 0.01 rad.
    np.testing.assert_allclose(true_pose[:2], expected[:2], atol=0.05)
    assert abs(math.remainder(true_pose[2] - expected[2], 2 * math.pi)) < 0.05
    # The robot really went somewhere (not a trivial match of two resting robots).
    assert np.linalg.norm(expected[:2]) > 0.4
    # Odometry from the encoder estimates tracks the plant's true pose.
    np.testing.assert_allclose(report.pose[:2], true_pose[:2], atol=0.03)
    c = report.counters
    assert (c.unknown, c.malformed, c.tx_failures, c.blocked_after_disarm) == (0, 0, 0, 0)
    assert report.stats.cycles > 600
    assert set(rig.sim.axis_states().values()) == {AxisState.IDLE}
    assert_nothing_after_disarm(rig, report)


# -- faults ----------------------------------------------------------------------------------
def detection_latency(report: LoopReport, event: SafetyEvent, t_inject: float) -> float:
    return report.started_at_s + event.t_s - t_inject


def test_dropped_frames_stale_feedback_controlled_stop(rig: Rig) -> None:
    hook, at = inject_at(40, lambda: rig.sim.set_drop_probability(1.0, nodes=[5]))
    report = rig.run(ScriptedSource(FORWARD), hook)
    event = event_of(report, FaultKind.STALE_FEEDBACK)
    assert event.nodes == (5,)
    assert event.age_s is not None
    # Detected at the first cycle after the age passed the timeout.
    assert SETTINGS.feedback_timeout_s < event.age_s
    assert event.age_s <= SETTINGS.feedback_timeout_s + report.stats.period_max_s
    assert detection_latency(report, event, at["t"]) <= (
        SETTINGS.feedback_timeout_s + report.stats.period_max_s + DELIVERY_SLACK_S
    )
    assert_controlled_stop(rig, report, event)


def test_delayed_frames_stale_feedback_controlled_stop(rig: Rig) -> None:
    hook, at = inject_at(40, lambda: rig.sim.set_delay(0.2, nodes=[2]))
    report = rig.run(ScriptedSource(FORWARD), hook)
    event = event_of(report, FaultKind.STALE_FEEDBACK)
    assert event.nodes == (2,)
    assert detection_latency(report, event, at["t"]) <= (
        SETTINGS.feedback_timeout_s + report.stats.period_max_s + DELIVERY_SLACK_S
    )
    assert_controlled_stop(rig, report, event)


def test_silent_node_stale_feedback_controlled_stop(rig: Rig) -> None:
    hook, at = inject_at(40, lambda: rig.sim.set_silent(3))
    report = rig.run(ScriptedSource(FORWARD), hook)
    event = event_of(report, FaultKind.STALE_FEEDBACK)
    assert event.nodes == (3,)
    assert detection_latency(report, event, at["t"]) <= (
        SETTINGS.feedback_timeout_s + report.stats.period_max_s + DELIVERY_SLACK_S
    )
    assert_controlled_stop(rig, report, event)


def test_missing_heartbeat_controlled_stop(rig: Rig) -> None:
    hook, at = inject_at(
        20, lambda: rig.sim.set_drop_probability(1.0, nodes=[1], cmds=[Cmd.HEARTBEAT])
    )
    report = rig.run(ScriptedSource(FORWARD), hook)
    event = event_of(report, FaultKind.MISSING_HEARTBEAT)
    assert event.nodes == (1,)
    assert FaultKind.STALE_FEEDBACK not in {e.kind for e in report.events}
    assert event.age_s is not None
    assert SETTINGS.heartbeat_timeout_s < event.age_s
    assert event.age_s <= SETTINGS.heartbeat_timeout_s + report.stats.period_max_s
    assert detection_latency(report, event, at["t"]) <= (
        SETTINGS.heartbeat_timeout_s + report.stats.period_max_s + DELIVERY_SLACK_S
    )
    assert_controlled_stop(rig, report, event)


def test_axis_error_stops_all(rig: Rig) -> None:
    hook, at = inject_at(40, lambda: rig.sim.inject_axis_error(6))
    report = rig.run(ScriptedSource(FORWARD), hook)
    event = event_of(report, FaultKind.AXIS_ERROR)
    assert 6 in event.nodes
    assert "0x20" in event.detail
    # Seen in the first cycle after the (immediate) heartbeat: <= one period + delivery.
    assert detection_latency(report, event, at["t"]) <= (
        report.stats.period_max_s + DELIVERY_SLACK_S
    )
    assert_stop_all(rig, report, event)
    # The set-points of the detection cycle are all zero (the sniffer may stamp the
    # previous cycle's burst a little late on a loaded host: at most one before them).
    zeros = drive_setpoints(rig, report.started_at_s + event.t_s - 1e-4)
    assert zeros[-1] == 0.0 and len(zeros) <= 2
    assert_nothing_after_disarm(rig, report)


def test_bus_error_frames_stop_all(rig: Rig) -> None:
    hook, at = inject_at(40, lambda: rig.sim.emit_error_frames(SETTINGS.max_error_frames + 1))
    report = rig.run(ScriptedSource(FORWARD), hook)
    event = event_of(report, FaultKind.BUS_ERROR)
    assert detection_latency(report, event, at["t"]) <= (
        report.stats.period_max_s + DELIVERY_SLACK_S
    )
    assert report.counters.error_frames == SETTINGS.max_error_frames + 1
    assert_stop_all(rig, report, event)
    assert_nothing_after_disarm(rig, report)


def test_send_failures_stop_all() -> None:
    rig = Rig(flaky=True)
    try:
        bus = rig.host_bus
        assert isinstance(bus, FlakyBus)

        def fail() -> None:
            bus.failing = True

        hook, at = inject_at(40, fail)
        report = rig.run(ScriptedSource(FORWARD), hook)
        event = event_of(report, FaultKind.SEND_FAILURE)
        # The hook runs after cycle k's sends; all 8 sends of cycle k + 1 fail and cycle
        # k + 2 sees max_send_failures consecutive failures and stops all.
        assert event.cycle == at["cycle"] + 2
        assert_stop_all(rig, report, event)
        assert report.counters.tx_failures >= 8
        # The drives were left without set-points: their watchdogs disarm them.
        assert rig.sim.axis_errors()[4] != 0 or rig.sim.axis_states()[4] is AxisState.IDLE
    finally:
        rig.close()


def test_sigint_stops_and_disarms(rig: Rig) -> None:
    hook, at = inject_at(40, lambda: os.kill(os.getpid(), signal.SIGINT))
    handler = signal.getsignal(signal.SIGINT)
    report = rig.run(ScriptedSource(FORWARD), hook, signals=True)
    assert signal.getsignal(signal.SIGINT) is handler  # restored
    event = event_of(report, FaultKind.SIGNAL)
    assert "SIGINT" in event.detail
    # The stop starts in the cycle after the signal.
    assert event.cycle == at["cycle"] + 1
    assert_controlled_stop(rig, report, event)


def test_second_stop_request_disarms_at_once(rig: Rig) -> None:
    requests: list[int] = []

    def hook(info: CycleInfo) -> None:
        assert rig.loop is not None
        first = info.phase is LoopPhase.RUNNING and info.cycle >= 40 and not requests
        second = (
            info.phase is LoopPhase.STOPPING
            and len(requests) == 1
            and info.cycle >= requests[0] + 3
        )
        if first or second:
            rig.loop.request_stop("SIGTERM")
            requests.append(info.cycle)

    report = rig.run(ScriptedSource(FORWARD), hook)
    signals = [e for e in report.events if e.kind is FaultKind.SIGNAL]
    assert len(signals) == 2
    assert report.disarm_cycle == requests[1] + 1 == signals[1].cycle
    assert_nothing_after_disarm(rig, report)


def test_malformed_and_unknown_frames_are_counted_and_ignored(rig: Rig) -> None:
    garbage = [
        can.Message(arbitration_id=0x29, data=bytes(3), is_extended_id=False),
        can.Message(arbitration_id=0x1F, data=bytes(8), is_extended_id=False),
        can.Message(arbitration_id=0x12345, data=bytes(8), is_extended_id=True),
        CODEC.encoder_estimates(33, 0.0, 0.0),
    ]

    def hook(info: CycleInfo) -> None:
        if info.phase is LoopPhase.RUNNING and info.cycle % 5 == 0:
            for msg in garbage:
                rig.sniffer.bus.send(msg)

    report = rig.run(ScriptedSource([Segment(1.0, 0.2)]), hook)
    assert report.faults == ()
    assert event_of(report, FaultKind.MISSION_FINISHED)
    c = report.counters
    assert c.malformed >= 10 and c.unknown >= 30
    assert rig.sim.counters.malformed >= 10  # the drives ignore them too
    assert_nothing_after_disarm(rig, report)


def arm_requests(rig: Rig) -> list[Any]:
    return [
        f
        for _, f in rig.sniffer.host_frames()
        if f.cmd is Cmd.SET_AXIS_STATE
        and f.signals["Axis_Requested_State"] == AxisState.CLOSED_LOOP_CONTROL
    ]


def test_silent_drives_cannot_confirm_their_watchdogs_and_are_never_armed(rig: Rig) -> None:
    for node in SETTINGS.node_ids:
        rig.sim.set_silent(node)
    with pytest.raises(BusFaultError, match="no answer to the watchdog read"):
        rig.run(ScriptedSource(FORWARD))
    time.sleep(0.05)
    assert arm_requests(rig) == []


@pytest.mark.parametrize(
    ("watchdog_s", "problem"),
    [(None, "watchdog off"), (0.5, "longer than")],
)
def test_drives_without_a_short_watchdog_are_never_armed(
    watchdog_s: float | None, problem: str
) -> None:
    rig = Rig()
    try:
        for axis in rig.sim._axes:  # as the drives came configured
            axis.watchdog_on = watchdog_s is not None
            axis.watchdog_s = watchdog_s or 0.0
        with pytest.raises(BusFaultError, match=problem):
            rig.run(ScriptedSource(FORWARD))
        time.sleep(0.05)
        assert arm_requests(rig) == []
        # --allow-no-watchdog arms all the same, and the report says so
        report = rig.run(ScriptedSource([Segment(0.3, 0.1, 0.0, 0.0)]), allow_no_watchdog=True)
        assert problem in event_of(report, FaultKind.WATCHDOG_UNVERIFIED).detail
        assert report.faults == ()
    finally:
        rig.close()


def test_arm_timeout_when_drives_never_answer(rig: Rig) -> None:
    for node in SETTINGS.node_ids:
        rig.sim.set_silent(node)
    report = rig.run(ScriptedSource(FORWARD), allow_no_watchdog=True)
    assert event_of(report, FaultKind.WATCHDOG_UNVERIFIED).reaction == "none"
    event = event_of(report, FaultKind.ARM_TIMEOUT)
    assert set(event.nodes) == set(SETTINGS.node_ids)
    assert event.t_s <= SETTINGS.arm_timeout_s + report.stats.period_max_s
    assert report.disarm_cycle == event.cycle
    assert report.stop_cycle is None
    assert_nothing_after_disarm(rig, report)


class BrokenController(FlipManager):
    def step(
        self,
        t_s: float,
        v_cmd: Any,
        steer_rad: Any,
        speed_rad_s: Any,
        dt_s: float = 0.01,
        requested_branches: Any = None,
    ) -> WheelCommand:
        cmd = super().step(t_s, v_cmd, steer_rad, speed_rad_s, dt_s)
        if t_s > 0.4:
            return WheelCommand(cmd.steer_rad, np.full(4, np.nan))
        return cmd


def test_controller_fault_stops_all(rig: Rig) -> None:
    report = rig.run(ScriptedSource(FORWARD), controller=BrokenController(ROBOT))
    event = event_of(report, FaultKind.CONTROLLER_FAULT)
    assert_stop_all(rig, report, event)
    assert report.counters.blocked_after_disarm == 0
    assert_nothing_after_disarm(rig, report)


def test_duration_limit(rig: Rig) -> None:
    report = rig.run(ScriptedSource(FORWARD), duration_s=0.5)
    event = event_of(report, FaultKind.DURATION_ELAPSED)
    assert report.faults == ()
    assert_controlled_stop(rig, report, event)


def test_the_loop_steps_the_simulator_s_stack_to_a_goal() -> None:
    # the same NavigationStack as in the simulator, here with the follower and one goal
    costmap = Costmap(OccupancyGrid.empty((-2.0, -2.0, 3.0, 2.0), 0.05, border_m=0.1))
    stack = NavigationStack(
        ROBOT,
        make_flip_manager("follow", ROBOT),
        make_planner("follow", ROBOT),
        goals=(Goal(0.8, 0.2, stop=True),),
        costmap=costmap,
    )
    result = run_virtual(
        ROBOT,
        stack,
        can_settings=SETTINGS,
        duration_s=10.0,
        loop_settings=LoopSettings(install_signal_handlers=False),
        plant_settings=PlantSettings.noiseless(),
    )
    assert result.report.events[0].kind is FaultKind.MISSION_FINISHED
    assert len(stack.stats.goal_times_s) == 1 and stack.stats.planner_times_s
    assert np.hypot(*(result.true_pose[:2] - [0.8, 0.2])) < 0.25
    assert result.report.faults == ()


# -- command line ------------------------------------------------------------------------------
@pytest.fixture
def robot_file(tmp_path: Path) -> Path:
    path = tmp_path / "robot.toml"
    text = ROBOT.to_toml() + "\n[can]\nfeedback_timeout_s = 0.08\nmax_feedback_latency_s = 0.07\n"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture
def short_commands(tmp_path: Path) -> Path:
    path = tmp_path / "short.toml"
    path.write_text(
        "[[segments]]\nduration_s = 0.6\nvx = 0.2\n\n[[segments]]\nduration_s = 0.3\n",
        encoding="utf-8",
    )
    return path


def test_cli_robot_virtual(
    short_commands: Path, robot_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "frames.blf"
    rc = cli_main(
        [
            "robot",
            "--interface",
            "virtual",
            "--simulate",
            "--commands",
            str(short_commands),
            "--log",
            str(log),
            "--json",
            "--robot",
            str(robot_file),
        ]
    )
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert out["final_phase"] == "disarmed"
    assert out["stats"]["cycles"] > 80
    assert {"work_p50_s", "work_p99_s", "deadline_misses"} <= set(out["stats"])
    assert [e["kind"] for e in out["events"]] == ["mission_finished", "disarmed"]
    assert 0.05 < out["true_pose"][0] < 0.2
    assert len(list(can.BLFReader(str(log)))) > 1000


def test_cli_text_output_and_errors(
    short_commands: Path, robot_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = cli_main(
        [
            "robot",
            "--simulate",
            "--commands",
            str(short_commands),
            "--duration-s",
            "0.3",
            "--robot",
            str(robot_file),
        ]
    )
    text = capsys.readouterr().out
    assert rc == 0
    assert "p99" in text and "deadline misses" in text and "duration_elapsed" in text
    rc = cli_main(
        [
            "robot",
            "--interface",
            "socketcan",
            "--channel",
            "nocan7",
            "--commands",
            str(short_commands),
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "no such network interface" in err and "ip link" in err
    rc = cli_main(["robot", "--interface", "virtual", "--commands", str(short_commands)])
    assert rc == 2 and "--simulate" in capsys.readouterr().err


def test_register_adds_both_subcommands() -> None:
    parser = argparse.ArgumentParser()
    robot_cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(
        [
            "robot",
            "--commands",
            "c.toml",
            "--interface",
            "socketcan",
            "--channel",
            "can0",
            "--duration-s",
            "5",
        ]
    )
    assert args.func is not None and args.channel == "can0" and args.duration_s == 5.0
    args = parser.parse_args(["drives-sim", "--interface", "udp_multicast"])
    assert args.command == "drives-sim"


def _multicast_available(port: int) -> bool:
    try:
        bus = open_bus("udp_multicast", None, port)
    except Exception:
        return False
    bus.shutdown()
    return True


def test_two_processes_over_udp_multicast(
    short_commands: Path, robot_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as probe:
        probe.bind(("::1", 0))
        port = int(probe.getsockname()[1])
    if not _multicast_available(port):
        pytest.skip("UDP multicast on the loopback host is not permitted here")
    rc = cli_main(
        [
            "robot",
            "--interface",
            "udp_multicast",
            "--port",
            str(port),
            "--simulate",
            "--commands",
            str(short_commands),
            "--json",
            "--robot",
            str(robot_file),
        ]
    )
    captured = capsys.readouterr()
    assert captured.out, (rc, captured.err)
    out = json.loads(captured.out)
    assert rc == 0, out["events"]
    assert [e["kind"] for e in out["events"]] == ["mission_finished", "disarmed"], out
    assert out["disarm_confirmed"] is True  # the loop waited for the heartbeats
    sim = out["sim"]
    assert set(sim["axis_states"].values()) == {"IDLE"}, sim
    # Our own frames come back over multicast and are ignored, not counted as unknown.
    assert out["counters"]["ignored"] > 0 and out["counters"]["unknown"] == 0, out["counters"]
    np.testing.assert_allclose(out["pose"][:2], sim["pose"][:2], atol=0.03)
    assert 0.05 < sim["pose"][0] < 0.2


def test_bench_entry_point(robot_file: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert can_loop.main(["--bench", "0.5", "--robot", str(robot_file)]) == 0
    text = capsys.readouterr().out
    assert "work p50" in text and "deadline misses" in text
