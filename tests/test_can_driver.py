"""DriveBus over a python-can virtual bus, with the test playing the drives by hand."""

from __future__ import annotations

import itertools
import math
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from mpc4wis.can.config import CanSettings
from mpc4wis.can.driver import DriveBus
from mpc4wis.can.protocol import AxisState, Cmd, Codec, ControlMode, InputMode
from mpc4wis.errors import BusFaultError, ConfigurationError
from mpc4wis.model import Robot, WheelCommand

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


def drain(bus: can.BusABC, quiet_s: float = 0.05) -> list[can.Message]:
    out = []
    while (msg := bus.recv(quiet_s)) is not None:
        out.append(msg)
    return out


@pytest.fixture
def buses() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    channel = f"test-driver-{next(_channels)}"
    host = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    drive = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    yield host, drive
    host.shutdown()
    drive.shutdown()


def mirrored_settings() -> CanSettings:
    return CanSettings.from_mapping(
        {
            "steer_direction": [1, -1, 1, -1],
            "drive_direction": [1, 1, -1, -1],
            "steer_gear_ratio": 3.0,
            "drive_gear_ratio": 2.0,
        },
        ROBOT,
    )


def test_arm_selects_modes_and_requests_closed_loop(buses: Any) -> None:
    host, drive = buses
    settings = CanSettings.default(ROBOT)
    with DriveBus(host, settings) as bus:
        sent = bus.arm(clear_errors=True)
        frames = [CODEC.decode(m) for m in drain(drive)]
    assert sent == 3 * 8 == len(frames)
    for node in settings.node_ids:
        mine = [f for f in frames if f.node_id == node]
        assert [f.cmd for f in mine] == [
            Cmd.CLEAR_ERRORS,
            Cmd.SET_CONTROLLER_MODE,
            Cmd.SET_AXIS_STATE,
        ]
        mode = mine[1].signals
        if settings.is_steer_node(node):
            assert mode == {
                "Control_Mode": ControlMode.POSITION_CONTROL,
                "Input_Mode": InputMode.POS_FILTER,
            }
        else:
            assert mode == {
                "Control_Mode": ControlMode.VELOCITY_CONTROL,
                "Input_Mode": InputMode.VEL_RAMP,
            }
        assert mine[2].signals["Axis_Requested_State"] == AxisState.CLOSED_LOOP_CONTROL


def test_commands_are_converted_per_axis(buses: Any) -> None:
    host, drive = buses
    settings = mirrored_settings()
    steer = np.array([0.1, -0.2, 1.0, -1.5])
    speed = np.array([3.0, -1.0, 2.0, 0.5])
    with DriveBus(host, settings) as bus:
        assert bus.send_command(WheelCommand(steer, speed), steer_rate_rad_s=np.ones(4)) == 8
        frames = {CODEC.decode(m).node_id: CODEC.decode(m) for m in drain(drive)}
    for i, axis in enumerate(settings.steer_axes):
        f = frames[axis.node_id]
        assert f.cmd is Cmd.SET_INPUT_POS
        assert f.signals["Input_Pos"] == pytest.approx(
            axis.direction * 3.0 * steer[i] / (2 * math.pi), rel=1e-6
        )
        assert f.signals["Vel_FF"] == pytest.approx(axis.direction * 3.0 / (2 * math.pi), abs=1e-3)
    for i, axis in enumerate(settings.drive_axes):
        f = frames[axis.node_id]
        assert f.cmd is Cmd.SET_INPUT_VEL
        assert f.signals["Input_Vel"] == pytest.approx(
            axis.direction * 2.0 * speed[i] / (2 * math.pi), rel=1e-6
        )


def test_feedback_and_ages(buses: Any) -> None:
    host, drive = buses
    settings = mirrored_settings()
    steer = np.array([0.3, -0.4, 0.5, -0.6])
    speed = np.array([1.0, 2.0, -3.0, 4.0])
    with DriveBus(host, settings) as bus:
        first = bus.snapshot()
        assert np.all(np.isinf(first.feedback_age_s))
        assert np.all(np.isinf(first.heartbeat_age_s))
        np.testing.assert_array_equal(first.steer_rad, 0.0)
        steer_rev = settings.steer_to_motor_rev(steer)
        drive_rev = settings.speed_to_motor_rev_s(speed)
        for i, axis in enumerate(settings.steer_axes):
            drive.send(CODEC.encoder_estimates(axis.node_id, float(steer_rev[i]), 0.0))
        for i, axis in enumerate(settings.drive_axes):
            drive.send(CODEC.encoder_estimates(axis.node_id, 0.0, float(drive_rev[i])))
        drive.send(CODEC.heartbeat(6, 0x20, AxisState.IDLE))
        assert wait_until(lambda: bus.counters.rx == 9)
        snap = bus.snapshot()
        np.testing.assert_allclose(snap.steer_rad, steer, rtol=1e-6)
        np.testing.assert_allclose(snap.speed_rad_s, speed, rtol=1e-6)
        assert np.all(snap.feedback_age_s >= 0) and np.all(snap.feedback_age_s < 1.0)
        assert snap.heartbeat_age_s[6] < 1.0 and np.isinf(snap.heartbeat_age_s[5])
        assert snap.axis_error[6] == 0x20 and snap.axis_state[6] == AxisState.IDLE
        later = bus.snapshot(snap.t_s + 0.5)
        np.testing.assert_allclose(later.feedback_age_s, snap.feedback_age_s + 0.5)


def test_snapshot_zero_until_each_first_estimate_and_a_copy(buses: Any) -> None:
    host, drive = buses
    settings = CanSettings.from_mapping(
        {"steer_direction": [1, -1, 1, -1], "steer_offset_deg": [0.0, 10.0, -20.0, 30.0]}, ROBOT
    )
    with DriveBus(host, settings) as bus:
        drive.send(CODEC.encoder_estimates(1, 0.25, -1.0))  # steering axis 1
        drive.send(CODEC.encoder_estimates(6, -0.5, 2.0))  # drive axis 6 (wheel 2)
        assert wait_until(lambda: bus.counters.rx == 2)
        snap = bus.snapshot()
        steer = np.zeros(4)
        steer[1] = settings.motor_rev_to_steer([0.0, 0.25, 0.0, 0.0])[1]
        np.testing.assert_array_equal(snap.steer_rad, steer)
        np.testing.assert_array_equal(snap.speed_rad_s, [0.0, 0.0, 2.0 * 2 * math.pi, 0.0])
        for axis in settings.axes:
            drive.send(CODEC.encoder_estimates(axis.node_id, 0.5, 1.0))
        drive.send(CODEC.heartbeat(0, 0x20, AxisState.IDLE))
        assert wait_until(lambda: bus.counters.rx == 11)
        # an earlier snapshot keeps its values; changing a snapshot changes nothing else
        np.testing.assert_array_equal(snap.steer_rad, steer)
        assert snap.axis_error[0] == 0
        snap.axis_state[:] = 99
        snap.feedback_age_s[:] = -1.0
        now = bus.snapshot()
        np.testing.assert_array_equal(now.steer_rad, settings.motor_rev_to_steer(np.full(4, 0.5)))
        np.testing.assert_array_equal(now.speed_rad_s, settings.motor_rev_s_to_speed(np.ones(4)))
        assert now.axis_error[0] == 0x20 and now.axis_state[0] == AxisState.IDLE
        assert np.all(now.axis_state[1:] == 0) and np.all(now.feedback_age_s >= 0.0)


def test_unknown_and_malformed_frames_are_counted_and_ignored(buses: Any) -> None:
    host, drive = buses
    with DriveBus(host, CanSettings.default(ROBOT)) as bus:
        garbage = [
            can.Message(arbitration_id=0x03, data=bytes(8), is_extended_id=False),  # unknown cmd
            can.Message(arbitration_id=0x29, data=bytes(8), is_extended_id=True),  # extended
            can.Message(arbitration_id=0x29, is_remote_frame=True, is_extended_id=False),
            CODEC.encoder_estimates(20, 1.0, 1.0),  # node 20 is not configured
            can.Message(arbitration_id=0x29, data=bytes(3), is_extended_id=False),  # short
            can.Message(
                arbitration_id=0x29,
                data=CODEC.message(Cmd.GET_ENCODER_ESTIMATES).encode(
                    {"Pos_Estimate": math.inf, "Vel_Estimate": 0.0}
                ),
                is_extended_id=False,
            ),
            CODEC.set_input_vel(4, 1.0),  # a host command seen on the bus
            can.Message(is_error_frame=True),
        ]
        for msg in garbage:
            drive.send(msg)
        drive.send(CODEC.encoder_estimates(1, 0.25, 0.0))
        assert wait_until(lambda: bus.counters.rx == 1)
        c = bus.counters
        assert (c.unknown, c.malformed, c.ignored, c.error_frames) == (4, 2, 1, 1)
        assert bus.error_frames_within(10.0) == 1
        assert bus.snapshot().steer_rad[1] == pytest.approx(0.25 * 2 * math.pi)
        assert bus.last_rx_error is not None


def test_nothing_is_sent_after_disarm(buses: Any) -> None:
    host, drive = buses
    settings = CanSettings.default(ROBOT)
    with DriveBus(host, settings) as bus:
        bus.arm()
        drain(drive)
        assert bus.disarm() == 8
        idle = [CODEC.decode(m) for m in drain(drive)]
        assert {f.node_id for f in idle} == set(settings.node_ids)
        assert all(f.signals["Axis_Requested_State"] == AxisState.IDLE for f in idle)
        assert bus.tx_closed and not bus.armed
        assert bus.send_command(WheelCommand(np.zeros(4), np.ones(4))) == 0
        assert bus.disarm() == 0
        assert bus.estop() == 0
        assert drain(drive, 0.1) == []
        assert bus.counters.blocked_after_disarm == 8
        bus.arm()
        assert len(drain(drive)) == 16


def test_a_disarm_is_confirmed_by_every_heartbeat(buses: Any) -> None:
    host, drive = buses
    settings = CanSettings.default(ROBOT)
    with DriveBus(host, settings) as bus:
        bus.arm()
        bus.disarm()
        nodes = list(settings.node_ids)
        for node in nodes[:-1]:
            drive.send(CODEC.heartbeat(node, 0, AxisState.IDLE))
        drive.send(CODEC.heartbeat(nodes[-1], 0, AxisState.CLOSED_LOOP_CONTROL))
        assert wait_until(lambda: bus.counters.rx == len(nodes))
        t0 = time.monotonic()
        assert not bus.wait_disarmed(timeout_s=0.05)  # one axis still armed
        assert time.monotonic() - t0 < 1.0
        drive.send(CODEC.heartbeat(nodes[-1], 0, AxisState.IDLE))
        assert bus.wait_disarmed(timeout_s=3.0)


def test_estop_latches_the_transmit_path(buses: Any) -> None:
    host, drive = buses
    with DriveBus(host, CanSettings.default(ROBOT)) as bus:
        assert bus.estop() == 8
        assert {CODEC.decode(m).cmd for m in drain(drive)} == {Cmd.ESTOP}
        assert bus.send_command(WheelCommand(np.zeros(4), np.zeros(4))) == 0


def test_send_command_frames_are_the_cantools_frames(buses: Any) -> None:
    # the struct path and plain-float conversions give the bytes of the numpy conversions
    # (CanSettings) encoded by cantools (Codec.encode), rate feed-forward included
    host, drive = buses
    settings = CanSettings.from_mapping(
        {
            "steer_direction": [1, -1, 1, -1],
            "drive_direction": [1, 1, -1, -1],
            "steer_gear_ratio": [3.0, 7.5, 1.0, 2.2],
            "drive_gear_ratio": 2.0,
            "steer_offset_deg": [0.0, 12.5, -90.0, 1.0],
        },
        ROBOT,
    )
    rng = np.random.default_rng(4)
    with DriveBus(host, settings) as bus:
        for rate in (None, rng.normal(size=4) * 20.0, np.array([1.0, math.nan, -2.0, math.inf])):
            steer, speed = rng.normal(size=4) * 2.0, rng.normal(size=4) * 30.0
            assert bus.send_command(WheelCommand(steer, speed), steer_rate_rad_s=rate) == 8
            sent = [(m.arbitration_id, bytes(m.data)) for m in drain(drive)]
            pos = settings.steer_to_motor_rev(steer)
            vel = settings.speed_to_motor_rev_s(speed)
            ff = np.zeros(4) if rate is None else np.where(np.isfinite(rate), rate, 0.0)
            ff = settings.steer_rate_to_motor_rev_s(ff)
            expected = []
            for i, axis in enumerate(settings.steer_axes):
                clipped = max(-32.768, min(32.767, round(float(ff[i]), 3)))
                values = {"Input_Pos": float(pos[i]), "Vel_FF": clipped, "Torque_FF": 0.0}
                frame = CODEC.encode(axis.node_id, Cmd.SET_INPUT_POS, values)
                expected.append((frame.arbitration_id, bytes(frame.data)))
            for i, axis in enumerate(settings.drive_axes):
                values = {"Input_Vel": float(vel[i]), "Input_Torque_FF": 0.0}
                frame = CODEC.encode(axis.node_id, Cmd.SET_INPUT_VEL, values)
                expected.append((frame.arbitration_id, bytes(frame.data)))
            assert sent == expected


@pytest.mark.parametrize(
    "command",
    [
        WheelCommand(np.array([0.0, math.nan, 0.0, 0.0]), np.zeros(4)),
        WheelCommand(np.zeros(4), np.array([0.0, 0.0, math.inf, 0.0])),
        WheelCommand(np.zeros(3), np.zeros(4)),
    ],
)
def test_bad_commands_send_nothing(buses: Any, command: WheelCommand) -> None:
    host, drive = buses
    with DriveBus(host, CanSettings.default(ROBOT)) as bus:
        with pytest.raises(BusFaultError, match="command"):
            bus.send_command(command)
        assert drain(drive, 0.05) == []


class FailingBus(can.BusABC):  # type: ignore[misc]
    """A bus whose sends fail (a disconnected adapter)."""

    def __init__(self) -> None:
        super().__init__(channel="failing")
        self.attempts = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.attempts += 1
        raise can.CanOperationError("transmit buffer full")

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        time.sleep(timeout or 0.0)
        return None, False


def test_send_failures_are_counted() -> None:
    bus = FailingBus()
    with DriveBus(bus, CanSettings.default(ROBOT), own_bus=True) as drives:
        assert drives.send_command(WheelCommand(np.zeros(4), np.zeros(4))) == 0
        assert drives.counters.tx_failures == 8
        assert drives.consecutive_send_failures == 8
    assert bus.attempts == 8


@pytest.mark.parametrize("suffix", [".blf", ".log", ".asc"])
def test_frame_log(buses: Any, tmp_path: Path, suffix: str) -> None:
    host, drive = buses
    path = tmp_path / f"frames{suffix}"
    bus = DriveBus(host, CanSettings.default(ROBOT), frame_log=path).start()
    bus.arm()
    drive.send(CODEC.encoder_estimates(2, 1.0, 0.0))
    assert wait_until(lambda: bus.counters.rx == 1)
    bus.close()
    frames = list(can.LogReader(str(path)))
    assert len(frames) == 17
    ids = {f.arbitration_id for f in frames}
    assert (2 << 5) | Cmd.GET_ENCODER_ESTIMATES in ids
    assert (0 << 5) | Cmd.SET_AXIS_STATE in ids


def test_frame_log_refuses_unknown_suffix(buses: Any, tmp_path: Path) -> None:
    host, _ = buses
    with pytest.raises(ConfigurationError, match="suffix"):
        DriveBus(host, CanSettings.default(ROBOT), frame_log=tmp_path / "frames.xyz")


class AnsweringBus(can.BusABC):
    """A bus whose drives answer an endpoint read inside ``send`` (before it returns)."""

    def __init__(self) -> None:
        super().__init__(channel="answering")
        self.codec = Codec()
        self.drives: DriveBus | None = None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        frame = self.codec.decode(msg)
        if self.drives is not None and frame.cmd is Cmd.RX_SDO:
            reply = self.codec.endpoint_value(frame.node_id, int(frame.signals["Endpoint_ID"]), 0)
            reply.timestamp = time.time()
            self.drives._on_message(reply)

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        return None, False


def test_an_answer_that_beats_the_send_returning_is_timed_against_its_own_probe() -> None:
    from mpc4wis.can.endpoints import WATCHDOG_TIMEOUT, EndpointTable

    bus = AnsweringBus()
    drives = DriveBus(bus, CanSettings.default(ROBOT))
    bus.drives = drives
    endpoint = EndpointTable.simulated()[WATCHDOG_TIMEOUT].id
    try:
        for _ in range(3):
            drives.probe_latency(endpoint, late_s=0.05)
            time.sleep(0.1)
        snap = drives.snapshot()
        assert snap.latency_s is not None and snap.probe_misses is not None
        assert np.all(snap.latency_s < 0.02)  # not the 0.1 s between two probes
        assert np.all(snap.probe_misses == 0) and np.all(snap.late_probes == 0)
    finally:
        drives.close()
        bus.shutdown()


def test_endpoint_reads_go_out_together_and_silent_axes_cost_one_timeout(buses: Any) -> None:
    host, drive = buses
    settings = CanSettings.default(ROBOT)
    keys = [(node, endpoint) for node in settings.node_ids for endpoint in (10, 11)]
    answering = set(settings.node_ids[:3])  # the others are silent
    with DriveBus(host, settings) as bus:
        t0 = time.monotonic()

        def play_the_drives() -> None:
            requests = [CODEC.decode(m) for m in drain(drive, quiet_s=0.05)]
            # all requests came before any answer: answered one by one, only the first would
            for r in requests:
                if r.node_id in answering:
                    endpoint = int(r.signals["Endpoint_ID"])
                    drive.send(
                        CODEC.endpoint_value(r.node_id, endpoint, 100 * r.node_id + endpoint)
                    )

        player = threading.Thread(target=play_the_drives)
        player.start()
        result = bus.read_endpoints(keys, timeout_s=0.3)
        player.join()
        elapsed = time.monotonic() - t0
    assert list(result) == keys
    for (node, endpoint), raw in result.items():
        assert raw == (100 * node + endpoint if node in answering else None)
    assert elapsed < 2.0  # one 0.3 s timeout for all the silent reads, not one each
