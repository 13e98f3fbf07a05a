"""Settings, velocity sampling and rollouts of the DWA reference planner.

Everything here is vectorised over the samples: a cycle builds one (S, 3) array of
candidate body velocities and one (S, T, 3) array of world poses, which every critic then
reuses (with shared intermediate results cached on :class:`Trajectories`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from mpc4wis.errors import ConfigurationError, check_non_negative, check_positive
from mpc4wis.geometry import FloatArray, rollout

if TYPE_CHECKING:
    from mpc4wis.model import Robot

__all__ = [
    "DwaSettings",
    "Trajectories",
    "dynamic_window",
    "sample_velocities",
]

WindowCenter = Literal["odometry", "last_command"]


@dataclass(frozen=True)
class DwaSettings:
    """Sampling, rollout and local-plan settings of :class:`~mpc4wis.planning.dwa.DwaPlanner`.

    The defaults follow ROS 1 ``dwa_local_planner`` (``cfg/DWAPlanner.cfg``), the planner
    the paper extends: ``sim_time`` 1.7 s, ``forward_point_distance`` 0.325 m. The critics'
    weights are the critics' own parameters (:mod:`mpc4wis.planning.dwa.critics`).

    Parameters
    ----------
    sim_time_s
        Rollout horizon in [s] (ROS ``sim_time``).
    sim_dt_s
        Time step of the rollout in [s]; the horizon is cut into ``round(sim_time_s /
        sim_dt_s)`` steps (ROS uses a distance granularity of 0.025 m; 0.1 s at 0.5 m/s
        is 0.05 m, finer than the 0.05 m costmap cells at lower speeds).
    samples
        Samples per axis ``(vx, vy, wz)`` of the dynamic window; the default
        13 × 13 × 13 = 2197 samples per cycle.
    planning_period_s
        The period that defines the dynamic window, ``present ± accel · period`` (ROS
        ``sim_period``: the planner runs at 5 Hz).
    max_velocity
        (3,) velocity limits ``(vx, vy, wz)``; None = the robot's ``max_body_velocity``.
    max_accel
        (3,) acceleration limits; None = the robot's ``max_body_accel``.
    max_speed_xy_m_s
        Limit on the translational speed ``hypot(vx, vy)`` in [m/s] (ROS
        ``max_vel_trans``); faster grid samples are dropped, so a window that crosses the
        speed circle holds fewer samples. None = no limit beyond the per-axis ones.
    window_center
        Centre of the dynamic window: ``"odometry"`` (ROS) or ``"last_command"``.
    include_stop, include_present
        Always add the zero velocity and the present velocity (the window centre) as
        extra samples.
    local_plan_length_m
        Length of the local plan in [m] (ROS prunes the global plan to the local
        costmap, typically a few metres); its end is the local goal.
    prune_search_m
        The robot's projection onto the global path is searched within this arc length
        (plus the robot's distance to the first vertex) from the start of the path in
        [m], so that a path crossing itself (figure-8) is not cut at the wrong branch.
    path_spacing_m
        The local plan is thinned to vertices at least this far apart in [m] (grid paths
        have 0.05 m steps; fewer segments make the distance queries cheaper).
    forward_point_distance_m
        Distance of the nose point ahead of the robot in [m] (0.325), which the alignment
        critics measure.
    goal_heading_activation_m
        The heading critic starts at this distance to a goal with a yaw and reaches full
        weight at the goal, while the alignment critics fade out, in [m].
    """

    sim_time_s: float = 1.7
    sim_dt_s: float = 0.1
    samples: tuple[int, int, int] = (13, 13, 13)
    planning_period_s: float = 0.2
    max_velocity: tuple[float, float, float] | None = None
    max_accel: tuple[float, float, float] | None = None
    max_speed_xy_m_s: float | None = None
    window_center: WindowCenter = "odometry"
    include_stop: bool = True
    include_present: bool = True
    local_plan_length_m: float = 3.0
    prune_search_m: float = 1.0
    path_spacing_m: float = 0.1
    forward_point_distance_m: float = 0.325
    goal_heading_activation_m: float = 1.0

    def __post_init__(self) -> None:
        for key in (
            "sim_time_s",
            "sim_dt_s",
            "planning_period_s",
            "local_plan_length_m",
            "path_spacing_m",
            "goal_heading_activation_m",
        ):
            check_positive(getattr(self, key), key)
        for key in ("prune_search_m", "forward_point_distance_m"):
            check_non_negative(getattr(self, key), key)
        if self.sim_dt_s > self.sim_time_s:
            raise ConfigurationError(
                f"sim_dt_s: the rollout step ({self.sim_dt_s}) exceeds sim_time_s "
                f"({self.sim_time_s}); lower it"
            )
        if len(self.samples) != 3 or any(
            not isinstance(n, int) or isinstance(n, bool) or n < 1 for n in self.samples
        ):
            raise ConfigurationError(
                f"samples: expected three positive integers (vx, vy, wz), got {self.samples!r}"
            )
        for key in ("max_velocity", "max_accel"):
            value = getattr(self, key)
            if value is not None:
                arr = np.asarray(value, dtype=np.float64)
                if arr.shape != (3,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
                    raise ConfigurationError(
                        f"{key}: expected three positive limits (vx, vy, wz) or None, "
                        f"got {value!r}"
                    )
        if self.max_speed_xy_m_s is not None:
            check_positive(self.max_speed_xy_m_s, "max_speed_xy_m_s")
        if self.window_center not in ("odometry", "last_command"):
            raise ConfigurationError(
                f"window_center: expected 'odometry' or 'last_command', got {self.window_center!r}"
            )

    @property
    def n_steps(self) -> int:
        """Number of rollout steps T."""
        return max(1, round(self.sim_time_s / self.sim_dt_s))

    @property
    def times_s(self) -> FloatArray:
        """(T,) rollout times ``dt, 2·dt, ..., sim_time`` in [s]."""
        return np.linspace(self.sim_time_s / self.n_steps, self.sim_time_s, self.n_steps)

    @property
    def n_grid_samples(self) -> int:
        """Number of grid samples per cycle (without the extra stop / present samples)."""
        return int(np.prod(self.samples))

    def velocity_limits(self, robot: Robot) -> FloatArray:
        """(3,) velocity limits in use for ``robot``."""
        if self.max_velocity is None:
            return np.array(robot.max_body_velocity, dtype=np.float64)
        return np.array(self.max_velocity, dtype=np.float64)

    def accel_limits(self, robot: Robot) -> FloatArray:
        """(3,) acceleration limits in use for ``robot``."""
        if self.max_accel is None:
            return np.array(robot.max_body_accel, dtype=np.float64)
        return np.array(self.max_accel, dtype=np.float64)

    def speed_limit_xy(self, robot: Robot) -> float:
        """Return the translational speed limit in [m/s] in use (inf when none is set)."""
        del robot  # the per-axis limits of the robot already bound the window
        return math.inf if self.max_speed_xy_m_s is None else float(self.max_speed_xy_m_s)


def dynamic_window(
    center: ArrayLike, limits: ArrayLike, accel: ArrayLike, period_s: float
) -> tuple[FloatArray, FloatArray]:
    """Return the dynamic window ``(lo, hi)`` (3,) around a velocity, within the limits.

    Parameters
    ----------
    center
        (3,) the present velocity.
    limits
        (3,) symmetric velocity limits.
    accel
        (3,) acceleration limits.
    period_s
        The period over which the acceleration acts in [s].
    """
    lim = np.asarray(limits, dtype=np.float64)
    c = np.clip(np.asarray(center, dtype=np.float64), -lim, lim)
    reach = np.asarray(accel, dtype=np.float64) * period_s
    return np.clip(c - reach, -lim, lim), np.clip(c + reach, -lim, lim)


def _unit_grid(samples: tuple[int, int, int]) -> FloatArray:
    """(S, 3) grid of fractions in [0, 1] (0.5 on an axis with one sample)."""
    axes = [np.linspace(0.0, 1.0, n) if n > 1 else np.array([0.5]) for n in samples]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    grid.setflags(write=False)
    return grid


_GRID_CACHE: dict[tuple[int, int, int], FloatArray] = {}


def sample_velocities(
    settings: DwaSettings, robot: Robot, center: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Return the candidate velocities of one cycle and the dynamic window.

    The grid spans the dynamic window around ``center`` (clipped to the limits); when
    ``max_speed_xy_m_s`` is set, grid samples faster than it are dropped (as ROS's
    trajectory generator does). The zero
    velocity and the centre (clipped to the limits) are appended when the settings ask
    for them.

    Returns
    -------
    tuple
        ``(velocities (S, 3), lo (3,), hi (3,))``.
    """
    limits = settings.velocity_limits(robot)
    lo, hi = dynamic_window(
        center, limits, settings.accel_limits(robot), settings.planning_period_s
    )
    unit = _GRID_CACHE.get(settings.samples)
    if unit is None:
        unit = _unit_grid(settings.samples)
        _GRID_CACHE[settings.samples] = unit
    vmax = settings.speed_limit_xy(robot)
    v = lo + unit * (hi - lo)
    if math.isfinite(vmax):
        v = v[np.hypot(v[:, 0], v[:, 1]) <= vmax * (1.0 + 1e-12)]
    extra = []
    if settings.include_stop:
        extra.append(np.zeros(3))
    if settings.include_present:
        present = np.clip(np.asarray(center, dtype=np.float64), -limits, limits)
        speed_present = float(np.hypot(present[0], present[1]))
        if speed_present > vmax:
            present[:2] *= vmax / speed_present
        extra.append(present)
    if extra:
        v = np.vstack([v, *extra])
    return v, lo, hi


@dataclass(eq=False)
class Trajectories:
    """The candidate velocities of one cycle and their rollouts.

    Attributes
    ----------
    velocities
        (S, 3) body velocities ``(vx, vy, wz)``.
    times_s
        (T,) rollout times in [s].
    poses
        (S, T, 3) world poses along each rollout.
    start_pose
        (3,) the pose the rollouts start from.
    """

    velocities: FloatArray
    times_s: FloatArray
    poses: FloatArray
    start_pose: FloatArray
    _cache: dict[str, Any] = field(default_factory=dict, repr=False)

    @classmethod
    def simulate(
        cls, start_pose: ArrayLike, velocities: ArrayLike, times_s: ArrayLike
    ) -> Trajectories:
        """Roll the velocities out from ``start_pose`` (:func:`mpc4wis.geometry.rollout`)."""
        v = np.array(velocities, dtype=np.float64)
        t = np.array(times_s, dtype=np.float64)
        pose = np.array(start_pose, dtype=np.float64)
        return cls(velocities=v, times_s=t, poses=rollout(pose, v, t), start_pose=pose)

    @property
    def n_samples(self) -> int:
        """Number of samples S."""
        return int(self.velocities.shape[0])

    @property
    def end_poses(self) -> FloatArray:
        """(S, 3) the last pose of each rollout."""
        return self.poses[:, -1, :]

    def nose_points(self, distance_m: float) -> FloatArray:
        """(S, 2) the point ``distance_m`` ahead of each end pose (ROS's forward point)."""
        key = f"nose:{distance_m!r}"
        if key not in self._cache:
            end = self.end_poses
            self._cache[key] = end[:, :2] + distance_m * np.stack(
                [np.cos(end[:, 2]), np.sin(end[:, 2])], axis=-1
            )
        out: FloatArray = self._cache[key]
        return out

    def cached(self, key: str, compute: Callable[[], Any]) -> Any:
        """Return ``compute()`` once per key: shared intermediate results of the critics."""
        if key not in self._cache:
            self._cache[key] = compute()
        return self._cache[key]
