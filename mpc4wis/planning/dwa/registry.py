"""Critics by name: :data:`CRITICS` and :func:`make_critic`."""

from __future__ import annotations

from typing import Any

from mpc4wis.errors import ConfigurationError
from mpc4wis.planning.dwa.critics import (
    BaseCritic,
    GoalAlignCritic,
    GoalDistCritic,
    GoalHeadingCritic,
    ObstacleCritic,
    OscillationCritic,
    PathAlignCritic,
    PathDistCritic,
)
from mpc4wis.planning.dwa.swerve import SmoothnessCritic, SwerveConstraintCritic

__all__ = ["CRITICS", "make_critic"]

#: Every critic class by its default name.
CRITICS: dict[str, type[BaseCritic]] = {
    cls.default_name: cls
    for cls in (
        PathDistCritic,
        GoalDistCritic,
        PathAlignCritic,
        GoalAlignCritic,
        ObstacleCritic,
        OscillationCritic,
        GoalHeadingCritic,
        SwerveConstraintCritic,
        SmoothnessCritic,
    )
}


def make_critic(name: str, **params: Any) -> BaseCritic:
    """Return a critic by name (a key of :data:`CRITICS`) built with ``params``.

    Examples
    --------
    >>> make_critic("Smoothness", alpha_smoothness=2.0, dv_max=0.2).name
    'Smoothness'
    """
    cls = CRITICS.get(name)
    if cls is None:
        raise ConfigurationError(
            f"name: unknown critic {name!r}; choose one of {', '.join(sorted(CRITICS))}"
        )
    try:
        return cls(**params)
    except TypeError as exc:
        raise ConfigurationError(f"{name}: bad parameters {sorted(params)}: {exc}") from exc
