"""The paper's reference planner: a holonomic DWA with swerve-constraint critics.

A Nav2-DWB-like dynamic-window planner for a 4WIS drive (section IV of the paper):

- :class:`DwaPlanner` samples ``(vx, vy, wz)`` over the dynamic window around the present
  velocity (13³ = 2197 samples by default), rolls all samples out at once for
  ``sim_time_s`` = 1.7 s with constant body velocity, scores them with a chain of
  critics and returns the admissible sample of least weighted cost. It implements
  :class:`mpc4wis.planning.interfaces.LocalPlanner`.
- The stock chain (:func:`stock_critics`, ROS ``dwa_local_planner`` defaults):
  :class:`PathDistCritic`, :class:`GoalDistCritic`, :class:`PathAlignCritic`,
  :class:`GoalAlignCritic`, :class:`ObstacleCritic`, :class:`OscillationCritic` and
  :class:`GoalHeadingCritic`.
- The paper's critics: :class:`SwerveConstraintCritic` (simple and distance-based
  scoring, eqs. 12-13) and :class:`SmoothnessCritic` (eqs. 14-15).
- The six configurations of Table I: :data:`PAPER_CONFIGS`, :data:`TABLE_I` (policy,
  scoring mode and preferred regions) and :func:`paper_critics` (each chain as data,
  :class:`CriticParams`); the planners are built by name through the planner registry,
  :func:`make_planner`.

Examples
--------
>>> from mpc4wis.model import Robot
>>> planner = make_planner("aug-DWA-1", Robot.paper())
>>> [c.name for c in planner.critics][-2:]
['SwerveConstraint', 'Smoothness']
"""

from __future__ import annotations

from mpc4wis.geometry import Polyline, rollout
from mpc4wis.planning.dwa.context import DwaContext
from mpc4wis.planning.dwa.core import (
    DwaSettings,
    Trajectories,
    dynamic_window,
    sample_velocities,
)
from mpc4wis.planning.dwa.critics import (
    BaseCritic,
    Critic,
    GoalAlignCritic,
    GoalDistCritic,
    GoalHeadingCritic,
    ObstacleCritic,
    OscillationCritic,
    PathAlignCritic,
    PathDistCritic,
    stock_critics,
)
from mpc4wis.planning.dwa.planner import DwaPlanner
from mpc4wis.planning.dwa.presets import (
    PAPER_CONFIGS,
    PAPER_PARAMETERS,
    TABLE_I,
    PaperConfig,
    build_critics,
    paper_critics,
    paper_flip_settings,
    paper_policy,
    paper_swerve_scale,
)
from mpc4wis.planning.dwa.registry import CRITICS, CriticParams, critic_params, make_critic
from mpc4wis.planning.dwa.swerve import (
    SmoothnessCritic,
    SwerveConstraintCritic,
    distance_swerve_cost,
    simple_swerve_cost,
    smoothness_cost,
)
from mpc4wis.planning.registry import make_planner

__all__ = [
    "CRITICS",
    "PAPER_CONFIGS",
    "PAPER_PARAMETERS",
    "TABLE_I",
    "BaseCritic",
    "Critic",
    "CriticParams",
    "DwaContext",
    "DwaPlanner",
    "DwaSettings",
    "GoalAlignCritic",
    "GoalDistCritic",
    "GoalHeadingCritic",
    "ObstacleCritic",
    "OscillationCritic",
    "PaperConfig",
    "PathAlignCritic",
    "PathDistCritic",
    "Polyline",
    "SmoothnessCritic",
    "SwerveConstraintCritic",
    "Trajectories",
    "build_critics",
    "critic_params",
    "distance_swerve_cost",
    "dynamic_window",
    "make_critic",
    "make_planner",
    "paper_critics",
    "paper_flip_settings",
    "paper_policy",
    "paper_swerve_scale",
    "rollout",
    "sample_velocities",
    "simple_swerve_cost",
    "smoothness_cost",
    "stock_critics",
]
