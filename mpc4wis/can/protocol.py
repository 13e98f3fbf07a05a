"""The drive protocol: a DBC modelled on ODrive "CAN Simple", encoded with cantools.

Identifiers are standard 11-bit ids ``node_id << 5 | cmd_id``. The shipped DBC
(``odrive_cansimple.dbc``) holds one generic message per command with the frame id of
node 0; :class:`Codec` masks the node id out of a received id, decodes the payload with
that message and adds the node id to a sent one. :func:`node_database` expands the
generic messages into one message per (node, command) (``Axis4_Set_Input_Vel`` ...) for
tools that decode logs with a plain DBC; :func:`write_node_dbc` writes it.

The DBC is the source of truth for every payload. Frames are encoded with
:meth:`cantools.database.can.Message.encode` and read by ``decode``, with one exception:
the set-points the real-time loop sends every cycle (``Set_Input_Pos``,
``Set_Input_Vel``) are packed with a precompiled :class:`struct.Struct` whose layout
:class:`Codec` derives from the database's signals (start bits, lengths, byte order,
signedness, float type, scale and offset) and checks against cantools when it is built.
A database whose set-point messages do not have a layout a struct can express (or whose
bytes differ from cantools' in that check) keeps cantools for them: see
:attr:`Codec.fast_path_problems`. Any value the fast path would not pack exactly as cantools
does (out of a signal's range, not finite, too large for its type) goes through cantools,
so that errors are the same either way.

Messages (direction, cmd id, signals)::

    Heartbeat               drive->host 0x01  Axis_Error u32, Axis_State u8,
                                              Procedure_Result u8, Trajectory_Done_Flag bit
    Estop                   host->drive 0x02  (no payload)
    RxSdo                   host->drive 0x04  Opcode u8 (0 read, 1 write), Endpoint_ID u16,
                                              Reserved u8, Value u32 (the raw bytes)
    TxSdo                   drive->host 0x05  Reserved0 u8, Endpoint_ID u16, Reserved1 u8,
                                              Value u32 (the raw bytes)
    Set_Axis_State          host->drive 0x07  Axis_Requested_State u32
    Get_Encoder_Estimates   drive->host 0x09  Pos_Estimate f32 [rev], Vel_Estimate f32 [rev/s]
    Set_Controller_Mode     host->drive 0x0B  Control_Mode u32, Input_Mode u32
    Set_Input_Pos           host->drive 0x0C  Input_Pos f32 [rev], Vel_FF i16 x 0.001 [rev/s],
                                              Torque_FF i16 x 0.001 [Nm]
    Set_Input_Vel           host->drive 0x0D  Input_Vel f32 [rev/s], Input_Torque_FF f32 [Nm]
    Clear_Errors            host->drive 0x18  Identify u8
"""

from __future__ import annotations

import copy
import enum
import functools
import math
import struct
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import can
import cantools
from cantools.database.can import Database
from cantools.database.can import Message as DbcMessage

from mpc4wis.errors import ConfigurationError, Mpc4wisError

__all__ = [
    "DBC_FILENAME",
    "HOST_TO_DRIVE",
    "AxisError",
    "AxisState",
    "Cmd",
    "Codec",
    "ControlMode",
    "DecodedFrame",
    "FrameError",
    "InputMode",
    "MalformedFrameError",
    "UnknownFrameError",
    "arbitration_id",
    "load_database",
    "node_database",
    "split_arbitration_id",
    "write_node_dbc",
]

DBC_FILENAME = "odrive_cansimple.dbc"
_CMD_BITS = 5
_CMD_MASK = (1 << _CMD_BITS) - 1
_MAX_NODE = 0x3F


class Cmd(enum.IntEnum):
    """Command ids of the protocol (the low 5 bits of an arbitration id)."""

    HEARTBEAT = 0x01
    ESTOP = 0x02
    RX_SDO = 0x04
    TX_SDO = 0x05
    SET_AXIS_STATE = 0x07
    GET_ENCODER_ESTIMATES = 0x09
    SET_CONTROLLER_MODE = 0x0B
    SET_INPUT_POS = 0x0C
    SET_INPUT_VEL = 0x0D
    CLEAR_ERRORS = 0x18


# plain ints for the set-point path: an IntEnum in ``<<`` / ``|`` costs a method call
_SET_INPUT_POS = int(Cmd.SET_INPUT_POS)
_SET_INPUT_VEL = int(Cmd.SET_INPUT_VEL)

#: Commands sent by the host to the drives (everything else is sent by the drives).
HOST_TO_DRIVE = frozenset(
    {
        Cmd.ESTOP,
        Cmd.RX_SDO,
        Cmd.SET_AXIS_STATE,
        Cmd.SET_CONTROLLER_MODE,
        Cmd.SET_INPUT_POS,
        Cmd.SET_INPUT_VEL,
        Cmd.CLEAR_ERRORS,
    }
)

_MESSAGE_NAMES = {
    Cmd.HEARTBEAT: "Heartbeat",
    Cmd.ESTOP: "Estop",
    Cmd.RX_SDO: "RxSdo",
    Cmd.TX_SDO: "TxSdo",
    Cmd.SET_AXIS_STATE: "Set_Axis_State",
    Cmd.GET_ENCODER_ESTIMATES: "Get_Encoder_Estimates",
    Cmd.SET_CONTROLLER_MODE: "Set_Controller_Mode",
    Cmd.SET_INPUT_POS: "Set_Input_Pos",
    Cmd.SET_INPUT_VEL: "Set_Input_Vel",
    Cmd.CLEAR_ERRORS: "Clear_Errors",
}


class AxisState(enum.IntEnum):
    """Axis states (ODrive ``AxisState`` codes)."""

    UNDEFINED = 0
    IDLE = 1
    STARTUP_SEQUENCE = 2
    FULL_CALIBRATION_SEQUENCE = 3
    MOTOR_CALIBRATION = 4
    ENCODER_INDEX_SEARCH = 6
    ENCODER_OFFSET_CALIBRATION = 7
    CLOSED_LOOP_CONTROL = 8


class ControlMode(enum.IntEnum):
    """Controller modes (ODrive ``ControlMode`` codes)."""

    VOLTAGE_CONTROL = 0
    TORQUE_CONTROL = 1
    VELOCITY_CONTROL = 2
    POSITION_CONTROL = 3


class InputMode(enum.IntEnum):
    """Input filters (ODrive ``InputMode`` codes)."""

    INACTIVE = 0
    PASSTHROUGH = 1
    VEL_RAMP = 2
    POS_FILTER = 3


class AxisError(enum.IntFlag):
    """Axis error bits reported in ``Heartbeat.Axis_Error`` (modelled on ODrive 0.6)."""

    NONE = 0
    INITIALIZING = 0x1
    SYSTEM_LEVEL = 0x2
    TIMING_ERROR = 0x4
    MISSING_ESTIMATE = 0x8
    BAD_CONFIG = 0x10
    DRV_FAULT = 0x20
    MISSING_INPUT = 0x40
    DC_BUS_OVER_VOLTAGE = 0x100
    DC_BUS_UNDER_VOLTAGE = 0x200
    DC_BUS_OVER_CURRENT = 0x400
    CURRENT_LIMIT_VIOLATION = 0x1000
    MOTOR_OVER_TEMP = 0x2000
    INVERTER_OVER_TEMP = 0x4000
    VELOCITY_LIMIT_VIOLATION = 0x8000
    POSITION_LIMIT_VIOLATION = 0x10000
    WATCHDOG_TIMER_EXPIRED = 0x1000000
    ESTOP_REQUESTED = 0x2000000
    SPINOUT_DETECTED = 0x4000000


class FrameError(Mpc4wisError):
    """A received frame that the codec cannot use (counted and ignored by its callers)."""


class UnknownFrameError(FrameError):
    """A frame whose id is not part of the protocol (or an extended / remote frame)."""


class MalformedFrameError(FrameError):
    """A frame of a known command whose payload has the wrong length or bad values."""


@dataclass(frozen=True)
class DecodedFrame:
    """A decoded protocol frame.

    Attributes
    ----------
    node_id
        Node id of the axis (sender or addressee).
    cmd
        Command id.
    signals
        Signal values (scaled, choices as integers).
    timestamp
        The python-can timestamp of the frame in [s].
    """

    node_id: int
    cmd: Cmd
    signals: Mapping[str, float]
    timestamp: float


def arbitration_id(node_id: int, cmd: int) -> int:
    """Return the 11-bit arbitration id ``node_id << 5 | cmd``."""
    if not 0 <= node_id <= _MAX_NODE:
        raise ConfigurationError(f"node_id: {node_id} is outside 0..{_MAX_NODE}")
    if not 0 <= cmd <= _CMD_MASK:
        raise ConfigurationError(f"cmd: {cmd} is outside 0..{_CMD_MASK}")
    return (node_id << _CMD_BITS) | cmd


def split_arbitration_id(arb_id: int) -> tuple[int, int]:
    """Return ``(node_id, cmd)`` of an 11-bit arbitration id."""
    return arb_id >> _CMD_BITS, arb_id & _CMD_MASK


@functools.cache
def load_database() -> Database:
    """Return the shipped generic database (parsed once, cached)."""
    text = resources.files("mpc4wis.can").joinpath(DBC_FILENAME).read_text(encoding="utf-8")
    db = cantools.database.load_string(text, database_format="dbc")
    if not isinstance(db, Database):  # pragma: no cover - the file is a DBC
        raise ConfigurationError(f"{DBC_FILENAME}: not a CAN database")
    return db


def node_database(node_ids: Iterable[int], base: Database | None = None) -> Database:
    """Return a database with one message per (node, command), named ``Axis<node>_<name>``.

    Parameters
    ----------
    node_ids
        The configured node ids.
    base
        The generic database (default: :func:`load_database`).
    """
    base = load_database() if base is None else base
    messages: list[DbcMessage] = []
    for node in sorted(set(node_ids)):
        for generic in base.messages:
            msg = copy.deepcopy(generic)
            msg.frame_id = arbitration_id(node, generic.frame_id)
            msg.name = f"Axis{node}_{generic.name}"
            messages.append(msg)
    return Database(messages=messages, nodes=base.nodes, version=base.version)


def write_node_dbc(path: str | Path, node_ids: Iterable[int]) -> Path:
    """Write :func:`node_database` as a DBC file and return its path."""
    path = Path(path)
    path.write_text(node_database(node_ids).as_dbc_string(), encoding="utf-8")
    return path


#: The set-point signals packed with a struct, in the order their encoders take values.
_FAST_SIGNALS: dict[Cmd, tuple[str, ...]] = {
    Cmd.SET_INPUT_POS: ("Input_Pos", "Vel_FF", "Torque_FF"),
    Cmd.SET_INPUT_VEL: ("Input_Vel", "Input_Torque_FF"),
}
_INT_CODES = {8: "b", 16: "h", 32: "i", 64: "q"}
_FLOAT_CODES = {32: "f", 64: "d"}
#: The largest finite float: a range within +-it refuses NaN and inf in one comparison.
_LARGEST = sys.float_info.max

#: (lowest value, highest value, scale, offset, integer raw) of one packed signal
_Field = tuple[float, float, float, float, bool]


class _FastEncoder:
    """Pack the signals of one message with a precompiled :class:`struct.Struct`.

    Built by :func:`_fast_encoder` from the message's signals in the database.

    Parameters
    ----------
    layout
        The struct of the whole payload (pad bytes where no signal is).
    fields
        Per value: the range cantools accepts with ``strict=True`` (its tolerance
        included), the signal's scale and offset, and whether the raw value is an integer.
    """

    __slots__ = ("_fields", "_struct")

    def __init__(self, layout: struct.Struct, fields: tuple[_Field, ...]) -> None:
        self._struct = layout
        self._fields = fields

    def pack(self, values: Sequence[float]) -> bytes | None:
        """Return the payload of ``values``, or None when cantools must decide.

        None for a value that is not finite, outside its signal's range or too large for
        its type: the caller encodes those with cantools, which raises what it raises.
        """
        raw: list[float] = []
        for value, (low, high, scale, offset, integer) in zip(values, self._fields, strict=True):
            if not low <= value <= high:  # finite bounds: False for NaN and inf as well
                return None
            # the arithmetic of cantools' numeric_scaled_to_raw, so the raw values match
            scaled = (value - offset) / scale
            raw.append(round(scaled) if integer else scaled)
        try:
            return self._struct.pack(*raw)
        except (struct.error, OverflowError):
            return None


def _fast_encoder(msg: DbcMessage, names: tuple[str, ...]) -> _FastEncoder | str:
    """Return a struct encoder of ``msg`` taking ``names`` in order, or why there is none.

    The layout comes from the database: every signal must be whole bytes at a byte
    boundary (one byte order for all), an integer of 8/16/32/64 bits or a float of 32/64
    bits (``SIG_VALTYPE_``), without value choices, with ``names`` in the order of their
    bytes. The encoder is then checked against cantools on sample values.
    """
    if msg.is_container or msg.is_multiplexed():
        return "a container or multiplexed message"
    signals = {sig.name: sig for sig in msg.signals}
    if sorted(signals) != sorted(names):
        return f"signals {sorted(signals)}, expected {sorted(names)}"
    orders = {sig.byte_order for sig in msg.signals}
    if len(orders) != 1:
        return "signals of both byte orders"
    big = orders == {"big_endian"}
    parts = [">" if big else "<"]
    fields: list[_Field] = []
    position = 0  # the first byte not yet laid out
    for name in names:
        sig = signals[name]
        # a big-endian (Motorola) start bit is the most significant bit: bit 7 of a byte
        if sig.start % 8 != (7 if big else 0) or sig.length % 8:
            return f"{name}: not whole bytes at a byte boundary"
        first = sig.start // 8
        if first < position:
            return f"{name}: overlaps or precedes the signal before it"
        code = (_FLOAT_CODES if sig.is_float else _INT_CODES).get(sig.length)
        if code is None:
            kind = "float" if sig.is_float else "integer"
            return f"{name}: a {sig.length}-bit {kind} has no struct code"
        if not (sig.is_float or sig.is_signed):
            code = code.upper()
        if sig.conversion.choices:
            return f"{name}: has value choices"
        scale, offset = sig.conversion.scale, sig.conversion.offset
        if scale == 0 or (not sig.is_float and isinstance(scale, int) and scale != 1):
            # cantools divides an integer scale exactly (divmod): not this arithmetic
            return f"{name}: scale {scale!r}"
        tolerance = abs(scale) * 1e-6  # cantools' slack on the range in strict mode
        low = -_LARGEST if sig.minimum is None else max(sig.minimum - tolerance, -_LARGEST)
        high = _LARGEST if sig.maximum is None else min(sig.maximum + tolerance, _LARGEST)
        parts.append("x" * (first - position) + code)
        position = first + sig.length // 8
        fields.append((low, high, scale, offset, not sig.is_float))
    if position > msg.length:
        return f"signals end after byte {msg.length}"
    parts.append("x" * (msg.length - position))
    encoder = _FastEncoder(struct.Struct("".join(parts)), tuple(fields))
    # derived, not assumed: the bytes must be cantools' bytes before the loop uses them
    checked = 0
    for sample in _samples(fields):
        data = encoder.pack(sample)
        if data is None:
            continue
        try:
            expected = msg.encode(
                dict(zip(names, sample, strict=True)), scaling=True, padding=False, strict=True
            )
        except Exception as exc:
            return f"cantools refused the sample {sample}: {exc}"
        if data != expected:
            return f"the struct packs {sample} as {data.hex()}, cantools as {expected.hex()}"
        checked += 1
    if not checked:
        return "no sample value to check the layout with"
    return encoder


def _samples(fields: Sequence[_Field]) -> list[tuple[float, ...]]:
    """Return value tuples on the signals' grids (a few steps from the offset, in range)."""
    steps = (0.0, 3.0, -5.0, 1234.0, -32000.0)
    columns = []
    for low, high, scale, offset, _integer in fields:
        values = [offset + k * scale for k in steps]
        columns.append([v for v in values if low <= v <= high] or [offset])
    depth = max(len(c) for c in columns)
    return [tuple(c[k % len(c)] for c in columns) for k in range(depth)]


class Codec:
    """Encode and decode protocol frames with the generic database.

    Parameters
    ----------
    database
        A database with one message per command id (default: the shipped DBC).
    """

    def __init__(self, database: Database | None = None) -> None:
        self.database = load_database() if database is None else database
        self._by_cmd: dict[int, DbcMessage] = {}
        for cmd, name in _MESSAGE_NAMES.items():
            try:
                msg = self.database.get_message_by_name(name)
            except KeyError as exc:
                raise ConfigurationError(
                    f"database: message {name!r} (cmd {cmd:#04x}) is missing; use the shipped "
                    f"{DBC_FILENAME}"
                ) from exc
            if msg.frame_id != int(cmd):
                raise ConfigurationError(
                    f"database: message {name!r} has frame id {msg.frame_id:#x}, expected the "
                    f"command id {int(cmd):#x} (node 0)"
                )
            self._by_cmd[int(cmd)] = msg
        #: Why a set-point message is encoded with cantools (empty: both use a struct).
        self.fast_path_problems: dict[Cmd, str] = {}
        fast: dict[Cmd, _FastEncoder | None] = {}
        for cmd, names in _FAST_SIGNALS.items():
            found = _fast_encoder(self._by_cmd[int(cmd)], names)
            if isinstance(found, str):
                self.fast_path_problems[cmd] = found
                fast[cmd] = None
            else:
                fast[cmd] = found
        self._fast_pos = fast[Cmd.SET_INPUT_POS]
        self._fast_vel = fast[Cmd.SET_INPUT_VEL]
        self._pos_length = self._by_cmd[int(Cmd.SET_INPUT_POS)].length
        self._vel_length = self._by_cmd[int(Cmd.SET_INPUT_VEL)].length
        # a read request is a constant per (node, endpoint): encoded by cantools once (the
        # loop's latency probe sends one to every axis ten times a second)
        self._reads: dict[tuple[int, int], tuple[int, bytes]] = {}

    def message(self, cmd: Cmd) -> DbcMessage:
        """Return the database message of ``cmd``."""
        return self._by_cmd[int(cmd)]

    # -- encoding ---------------------------------------------------------------------------
    def encode(
        self, node_id: int, cmd: Cmd, signals: Mapping[str, Any] | None = None
    ) -> can.Message:
        """Return the frame of ``cmd`` to or from ``node_id`` with the given signal values.

        Raises
        ------
        ConfigurationError
            When a signal is missing, out of range or not finite.
        """
        msg = self._by_cmd[int(cmd)]
        values = dict(signals or {})
        for key, value in values.items():
            if isinstance(value, float) and not math.isfinite(value):
                raise ConfigurationError(
                    f"{msg.name}.{key}: value {value!r} is not finite; never send NaN or inf"
                )
        try:
            data = msg.encode(values, scaling=True, padding=False, strict=True)
        except (cantools.database.EncodeError, KeyError, ValueError) as exc:
            raise ConfigurationError(f"{msg.name} for node {node_id}: {exc}") from exc
        return can.Message(
            arbitration_id=arbitration_id(node_id, int(cmd)),
            is_extended_id=False,
            data=data,
            dlc=msg.length,
        )

    def heartbeat(
        self,
        node_id: int,
        axis_error: int,
        axis_state: int,
        procedure_result: int = 0,
        trajectory_done: bool = True,
    ) -> can.Message:
        """Return a ``Heartbeat`` frame."""
        return self.encode(
            node_id,
            Cmd.HEARTBEAT,
            {
                "Axis_Error": int(axis_error),
                "Axis_State": int(axis_state),
                "Procedure_Result": int(procedure_result),
                "Trajectory_Done_Flag": int(bool(trajectory_done)),
            },
        )

    def estop(self, node_id: int) -> can.Message:
        """Return an ``Estop`` frame."""
        return self.encode(node_id, Cmd.ESTOP)

    def set_axis_state(self, node_id: int, state: AxisState) -> can.Message:
        """Return a ``Set_Axis_State`` frame."""
        return self.encode(node_id, Cmd.SET_AXIS_STATE, {"Axis_Requested_State": int(state)})

    def encoder_estimates(
        self, node_id: int, position_rev: float, velocity_rev_s: float
    ) -> can.Message:
        """Return a ``Get_Encoder_Estimates`` frame."""
        return self.encode(
            node_id,
            Cmd.GET_ENCODER_ESTIMATES,
            {"Pos_Estimate": float(position_rev), "Vel_Estimate": float(velocity_rev_s)},
        )

    def set_controller_mode(
        self, node_id: int, control_mode: ControlMode, input_mode: InputMode
    ) -> can.Message:
        """Return a ``Set_Controller_Mode`` frame."""
        return self.encode(
            node_id,
            Cmd.SET_CONTROLLER_MODE,
            {"Control_Mode": int(control_mode), "Input_Mode": int(input_mode)},
        )

    def set_input_pos(
        self,
        node_id: int,
        position_rev: float,
        velocity_ff_rev_s: float = 0.0,
        torque_ff_nm: float = 0.0,
    ) -> can.Message:
        """Return a ``Set_Input_Pos`` frame (feed-forwards are clipped to their int16 range)."""
        values = (float(position_rev), _clip_ff(velocity_ff_rev_s), _clip_ff(torque_ff_nm))
        data = None if self._fast_pos is None else self._fast_pos.pack(values)
        if data is None:
            return self._encode_values(node_id, Cmd.SET_INPUT_POS, values)
        return can.Message(
            arbitration_id=arbitration_id(node_id, _SET_INPUT_POS),
            is_extended_id=False,
            data=data,
            dlc=self._pos_length,
        )

    def set_input_vel(
        self, node_id: int, velocity_rev_s: float, torque_ff_nm: float = 0.0
    ) -> can.Message:
        """Return a ``Set_Input_Vel`` frame."""
        values = (float(velocity_rev_s), float(torque_ff_nm))
        data = None if self._fast_vel is None else self._fast_vel.pack(values)
        if data is None:
            return self._encode_values(node_id, Cmd.SET_INPUT_VEL, values)
        return can.Message(
            arbitration_id=arbitration_id(node_id, _SET_INPUT_VEL),
            is_extended_id=False,
            data=data,
            dlc=self._vel_length,
        )

    def _encode_values(self, node_id: int, cmd: Cmd, values: tuple[float, ...]) -> can.Message:
        """Encode a set-point with cantools (no struct, or values cantools must judge)."""
        return self.encode(node_id, cmd, dict(zip(_FAST_SIGNALS[cmd], values, strict=True)))

    def read_endpoint(self, node_id: int, endpoint_id: int) -> can.Message:
        """Return an ``RxSdo`` read request (4 bytes, as ODrive's own tools send it)."""
        key = (int(node_id), int(endpoint_id))
        known = self._reads.get(key)
        if known is None:
            frame = self.encode(
                node_id,
                Cmd.RX_SDO,
                {"Opcode": 0, "Endpoint_ID": key[1], "Reserved": 0, "Value": 0},
            )
            known = self._reads[key] = (frame.arbitration_id, bytes(frame.data[:4]))
        return can.Message(arbitration_id=known[0], is_extended_id=False, data=known[1], dlc=4)

    def write_endpoint(self, node_id: int, endpoint_id: int, raw: int) -> can.Message:
        """Return an ``RxSdo`` write of the raw 32-bit value ``raw``."""
        return self.encode(
            node_id,
            Cmd.RX_SDO,
            {"Opcode": 1, "Endpoint_ID": int(endpoint_id), "Reserved": 0, "Value": int(raw)},
        )

    def endpoint_value(self, node_id: int, endpoint_id: int, raw: int) -> can.Message:
        """Return a ``TxSdo`` answer carrying the raw 32-bit value ``raw``."""
        return self.encode(
            node_id,
            Cmd.TX_SDO,
            {"Reserved0": 0, "Endpoint_ID": int(endpoint_id), "Reserved1": 0, "Value": int(raw)},
        )

    def clear_errors(self, node_id: int, identify: bool = False) -> can.Message:
        """Return a ``Clear_Errors`` frame."""
        return self.encode(node_id, Cmd.CLEAR_ERRORS, {"Identify": int(identify)})

    # -- decoding ---------------------------------------------------------------------------
    def decode(self, frame: can.Message) -> DecodedFrame:
        """Decode a received frame.

        Raises
        ------
        UnknownFrameError
            For an extended, remote, FD or error frame, or an id outside the protocol.
        MalformedFrameError
            For a known command with the wrong length or a non-finite float.
        """
        if frame.is_error_frame:
            raise UnknownFrameError("error frame")
        if frame.is_extended_id or frame.is_remote_frame or frame.is_fd:
            raise UnknownFrameError(
                f"frame {frame.arbitration_id:#x}: extended, remote or FD frames are not used"
            )
        node_id, cmd = split_arbitration_id(frame.arbitration_id)
        msg = self._by_cmd.get(cmd)
        if msg is None:
            raise UnknownFrameError(f"frame {frame.arbitration_id:#x}: unknown command {cmd:#x}")
        data = bytes(frame.data)
        if cmd == Cmd.RX_SDO and len(data) == 4:
            data += bytes(4)  # a read request may stop after the endpoint id
        if len(data) != msg.length:
            raise MalformedFrameError(
                f"{msg.name} from node {node_id}: {len(data)} data bytes, expected {msg.length}"
            )
        try:
            values = msg.decode(data, decode_choices=False, scaling=True)
        except cantools.database.DecodeError as exc:  # pragma: no cover - length checked
            raise MalformedFrameError(f"{msg.name} from node {node_id}: {exc}") from exc
        if not isinstance(values, dict):  # pragma: no cover - no containers in the DBC
            raise MalformedFrameError(f"{msg.name} from node {node_id}: not a plain message")
        signals: dict[str, float] = {}
        for key, value in values.items():
            if not isinstance(value, int | float):  # pragma: no cover - no choices, no mux
                raise MalformedFrameError(f"{msg.name}.{key}: unexpected value {value!r}")
            if isinstance(value, float) and not math.isfinite(value):
                raise MalformedFrameError(
                    f"{msg.name} from node {node_id}: {key} is {value!r}, not a finite number"
                )
            signals[key] = value
        return DecodedFrame(node_id, Cmd(cmd), signals, float(frame.timestamp))


def _clip_ff(value: float) -> float:
    """Clip a feed-forward to the int16 x 0.001 range of ``Set_Input_Pos``."""
    if value == 0.0:  # the usual feed-forward: skip the rounding (-0.0 packs as 0.0 does)
        return 0.0
    if not math.isfinite(value):
        raise ConfigurationError(f"feed-forward {value!r} is not finite")
    return max(-32.768, min(32.767, round(float(value), 3)))
