"""The CAN Simple DBC, the cantools codec and the [can] configuration."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc4wis.can import protocol
from mpc4wis.can.config import AxisConfig, CanSettings, load_can_settings
from mpc4wis.can.protocol import (
    DBC_FILENAME,
    HOST_TO_DRIVE,
    AxisError,
    AxisState,
    Cmd,
    Codec,
    ControlMode,
    InputMode,
    MalformedFrameError,
    UnknownFrameError,
    arbitration_id,
    load_database,
    node_database,
    split_arbitration_id,
    write_node_dbc,
)
from mpc4wis.errors import ConfigurationError
from mpc4wis.model import Robot

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
CODEC = Codec()

# One representative signal set per command (floats exactly representable in float32 and
# the int16 x 0.001 fields on their grid).
SAMPLES: dict[Cmd, dict[str, float]] = {
    Cmd.HEARTBEAT: {
        "Axis_Error": int(AxisError.DRV_FAULT | AxisError.WATCHDOG_TIMER_EXPIRED),
        "Axis_State": int(AxisState.CLOSED_LOOP_CONTROL),
        "Procedure_Result": 3,
        "Trajectory_Done_Flag": 1,
    },
    Cmd.ESTOP: {},
    Cmd.RX_SDO: {"Opcode": 1, "Endpoint_ID": 153, "Reserved": 0, "Value": 0x3DCCCCCD},
    Cmd.TX_SDO: {"Reserved0": 0, "Endpoint_ID": 154, "Reserved1": 0, "Value": 1},
    Cmd.SET_AXIS_STATE: {"Axis_Requested_State": int(AxisState.IDLE)},
    Cmd.GET_ENCODER_ESTIMATES: {"Pos_Estimate": -12.375, "Vel_Estimate": 3.5},
    Cmd.SET_CONTROLLER_MODE: {
        "Control_Mode": int(ControlMode.POSITION_CONTROL),
        "Input_Mode": int(InputMode.POS_FILTER),
    },
    Cmd.SET_INPUT_POS: {"Input_Pos": 0.625, "Vel_FF": -1.25, "Torque_FF": 0.5},
    Cmd.SET_INPUT_VEL: {"Input_Vel": -2.5, "Input_Torque_FF": 0.25},
    Cmd.CLEAR_ERRORS: {"Identify": 1},
}


def test_shipped_dbc_has_every_command_at_its_odrive_id() -> None:
    db = load_database()
    ids = {m.name: m.frame_id for m in db.messages}
    assert ids == {
        "Heartbeat": 0x01,
        "Estop": 0x02,
        "RxSdo": 0x04,
        "TxSdo": 0x05,
        "Set_Axis_State": 0x07,
        "Get_Encoder_Estimates": 0x09,
        "Set_Controller_Mode": 0x0B,
        "Set_Input_Pos": 0x0C,
        "Set_Input_Vel": 0x0D,
        "Clear_Errors": 0x18,
    }
    assert all(not m.is_extended_frame for m in db.messages)


@pytest.mark.parametrize("cmd", list(Cmd))
@pytest.mark.parametrize("node", [0, 5, 63])
def test_every_message_round_trips(cmd: Cmd, node: int) -> None:
    frame = CODEC.encode(node, cmd, SAMPLES[cmd])
    assert frame.arbitration_id == (node << 5) | int(cmd)
    assert not frame.is_extended_id
    assert frame.dlc == CODEC.message(cmd).length
    decoded = CODEC.decode(frame)
    assert decoded.node_id == node
    assert decoded.cmd is cmd
    assert dict(decoded.signals) == pytest.approx(SAMPLES[cmd])


def test_helpers_build_the_same_frames_as_encode() -> None:
    pairs = [
        (CODEC.heartbeat(3, 0x20, AxisState.IDLE, 0, True), Cmd.HEARTBEAT),
        (CODEC.estop(3), Cmd.ESTOP),
        (CODEC.set_axis_state(3, AxisState.CLOSED_LOOP_CONTROL), Cmd.SET_AXIS_STATE),
        (CODEC.encoder_estimates(3, 1.0, -2.0), Cmd.GET_ENCODER_ESTIMATES),
        (
            CODEC.set_controller_mode(3, ControlMode.VELOCITY_CONTROL, InputMode.VEL_RAMP),
            Cmd.SET_CONTROLLER_MODE,
        ),
        (CODEC.set_input_pos(3, 0.5, 0.25, 0.0), Cmd.SET_INPUT_POS),
        (CODEC.set_input_vel(3, 1.5), Cmd.SET_INPUT_VEL),
        (CODEC.clear_errors(3), Cmd.CLEAR_ERRORS),
    ]
    for frame, cmd in pairs:
        assert CODEC.decode(frame).cmd is cmd
    assert CODEC.decode(pairs[2][0]).signals["Axis_Requested_State"] == 8
    assert CODEC.decode(pairs[4][0]).signals == {"Control_Mode": 2, "Input_Mode": 2}


def test_byte_layout_matches_odrive_can_simple() -> None:
    # Reference frames of the ODrive CAN Simple layout (little-endian float32 / uint32).
    vel = CODEC.set_input_vel(1, -2.5, 0.25)
    assert vel.arbitration_id == 0x02D
    assert bytes(vel.data) == bytes([0x00, 0x00, 0x20, 0xC0, 0x00, 0x00, 0x80, 0x3E])
    heartbeat = can.Message(
        arbitration_id=0x021,
        is_extended_id=False,
        data=bytes([0x01, 0x00, 0x00, 0x80, 0x08, 0x00, 0x01, 0x00]),
    )
    decoded = CODEC.decode(heartbeat)
    assert decoded.node_id == 1
    assert decoded.signals["Axis_Error"] == 0x80000001
    assert decoded.signals["Axis_State"] == AxisState.CLOSED_LOOP_CONTROL
    assert decoded.signals["Trajectory_Done_Flag"] == 1


@settings(max_examples=60, deadline=None)
@given(
    node=st.integers(0, 63),
    pos=st.floats(-1e6, 1e6, allow_nan=False),
    vel=st.floats(-1e4, 1e4, allow_nan=False),
)
def test_float_signals_round_trip_to_float32(node: int, pos: float, vel: float) -> None:
    decoded = CODEC.decode(CODEC.encoder_estimates(node, pos, vel))
    assert decoded.signals["Pos_Estimate"] == float(np.float32(pos))
    assert decoded.signals["Vel_Estimate"] == float(np.float32(vel))


@settings(max_examples=60, deadline=None)
@given(ff=st.floats(-100.0, 100.0, allow_nan=False))
def test_feed_forward_is_clipped_to_int16_grid(ff: float) -> None:
    decoded = CODEC.decode(CODEC.set_input_pos(2, 0.0, ff, -ff))
    expected = min(32.767, max(-32.768, round(ff, 3)))
    assert decoded.signals["Vel_FF"] == pytest.approx(expected, abs=1e-3)


def _variant(*edits: tuple[str, str]) -> Codec:
    """Return a codec of the shipped DBC with text replacements (a user's own DBC)."""
    text = (Path(protocol.__file__).parent / DBC_FILENAME).read_text(encoding="utf-8")
    for old, new in edits:
        assert old in text
        text = text.replace(old, new)
    db = cantools.database.load_string(text, database_format="dbc")
    assert isinstance(db, cantools.database.can.Database)
    return Codec(db)


# Set_Input_Pos / Set_Input_Vel laid out big-endian (Motorola start bits: the MSB).
BIG_ENDIAN = _variant(
    ("Input_Pos : 0|32@1-", "Input_Pos : 7|32@0-"),
    ("Vel_FF : 32|16@1-", "Vel_FF : 39|16@0-"),
    ("Torque_FF : 48|16@1-", "Torque_FF : 55|16@0-"),
    ("Input_Vel : 0|32@1-", "Input_Vel : 7|32@0-"),
    ("Input_Torque_FF : 32|32@1-", "Input_Torque_FF : 39|32@0-"),
)
# Other scales, an offset and range limits: still a struct, with this arithmetic.
RESCALED = _variant(
    ("Vel_FF : 32|16@1- (0.001,0) [-32.768|32.767]", "Vel_FF : 32|16@1- (0.01,0.5) [-20|20]"),
    ("Input_Vel : 0|32@1- (1,0) [0|0]", "Input_Vel : 0|32@1- (1,0) [-50|50]"),
)
# Layouts a struct cannot express: cantools encodes them.
NOT_BYTE_ALIGNED = _variant(("Vel_FF : 32|16@1-", "Vel_FF : 33|15@1-"))
INT24 = _variant(
    (
        "Input_Torque_FF : 32|32@1- (1,0) [0|0]",
        "Input_Torque_FF : 32|24@1- (0.001,0) [-8000|8000]",
    ),
    ("SIG_VALTYPE_ 13 Input_Torque_FF : 1;", ""),
)
CODECS = [CODEC, BIG_ENDIAN, RESCALED, NOT_BYTE_ALIGNED, INT24]


def test_set_points_use_a_struct_derived_from_the_dbc(monkeypatch: pytest.MonkeyPatch) -> None:
    assert CODEC.fast_path_problems == {}
    assert BIG_ENDIAN.fast_path_problems == {}
    assert RESCALED.fast_path_problems == {}
    assert set(NOT_BYTE_ALIGNED.fast_path_problems) == {Cmd.SET_INPUT_POS}
    assert "byte boundary" in NOT_BYTE_ALIGNED.fast_path_problems[Cmd.SET_INPUT_POS]
    assert set(INT24.fast_path_problems) == {Cmd.SET_INPUT_VEL}
    assert "24-bit integer" in INT24.fast_path_problems[Cmd.SET_INPUT_VEL]
    # the fast path does not touch cantools for values it can pack (the messages are the
    # cached database's: patched for this test only)
    for cmd in (Cmd.SET_INPUT_POS, Cmd.SET_INPUT_VEL):
        monkeypatch.setattr(CODEC.message(cmd), "encode", None)
    assert bytes(CODEC.set_input_pos(1, -2.5, 0.25).data) == bytes.fromhex("000020c0fa000000")
    assert bytes(CODEC.set_input_vel(1, -2.5, 0.25).data) == bytes.fromhex("000020c00000803e")


def _cantools_frame(codec: Codec, node: int, cmd: Cmd, values: dict[str, float]) -> object:
    """Return the frame's id, length and bytes through cantools (Codec.encode), or the error.

    The error's type: a layout cantools cannot fill (a 15-bit field given a 16-bit value)
    raises what cantools raises, through the fast path as well.
    """
    return _frame(lambda: codec.encode(node, cmd, values))


def _frame(make: Any) -> object:
    try:
        frame = make()
    except Exception as exc:
        return type(exc)
    return (frame.arbitration_id, frame.dlc, bytes(frame.data))


def _clipped(ff: float) -> float:
    return max(-32.768, min(32.767, round(ff, 3)))


@settings(max_examples=300, deadline=None)
@given(
    codec=st.sampled_from(CODECS),
    node=st.integers(0, 63),
    pos=st.floats(width=64) | st.floats(-100.0, 100.0),
    vel_ff=st.floats(-40.0, 40.0) | st.just(0.0),
    torque_ff=st.floats(-40.0, 40.0) | st.just(0.0),
)
def test_fast_set_input_pos_is_cantools_bytes(
    codec: Codec, node: int, pos: float, vel_ff: float, torque_ff: float
) -> None:
    expected = _cantools_frame(
        codec,
        node,
        Cmd.SET_INPUT_POS,
        {"Input_Pos": pos, "Vel_FF": _clipped(vel_ff), "Torque_FF": _clipped(torque_ff)},
    )
    assert _frame(lambda: codec.set_input_pos(node, pos, vel_ff, torque_ff)) == expected


@settings(max_examples=300, deadline=None)
@given(
    codec=st.sampled_from(CODECS),
    node=st.integers(0, 63),
    vel=st.floats(width=64) | st.floats(-100.0, 100.0),
    torque=st.floats(width=64) | st.floats(-5.0, 5.0) | st.just(0.0),
)
def test_fast_set_input_vel_is_cantools_bytes(
    codec: Codec, node: int, vel: float, torque: float
) -> None:
    expected = _cantools_frame(
        codec, node, Cmd.SET_INPUT_VEL, {"Input_Vel": vel, "Input_Torque_FF": torque}
    )
    assert _frame(lambda: codec.set_input_vel(node, vel, torque)) == expected


def test_fast_set_points_refuse_what_cantools_refuses() -> None:
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ConfigurationError, match="not finite"):
            CODEC.set_input_pos(1, bad)
        with pytest.raises(ConfigurationError, match="not finite"):
            CODEC.set_input_vel(1, 0.0, bad)
        with pytest.raises(ConfigurationError, match="not finite"):
            CODEC.set_input_pos(1, 0.0, bad)
    with pytest.raises(ConfigurationError, match="Input_Vel"):
        RESCALED.set_input_vel(1, 50.5)  # the user DBC's range
    with pytest.raises(ConfigurationError, match="node_id"):
        CODEC.set_input_vel(64, 1.0)


def test_arbitration_ids() -> None:
    assert arbitration_id(7, Cmd.SET_INPUT_VEL) == 0xED
    assert split_arbitration_id(0xED) == (7, 0x0D)
    with pytest.raises(ConfigurationError, match="node_id"):
        arbitration_id(64, 1)
    with pytest.raises(ConfigurationError, match="cmd"):
        arbitration_id(1, 32)


def test_encode_refuses_non_finite_and_out_of_range() -> None:
    with pytest.raises(ConfigurationError, match="not finite"):
        CODEC.set_input_vel(4, math.nan)
    with pytest.raises(ConfigurationError, match="not finite"):
        CODEC.encoder_estimates(4, math.inf, 0.0)
    with pytest.raises(ConfigurationError, match="Set_Input_Pos"):
        CODEC.encode(4, Cmd.SET_INPUT_POS, {"Input_Pos": 0.0, "Vel_FF": 50.0, "Torque_FF": 0.0})
    with pytest.raises(ConfigurationError, match="Set_Input_Vel"):
        CODEC.encode(4, Cmd.SET_INPUT_VEL, {"Input_Vel": 1.0})


def _raw(arb_id: int, data: bytes, **kw: bool) -> can.Message:
    return can.Message(arbitration_id=arb_id, data=data, is_extended_id=False, **kw)


@pytest.mark.parametrize(
    ("frame", "error"),
    [
        (_raw(0x03, bytes(8)), UnknownFrameError),  # cmd 0x03 is not in the protocol
        (_raw(0x1F, bytes(2)), UnknownFrameError),
        (can.Message(arbitration_id=0x29, data=bytes(8), is_extended_id=True), UnknownFrameError),
        (_raw(0x29, b"", is_remote_frame=True), UnknownFrameError),
        (can.Message(is_error_frame=True), UnknownFrameError),
        (_raw(0x29, bytes(5)), MalformedFrameError),  # encoder estimate, 5 bytes
        (_raw(0x21, bytes(9)[:7]), MalformedFrameError),  # heartbeat, 7 bytes
        (_raw(0x22, bytes(1)), MalformedFrameError),  # estop with a payload
    ],
)
def test_bad_frames_raise_frame_errors(frame: can.Message, error: type[Exception]) -> None:
    with pytest.raises(error):
        CODEC.decode(frame)


def test_non_finite_float_payload_is_malformed() -> None:
    data = CODEC.message(Cmd.GET_ENCODER_ESTIMATES).encode(
        {"Pos_Estimate": math.nan, "Vel_Estimate": 0.0}
    )
    with pytest.raises(MalformedFrameError, match="Pos_Estimate"):
        CODEC.decode(_raw(0x29, data))


def test_host_to_drive_set() -> None:
    assert Cmd.HEARTBEAT not in HOST_TO_DRIVE
    assert Cmd.GET_ENCODER_ESTIMATES not in HOST_TO_DRIVE
    assert {Cmd.SET_INPUT_POS, Cmd.SET_INPUT_VEL, Cmd.SET_AXIS_STATE} <= HOST_TO_DRIVE


def test_node_database_decodes_like_the_codec(tmp_path: Path) -> None:
    nodes = [0, 1, 2, 3, 4, 5, 6, 7]
    db = node_database(nodes)
    assert len(db.messages) == len(nodes) * len(Cmd)
    assert db.get_message_by_name("Axis6_Set_Input_Vel").frame_id == (6 << 5) | 0x0D
    path = write_node_dbc(tmp_path / "robot.dbc", nodes)
    reloaded = cantools.database.load_file(str(path))
    frame = CODEC.set_input_pos(3, 1.25, 0.5)
    plain = reloaded.decode_message(frame.arbitration_id, bytes(frame.data), decode_choices=False)
    assert plain == pytest.approx(dict(CODEC.decode(frame).signals))


def test_codec_rejects_a_database_without_the_protocol() -> None:
    empty = cantools.database.can.Database()
    with pytest.raises(ConfigurationError, match="missing"):
        Codec(empty)


# -- configuration ------------------------------------------------------------------------
PAPER = Robot.paper()


def test_default_layout_is_steering_0_to_3_and_drives_4_to_7() -> None:
    settings = CanSettings.default(PAPER)
    assert settings.node_ids == (0, 1, 2, 3, 4, 5, 6, 7)
    assert settings.is_steer_node(2) and not settings.is_steer_node(5)
    assert settings.axis_index(6) == 6 and settings.axis_index(9) is None
    assert CanSettings.from_mapping(None, PAPER) == settings
    assert load_can_settings(None, PAPER) == settings


def test_example_robot_file_parses_for_model_and_can() -> None:
    path = EXAMPLES / "robot_can.toml"
    robot = Robot.from_toml(path)
    settings = load_can_settings(path, robot)
    np.testing.assert_allclose(robot.wheel_positions_m, PAPER.wheel_positions_m)
    np.testing.assert_allclose(robot.steer_max_rad, PAPER.steer_max_rad)
    assert [a.direction for a in settings.drive_axes] == [1, 1, -1, -1]
    assert settings.feedback_timeout_s == pytest.approx(0.03)


def test_scalars_broadcast_and_conversions_use_direction_and_gear() -> None:
    table = {
        "steer_node_ids": [10, 11, 12, 13],
        "drive_node_ids": [20, 21, 22, 23],
        "steer_direction": -1,
        "drive_direction": [1, -1, 1, -1],
        "steer_gear_ratio": 4.0,
        "drive_gear_ratio": 2,
        "steer_offset_deg": 10.0,
    }
    s = CanSettings.from_mapping(table, PAPER)
    steer = np.array([0.0, 0.5, -1.0, math.radians(10.0)])
    rev = s.steer_to_motor_rev(steer)
    assert rev[3] == pytest.approx(0.0)
    assert rev[1] == pytest.approx(-4.0 * (0.5 - math.radians(10.0)) / (2 * math.pi))
    np.testing.assert_allclose(s.motor_rev_to_steer(rev), steer)
    speed = np.array([1.0, 1.0, -2.0, 3.0])
    rev_s = s.speed_to_motor_rev_s(speed)
    np.testing.assert_allclose(rev_s, np.array([1, -1, 1, -1]) * 2.0 * speed / (2 * math.pi))
    np.testing.assert_allclose(s.motor_rev_s_to_speed(rev_s), speed)


@settings(max_examples=40, deadline=None)
@given(
    direction=st.sampled_from([1, -1]),
    gear=st.floats(0.1, 100.0),
    offset=st.floats(-3.0, 3.0),
    angle=st.floats(-3.0, 3.0),
)
def test_steer_conversion_round_trips(
    direction: int, gear: float, offset: float, angle: float
) -> None:
    axes = tuple(AxisConfig(i, direction, gear, offset) for i in range(4))
    drives = tuple(AxisConfig(4 + i, direction, gear) for i in range(4))
    s = CanSettings(axes, drives)
    back = s.motor_rev_to_steer(s.steer_to_motor_rev(np.full(4, angle)))
    np.testing.assert_allclose(back, angle, atol=1e-9)


@pytest.mark.parametrize(
    ("table", "match"),
    [
        ({"steer_node_ids": [0, 1, 2, 3], "drive_node_ids": [3, 4, 5, 6]}, "used twice"),
        ({"steer_node_ids": [0, 1, 2, 64]}, "0..63"),
        ({"drive_direction": 2}, "direction"),
        ({"steer_gear_ratio": 0.0}, "gear_ratio"),
        ({"steer_node_ids": [0, 1, 2]}, "4 values"),
        ({"bogus": 1}, "unknown key"),
        ({"feedback_timeout_s": 0.001}, "feedback_timeout_s"),
        ({"heartbeat_timeout_s": 0.05}, "heartbeat_timeout_s"),
        ({"control_rate_hz": -5.0}, "control_rate_hz"),
        ({"max_error_frames": 0}, "max_error_frames"),
        ({"steer_direction": True}, "steer_direction"),
        ({"stop_timeout_s": "long"}, "stop_timeout_s"),
    ],
)
def test_bad_can_tables_name_the_field(table: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        CanSettings.from_mapping(table, PAPER)


def test_bad_robot_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigurationError, match="cannot be read"):
        load_can_settings(tmp_path / "missing.toml", PAPER)
    bad = tmp_path / "bad.toml"
    bad.write_text("[can\n", encoding="utf-8")
    with pytest.raises(ConfigurationError, match="not valid TOML"):
        load_can_settings(bad, PAPER)


def test_stop_cycles_bound() -> None:
    s = CanSettings.default(PAPER)
    decel = s.stop_decel_rad_s2(PAPER)
    assert decel == pytest.approx(1.0 / 0.08)
    # 3.75 rad/s at 12.5 rad/s² is 0.3 s = 30 cycles of ramp, then disarm.
    assert s.stop_cycles_bound(PAPER, 3.75) == 32
    # Never beyond the stop timeout.
    assert s.stop_cycles_bound(PAPER, 1e6) == 100 + 2


@pytest.mark.parametrize(("node", "endpoint"), [(0, 0), (3, 250), (63, 0xFFFF)])
def test_a_read_request_is_the_cantools_frame_made_once(node: int, endpoint: int) -> None:
    codec = Codec()
    expected = codec.encode(
        node, Cmd.RX_SDO, {"Opcode": 0, "Endpoint_ID": endpoint, "Reserved": 0, "Value": 0}
    )
    first, again = codec.read_endpoint(node, endpoint), codec.read_endpoint(node, endpoint)
    for frame in (first, again):
        assert frame.arbitration_id == expected.arbitration_id and not frame.is_extended_id
        assert frame.dlc == 4 and bytes(frame.data) == bytes(expected.data[:4])
    assert first is not again  # every call a frame of its own
    assert first.data[1:3] == endpoint.to_bytes(2, "little")  # Endpoint_ID after Opcode
