"""Discontinuity half-planes, region signatures, distances and smooth sets.

For wheel i at body position ``(p_x, p_y)`` the contact velocity is
``u_i = (vx - wz·p_y, vy + wz·p_x)``. A steering limit δ is crossed when ``u_i`` sweeps
over the ray of direction ``d = (cos δ, sin δ)``; in velocity space that ray is the
half-plane ``{v : sin δ·u_x - cos δ·u_y = 0, d·u_i > 0}`` (the paper's eq. (8)-(10) with
the side condition ``v_x + w_i ψ̇ < 0``). All sets here are cones through the origin.

Row conventions of the constraint matrix ``B`` (2N, 3):

- row ``i`` (δmax of wheel i) is ``cross(u_i, d_max)``: positive when ``u_i`` lies just
  clockwise of the δmax ray, i.e. inside that limit;
- row ``N + i`` (δmin of wheel i) is ``cross(d_min, u_i)``: positive when ``u_i`` lies just
  counter-clockwise of the δmin ray.

For the paper's robot each row is a positive multiple of eq. (10) (`constraintmatrixB`).
A wheel whose range is at least 2π has no discontinuity and contributes zero rows.

This module is pure mathematics (numpy, and scipy's LP for the one-off pruning of
smooth-set pieces): no plotting, no I/O, no hardware.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linprog

from mpc4wis.errors import ConfigurationError
from mpc4wis.geometry import FloatArray
from mpc4wis.model import BRANCH_FORWARD, BRANCH_REVERSED, Robot, branches_from_wheel_state

__all__ = [
    "DistanceField",
    "HalfSpaces",
    "Metric",
    "RegionMap",
    "branches_from_wheel_state",
    "check_branches",
    "constraint_matrix",
    "distance_to_discontinuity",
    "edge_directions",
    "in_smooth_set",
    "is_feasible",
    "region_map",
    "side_matrix",
    "signature",
    "smooth_set",
]

Metric = Literal["exact", "paper"]
METRICS: tuple[str, ...] = ("exact", "paper")

#: Relative tolerance below which a velocity counts as lying on a plane.
_ON_PLANE_TOL = 1e-10
#: The most rows of B a signature holds (one bit each in an int64, sign bit spared).
_MAX_ROWS = 62


def _velocities(v: ArrayLike) -> FloatArray:
    """Return ``v`` as a finite float array of shape (..., 3), or raise naming it.

    A NaN would fail every comparison and so pass for a velocity on no plane's side.
    """
    array = np.asarray(v, dtype=np.float64)
    if array.shape[-1:] != (3,):
        raise ConfigurationError(f"v: expected shape (..., 3), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ConfigurationError("v: velocities must be finite, got NaN or infinite values")
    return array


# ---------------------------------------------------------------------------------------
# Matrices
# ---------------------------------------------------------------------------------------
def constraint_matrix(robot: Robot) -> FloatArray:
    """Return the constraint matrix B (eq. 10, `constraintmatrixB`), shape (2N, 3).

    Rows 0..N-1 are the δmax planes of each wheel, rows N..2N-1 the δmin planes; bit j of a
    signature is ``B[j]·v > 0``. Wheels with a range of at least 2π give zero rows.
    """
    return _matrices(robot)[0]


def side_matrix(robot: Robot) -> FloatArray:
    """Return S (2N, 3): ``S[j]·v > 0`` where v is on the discontinuity side of plane j.

    On plane j, ``S[j]·v = d_j·u_i`` is the component of the contact velocity along the
    limit's ray; the discontinuity half-plane is the part of the plane where it is positive
    (the paper's condition ``v_x + w_i ψ̇ < 0`` for δ in (π/2, π)).
    """
    return _matrices(robot)[1]


def edge_directions(robot: Robot) -> FloatArray:
    """Return (N, 3) unit vectors along each wheel's singular line ``u_i = 0``.

    The two discontinuity half-planes of a wheel share this line as their edge; it is the
    rotation about the wheel's own steering axis, ``v ∝ (p_y, -p_x, 1)``.
    """
    px, py = robot.wheel_positions_m[:, 0], robot.wheel_positions_m[:, 1]
    e = np.stack([py, -px, np.ones_like(px)], axis=-1)
    return e / np.linalg.norm(e, axis=-1, keepdims=True)


@lru_cache(maxsize=128)
def _matrices(robot: Robot) -> tuple[FloatArray, FloatArray]:
    """Build B and S once per robot (robots are immutable and hashable)."""
    m = robot.contact_matrix  # (N, 2, 3): u_i = m[i] @ v
    ux, uy = m[:, 0, :], m[:, 1, :]
    lo, hi = robot.steer_min_rad[:, None], robot.steer_max_rad[:, None]
    rows_max = np.sin(hi) * ux - np.cos(hi) * uy  # cross(u, d_max)
    rows_min = np.cos(lo) * uy - np.sin(lo) * ux  # cross(d_min, u)
    side_max = np.cos(hi) * ux + np.sin(hi) * uy  # d_max · u
    side_min = np.cos(lo) * ux + np.sin(lo) * uy  # d_min · u
    free = robot.unlimited[:, None]
    b = np.where(np.vstack([free, free]), 0.0, np.vstack([rows_max, rows_min]))
    s = np.where(np.vstack([free, free]), 0.0, np.vstack([side_max, side_min]))
    b.setflags(write=False)
    s.setflags(write=False)
    return b, s


def signature(b: ArrayLike, v: ArrayLike) -> NDArray[np.int64]:
    """Return the region signature (eq. 11, `calcRegionID`) as an integer.

    Parameters
    ----------
    b
        (M, 3) finite constraint matrix with M <= 62.
    v
        (..., 3) finite body velocities.

    Returns
    -------
    numpy.ndarray
        (...,) integers ``Σ_j [B[j]·v > 0]·2^j``.

    Raises
    ------
    ConfigurationError
        For a wrong shape or a NaN or infinite entry.
    """
    b = np.asarray(b, dtype=np.float64)
    if b.ndim != 2 or b.shape[1] != 3 or b.shape[0] > _MAX_ROWS:
        raise ConfigurationError(
            f"B: expected shape (M, 3) with M <= {_MAX_ROWS} (one bit per row in a 64-bit "
            f"signature), got {b.shape}"
        )
    if not np.all(np.isfinite(b)):
        raise ConfigurationError("B: every entry must be finite")
    v = _velocities(v)
    bits = (v @ b.T) > 0.0
    weights = np.left_shift(np.int64(1), np.arange(b.shape[0], dtype=np.int64))
    out: NDArray[np.int64] = np.sum(bits * weights, axis=-1, dtype=np.int64)
    return out


# ---------------------------------------------------------------------------------------
# Half-space pieces and smooth sets
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class HalfSpaces:
    """A convex polyhedral cone ``{v : A v >= 0}``.

    Attributes
    ----------
    A
        (m, 3) rows, each normalised to unit length; read-only.
    center
        A unit vector deep inside the cone (largest ``min_k A_k·v``), or zeros when the
        cone has an empty interior.
    depth
        ``min_k A_k·center``: how deep the centre lies, 0 for an empty interior.
    """

    A: FloatArray
    center: FloatArray
    depth: float

    @classmethod
    def from_rows(cls, rows: ArrayLike) -> HalfSpaces:
        """Build the cone from arbitrary rows (normalised, duplicates removed)."""
        a = np.asarray(rows, dtype=np.float64).reshape(-1, 3)
        norms = np.linalg.norm(a, axis=1)
        a = a[norms > 0] / norms[norms > 0, None]
        a = _unique_rows(a)
        center, depth = _chebyshev_direction(a)
        a.setflags(write=False)
        center.setflags(write=False)
        return cls(A=a, center=center, depth=depth)

    def contains(self, v: ArrayLike, margin: float = 0.0) -> NDArray[np.bool_]:
        """Return True where ``A v >= margin`` for every row (vectorised over v)."""
        v = np.asarray(v, dtype=np.float64)
        if self.A.shape[0] == 0:
            return np.ones(v.shape[:-1], dtype=bool)
        return np.all(v @ self.A.T >= margin, axis=-1)

    def margin_of(self, v: ArrayLike) -> FloatArray:
        """Return ``min_k A_k·v``: the distance to the boundary where positive."""
        v = np.asarray(v, dtype=np.float64)
        if self.A.shape[0] == 0:
            return np.full(v.shape[:-1], np.inf)
        out: FloatArray = np.min(v @ self.A.T, axis=-1)
        return out

    def moved_inside(self, v: ArrayLike, margin: float = 0.0) -> FloatArray:
        """Return ``v`` moved along :attr:`center` just far enough that ``A v >= margin``.

        Vectorised over v (..., 3); velocities that meet every row already are returned
        unchanged, and so is every velocity of a cone with an empty interior (no
        direction moves into it). Each row's ``a·center`` is at least :attr:`depth` > 0,
        so the move is ``max_k (margin - A_k·v) / (A_k·center)`` times ``center``: the
        shortest along that direction, at most ``(margin - min_k A_k·v) / depth``.
        """
        arr = np.array(v, dtype=np.float64)
        if self.A.shape[0] == 0 or not self.depth > 0.0:
            return arr
        short = margin - arr @ self.A.T  # (..., m): > 0 where a row is not met
        along = self.A @ self.center  # (m,) every entry >= depth > 0
        t = np.max(np.maximum(short, 0.0) / along, axis=-1)
        out: FloatArray = arr + t[..., None] * self.center
        return out

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, HalfSpaces):
            return NotImplemented
        return self.A.shape == other.A.shape and bool(np.allclose(self.A, other.A))

    def __hash__(self) -> int:
        return hash(np.round(self.A, 9).tobytes())


def _unique_rows(a: FloatArray) -> FloatArray:
    """Drop rows that repeat (up to 1e-12)."""
    if a.shape[0] == 0:
        return a.copy()
    _, idx = np.unique(np.round(a, 12), axis=0, return_index=True)
    return a[np.sort(idx)].copy()


def _chebyshev_direction(a: FloatArray) -> tuple[FloatArray, float]:
    """Return a unit vector maximising ``min_k a_k·v`` over the box, and that minimum."""
    if a.shape[0] == 0:
        return np.array([1.0, 0.0, 0.0]), math.inf
    # maximise t  s.t.  a_k·v >= t,  -1 <= v <= 1,  t <= 1   (variables v, t)
    res = linprog(
        c=[0.0, 0.0, 0.0, -1.0],
        A_ub=np.hstack([-a, np.ones((a.shape[0], 1))]),
        b_ub=np.zeros(a.shape[0]),
        bounds=[(-1, 1), (-1, 1), (-1, 1), (None, 1)],
        method="highs",
    )
    if res.status != 0 or res.x[3] <= 1e-9:
        return np.zeros(3), 0.0
    v = np.asarray(res.x[:3], dtype=np.float64)
    v /= np.linalg.norm(v)
    return v, float(np.min(a @ v))


def _wheel_options(robot: Robot, branches: Sequence[int]) -> list[list[FloatArray]]:
    """Per wheel, the alternative row sets whose union is that wheel's smooth wedge."""
    b = constraint_matrix(robot)
    n = robot.n_wheels
    options: list[list[FloatArray]] = []
    for i, branch in enumerate(branches):
        sign = 1.0 if branch == BRANCH_FORWARD else -1.0
        r_max, r_min = sign * b[i], sign * b[n + i]
        if robot.unlimited[i]:
            options.append([np.zeros((0, 3))])
        elif robot.steer_range_rad[i] < math.pi - 1e-12:
            # A wedge narrower than π is convex: both limits at once.
            options.append([np.vstack([r_max, r_min])])
        else:
            # A wedge of π or more is the union of the two half-planes bounded by its rays.
            options.append([r_max[None], r_min[None]])
    return options


def check_branches(robot: Robot, branches: ArrayLike) -> tuple[int, ...]:
    """Return a branch vector as a tuple of ints, or raise :class:`ConfigurationError`.

    ``branches`` must hold one entry per wheel, each +1 (forward) or -1 (reversed).
    """
    br = np.asarray(branches).reshape(-1)
    if br.shape != (robot.n_wheels,) or not np.all(np.isin(br, (BRANCH_FORWARD, BRANCH_REVERSED))):
        raise ConfigurationError(
            f"branches: expected {robot.n_wheels} entries of +1 (forward) or -1 (reversed), "
            f"got {np.asarray(branches).tolist()}"
        )
    return tuple(int(x) for x in br)


def smooth_set(robot: Robot, branches: ArrayLike) -> list[HalfSpaces]:
    """Return the convex pieces of the smooth set of a branch vector.

    The smooth set is every velocity that the wheels can realise on their present branches,
    i.e. with each contact direction inside its branch's wedge, so that it is reachable
    without flipping a wheel. A wedge wider than π is a union of two half-planes, so the set
    is a union of at most 2^N convex cones; pieces with an empty interior are dropped.

    Parameters
    ----------
    robot
        The drive.
    branches
        (N,) +1 (forward) / -1 (reversed) per wheel.

    Returns
    -------
    list of HalfSpaces
        Pieces ``A v >= 0``, deepest first. Cached per (robot, branches).
    """
    return list(_smooth_set_cached(robot, check_branches(robot, branches)))


@lru_cache(maxsize=4096)
def _smooth_set_cached(robot: Robot, branches: tuple[int, ...]) -> tuple[HalfSpaces, ...]:
    pieces: dict[HalfSpaces, None] = {}
    for choice in itertools.product(*_wheel_options(robot, branches)):
        piece = HalfSpaces.from_rows(np.vstack([np.zeros((0, 3)), *choice]))
        if piece.depth > 1e-9:
            pieces.setdefault(piece)
    return tuple(sorted(pieces, key=lambda p: -p.depth))


def in_smooth_set(
    robot: Robot, v: ArrayLike, branches: ArrayLike, margin: float = 0.0
) -> NDArray[np.bool_]:
    """Return True where ``v`` lies in the smooth set of ``branches`` (vectorised over v).

    This evaluates the wedges directly (no pieces): every wheel's contact direction must
    lie within its branch's wedge, with ``margin`` on the plane rows.

    Raises
    ------
    ConfigurationError
        For a wrong branch vector, or a NaN or infinite velocity or margin.
    """
    br = np.asarray(check_branches(robot, branches), dtype=np.float64)
    v = _velocities(v)
    if not math.isfinite(margin):
        raise ConfigurationError(f"margin: must be a finite number, got {margin!r}")
    b = constraint_matrix(robot)
    n = robot.n_wheels
    proj = v @ b.T
    r_max = proj[..., :n] * br
    r_min = proj[..., n:] * br
    ok_max, ok_min = r_max >= margin, r_min >= margin
    narrow = robot.steer_range_rad < math.pi - 1e-12
    per_wheel = np.where(narrow, ok_max & ok_min, ok_max | ok_min) | robot.unlimited
    return np.all(per_wheel, axis=-1)


def is_feasible(robot: Robot, v: ArrayLike, tol: float = 1e-12) -> NDArray[np.bool_]:
    """Return True where some branch of every wheel can point along ``v``.

    Always true when every range is at least π; with a narrower range (built with
    ``allow_narrow_range=True``) a wheel can only realise contact directions within its
    forward or reversed wedge.
    """
    v = _velocities(v)
    b = constraint_matrix(robot)
    n = robot.n_wheels
    proj = v @ b.T
    scale = tol * (1.0 + np.linalg.norm(v, axis=-1, keepdims=True))
    fwd = (proj[..., :n] >= -scale) & (proj[..., n:] >= -scale)
    rev = (proj[..., :n] <= scale) & (proj[..., n:] <= scale)
    narrow = robot.steer_range_rad < math.pi - 1e-12
    return np.all(~narrow | fwd | rev, axis=-1)


# ---------------------------------------------------------------------------------------
# The arrangement and its regions
# ---------------------------------------------------------------------------------------
def _distinct_planes(b: FloatArray) -> tuple[FloatArray, NDArray[np.int64], FloatArray]:
    """Group the non-zero rows of B into distinct planes.

    Returns the unit plane normals P (K, 3), for each row the plane index (-1 for zero rows)
    and the row's orientation (+1/-1) relative to its plane's normal.
    """
    planes: list[FloatArray] = []
    index = np.full(b.shape[0], -1, dtype=np.int64)
    orient = np.zeros(b.shape[0])
    for j, row in enumerate(b):
        norm = np.linalg.norm(row)
        if norm == 0.0:
            continue
        unit = row / norm
        for k, p in enumerate(planes):
            dot = float(unit @ p)
            if abs(dot) > 1.0 - 1e-9:
                index[j], orient[j] = k, math.copysign(1.0, dot)
                break
        else:
            planes.append(unit)
            index[j], orient[j] = len(planes) - 1, 1.0
    return np.array(planes).reshape(-1, 3), index, orient


def _tangent_basis(x: FloatArray) -> tuple[FloatArray, FloatArray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(x[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(x, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(x, e1)


def _cells(planes: FloatArray) -> dict[tuple[int, ...], FloatArray]:
    """Enumerate the cells of a central plane arrangement with one interior point each.

    Every cell of an arrangement of two or more distinct planes touches a vertex direction
    (the intersection line of two planes); around each vertex the planes through it cut the
    tangent plane into sectors, one per adjacent cell. Stepping from the vertex into a
    sector's bisector by less than the distance to every other plane lands inside the cell.
    """
    k = planes.shape[0]
    if k == 0:
        return {(): np.array([1.0, 0.0, 0.0])}
    if k == 1:
        return {(1,): planes[0].copy(), (-1,): -planes[0]}
    vertices: list[FloatArray] = []
    for a, c in itertools.combinations(range(k), 2):
        w = np.cross(planes[a], planes[c])
        norm = np.linalg.norm(w)
        if norm < 1e-9:
            continue
        w /= norm
        for x in (w, -w):
            if not any(float(x @ y) > 1.0 - 1e-9 for y in vertices):
                vertices.append(x)
    cells: dict[tuple[int, ...], tuple[float, FloatArray]] = {}
    for x in vertices:
        dots = planes @ x
        through = np.abs(dots) < 1e-9
        e1, e2 = _tangent_basis(x)
        # Each plane through x is a line in the tangent plane; it leaves directions at φ, φ+π.
        normals_t = np.stack([planes[through] @ e1, planes[through] @ e2], axis=-1)
        phis = np.arctan2(normals_t[:, 1], normals_t[:, 0]) + 0.5 * math.pi
        angles = np.sort(np.mod(np.concatenate([phis, phis + math.pi]), 2.0 * math.pi))
        gaps = np.diff(np.concatenate([angles, angles[:1] + 2.0 * math.pi]))
        step = 0.5 * float(np.min(np.abs(dots[~through]))) if np.any(~through) else 0.5
        for ang, gap in zip(angles, gaps, strict=True):
            if gap < 1e-12:
                continue
            mid = ang + 0.5 * gap
            t = math.cos(mid) * e1 + math.sin(mid) * e2
            q = x + step * t
            q /= np.linalg.norm(q)
            signs = np.where(through, np.sign(planes @ t), np.sign(dots)).astype(int)
            depth = float(np.min(signs * (planes @ q)))
            key = tuple(int(s) for s in signs)
            if key not in cells or cells[key][0] < depth:
                cells[key] = (depth, q)
    return {key: q for key, (_, q) in cells.items()}


@dataclass(frozen=True, eq=False)
class RegionMap:
    """The regions of velocity space cut out by the discontinuity half-planes.

    Regions are the connected components of velocity space minus the half-planes. They are
    computed from the arrangement of the full planes (whose cells are exactly the region
    signatures of eq. 11): two cells that share a wall merge unless the wall lies on a
    discontinuity half-plane. Nothing is tabulated. Region 0 contains pure forward motion
    (1, 0, 0), region 1 pure backward motion (-1, 0, 0); the others are numbered by size.

    Parameters
    ----------
    robot
        The drive.
    """

    robot: Robot

    @cached_property
    def _arrangement(self) -> _Arrangement:
        return _Arrangement.build(self.robot)

    @property
    def signatures(self) -> NDArray[np.int64]:
        """Every signature that occurs, sorted."""
        return self._arrangement.sorted_signatures.copy()

    @property
    def n_regions(self) -> int:
        """Number of connected regions."""
        return self._arrangement.n_regions

    @property
    def n_signatures(self) -> int:
        """Number of signatures (cells of the full-plane arrangement)."""
        return int(self._arrangement.sorted_signatures.size)

    def region_of_signature(self, sig: int) -> int:
        """Return the region of a signature; raise ConfigurationError if it never occurs."""
        arr = self._arrangement
        idx = int(np.searchsorted(arr.sorted_signatures, sig))
        if idx >= arr.sorted_signatures.size or arr.sorted_signatures[idx] != sig:
            raise ConfigurationError(
                f"sig: signature {sig} does not occur for this robot; valid ones are "
                "RegionMap.signatures"
            )
        return int(arr.sorted_regions[idx])

    def region_of(self, v: ArrayLike) -> NDArray[np.int64]:
        """Return the region id of each velocity (vectorised over leading axes).

        A velocity exactly on a plane belongs to the lowest-numbered region whose closure
        holds it (so v = 0 is region 0). A NaN or infinite velocity raises
        :class:`ConfigurationError`.
        """
        return self._arrangement.region_of(_velocities(v))

    def signatures_of_region(self, region: int) -> NDArray[np.int64]:
        """Return the signatures that make up one region."""
        arr = self._arrangement
        return arr.sorted_signatures[arr.sorted_regions == region].copy()

    def sample_velocity(self, region: int) -> FloatArray:
        """Return a unit velocity direction deep inside ``region``."""
        return self._arrangement.region_samples[region].copy()

    def solid_angle_fraction(self, region: int) -> float:
        """Return the fraction of directions (in the yaw-weighted metric) in ``region``."""
        return float(self._arrangement.region_sizes[region])

    def bounding_rows(self, region: int) -> NDArray[np.int64]:
        """Return the rows of B whose half-planes bound ``region``."""
        return np.array(sorted(self._arrangement.bounding_rows[region]), dtype=np.int64)

    def is_preferred(self, region: int) -> bool:
        """Return True for the paper's preferred regions 0 (forward) and 1 (backward)."""
        return region in (0, 1)


def region_map(robot: Robot) -> RegionMap:
    """Return the (cached) :class:`RegionMap` of a robot."""
    return _region_map_cached(robot)


@lru_cache(maxsize=64)
def _region_map_cached(robot: Robot) -> RegionMap:
    return RegionMap(robot)


@dataclass(frozen=True)
class _Arrangement:
    """Computed data behind a RegionMap."""

    b: FloatArray
    planes: FloatArray
    row_plane: NDArray[np.int64]
    row_orient: FloatArray
    sorted_signatures: NDArray[np.int64]
    sorted_regions: NDArray[np.int64]
    cell_signs: NDArray[np.int64]  # (C, K) sign of each plane in each cell, same order
    n_regions: int
    region_samples: FloatArray
    region_sizes: FloatArray
    bounding_rows: tuple[frozenset[int], ...]

    @classmethod
    def build(cls, robot: Robot) -> _Arrangement:
        b, s = constraint_matrix(robot), side_matrix(robot)
        planes, row_plane, row_orient = _distinct_planes(b)
        cells = _cells(planes)
        keys = list(cells)
        points = np.array([cells[k] for k in keys])
        signs = np.array(keys, dtype=np.int64).reshape(len(keys), planes.shape[0])
        sigs = signature(b, points)
        parent = list(range(len(keys)))

        def find(a: int) -> int:
            while parent[a] != a:
                parent[a] = parent[parent[a]]
                a = parent[a]
            return a

        walls = _walls(signs, points, planes, row_plane, s)
        for a, c, active_rows in walls:
            if not active_rows:
                parent[find(a)] = find(c)
        roots = np.array([find(a) for a in range(len(keys))])
        regions, sizes, samples = _number_regions(robot, b, roots, sigs, points)
        bounding: list[set[int]] = [set() for _ in range(int(regions.max()) + 1)]
        for a, c, active_rows in walls:
            bounding[regions[a]].update(active_rows)
            bounding[regions[c]].update(active_rows)
        order = np.argsort(sigs)
        return cls(
            b=b,
            planes=planes,
            row_plane=row_plane,
            row_orient=row_orient,
            sorted_signatures=sigs[order],
            sorted_regions=regions[order],
            cell_signs=signs[order],
            n_regions=int(regions.max()) + 1,
            region_samples=samples,
            region_sizes=sizes,
            bounding_rows=tuple(frozenset(x) for x in bounding),
        )

    def region_of(self, v: FloatArray) -> NDArray[np.int64]:
        flat = v.reshape(-1, 3)
        sig = signature(self.b, flat)
        idx = np.clip(
            np.searchsorted(self.sorted_signatures, sig), 0, self.sorted_signatures.size - 1
        )
        out = self.sorted_regions[idx].copy()
        scale = np.linalg.norm(flat, axis=1, keepdims=True)
        dots = flat @ self.planes.T if self.planes.size else np.zeros((flat.shape[0], 0))
        on_plane = np.any(np.abs(dots) <= _ON_PLANE_TOL * np.maximum(scale, 1e-300), axis=1)
        bad = on_plane | (self.sorted_signatures[idx] != sig)
        for row in np.flatnonzero(bad):
            out[row] = self._region_on_boundary(dots[row], float(scale[row, 0]))
        return out.reshape(v.shape[:-1])

    def _region_on_boundary(self, dots: FloatArray, scale: float) -> int:
        """Lowest region among the cells whose closure contains the point."""
        sgn = np.where(np.abs(dots) <= _ON_PLANE_TOL * max(scale, 1e-300), 0, np.sign(dots))
        ok = np.all((sgn == 0) | (self.cell_signs == sgn), axis=1)
        return int(np.min(self.sorted_regions[ok])) if np.any(ok) else 0


def _walls(
    signs: NDArray[np.int64],
    points: FloatArray,
    planes: FloatArray,
    row_plane: NDArray[np.int64],
    s: FloatArray,
) -> list[tuple[int, int, list[int]]]:
    """Return every pair of adjacent cells with the rows whose half-plane holds their wall."""
    walls = []
    for a, c in itertools.combinations(range(signs.shape[0]), 2):
        diff = np.flatnonzero(signs[a] != signs[c])
        if diff.size != 1:
            continue
        k = int(diff[0])
        # The segment between the two interior points crosses plane k only, inside the wall.
        pa, pc = float(planes[k] @ points[a]), float(planes[k] @ points[c])
        x = points[a] + (pa / (pa - pc)) * (points[c] - points[a])
        rows = [int(j) for j in np.flatnonzero(row_plane == k) if float(s[j] @ x) > 0.0]
        walls.append((a, c, rows))
    return walls


def _fibonacci_sphere(n: int) -> FloatArray:
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def _number_regions(
    robot: Robot,
    b: FloatArray,
    roots: NDArray[np.int64],
    sigs: NDArray[np.int64],
    points: FloatArray,
) -> tuple[NDArray[np.int64], FloatArray, FloatArray]:
    """Give region ids: forward = 0, backward = 1, then by solid angle (largest first)."""
    uniq = sorted(set(roots.tolist()))
    # Solid angles in the yaw-weighted metric (wz scaled by the RMS wheel radius).
    rho = robot.characteristic_radius_m
    dirs = _fibonacci_sphere(20000) / np.array([1.0, 1.0, rho])
    sig_to_root = dict(zip(sigs.tolist(), roots.tolist(), strict=True))
    dir_sigs = signature(b, dirs).tolist()
    counts = dict.fromkeys(uniq, 0)
    for sg in dir_sigs:
        root = sig_to_root.get(sg)
        if root is not None:
            counts[root] += 1

    def root_of(v: FloatArray) -> int:
        sg = int(signature(b, v))
        if sg in sig_to_root:
            return sig_to_root[sg]
        depth = points @ v
        return int(roots[int(np.argmax(depth))])

    fwd, bwd = root_of(np.array([1.0, 0.0, 0.0])), root_of(np.array([-1.0, 0.0, 0.0]))
    first = [fwd] + ([bwd] if bwd != fwd else [])
    rest = sorted((r for r in uniq if r not in first), key=lambda r: (-counts[r], r))
    ids = {root: i for i, root in enumerate(first + rest)}
    regions = np.array([ids[r] for r in roots.tolist()], dtype=np.int64)
    total = max(sum(counts.values()), 1)
    sizes = np.array([counts[r] / total for r in first + rest])
    samples = np.zeros((len(ids), 3))
    best = np.full(len(ids), -np.inf)
    for cell, region in enumerate(regions):
        depth = float(np.min(np.abs(points[cell] @ _unit_rows(b).T), initial=1.0))
        if depth > best[region]:
            best[region], samples[region] = depth, points[cell]
    # Pure forward / backward motion are the natural samples of the preferred regions.
    for region, v in ((0, np.array([1.0, 0.0, 0.0])), (1, np.array([-1.0, 0.0, 0.0]))):
        root = sig_to_root.get(int(signature(b, v)))
        if root is not None and ids[root] == region and np.all(np.abs(b @ v) > 1e-9):
            samples[region] = v
    return regions, sizes, samples


def _unit_rows(b: FloatArray) -> FloatArray:
    norms = np.linalg.norm(b, axis=1)
    keep = norms > 0
    out: FloatArray = b[keep] / norms[keep, None]
    return out


# ---------------------------------------------------------------------------------------
# Distances
# ---------------------------------------------------------------------------------------
class DistanceField:
    """Distance from a body velocity to the discontinuity set, with everything precomputed.

    Parameters
    ----------
    robot
        The drive.
    metric
        ``"exact"``: Euclidean distance to the union of half-planes (to the plane where the
        foot of the perpendicular lands on the half-plane, else to its edge line).
        ``"paper"``: eq. (13) (`distancetoplane`) with the paper's rules for region 0
        (auxiliary planes ``v_x - p_y·ψ̇ = 0``) and region 1 (its bounding half-planes).
    yaw_weight_m
        Metric weight for wz in [m/rad]: distances are taken in ``(vx, vy, ρ·wz)``. Default:
        1.0 for ``paper`` (the literal eq. 13) and the RMS wheel radius for ``exact``.
    """

    def __init__(
        self, robot: Robot, metric: str = "exact", yaw_weight_m: float | None = None
    ) -> None:
        if metric not in METRICS:
            raise ConfigurationError(f"metric: unknown metric {metric!r}; choose one of {METRICS}")
        if yaw_weight_m is None:
            yaw_weight_m = 1.0 if metric == "paper" else robot.characteristic_radius_m
        if not (math.isfinite(yaw_weight_m) and yaw_weight_m > 0):
            raise ConfigurationError(f"yaw_weight_m: must be positive, got {yaw_weight_m!r}")
        self.robot = robot
        self.metric = metric
        self.yaw_weight_m = float(yaw_weight_m)
        w_inv = np.array([1.0, 1.0, 1.0 / self.yaw_weight_m])
        b, s = constraint_matrix(robot), side_matrix(robot)
        keep = np.linalg.norm(b, axis=1) > 0
        self._rows = np.flatnonzero(keep)
        n = b[keep] * w_inv
        self._normals = n / np.linalg.norm(n, axis=1, keepdims=True)
        self._sides = s[keep] * w_inv
        wheel = self._rows % robot.n_wheels
        e = edge_directions(robot)[wheel] * np.array([1.0, 1.0, self.yaw_weight_m])
        self._edges = e / np.linalg.norm(e, axis=1, keepdims=True)
        if metric == "paper":
            self._prepare_paper(robot, w_inv)

    def _prepare_paper(self, robot: Robot, w_inv: FloatArray) -> None:
        rmap = region_map(robot)
        py = np.unique(np.round(robot.wheel_positions_m[:, 1], 12))
        aux = np.stack([np.ones_like(py), np.zeros_like(py), -py], axis=-1) * w_inv
        self._aux = aux / np.linalg.norm(aux, axis=1, keepdims=True)
        self._region_map = rmap
        rows1 = set(rmap.bounding_rows(1).tolist()) if rmap.n_regions > 1 else set()
        self._region1_mask = np.isin(self._rows, sorted(rows1))

    def _scaled(self, v: ArrayLike) -> FloatArray:
        v = np.asarray(v, dtype=np.float64)
        if v.shape[-1:] != (3,) or not np.all(np.isfinite(v)):
            raise ConfigurationError(f"v: expected finite values of shape (..., 3), got {v.shape}")
        return v * np.array([1.0, 1.0, self.yaw_weight_m])

    def distance(self, v: ArrayLike) -> FloatArray:
        """Return the distance of each velocity (..., 3) to the discontinuity set (...,)."""
        x = self._scaled(v)
        if self._rows.size == 0:
            return np.full(x.shape[:-1], np.inf)
        if self.metric == "exact":
            return self._exact(x)
        return self._paper(np.asarray(v, dtype=np.float64), x)

    def _exact(self, x: FloatArray) -> FloatArray:
        dist = x @ self._normals.T  # (..., R) signed distance to each full plane
        foot = x[..., None, :] - dist[..., None] * self._normals
        on_half = np.einsum("...rk,rk->...r", foot, self._sides) >= 0.0
        along = x @ self._edges.T
        to_edge = np.sqrt(np.maximum(np.sum(x * x, axis=-1, keepdims=True) - along * along, 0.0))
        out: FloatArray = np.min(np.where(on_half, np.abs(dist), to_edge), axis=-1)
        return out

    def _paper(self, v: FloatArray, x: FloatArray) -> FloatArray:
        plane = np.abs(x @ self._normals.T)  # eq. (13) for every row
        all_rows = np.min(plane, axis=-1)
        region = self._region_map.region_of(v)
        out = all_rows.copy()
        if np.any(self._region1_mask):
            r1 = np.min(np.where(self._region1_mask, plane, np.inf), axis=-1)
            out = np.where(region == 1, r1, out)
        aux = x @ self._aux.T  # (..., A)
        ahead = np.all(aux > 0.0, axis=-1)
        nearest = np.argmin(np.abs(aux), axis=-1)
        a = self._aux[nearest]
        ad = np.take_along_axis(aux, nearest[..., None], axis=-1)
        proj = x - ad * a
        via_aux = ad[..., 0] + np.min(np.abs(proj @ self._normals.T), axis=-1)
        return np.where(region == 0, np.where(ahead, via_aux, all_rows), out)


def distance_to_discontinuity(
    robot: Robot,
    v: ArrayLike,
    metric: str = "exact",
    yaw_weight_m: float | None = None,
) -> FloatArray:
    """Return the distance of each velocity to the discontinuity set.

    See :class:`DistanceField`, which precomputes everything for repeated calls.
    """
    return _distance_field(robot, metric, yaw_weight_m).distance(v)


@lru_cache(maxsize=64)
def _distance_field(robot: Robot, metric: str, yaw_weight_m: float | None) -> DistanceField:
    return DistanceField(robot, metric, yaw_weight_m)
