"""Pose fixes over UDP JSON on loopback: round trip, malformed datagrams, remote hosts."""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Iterator

import numpy as np
import pytest

from mpc4wis.errors import ConfigurationError
from mpc4wis.io.pose_link import UdpPosePublisher, UdpPoseSource, encode_fix, parse_fix
from mpc4wis.pose import PoseFix, PoseSource

#: Against the wall clock (loops, threads, processes): run apart from parallel tests.
pytestmark = pytest.mark.realtime

COV = [[0.01, 0.001, 0.0], [0.001, 0.02, 0.0], [0.0, 0.0, 0.003]]


@pytest.fixture
def source() -> Iterator[UdpPoseSource]:
    with UdpPoseSource(0) as src:
        yield src


def _drain(src: UdpPoseSource, now_s: float, want: int) -> list[PoseFix]:
    """Poll until ``want`` datagrams arrived (loopback delivery takes microseconds)."""
    out: list[PoseFix] = []
    deadline = time.monotonic() + 2.0
    while src.received < want and time.monotonic() < deadline:
        out.extend(src.poll(now_s))
        time.sleep(0.001)
    return out + src.poll(now_s)


def test_round_trip_stamps_with_the_age(source: UdpPoseSource) -> None:
    assert isinstance(source, PoseSource)
    host, port = source.address
    assert host == "127.0.0.1" and port > 0
    fixes = [PoseFix(100.0 + 0.1 * k, [1.0 + k, -2.0, 3.0], COV) for k in range(3)]
    with UdpPosePublisher(port) as pub:
        for fix in reversed(fixes):  # sent newest first
            pub.publish(fix, now_s=100.25)  # the sender's clock
        assert pub.sent == 3
    got = _drain(source, now_s=7.0, want=3)  # the receiver's clock
    assert [f.stamp_s for f in got] == pytest.approx([6.75, 6.85, 6.95])  # oldest first
    for fix, back in zip(fixes, got, strict=True):
        np.testing.assert_allclose(back.pose, fix.pose)
        np.testing.assert_allclose(back.covariance, fix.covariance)
    assert source.stats() == {"received": 3, "accepted": 3, "malformed": 0}
    assert source.poll(7.1) == []


GOOD = {"age_s": 0.05, "pose": [1.0, 2.0, 0.5], "covariance": [x for row in COV for x in row]}
BAD = [
    b"not json",
    b"\xff\xfe",
    b"[1, 2, 3]",
    json.dumps({k: v for k, v in GOOD.items() if k != "age_s"}).encode(),
    json.dumps({**GOOD, "extra": 1}).encode(),
    json.dumps({**GOOD, "age_s": -0.01}).encode(),
    json.dumps({**GOOD, "age_s": 10.0}).encode(),
    json.dumps({**GOOD, "age_s": True}).encode(),
    json.dumps({**GOOD, "age_s": "0.05"}).encode(),
    json.dumps({**GOOD, "pose": [1.0, 2.0]}).encode(),
    json.dumps({**GOOD, "pose": [1.0, 2.0, "x"]}).encode(),
    json.dumps({**GOOD, "pose": "1,2,3"}).encode(),
    b'{"age_s": 0.05, "pose": [1.0, NaN, 0.5], "covariance": [1,0,0,0,1,0,0,0,1]}',
    b'{"age_s": Infinity, "pose": [1.0, 2, 0.5], "covariance": [1,0,0,0,1,0,0,0,1]}',
    json.dumps({**GOOD, "covariance": [1.0] * 8}).encode(),
    json.dumps({**GOOD, "covariance": [1, 0.5, 0, 0, 1, 0, 0, 0, 1]}).encode(),  # asymmetric
    json.dumps({**GOOD, "covariance": [1, 0, 0, 0, -1, 0, 0, 0, 1]}).encode(),  # not PSD
]


@pytest.mark.parametrize("payload", BAD)
def test_parse_fix_refuses(payload: bytes) -> None:
    with pytest.raises(ValueError):
        parse_fix(payload, 1.0)


def test_parse_fix_accepts_the_publishers_encoding() -> None:
    fix = PoseFix(2.0, [1.0, 2.0, 0.5], COV)
    back = parse_fix(encode_fix(fix, 2.5), 10.0)
    assert back.stamp_s == pytest.approx(9.5)
    np.testing.assert_array_equal(back.pose, fix.pose)
    assert parse_fix(json.dumps(GOOD).encode(), 1.0).stamp_s == pytest.approx(0.95)


def test_malformed_datagrams_are_counted_and_dropped(source: UdpPoseSource) -> None:
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for payload in [*BAD, json.dumps(GOOD).encode()]:
            tx.sendto(payload, source.address)
    finally:
        tx.close()
    got = _drain(source, now_s=3.0, want=len(BAD) + 1)
    assert len(got) == 1 and got[0].stamp_s == pytest.approx(2.95)
    assert source.stats() == {"received": len(BAD) + 1, "accepted": 1, "malformed": len(BAD)}
    assert source.last_malformed is not None


def test_remote_hosts_are_refused() -> None:
    with pytest.raises(ConfigurationError, match="loopback"):
        UdpPoseSource(0, "0.0.0.0")
    with pytest.raises(ConfigurationError, match="loopback"):
        UdpPosePublisher(5000, "192.0.2.1")
    with pytest.raises(ConfigurationError, match="host"):
        UdpPoseSource(0, "localhost")


def test_ipv6_loopback_works() -> None:
    try:
        src = UdpPoseSource(0, "::1")
    except ConfigurationError:
        pytest.skip("no IPv6 loopback on this machine")
    with src, UdpPosePublisher(src.address[1], "::1") as pub:
        pub.publish(PoseFix(1.0, [0.0, 0.0, 0.0], COV), 1.0)
        assert len(_drain(src, 5.0, want=1)) == 1


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ConfigurationError, match="port"):
        UdpPosePublisher(0)
    with pytest.raises(ConfigurationError, match="port"):
        UdpPosePublisher(70000)
    with pytest.raises(ConfigurationError, match="now_s"):
        encode_fix(PoseFix(2.0, [0.0, 0.0, 0.0], COV), 1.0)
    with UdpPoseSource(0) as src:
        with pytest.raises(ConfigurationError, match="now_s"):
            src.poll(float("nan"))
        with pytest.raises(ConfigurationError, match="port"):
            UdpPoseSource(src.address[1])  # taken
    assert src.poll(1.0) == []  # closed
