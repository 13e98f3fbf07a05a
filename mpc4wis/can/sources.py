"""Velocity sources for a velocity mission of the stack: a scripted file, UDP/JSON.

Each is a :class:`mpc4wis.stack.VelocitySource`: called as ``source(t_s, pose, velocity)``
with the run time, the pose estimate ``(x, y, yaw)`` and the measured body velocity, it
answers the body-velocity command ``(vx, vy, wz)`` or None when it has finished (the CAN
loop then stops the robot and disarms). Any function of that signature is a source too;
the stack asks it at ``StackSettings.velocity_rate_hz`` and holds its answer in between.

Scripted file (TOML), e.g. ``examples/commands.toml``::

    [[segments]]
    duration_s = 2.0
    vx = 0.3        # [m/s] body frame
    vy = 0.0        # [m/s]
    wz = 0.0        # [rad/s]
"""

from __future__ import annotations

import ipaddress
import json
import math
import socket
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from mpc4wis.errors import ConfigurationError
from mpc4wis.geometry import FloatArray, step_pose

__all__ = ["ScriptedSource", "Segment", "UdpJsonSource", "parse_command"]


@dataclass(frozen=True)
class Segment:
    """A constant body-velocity command held for a duration.

    Parameters
    ----------
    duration_s
        How long the command is held in [s], > 0.
    vx, vy, wz
        Body velocity in [m/s, m/s, rad/s].
    """

    duration_s: float
    vx: float = 0.0
    vy: float = 0.0
    wz: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ConfigurationError(
                f"duration_s: must be a positive finite number, got {self.duration_s!r}"
            )
        for key in ("vx", "vy", "wz"):
            if not math.isfinite(getattr(self, key)):
                raise ConfigurationError(f"{key}: must be finite, got {getattr(self, key)!r}")

    @property
    def velocity(self) -> FloatArray:
        """``(vx, vy, wz)``."""
        return np.array([self.vx, self.vy, self.wz])


class ScriptedSource:
    """Play a list of :class:`Segment` in order (optionally forever).

    Parameters
    ----------
    segments
        The commands in order.
    repeat
        Start again after the last segment instead of finishing (for long benchmarks).
    """

    def __init__(self, segments: Sequence[Segment], repeat: bool = False) -> None:
        if not segments:
            raise ConfigurationError("segments: a script needs at least one segment")
        self.segments = tuple(segments)
        self.repeat = repeat
        self._ends = np.cumsum([s.duration_s for s in self.segments])
        self._velocities = np.stack([s.velocity for s in self.segments])

    @property
    def duration_s(self) -> float:
        """Length of one pass through the script in [s]."""
        return float(self._ends[-1])

    def velocity_at(self, t_s: float) -> FloatArray | None:
        """Return the commanded velocity at ``t_s`` (None after the end unless repeating)."""
        if t_s < 0:
            return np.zeros(3)
        if self.repeat:
            t_s = math.fmod(t_s, self.duration_s)
        elif t_s >= self.duration_s:
            return None
        k = int(np.searchsorted(self._ends, t_s, side="right"))
        return self._velocities[min(k, len(self.segments) - 1)].copy()

    def __call__(self, t_s: float, pose: FloatArray, velocity: FloatArray) -> ArrayLike | None:
        """Return the segment velocity at ``t_s``."""
        return self.velocity_at(t_s)

    def ideal_pose(self, initial_pose: ArrayLike = (0.0, 0.0, 0.0)) -> FloatArray:
        """Return the pose after one pass if every command were followed exactly.

        Each segment is a constant twist, integrated exactly (a circular arc).
        """
        pose = np.array(initial_pose, dtype=np.float64)
        for seg in self.segments:
            pose = step_pose(pose, seg.velocity, seg.duration_s)
        return pose

    @classmethod
    def from_mapping(
        cls, data: Any, source: str = "commands", repeat: bool = False
    ) -> ScriptedSource:
        """Build a script from parsed TOML: ``{"segments": [{duration_s, vx, vy, wz}, ...]}``."""
        from mpc4wis.schema import Document

        return cls.from_document(Document("commands file", source, "", data), repeat)

    @classmethod
    def from_document(cls, document: Any, repeat: bool = False) -> ScriptedSource:
        """Build a script from a parsed commands file (a :class:`mpc4wis.schema.Document`)."""
        from mpc4wis.schema import CommandsFile, validate

        spec = validate(CommandsFile, document)
        return cls([Segment(s.duration_s, s.vx, s.vy, s.wz) for s in spec.segments], repeat)

    @classmethod
    def from_toml(cls, path: str | Path, repeat: bool = False) -> ScriptedSource:
        """Read a command file (see the module docstring)."""
        from mpc4wis.schema import read_toml

        return cls.from_document(read_toml(path, "commands file"), repeat)


#: Keys a command datagram may hold: the velocity by axes, or as one list.
_AXES = ("vx", "vy", "wz")


def _number(value: Any, key: str) -> float:
    """Return ``value`` as a finite float; JSON booleans and strings are not numbers."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{key}: not a number")
    x = float(value)
    if not math.isfinite(x):
        raise ValueError(f"{key}: not finite")
    return x


def parse_command(payload: bytes) -> FloatArray | None:
    """Parse and validate one command datagram.

    Parameters
    ----------
    payload
        UTF-8 JSON: ``{"vx": .., "vy": .., "wz": ..}`` (any subset, the rest 0),
        ``{"v": [vx, vy, wz]}`` or ``{"stop": true}``; nothing else.

    Returns
    -------
    FloatArray or None
        The body velocity ``(vx, vy, wz)``, or None for ``{"stop": true}``.

    Raises
    ------
    ValueError
        For anything else: not JSON, unknown or mixed keys, a value that is not a finite
        number, a list that is not three of them.
    """
    try:
        data = json.loads(payload.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError("not UTF-8 JSON") from exc
    if not isinstance(data, dict) or not data:
        raise ValueError("not a non-empty JSON object")
    keys = set(data)
    if keys == {"stop"}:
        if data["stop"] is not True:
            raise ValueError('stop: only {"stop": true}')
        return None
    if keys == {"v"}:
        v = data["v"]
        if not isinstance(v, list) or len(v) != 3:
            raise ValueError("v: not a list of three numbers")
        return np.array([_number(x, "v") for x in v])
    if not keys <= set(_AXES):
        raise ValueError(f"unknown keys {sorted(keys - set(_AXES))}")
    return np.array([_number(data.get(k, 0.0), k) for k in _AXES])


class UdpJsonSource:
    """Receive velocity commands as JSON datagrams on a UDP socket (loopback by default).

    A datagram is ``{"vx": 0.2, "vy": 0.0, "wz": 0.1}`` or ``{"v": [0.2, 0.0, 0.1]}``;
    ``{"stop": true}`` finishes the run (see :func:`parse_command`). Only a valid
    datagram refreshes the dead-man switch: without one for ``timeout_s`` the command
    falls back to zero (counted in :attr:`timeouts`), whatever else arrives. Invalid
    datagrams are counted in :attr:`malformed`, the newest reason kept in
    :attr:`last_malformed`, and otherwise ignored.

    Parameters
    ----------
    host
        Address to bind: a loopback address unless ``allow_remote``.
    port
        UDP port; 0 picks a free one (see :attr:`address`).
    timeout_s
        Dead-man timeout in [s].
    allow_remote
        Accept a non-loopback ``host`` (e.g. ``0.0.0.0``): any machine that reaches it
        can then command the robot.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        timeout_s: float = 0.5,
        allow_remote: bool = False,
    ) -> None:
        try:
            address = ipaddress.ip_address(host)
        except ValueError as exc:
            raise ConfigurationError(
                f"host: {host!r} is not an IP address; use 127.0.0.1"
            ) from exc
        if not (address.is_loopback or allow_remote):
            raise ConfigurationError(
                f"host: {host} is not a loopback address; the command socket listens on "
                "127.0.0.1 / ::1 unless another address is named explicitly (--udp-host)"
            )
        family = socket.AF_INET6 if address.version == 6 else socket.AF_INET
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        try:
            self._sock.bind((host, port))
        except OSError as exc:
            self._sock.close()
            raise ConfigurationError(f"port: cannot bind {host}:{port} ({exc})") from exc
        self.timeout_s = float(timeout_s)
        self._command = np.zeros(3)
        self._last_rx_s: float | None = None
        self._finished = False
        self.received = 0
        self.malformed = 0
        self.last_malformed: str | None = None
        self.timeouts = 0
        self._timed_out = False

    @property
    def address(self) -> tuple[str, int]:
        """``(host, port)`` the socket listens on."""
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def _accept(self, payload: bytes, t_s: float) -> None:
        """Take one datagram: a valid one is the new command and refreshes the dead man."""
        try:
            v = parse_command(payload)
        except ValueError as exc:
            self.malformed += 1
            self.last_malformed = str(exc)
            return
        self.received += 1
        self._last_rx_s = t_s
        self._timed_out = False
        if v is None:
            self._finished = True
        else:
            self._command = v

    def __call__(self, t_s: float, pose: FloatArray, velocity: FloatArray) -> ArrayLike | None:
        """Drain pending datagrams and return the newest valid command."""
        while True:
            try:
                payload = self._sock.recv(4096)
            except OSError:  # BlockingIOError: nothing left
                break
            self._accept(payload, t_s)
        if self._finished:
            return None
        if self._last_rx_s is None or t_s - self._last_rx_s > self.timeout_s:
            if not self._timed_out and self._last_rx_s is not None:
                self.timeouts += 1
            self._timed_out = True
            return np.zeros(3)
        return self._command.copy()

    def stats(self) -> dict[str, Any]:
        """Return the counters and the newest reason a datagram was refused."""
        return {
            "received": self.received,
            "malformed": self.malformed,
            "last_malformed": self.last_malformed,
            "timeouts": self.timeouts,
        }

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()
