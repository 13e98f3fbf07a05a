"""The six planner configurations of the paper's Table I.

==========  ==================  =============  =================
Config      Shortest transition  Scoring mode   Preferred regions
==========  ==================  =============  =================
baseline-1  no                  -              -
baseline-2  yes                 -              -
aug-DWA-1   no                  distance       forward-only
aug-DWA-2   no                  distance       forward-backward
aug-DWA-3   no                  simple         forward-only
aug-DWA-4   no                  simple         forward-backward
==========  ==================  =============  =================

"Shortest transition" is the motion controller's inverse-kinematics policy
(``"shortest"`` vs ``"basic"``); the aug-DWA planners add the swerve-constraint and the
smoothness critics to the stock chain with the paper's parameters (α_swerve 5.0,
α_smoothness 2.0, γ 20.0, Δv_max 0.2).

Weights. The paper sets the swerve critic's maximum to about 60 % of the weight of the
path- and goal-distance critics. Those critics are weighted per metre (32 and 24), so
their weight in cost units is the weight times the spread of their cost over the
candidates of one cycle, which is how far apart the end points of the dynamic window
lie: ``Δd = 2 · a · period · sim_time`` (1.0 m/s² · 0.2 s · 1.7 s · 2 = 0.68 m for the
paper robot). The swerve critic's scale is therefore
``k = 0.6 · mean(32, 24) · Δd / α_swerve`` (0.6 · 28 · 0.68 / 5.0 = 2.28), so that its
maximum weighted cost ``k · α_swerve`` = 11.4 is 60 % of the path/goal spread of 19.0.
The smoothness critic keeps scale 1 (maximum 2.0), the smallest weight of the chain as
the paper asks (the obstacle critic's maximum is 2.54, the path critics' spread ~19).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from typing import Any, Literal

from mpc4wis.errors import ConfigurationError
from mpc4wis.flip_manager import FlipSettings
from mpc4wis.model import Robot
from mpc4wis.paper import PAPER_CONFIG_IDS
from mpc4wis.planning.dwa.core import DwaSettings
from mpc4wis.planning.dwa.critics import BaseCritic, stock_critics
from mpc4wis.planning.dwa.planner import DwaPlanner
from mpc4wis.planning.dwa.swerve import SmoothnessCritic, SwerveConstraintCritic

__all__ = [
    "PAPER_CONFIGS",
    "PAPER_PARAMETERS",
    "Configuration",
    "augmented_critics",
    "configuration",
    "make_config",
    "make_planner",
    "paper_flip_settings",
    "paper_swerve_scale",
]

#: The configurations of the paper's Table I, in its order (one list: :mod:`mpc4wis.paper`).
PAPER_CONFIGS: tuple[str, ...] = PAPER_CONFIG_IDS

#: The paper's critic parameters (section V).
PAPER_PARAMETERS: dict[str, float] = {
    "alpha_swerve": 5.0,
    "alpha_smoothness": 2.0,
    "gamma": 20.0,
    "dv_max": 0.2,
}

#: Swerve critic maximum relative to the path/goal critics' weight (section V).
SWERVE_WEIGHT_FRACTION = 0.6

_TABLE: dict[str, tuple[str, str | None, tuple[int, ...] | None]] = {
    # name: (policy, scoring mode, preferred regions)
    "baseline-1": ("basic", None, None),
    "baseline-2": ("shortest", None, None),
    "aug-DWA-1": ("basic", "distance", (0,)),
    "aug-DWA-2": ("basic", "distance", (0, 1)),
    "aug-DWA-3": ("basic", "simple", (0,)),
    "aug-DWA-4": ("basic", "simple", (0, 1)),
}


def paper_swerve_scale(
    robot: Robot,
    settings: DwaSettings | None = None,
    alpha_swerve: float = PAPER_PARAMETERS["alpha_swerve"],
    fraction: float = SWERVE_WEIGHT_FRACTION,
) -> float:
    """Return the swerve critic's scale ``k`` with ``k · α_swerve = fraction · w · Δd``.

    ``w`` is the mean of the path- and goal-distance weights per metre and
    ``Δd = 2 · a_xy · period · sim_time`` the spread of the rollout end points over the
    dynamic window (``a_xy`` the mean of the vx and vy acceleration limits).
    """
    s = settings or DwaSettings()
    accel = s.accel_limits(robot)
    spread_m = 2.0 * float(0.5 * (accel[0] + accel[1])) * s.planning_period_s * s.sim_time_s
    weight = 0.5 * (s.path_distance_scale + s.goal_distance_scale)
    return fraction * weight * spread_m / alpha_swerve


def augmented_critics(
    robot: Robot,
    mode: Literal["simple", "distance"],
    preferred: tuple[int, ...],
    settings: DwaSettings | None = None,
    **swerve_params: Any,
) -> list[BaseCritic]:
    """Return the stock chain plus the swerve-constraint and smoothness critics.

    Parameters
    ----------
    robot
        The drive (for the swerve critic's scale).
    mode, preferred
        The swerve critic's scoring mode and preferred regions.
    settings
        Planner settings (stock weights).
    **swerve_params
        Overrides for :class:`SwerveConstraintCritic` (e.g. ``metric``,
        ``present_velocity``, ``scale``).
    """
    s = settings or DwaSettings()
    params: dict[str, Any] = {
        "alpha_swerve": PAPER_PARAMETERS["alpha_swerve"],
        "gamma": PAPER_PARAMETERS["gamma"],
        "metric": "paper",
    }
    params.update(swerve_params)
    params.setdefault("scale", paper_swerve_scale(robot, s, params["alpha_swerve"]))
    return [
        *stock_critics(s),
        SwerveConstraintCritic(mode=mode, preferred=preferred, **params),
        SmoothnessCritic(
            alpha_smoothness=PAPER_PARAMETERS["alpha_smoothness"],
            dv_max=PAPER_PARAMETERS["dv_max"],
        ),
    ]


def make_planner(
    robot: Robot,
    name: str,
    settings: DwaSettings | None = None,
    **swerve_params: Any,
) -> DwaPlanner:
    """Return the planner of configuration ``name`` for ``robot``."""
    _, mode, preferred = _row(name)
    s = settings or DwaSettings()
    if mode is None or preferred is None:
        return DwaPlanner(robot, s, stock_critics(s), name=name)
    critics = augmented_critics(robot, mode, preferred, s, **swerve_params)  # type: ignore[arg-type]
    return DwaPlanner(robot, s, critics, name=name)


def _row(name: str) -> tuple[str, str | None, tuple[int, ...] | None]:
    if name not in _TABLE:
        raise ConfigurationError(
            f"name: unknown configuration {name!r}; choose one of {', '.join(PAPER_CONFIGS)}"
        )
    return _TABLE[name]


@dataclass(frozen=True)
class Configuration:
    """A named planner + motion-controller pairing (one row of Table I).

    Attributes
    ----------
    name
        Configuration id, e.g. ``"aug-DWA-2"``.
    planner_factory
        ``planner_factory(robot)`` returns a fresh planner (picklable, for worker
        processes).
    policy
        Motion-controller inverse-kinematics policy (``"basic"`` or ``"shortest"``).
    flip_settings
        Settings for the flip manager (``mpc4wis.flip_manager.FlipSettings``), None for
        its defaults.
    scoring_mode
        ``"simple"``, ``"distance"`` or None (stock planner).
    preferred_regions
        The swerve critic's preferred regions, None for the stock planner.
    """

    name: str
    planner_factory: Any
    policy: str
    flip_settings: Any = None
    scoring_mode: str | None = None
    preferred_regions: tuple[int, ...] | None = None
    extra: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def shortest_transition(self) -> bool:
        """Table I's "Shortest transition" column."""
        return self.policy == "shortest"

    def make_planner(self, robot: Robot) -> DwaPlanner:
        """Return a fresh planner for ``robot``."""
        planner: DwaPlanner = self.planner_factory(robot)
        return planner


def paper_flip_settings() -> FlipSettings:
    """Return the motion-controller settings of the paper's configurations.

    The paper's motion controller stops and flips whenever a command needs it and has no
    guard against flipping back and forth: the thrash guard is off, so baseline-1's
    thrashing is measured rather than hidden. Everything else keeps the defaults.
    """
    return FlipSettings(thrash_guard=False)


def configuration(
    name: str,
    settings: DwaSettings | None = None,
    flip_settings: Any = None,
    **swerve_params: Any,
) -> Configuration:
    """Return the :class:`Configuration` of one of :data:`PAPER_CONFIGS`."""
    policy, mode, preferred = _row(name)
    factory = partial(_factory, name=name, settings=settings, swerve_params=dict(swerve_params))
    return Configuration(
        name=name,
        planner_factory=factory,
        policy=policy,
        flip_settings=paper_flip_settings() if flip_settings is None else flip_settings,
        scoring_mode=mode,
        preferred_regions=preferred,
        extra=dict(swerve_params),
    )


def _factory(
    robot: Robot, *, name: str, settings: DwaSettings | None, swerve_params: dict[str, Any]
) -> DwaPlanner:
    return make_planner(robot, name, settings, **swerve_params)


def make_config(
    name: str, robot: Robot, settings: DwaSettings | None = None, **swerve_params: Any
) -> tuple[DwaPlanner, str]:
    """Return ``(planner, motion_controller_policy)`` of configuration ``name``.

    Examples
    --------
    >>> from mpc4wis.model import Robot
    >>> planner, policy = make_config("aug-DWA-2", Robot.paper())
    >>> planner.name, policy
    ('aug-DWA-2', 'basic')
    """
    policy = _row(name)[0]
    return make_planner(robot, name, settings, **swerve_params), policy
