"""The generated ROS 2 message types: no drift from the generator, and ROS 2's exact bytes.

Each type is checked against rosbags' independent CDR implementation both ways: bytes
cyclonedds serialises decode in rosbags to the same fields, and bytes rosbags serialises
decode in cyclonedds to the same instance.
"""

import dataclasses
import os
import subprocess
import sys
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cyclonedds.idl import IdlStruct
from cyclonedds.idl._support import Endianness

from mpc4wis.ros2 import messages as m
from mpc4wis.ros2.definitions import DISCONTINUITY_EVENT, custom_msg_text, typestore

ROOT = Path(__file__).resolve().parent.parent
STORE = typestore()

_DTYPES = {
    "bool": np.bool_,
    "byte": np.uint8,
    "char": np.uint8,
    "int8": np.int8,
    "uint8": np.uint8,
    "int16": np.int16,
    "uint16": np.uint16,
    "int32": np.int32,
    "uint32": np.uint32,
    "int64": np.int64,
    "uint64": np.uint64,
    "float32": np.float32,
    "float64": np.float64,
}


def test_checked_in_messages_match_the_generator(tmp_path: Path) -> None:
    out = tmp_path / "messages.py"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "gen_ros2_messages.py"), "--output", str(out)],
        check=True,
        env=env,
        timeout=60,
    )
    checked_in = (ROOT / "mpc4wis" / "ros2" / "messages.py").read_text(encoding="utf-8")
    assert out.read_text(encoding="utf-8") == checked_in, (
        "mpc4wis/ros2/messages.py is out of date: run "
        "PYTHONPATH=. python scripts/gen_ros2_messages.py"
    )


def test_discontinuity_event_definition_is_package_data() -> None:
    assert custom_msg_text(DISCONTINUITY_EVENT) == (
        "std_msgs/Header header\nint32[] wheels\nint8[] from_branches\nint8[] to_branches\n"
        "geometry_msgs/Vector3 velocity\nstring cause\n"
    )


@pytest.mark.parametrize("ros_type", sorted(m.MESSAGE_TYPES))
def test_types_are_final_with_ros_dds_names(ros_type: str) -> None:
    cls = m.MESSAGE_TYPES[ros_type]
    pkg, _, name = ros_type.split("/")
    assert cls.__idl_typename__.replace(".", "::") == f"{pkg}::msg::dds_::{name}_"
    assert cls.__idl_annotations__.get("extensibility") == "final"
    fields = [f.name for f in dataclasses.fields(cls)]
    assert fields == [name for name, _ in STORE.fielddefs[ros_type][1]]


def test_header_bytes_are_ros2_xcdr1() -> None:
    msg = m.Header(stamp=m.Time(sec=5, nanosec=7), frame_id="odom")
    # encapsulation CDR_LE (00 01), options 00 00; sec, nanosec, string length 5, "odom\0"
    assert msg.serialize().hex() == "000100000500000007000000050000006f646f6d00"
    big = msg.serialize(endianness=Endianness.Big)
    assert big[:4] == b"\x00\x00\x00\x00"  # CDR_BE
    assert m.Header.deserialize(big) == msg


def test_float64_is_aligned_to_8_bytes_after_the_header() -> None:
    status = m.DiagnosticStatus(level=m.DiagnosticStatus.ERROR, name="x")
    raw = status.serialize()
    # level (1 byte) then name's length at offset 4 of the body: 3 bytes of padding
    assert raw[4:12] == bytes([2, 0, 0, 0, 2, 0, 0, 0])
    vec = m.PoseWithCovariance().serialize()
    assert len(vec) == 4 + 7 * 8 + 36 * 8


def test_constants_are_class_attributes() -> None:
    consts = {
        name: value
        for name, _, value in STORE.fielddefs["diagnostic_msgs/msg/DiagnosticStatus"][0]
    }
    assert consts == {"OK": 0, "WARN": 1, "ERROR": 2, "STALE": 3}
    for name, value in consts.items():
        assert getattr(m.DiagnosticStatus, name) == value


def test_quaternion_defaults_to_the_identity() -> None:
    assert m.Quaternion() == m.Quaternion(0.0, 0.0, 0.0, 1.0)


# -- populated instances of every type, compared with rosbags ------------------------------
def _value(base: str, rng: np.random.Generator) -> Any:
    if base == "string":
        return "frame_" + "é" * int(rng.integers(0, 3)) + str(int(rng.integers(0, 1000)))
    if base == "bool":
        return bool(rng.integers(0, 2))
    dtype = _DTYPES[base]
    if np.issubdtype(dtype, np.floating):
        return float(dtype(rng.normal(0.0, 100.0)))
    info = np.iinfo(dtype)
    return int(rng.integers(int(info.min), int(info.max), endpoint=True, dtype=np.int64))


def _populated(ros_type: str, rng: np.random.Generator) -> Any:
    """A cyclonedds instance of ``ros_type`` with every field set (sequences of 0..3)."""
    cls = m.MESSAGE_TYPES[ros_type]
    kwargs: dict[str, Any] = {}
    for name, (kind, rest) in STORE.fielddefs[ros_type][1]:
        kwargs[name] = _field_value(int(kind), rest, rng)
    return cls(**kwargs)


def _field_value(kind: int, rest: Any, rng: np.random.Generator) -> Any:
    if kind == 1:  # base
        return _value(rest[0], rng)
    if kind == 2:  # nested message
        return _populated(rest, rng)
    (inner_kind, inner), size = rest
    count = size if kind == 3 else int(rng.integers(0, 4))
    items = [_field_value(int(inner_kind), inner, rng) for _ in range(count)]
    if kind == 3 and inner_kind == 1 and inner[0] in ("byte", "char", "uint8"):
        return bytes(items)
    return items


def _compare(ours: Any, theirs: Any, ros_type: str, path: str = "") -> None:
    """Assert a cyclonedds instance and a rosbags message agree field by field."""
    for name, (kind, rest) in STORE.fielddefs[ros_type][1]:
        a, b = getattr(ours, name), getattr(theirs, name)
        where = f"{ros_type}{path}.{name}"
        if kind == 2:
            _compare(a, b, rest, f"{path}.{name}")
        elif kind in (3, 4) and rest[0][0] == 2:
            assert len(a) == len(b), where
            for i, (x, y) in enumerate(zip(a, b, strict=True)):
                _compare(x, y, rest[0][1], f"{path}.{name}[{i}]")
        elif kind in (3, 4) and rest[0][1][0] != "string":
            np.testing.assert_array_equal(np.asarray(list(a)), np.asarray(b), err_msg=where)
        elif kind == 1 and rest[0] == "byte":
            # rosbags reads a scalar byte as signed (int8); ROS 2's byte is an octet
            assert a == b % 256, where
        else:
            assert a == b, where


def _to_rosbags(ours: Any, ros_type: str) -> Any:
    """Build the rosbags message of a cyclonedds instance."""
    kwargs: dict[str, Any] = {}
    for name, (kind, rest) in STORE.fielddefs[ros_type][1]:
        value = getattr(ours, name)
        if kind == 2:
            value = _to_rosbags(value, rest)
        elif kind in (3, 4) and rest[0][0] == 2:
            value = [_to_rosbags(v, rest[0][1]) for v in value]
        elif kind in (3, 4) and rest[0][1][0] != "string":
            value = np.array(list(value), dtype=_DTYPES[rest[0][1][0]])
        elif kind == 1 and rest[0] == "byte":
            value = int(np.uint8(value).view(np.int8))  # rosbags packs a scalar byte signed
        kwargs[name] = value
    return STORE.types[ros_type](**kwargs)


@pytest.mark.parametrize("ros_type", sorted(m.MESSAGE_TYPES))
def test_cyclonedds_bytes_decode_in_rosbags(ros_type: str) -> None:
    rng = np.random.default_rng(zlib.crc32(ros_type.encode()))
    for _ in range(5):
        ours = _populated(ros_type, rng)
        raw = ours.serialize()
        assert raw[:4] == b"\x00\x01\x00\x00"
        _compare(ours, STORE.deserialize_cdr(raw, ros_type), ros_type)


@pytest.mark.parametrize("ros_type", sorted(m.MESSAGE_TYPES))
def test_rosbags_bytes_decode_in_cyclonedds(ros_type: str) -> None:
    rng = np.random.default_rng(7 + zlib.crc32(ros_type.encode()))
    cls: type[IdlStruct] = m.MESSAGE_TYPES[ros_type]
    for _ in range(5):
        ours = _populated(ros_type, rng)
        raw = bytes(STORE.serialize_cdr(_to_rosbags(ours, ros_type), ros_type))
        assert cls.deserialize(raw) == ours
        assert raw == ours.serialize()


def test_odometry_example_round_trips_through_rosbags() -> None:
    odom = m.Odometry(
        header=m.Header(m.Time(12, 500_000_000), "odom"),
        child_frame_id="base_link",
        pose=m.PoseWithCovariance(
            m.Pose(m.Point(1.0, 2.0, 0.0), m.Quaternion(0.0, 0.0, 0.6, 0.8)),
            [float(i) for i in range(36)],
        ),
        twist=m.TwistWithCovariance(m.Twist(m.Vector3(0.5, -0.1, 0.0), m.Vector3(z=0.2))),
    )
    theirs: Any = STORE.deserialize_cdr(odom.serialize(), "nav_msgs/msg/Odometry")
    assert theirs.header.frame_id == "odom" and theirs.child_frame_id == "base_link"
    assert theirs.header.stamp.nanosec == 500_000_000
    assert theirs.pose.covariance[35] == 35.0 and theirs.twist.twist.angular.z == 0.2
