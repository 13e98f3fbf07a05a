"""Open a python-can bus by interface name, with this package's safe defaults.

``udp_multicast`` uses an interface-local IPv6 group and hop limit 0, so nothing leaves
the machine; ``socketcan`` checks that the device exists before python-can opens it.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from mpc4wis.errors import BusFaultError, ConfigurationError

__all__ = ["DEFAULT_MULTICAST_GROUP", "DEFAULT_MULTICAST_PORT", "INTERFACES", "open_bus"]

#: Interfaces the commands accept.
INTERFACES = ("virtual", "udp_multicast", "socketcan")
#: Interface-local IPv6 multicast group (scope 1: never forwarded beyond this host).
DEFAULT_MULTICAST_GROUP = "ff11::7079:7468:6f6e:6465"
#: UDP port of the multicast bus.
DEFAULT_MULTICAST_PORT = 43117


def open_bus(interface: str, channel: str | None, port: int = DEFAULT_MULTICAST_PORT) -> Any:
    """Open a python-can bus on ``interface`` (see :data:`INTERFACES`).

    ``udp_multicast`` uses hop limit 0 so that no datagram leaves the machine.

    Raises
    ------
    ConfigurationError
        For an unknown interface.
    BusFaultError
        When the interface cannot be opened (e.g. ``can0`` does not exist or is down).
    """
    import can

    if interface == "virtual":
        return can.Bus(
            interface="virtual", channel=channel or "mpc4wis", receive_own_messages=False
        )
    if interface == "udp_multicast":
        group = channel or DEFAULT_MULTICAST_GROUP
        try:
            return can.Bus(
                interface="udp_multicast", channel=group, port=port, hop_limit=0, fd=False
            )
        except (can.CanError, OSError) as exc:
            raise BusFaultError(
                f"--interface udp_multicast: cannot join group {group} port {port} ({exc}); "
                "multicast on the loopback host may be blocked here, use --interface virtual"
            ) from exc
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
