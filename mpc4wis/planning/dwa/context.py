"""The local plan and the per-cycle context the critics read."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from mpc4wis.errors import ConfigurationError
from mpc4wis.geometry import FloatArray
from mpc4wis.planning.dwa.core import DwaSettings

if TYPE_CHECKING:
    from mpc4wis.model import Robot
    from mpc4wis.planning.interfaces import PlannerContext

__all__ = ["DwaContext", "PathGeometry"]


class PathGeometry:
    """A polyline with vectorised point projection (distance and arc length).

    Parameters
    ----------
    points
        (K, 2) vertices in [m], K >= 1.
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
        # float32 copies relative to the first vertex for the nearest-segment search.
        self._centre = p[0].copy()
        rel = self.starts - self._centre
        self._f32 = tuple(
            np.asarray(x, dtype=np.float32)
            for x in (rel[:, 0], rel[:, 1], self.deltas[:, 0], self.deltas[:, 1], self._inv_len2)
        )

    @property
    def length_m(self) -> float:
        """Total arc length in [m]."""
        return float(self.cumulative[-1])

    @property
    def end(self) -> FloatArray:
        """(2,) the last vertex."""
        return self.points[-1]

    def project(self, xy: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Return the distance to the polyline and the arc length of the foot point.

        Parameters
        ----------
        xy
            (P, 2) points.

        Returns
        -------
        tuple
            ``(distance (P,), arc_length (P,))`` in [m].
        """
        q = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        # Find the nearest segment in float32 (in place, (P, K-1) arrays) ...
        sx, sy, dx, dy, inv = self._f32
        centre = self._centre
        qx = (q[:, 0:1] - centre[0]).astype(np.float32)
        qy = (q[:, 1:2] - centre[1]).astype(np.float32)
        rx = qx - sx
        ry = qy - sy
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
        # ... then measure the distance to that segment in float64.
        start, delta = self.starts[k], self.deltas[k]
        rel = q - start
        t = np.clip(np.einsum("ij,ij->i", rel, delta) * self._inv_len2[k], 0.0, 1.0)
        err = rel - t[:, None] * delta
        dist = np.sqrt(np.einsum("ij,ij->i", err, err))
        arc = self.cumulative[k] + t * self.lengths[k]
        return dist, arc

    def point_at(self, arc_m: float) -> FloatArray:
        """(2,) the point at arc length ``arc_m`` (clipped to the ends)."""
        s = float(np.clip(arc_m, 0.0, self.length_m))
        k = int(
            np.clip(
                np.searchsorted(self.cumulative, s, side="right") - 1, 0, self.lengths.size - 1
            )
        )
        u = (s - self.cumulative[k]) / max(float(self.lengths[k]), 1e-18)
        return self.starts[k] + min(u, 1.0) * self.deltas[k]


def _local_plan(
    path: FloatArray, robot_xy: FloatArray, settings: DwaSettings
) -> tuple[FloatArray, bool]:
    """Prune the global path to the local plan; return it and whether it reaches the end."""
    if path.shape[0] < 2:
        return path.reshape(-1, 2), True
    full = PathGeometry(path)
    reach = settings.prune_search_m + float(np.hypot(*(robot_xy - path[0])))
    search = full.cumulative[:-1] <= reach
    search[0] = True
    n_seg = int(np.flatnonzero(search)[-1]) + 1
    head = PathGeometry(path[: n_seg + 1])
    _, s0 = head.project(robot_xy[None])
    start = float(s0[0])
    stop = start + settings.local_plan_length_m
    reaches_end = stop >= full.length_m
    inner = (full.cumulative > start) & (full.cumulative < stop)
    pts = [full.point_at(start)[None], path[inner], full.point_at(stop)[None]]
    local = np.vstack(pts)
    # Thin to the requested spacing, keeping both ends.
    keep = [0]
    for i in range(1, local.shape[0] - 1):
        if np.hypot(*(local[i] - local[keep[-1]])) >= settings.path_spacing_m:
            keep.append(i)
    keep.append(local.shape[0] - 1)
    return local[keep], reaches_end


@dataclass(frozen=True, eq=False)
class DwaContext:
    """What the critics read in one cycle: the planner context and derived geometry.

    Attributes
    ----------
    planner
        The :class:`~mpc4wis.planning.interfaces.PlannerContext` of this cycle.
    settings
        The planner settings.
    local_path
        The local plan (pruned global path, extended by the forward-point distance
        beyond its end along its last direction so that nose points past the local goal
        project onto it).
    local_goal
        (2,) the end of the local plan (before the extension) in [m].
    local_goal_arc_m
        Arc length of the local goal along ``local_path``.
    reaches_goal
        True when the local plan ends at the end of the global path.
    goal_distance_m
        Straight-line distance from the robot to the active goal in [m].
    heading_blend
        In [0, 1]: 0 far from a goal with a yaw (or without one), rising to 1 at the
        goal; the heading critic scales with it and the alignment critics with its
        complement.
    window
        ``(lo, hi)`` the dynamic window of this cycle.
    """

    planner: PlannerContext
    settings: DwaSettings
    local_path: PathGeometry
    local_goal: FloatArray
    local_goal_arc_m: float
    reaches_goal: bool
    goal_distance_m: float
    heading_blend: float
    window: tuple[FloatArray, FloatArray]

    @property
    def robot(self) -> Robot:
        """The drive."""
        return self.planner.robot

    @classmethod
    def build(
        cls,
        context: PlannerContext,
        settings: DwaSettings,
        window: tuple[FloatArray, FloatArray],
    ) -> DwaContext:
        """Derive the local plan, the local goal and the heading blend from a context."""
        pose = np.asarray(context.pose, dtype=np.float64)
        goal_xy = context.goal.xy
        path = np.asarray(context.path, dtype=np.float64).reshape(-1, 2)
        if path.shape[0] == 0:
            path = np.vstack([pose[:2], goal_xy])
        local, reaches = _local_plan(path, pose[:2], settings)
        geometry = PathGeometry(local)
        goal_arc = geometry.length_m
        # Extend beyond the local goal along the last segment direction.
        if geometry.lengths.size and geometry.lengths[-1] > 1e-9:
            direction = geometry.deltas[-1] / geometry.lengths[-1]
        else:
            offset = geometry.end - pose[:2]
            norm = float(np.hypot(*offset))
            direction = (
                offset / norm if norm > 1e-9 else np.array([math.cos(pose[2]), math.sin(pose[2])])
            )
        extension = max(settings.forward_point_distance_m, settings.path_spacing_m)
        extended = PathGeometry(np.vstack([local, geometry.end + extension * direction]))
        goal_distance = float(np.hypot(*(goal_xy - pose[:2])))
        blend = 0.0
        if context.goal.yaw_rad is not None and reaches:
            blend = float(np.clip(1.0 - goal_distance / settings.goal_heading_activation_m, 0, 1))
        return cls(
            planner=context,
            settings=settings,
            local_path=extended,
            local_goal=geometry.end.copy(),
            local_goal_arc_m=goal_arc,
            reaches_goal=reaches,
            goal_distance_m=goal_distance,
            heading_blend=blend,
            window=window,
        )
