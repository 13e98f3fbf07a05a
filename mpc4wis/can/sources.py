"""Velocity sources for a velocity mission of the stack: a scripted file.

Each is a :class:`mpc4wis.stack.VelocitySource`: called as ``source(t_s, pose, velocity)``
with the run time, the pose estimate ``(x, y, yaw)`` and the measured body velocity, it
answers the body-velocity command ``(vx, vy, wz)`` or None when it has finished (the CAN
loop then stops the robot and disarms). Any function of that signature is a source too;
the stack asks it at ``StackSettings.velocity_rate_hz`` and holds its answer in between.
Live commands come over ROS 2 (``/cmd_vel``, :mod:`mpc4wis.ros2.bridge`'s
``CmdVelSource``: ``mpc4wis ros2 --mode filter``).

Scripted file (TOML), e.g. ``examples/commands.toml``::

    [[segments]]
    duration_s = 2.0
    vx = 0.3        # [m/s] body frame
    vy = 0.0        # [m/s]
    wz = 0.0        # [rad/s]
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from mpc4wis.errors import ConfigurationError
from mpc4wis.geometry import FloatArray, step_pose

__all__ = ["ScriptedSource", "Segment"]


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
