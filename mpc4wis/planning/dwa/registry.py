"""Critics by name (:data:`CRITICS`, :func:`make_critic`) and their parameters as data.

A chain of critics is described by :class:`CriticParams`, one per critic: the critic's
class (a key of :data:`CRITICS`) and the keyword arguments of its constructor. That is
what parameter files hold (``[critics.<name>]``) and what :func:`build_critics` turns
back into critics; :func:`critic_params` reads them off a critic.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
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

__all__ = ["CRITICS", "CriticParams", "build_critic", "critic_params", "make_critic"]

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


def make_critic(kind: str, /, **params: Any) -> BaseCritic:
    """Return a critic of class ``kind`` (a key of :data:`CRITICS`) built with ``params``.

    Examples
    --------
    >>> make_critic("Smoothness", alpha_smoothness=2.0, dv_max=0.2).name
    'Smoothness'
    """
    cls = critic_class(kind)
    try:
        return cls(**params)
    except TypeError as exc:
        raise ConfigurationError(f"{kind}: bad parameters {sorted(params)}: {exc}") from exc


def critic_class(kind: str) -> type[BaseCritic]:
    """Return the critic class registered as ``kind``; unknown names list the known ones."""
    cls = CRITICS.get(kind)
    if cls is None:
        raise ConfigurationError(
            f"name: unknown critic {kind!r}; choose one of {', '.join(sorted(CRITICS))}"
        )
    return cls


def constructor_parameters(cls: type[BaseCritic]) -> tuple[str, ...]:
    """Return the names of a critic class's constructor parameters (without ``name``)."""
    signature = inspect.signature(cls.__init__)
    return tuple(p for p in signature.parameters if p not in ("self", "name"))


@dataclass(frozen=True)
class CriticParams:
    """One critic of a chain, as data.

    Attributes
    ----------
    name
        The critic's name in the chain (its key in a parameter file, its label in
        diagnostics).
    kind
        Its class, a key of :data:`CRITICS` (by default the name).
    values
        Keyword arguments of the constructor, in constructor order.
    """

    name: str
    kind: str = ""
    values: tuple[tuple[str, Any], ...] = field(default=())

    def __post_init__(self) -> None:
        if not self.kind:
            object.__setattr__(self, "kind", self.name)
        allowed = constructor_parameters(critic_class(self.kind))
        unknown = sorted(set(dict(self.values)) - set(allowed))
        if unknown:
            raise ConfigurationError(
                f"critics.{self.name}: unknown parameter(s) {unknown}; {self.kind} takes "
                f"{list(allowed)}"
            )

    @property
    def params(self) -> dict[str, Any]:
        """The constructor's keyword arguments as a dict."""
        return dict(self.values)

    def replace(self, **changes: Any) -> CriticParams:
        """Return a copy with some constructor arguments changed."""
        merged = {**self.params, **changes}
        order = constructor_parameters(critic_class(self.kind))
        return CriticParams(
            self.name, self.kind, tuple((k, merged[k]) for k in order if k in merged)
        )


def critic_params(critic: BaseCritic) -> CriticParams:
    """Return the parameters that rebuild ``critic`` (read off its attributes)."""
    kind = type(critic).default_name
    names = constructor_parameters(type(critic))
    values = tuple((key, getattr(critic, key)) for key in names)
    return CriticParams(critic.name, kind, values)


def build_critic(params: CriticParams, overrides: Mapping[str, Any] | None = None) -> BaseCritic:
    """Return the critic that ``params`` describes (with ``overrides`` of its arguments)."""
    values: dict[str, Any] = {**params.params, **(overrides or {}), "name": params.name}
    return make_critic(params.kind, **values)


def chain_names(chain: Sequence[CriticParams]) -> tuple[str, ...]:
    """Return the critic names of a chain; a name used twice is an error."""
    names = tuple(c.name for c in chain)
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ConfigurationError(f"critics: {twice} appear twice; give each critic its own name")
    return names
