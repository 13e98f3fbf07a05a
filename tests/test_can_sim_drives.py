"""The simulated drives: state machine, watchdog, heartbeat, plant feedback and faults."""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np
import pytest

from mpc4wis.can.config import CanSettings
from mpc4wis.can.protocol import AxisError, AxisState, Cmd, Codec, DecodedFrame
from mpc4wis.can.sim_drives import SimulatedDrives
from mpc4wis.errors import ConfigurationError
from mpc4wis.model import Robot, WheelCommand
from mpc4wis.sim.plant import PlantSettings

#: Against the wall clock (loops, threads, processes): run apart from parallel tests.
pytestmark = pytest.mark.realtime

ROBOT = Robot.paper()
CODEC = Codec()
_channels = itertools.count()


def wait_until(predicate: Callable[[], bool], timeout_s: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.002)
    return predicate()


class Host:
    """The test's side of the bus: a listener that keeps every decoded frame with its time."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.frames: list[tuple[float, DecodedFrame]] = []
        self.raw: list[can.Message] = []
        self.notifier = can.Notifier(bus, [self._on], timeout=0.05)

    def _on(self, msg: can.Message) -> None:
        self.raw.append(msg)
        if not msg.is_error_frame:
            self.frames.append((time.perf_counter(), CODEC.decode(msg)))

    def of(self, node: int, cmd: Cmd, since: float = -math.inf) -> list[DecodedFrame]:
        return [
            f for t, f in list(self.frames) if f.node_id == node and f.cmd is cmd and t >= since
        ]

    def send(self, msg: can.Message) -> None:
        self.bus.send(msg)

    def stop(self) -> None:
        self.notifier.stop()


@pytest.fixture
def rig() -> Iterator[tuple[SimulatedDrives, Host]]:
    channel = f"test-sim-{next(_channels)}"
    host_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    sim_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    sim = SimulatedDrives(
        sim_bus, ROBOT, plant_settings=PlantSettings.noiseless(), own_bus=True, watchdog_s=0.1
    )
    host = Host(host_bus)
    sim.start()
    yield sim, host
    sim.close()
    host.stop()
    host_bus.shutdown()


def arm(host: Host, nodes: Any = range(8)) -> None:
    for node in nodes:
        host.send(CODEC.set_axis_state(node, AxisState.CLOSED_LOOP_CONTROL))


def test_idle_drives_send_heartbeats_and_encoder_estimates(rig: Any) -> None:
    sim, host = rig
    time.sleep(0.35)
    for node in range(8):
        beats = host.of(node, Cmd.HEARTBEAT)
        assert len(beats) >= 2
        assert beats[-1].signals["Axis_State"] == AxisState.IDLE
        assert beats[-1].signals["Axis_Error"] == 0
        assert len(host.of(node, Cmd.GET_ENCODER_ESTIMATES)) >= 15
    assert set(sim.axis_states().values()) == {AxisState.IDLE}


def test_arming_reports_at_once_and_steering_follows_the_plant(rig: Any) -> None:
    sim, host = rig
    t_arm = time.perf_counter()
    arm(host)
    assert wait_until(
        lambda: all(
            any(f.signals["Axis_State"] == 8 for f in host.of(n, Cmd.HEARTBEAT, t_arm))
            for n in range(8)
        ),
        timeout_s=0.5,
    )
    target_rad = 0.6
    target_rev = CanSettings.default(ROBOT).steer_to_motor_rev(np.full(4, target_rad))
    for _ in range(60):  # 0.6 s of set-points at 100 Hz feeds the watchdog
        for node in range(4):
            host.send(CODEC.set_input_pos(node, float(target_rev[node])))
        for node in range(4, 8):
            host.send(CODEC.set_input_vel(node, 1.0))
        time.sleep(0.01)
    steer = sim.physics.state.steer_rad
    np.testing.assert_allclose(steer, target_rad, atol=0.05)
    last = host.of(2, Cmd.GET_ENCODER_ESTIMATES)[-1]
    assert last.signals["Pos_Estimate"] == pytest.approx(float(target_rev[2]), abs=0.01)
    wheel = host.of(5, Cmd.GET_ENCODER_ESTIMATES)[-1]
    assert wheel.signals["Vel_Estimate"] == pytest.approx(1.0, abs=0.05)
    assert wheel.signals["Pos_Estimate"] > 0.2  # integrated wheel revolutions
    assert set(sim.axis_states().values()) == {AxisState.CLOSED_LOOP_CONTROL}


def test_watchdog_disarms_an_axis_without_set_points(rig: Any) -> None:
    sim, host = rig
    settings = sim.settings
    t_arm = time.perf_counter()
    arm(host, [4])
    assert wait_until(
        lambda: sim.axis_states()[4] is AxisState.IDLE and sim.axis_errors()[4] != 0, timeout_s=1.0
    )
    events = sim.axis_events(4)
    armed_at = next(t for t, e in events if e == "closed loop")
    tripped_at = next(t for t, e in events if e.startswith("error"))
    # Documented bound: the watchdog trips after drive_watchdog_s, checked every encoder
    # period, so within (watchdog, watchdog + 2 periods] of the last set-point.
    assert settings.drive_watchdog_s < tripped_at - armed_at
    assert tripped_at - armed_at <= settings.drive_watchdog_s + 2 * settings.encoder_period_s
    assert sim.axis_errors()[4] == AxisError.WATCHDOG_TIMER_EXPIRED
    assert wait_until(
        lambda: any(
            f.signals["Axis_Error"] == AxisError.WATCHDOG_TIMER_EXPIRED
            for f in host.of(4, Cmd.HEARTBEAT, t_arm)
        ),
        timeout_s=0.5,
    )
    # A latched error refuses arming until Clear_Errors.
    arm(host, [4])
    time.sleep(0.05)
    assert sim.axis_states()[4] is AxisState.IDLE
    host.send(CODEC.clear_errors(4))
    assert wait_until(lambda: sim.axis_errors()[4] == 0)
    arm(host, [4])
    assert wait_until(lambda: sim.axis_states()[4] is AxisState.CLOSED_LOOP_CONTROL)


def test_estop_and_idle_requests(rig: Any) -> None:
    sim, host = rig
    arm(host, [0, 1])
    assert wait_until(lambda: sim.axis_states()[1] is AxisState.CLOSED_LOOP_CONTROL)
    host.send(CODEC.estop(0))
    host.send(CODEC.set_axis_state(1, AxisState.IDLE))
    assert wait_until(
        lambda: sim.axis_states()[0] is AxisState.IDLE and sim.axis_states()[1] is AxisState.IDLE
    )
    assert sim.axis_errors()[0] == AxisError.ESTOP_REQUESTED
    assert sim.axis_errors()[1] == 0


def test_commands_that_do_not_fit_are_rejected_and_garbage_is_counted(rig: Any) -> None:
    sim, host = rig
    host.send(CODEC.set_input_vel(0, 1.0))  # velocity to a steering axis
    host.send(CODEC.set_input_pos(5, 1.0))  # position to a drive axis
    host.send(CODEC.set_axis_state(2, AxisState.MOTOR_CALIBRATION))
    host.send(CODEC.set_input_vel(30, 1.0))  # not a simulated node
    host.send(can.Message(arbitration_id=0x1F, data=bytes(8), is_extended_id=False))
    host.send(can.Message(arbitration_id=0x0D, data=bytes(2), is_extended_id=False))
    host.send(CODEC.heartbeat(3, 0, AxisState.IDLE))  # a drive frame, not a command
    assert wait_until(lambda: sim.counters.malformed == 1 and sim.counters.ignored == 1)
    c = sim.counters
    assert (c.rejected, c.unknown, c.malformed, c.ignored) == (3, 2, 1, 1)
    assert set(sim.axis_states().values()) == {AxisState.IDLE}


def test_silent_node_and_dropped_frames(rig: Any) -> None:
    sim, host = rig
    sim.set_silent(3)
    sim.set_drop_probability(1.0, nodes=[6])
    sim.set_drop_probability(1.0, nodes=[1], cmds=[Cmd.HEARTBEAT])
    t0 = time.perf_counter()
    time.sleep(0.3)
    assert host.of(3, Cmd.GET_ENCODER_ESTIMATES, t0 + 0.01) == []
    assert host.of(3, Cmd.HEARTBEAT, t0 + 0.01) == []
    assert host.of(6, Cmd.GET_ENCODER_ESTIMATES, t0 + 0.01) == []
    assert host.of(1, Cmd.HEARTBEAT, t0 + 0.01) == []
    assert len(host.of(1, Cmd.GET_ENCODER_ESTIMATES, t0)) >= 15
    assert len(host.of(2, Cmd.GET_ENCODER_ESTIMATES, t0)) >= 15
    c = sim.counters
    assert c.silenced > 0 and c.dropped > 0
    sim.clear_faults()
    t1 = time.perf_counter()
    assert wait_until(lambda: len(host.of(3, Cmd.GET_ENCODER_ESTIMATES, t1)) > 0)


def test_partial_drop_rate_is_seeded_and_roughly_right(rig: Any) -> None:
    sim, host = rig
    sim.set_drop_probability(0.5, nodes=[2])
    time.sleep(0.5)
    c = sim.counters
    sent = len(host.of(2, Cmd.GET_ENCODER_ESTIMATES)) + len(host.of(2, Cmd.HEARTBEAT))
    total = sent + c.dropped
    # Binomial(total >= 40, 0.5): 5 standard deviations around the mean.
    assert total >= 40
    assert abs(c.dropped - 0.5 * total) <= 5 * math.sqrt(0.25 * total)


def test_delayed_frames_arrive_late(rig: Any) -> None:
    sim, host = rig
    delay = 0.3
    t_inject = sim.set_delay(delay, nodes=[4])
    time.sleep(0.6)
    first = min(t for t, f in host.frames if f.node_id == 4 and t > t_inject)
    # Frames emitted just before the injection may still arrive (late, too, when a busy
    # host starves the listener: half the delay is its slack); nothing emitted after it
    # arrives sooner than the delay.
    later = [t for t, f in host.frames if f.node_id == 4 and t > t_inject + 0.5 * delay]
    assert later and min(later) >= t_inject + delay - 1e-3
    assert first >= t_inject
    assert sim.counters.delayed > 0
    assert len(host.of(4, Cmd.GET_ENCODER_ESTIMATES, t_inject)) >= 10  # still arriving


def test_axis_error_is_reported_at_once(rig: Any) -> None:
    sim, host = rig
    arm(host, [6])
    assert wait_until(lambda: sim.axis_states()[6] is AxisState.CLOSED_LOOP_CONTROL)
    t = sim.inject_axis_error(6, AxisError.DRV_FAULT)
    assert wait_until(
        lambda: any(f.signals["Axis_Error"] for f in host.of(6, Cmd.HEARTBEAT, t)), timeout_s=0.5
    )
    arrival = min(
        ts
        for ts, f in host.frames
        if f.node_id == 6 and f.cmd is Cmd.HEARTBEAT and f.signals["Axis_Error"]
    )
    # The simulated drive reports at once (not at the next 100 ms heartbeat).
    assert arrival - t < sim.settings.heartbeat_period_s / 2
    assert sim.axis_states()[6] is AxisState.IDLE


def test_error_frames(rig: Any) -> None:
    sim, host = rig
    sim.emit_error_frames(3)
    assert wait_until(lambda: sum(m.is_error_frame for m in host.raw) == 3)
    assert sim.counters.error_frames == 3


def test_fault_injection_checks_arguments(rig: Any) -> None:
    sim, _ = rig
    with pytest.raises(ConfigurationError, match="probability"):
        sim.set_drop_probability(1.5)
    with pytest.raises(ConfigurationError, match="delay_s"):
        sim.set_delay(-1.0)
    with pytest.raises(ConfigurationError, match="not a simulated node"):
        sim.set_silent(42)


@dataclass
class RecordingPhysics:
    """A kinematic stand-in that records what the drives ask of it."""

    steer: np.ndarray
    speed: np.ndarray
    commands: list[WheelCommand]
    t_s: float = 0.0
    pose: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def state(self) -> RecordingPhysics:
        return self

    @property
    def steer_rad(self) -> np.ndarray:
        return self.steer

    @property
    def speed_rad_s(self) -> np.ndarray:
        return self.speed

    def step(self, command: WheelCommand, dt_s: float) -> RecordingPhysics:
        self.commands.append(command)
        self.steer = np.array(command.steer_rad)
        self.speed = np.array(command.speed_rad_s)
        self.t_s += dt_s
        return self


def test_injected_physics_gets_wheel_units_through_direction_and_gear() -> None:
    settings = CanSettings.from_mapping(
        {"drive_direction": [1, -1, 1, -1], "drive_gear_ratio": 5.0, "steer_direction": -1},
        ROBOT,
    )
    physics = RecordingPhysics(np.full(4, 0.2), np.zeros(4), [])
    channel = f"test-sim-{next(_channels)}"
    host_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    sim_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    with SimulatedDrives(sim_bus, ROBOT, settings, physics, own_bus=True) as sim:
        # Before arming: steering holds the present angle, drives are asked for 0.
        time.sleep(0.05)
        assert physics.commands
        np.testing.assert_allclose(physics.commands[-1].steer_rad, 0.2)
        np.testing.assert_allclose(physics.commands[-1].speed_rad_s, 0.0)
        for node in range(8):
            host_bus.send(CODEC.set_axis_state(node, AxisState.CLOSED_LOOP_CONTROL))
        assert wait_until(
            lambda: all(s is AxisState.CLOSED_LOOP_CONTROL for s in sim.axis_states().values())
        )
        rev_s = settings.speed_to_motor_rev_s(np.full(4, 2.0))
        rev = settings.steer_to_motor_rev(np.full(4, -0.4))
        for _ in range(5):
            for i in range(4):
                host_bus.send(CODEC.set_input_pos(i, float(rev[i])))
                host_bus.send(CODEC.set_input_vel(4 + i, float(rev_s[i])))
            time.sleep(0.01)
        assert wait_until(lambda: np.allclose(physics.commands[-1].speed_rad_s, 2.0, rtol=1e-5))
        np.testing.assert_allclose(physics.commands[-1].steer_rad, -0.4, rtol=1e-5)
    host_bus.shutdown()


# -- ODrive semantics: watchdog off unless configured, fed by any frame, IDLE coasts ---------
def odrive_rig(**kwargs: Any) -> tuple[SimulatedDrives, Host, can.BusABC]:
    channel = f"test-sim-{next(_channels)}"
    host_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    sim_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    sim = SimulatedDrives(
        sim_bus, ROBOT, plant_settings=PlantSettings.noiseless(), own_bus=True, **kwargs
    )
    sim.start()
    return sim, Host(host_bus), host_bus


def close_rig(sim: SimulatedDrives, host: Host, bus: can.BusABC) -> None:
    sim.close()
    host.stop()
    bus.shutdown()


def test_the_watchdog_is_off_unless_configured() -> None:
    sim, host, bus = odrive_rig()
    try:
        arm(host, [4])
        time.sleep(0.4)  # four times the default watchdog, and no set-point at all
        assert sim.axis_states()[4] is AxisState.CLOSED_LOOP_CONTROL
        assert sim.axis_errors()[4] == 0
    finally:
        close_rig(sim, host, bus)


def test_any_frame_feeds_the_watchdog_and_endpoints_configure_it() -> None:
    sim, host, bus = odrive_rig()
    table = sim.endpoints
    enable, timeout = table["axis0.config.enable_watchdog"], table["axis0.config.watchdog_timeout"]
    try:
        host.send(CODEC.write_endpoint(4, timeout.id, timeout.to_raw(0.05)))
        host.send(CODEC.write_endpoint(4, enable.id, enable.to_raw(True)))
        host.send(CODEC.read_endpoint(4, timeout.id))
        assert wait_until(lambda: len(host.of(4, Cmd.TX_SDO)) >= 3, timeout_s=0.5)
        answer = host.of(4, Cmd.TX_SDO)[-1].signals
        assert answer["Endpoint_ID"] == timeout.id
        assert timeout.from_raw(int(answer["Value"])) == pytest.approx(0.05)
        arm(host, [4])
        for _ in range(20):  # 0.2 s of reads only, every 10 ms: no set-point
            host.send(CODEC.read_endpoint(4, timeout.id))
            time.sleep(0.01)
        assert sim.axis_states()[4] is AxisState.CLOSED_LOOP_CONTROL
        assert wait_until(lambda: sim.axis_errors()[4] == AxisError.WATCHDOG_TIMER_EXPIRED, 0.5)
    finally:
        close_rig(sim, host, bus)


@pytest.mark.parametrize(("idle", "coasting"), [("coast", True), ("hold", False)])
def test_an_idle_drive_axis_coasts_as_on_an_odrive(idle: str, coasting: bool) -> None:
    sim, host, bus = odrive_rig(idle=idle, watchdog_s=0.1)
    try:
        arm(host, [4])
        for _ in range(60):
            host.send(CODEC.set_input_vel(4, 1.5))
            time.sleep(0.01)
        before = float(sim.physics.state.speed_rad_s[0])
        assert before > 8.0  # 1.5 rev/s
        host.send(CODEC.set_axis_state(4, AxisState.IDLE))
        time.sleep(0.3)
        after = float(sim.physics.state.speed_rad_s[0])
        coast = 0.3 / ROBOT.wheel_radius_m  # the default rolling-friction deceleration
        if coasting:
            assert after == pytest.approx(before - coast * 0.3, abs=1.0)
        else:
            assert after < 0.5 * before  # braked by its servo, far below a coast
    finally:
        close_rig(sim, host, bus)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"idle": "brake"}, "idle"),
        ({"watchdog_s": 0.0}, "watchdog_s"),
        ({"watchdog_s": math.nan}, "watchdog_s"),
    ],
)
def test_bad_drive_options(kwargs: dict[str, Any], match: str) -> None:
    bus = can.Bus(interface="virtual", channel=f"test-sim-{next(_channels)}")
    try:
        with pytest.raises(ConfigurationError, match=match):
            SimulatedDrives(bus, ROBOT, **kwargs)
    finally:
        bus.shutdown()
