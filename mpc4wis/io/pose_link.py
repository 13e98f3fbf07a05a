"""Pose fixes over UDP JSON datagrams, on loopback unless a remote address is allowed.

A datagram is one fix::

    {"age_s": 0.04, "pose": [x, y, yaw], "covariance": [c00, c01, ..., c22]}

``age_s`` [s] is how long before sending the pose was true: an age, not a stamp, crosses
hosts (or processes) whose clocks are not synchronised. The receiver stamps the fix
``now_s - age_s`` on its own clock (the transit time, microseconds on loopback, is not
counted). ``pose`` is in [m, m, rad], ``covariance`` the 3 x 3 matrix row by row in
[m², m², rad²].
"""

from __future__ import annotations

import ipaddress
import json
import math
import socket
from typing import Any

import numpy as np

from mpc4wis.errors import ConfigurationError, check_finite, check_integer
from mpc4wis.pose import PoseFix

__all__ = ["MAX_AGE_S", "UdpPosePublisher", "UdpPoseSource", "encode_fix", "parse_fix"]

#: A fix this old [s] or older is refused: a stalled localiser, or a wrong clock.
MAX_AGE_S = 10.0
#: Datagrams read per poll at most (a flood cannot hold the control loop).
_MAX_PER_POLL = 1024
#: Keys of a datagram.
_KEYS = {"age_s", "pose", "covariance"}


def _address(host: str, allow_remote: bool, what: str) -> socket.AddressFamily:
    """Return the socket family of ``host``, refusing a non-loopback one unless allowed."""
    try:
        address = ipaddress.ip_address(host)
    except ValueError as exc:
        raise ConfigurationError(f"host: {host!r} is not an IP address; use 127.0.0.1") from exc
    if not (address.is_loopback or allow_remote):
        raise ConfigurationError(
            f"host: {host} is not a loopback address; {what} 127.0.0.1 / ::1 unless "
            "another address is allowed explicitly (allow_remote=True)"
        )
    return socket.AF_INET6 if address.version == 6 else socket.AF_INET


def encode_fix(fix: PoseFix, now_s: float) -> bytes:
    """Return the datagram of ``fix`` sent at ``now_s`` [s] (not before its stamp)."""
    now = check_finite(now_s, "now_s")
    age = now - fix.stamp_s
    if age < 0.0:
        raise ConfigurationError(
            f"now_s: {now} is before the fix's stamp {fix.stamp_s}; a fix cannot be sent "
            "before it is true"
        )
    data = {
        "age_s": age,
        "pose": fix.pose.tolist(),
        "covariance": fix.covariance.reshape(-1).tolist(),
    }
    return json.dumps(data, allow_nan=False).encode("utf-8")


def _numbers(value: Any, count: int, key: str) -> list[float]:
    """Return ``value`` as ``count`` finite floats; JSON booleans and strings are not."""
    if not isinstance(value, list) or len(value) != count:
        raise ValueError(f"{key}: not a list of {count} numbers")
    out = []
    for x in value:
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
            raise ValueError(f"{key}: not finite numbers")
        out.append(float(x))
    return out


def parse_fix(payload: bytes, now_s: float) -> PoseFix:
    """Parse and validate one datagram received at ``now_s`` [s].

    Raises
    ------
    ValueError
        For anything but the three keys with finite numbers of the right counts, an age
        in ``[0, MAX_AGE_S)``, and a symmetric positive-semidefinite covariance.
    """
    try:
        data = json.loads(payload.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError("not UTF-8 JSON") from exc
    if not isinstance(data, dict) or set(data) != _KEYS:
        raise ValueError(f"not a JSON object of exactly the keys {sorted(_KEYS)}")
    (age,) = _numbers([data["age_s"]], 1, "age_s")
    if not 0.0 <= age < MAX_AGE_S:
        raise ValueError(f"age_s: {age} is not in [0, {MAX_AGE_S})")
    pose = _numbers(data["pose"], 3, "pose")
    cov = np.array(_numbers(data["covariance"], 9, "covariance")).reshape(3, 3)
    # PoseFix checks symmetry and semidefiniteness (a ConfigurationError is a ValueError)
    return PoseFix(now_s - age, np.array(pose), cov)


class UdpPosePublisher:
    """Send pose fixes as JSON datagrams to a UDP port (loopback only).

    Parameters
    ----------
    port
        Destination UDP port, 1 to 65535.
    host
        Destination address: a loopback address.

    A datagram the system refuses to send is dropped and counted in :attr:`failed`; a
    publisher in a control loop never raises for the network.
    """

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        family = _address(host, False, "poses are sent to")
        check_integer(port, "port", minimum=1)
        if port > 65535:
            raise ConfigurationError(f"port: must be at most 65535, got {port}")
        self._target = (host, port)
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self.sent = 0
        self.failed = 0

    def publish(self, fix: PoseFix, now_s: float) -> None:
        """Send ``fix`` with its age at ``now_s`` [s] on the sender's clock."""
        payload = encode_fix(fix, now_s)
        try:
            self._sock.sendto(payload, self._target)
        except OSError:
            self.failed += 1
            return
        self.sent += 1

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()

    def __enter__(self) -> UdpPosePublisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class UdpPoseSource:
    """Receive pose fixes as JSON datagrams on a UDP socket (a :class:`~mpc4wis.pose.PoseSource`).

    The socket does not block: :meth:`poll` drains what has arrived. Each datagram is
    stamped ``now_s - age_s`` and validated (see :func:`parse_fix`); a bad one is counted
    in :attr:`malformed`, its reason kept in :attr:`last_malformed`, and dropped.

    Parameters
    ----------
    port
        UDP port; 0 picks a free one (see :attr:`address`).
    host
        Address to bind: a loopback address unless ``allow_remote``.
    allow_remote
        Accept a non-loopback ``host`` (e.g. ``0.0.0.0``): any machine that reaches it
        can then move the robot's pose estimate.
    """

    def __init__(
        self, port: int = 0, host: str = "127.0.0.1", *, allow_remote: bool = False
    ) -> None:
        family = _address(host, allow_remote, "the pose socket listens on")
        check_integer(port, "port", minimum=0)
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        try:
            self._sock.bind((host, port))
        except OSError as exc:
            self._sock.close()
            raise ConfigurationError(f"port: cannot bind {host}:{port} ({exc})") from exc
        self.received = 0
        self.accepted = 0
        self.malformed = 0
        self.last_malformed: str | None = None

    @property
    def address(self) -> tuple[str, int]:
        """``(host, port)`` the socket listens on."""
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def poll(self, now_s: float) -> list[PoseFix]:
        """Return the valid fixes that arrived since the last poll, oldest stamp first."""
        now = check_finite(now_s, "now_s")
        if self._sock.fileno() < 0:
            return []
        out: list[PoseFix] = []
        for _ in range(_MAX_PER_POLL):
            try:
                payload = self._sock.recv(65535)
            except OSError:  # BlockingIOError: nothing left
                break
            self.received += 1
            try:
                out.append(parse_fix(payload, now))
            except ValueError as exc:
                self.malformed += 1
                self.last_malformed = str(exc)
        self.accepted += len(out)
        out.sort(key=lambda fix: fix.stamp_s)
        return out

    def stats(self) -> dict[str, int]:
        """Return the counters: datagrams received, fixes accepted, datagrams malformed."""
        return {"received": self.received, "accepted": self.accepted, "malformed": self.malformed}

    def close(self) -> None:
        """Close the socket; later polls return nothing."""
        self._sock.close()

    def __enter__(self) -> UdpPoseSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
