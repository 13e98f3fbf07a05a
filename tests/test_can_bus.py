"""The multicast bus: on the loopback interface only, and still a bus there."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from mpc4wis.can.bus import (
    DEFAULT_MULTICAST_GROUP,
    InterfaceMulticastBus,
    LeanVirtualBus,
    open_bus,
    open_virtual,
)
from mpc4wis.errors import BusFaultError, ConfigurationError

#: Against the wall clock (loops, threads, processes): run apart from parallel tests.
pytestmark = pytest.mark.realtime

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@pytest.fixture
def two_buses(port: int) -> Iterator[tuple[InterfaceMulticastBus, InterfaceMulticastBus]]:
    try:
        a = open_bus("udp_multicast", None, port)
    except BusFaultError as exc:
        pytest.skip(f"multicast on the loopback interface is not available here: {exc}")
    try:
        b = open_bus("udp_multicast", None, port)
        try:
            yield a, b
        finally:
            b.shutdown()
    finally:
        a.shutdown()


def _bound_in_proc_net_udp(port: int) -> list[str]:
    """Local addresses (hex, as the kernel lists them) of the UDP sockets on ``port``."""
    found = []
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        with open(table, encoding="ascii") as f:
            for row in f.read().splitlines()[1:]:
                host, hex_port = row.split()[1].split(":")
                if int(hex_port, 16) == port:
                    found.append(host)
    return found


def test_binds_the_group_on_lo_not_the_wildcard(two_buses, port: int) -> None:
    a, _ = two_buses
    assert a.local_address == (DEFAULT_MULTICAST_GROUP, port)
    sock = a._multicast._socket
    device = sock.getsockopt(socket.SOL_SOCKET, socket.SO_BINDTODEVICE, 16)
    assert device.rstrip(b"\0") == b"lo"
    group_hex = socket.inet_aton(DEFAULT_MULTICAST_GROUP)[::-1].hex().upper()  # host order
    assert _bound_in_proc_net_udp(port) == [group_hex, group_hex]  # no 00000000, no ::


def test_two_buses_exchange_a_frame_over_loopback(two_buses) -> None:
    a, b = two_buses
    sent = can.Message(arbitration_id=0x2D, data=b"\x01\x02\x03", is_extended_id=False)
    a.send(sent)
    got = b.recv(2.0)
    assert got is not None and got.arbitration_id == 0x2D and bytes(got.data) == b"\x01\x02\x03"


def test_bad_groups_and_interfaces_are_clean_errors(port: int) -> None:
    with pytest.raises(ConfigurationError, match="numeric"):
        open_bus("udp_multicast", "mcast.example", port)
    with pytest.raises(BusFaultError, match="no network interface 'nosuch0'"):
        open_bus("udp_multicast", None, port, multicast_interface="nosuch0")


# Runs as root of a private user and network namespace: a veth pair plays the LAN.
_NETNS_PROBE = """
import json, socket, struct, subprocess, sys, time
import can
from can.interfaces.udp_multicast.utils import pack_message
from mpc4wis.can.bus import DEFAULT_MULTICAST_GROUP as GROUP, open_bus

for cmd in ("ip link set lo up", "ip link add v0 type veth peer name v1",
            "ip addr add 198.51.100.1/24 dev v0", "ip link set v0 up", "ip link set v1 up",
            "ip route add default dev v0"):
    subprocess.run(cmd.split(), check=True)
port = int(sys.argv[1])
frame = pack_message(can.Message(arbitration_id=0x11, data=b"x", is_extended_id=False))
ours = open_bus("udp_multicast", None, port)
# python-can's own bus, as the control: it binds the wildcard and joins on v0.
stock = can.Bus(interface="udp_multicast", channel=GROUP, port=port + 1, hop_limit=0)
lan = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
# A multicast datagram out of v0 loops back *as received on v0*: the group from the LAN.
mreqn = socket.inet_aton(GROUP) + socket.inet_aton("0.0.0.0") + struct.pack(
    "@i", socket.if_nametoindex("v0"))
lan.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, mreqn)
lan.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
lan.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)

def seen(bus, dest):
    lan.sendto(frame, dest)
    return bus.recv(0.5) is not None

result = {
    "ours_unicast": seen(ours, ("198.51.100.1", port)),
    "stock_unicast": seen(stock, ("198.51.100.1", port + 1)),
    "ours_group_from_v0": seen(ours, (GROUP, port)),
    "stock_group_from_v0": seen(stock, (GROUP, port + 1)),
}
peer = open_bus("udp_multicast", None, port)
peer.send(can.Message(arbitration_id=0x12, data=b"y", is_extended_id=False))
result["ours_loopback"] = ours.recv(1.0) is not None
for s in (peer, ours, stock):
    s.shutdown()
lan.close()
print(json.dumps(result))
"""


def test_datagrams_from_another_interface_are_not_decoded(port: int) -> None:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        pytest.skip("needs unshare(1) and ip(8) for a private network namespace")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run(
        ["unshare", "-rn", sys.executable, "-c", _NETNS_PROBE, str(port)],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    if proc.returncode != 0 and "Traceback" not in proc.stderr:
        pytest.skip(f"no private network namespace with a veth pair here: {proc.stderr.strip()}")
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    # The control shows what the probe catches: python-can's bus decodes both.
    assert result["stock_unicast"] and result["stock_group_from_v0"], result
    assert not result["ours_unicast"] and not result["ours_group_from_v0"], result
    assert result["ours_loopback"], result


def _fields(msg: can.Message) -> tuple[object, ...]:
    return (
        msg.arbitration_id,
        msg.is_extended_id,
        msg.is_remote_frame,
        msg.is_error_frame,
        msg.channel,
        msg.dlc,
        bytes(msg.data),
        msg.is_fd,
        msg.is_rx,
        msg.bitrate_switch,
        msg.error_state_indicator,
    )


def test_the_lean_virtual_bus_delivers_what_python_cans_virtual_bus_does() -> None:
    channel = f"lean-{os.getpid()}"
    lean = open_virtual(channel)
    plain = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    other = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        assert isinstance(open_bus("virtual", channel), LeanVirtualBus)
        frame = can.Message(arbitration_id=0x2C, data=b"\x01\x02\x03", is_extended_id=False)
        lean.send(frame)
        mine, theirs = plain.recv(1.0), other.recv(1.0)
        assert mine is not None and theirs is not None and mine is not theirs
        plain.send(frame)  # python-can's own copy, for comparison
        reference = other.recv(1.0)
        assert reference is not None
        assert _fields(mine) == _fields(theirs) == _fields(reference)
        assert abs(mine.timestamp - reference.timestamp) < 1.0
        got = lean.recv(1.0)  # the plain bus's frame reaches the lean one too
        assert got is not None and _fields(got) == _fields(reference)
        assert lean.recv(0.05) is None  # its own frame did not come back
        mine.data[0] = 0xFF  # a receiver's copy is its own
        assert theirs.data[0] == 0x01 and frame.data[0] == 0x01
    finally:
        for bus in (lean, plain, other):
            bus.shutdown()
    with pytest.raises(can.CanOperationError, match="closed"):
        lean.send(can.Message(arbitration_id=1, data=b""))


def test_a_full_receiver_queue_is_an_error_of_the_lean_bus() -> None:
    channel = f"lean-full-{os.getpid()}"
    lean = open_virtual(channel)
    small = LeanVirtualBus(channel=channel, rx_queue_size=1)
    try:
        lean.send(can.Message(arbitration_id=1, data=b"\x00"))
        with pytest.raises(can.CanOperationError, match="one or more recipients"):
            lean.send(can.Message(arbitration_id=1, data=b"\x00"), timeout=0.01)
    finally:
        lean.shutdown()
        small.shutdown()
