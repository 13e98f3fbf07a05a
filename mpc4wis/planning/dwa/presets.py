"""The six planner configurations of the paper's Table I, as data.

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

"Shortest transition" is the flip manager's policy (``"shortest"`` vs ``"basic"``); the
aug-DWA planners add the swerve-constraint and the smoothness critics to the stock chain
with the paper's parameters (α_swerve 5.0, α_smoothness 2.0, γ 20.0, Δv_max 0.2). The
planners themselves are built through the planner registry
(:func:`mpc4wis.planning.registry.make_planner`), which holds every name.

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
In parameters the swerve critic's scale ``"paper"`` stands for that rule, evaluated for
the robot and the chain it runs with.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from mpc4wis.errors import ConfigurationError
from mpc4wis.flip_manager import FlipSettings
from mpc4wis.model import Robot
from mpc4wis.paper import PAPER_CONFIG_IDS
from mpc4wis.planning.dwa.core import DwaSettings
from mpc4wis.planning.dwa.critics import (
    BaseCritic,
    GoalDistCritic,
    PathDistCritic,
    stock_critics,
)
from mpc4wis.planning.dwa.registry import (
    CriticParams,
    build_critic,
    chain_names,
    critic_params,
)

__all__ = [
    "PAPER_CONFIGS",
    "PAPER_PARAMETERS",
    "PAPER_SCALE",
    "SWERVE_WEIGHT_FRACTION",
    "TABLE_I",
    "PaperConfig",
    "build_critics",
    "check_critic",
    "paper_critics",
    "paper_flip_settings",
    "paper_policy",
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
#: The value of the swerve critic's ``scale`` that stands for the paper's weighting rule.
PAPER_SCALE = "paper"


@dataclass(frozen=True)
class PaperConfig:
    """One row of Table I.

    Attributes
    ----------
    policy
        The flip manager's policy (``"shortest"`` is Table I's "shortest transition").
    scoring_mode
        The swerve critic's scoring mode, or None for the stock planner.
    preferred_regions
        The swerve critic's preferred regions, or None for the stock planner.
    """

    policy: str
    scoring_mode: str | None
    preferred_regions: tuple[int, ...] | None

    @property
    def shortest_transition(self) -> bool:
        """Table I's "Shortest transition" column."""
        return self.policy == "shortest"


#: Table I by configuration name.
TABLE_I: dict[str, PaperConfig] = {
    "baseline-1": PaperConfig("basic", None, None),
    "baseline-2": PaperConfig("shortest", None, None),
    "aug-DWA-1": PaperConfig("basic", "distance", (0,)),
    "aug-DWA-2": PaperConfig("basic", "distance", (0, 1)),
    "aug-DWA-3": PaperConfig("basic", "simple", (0,)),
    "aug-DWA-4": PaperConfig("basic", "simple", (0, 1)),
}


def _row(name: str) -> PaperConfig:
    row = TABLE_I.get(name)
    if row is None:
        raise ConfigurationError(
            f"name: unknown configuration {name!r}; choose one of {', '.join(PAPER_CONFIGS)}"
        )
    return row


def paper_swerve_scale(
    robot: Robot,
    settings: DwaSettings | None = None,
    alpha_swerve: float = PAPER_PARAMETERS["alpha_swerve"],
    fraction: float = SWERVE_WEIGHT_FRACTION,
    path_weight: float = PathDistCritic.default_scale,
    goal_weight: float = GoalDistCritic.default_scale,
) -> float:
    """Return the swerve critic's scale ``k`` with ``k · α_swerve = fraction · w · Δd``.

    ``w`` is the mean of the path- and goal-distance weights per metre (``path_weight``,
    ``goal_weight``) and ``Δd = 2 · a_xy · period · sim_time`` the spread of the rollout
    end points over the dynamic window (``a_xy`` the mean of the vx and vy acceleration
    limits).
    """
    s = settings or DwaSettings()
    accel = s.accel_limits(robot)
    spread_m = 2.0 * float(0.5 * (accel[0] + accel[1])) * s.planning_period_s * s.sim_time_s
    weight = 0.5 * (path_weight + goal_weight)
    return fraction * weight * spread_m / alpha_swerve


def paper_critics(name: str) -> tuple[CriticParams, ...]:
    """Return the critic chain of a Table I configuration as parameters.

    The stock chain with its defaults; the aug-DWA configurations add the swerve-constraint
    critic (scoring mode and preferred regions of Table I, the paper's α_swerve and γ,
    eq. 13's distance, the scale of the paper's weighting rule) and the smoothness
    critic (α_smoothness, Δv_max).
    """
    row = _row(name)
    chain = [critic_params(c) for c in stock_critics()]
    if row.scoring_mode is None or row.preferred_regions is None:
        return tuple(chain)
    chain.append(
        CriticParams(
            "SwerveConstraint",
            values=(
                ("mode", row.scoring_mode),
                ("preferred", row.preferred_regions),
                ("metric", "paper"),
                ("alpha_swerve", PAPER_PARAMETERS["alpha_swerve"]),
                ("gamma", PAPER_PARAMETERS["gamma"]),
                ("scale", PAPER_SCALE),
            ),
        )
    )
    chain.append(
        CriticParams(
            "Smoothness",
            values=(
                ("alpha_smoothness", PAPER_PARAMETERS["alpha_smoothness"]),
                ("dv_max", PAPER_PARAMETERS["dv_max"]),
            ),
        )
    )
    # every argument, so that the chain describes itself completely
    return tuple(_complete(c) for c in chain)


def check_critic(params: CriticParams) -> BaseCritic:
    """Build the critic of ``params`` to check its arguments, robot or not.

    The paper's swerve scale rule needs the robot, so a ``"paper"`` scale is built with a
    stand-in weight of 1; every other argument is checked by the critic itself.
    """
    overrides = {"scale": 1.0} if params.params.get("scale") == PAPER_SCALE else None
    return build_critic(params, overrides)


def _complete(params: CriticParams) -> CriticParams:
    """Return ``params`` with every constructor argument (defaults filled in)."""
    scale = params.params.get("scale")
    full = critic_params(check_critic(params))
    return full.replace(scale=scale) if scale == PAPER_SCALE else full


def build_critics(
    robot: Robot, settings: DwaSettings, chain: Sequence[CriticParams]
) -> list[BaseCritic]:
    """Return the critics of ``chain`` for ``robot``.

    A swerve critic's scale ``"paper"`` is the paper's weighting rule
    (:func:`paper_swerve_scale`) with the chain's own PathDist and GoalDist weights.
    """
    chain_names(chain)
    weights = {c.kind: c.params.get("scale") for c in chain}
    out: list[BaseCritic] = []
    for critic in chain:
        overrides = None
        if critic.params.get("scale") == PAPER_SCALE:
            if critic.kind != "SwerveConstraint":
                raise ConfigurationError(
                    f"critics.{critic.name}.scale: {PAPER_SCALE!r} is the swerve critic's "
                    "weighting rule; give a number"
                )
            path = weights.get("PathDist")
            goal = weights.get("GoalDist")
            alpha = critic.params.get("alpha_swerve", PAPER_PARAMETERS["alpha_swerve"])
            overrides = {
                "scale": paper_swerve_scale(
                    robot,
                    settings,
                    alpha,
                    path_weight=PathDistCritic.default_scale if path is None else path,
                    goal_weight=GoalDistCritic.default_scale if goal is None else goal,
                )
            }
        out.append(build_critic(critic, overrides))
    return out


def paper_flip_settings() -> FlipSettings:
    """Return the flip-manager settings of the paper's configurations.

    The paper's motion controller stops and flips whenever a command needs it and has no
    guard against flipping back and forth: the thrash guard is off, so baseline-1's
    thrashing is measured rather than hidden. Everything else keeps the defaults.
    """
    return FlipSettings(thrash_guard=False)


def paper_policy(name: str) -> str:
    """Return the flip-manager policy of a Table I configuration."""
    return _row(name).policy
