"""Plane geometry shared by every layer: angle wrapping, polylines, pose rollouts.

Pure numpy (no I/O, no solver). The world frame follows REP-103 (x east, y north, yaw
counter-clockwise); a pose is ``(x, y, yaw)`` in [m, m, rad] and a body velocity
``(vx, vy, wz)`` in [m/s, m/s, rad/s].

- :func:`wrap_angle` / :func:`wrap_angles`: one convention, (-π, π].
- :class:`Polyline`: a path with arc length, vectorised projection of points and
  interpolation.
- :func:`compose_pose` / :func:`invert_pose`: rigid planar transforms, ``a ∘ b`` and
  ``a⁻¹`` (e.g. ``map → odom`` composed with ``odom → base_link``), vectorised.
- :func:`rollout` (many constant velocities from one pose, the DWA's samples),
  :func:`rollout_steps` (piecewise-constant velocities, a planned horizon) and
  :func:`step_pose` (one step, odometry): poses integrated exactly, a constant twist
  moving the body along a circular arc.
"""

from __future__ import annotations

import math
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc4wis.errors import ConfigurationError

__all__ = [
    "FloatArray",
    "Polyline",
    "compose_pose",
    "invert_pose",
    "rollout",
    "rollout_steps",
    "step_pose",
    "wrap_angle",
    "wrap_angles",
]

#: An array of float64 (the arrays of this package).
FloatArray = NDArray[np.float64]

_TWO_PI = 2.0 * math.pi
#: Below this |wz·t| the twist integrals use their Taylor series (no division by wz).
_SMALL_TURN = 1e-6


def wrap_angle(angle: float) -> float:
    """Return ``angle`` wrapped to (-π, π] [rad]."""
    return float(math.pi - (math.pi - angle) % _TWO_PI)


def wrap_angles(angles: ArrayLike) -> FloatArray:
    """Return ``angles`` (any shape) wrapped to (-π, π] [rad], as :func:`wrap_angle`."""
    out: FloatArray = np.pi - np.remainder(np.pi - np.asarray(angles, dtype=np.float64), _TWO_PI)
    return out


# ---------------------------------------------------------------------------------------
# Planar poses as rigid transforms
# ---------------------------------------------------------------------------------------
def compose_pose(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Return the planar pose(s) ``a ∘ b``: pose ``b``, given in ``a``'s frame, in ``a``'s parent.

    A pose ``(x, y, yaw)`` [m, m, rad] is the rigid transform of a child frame in its
    parent: with ``a`` the pose of ``odom`` in ``map`` and ``b`` the robot's pose in
    ``odom``, ``compose_pose(a, b)`` is the robot's pose in ``map``.

    Parameters
    ----------
    a, b
        (..., 3) poses ``(x, y, yaw)`` [m, m, rad]; the leading shapes broadcast.

    Returns
    -------
    numpy.ndarray
        (..., 3) the composed poses, yaw wrapped to (-π, π] (:func:`wrap_angles`).
    """
    pa, pb = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    c, s = np.cos(pa[..., 2]), np.sin(pa[..., 2])
    x = pa[..., 0] + c * pb[..., 0] - s * pb[..., 1]
    y = pa[..., 1] + s * pb[..., 0] + c * pb[..., 1]
    out: FloatArray = np.stack([x, y, wrap_angles(pa[..., 2] + pb[..., 2])], axis=-1)
    return out


def invert_pose(a: ArrayLike) -> FloatArray:
    """Return the inverse transform(s) of the planar pose(s) ``a``.

    ``compose_pose(a, invert_pose(a))`` and ``compose_pose(invert_pose(a), a)`` are the
    identity ``(0, 0, 0)``: the parent's pose in the child's frame.

    Parameters
    ----------
    a
        (..., 3) poses ``(x, y, yaw)`` [m, m, rad].

    Returns
    -------
    numpy.ndarray
        (..., 3) the inverse poses, yaw wrapped to (-π, π] (:func:`wrap_angles`).
    """
    p = np.asarray(a, dtype=np.float64)
    c, s = np.cos(p[..., 2]), np.sin(p[..., 2])
    x = -(c * p[..., 0] + s * p[..., 1])
    y = s * p[..., 0] - c * p[..., 1]
    out: FloatArray = np.stack([x, y, wrap_angles(-p[..., 2])], axis=-1)
    return out


# ---------------------------------------------------------------------------------------
# Pose rollouts
# ---------------------------------------------------------------------------------------
def _arc(wz: FloatArray, t: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Return ``sin(wz t)/wz`` and ``(1 - cos(wz t))/wz`` (their limits at ``wz -> 0``)."""
    th = wz * t
    small = np.abs(wz) < _SMALL_TURN
    safe = np.where(small, 1.0, wz)
    a = np.where(small, t * (1.0 - th * th / 6.0), np.sin(th) / safe)
    b = np.where(small, t * th * 0.5, (1.0 - np.cos(th)) / safe)
    return a, b


def rollout(start_pose: ArrayLike, velocities: ArrayLike, times_s: ArrayLike) -> FloatArray:
    """Return the poses of constant body velocities, each held from one start pose.

    Parameters
    ----------
    start_pose
        (3,) world pose ``(x, y, yaw)``.
    velocities
        (S, 3) body velocities ``(vx, vy, wz)``, each held over the whole time.
    times_s
        (T,) times in [s] at which to return the poses.

    Returns
    -------
    numpy.ndarray
        (S, T, 3) world poses; yaw is not wrapped.
    """
    pose = np.asarray(start_pose, dtype=np.float64)
    v = np.asarray(velocities, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(times_s, dtype=np.float64)
    # A sampling grid holds few distinct yaw rates: do the trigonometry once per rate.
    rates, index = np.unique(v[:, 2], return_inverse=True)
    a, b = _arc(rates[:, None], t[None, :])  # (W, T)
    a, b = a[index], b[index]
    vx, vy = v[:, 0:1], v[:, 1:2]
    # Body-frame displacement rotated into the world: R(yaw0) @ [vx a - vy b, vx b + vy a].
    c0, s0 = math.cos(pose[2]), math.sin(pose[2])
    wx, wy = c0 * vx - s0 * vy, s0 * vx + c0 * vy  # (S, 1) world-frame initial velocity
    out = np.empty((v.shape[0], t.size, 3))
    out[..., 0] = pose[0] + wx * a - wy * b
    out[..., 1] = pose[1] + wy * a + wx * b
    out[..., 2] = pose[2] + rates[index][:, None] * t[None, :]
    return out


def rollout_steps(
    start_pose: ArrayLike, velocities: ArrayLike, dt_s: float | ArrayLike
) -> FloatArray:
    """Return the poses after each step of piecewise-constant body velocities.

    Parameters
    ----------
    start_pose
        (3,) world pose ``(x, y, yaw)``.
    velocities
        (K, 3) body velocities, velocity k held over step k.
    dt_s
        Step length in [s], one for all steps or (K,) one per step.

    Returns
    -------
    numpy.ndarray
        (K, 3) world poses at the end of each step; yaw is not wrapped.
    """
    v = np.asarray(velocities, dtype=np.float64).reshape(-1, 3)
    start = np.asarray(start_pose, dtype=np.float64)
    dt = np.broadcast_to(np.asarray(dt_s, dtype=np.float64), v.shape[:1])
    a, b = _arc(v[:, 2], dt)
    # the body-frame displacement of each step, then each rotated by the yaw before it
    dx = v[:, 0] * a - v[:, 1] * b
    dy = v[:, 0] * b + v[:, 1] * a
    yaw = start[2] + np.concatenate([[0.0], np.cumsum(v[:, 2] * dt)])
    c, s = np.cos(yaw[:-1]), np.sin(yaw[:-1])
    out = np.empty((v.shape[0], 3))
    out[:, 0] = start[0] + np.cumsum(c * dx - s * dy)
    out[:, 1] = start[1] + np.cumsum(s * dx + c * dy)
    out[:, 2] = yaw[1:]
    return out


def step_pose(pose: ArrayLike, velocity: ArrayLike, dt_s: float) -> FloatArray:
    """Return ``pose`` moved by the body ``velocity`` held for ``dt_s`` [s] (yaw wrapped)."""
    out = rollout_steps(pose, np.asarray(velocity, dtype=np.float64)[None, :], dt_s)[0]
    out[2] = wrap_angle(float(out[2]))
    return out


# ---------------------------------------------------------------------------------------
# Polylines
# ---------------------------------------------------------------------------------------
class Polyline:
    """A path of points with arc length, projection of points and interpolation.

    Repeated points are kept (segments of length 0, which the projection handles); a
    single point is a path of length 0.

    Parameters
    ----------
    points
        (K, 2) vertices in [m], K >= 1, finite.

    Attributes
    ----------
    points
        (M, 2) the vertices kept (M >= 2).
    deltas
        (M-1, 2) segment vectors.
    lengths
        (M-1,) segment lengths in [m].
    cumulative
        (M,) arc length at each vertex in [m].
    headings
        (M-1,) direction of each segment in [rad], unwrapped along the path.
    """

    def __init__(self, points: ArrayLike) -> None:
        p = np.array(points, dtype=np.float64).reshape(-1, 2)
        if p.shape[0] == 0 or not np.all(np.isfinite(p)):
            raise ConfigurationError("path: expected at least one finite (x, y) vertex")
        if p.shape[0] == 1:
            p = np.vstack([p, p])
        self.points = p
        self.starts = p[:-1]
        self.deltas = p[1:] - p[:-1]
        self.lengths = np.linalg.norm(self.deltas, axis=1)
        self._inv_len2 = 1.0 / np.maximum(self.lengths**2, 1e-18)
        self.cumulative = np.concatenate([[0.0], np.cumsum(self.lengths)])
        self._origin = p[0].copy()

    # Both are made on first use: the DWA builds several polylines per cycle and reads
    # neither on most of them.
    @cached_property
    def headings(self) -> FloatArray:
        """(M-1,) direction of each segment in [rad], unwrapped along the path."""
        return _headings(self.deltas, self.lengths)

    @cached_property
    def _f32(self) -> tuple[NDArray[np.float32], ...]:
        """Float32 copies relative to the first vertex, for the nearest-segment search."""
        rel = self.starts - self._origin
        return tuple(
            np.asarray(x, dtype=np.float32)
            for x in (rel[:, 0], rel[:, 1], self.deltas[:, 0], self.deltas[:, 1], self._inv_len2)
        )

    @property
    def length_m(self) -> float:
        """Total arc length in [m]."""
        return float(self.cumulative[-1])

    @property
    def start(self) -> FloatArray:
        """(2,) the first vertex."""
        return self.points[0]

    @property
    def end(self) -> FloatArray:
        """(2,) the last vertex."""
        return self.points[-1]

    def project(self, xy: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Return the distance of points to the polyline and the arc length of each foot.

        The nearest segment is searched in float32 (a planner projects thousands of points
        per cycle); distance and arc length are then measured on it in float64.

        Parameters
        ----------
        xy
            (P, 2) points (or one (2,) point).

        Returns
        -------
        tuple
            ``(distance (P,), arc_length (P,))`` in [m].
        """
        q = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        sx, sy, dx, dy, inv = self._f32
        rx = (q[:, 0:1] - self._origin[0]).astype(np.float32) - sx
        ry = (q[:, 1:2] - self._origin[1]).astype(np.float32) - sy
        u = rx * dx
        u += ry * dy
        u *= inv
        np.clip(u, 0.0, 1.0, out=u)
        rx -= u * dx
        ry -= u * dy
        rx *= rx
        ry *= ry
        rx += ry
        k = np.argmin(rx, axis=1)
        start, delta = self.points[k], self.deltas[k]
        rel = q - start
        t = np.clip(np.einsum("ij,ij->i", rel, delta) * self._inv_len2[k], 0.0, 1.0)
        err = rel - t[:, None] * delta
        dist = np.sqrt(np.einsum("ij,ij->i", err, err))
        arc = self.cumulative[k] + t * self.lengths[k]
        return dist, arc

    def arc_of(self, xy: ArrayLike) -> float:
        """Return the arc length [m] of the point of the path nearest one point ``xy``."""
        return float(self.project(xy)[1][0])

    def point_at(self, arc_m: ArrayLike) -> FloatArray:
        """Return the point(s) (..., 2) at arc length(s) ``arc_m`` [m], clipped to the ends."""
        s = np.clip(np.asarray(arc_m, dtype=np.float64), 0.0, self.length_m)
        k = np.clip(
            np.searchsorted(self.cumulative, s, side="right") - 1, 0, self.lengths.size - 1
        )
        u = (s - self.cumulative[k]) / np.maximum(self.lengths[k], 1e-18)
        out: FloatArray = self.starts[k] + np.minimum(u, 1.0)[..., None] * self.deltas[k]
        return out

    def segment_at(self, arc_m: float) -> int:
        """Return the index of the segment that holds arc length ``arc_m`` [m]."""
        k = np.searchsorted(self.cumulative, arc_m, side="right") - 1
        return int(np.clip(k, 0, self.lengths.size - 1))


def _headings(deltas: FloatArray, lengths: FloatArray) -> FloatArray:
    """Return each segment's direction, unwrapped; a zero-length one keeps its neighbour's."""
    raw = np.arctan2(deltas[:, 1], deltas[:, 0])
    real = np.flatnonzero(lengths > 1e-9)
    if real.size == 0:
        return np.zeros(lengths.size)
    # the last real segment at or before each one (the first real one before it starts)
    last = np.maximum.accumulate(np.where(lengths > 1e-9, np.arange(lengths.size), -1))
    out: FloatArray = np.unwrap(raw[np.where(last >= 0, last, real[0])])
    return out
