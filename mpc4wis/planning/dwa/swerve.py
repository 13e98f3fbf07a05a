"""The paper's two critics: swerve constraint (section IV-B) and smoothness (IV-C).

Reading of the paper used here (section IV-B, "Swerve-Constraint Critic"):

- *Simple scoring*: a candidate in the present velocity's region costs 0 when that
  region is preferred and ``α_swerve / 2`` when it is not; a candidate in a different,
  non-preferred region is inadmissible; every other transition (into a preferred region
  from another region, including between the two preferred regions) costs ``α_swerve``.
- *Distance-based scoring*: a candidate in the present region costs eq. (12),
  ``α_swerve · exp(-γ · d_min)``, with ``d_min`` the distance of the *candidate* to the
  discontinuity set (eq. 13 with the auxiliary-plane rule of region 0 for
  ``metric="paper"``, the exact Euclidean distance for ``metric="exact"``), in preferred
  and non-preferred regions alike. The paper only defines this cost for transitions
  within one region; transitions between regions are scored as in simple mode.
- *Stationary exception*: when the robot starts from rest, i.e. no wheel's contact point
  moves faster than ``stationary_threshold_m_s`` in the odometry nor in the last
  command, every region may be entered: the transition rules are lifted. In simple mode
  every candidate is then free; in distance mode a candidate still costs eq. (12) (its
  distance to the discontinuity set), so that the motion does not start on a plane.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from mpc4wis.constraints import METRICS, DistanceField, RegionMap, region_map
from mpc4wis.errors import ConfigurationError, check_positive
from mpc4wis.geometry import FloatArray
from mpc4wis.model import Robot, contact_velocities
from mpc4wis.planning.dwa.context import DwaContext
from mpc4wis.planning.dwa.core import Trajectories
from mpc4wis.planning.dwa.critics import BaseCritic

__all__ = [
    "SmoothnessCritic",
    "SwerveConstraintCritic",
    "distance_swerve_cost",
    "simple_swerve_cost",
    "smoothness_cost",
]

ScoringMode = Literal["simple", "distance"]
PresentSource = Literal["odometry", "last_command"]
SCORING_MODES: tuple[str, ...] = ("simple", "distance")
PRESENT_SOURCES: tuple[str, ...] = ("odometry", "last_command")
#: Candidates whose wheels all move slower than this [m/s] are the stop.
_STOP_SPEED_M_S = 1e-6


def simple_swerve_cost(
    present_region: int,
    candidate_regions: ArrayLike,
    preferred: Sequence[int],
    alpha_swerve: float = 5.0,
) -> FloatArray:
    """Return the simple-scoring cost of each candidate region (inf = inadmissible).

    Parameters
    ----------
    present_region
        Region of the present velocity.
    candidate_regions
        (S,) regions of the candidates.
    preferred
        The preferred region ids.
    alpha_swerve
        The maximum cost.
    """
    r = np.asarray(candidate_regions)
    same = r == present_region
    pref = np.isin(r, np.asarray(preferred, dtype=np.int64))
    cost = np.full(r.shape, float(alpha_swerve))
    cost[same & pref] = 0.0
    cost[same & ~pref] = 0.5 * alpha_swerve
    cost[~same & ~pref] = np.inf
    return cost


def distance_swerve_cost(
    d_min: ArrayLike, alpha_swerve: float = 5.0, gamma: float = 20.0
) -> FloatArray:
    """Return eq. (12) ``α_swerve · exp(-γ · d_min)``."""
    return np.asarray(alpha_swerve * np.exp(-gamma * np.asarray(d_min, dtype=np.float64)))


def smoothness_cost(
    proposed: ArrayLike, present: ArrayLike, alpha_smoothness: float = 2.0, dv_max: float = 0.2
) -> FloatArray:
    """Return eqs. (14)-(15): ``α_smoothness · cap(v_d, v_c)``, ``cap = min(‖Δv‖/Δv_max, 1)``."""
    dv = np.linalg.norm(
        np.asarray(proposed, dtype=np.float64) - np.asarray(present, dtype=np.float64), axis=-1
    )
    return np.asarray(alpha_smoothness * np.minimum(dv / dv_max, 1.0))


def _present(context: DwaContext, source: str) -> FloatArray:
    raw = context.planner.velocity if source == "odometry" else context.planner.last_command
    v = np.asarray(raw, dtype=np.float64).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ConfigurationError(
            f"context.{'velocity' if source == 'odometry' else 'last_command'}: expected a "
            f"finite (vx, vy, wz), got {raw!r}"
        )
    return v


class SwerveConstraintCritic(BaseCritic):
    """Penalise velocities in non-preferred regions and transitions between regions.

    Parameters
    ----------
    mode
        ``"simple"`` or ``"distance"`` (see the module docstring for the rules).
    preferred
        Preferred regions: ``(0,)`` forward-only, ``(0, 1)`` forward-backward.
    metric
        Distance for ``mode="distance"``: ``"paper"`` (eq. 13 with the auxiliary-plane
        rule) or ``"exact"``.
    alpha_swerve
        Maximum cost α_swerve (paper: 5.0).
    gamma
        Decay rate γ of eq. (12) (paper: 20.0) per unit of ``d_min``.
    present_velocity
        Where the present velocity (whose region the transition rules start from) comes
        from: ``"last_command"`` (default) or ``"odometry"``. The motion controller's
        branches follow the commands, so the last command's region is the one a
        candidate would leave; near a plane the odometry's region is decided by its
        noise, and the transition rules then follow the noise from cycle to cycle
        (measured: simple scoring rode a plane on figure-x and flipped 8-31 times).
    stationary_threshold_m_s
        The robot is starting from rest (the paper's "stationary or close-to-stationary
        state") while every wheel's contact speed is at most this in [m/s] both in the
        odometry and in the last command, whatever ``present_velocity`` says. The motion
        controller flips a wheel without a stop when no measured rim speed exceeds its
        ``moving_speed_m_s`` (0.05 m/s by default); with the same number here a
        transition the exception allows never costs a stop.
    stationary_proximity
        In distance mode, keep eq. (12) for every candidate while stationary: the
        exception lifts the transition rules (any region may be entered), but a
        candidate next to a discontinuity plane still costs, so the motion does not
        start on a plane that the first correction of the command would cross. False
        makes every candidate free at rest (simple mode always is).
    low_speed_fade
        In distance mode, scale eq. (12) by ``clip(s / s0 - 1, 0, 1)``, ``s`` the
        candidate's fastest contact speed and ``s0`` the stationary threshold. Every
        plane passes through the origin, so eq. (12) tends to its maximum as the speed
        goes to zero and would make stopping the most expensive command of all; but a
        flip below ``s0`` needs no stop, so the cost fades out between ``2 s0`` and
        ``s0``. (The stop itself never changes region: the controller keeps every
        branch for it.)
    yaw_weight_m
        Metric weight of wz in [m/rad] for the distance (None = DistanceField's default:
        1.0 for ``paper``, the RMS wheel radius for ``exact``).
    scale, name
        See :class:`~mpc4wis.planning.dwa.critics.BaseCritic`.
    """

    default_name = "SwerveConstraint"

    def __init__(
        self,
        mode: ScoringMode = "simple",
        preferred: Sequence[int] = (0,),
        metric: str = "paper",
        alpha_swerve: float = 5.0,
        gamma: float = 20.0,
        present_velocity: PresentSource = "last_command",
        stationary_threshold_m_s: float = 0.05,
        stationary_proximity: bool = True,
        low_speed_fade: bool = True,
        yaw_weight_m: float | None = None,
        scale: float | None = None,
        name: str | None = None,
    ) -> None:
        super().__init__(scale, name)
        if mode not in SCORING_MODES:
            raise ConfigurationError(f"mode: expected one of {SCORING_MODES}, got {mode!r}")
        if metric not in METRICS:
            raise ConfigurationError(f"metric: expected one of {METRICS}, got {metric!r}")
        if present_velocity not in PRESENT_SOURCES:
            raise ConfigurationError(
                f"present_velocity: expected one of {PRESENT_SOURCES}, got {present_velocity!r}"
            )
        pref = tuple(int(r) for r in preferred)
        if not pref or any(r < 0 for r in pref):
            raise ConfigurationError(
                f"preferred: expected one or more region ids >= 0, e.g. (0,) or (0, 1), got "
                f"{preferred!r}"
            )
        self.mode = mode
        self.preferred = pref
        self.metric = metric
        self.alpha_swerve = check_positive(alpha_swerve, "alpha_swerve")
        self.gamma = check_positive(gamma, "gamma")
        self.present_velocity = present_velocity
        if not (math.isfinite(stationary_threshold_m_s) and stationary_threshold_m_s >= 0):
            raise ConfigurationError(
                f"stationary_threshold_m_s: must be >= 0, got {stationary_threshold_m_s!r}"
            )
        self.stationary_threshold_m_s = float(stationary_threshold_m_s)
        self.stationary_proximity = bool(stationary_proximity)
        self.low_speed_fade = bool(low_speed_fade)
        self.yaw_weight_m = yaw_weight_m
        self._robot: Robot | None = None
        self._regions: RegionMap | None = None
        self._field: DistanceField | None = None
        self._present_region = 0
        self._stationary = True

    def _bind(self, robot: Robot) -> None:
        if self._robot is not robot:
            self._robot = robot
            self._regions = region_map(robot)
            self._field = (
                DistanceField(robot, self.metric, self.yaw_weight_m)
                if self.mode == "distance"
                else None
            )

    @property
    def present_region(self) -> int:
        """Region of the present velocity in this cycle."""
        return self._present_region

    @property
    def stationary(self) -> bool:
        """True when the robot starts from rest this cycle (the stationary exception)."""
        return self._stationary

    def prepare(self, context: DwaContext) -> None:
        """Find the present velocity's region and whether the robot is stationary."""
        super().prepare(context)
        self._bind(context.robot)
        assert self._regions is not None
        present = _present(context, self.present_velocity)
        measured = _present(context, "odometry")
        commanded = _present(context, "last_command")
        speed = np.linalg.norm(
            contact_velocities(context.robot, np.stack([measured, commanded])), axis=-1
        )
        self._stationary = bool(np.max(speed) <= self.stationary_threshold_m_s)
        self._present_region = int(self._regions.region_of(present))

    def score(self, traj: Trajectories) -> FloatArray:
        """Return the swerve cost of every candidate (inf = inadmissible)."""
        v = traj.velocities
        assert self._regions is not None
        speed = traj.cached("contact_speed", lambda: _max_contact_speed(self._robot, v))
        if self._stationary:
            if self.mode == "distance" and self.stationary_proximity:
                return self._proximity(v, speed)
            return np.zeros(traj.n_samples)
        regions = np.array(
            traj.cached("regions", lambda: self._regions.region_of(v))  # type: ignore[union-attr]
        )
        # The stop lies on every plane, yet the controller keeps every branch for it.
        regions[speed <= _STOP_SPEED_M_S] = self._present_region
        cost = simple_swerve_cost(self._present_region, regions, self.preferred, self.alpha_swerve)
        if self.mode == "distance":
            same = regions == self._present_region
            if np.any(same):
                cost[same] = self._proximity(v[same], speed[same])
        return cost

    def _proximity(self, v: FloatArray, speed: FloatArray) -> FloatArray:
        """Eq. (12) of every candidate, faded out at low speed (see ``low_speed_fade``)."""
        assert self._field is not None
        cost = distance_swerve_cost(self._field.distance(v), self.alpha_swerve, self.gamma)
        if self.low_speed_fade:
            s0 = max(self.stationary_threshold_m_s, 1e-9)
            cost = cost * np.clip(speed / s0 - 1.0, 0.0, 1.0)
        return cost


def _max_contact_speed(robot: Robot | None, v: FloatArray) -> FloatArray:
    """(S,) the fastest wheel's contact speed of every candidate in [m/s]."""
    assert robot is not None
    out: FloatArray = np.max(np.linalg.norm(contact_velocities(robot, v), axis=-1), axis=-1)
    return out


class SmoothnessCritic(BaseCritic):
    """Eqs. (14)-(15): penalise the step from the previous command linearly, capped.

    Parameters
    ----------
    alpha_smoothness
        Maximum cost (paper: 2.0).
    dv_max
        Step ``‖v_d - v_c‖`` that earns the maximum cost (paper: 0.2).
    present_velocity
        ``"last_command"`` (the paper: "the previously commanded velocity") or
        ``"odometry"``.
    scale, name
        See :class:`~mpc4wis.planning.dwa.critics.BaseCritic`.
    """

    default_name = "Smoothness"

    def __init__(
        self,
        alpha_smoothness: float = 2.0,
        dv_max: float = 0.2,
        present_velocity: PresentSource = "last_command",
        scale: float | None = None,
        name: str | None = None,
    ) -> None:
        super().__init__(scale, name)
        self.alpha_smoothness = check_positive(alpha_smoothness, "alpha_smoothness")
        self.dv_max = check_positive(dv_max, "dv_max")
        if present_velocity not in PRESENT_SOURCES:
            raise ConfigurationError(
                f"present_velocity: expected one of {PRESENT_SOURCES}, got {present_velocity!r}"
            )
        self.present_velocity = present_velocity
        self._present = np.zeros(3)

    def prepare(self, context: DwaContext) -> None:
        """Read the present (previously commanded) velocity."""
        super().prepare(context)
        self._present = _present(context, self.present_velocity)

    def score(self, traj: Trajectories) -> FloatArray:
        """Return ``α_smoothness · cap(v_d, v_c)`` for every candidate."""
        return smoothness_cost(traj.velocities, self._present, self.alpha_smoothness, self.dv_max)
