"""Occupancy grids, the inflated costmap and footprint collision checks.

The world frame follows REP-103 (x east, y north, yaw counter-clockwise). An
:class:`OccupancyGrid` stores one boolean per square cell; row ``i`` is the y index and
column ``j`` the x index, and cell ``(0, 0)`` has its lower-left corner at ``origin_m``.
:class:`Costmap` precomputes, once, the clearance (distance to the nearest occupied cell,
scipy's Euclidean distance transform) and the inflated cost of every cell, so that
:meth:`Costmap.clearance_at` and :meth:`Costmap.cost_at` are array look-ups that the local
planners can call on tens of thousands of points per cycle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from mpc4wis.errors import ConfigurationError, check_non_negative, check_positive
from mpc4wis.geometry import FloatArray

__all__ = ["MAX_GRID_CELLS", "Costmap", "OccupancyGrid"]

BoolArray = NDArray[np.bool_]
Interpolation = Literal["nearest", "bilinear"]

#: The most cells a grid may have: 100 m x 100 m at 5 cm. Loading a scenario (the costmap's
#: distance transform and a plan to every goal) takes about 3 s at 4 million cells and 17 s
#: at 16 million (Xeon @ 2.60 GHz); far larger grids do not fit in memory.
MAX_GRID_CELLS = 4_000_000


def _check_cells(rows: int, cols: int, resolution_m: object, fix: str) -> None:
    """Refuse a grid of more than :data:`MAX_GRID_CELLS` cells before it is allocated."""
    if rows * cols > MAX_GRID_CELLS:
        raise ConfigurationError(
            f"a grid of {rows:,} x {cols:,} cells at resolution_m = {resolution_m} m has "
            f"{rows * cols:,.0f} cells, over the limit of {MAX_GRID_CELLS:,} (e.g. 100 m x "
            f"100 m at 0.05 m); {fix}"
        )


def _points(xy_m: ArrayLike, name: str = "xy_m") -> FloatArray:
    """Return ``xy_m`` as a float array of shape (..., 2)."""
    xy = np.asarray(xy_m, dtype=np.float64)
    if xy.ndim == 0 or xy.shape[-1] != 2:
        raise ConfigurationError(f"{name}: expected points of shape (..., 2), got {xy.shape}")
    return xy


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """A 2-D occupancy grid in the world frame.

    Parameters
    ----------
    occupied
        (H, W) booleans, True where a cell is an obstacle; row = y index, column = x index.
    resolution_m
        Edge length of one square cell in [m].
    origin_m
        (2,) world ``(x, y)`` of the lower-left corner of cell ``(0, 0)`` in [m].
    """

    occupied: BoolArray
    resolution_m: float
    origin_m: FloatArray = field(default_factory=lambda: np.zeros(2))

    def __post_init__(self) -> None:
        occ = np.array(self.occupied, dtype=bool)
        if occ.ndim != 2 or occ.shape[0] < 2 or occ.shape[1] < 2:
            raise ConfigurationError(
                f"occupied: expected a 2-D grid of at least 2 x 2 cells, got shape {occ.shape}"
            )
        _check_cells(occ.shape[0], occ.shape[1], self.resolution_m, "use a smaller grid")
        occ.setflags(write=False)
        origin = np.array(self.origin_m, dtype=np.float64)
        if origin.shape != (2,) or not np.all(np.isfinite(origin)):
            raise ConfigurationError(f"origin_m: expected 2 finite numbers, got {self.origin_m!r}")
        origin.setflags(write=False)
        object.__setattr__(self, "occupied", occ)
        object.__setattr__(self, "origin_m", origin)
        object.__setattr__(self, "resolution_m", check_positive(self.resolution_m, "resolution_m"))

    # -- geometry --------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)``: number of rows (y) and columns (x)."""
        return (int(self.occupied.shape[0]), int(self.occupied.shape[1]))

    @property
    def bounds_m(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` of the grid in [m]."""
        h, w = self.shape
        x0, y0 = float(self.origin_m[0]), float(self.origin_m[1])
        return (x0, y0, x0 + w * self.resolution_m, y0 + h * self.resolution_m)

    def cell_of(self, xy_m: ArrayLike) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """Return the ``(row, col)`` indices of the cells containing the points (..., 2).

        Indices of points outside the grid lie outside ``[0, H) x [0, W)``.
        """
        xy = _points(xy_m)
        col = np.floor((xy[..., 0] - self.origin_m[0]) / self.resolution_m).astype(np.intp)
        row = np.floor((xy[..., 1] - self.origin_m[1]) / self.resolution_m).astype(np.intp)
        return row, col

    def cell_centres_m(self, row: ArrayLike, col: ArrayLike) -> FloatArray:
        """Return the world ``(x, y)`` (..., 2) of the centres of cells ``(row, col)``."""
        r = np.asarray(row, dtype=np.float64)
        c = np.asarray(col, dtype=np.float64)
        res = self.resolution_m
        return np.stack(
            [self.origin_m[0] + (c + 0.5) * res, self.origin_m[1] + (r + 0.5) * res], axis=-1
        )

    def occupied_at(self, xy_m: ArrayLike) -> BoolArray:
        """Return True for points (..., 2) in an occupied cell or outside the grid."""
        row, col = self.cell_of(xy_m)
        h, w = self.shape
        inside = (row >= 0) & (row < h) & (col >= 0) & (col < w)
        out = np.ones(row.shape, dtype=bool)
        out[inside] = self.occupied[row[inside], col[inside]]
        return out

    # -- constructors ----------------------------------------------------------------------
    @classmethod
    def empty(
        cls,
        bounds_m: Sequence[float],
        resolution_m: float = 0.05,
        border_m: float = 0.0,
    ) -> OccupancyGrid:
        """Return a free grid covering ``bounds_m = (x_min, y_min, x_max, y_max)``.

        Parameters
        ----------
        border_m
            Thickness of an occupied wall along the four edges in [m] (0 = none).
        """
        if len(bounds_m) != 4:
            raise ConfigurationError(
                f"bounds_m: expected [x_min, y_min, x_max, y_max], got {list(bounds_m)!r}"
            )
        x0, y0, x1, y1 = (float(b) for b in bounds_m)
        if not (math.isfinite(x0 + y0 + x1 + y1) and x1 > x0 and y1 > y0):
            raise ConfigurationError(
                f"bounds_m: need finite x_min < x_max and y_min < y_max, got {list(bounds_m)!r}"
            )
        res = check_positive(resolution_m, "resolution_m")
        w = max(2, math.ceil((x1 - x0) / res - 1e-9))
        h = max(2, math.ceil((y1 - y0) / res - 1e-9))
        _check_cells(h, w, res, "shrink bounds_m or raise resolution_m")
        grid = cls(np.zeros((h, w), dtype=bool), res, np.array([x0, y0]))
        border = check_non_negative(border_m, "border_m")
        if border > 0:
            grid = grid.with_rectangles(
                [
                    (x0, y0, x1, y0 + border),
                    (x0, y1 - border, x1, y1),
                    (x0, y0, x0 + border, y1),
                    (x1 - border, y0, x1, y1),
                ]
            )
        return grid

    @classmethod
    def from_rows(
        cls,
        rows: Sequence[str],
        resolution_m: float,
        origin_m: Sequence[float] = (0.0, 0.0),
        occupied_chars: str = "#",
    ) -> OccupancyGrid:
        """Build a grid from ASCII rows, the first row being the top (largest y).

        Every character in ``occupied_chars`` is an obstacle, any other character is free.
        """
        if not rows:
            raise ConfigurationError("rows: an ASCII map needs at least one row")
        width = len(rows[0])
        for i, line in enumerate(rows):
            if len(line) != width:
                raise ConfigurationError(
                    f"rows[{i}]: every row must have {width} characters like row 0, "
                    f"got {len(line)}; pad the rows to the same length"
                )
        _check_cells(len(rows), width, resolution_m, "draw fewer or shorter rows")
        occ = np.array([[ch in occupied_chars for ch in line] for line in rows], dtype=bool)
        return cls(occ[::-1].copy(), resolution_m, np.asarray(origin_m, dtype=np.float64))

    def with_rectangles(self, rectangles: Sequence[Sequence[float]]) -> OccupancyGrid:
        """Return a copy with every axis-aligned ``(x_min, y_min, x_max, y_max)`` occupied.

        A cell is occupied when its centre lies inside a rectangle (edges included), and
        every rectangle occupies at least the cell that contains its centre.
        """
        occ = self.occupied.copy()
        h, w = self.shape
        res = self.resolution_m
        xs = self.origin_m[0] + (np.arange(w) + 0.5) * res
        ys = self.origin_m[1] + (np.arange(h) + 0.5) * res
        for k, rect in enumerate(rectangles):
            if len(rect) != 4:
                raise ConfigurationError(
                    f"rectangles[{k}]: expected [x_min, y_min, x_max, y_max], got {list(rect)!r}"
                )
            x0, y0, x1, y1 = (float(v) for v in rect)
            if not (math.isfinite(x0 + y0 + x1 + y1) and x1 > x0 and y1 > y0):
                raise ConfigurationError(
                    f"rectangles[{k}]: need x_min < x_max and y_min < y_max, got {list(rect)!r}"
                )
            cols = (xs >= x0 - 1e-9) & (xs <= x1 + 1e-9)
            rows = (ys >= y0 - 1e-9) & (ys <= y1 + 1e-9)
            if not cols.any() or not rows.any():
                rc, cc = self.cell_of(np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1)]))
                if 0 <= rc < h and 0 <= cc < w:
                    occ[rc, cc] = True
                continue
            occ[np.ix_(rows, cols)] = True
        return OccupancyGrid(occ, res, self.origin_m)

    def with_circles(self, circles: Sequence[Sequence[float]]) -> OccupancyGrid:
        """Return a copy with every disc ``(x, y, radius)`` occupied (cell centres inside)."""
        occ = self.occupied.copy()
        h, w = self.shape
        centres = self.cell_centres_m(*np.mgrid[0:h, 0:w])
        for k, circle in enumerate(circles):
            if len(circle) != 3 or not float(circle[2]) > 0:
                raise ConfigurationError(
                    f"circles[{k}]: expected [x, y, radius] with radius > 0, got {list(circle)!r}"
                )
            cx, cy, radius = (float(v) for v in circle)
            occ |= np.hypot(centres[..., 0] - cx, centres[..., 1] - cy) <= radius + 1e-9
        return OccupancyGrid(occ, self.resolution_m, self.origin_m)

    def with_walls(self, walls: Sequence[Sequence[float]], thickness_m: float) -> OccupancyGrid:
        """Return a copy with every segment ``(x0, y0, x1, y1)`` drawn as a thick wall.

        A cell is occupied when its centre is within ``thickness_m / 2`` of the segment.
        """
        half = 0.5 * check_positive(thickness_m, "thickness_m")
        half = max(half, 0.5 * self.resolution_m)
        occ = self.occupied.copy()
        h, w = self.shape
        centres = self.cell_centres_m(*np.mgrid[0:h, 0:w])
        for k, wall in enumerate(walls):
            if len(wall) != 4:
                raise ConfigurationError(
                    f"walls[{k}]: expected a segment [x0, y0, x1, y1], got {list(wall)!r}"
                )
            a = np.array(wall[:2], dtype=np.float64)
            b = np.array(wall[2:], dtype=np.float64)
            d = b - a
            length2 = float(d @ d)
            rel = centres - a
            t = np.zeros(rel.shape[:-1]) if length2 == 0 else np.clip(rel @ d / length2, 0, 1)
            dist = np.linalg.norm(rel - t[..., None] * d, axis=-1)
            occ |= dist <= half + 1e-9
        return OccupancyGrid(occ, self.resolution_m, self.origin_m)


class Costmap:
    """An inflated costmap over an :class:`OccupancyGrid` (implements ``CostmapLike``).

    The clearance of a point is its distance to the nearest occupied cell in [m]
    (Euclidean distance transform of the free cells, measured from cell centres and
    reduced by half a cell so that it approximates the distance to the obstacle's edge).
    Everything outside the grid counts as occupied. The cost is 1 (lethal) where the
    clearance is at most ``robot_radius_m`` and decays exponentially to exactly 0 at
    ``inflation_radius_m``.

    Parameters
    ----------
    grid
        The occupancy grid.
    inflation_radius_m
        Clearance in [m] at and beyond which the cost is 0.
    robot_radius_m
        Clearance in [m] at and below which the cost is lethal.
    cost_scaling_1_m
        Decay rate of the cost in [1/m] between the two radii (ROS's
        ``cost_scaling_factor``).
    interpolation
        ``"nearest"`` (default, fastest): the value of the cell that contains each point;
        ``"bilinear"``: bilinear interpolation between cell centres.
    """

    def __init__(
        self,
        grid: OccupancyGrid,
        inflation_radius_m: float = 0.55,
        robot_radius_m: float = 0.3,
        cost_scaling_1_m: float = 10.0,
        interpolation: Interpolation = "nearest",
    ) -> None:
        if not isinstance(grid, OccupancyGrid):
            raise ConfigurationError(f"grid: expected an OccupancyGrid, got {type(grid)!r}")
        self.robot_radius_m = check_non_negative(robot_radius_m, "robot_radius_m")
        self.inflation_radius_m = check_positive(inflation_radius_m, "inflation_radius_m")
        if self.inflation_radius_m <= self.robot_radius_m:
            raise ConfigurationError(
                f"inflation_radius_m: must exceed robot_radius_m ({self.robot_radius_m}), got "
                f"{self.inflation_radius_m}; raise it"
            )
        self.cost_scaling_1_m = check_positive(cost_scaling_1_m, "cost_scaling_1_m")
        if interpolation not in ("nearest", "bilinear"):
            raise ConfigurationError(
                f"interpolation: expected 'nearest' or 'bilinear', got {interpolation!r}"
            )
        self.interpolation: Interpolation = interpolation
        self.grid = grid
        h, w = grid.shape
        res = grid.resolution_m
        # Pad with one occupied ring: outside the map counts as an obstacle.
        padded = np.ones((h + 2, w + 2), dtype=bool)
        padded[1:-1, 1:-1] = grid.occupied
        edt = ndimage.distance_transform_edt(~padded) * res
        clearance = np.where(padded, 0.0, np.maximum(edt - 0.5 * res, 0.0))
        # The padded array (zeros outside) makes look-ups of outside points return 0.
        self._clearance_padded: FloatArray = np.ascontiguousarray(clearance, dtype=np.float64)
        self._clearance_padded.setflags(write=False)
        self._cost_padded = self._cost_from_clearance(self._clearance_padded)
        self._cost_padded.setflags(write=False)
        self._flat_clearance = self._clearance_padded.ravel()
        self._flat_cost = self._cost_padded.ravel()
        self._inv_res = 1.0 / res
        self._ox = float(grid.origin_m[0])
        self._oy = float(grid.origin_m[1])
        self._h = h
        self._w = w

    # -- precomputed grids -----------------------------------------------------------------
    @property
    def clearance_grid_m(self) -> FloatArray:
        """(H, W) read-only clearance of every cell in [m] (0 on obstacles)."""
        return self._clearance_padded[1:-1, 1:-1]

    @property
    def cost_grid(self) -> FloatArray:
        """(H, W) read-only cost of every cell in [0, 1]."""
        return self._cost_padded[1:-1, 1:-1]

    @property
    def lethal_grid(self) -> BoolArray:
        """(H, W) True where the robot's centre cannot be (cost 1)."""
        return self.cost_grid >= 1.0

    def _cost_from_clearance(self, clearance: FloatArray) -> FloatArray:
        r, big_r, k = self.robot_radius_m, self.inflation_radius_m, self.cost_scaling_1_m
        floor = math.exp(-k * (big_r - r))
        decay = (np.exp(-k * (clearance - r)) - floor) / (1.0 - floor)
        cost = np.where(clearance <= r, 1.0, np.where(clearance >= big_r, 0.0, decay))
        return np.clip(cost, 0.0, 1.0)

    # -- look-ups --------------------------------------------------------------------------
    def _nearest(self, flat: FloatArray, xy: FloatArray) -> FloatArray:
        """Nearest-cell look-up in a padded flat array; points outside read the pad (0 or 1)."""
        fx = (xy[..., 0] - self._ox) * self._inv_res + 1.0
        fy = (xy[..., 1] - self._oy) * self._inv_res + 1.0
        col = np.clip(fx, 0.0, self._w + 1.0).astype(np.intp)  # truncation = floor here
        row = np.clip(fy, 0.0, self._h + 1.0).astype(np.intp)
        out: FloatArray = flat[row * (self._w + 2) + col]
        return out

    def _bilinear(self, flat: FloatArray, xy: FloatArray) -> FloatArray:
        """Bilinear interpolation between cell centres of a padded flat array."""
        # Padded index space: the centre of padded cell k lies at k + 0.5 - 0.5 = k.
        fx = np.clip((xy[..., 0] - self._ox) * self._inv_res + 0.5, 0.0, self._w + 0.999999)
        fy = np.clip((xy[..., 1] - self._oy) * self._inv_res + 0.5, 0.0, self._h + 0.999999)
        x0 = fx.astype(np.intp)
        y0 = fy.astype(np.intp)
        tx = fx - x0
        ty = fy - y0
        stride = self._w + 2
        i00 = y0 * stride + x0
        g00 = flat[i00]
        g01 = flat[i00 + 1]
        g10 = flat[i00 + stride]
        g11 = flat[i00 + stride + 1]
        low = g00 + (g01 - g00) * tx
        high = g10 + (g11 - g10) * tx
        out: FloatArray = low + (high - low) * ty
        return out

    def clearance_at(
        self, xy_m: ArrayLike, interpolation: Interpolation | None = None
    ) -> FloatArray:
        """Return the clearance in [m] at points (..., 2); 0 outside the map and on obstacles.

        Parameters
        ----------
        xy_m
            (..., 2) world points in [m].
        interpolation
            Override the costmap's default (``"nearest"`` or ``"bilinear"``).
        """
        xy = _points(xy_m)
        mode = interpolation or self.interpolation
        if mode == "nearest":
            return self._nearest(self._flat_clearance, xy)
        value = self._bilinear(self._flat_clearance, xy)
        # Outside the map (or on an obstacle cell) the clearance is exactly 0.
        return np.where(self._nearest(self._flat_clearance, xy) > 0.0, value, 0.0)

    def cost_at(self, xy_m: ArrayLike, interpolation: Interpolation | None = None) -> FloatArray:
        """Return the inflated cost in [0, 1] at points (..., 2); 1 = lethal, never NaN."""
        xy = _points(xy_m)
        mode = interpolation or self.interpolation
        if mode == "nearest":
            return self._nearest(self._flat_cost, xy)
        return self._cost_from_clearance(self.clearance_at(xy, "bilinear"))

    def collides(self, pose_or_poses: ArrayLike, footprint_radius_m: float = 0.3) -> BoolArray:
        """Return True where a circular footprint at the pose(s) overlaps an obstacle.

        Parameters
        ----------
        pose_or_poses
            (..., 3) poses ``(x, y, yaw)`` or (..., 2) positions in [m]; the yaw of a
            circular footprint does not matter.
        footprint_radius_m
            Radius of the footprint in [m].
        """
        pts = np.asarray(pose_or_poses, dtype=np.float64)
        if pts.ndim == 0 or pts.shape[-1] not in (2, 3):
            raise ConfigurationError(
                f"pose_or_poses: expected shape (..., 3) or (..., 2), got {pts.shape}"
            )
        radius = check_non_negative(footprint_radius_m, "footprint_radius_m")
        clearance = self.clearance_at(pts[..., :2], "bilinear")
        return np.asarray(clearance < radius, dtype=bool)

    def is_free(self, xy_m: ArrayLike, margin_m: float = 0.0) -> BoolArray:
        """Return True where the robot's centre may be: clearance > robot radius + margin."""
        clearance = self.clearance_at(xy_m, "bilinear")
        return np.asarray(clearance > self.robot_radius_m + margin_m, dtype=bool)
