"""The robot's collision footprint: a convex polygon dilated by a margin.

A :class:`Footprint` is the convex hull of a set of body-frame points (the wheels'
steering axes, for :meth:`Footprint.of_robot`) grown by ``margin_m`` in every direction —
the Minkowski sum of the hull and a disc, so a rounded polygon. A circle is the hull of a
single point. The distance of the footprint at a pose to the nearest obstacle is the
smallest obstacle distance over the hull's boundary minus the margin, so it needs only a
distance field (the costmap's clearance); the boundary is sampled finely enough
(``spacing_m``) that the error stays below half the spacing.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc4wis.errors import ConfigurationError, check_non_negative, check_positive
from mpc4wis.geometry import FloatArray

__all__ = ["ClearanceField", "Footprint", "convex_hull"]


class ClearanceField(Protocol):
    """Anything with a distance field: the costmap's clearance look-up."""

    def clearance_at(
        self, xy_m: FloatArray, interpolation: Literal["nearest", "bilinear"] | None = None
    ) -> FloatArray:
        """Return the distance [m] from each point (..., 2) to the nearest obstacle."""
        ...


def convex_hull(points: ArrayLike) -> FloatArray:
    """Return the (P, 2) convex hull of points (counter-clockwise, no repeated point).

    Two points give a segment (P = 2), one point or coincident points a single point;
    collinear points give the segment between the two extreme ones.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] == 0 or not np.isfinite(pts).all():
        raise ConfigurationError(f"points: expected (P, 2) finite points, got shape {pts.shape}")
    # Andrew's monotone chain: exact for degenerate sets, unlike Qhull, which refuses them.
    order = np.lexsort((pts[:, 1], pts[:, 0]))
    unique = pts[order]
    keep = np.ones(len(unique), dtype=bool)
    keep[1:] = np.any(np.abs(np.diff(unique, axis=0)) > 1e-12, axis=1)
    unique = unique[keep]
    if len(unique) <= 2:
        return unique.copy()

    def chain(seq: FloatArray) -> list[FloatArray]:
        out: list[FloatArray] = []
        for p in seq:
            while len(out) >= 2:
                a, b = out[-2], out[-1]
                if (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) > 0.0:
                    break
                out.pop()
            out.append(p)
        return out

    lower, upper = chain(unique), chain(unique[::-1])
    hull = np.array(lower[:-1] + upper[:-1])
    return hull if len(hull) >= 2 else unique[[0, -1]]


@dataclass(frozen=True, eq=False)
class Footprint:
    """A convex polygon grown by a margin, in the body frame.

    Parameters
    ----------
    hull_m
        (P, 2) vertices of a convex polygon in [m] (one point: a circle; two: a stadium).
    margin_m
        Growth of the polygon in every direction in [m].
    spacing_m
        Largest distance between the boundary samples used for clearance in [m].
    """

    hull_m: FloatArray
    margin_m: float
    spacing_m: float = 0.02
    _samples: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        hull = convex_hull(self.hull_m)
        check_non_negative(self.margin_m, "margin_m")
        check_positive(self.spacing_m, "spacing_m")
        hull.setflags(write=False)
        object.__setattr__(self, "hull_m", hull)
        object.__setattr__(self, "_samples", _boundary_samples(hull, self.spacing_m))

    # -- construction ----------------------------------------------------------------------
    @classmethod
    def circle(cls, radius_m: float) -> Footprint:
        """Return a circle of ``radius_m`` [m] around the body origin."""
        return cls(np.zeros((1, 2)), check_non_negative(radius_m, "radius_m"))

    @classmethod
    def around(cls, points_m: ArrayLike, margin_m: float) -> Footprint:
        """Return the hull of body-frame points ``points_m`` (P, 2) grown by ``margin_m``."""
        return cls(np.asarray(points_m, dtype=np.float64), margin_m)

    # -- properties ------------------------------------------------------------------------
    @property
    def samples_m(self) -> FloatArray:
        """(S, 2) body-frame points on the hull's boundary (every vertex among them)."""
        return self._samples

    @property
    def circumscribed_radius_m(self) -> float:
        """Radius [m] of the smallest circle around the body origin that holds it."""
        return float(np.max(np.hypot(self.hull_m[:, 0], self.hull_m[:, 1]))) + self.margin_m

    @property
    def inscribed_radius_m(self) -> float:
        """Radius [m] of the largest circle around the body origin inside it (0 outside)."""
        hull = self.hull_m
        if len(hull) < 3:
            return max(self.margin_m - _dist0(hull), 0.0)
        edges = np.roll(hull, -1, axis=0) - hull
        lengths = np.hypot(edges[:, 0], edges[:, 1])
        # signed distance of the origin to each edge line (positive inside, CCW hull)
        inside = (edges[:, 0] * (-hull[:, 1]) - edges[:, 1] * (-hull[:, 0])) / lengths
        return max(float(np.min(inside)) + self.margin_m, 0.0)

    def outline_m(self, points_per_corner: int = 8) -> FloatArray:
        """Return (K, 2) points of the rounded outline in the body frame (for drawing)."""
        angles = np.linspace(0.0, 2.0 * math.pi, 4 * points_per_corner * len(self.hull_m) + 1)
        directions = np.column_stack([np.cos(angles), np.sin(angles)])
        # support point of the hull in each direction, pushed out by the margin
        support = self.hull_m[np.argmax(directions @ self.hull_m.T, axis=1)]
        return support + self.margin_m * directions

    # -- queries ---------------------------------------------------------------------------
    def world_points(self, poses: ArrayLike) -> FloatArray:
        """Return the boundary samples (..., S, 2) at world poses (..., 3) in [m]."""
        p = np.asarray(poses, dtype=np.float64)
        c, s = np.cos(p[..., 2])[..., None], np.sin(p[..., 2])[..., None]
        bx, by = self._samples[:, 0], self._samples[:, 1]
        x = p[..., 0, None] + c * bx - s * by
        y = p[..., 1, None] + s * bx + c * by
        return np.stack([x, y], axis=-1)

    def clearance(self, field_: ClearanceField, poses: ArrayLike) -> FloatArray:
        """Return the distance [m] from the footprint at each pose (..., 3) to an obstacle.

        Negative values mean overlap (down to ``-margin_m``, as the distance field is 0
        inside obstacles). Exact up to half of ``spacing_m`` plus the field's own error.
        """
        p = _poses(poses)
        if len(self._samples) == 1 and not np.any(self._samples):
            return field_.clearance_at(p[..., :2], "bilinear") - self.margin_m
        values = field_.clearance_at(self.world_points(p), "bilinear")
        return np.min(values, axis=-1) - self.margin_m

    def collides(
        self, field_: ClearanceField, poses: ArrayLike, margin_m: float = 0.0
    ) -> NDArray[np.bool_]:
        """Return True where the footprint grown by ``margin_m`` [m] at a pose overlaps.

        A pose whose centre is farther from every obstacle than the circumscribed radius
        plus the margin is free without looking at the boundary (the common case).
        """
        p = _poses(poses)
        centre = field_.clearance_at(p[..., :2], "bilinear")
        near = centre <= self.circumscribed_radius_m + margin_m
        out = np.zeros(centre.shape, dtype=bool)
        if np.any(near):
            out[near] = self.clearance(field_, p[near]) < margin_m
        return out


def _poses(poses: ArrayLike) -> FloatArray:
    p = np.asarray(poses, dtype=np.float64)
    if p.ndim == 0 or p.shape[-1] != 3:
        raise ConfigurationError(f"poses: expected shape (..., 3), got {p.shape}")
    return p


def _dist0(hull: FloatArray) -> float:
    """Distance of the origin to a point or segment hull."""
    if len(hull) == 1:
        return float(np.hypot(*hull[0]))
    a, b = hull[0], hull[1]
    t = float(np.clip(-(a @ (b - a)) / max(float((b - a) @ (b - a)), 1e-24), 0.0, 1.0))
    return float(np.hypot(*(a + t * (b - a))))


@functools.lru_cache(maxsize=64)
def _samples_cached(key: bytes, n: int, spacing_m: float) -> FloatArray:
    hull = np.frombuffer(key, dtype=np.float64).reshape(n, 2)
    if n == 1:
        return hull.copy()
    closed = hull if n == 2 else np.vstack([hull, hull[:1]])
    pieces = []
    for a, b in itertools.pairwise(closed):
        k = max(1, math.ceil(float(np.hypot(*(b - a))) / spacing_m))
        t = np.arange(k + (1 if n == 2 else 0))[:, None] / k
        pieces.append(a + t * (b - a))
    out = np.vstack(pieces)
    out.setflags(write=False)
    return out


def _boundary_samples(hull: FloatArray, spacing_m: float) -> FloatArray:
    """Return points on the hull's boundary no farther apart than ``spacing_m``."""
    return _samples_cached(np.ascontiguousarray(hull).tobytes(), len(hull), float(spacing_m))
