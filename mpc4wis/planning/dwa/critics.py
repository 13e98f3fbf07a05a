"""The critic interface and the stock critics of the DWA reference planner.

A critic scores every candidate of one cycle at once: ``prepare(context)`` reads the
cycle's :class:`~mpc4wis.planning.dwa.context.DwaContext`, ``score(trajectories)``
returns one cost per sample, where a negative, infinite or NaN cost marks the sample
inadmissible (DWB's ``IllegalTrajectoryException``). The planner adds ``scale · cost``
over the chain, as DWB does, and after choosing a command tells every critic with
``debrief(velocity)``.

The stock chain mirrors ROS 1 ``dwa_local_planner``: path distance, goal distance, path
alignment and goal alignment at the forward point, the obstacle cost along the
trajectory and the oscillation guard, plus a heading critic towards a goal yaw (Nav2's
``RotateToGoal``), which a holonomic base needs because it reaches goals sideways.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np

from mpc4wis.errors import ConfigurationError
from mpc4wis.geometry import FloatArray, wrap_angle, wrap_angles
from mpc4wis.planning.dwa.context import DwaContext
from mpc4wis.planning.dwa.core import Trajectories

__all__ = [
    "BaseCritic",
    "Critic",
    "GoalAlignCritic",
    "GoalDistCritic",
    "GoalHeadingCritic",
    "ObstacleCritic",
    "OscillationCritic",
    "PathAlignCritic",
    "PathDistCritic",
    "stock_critics",
]


@runtime_checkable
class Critic(Protocol):
    """One term of the DWA cost (Nav2 DWB's ``TrajectoryCritic``)."""

    name: str
    scale: float

    def reset(self) -> None:
        """Forget all state before a new run."""
        ...

    def prepare(self, context: DwaContext) -> None:
        """Read what this cycle's scoring needs from the context."""
        ...

    def score(self, traj: Trajectories) -> FloatArray:
        """Return (S,) costs; negative, infinite or NaN = inadmissible."""
        ...

    def debrief(self, velocity: FloatArray) -> None:
        """Learn the command the planner chose this cycle."""
        ...


class BaseCritic:
    """Shared parts of the critics: a name, a scale and no-op hooks.

    Parameters
    ----------
    scale
        Weight of the critic's cost in the sum (>= 0); None = the class's
        ``default_scale`` (the ROS / Nav2 default of the stock critics).
    name
        Label used in diagnostics; defaults to the class's ``default_name``.
    """

    default_name = "critic"
    default_scale = 1.0

    def __init__(self, scale: float | None = None, name: str | None = None) -> None:
        if scale is None:
            scale = self.default_scale
        if not (isinstance(scale, int | float) and math.isfinite(scale) and scale >= 0):
            raise ConfigurationError(f"scale: must be a finite number >= 0, got {scale!r}")
        self.scale = float(scale)
        self.name = name or self.default_name
        self._context: DwaContext | None = None

    @property
    def context(self) -> DwaContext:
        """The context of the present cycle (after :meth:`prepare`)."""
        if self._context is None:
            raise ConfigurationError(f"{self.name}: call prepare(context) before score()")
        return self._context

    def reset(self) -> None:
        """Forget all state before a new run."""
        self._context = None

    def prepare(self, context: DwaContext) -> None:
        """Keep the context for :meth:`score`."""
        self._context = context

    def score(self, traj: Trajectories) -> FloatArray:  # pragma: no cover - abstract
        """Return (S,) costs."""
        raise NotImplementedError

    def debrief(self, velocity: FloatArray) -> None:
        """Learn the chosen command (no-op by default)."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, scale={self.scale})"


def _projection(traj: Trajectories, context: DwaContext, which: str) -> tuple[FloatArray, ...]:
    """Project the end points (``"end"``) or nose points (``"nose"``) onto the local path."""

    def compute() -> tuple[FloatArray, FloatArray]:
        if which == "end":
            pts = traj.end_poses[:, :2]
        else:
            pts = traj.nose_points(context.settings.forward_point_distance_m)
        return context.local_path.project(pts)

    out: tuple[FloatArray, ...] = traj.cached(f"project:{which}:{id(context)}", compute)
    return out


class PathDistCritic(BaseCritic):
    """Distance of each trajectory's end point to the local path in [m] (ROS path_costs).

    Its weight per metre is ROS's ``path_distance_bias`` 32 (ROS multiplies the bias by the
    costmap resolution because it counts distances in cells; here they are in metres),
    Nav2 DWB's ``PathDist.scale`` 32.
    """

    default_name = "PathDist"
    default_scale = 32.0

    def score(self, traj: Trajectories) -> FloatArray:
        """Return the end point's distance to the path."""
        dist, _ = _projection(traj, self.context, "end")
        return dist


class GoalDistCritic(BaseCritic):
    """Distance from the end point to the local goal, measured along the path, in [m].

    ROS measures it on the grid (a wavefront from the local goal); along a collision-free
    path the same quantity is the arc length still to go from the end point's foot on the
    path plus its lateral offset, so overshooting the goal costs as much as falling short.
    Its weight per metre is ROS's ``goal_distance_bias`` 24 (Nav2 ``GoalDist.scale``).
    """

    default_name = "GoalDist"
    default_scale = 24.0

    def score(self, traj: Trajectories) -> FloatArray:
        """Return ``|s_goal - s(end)| + d(end)``."""
        ctx = self.context
        dist, arc = _projection(traj, ctx, "end")
        return np.abs(ctx.local_goal_arc_m - arc) + dist


def _alignment_factor(ctx: DwaContext) -> float:
    """Weight of the forward-point critics: 0 within the forward distance of the goal."""
    if ctx.reaches_goal:
        fwd = ctx.settings.forward_point_distance_m
        to_goal = float(np.hypot(*(ctx.local_goal - np.asarray(ctx.planner.pose[:2]))))
        if to_goal <= fwd:
            return 0.0
    return 1.0 - ctx.heading_blend


class PathAlignCritic(BaseCritic):
    """Distance of the nose point (forward point of the end pose) to the path in [m].

    Keeps the robot facing along the path (ROS ``alignment_costs_``); switched off within
    the forward-point distance of the goal and faded out near a goal with a yaw. ROS
    scales ``alignment_costs_`` by the path bias: 32 per metre (Nav2 ``PathAlign.scale``).
    """

    default_name = "PathAlign"
    default_scale = 32.0

    def score(self, traj: Trajectories) -> FloatArray:
        """Return the nose point's distance to the path."""
        factor = _alignment_factor(self.context)
        if factor == 0.0:
            return np.zeros(traj.n_samples)
        dist, _ = _projection(traj, self.context, "nose")
        return factor * dist


class GoalAlignCritic(BaseCritic):
    """Distance of the nose point to the front goal (the local goal pushed ahead) in [m].

    ROS ``goal_front_costs_``: the target is the local goal moved the forward-point
    distance further along the path; measured like :class:`GoalDistCritic`. ROS scales
    it by the goal bias: 24 per metre (Nav2 ``GoalAlign.scale``).
    """

    default_name = "GoalAlign"
    default_scale = 24.0

    def score(self, traj: Trajectories) -> FloatArray:
        """Return ``|s_goal + fwd - s(nose)| + d(nose)``."""
        ctx = self.context
        factor = _alignment_factor(ctx)
        if factor == 0.0:
            return np.zeros(traj.n_samples)
        dist, arc = _projection(traj, ctx, "nose")
        target = ctx.local_goal_arc_m + ctx.settings.forward_point_distance_m
        return factor * (np.abs(target - arc) + dist)


class ObstacleCritic(BaseCritic):
    """Largest costmap cost along the trajectory; lethal cells make it inadmissible.

    A pose is lethal where the costmap cost is 1 or the robot's footprint
    (:attr:`PlannerContext.footprint`) overlaps an obstacle (ROS's
    ``ObstacleCostFunction`` with ``sum_scores`` off). The footprint look-up is skipped
    when the costmap exposes a ``robot_radius_m`` (its lethal radius) at least as large
    as the footprint's circumscribed radius. Its
    weight per unit of cost in [0, 1] is ROS's ``occdist_scale`` 0.01 per cost unit on
    its 0..254 scale, i.e. 0.01 · 254 = 2.54.
    """

    default_name = "Obstacle"
    default_scale = 2.54

    def score(self, traj: Trajectories) -> FloatArray:
        """Return the maximum cost in [0, 1] over each rollout, or inf where it collides."""
        ctx = self.context
        xy = traj.poses[:, :, :2]
        costmap = ctx.planner.costmap
        cost = np.asarray(costmap.cost_at(xy), dtype=np.float64)
        worst = np.max(cost, axis=1)
        lethal = worst >= 1.0
        footprint = ctx.planner.footprint
        radius = footprint.circumscribed_radius_m
        # A costmap whose lethal radius covers the footprint already marks those poses.
        lethal_radius = getattr(costmap, "robot_radius_m", None)
        covered = isinstance(lethal_radius, int | float) and radius <= lethal_radius
        if radius > 0 and not covered:
            lethal |= np.any(footprint.collides(costmap, traj.poses), axis=1)
        return np.where(lethal, np.inf, worst)


class GoalHeadingCritic(BaseCritic):
    """Heading error of the end pose to the goal yaw in [rad], blended in near the goal.

    Nav2's ``RotateToGoal`` only acts within the goal tolerance; a holonomic base can turn
    while it translates, so the weight ramps from 0 at ``goal_heading_activation_m`` to 1
    at the goal (see :attr:`DwaContext.heading_blend`). Its weight per radian is Nav2's
    ``RotateToGoal.scale`` 32.
    """

    default_name = "GoalHeading"
    default_scale = 32.0

    def score(self, traj: Trajectories) -> FloatArray:
        """Return ``blend · |wrap(yaw_end - yaw_goal)|``."""
        ctx = self.context
        yaw = ctx.planner.goal.yaw_rad
        if yaw is None or ctx.heading_blend == 0.0:
            return np.zeros(traj.n_samples)
        return ctx.heading_blend * np.abs(wrap_angles(traj.end_poses[:, 2] - yaw))


class OscillationCritic(BaseCritic):
    """Forbid reversing a velocity component again before the robot has moved on.

    After the sign of the commanded vx flips (or of vy / wz while vx is below
    ``x_only_threshold``), commands with the old sign are inadmissible until the robot
    has moved ``reset_dist_m`` or turned ``reset_angle_rad`` (DWB ``OscillationCritic``).

    Parameters
    ----------
    reset_dist_m, reset_angle_rad
        Motion that resets the flags (ROS ``oscillation_reset_dist`` 0.05 m,
        ``oscillation_reset_angle`` 0.2 rad).
    x_only_threshold_m_s
        vy and wz flags are only set while |vx| is at most this.
    deadband
        Components smaller than this (m/s or rad/s) have no sign: they neither set a
        flag nor violate one. Without it a grid sample of a window centred on a noisy,
        near-zero odometry (vx = -0.001) counts as "backwards" and is forbidden, which
        forbids every pure rotation in place after a forward motion.
    """

    default_name = "Oscillation"

    def __init__(
        self,
        reset_dist_m: float = 0.05,
        reset_angle_rad: float = 0.2,
        x_only_threshold_m_s: float = 0.05,
        scale: float | None = None,
        name: str | None = None,
        deadband: float = 0.01,
    ) -> None:
        super().__init__(scale, name)
        self.reset_dist_m = float(reset_dist_m)
        self.reset_angle_rad = float(reset_angle_rad)
        self.x_only_threshold_m_s = float(x_only_threshold_m_s)
        if not (math.isfinite(deadband) and deadband >= 0):
            raise ConfigurationError(f"deadband: must be a finite number >= 0, got {deadband!r}")
        self.deadband = float(deadband)
        self._sign = np.zeros(3)
        self._forbid_pos = np.zeros(3, dtype=bool)
        self._forbid_neg = np.zeros(3, dtype=bool)
        self._anchor: FloatArray | None = None
        self._pose = np.zeros(3)

    def reset(self) -> None:
        """Clear the flags."""
        super().reset()
        self._sign = np.zeros(3)
        self._forbid_pos[:] = False
        self._forbid_neg[:] = False
        self._anchor = None

    def prepare(self, context: DwaContext) -> None:
        """Remember the pose for the reset test."""
        super().prepare(context)
        self._pose = np.asarray(context.planner.pose, dtype=np.float64).copy()

    def score(self, traj: Trajectories) -> FloatArray:
        """Return 0, or inf for commands that would oscillate."""
        v = traj.velocities
        eps = self.deadband
        bad = np.any((self._forbid_pos & (v > eps)) | (self._forbid_neg & (v < -eps)), axis=1)
        return np.where(bad, np.inf, 0.0)

    def debrief(self, velocity: FloatArray) -> None:
        """Update the flags with the chosen command."""
        v = np.asarray(velocity, dtype=np.float64)
        axes = [0] if abs(v[0]) > self.x_only_threshold_m_s else [0, 1, 2]
        flipped = False
        for k in axes:
            sign = float(np.sign(v[k])) if abs(v[k]) > self.deadband else 0.0
            if sign == 0.0:
                continue
            if self._sign[k] != 0.0 and sign != self._sign[k]:
                # The sign flipped: forbid going back until the robot has moved on.
                self._forbid_pos[k] = sign < 0
                self._forbid_neg[k] = sign > 0
                flipped = True
            self._sign[k] = sign
        if flipped:
            self._anchor = self._pose.copy()
        if (self._forbid_pos.any() or self._forbid_neg.any()) and self._moved():
            self._sign[:] = 0.0
            self._forbid_pos[:] = False
            self._forbid_neg[:] = False

    def _moved(self) -> bool:
        if self._anchor is None:
            return True
        dist = float(np.hypot(*(self._pose[:2] - self._anchor[:2])))
        turn = abs(wrap_angle(float(self._pose[2] - self._anchor[2])))
        return dist > self.reset_dist_m or turn > self.reset_angle_rad


def stock_critics() -> list[BaseCritic]:
    """Return the stock DWA chain (ROS ``dwa_local_planner``) with its default weights."""
    return [
        OscillationCritic(),
        ObstacleCritic(),
        GoalAlignCritic(),
        PathAlignCritic(),
        PathDistCritic(),
        GoalDistCritic(),
        GoalHeadingCritic(),
    ]
