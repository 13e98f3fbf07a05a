"""Robot geometry, limits and the kinematics of a 4WIS drive with limited steering.

Conventions (REP-103): body x forward, y left, yaw counter-clockwise. A body velocity is
``v = [vx, vy, wz]`` in [m/s, m/s, rad/s]; every function broadcasts over leading axes.
Wheel order follows the paper: front-left, rear-left, rear-right, front-right, but any
number of wheels from 2 to :data:`MAX_WHEELS` at arbitrary positions is accepted.

This module is pure mathematics: it imports no solver, plotting, hardware or I/O module
except :meth:`Robot.from_toml` / :meth:`Robot.to_toml`, which parse and emit text.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal, NamedTuple

import numpy as np
import tomli_w
from numpy.typing import ArrayLike, NDArray

from mpc4wis.errors import ConfigurationError, check_fields
from mpc4wis.footprint import Footprint
from mpc4wis.geometry import FloatArray

__all__ = [
    "BRANCH_FORWARD",
    "BRANCH_REVERSED",
    "MAX_MAGNITUDE",
    "MAX_WHEELS",
    "POLICIES",
    "BodyVelocityFit",
    "Robot",
    "WheelCommand",
    "WheelKinematics",
    "branches_from_wheel_state",
    "contact_velocities",
    "count_flips",
    "flip_mask",
    "forward_kinematics",
    "inverse_kinematics",
    "steer_for_branches",
    "wheel_directions",
    "wheel_kinematics",
]


#: A wheel on its forward branch points along its contact velocity (positive drive speed).
BRANCH_FORWARD = 1
#: A wheel on its reversed branch points against it and drives backwards.
BRANCH_REVERSED = -1

#: How a branch is chosen for each wheel. ``"basic"`` is eq. (5) (`steerLimit2`): keep
#: atan2's angle when it is within the limits, else flip it by π. ``"shortest"`` (the paper's
#: baseline-2): of the valid orientations the one nearest the present steering. Both are
#: functions of the command (:func:`inverse_kinematics`). ``"sticky"`` keeps every wheel's
#: branch while it can realise the command: it needs the branch state that
#: :class:`mpc4wis.flip_manager.FlipManager` keeps.
POLICIES: tuple[str, ...] = ("basic", "shortest", "sticky")
#: The policies :func:`inverse_kinematics` realises on its own (no branch state).
Policy = Literal["basic", "shortest"]

#: Contact speeds below this [m/s] count as the singular line: the direction is undefined.
SINGULAR_SPEED_M_S = 1e-9
_TWO_PI = 2.0 * math.pi
#: Tolerance of the steering-limit checks [rad].
_ANGLE_TOL = 1e-12
_PAPER_WHEEL_NAMES = ("front_left", "rear_left", "rear_right", "front_right")

#: The most wheels a robot may have. The smooth set of a branch vector is a union of up to
#: 2^N convex cones, each pruned by a linear program: building one takes about 0.9 s at 8
#: wheels, 2.7 s at 9, 5.4 s at 10 and 9.9 s at 11 (Xeon @ 2.60 GHz), and the tracker
#: needs several per goal. 8 keeps every smooth set and region map within about a second.
MAX_WHEELS = 8


#: The largest magnitude of any number of a robot (SI units, radians). Wheel positions of
#: 1e6 m still give its regions and smooth sets; at 1e30 m the geometry overflows.
MAX_MAGNITUDE = 1e6
_MAGNITUDE_FIELDS = (
    "wheel_positions_m",
    "steer_min_rad",
    "steer_max_rad",
    "wheel_radius_m",
    "max_wheel_speed_rad_s",
    "max_steer_rate_rad_s",
    "max_body_velocity",
    "max_body_accel",
    "footprint_margin_m",
)


def _too_many_wheels(n: int) -> str:
    """Return the message for a robot of ``n`` wheels (more than :data:`MAX_WHEELS`)."""
    return (
        f"{n} wheels; mpc4wis handles at most {MAX_WHEELS} (a smooth set has up to 2^N "
        f"pieces: {2**MAX_WHEELS} at {MAX_WHEELS} wheels, about 1 s to build, and it "
        "doubles with every further wheel); remove wheels"
    )


def _frozen(values: ArrayLike, name: str, shape: tuple[int | None, ...]) -> FloatArray:
    """Return a read-only float copy of ``values`` after checking shape and finiteness."""
    try:
        array = np.array(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"{name}: expected numbers, got {values!r}") from exc
    expected = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
    if array.ndim != len(shape) or any(
        s is not None and s != got for s, got in zip(shape, array.shape, strict=True)
    ):
        raise ConfigurationError(f"{name}: expected shape {expected}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ConfigurationError(f"{name}: every value must be finite, got {array.tolist()}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class Robot:
    """Geometry and limits of a drive with N independently steered wheels.

    Parameters
    ----------
    wheel_positions_m
        (N, 2) steering-axis positions ``(x, y)`` in the body frame in [m], 2 <= N <=
        :data:`MAX_WHEELS`.
    steer_min_rad, steer_max_rad
        (N,) lower and upper steering limits per wheel in [rad]. A range of at least
        2π means the wheel has no discontinuity.
    wheel_radius_m
        Wheel radius in [m].
    max_wheel_speed_rad_s
        Largest drive-wheel angular speed in [rad/s].
    max_steer_rate_rad_s
        Largest steering rate in [rad/s].
    max_body_velocity
        (3,) limits ``(vx, vy, wz)`` on the body velocity in [m/s, m/s, rad/s].
    max_body_accel
        (3,) acceleration limits per axis in [m/s², m/s², rad/s²].
    allow_narrow_range
        A steering range narrower than π leaves some velocities unreachable; it is
        refused unless this flag is set (then use :func:`mpc4wis.constraints.is_feasible`).
    wheel_names
        One name per wheel, used in logs, plots and CAN configuration.
    name
        A label for the robot.
    footprint_margin_m
        The collision footprint is the convex hull of the steering axes grown by this much
        in every direction in [m] (it covers the wheels, their swing and the chassis).
    """

    wheel_positions_m: FloatArray
    steer_min_rad: FloatArray
    steer_max_rad: FloatArray
    wheel_radius_m: float = 0.08
    max_wheel_speed_rad_s: float = 12.0
    max_steer_rate_rad_s: float = 3.0
    max_body_velocity: FloatArray = field(
        default_factory=lambda: np.array([0.5, 0.5, 1.0], dtype=np.float64)
    )
    max_body_accel: FloatArray = field(
        default_factory=lambda: np.array([1.0, 1.0, 2.0], dtype=np.float64)
    )
    allow_narrow_range: bool = False
    wheel_names: tuple[str, ...] = ()
    name: str = "robot"
    footprint_margin_m: float = 0.1

    def __post_init__(self) -> None:
        positions = _frozen(self.wheel_positions_m, "wheel_positions_m", (None, 2))
        n = positions.shape[0]
        if n < 2:
            raise ConfigurationError(
                f"wheel_positions_m: a drive needs at least 2 wheels, got {n}; add wheels"
            )
        if n > MAX_WHEELS:
            # before the pairwise gaps below: their matrix grows as N^2
            raise ConfigurationError(f"wheel_positions_m: {_too_many_wheels(n)}")
        lo = _frozen(self.steer_min_rad, "steer_min_rad", (n,))
        hi = _frozen(self.steer_max_rad, "steer_max_rad", (n,))
        set_ = object.__setattr__
        set_(self, "wheel_positions_m", positions)
        set_(self, "steer_min_rad", lo)
        set_(self, "steer_max_rad", hi)
        set_(self, "max_body_velocity", _frozen(self.max_body_velocity, "max_body_velocity", (3,)))
        set_(self, "max_body_accel", _frozen(self.max_body_accel, "max_body_accel", (3,)))
        names = tuple(self.wheel_names) or (
            _PAPER_WHEEL_NAMES if n == 4 else tuple(f"wheel_{i}" for i in range(n))
        )
        set_(self, "wheel_names", names)
        self._validate(n)

    def _validate(self, n: int) -> None:
        check_fields(
            self,
            positive=("wheel_radius_m", "max_wheel_speed_rad_s", "max_steer_rate_rad_s"),
            non_negative=("footprint_margin_m",),
        )
        for key in _MAGNITUDE_FIELDS:  # first: the checks below compare these numbers
            largest = float(np.max(np.abs(getattr(self, key))))
            if largest > MAX_MAGNITUDE:
                raise ConfigurationError(
                    f"{key}: {largest:g} is over the limit of {MAX_MAGNITUDE:g} in magnitude "
                    "(the geometry overflows with such numbers); give it in SI units "
                    "(metres, radians; degrees in files)"
                )
        for i in range(n):
            if not self.steer_min_rad[i] < self.steer_max_rad[i]:
                raise ConfigurationError(
                    f"steer_min_rad[{i}] / steer_max_rad[{i}]: limits are inverted or equal "
                    f"({self.steer_min_rad[i]:.4g} >= {self.steer_max_rad[i]:.4g}); "
                    "swap them so that steer_min_rad < steer_max_rad"
                )
        narrow = np.flatnonzero(self.steer_range_rad < math.pi - 1e-12)
        if narrow.size and not self.allow_narrow_range:
            i = int(narrow[0])
            raise ConfigurationError(
                f"steer_min_rad[{i}] / steer_max_rad[{i}]: a steering range of "
                f"{math.degrees(self.steer_range_rad[i]):.1f} deg is under 180 deg, so some "
                "velocities are unreachable; widen the range or pass allow_narrow_range=True"
            )
        for key in ("max_body_velocity", "max_body_accel"):
            if np.any(getattr(self, key) <= 0):
                raise ConfigurationError(f"{key}: every limit must be positive")

        if len(self.wheel_names) != n:
            raise ConfigurationError(
                f"wheel_names: expected {n} names, one per wheel, got {len(self.wheel_names)}"
            )
        gaps = np.linalg.norm(
            self.wheel_positions_m[:, None, :] - self.wheel_positions_m[None, :, :], axis=-1
        )
        gaps[np.diag_indices(n)] = np.inf
        if np.min(gaps) < 1e-6:
            a, b = (int(k) for k in np.unravel_index(int(np.argmin(gaps)), gaps.shape))
            raise ConfigurationError(
                f"wheel_positions_m: wheels {a} and {b} sit at the same point "
                f"{self.wheel_positions_m[a].tolist()}; give every wheel its own position"
            )

    # -- derived quantities -------------------------------------------------------------
    @property
    def n_wheels(self) -> int:
        """Number of wheels N."""
        return int(self.wheel_positions_m.shape[0])

    @property
    def steer_range_rad(self) -> FloatArray:
        """(N,) width of each wheel's steering range in [rad]."""
        return self.steer_max_rad - self.steer_min_rad

    @property
    def steer_limits_rad(self) -> FloatArray:
        """(N, 2) each wheel's ``(steer_min_rad, steer_max_rad)`` in [rad]."""
        return np.stack([self.steer_min_rad, self.steer_max_rad], axis=-1)

    @property
    def unlimited(self) -> NDArray[np.bool_]:
        """(N,) True where a wheel's range is at least 2π (no discontinuity)."""
        return self.steer_range_rad >= _TWO_PI - 1e-12

    @property
    def characteristic_radius_m(self) -> float:
        """RMS distance of the wheels from the body origin in [m].

        The default metric weight of wz in [m/rad]: distances in the velocity space are
        taken in ``(vx, vy, ρ·wz)``, so that a yaw rate counts as the speed it gives the
        wheels. 1.0 when every wheel sits at the origin's distance 0.
        """
        return float(np.sqrt(np.mean(np.sum(self.wheel_positions_m**2, axis=1)))) or 1.0

    @property
    def footprint(self) -> Footprint:
        """The collision footprint: the hull of the wheels grown by ``footprint_margin_m``."""
        return _footprint(self.wheel_positions_m.tobytes(), self.footprint_margin_m)

    @property
    def contact_matrix(self) -> FloatArray:
        """(N, 2, 3) maps a body velocity to each wheel's contact velocity: ``u_i = M_i v``."""
        px, py = self.wheel_positions_m[:, 0], self.wheel_positions_m[:, 1]
        m = np.zeros((self.n_wheels, 2, 3))
        m[:, 0, 0] = 1.0
        m[:, 0, 2] = -py
        m[:, 1, 1] = 1.0
        m[:, 1, 2] = px
        return m

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Robot):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def _key(self) -> tuple[Any, ...]:
        return (
            self.wheel_positions_m.tobytes(),
            self.steer_min_rad.tobytes(),
            self.steer_max_rad.tobytes(),
            self.wheel_radius_m,
            self.max_wheel_speed_rad_s,
            self.max_steer_rate_rad_s,
            self.max_body_velocity.tobytes(),
            self.max_body_accel.tobytes(),
            self.allow_narrow_range,
            self.wheel_names,
            self.name,
            self.footprint_margin_m,
        )

    # -- constructors --------------------------------------------------------------------
    @classmethod
    def paper(cls) -> Robot:
        """Return the paper's robot: 0.2 m half-track and half-wheelbase, r = 0.08 m, ±130°."""
        return cls.rectangular(name="paper")

    @classmethod
    def rectangular(
        cls,
        half_wheelbase_front_m: float = 0.2,
        half_wheelbase_rear_m: float = 0.2,
        half_track_left_m: float = 0.2,
        half_track_right_m: float = 0.2,
        steer_min_deg: float | Sequence[float] = -130.0,
        steer_max_deg: float | Sequence[float] = 130.0,
        **kwargs: Any,
    ) -> Robot:
        """Return a four-wheel robot with wheels at the corners of a rectangle.

        Parameters
        ----------
        half_wheelbase_front_m, half_wheelbase_rear_m
            ``l_f`` and ``l_r`` of the paper in [m].
        half_track_left_m, half_track_right_m
            ``w_l`` and ``w_r`` of the paper in [m].
        steer_min_deg, steer_max_deg
            Steering limits in [deg], one value for all wheels or four values.
        **kwargs
            Any other :class:`Robot` field.
        """
        lf, lr, wl, wr = (
            half_wheelbase_front_m,
            half_wheelbase_rear_m,
            half_track_left_m,
            half_track_right_m,
        )
        positions = [[lf, wl], [-lr, wl], [-lr, -wr], [lf, -wr]]
        lo = np.radians(np.broadcast_to(np.asarray(steer_min_deg, dtype=float), (4,)))
        hi = np.radians(np.broadcast_to(np.asarray(steer_max_deg, dtype=float), (4,)))
        return cls(
            wheel_positions_m=np.array(positions), steer_min_rad=lo, steer_max_rad=hi, **kwargs
        )

    # -- TOML ----------------------------------------------------------------------------
    @classmethod
    def from_toml(cls, path: str | Path) -> Robot:
        """Read a robot file (see :meth:`to_toml` for the format).

        Raises
        ------
        ConfigurationError
            When the file cannot be read, is not valid TOML or a key is wrong (naming the
            file, the key and its line).
        """
        from mpc4wis.schema import read_toml

        return cls.from_document(read_toml(path, "robot file"))

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "robot") -> Robot:
        """Build a robot from the parsed TOML tables ``[robot]`` and ``[[wheels]]``."""
        from mpc4wis.schema import Document

        return cls.from_document(Document("robot file", source, "", data))

    @classmethod
    def from_document(cls, document: Any) -> Robot:
        """Build a robot from a parsed robot file (a :class:`mpc4wis.schema.Document`)."""
        from mpc4wis.schema import RobotFile, validate

        spec = validate(RobotFile, document)
        kwargs = spec.robot.model_dump(exclude_none=True)
        wheels = spec.wheels
        if len(wheels) > MAX_WHEELS:
            # the line of the first wheel too many
            raise document.error(("wheels", MAX_WHEELS), _too_many_wheels(len(wheels)))
        try:
            return cls(
                wheel_positions_m=np.array([[w.x_m, w.y_m] for w in wheels]),
                steer_min_rad=np.radians([w.steer_min_deg for w in wheels]),
                steer_max_rad=np.radians([w.steer_max_deg for w in wheels]),
                wheel_names=tuple(w.name or f"wheel_{i}" for i, w in enumerate(wheels)),
                **kwargs,
            )
        except ConfigurationError as exc:
            raise ConfigurationError(f"{document.kind} {document.source}: {exc}") from exc

    def to_mapping(self) -> dict[str, Any]:
        """Return the TOML tables of this robot (degrees at this edge, as in files)."""
        return {
            "robot": {
                "name": self.name,
                "wheel_radius_m": self.wheel_radius_m,
                "max_wheel_speed_rad_s": self.max_wheel_speed_rad_s,
                "max_steer_rate_rad_s": self.max_steer_rate_rad_s,
                "max_body_velocity": self.max_body_velocity.tolist(),
                "max_body_accel": self.max_body_accel.tolist(),
                "allow_narrow_range": self.allow_narrow_range,
                "footprint_margin_m": self.footprint_margin_m,
            },
            "wheels": [
                {
                    "name": self.wheel_names[i],
                    "x_m": float(self.wheel_positions_m[i, 0]),
                    "y_m": float(self.wheel_positions_m[i, 1]),
                    "steer_min_deg": math.degrees(float(self.steer_min_rad[i])),
                    "steer_max_deg": math.degrees(float(self.steer_max_rad[i])),
                }
                for i in range(self.n_wheels)
            ],
        }

    @property
    def digest(self) -> str:
        """16 hex digits of the SHA-256 of :meth:`to_toml`: names the geometry and limits."""
        return hashlib.sha256(self.to_toml().encode()).hexdigest()[:16]

    def to_toml(self, path: str | Path | None = None) -> str:
        """Return the robot as TOML text, and write it to ``path`` when one is given."""
        text = tomli_w.dumps(self.to_mapping())
        if path is not None:
            Path(path).write_text(text, encoding="utf-8")
        return text


@lru_cache(maxsize=64)
def _footprint(positions: bytes, margin_m: float) -> Footprint:
    return Footprint.around(np.frombuffer(positions, dtype=np.float64).reshape(-1, 2), margin_m)


class WheelCommand(NamedTuple):
    """Steering angles and drive speeds for every wheel.

    Attributes
    ----------
    steer_rad
        (..., N) steering angle of each wheel in [rad], inside its limits.
    speed_rad_s
        (..., N) drive-wheel angular speed in [rad/s]; negative on the reversed branch.
    """

    steer_rad: FloatArray
    speed_rad_s: FloatArray


def _velocity(v: ArrayLike) -> FloatArray:
    """Check a (..., 3) body-velocity array and return it as floats."""
    array = np.asarray(v, dtype=np.float64)
    if array.ndim == 0 or array.shape[-1] != 3:
        raise ConfigurationError(
            f"v: body velocity must have shape (..., 3) = [vx, vy, wz], got {array.shape}"
        )
    if not np.all(np.isfinite(array)):
        raise ConfigurationError("v: body velocity contains NaN or infinite values")
    return array


class WheelKinematics:
    """Eq. (1) and eq. (5) of one robot, with its per-wheel arrays computed once.

    The one implementation of the wheel kinematics: :func:`contact_velocities`,
    :func:`inverse_kinematics` and :func:`steer_for_branches` (validated, broadcasting
    over leading axes) and the flip manager's 100 Hz step (one velocity, no validation)
    all call these methods. Every method takes arrays of any leading shape ``(...)``;
    per-wheel arrays are ``(..., N)``. Get the cached instance of a robot with
    :func:`wheel_kinematics`.

    Parameters
    ----------
    robot
        The drive.
    """

    def __init__(self, robot: Robot) -> None:
        m = robot.contact_matrix
        self.robot = robot
        self.matrix = m  # (N, 2, 3): u_i = matrix[i] @ v
        self.mx = np.ascontiguousarray(m[:, 0, :])  # u_x = mx·v per wheel
        self.my = np.ascontiguousarray(m[:, 1, :])  # u_y = my·v
        self.lo = np.array(robot.steer_min_rad, dtype=np.float64)
        self.hi = np.array(robot.steer_max_rad, dtype=np.float64)
        self.centre = 0.5 * (self.lo + self.hi)
        self.radius_m = float(robot.wheel_radius_m)

    def contact(self, v: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Return eq. (1)'s contact velocity components ``(u_x, u_y)`` (..., N).

        One velocity (3,) takes two matrix-vector products (the flip manager's 100 Hz
        step); a batch (..., 3) one einsum over every sample and wheel.
        """
        if v.ndim == 1:
            return self.mx @ v, self.my @ v
        u = np.einsum("nij,...j->...ni", self.matrix, v)
        return u[..., 0], u[..., 1]

    def _in_range(self, angle: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
        """Shift ``angle`` by a multiple of 2π into the wheel's range where possible.

        Eq. (5) keeps atan2's value when it is valid, otherwise the representative
        nearest the centre of the range; the mask tells where the result lies within the
        limits.
        """
        lo, hi = self.lo - _ANGLE_TOL, self.hi + _ANGLE_TOL
        base_ok = (angle >= lo) & (angle <= hi)
        if base_ok.all():
            return angle, base_ok
        shifted = angle - _TWO_PI * np.round((angle - self.centre) / _TWO_PI)
        shifted_ok = (shifted >= lo) & (shifted <= hi)
        return np.where(base_ok, angle, shifted), base_ok | shifted_ok

    def candidates(
        self, ux: FloatArray, uy: FloatArray
    ) -> tuple[FloatArray, NDArray[np.bool_], FloatArray, NDArray[np.bool_]]:
        """Return the forward and reversed angles and where each lies within the limits."""
        theta = np.arctan2(uy, ux)
        fwd, fwd_ok = self._in_range(theta)
        rev, rev_ok = self._in_range(theta - np.where(theta > 0.0, math.pi, -math.pi))
        return fwd, fwd_ok, rev, rev_ok

    def command(
        self,
        ux: FloatArray,
        uy: FloatArray,
        choose_rev: NDArray[np.bool_],
        fwd: FloatArray,
        fwd_ok: NDArray[np.bool_],
        rev: FloatArray,
        rev_ok: NDArray[np.bool_],
        previous: FloatArray,
    ) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
        """Return steering [rad], drive speed [rad/s] and validity on the chosen branches.

        A wheel that cannot point along its contact velocity on its branch (a range
        under π) is steered to the nearer limit and driven at the projection of the
        contact velocity on that orientation (validity False there); a wheel on its
        singular line keeps ``previous`` with zero speed (and counts as valid).
        """
        speed_m_s = np.hypot(ux, uy)
        steer = np.where(choose_rev, rev, fwd)
        speed = np.where(choose_rev, -speed_m_s, speed_m_s)
        valid = np.where(choose_rev, rev_ok, fwd_ok)
        if not valid.all():
            clipped = np.clip(steer, self.lo, self.hi)
            along = ux * np.cos(clipped) + uy * np.sin(clipped)
            steer = np.where(valid, steer, clipped)
            speed = np.where(valid, speed, along)
        singular = speed_m_s < SINGULAR_SPEED_M_S
        if singular.any():
            steer = np.where(singular, previous, steer)
            speed = np.where(singular, 0.0, speed)
        return steer, speed / self.radius_m, valid | singular


@lru_cache(maxsize=64)
def wheel_kinematics(robot: Robot) -> WheelKinematics:
    """Return the (cached) :class:`WheelKinematics` of a robot."""
    return WheelKinematics(robot)


def contact_velocities(robot: Robot, v: ArrayLike) -> FloatArray:
    """Return each wheel's contact velocity ``u_i = (vx - wz·p_y, vy + wz·p_x)``.

    Parameters
    ----------
    robot
        The drive.
    v
        (..., 3) body velocity in [m/s, m/s, rad/s].

    Returns
    -------
    numpy.ndarray
        (..., N, 2) contact velocities in [m/s].
    """
    ux, uy = wheel_kinematics(robot).contact(_velocity(v))
    return np.stack([ux, uy], axis=-1)


def wheel_directions(robot: Robot, v: ArrayLike) -> FloatArray:
    """Return eq. (1) (`calcSteer2`): the direction ``atan2(u_y, u_x)`` of each wheel.

    Returns
    -------
    numpy.ndarray
        (..., N) directions in (-π, π] [rad]; 0 where the contact velocity vanishes.
    """
    ux, uy = wheel_kinematics(robot).contact(_velocity(v))
    return np.arctan2(uy, ux)


def inverse_kinematics(
    robot: Robot,
    v: ArrayLike,
    policy: str = "basic",
    previous_steer_rad: ArrayLike | None = None,
) -> WheelCommand:
    """Return steering angles and drive speeds that realise the body velocity ``v``.

    Parameters
    ----------
    robot
        The drive.
    v
        (..., 3) body velocity in [m/s, m/s, rad/s].
    policy
        ``"basic"``: eq. (5) (`steerLimit2`), keep atan2's angle when it is within the
        limits, otherwise flip it by π and reverse the drive. ``"shortest"``: the paper's
        baseline-2, of the valid orientations the one nearest ``previous_steer_rad``.
    previous_steer_rad
        (..., N) the present steering angles in [rad]. Where the contact velocity vanishes
        (v = 0 or the singular line of a wheel) the wheel keeps this angle with zero speed.
        Defaults to the middle of each range clipped around 0.

    Returns
    -------
    WheelCommand
        Angles within the limits. With a range narrower than π a velocity may be
        unreachable for a wheel; that wheel is then steered to the nearer limit and its
        speed is the projection of the contact velocity on that orientation.
    """
    if policy == "sticky":
        raise ConfigurationError(
            "policy: 'sticky' keeps branch state; use mpc4wis.flip_manager.FlipManager, or "
            "'basic' / 'shortest' here"
        )
    if policy not in POLICIES:
        raise ConfigurationError(f"policy: unknown policy {policy!r}; choose one of {POLICIES}")
    kin = wheel_kinematics(robot)
    ux, uy = kin.contact(_velocity(v))
    previous = _previous(robot, previous_steer_rad, ux.shape)
    fwd, fwd_ok, rev, rev_ok = kin.candidates(ux, uy)
    if policy == "basic":
        choose_rev = ~fwd_ok
    else:
        d_fwd = np.where(fwd_ok, np.abs(fwd - previous), np.inf)
        d_rev = np.where(rev_ok, np.abs(rev - previous), np.inf)
        choose_rev = d_rev < d_fwd
    steer, speed, _ = kin.command(ux, uy, choose_rev, fwd, fwd_ok, rev, rev_ok, previous)
    return WheelCommand(steer_rad=steer, speed_rad_s=speed)


def _previous(robot: Robot, previous: ArrayLike | None, shape: tuple[int, ...]) -> FloatArray:
    """Broadcast the previous steering angles, defaulting to 0 clipped into each range."""
    if previous is None:
        rest = np.clip(0.0, robot.steer_min_rad, robot.steer_max_rad)
        return np.broadcast_to(rest, shape).astype(float)
    prev = np.asarray(previous, dtype=np.float64)
    if prev.shape[-1:] != (robot.n_wheels,) or not np.all(np.isfinite(prev)):
        raise ConfigurationError(
            f"previous_steer_rad: expected {robot.n_wheels} finite angles per sample, "
            f"got shape {prev.shape}"
        )
    return np.broadcast_to(prev, shape).astype(float)


def steer_for_branches(
    robot: Robot,
    v: ArrayLike,
    branches: ArrayLike,
    previous_steer_rad: ArrayLike | None = None,
) -> tuple[WheelCommand, NDArray[np.bool_]]:
    """Return the command that realises ``v`` on the given branches, and where it does.

    Parameters
    ----------
    branches
        (..., N) :data:`BRANCH_FORWARD` or :data:`BRANCH_REVERSED` per wheel.

    Returns
    -------
    tuple
        The :class:`WheelCommand` and an (..., N) mask that is False where a wheel's branch
        cannot point along ``v`` within its limits (a flip is needed there). Where the mask
        is False the wheel's angle is clipped to its limits.
    """
    kin = wheel_kinematics(robot)
    ux, uy = kin.contact(_velocity(v))
    br = np.broadcast_to(np.asarray(branches), ux.shape)
    if not np.all(np.isin(br, (BRANCH_FORWARD, BRANCH_REVERSED))):
        raise ConfigurationError("branches: each entry must be +1 (forward) or -1 (reversed)")
    previous = _previous(robot, previous_steer_rad, ux.shape)
    fwd, fwd_ok, rev, rev_ok = kin.candidates(ux, uy)
    steer, speed, valid = kin.command(
        ux, uy, br == BRANCH_REVERSED, fwd, fwd_ok, rev, rev_ok, previous
    )
    return WheelCommand(steer, speed), valid


def flip_mask(
    steer_rad: ArrayLike,
    previous_steer_rad: ArrayLike,
    changed: ArrayLike,
    swing_rad: float = 0.5 * math.pi,
) -> NDArray[np.bool_]:
    """Return which wheels re-orient (flip) when their steering targets move so.

    A wheel whose branch ``changed`` flips when its target swings by more than
    ``swing_rad`` (less is a drive reversal: the contact velocity itself turned round); on
    the same branch a swing of more than ``π + swing_rad`` is a wrap-around (a wheel whose
    range is 2π or more turning the long way round its hard stop). This is the count of
    :class:`mpc4wis.flip_manager.FlipManager`'s ``wheel_flips``.
    """
    swing = np.abs(np.asarray(steer_rad, dtype=np.float64) - np.asarray(previous_steer_rad))
    changed_b = np.asarray(changed, dtype=bool)
    return np.where(changed_b, swing > swing_rad, swing > math.pi + swing_rad)


def count_flips(
    robot: Robot,
    v: ArrayLike,
    branches: ArrayLike,
    new_branches: ArrayLike,
    steer_rad: ArrayLike,
    swing_rad: float = 0.5 * math.pi,
) -> int:
    """Return how many wheels flip when the command ``v`` is realised on ``new_branches``.

    Parameters
    ----------
    robot
        The drive.
    v
        The body velocity the wheels are to realise (the command that makes the switch).
    branches, new_branches
        (N,) the present and the new branch vector.
    steer_rad
        (N,) the present steering angles [rad] (the wheels' targets).
    swing_rad
        See :func:`flip_mask`.
    """
    new = np.asarray(new_branches).reshape(-1)
    cmd, _ = steer_for_branches(robot, v, new, steer_rad)
    changed = new != np.asarray(branches).reshape(-1)
    return int(np.count_nonzero(flip_mask(cmd.steer_rad, steer_rad, changed, swing_rad)))


def branches_from_wheel_state(
    speed_rad_s: ArrayLike,
    previous: ArrayLike | None = None,
    threshold_rad_s: float = 1e-6,
) -> NDArray[np.int8]:
    """Return the branch of each wheel implied by its drive speed.

    A wheel driving forwards (speed above ``threshold_rad_s``) is on its forward branch,
    one driving backwards on its reversed branch; a wheel at rest keeps ``previous``
    (forward when none is given), because a branch is state, not a function of the pose.
    """
    speed = np.asarray(speed_rad_s, dtype=np.float64)
    prev = (
        np.full(speed.shape, BRANCH_FORWARD, dtype=np.int8)
        if previous is None
        else np.broadcast_to(np.asarray(previous, dtype=np.int8), speed.shape)
    )
    out = np.where(speed > threshold_rad_s, BRANCH_FORWARD, prev)
    out = np.where(speed < -threshold_rad_s, BRANCH_REVERSED, out)
    return out.astype(np.int8)


def forward_kinematics(
    robot: Robot, steer_rad: ArrayLike, speed_rad_s: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Return the least-squares body velocity of a wheel state and the per-wheel residual.

    Parameters
    ----------
    steer_rad, speed_rad_s
        (..., N) steering angles [rad] and drive speeds [rad/s].

    Returns
    -------
    tuple
        ``v`` (..., 3) in [m/s, m/s, rad/s] and the (..., N) residual speed in [m/s] of
        each wheel against the rigid-body fit: the rate at which that wheel scrubs.
    """
    steer, speed = _wheel_arrays(steer_rad, speed_rad_s, robot.n_wheels)
    linear = speed * robot.wheel_radius_m
    c = np.stack([linear * np.cos(steer), linear * np.sin(steer)], axis=-1)
    v = c.reshape(*c.shape[:-2], -1) @ _fk_pinv(robot).T
    fit = np.einsum("nij,...j->...ni", robot.contact_matrix, v)
    residual = np.linalg.norm(c - fit, axis=-1)
    return v, residual


def _wheel_arrays(
    steer_rad: ArrayLike, speed_rad_s: ArrayLike, n_wheels: int
) -> tuple[FloatArray, FloatArray]:
    """Return the (..., N) angles and speeds as float arrays (ConfigurationError: shapes)."""
    steer = np.asarray(steer_rad, dtype=np.float64)
    speed = np.asarray(speed_rad_s, dtype=np.float64)
    if steer.shape[-1:] != (n_wheels,) or speed.shape[-1:] != (n_wheels,):
        raise ConfigurationError(
            f"steer_rad / speed_rad_s: expected {n_wheels} values per sample, got "
            f"shapes {steer.shape} and {speed.shape}"
        )
    return steer, speed


def _fk_pinv(robot: Robot) -> FloatArray:
    """Return the (3, 2N) pseudo-inverse of the stacked contact matrix (cached per robot)."""
    cached = _PINV_CACHE.get(robot)
    if cached is None:
        cached = np.asarray(np.linalg.pinv(robot.contact_matrix.reshape(-1, 3)), dtype=np.float64)
        if len(_PINV_CACHE) > 64:
            _PINV_CACHE.clear()
        _PINV_CACHE[robot] = cached
    return cached


_PINV_CACHE: dict[Robot, FloatArray] = {}


class BodyVelocityFit:
    """:func:`forward_kinematics` of one robot, its matrices made once, for calls per cycle.

    The same least-squares fit in five small products instead of a pseudo-inverse lookup,
    a stack, an einsum and a norm (a quarter of the time; the 100 Hz loop calls it every
    cycle). Results agree with :func:`forward_kinematics` to rounding, not to the bit.

    Parameters
    ----------
    robot
        The robot whose wheels are fitted.
    """

    def __init__(self, robot: Robot) -> None:
        self.robot = robot
        pinv = _fk_pinv(robot)  # (3, 2N), columns x0, y0, x1, y1, ...
        contact = robot.contact_matrix  # (N, 2, 3)
        self._pinv_x = np.ascontiguousarray(pinv[:, 0::2].T)  # (N, 3)
        self._pinv_y = np.ascontiguousarray(pinv[:, 1::2].T)
        self._contact_x = np.ascontiguousarray(contact[:, 0, :].T)  # (3, N)
        self._contact_y = np.ascontiguousarray(contact[:, 1, :].T)
        self._radius = float(robot.wheel_radius_m)
        self._n = robot.n_wheels

    def __call__(
        self, steer_rad: ArrayLike, speed_rad_s: ArrayLike
    ) -> tuple[FloatArray, FloatArray]:
        """Return ``(v, residual)`` as :func:`forward_kinematics` does."""
        steer, speed = _wheel_arrays(steer_rad, speed_rad_s, self._n)
        linear = speed * self._radius
        cx = linear * np.cos(steer)
        cy = linear * np.sin(steer)
        v = cx @ self._pinv_x + cy @ self._pinv_y
        residual = np.hypot(cx - v @ self._contact_x, cy - v @ self._contact_y)
        return v, residual
