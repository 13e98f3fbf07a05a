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

__all__ = ["ScriptedSource", "Segment", "UdpJsonSource"]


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


class UdpJsonSource:
    """Receive velocity commands as JSON datagrams on a loopback UDP socket.

    A datagram is ``{"vx": 0.2, "vy": 0.0, "wz": 0.1}`` or ``{"v": [0.2, 0.0, 0.1]}``;
    ``{"stop": true}`` finishes the run. Without a datagram for ``timeout_s`` the command
    falls back to zero (a dead-man switch, counted in :attr:`timeouts`). Bad datagrams
    are counted in :attr:`malformed` and ignored.

    Parameters
    ----------
    host
        A loopback address (the socket never listens beyond this machine).
    port
        UDP port; 0 picks a free one (see :attr:`address`).
    timeout_s
        Dead-man timeout in [s].
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0, timeout_s: float = 0.5) -> None:
        try:
            loopback = ipaddress.ip_address(host).is_loopback
        except ValueError as exc:
            raise ConfigurationError(
                f"host: {host!r} is not an IP address; use 127.0.0.1"
            ) from exc
        if not loopback:
            raise ConfigurationError(
                f"host: {host} is not a loopback address; the command socket only listens on "
                "127.0.0.1 / ::1"
            )
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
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
        self.timeouts = 0
        self._timed_out = False

    @property
    def address(self) -> tuple[str, int]:
        """``(host, port)`` the socket listens on."""
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def _parse(self, payload: bytes) -> None:
        try:
            data = json.loads(payload.decode("utf-8"))
            if not isinstance(data, dict):
                raise ValueError("not an object")
            if data.get("stop") is True:
                self._finished = True
                return
            if "v" in data:
                v = np.asarray(data["v"], dtype=np.float64)
            else:
                v = np.array(
                    [data.get("vx", 0.0), data.get("vy", 0.0), data.get("wz", 0.0)],
                    dtype=np.float64,
                )
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ValueError("velocity must be 3 finite numbers")
        except (ValueError, TypeError, UnicodeDecodeError):
            self.malformed += 1
            return
        self._command = v
        self.received += 1

    def __call__(self, t_s: float, pose: FloatArray, velocity: FloatArray) -> ArrayLike | None:
        """Drain pending datagrams and return the newest command."""
        while True:
            try:
                payload = self._sock.recv(4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            self._last_rx_s = t_s
            self._timed_out = False
            self._parse(payload)
        if self._finished:
            return None
        if self._last_rx_s is None or t_s - self._last_rx_s > self.timeout_s:
            if not self._timed_out and self._last_rx_s is not None:
                self.timeouts += 1
            self._timed_out = True
            return np.zeros(3)
        return self._command.copy()

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()
