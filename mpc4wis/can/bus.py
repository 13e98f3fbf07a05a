"""Open a python-can bus by interface name, with this package's safe defaults.

``udp_multicast`` is held to one network interface, the loopback one unless another is
named (:class:`InterfaceMulticastBus`); ``socketcan`` checks that the device exists before
python-can opens it.
"""

from __future__ import annotations

import errno
import ipaddress
import queue
import socket
import struct
import sys
import time
from pathlib import Path
from typing import Any

import can
from can.interfaces.udp_multicast.bus import GeneralPurposeUdpMulticastBus, UdpMulticastBus
from can.interfaces.virtual import VirtualBus

from mpc4wis.errors import BusFaultError, ConfigurationError

__all__ = [
    "DEFAULT_MULTICAST_GROUP",
    "DEFAULT_MULTICAST_INTERFACE",
    "DEFAULT_MULTICAST_PORT",
    "INTERFACES",
    "InterfaceMulticastBus",
    "LeanVirtualBus",
    "frame_copy",
    "open_bus",
    "open_virtual",
]

#: Interfaces the commands accept.
INTERFACES = ("virtual", "udp_multicast", "socketcan")
#: IPv4 local-scope multicast group (239.255/16). IPv4, because Linux routes IPv6
#: multicast on the loopback interface only after an administrator adds a route.
DEFAULT_MULTICAST_GROUP = "239.255.43.117"
#: UDP port of the multicast bus.
DEFAULT_MULTICAST_PORT = 43117
#: The only interface the multicast bus uses unless another is named.
DEFAULT_MULTICAST_INTERFACE = "lo"

# Linux option numbers the socket module does not export (<linux/in.h>, <linux/in6.h>).
# Off, they make a socket receive only the groups it joined on the interface a datagram
# came in on, not those another socket of the host joined elsewhere.
_IP_MULTICAST_ALL = 49
_IPV6_MULTICAST_ALL = 29
# python-can reads the receive time from this ancillary message (<asm/socket.h>).
_SO_TIMESTAMPNS = 35


def _is_loopback_interface(name: str) -> bool:
    flags = Path("/sys/class/net", name, "flags")
    if flags.exists():
        return bool(int(flags.read_text(), 16) & 0x8)  # IFF_LOOPBACK
    return name.startswith("lo")


class _InterfaceSocket(GeneralPurposeUdpMulticastBus):
    """python-can's multicast socket, bound to the group on one interface.

    python-can binds ``[::]:port`` on every interface and joins the group where the
    routing table says, so any unicast datagram to that port from the network is decoded
    as a frame. This socket instead binds the group address itself (only datagrams sent
    to the group match), joins, sends and receives on ``interface`` alone
    (``SO_BINDTODEVICE``, ``IP_MULTICAST_IF``, ``IP_MULTICAST_ALL`` off) and, on the
    loopback interface, sends with TTL / hop limit 0: the kernel delivers the local copy
    and drops the datagram before any device.
    """

    def __init__(self, group: str, port: int, interface: str) -> None:
        try:
            self.ifindex = socket.if_nametoindex(interface)
        except OSError as exc:
            raise can.CanInitializationError(f"no network interface {interface!r}") from exc
        self.interface = interface
        hop_limit = 0 if _is_loopback_interface(interface) else 1
        super().__init__(group, port, hop_limit)

    def _create_socket(self, address_family: socket.AddressFamily) -> socket.socket:
        sock = socket.socket(address_family, socket.SOCK_DGRAM)
        try:
            self._configure(sock, address_family)
            self._check_route(address_family)
        except OSError as exc:
            sock.close()
            # Not an OSError: python-can would log it and report only "could not connect".
            raise can.CanInitializationError(
                f"group {self.group} on {self.interface}: {exc}"
            ) from exc
        return sock

    def _configure(self, sock: socket.socket, family: socket.AddressFamily) -> None:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if hasattr(socket, "SO_REUSEPORT"):  # both processes of the bus bind group:port
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        if hasattr(socket, "SO_BINDTODEVICE"):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_BINDTODEVICE, self.interface.encode())
        group = socket.inet_pton(family, self.group)
        if family == socket.AF_INET6:
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, self.hop_limit)
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_IF, self.ifindex)
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_LOOP, 1)
            if sys.platform.startswith("linux"):
                sock.setsockopt(socket.IPPROTO_IPV6, _IPV6_MULTICAST_ALL, 0)
            sock.bind((self.group, self.port, 0, self.ifindex))
            request = group + struct.pack("@I", self.ifindex)
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_JOIN_GROUP, request)
        else:
            # struct ip_mreqn: group, local address (any), interface index.
            mreqn = group + socket.inet_aton("0.0.0.0") + struct.pack("@i", self.ifindex)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, self.hop_limit)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, mreqn)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            if sys.platform.startswith("linux"):
                sock.setsockopt(socket.IPPROTO_IP, _IP_MULTICAST_ALL, 0)
            sock.bind((self.group, self.port))
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreqn)
        try:
            sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
            self.timestamp_nanosecond = True
        except OSError as exc:  # not on macOS: python-can then asks the kernel per frame
            if exc.errno not in (errno.ENOPROTOOPT, errno.EINVAL):
                raise

    def _check_route(self, family: socket.AddressFamily) -> None:
        """Fail now rather than at the first frame when the group has no route here.

        ``connect`` on a UDP socket only looks the route up; nothing is sent.
        """
        with socket.socket(family, socket.SOCK_DGRAM) as probe:
            if hasattr(socket, "SO_BINDTODEVICE"):
                probe.setsockopt(
                    socket.SOL_SOCKET, socket.SO_BINDTODEVICE, self.interface.encode()
                )
            if family == socket.AF_INET6:
                probe.connect((self.group, self.port, 0, self.ifindex))
            else:
                probe.connect((self.group, self.port))


class InterfaceMulticastBus(UdpMulticastBus):
    """python-can's ``udp_multicast`` bus (same wire format) held to one interface.

    Parameters
    ----------
    channel
        Multicast group: IPv4 (``239.0.0.0/8`` stays on the site) or IPv6 (``ff00::/8``;
        on the loopback interface only where a multicast route to ``lo`` exists).
    port
        UDP port.
    interface
        Network interface that sends and receives the frames. On the loopback interface
        (default) TTL / hop limit 0 keep every datagram on this machine; on another one,
        TTL 1 reaches the hosts on that link and no further.
    fd
        Accept CAN FD frames.
    **kwargs
        Passed to :class:`can.BusABC` (e.g. ``can_filters``).
    """

    def __init__(
        self,
        channel: str = DEFAULT_MULTICAST_GROUP,
        port: int = DEFAULT_MULTICAST_PORT,
        interface: str = DEFAULT_MULTICAST_INTERFACE,
        fd: bool = False,
        **kwargs: Any,
    ) -> None:
        # Not UdpMulticastBus.__init__: it would open python-can's every-interface socket.
        can.BusABC.__init__(self, channel, **kwargs)
        self._multicast = _InterfaceSocket(channel, port, interface)
        self._can_protocol = can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20

    @property
    def local_address(self) -> tuple[Any, ...]:
        """The socket's bound address, ``(host, port[, flowinfo, scope_id])``."""
        return tuple(self._multicast._socket.getsockname())


def _open_multicast(group: str, port: int, interface: str) -> InterfaceMulticastBus:
    try:
        ipaddress.ip_address(group)
    except ValueError as exc:
        raise ConfigurationError(
            f"--channel {group!r}: a multicast group is a numeric IPv4 or IPv6 address"
        ) from exc
    try:
        return InterfaceMulticastBus(group, port, interface)
    except (can.CanError, OSError) as exc:
        raise BusFaultError(
            f"--interface udp_multicast: cannot join group {group} port {port} on {interface} "
            f"({exc}); multicast may be blocked here (use --interface virtual), and an IPv6 "
            "group on lo needs a multicast route (use an IPv4 group such as the default "
            f"{DEFAULT_MULTICAST_GROUP})"
        ) from exc


def frame_copy(
    msg: can.Message,
    timestamp: float,
    *,
    is_rx: bool,
    channel: Any = None,
    data: bytes | bytearray | None = None,
) -> can.Message:
    """Return a new frame with ``msg``'s identifier and flags, made field by field.

    About a sixth of the time of ``copy.deepcopy``. The payload is ``data`` (default
    ``msg.data``): a ``bytearray`` is shared, ``bytes`` become a new ``bytearray``.
    """
    return can.Message(
        timestamp=timestamp,
        arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id,
        is_remote_frame=msg.is_remote_frame,
        is_error_frame=msg.is_error_frame,
        channel=channel,
        dlc=msg.dlc,
        data=msg.data if data is None else data,
        is_fd=msg.is_fd,
        is_rx=is_rx,
        bitrate_switch=msg.bitrate_switch,
        error_state_indicator=msg.error_state_indicator,
    )


class LeanVirtualBus(VirtualBus):
    """python-can's in-process ``virtual`` bus, each frame copied without ``deepcopy``.

    It joins the same channels as ``can.Bus(interface="virtual")`` and hands every other
    bus on the channel its own copy of a frame, stamped on sending, as that one does. Its
    copy is one :class:`can.Message` made field by field (about 1.3 us here against
    7.7 us for python-can's ``deepcopy``; in a cold 100 Hz cycle several times that, and
    the loop and the simulated drives send eight to sixteen frames a cycle).
    """

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send ``msg`` to every other bus on the channel (CanOperationError: a full queue)."""
        self._check_if_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        data = bytes(msg.data)
        all_sent = True
        for bus_queue in self.channel:
            if bus_queue is self.queue and not self.receive_own_messages:
                continue
            # bytes: every receiver gets a bytearray of its own
            copy = frame_copy(
                msg,
                timestamp,
                is_rx=bus_queue is not self.queue,
                channel=self.channel_id,
                data=data,
            )
            try:
                bus_queue.put(copy, block=True, timeout=timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:
            raise can.CanOperationError("Could not send message to one or more recipients")


def open_virtual(channel: str = "mpc4wis") -> LeanVirtualBus:
    """Open the in-process bus ``channel`` (:class:`LeanVirtualBus`; own frames not received)."""
    return LeanVirtualBus(channel=channel, receive_own_messages=False)


def open_bus(
    interface: str,
    channel: str | None,
    port: int = DEFAULT_MULTICAST_PORT,
    multicast_interface: str = DEFAULT_MULTICAST_INTERFACE,
) -> Any:
    """Open a python-can bus on ``interface`` (see :data:`INTERFACES`).

    Parameters
    ----------
    interface
        ``virtual``, ``udp_multicast`` or ``socketcan``.
    channel
        Virtual bus name, multicast group or SocketCAN device; None for the default.
    port
        UDP port of ``udp_multicast``.
    multicast_interface
        The network interface ``udp_multicast`` is held to (default the loopback one:
        nothing leaves or enters the machine).

    Raises
    ------
    ConfigurationError
        For an unknown interface or a group that is not an address.
    BusFaultError
        When the interface cannot be opened (e.g. ``can0`` does not exist or is down).
    """
    if interface == "virtual":
        return open_virtual(channel or "mpc4wis")
    if interface == "udp_multicast":
        return _open_multicast(channel or DEFAULT_MULTICAST_GROUP, port, multicast_interface)
    if interface == "socketcan":
        name = channel or "can0"
        if not sys.platform.startswith("linux"):
            raise BusFaultError("--interface socketcan: SocketCAN exists only on Linux")
        if not Path("/sys/class/net", name).exists():
            raise BusFaultError(
                f"--interface socketcan --channel {name}: no such network interface; connect "
                f"the adapter and bring it up, e.g. `ip link set {name} up type can bitrate "
                "1000000` (or `ip link add dev vcan0 type vcan` for a virtual one)"
            )
        try:
            return can.Bus(interface="socketcan", channel=name, receive_own_messages=False)
        except (can.CanError, OSError) as exc:
            raise BusFaultError(f"--interface socketcan --channel {name}: {exc}") from exc
    raise ConfigurationError(f"--interface: unknown {interface!r}; choose one of {INTERFACES}")
