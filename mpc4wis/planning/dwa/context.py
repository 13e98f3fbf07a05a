"""The local plan and the per-cycle context the critics read."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from mpc4wis.geometry import FloatArray, Polyline
from mpc4wis.planning.dwa.core import DwaSettings

if TYPE_CHECKING:
    from mpc4wis.model import Robot
    from mpc4wis.planning.interfaces import PlannerContext

__all__ = ["DwaContext"]


def _local_plan(
    path: FloatArray, robot_xy: FloatArray, settings: DwaSettings
) -> tuple[FloatArray, bool]:
    """Prune the global path to the local plan; return it and whether it reaches the end."""
    if path.shape[0] < 2:
        return path.reshape(-1, 2), True
    full = Polyline(path)
    vertices = full.points
    reach = settings.prune_search_m + float(np.hypot(*(robot_xy - vertices[0])))
    search = full.cumulative[:-1] <= reach
    search[0] = True
    n_seg = int(np.flatnonzero(search)[-1]) + 1
    start = Polyline(vertices[: n_seg + 1]).arc_of(robot_xy)
    stop = start + settings.local_plan_length_m
    reaches_end = stop >= full.length_m
    inner = (full.cumulative > start) & (full.cumulative < stop)
    pts = [full.point_at(start)[None], vertices[inner], full.point_at(stop)[None]]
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
    local_path: Polyline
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
        geometry = Polyline(local)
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
        extended = Polyline(np.vstack([local, geometry.end + extension * direction]))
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
