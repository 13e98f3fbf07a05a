"""The global planner: Dijkstra on the inflated costmap, smoothed and densely resampled.

The planner works on the costmap's cells, optionally coarsened to ``planning_resolution_m``
(each coarse cell takes the worst cost of the fine cells it covers, so coarsening never
opens a passage). Nodes are the non-lethal cells, 8-connected; an edge costs its length
times ``1 + cost_weight * mean cost of its two cells``. The graph is built once per planner
(:mod:`scipy.sparse.csgraph`), and one Dijkstra run from each goal is cached: replanning at
1 Hz towards the same goal from wherever the robot is costs only a walk along the cached
predecessor tree.
"""

from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import sparse
from scipy.sparse import csgraph

from mpc4wis.errors import ConfigurationError, InfeasibleProblemError
from mpc4wis.geometry import FloatArray
from mpc4wis.planning.costmap import Costmap

__all__ = ["GlobalPlanner"]


_AUTO_PLANNING_RESOLUTION_M = 0.1


class GlobalPlanner:
    """Shortest paths on a :class:`~mpc4wis.planning.costmap.Costmap`.

    Parameters
    ----------
    costmap
        The inflated costmap; lethal cells (cost 1) are never entered.
    replan_period_s
        How often the closed loop should call :meth:`plan` in [s] (1 Hz, the paper's rate);
        :meth:`due` tells when the next plan is due.
    planning_resolution_m
        Cell size of the planning graph in [m], a multiple of the costmap's resolution.
        None = the largest multiple not above 0.1 m (0.1 m for a 0.05 m costmap: a 20 m x
        20 m map then plans in about 10 ms and replans towards the same goal in 3 ms).
    cost_weight
        ``k`` in the edge cost ``length * (1 + k * cost)``: how strongly paths keep away
        from obstacles.
    spacing_m
        Spacing of the returned path's samples in [m].
    smoothing_m
        Length in [m] of the moving-average window that removes the grid's staircase
        (0 = no smoothing); a smoothed sample is kept only where it is not lethal.
    snap_radius_m
        A start inside a lethal cell (the robot grazing an obstacle, or a noisy pose) is
        connected to the nearest reachable free cell within this distance in [m]; farther
        away the plan is infeasible. A goal must lie outside the costmap's lethal zone; it
        is only snapped when the coarser planning grid marks its cell lethal.
    """

    def __init__(
        self,
        costmap: Costmap,
        replan_period_s: float = 1.0,
        planning_resolution_m: float | None = None,
        cost_weight: float = 3.0,
        spacing_m: float = 0.05,
        smoothing_m: float = 0.4,
        snap_radius_m: float = 0.5,
    ) -> None:
        if not isinstance(costmap, Costmap):
            raise ConfigurationError(f"costmap: expected a Costmap, got {type(costmap)!r}")
        for key, value, low in (
            ("replan_period_s", replan_period_s, 0.0),
            ("spacing_m", spacing_m, 0.0),
        ):
            if not (math.isfinite(value) and value > low):
                raise ConfigurationError(f"{key}: must be a positive number, got {value!r}")
        for key, value in (
            ("cost_weight", cost_weight),
            ("smoothing_m", smoothing_m),
            ("snap_radius_m", snap_radius_m),
        ):
            if not (math.isfinite(value) and value >= 0):
                raise ConfigurationError(f"{key}: must be a finite number >= 0, got {value!r}")
        self.costmap = costmap
        self.replan_period_s = float(replan_period_s)
        self.cost_weight = float(cost_weight)
        self.spacing_m = float(spacing_m)
        self.smoothing_m = float(smoothing_m)
        self.snap_radius_m = float(snap_radius_m)
        grid = costmap.grid
        res = grid.resolution_m
        factor = max(1, math.floor(_AUTO_PLANNING_RESOLUTION_M / res + 1e-9))
        if planning_resolution_m is not None:
            ratio = planning_resolution_m / res
            factor = round(ratio)
            if factor < 1 or abs(ratio - factor) > 1e-6:
                raise ConfigurationError(
                    f"planning_resolution_m: must be a multiple of the costmap resolution "
                    f"{res} m, got {planning_resolution_m!r}"
                )
        self.planning_resolution_m = res * factor
        self._samples_per_m = 2.0 / res
        self._factor = factor
        cost = costmap.cost_grid
        if factor > 1:
            h, w = cost.shape
            hc, wc = math.ceil(h / factor), math.ceil(w / factor)
            padded = np.ones((hc * factor, wc * factor))
            padded[:h, :w] = cost
            cost = padded.reshape(hc, factor, wc, factor).max(axis=(1, 3))
        self._cost = np.asarray(cost, dtype=np.float64)
        self._free = self._cost < 1.0
        self._graph = self._build_graph()
        self._trees: OrderedDict[int, tuple[FloatArray, list[int]]] = OrderedDict()
        self._last_plan_t_s: float | None = None
        self.last_path: FloatArray | None = None

    # -- graph -----------------------------------------------------------------------------
    def _build_graph(self) -> sparse.csr_matrix:
        h, w = self._cost.shape
        res = self.planning_resolution_m
        index = np.arange(h * w).reshape(h, w)
        rows: list[NDArray[np.intp]] = []
        cols: list[NDArray[np.intp]] = []
        weights: list[FloatArray] = []
        for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
            r0 = slice(0, h - dr)
            r1 = slice(dr, h)
            c0 = slice(max(0, -dc), w - max(0, dc))
            c1 = slice(max(0, dc), w - max(0, -dc))
            a = index[r0, c0]
            b = index[r1, c1]
            ok = self._free[r0, c0] & self._free[r1, c1]
            if dr and dc:  # no corner cutting between two blocked cells
                ok &= self._free[r0, c1] | self._free[r1, c0]
            length = res * math.hypot(dr, dc)
            mean_cost = 0.5 * (self._cost[r0, c0] + self._cost[r1, c1])
            wgt = length * (1.0 + self.cost_weight * mean_cost)
            rows.append(a[ok])
            cols.append(b[ok])
            weights.append(wgt[ok])
        r = np.concatenate(rows)
        c = np.concatenate(cols)
        wv = np.concatenate(weights)
        graph = sparse.coo_matrix(
            (np.concatenate([wv, wv]), (np.concatenate([r, c]), np.concatenate([c, r]))),
            shape=(h * w, h * w),
        )
        return graph.tocsr()

    def _cell(self, xy: FloatArray) -> tuple[int, int]:
        grid = self.costmap.grid
        res = self.planning_resolution_m
        col = math.floor((float(xy[0]) - float(grid.origin_m[0])) / res)
        row = math.floor((float(xy[1]) - float(grid.origin_m[1])) / res)
        return row, col

    def _centre(self, rows: NDArray[np.intp], cols: NDArray[np.intp]) -> FloatArray:
        grid = self.costmap.grid
        res = self.planning_resolution_m
        return np.stack(
            [grid.origin_m[0] + (cols + 0.5) * res, grid.origin_m[1] + (rows + 0.5) * res],
            axis=-1,
        )

    def _snap(self, xy: FloatArray, reachable: NDArray[np.bool_] | None, what: str) -> int:
        """Return the node of the cell at ``xy``, or of the nearest allowed cell nearby."""
        h, w = self._free.shape
        row, col = self._cell(xy)
        allowed = self._free if reachable is None else reachable
        if 0 <= row < h and 0 <= col < w and allowed[row, col]:
            return int(row * w + col)
        radius_cells = math.ceil(self.snap_radius_m / self.planning_resolution_m)
        r0, r1 = max(0, row - radius_cells), min(h, row + radius_cells + 1)
        c0, c1 = max(0, col - radius_cells), min(w, col + radius_cells + 1)
        if r0 < r1 and c0 < c1:
            window = allowed[r0:r1, c0:c1]
            if window.any():
                rr, cc = np.nonzero(window)
                centres = self._centre(rr + r0, cc + c0)
                dist = np.linalg.norm(centres - xy, axis=1)
                k = int(np.argmin(dist))
                if dist[k] <= self.snap_radius_m + self.planning_resolution_m:
                    return int((rr[k] + r0) * w + cc[k] + c0)
        raise InfeasibleProblemError(
            f"{what} {xy.tolist()}: no free cell within snap_radius_m={self.snap_radius_m} m "
            "(it lies in an obstacle's lethal zone or outside the map); move it into free space"
        )

    def _tree(self, goal_node: int) -> tuple[FloatArray, list[int]]:
        cached = self._trees.get(goal_node)
        if cached is not None:
            self._trees.move_to_end(goal_node)
            return cached
        dist, pred = csgraph.dijkstra(
            self._graph, directed=False, indices=goal_node, return_predecessors=True
        )
        tree = (np.asarray(dist, dtype=np.float64), np.asarray(pred, dtype=np.int64).tolist())
        self._trees[goal_node] = tree
        if len(self._trees) > 16:
            self._trees.popitem(last=False)
        return tree

    # -- public ----------------------------------------------------------------------------
    def due(self, t_s: float) -> bool:
        """Return True when a plan at time ``t_s`` [s] is due (first call, or a period later)."""
        return self._last_plan_t_s is None or t_s - self._last_plan_t_s >= (
            self.replan_period_s - 1e-9
        )

    def plan(
        self, start_xy: ArrayLike, goal_xy: ArrayLike, t_s: float | None = None
    ) -> FloatArray:
        """Return a smoothed world-frame path (M, 2) from ``start_xy`` to ``goal_xy``.

        Parameters
        ----------
        start_xy, goal_xy
            World positions in [m].
        t_s
            Time of the plan in [s], recorded for :meth:`due` (optional).

        Returns
        -------
        numpy.ndarray
            (M, 2) points ``spacing_m`` apart (M >= 2), first the start, last the goal.

        Raises
        ------
        InfeasibleProblemError
            When the goal (or the start) lies in an obstacle or no path connects them.
        """
        start = np.array(start_xy, dtype=np.float64).reshape(-1)
        goal = np.array(goal_xy, dtype=np.float64).reshape(-1)
        if start.shape != (2,) or goal.shape != (2,):
            raise ConfigurationError(
                f"start_xy / goal_xy: expected (x, y) each, got {start.shape} and {goal.shape}"
            )
        if not (np.all(np.isfinite(start)) and np.all(np.isfinite(goal))):
            raise ConfigurationError("start_xy / goal_xy: must be finite")
        if float(self.costmap.cost_at(goal)) >= 1.0:
            raise InfeasibleProblemError(
                f"goal_xy {goal.tolist()}: lies in an obstacle, in its lethal zone (closer than "
                f"robot_radius_m = {self.costmap.robot_radius_m} m) or outside the map; move "
                "the goal into free space"
            )
        goal_node = self._snap(goal, None, "goal_xy")
        dist, pred = self._tree(goal_node)
        h, w = self._free.shape
        reachable = np.isfinite(dist).reshape(h, w)
        try:
            start_node = self._snap(start, reachable, "start_xy")
        except InfeasibleProblemError as exc:
            raise InfeasibleProblemError(
                f"no path from start_xy {start.tolist()} to goal_xy {goal.tolist()}: the goal "
                "is not reachable from the start through free space"
            ) from exc
        nodes = [start_node]
        node = start_node
        while node != goal_node:
            node = pred[node]
            if node < 0:  # pragma: no cover - excluded by the reachability check
                raise InfeasibleProblemError("no path: broken predecessor tree")
            nodes.append(node)
        idx = np.asarray(nodes)
        cells = self._centre(idx // w, idx % w)
        points = np.vstack([start, cells, goal])
        points = self._shortcut(points)
        path = self._smooth(self._resample(points))
        path[0], path[-1] = start, goal
        path = self._resample(path)
        if t_s is not None:
            self._last_plan_t_s = float(t_s)
        self.last_path = path
        return path

    def path_length_m(self, start_xy: ArrayLike, goal_xy: ArrayLike) -> float:
        """Return the length in [m] of the planned path from ``start_xy`` to ``goal_xy``."""
        path = self.plan(start_xy, goal_xy)
        return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())

    # -- path post-processing --------------------------------------------------------------
    def _resample(self, points: FloatArray) -> FloatArray:
        seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
        keep = np.concatenate([[True], seg > 1e-9])
        points = points[keep]
        if len(points) < 2:
            return np.vstack([points[0], points[0]])
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
        n = max(2, math.ceil(s[-1] / self.spacing_m) + 1)
        t = np.linspace(0.0, s[-1], n)
        return np.stack([np.interp(t, s, points[:, 0]), np.interp(t, s, points[:, 1])], axis=1)

    def _segment_cost(self, a: FloatArray, b: FloatArray) -> float:
        """Return the largest cost along the straight segment from ``a`` to ``b``."""
        d = b - a
        length = math.hypot(float(d[0]), float(d[1]))
        n = max(2, math.ceil(length * self._samples_per_m) + 1)
        t = np.arange(n, dtype=np.float64) * (1.0 / (n - 1))
        return float(self.costmap.cost_at(a + t[:, None] * d).max())

    def _shortcut(self, points: FloatArray) -> FloatArray:
        """Remove the grid's zig-zag: replace runs of points by straight segments.

        From each kept point the farthest later point is taken whose straight segment is
        no costlier (largest cost along it) than the grid path it replaces, so a shortcut
        never brings the path closer to an obstacle than the optimal grid path went.
        """
        n = len(points)
        if n <= 2:
            return points
        cell_cost = self.costmap.cost_at(points)
        # The first and last points may be snapped from the lethal zone: never worse than it.
        kept = [0]
        i = 0
        while i < n - 1:
            best = i + 1
            step = 1
            # Exponential search for a reachable far point, then bisection.
            lo, hi = i + 1, None
            while True:
                j = min(n - 1, i + step)
                allowed = float(cell_cost[i : j + 1].max()) + 1e-9
                if self._segment_cost(points[i], points[j]) <= allowed:
                    lo = j
                    if j == n - 1:
                        break
                    step *= 2
                else:
                    hi = j
                    break
            if hi is not None:
                while hi - lo > 1:
                    mid = (lo + hi) // 2
                    allowed = float(cell_cost[i : mid + 1].max()) + 1e-9
                    if self._segment_cost(points[i], points[mid]) <= allowed:
                        lo = mid
                    else:
                        hi = mid
            best = lo
            kept.append(best)
            i = best
        return points[kept]

    def _smooth(self, path: FloatArray) -> FloatArray:
        half = round(0.5 * self.smoothing_m / self.spacing_m)
        if half < 1 or len(path) < 3:
            return path
        window = 2 * half + 1
        kernel = np.ones(window) / window
        padded = np.vstack([np.repeat(path[:1], half, 0), path, np.repeat(path[-1:], half, 0)])
        smooth = np.stack(
            [np.convolve(padded[:, i], kernel, mode="valid") for i in range(2)], axis=1
        )
        ok = self.costmap.cost_at(smooth, "bilinear") < 1.0
        out = np.where(ok[:, None], smooth, path)
        return self._resample(out)
