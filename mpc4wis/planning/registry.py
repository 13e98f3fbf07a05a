"""One registry of every local planner by name, with every parameter as data.

=============  ========  =====================================================================
name           kind      what it is
=============  ========  =====================================================================
follow         follow    pure pursuit on the global path (knows nothing of steering limits)
baseline-1..2  dwa       the paper's stock DWA (Table I), basic / shortest transition
aug-DWA-1..4   dwa       the paper's DWA with the swerve-constraint and smoothness critics
mpc-osqp       mpc       the velocity tracker in the smooth set, on OSQP
mpc-casadi     mpc       ... on CasADi: the exact steering-rate NLP (IPOPT, compiled C)
mpc-daqp       mpc       ... on DAQP
dwa-mpc        dwa-mpc   the tracker with baseline-1's DWA choice as its reference
=============  ========  =====================================================================

An entry's :class:`PlannerParams` hold everything that shapes a run: the flip manager's
policy and settings, the planner's settings and, by kind, the DWA's critic chain, the
tracker's backend, problem, search and solver options and the flip advisor. They are
plain frozen dataclasses, so a variant is ``dataclasses.replace`` away, and
:mod:`mpc4wis.planning.params` writes and reads them as TOML. :func:`make_planner` builds
the planner of a name or of parameters; :func:`register_planner` adds a planner of your
own (its parameters are the policy and the flip-manager settings only).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from mpc4wis.errors import ConfigurationError
from mpc4wis.flip_manager import FlipManager, FlipSettings
from mpc4wis.model import POLICIES, Robot
from mpc4wis.mpc import BACKENDS, CasadiOptions, backend_class
from mpc4wis.planning.dwa.core import DwaSettings
from mpc4wis.planning.dwa.planner import DwaPlanner
from mpc4wis.planning.dwa.presets import (
    PAPER_CONFIGS,
    build_critics,
    paper_critics,
    paper_flip_settings,
    paper_policy,
)
from mpc4wis.planning.dwa.registry import CriticParams
from mpc4wis.planning.follower import FollowerSettings, PathFollower
from mpc4wis.planning.interfaces import LocalPlanner
from mpc4wis.planning.mpc_planner import DwaMpcPlanner, MpcPlanner, MpcPlannerSettings
from mpc4wis.planning.progress import ProgressSettings

__all__ = [
    "KINDS",
    "PLANNERS",
    "PlannerEntry",
    "PlannerParams",
    "make_flip_manager",
    "make_planner",
    "planner_entry",
    "planner_names",
    "planner_params",
    "register_planner",
]

#: Kinds of planner (each with its own parameter layout), plus ``custom`` for planners
#: registered with a factory.
KINDS: tuple[str, ...] = ("follow", "dwa", "mpc", "dwa-mpc", "custom")

_SETTINGS_TYPE: dict[str, type] = {
    "follow": FollowerSettings,
    "dwa": DwaSettings,
    "mpc": MpcPlannerSettings,
    "dwa-mpc": MpcPlannerSettings,
}


@dataclass(frozen=True)
class PlannerParams:
    """Every parameter of one configuration of the registry.

    Attributes
    ----------
    name
        The registry entry these parameters configure.
    kind
        The entry's kind (:data:`KINDS`): it fixes which fields below are used.
    policy
        The flip manager's policy (``"basic"``, ``"shortest"``, ``"sticky"``).
    flip_manager
        The flip manager's settings.
    planner
        The planner's settings: :class:`~mpc4wis.planning.follower.FollowerSettings`
        (``follow``), :class:`~mpc4wis.planning.dwa.core.DwaSettings` (``dwa``),
        :class:`~mpc4wis.planning.mpc_planner.MpcPlannerSettings` (``mpc``, ``dwa-mpc``:
        tracker, solver options and flip advisor inside); None for ``custom``.
    critics
        The DWA's critic chain in order (``dwa``; ``dwa-mpc``: its reference DWA's).
    reference
        ``dwa-mpc``: the settings of the DWA that supplies the reference.
    backend
        ``mpc``, ``dwa-mpc``: the tracker backend (a key of :data:`mpc4wis.mpc.BACKENDS`).
    label
        The name runs and results carry (None: ``name``).
    progress
        The progress monitor's settings around the planner (stall detection, recoveries,
        the collision guard; :mod:`mpc4wis.planning.progress`).
    """

    name: str
    kind: str
    policy: str = "sticky"
    flip_manager: FlipSettings = field(default_factory=FlipSettings)
    planner: Any = None
    critics: tuple[CriticParams, ...] = ()
    reference: DwaSettings | None = None
    backend: str | None = None
    label: str | None = None
    progress: ProgressSettings = field(default_factory=ProgressSettings)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigurationError(f"kind: unknown kind {self.kind!r}; choose one of {KINDS}")
        if self.policy not in POLICIES:
            raise ConfigurationError(
                f"policy: unknown policy {self.policy!r}; choose one of {POLICIES}"
            )
        if not isinstance(self.progress, ProgressSettings):
            raise ConfigurationError(
                f"progress: expected ProgressSettings, got {type(self.progress)!r}"
            )
        if not isinstance(self.flip_manager, FlipSettings):
            raise ConfigurationError(
                f"flip_manager: expected FlipSettings, got {type(self.flip_manager)!r}"
            )
        expected = _SETTINGS_TYPE.get(self.kind)
        if expected is not None and not isinstance(self.planner, expected):
            raise ConfigurationError(
                f"planner: a {self.kind} planner takes {expected.__name__}, got "
                f"{type(self.planner).__name__}"
            )
        if self.kind in ("mpc", "dwa-mpc"):
            if self.backend is None:
                raise ConfigurationError(f"backend: a {self.kind} planner needs a backend")
            cls = backend_class(self.backend)
            solver = self.planner.solver
            if solver is not None and not isinstance(solver, cls.options_type):
                raise ConfigurationError(
                    f"tracker.{self.backend}: the {self.backend} backend takes "
                    f"{cls.options_type.__name__}, got {type(solver).__name__}"
                )
        if self.kind == "dwa-mpc" and not isinstance(self.reference, DwaSettings):
            raise ConfigurationError("reference: a dwa-mpc planner needs the DWA's settings")

    @property
    def run_label(self) -> str:
        """The name runs and results carry."""
        return self.label or self.name


@dataclass(frozen=True)
class PlannerEntry:
    """One name of the registry.

    Attributes
    ----------
    name
        The name used on the command line, in experiments and in results.
    summary
        One line on what it is.
    params
        Its complete default parameters.
    factory
        ``custom`` entries only: ``factory(robot) -> LocalPlanner``.
    """

    name: str
    summary: str
    params: PlannerParams
    factory: Callable[[Robot], LocalPlanner] | None = field(default=None, compare=False)


#: Every registered planner by name (in the order of the table above).
PLANNERS: dict[str, PlannerEntry] = {}


def _add(entry: PlannerEntry) -> None:
    PLANNERS[entry.name] = entry


def register_planner(
    name: str,
    factory: Callable[[Robot], LocalPlanner],
    *,
    policy: str = "sticky",
    flip_settings: FlipSettings | None = None,
    summary: str = "",
) -> PlannerEntry:
    """Register a planner of your own under ``name`` (replacing an earlier registration).

    Parameters
    ----------
    name
        The planner's name.
    factory
        ``factory(robot) -> LocalPlanner``.
    policy
        The flip manager's policy this planner runs with.
    flip_settings
        The flip manager's settings (None: the defaults).
    summary
        One line on what it is.
    """
    if not isinstance(name, str) or not name:
        raise ConfigurationError(f"name: a planner needs a non-empty name, got {name!r}")
    if not callable(factory):
        raise ConfigurationError(f"factory: planner {name!r} needs a callable factory(robot)")
    params = PlannerParams(name, "custom", policy, flip_settings or FlipSettings())
    entry = PlannerEntry(name, summary or "a registered planner", params, factory)
    _add(entry)
    return entry


def planner_names() -> tuple[str, ...]:
    """Return every registered name, in registration order."""
    return tuple(PLANNERS)


def planner_entry(name: str) -> PlannerEntry:
    """Return the entry of ``name``; unknown names list the known ones."""
    entry = PLANNERS.get(name)
    if entry is None:
        raise ConfigurationError(
            f"planner: unknown planner {name!r}; choose one of {', '.join(planner_names())}"
        )
    return entry


def planner_params(name: str) -> PlannerParams:
    """Return the complete default parameters of the entry ``name``."""
    return planner_entry(name).params


def make_planner(planner: str | PlannerParams, robot: Robot) -> LocalPlanner:
    """Build the planner of a registry name or of parameters, for ``robot``."""
    params = planner_params(planner) if isinstance(planner, str) else planner
    if not isinstance(params, PlannerParams):
        raise ConfigurationError(
            f"planner: expected a registry name or PlannerParams, got {type(params)!r}"
        )
    if params.kind == "custom":
        factory = planner_entry(params.name).factory
        assert factory is not None
        built = factory(robot)
        if not isinstance(built, LocalPlanner):
            raise ConfigurationError(
                f"planner {params.name!r}: the factory returned {type(built)!r}, which lacks "
                "the LocalPlanner methods name / reset(robot) / plan(context)"
            )
        return built
    label = params.run_label
    if params.kind == "follow":
        follower = PathFollower(robot, params.planner)
        follower.name = label
        return follower
    if params.kind == "dwa":
        return _dwa(robot, params.planner, params.critics, label)
    assert params.backend is not None
    if params.kind == "mpc":
        return MpcPlanner(robot, params.backend, params.planner, label)
    assert params.reference is not None
    reference = functools.partial(
        _dwa, settings=params.reference, critics=params.critics, label="dwa-reference"
    )
    return DwaMpcPlanner(robot, params.backend, params.planner, label, reference_planner=reference)


def _dwa(
    robot: Robot, settings: DwaSettings, critics: tuple[CriticParams, ...], label: str
) -> DwaPlanner:
    return DwaPlanner(robot, settings, build_critics(robot, settings, critics), name=label)


def make_flip_manager(
    params: PlannerParams | str,
    robot: Robot,
    policy: str | None = None,
    settings: FlipSettings | None = None,
) -> FlipManager:
    """Return the flip manager a configuration runs with.

    ``policy`` and ``settings`` override the configuration's (None: keep them).
    """
    p = planner_params(params) if isinstance(params, str) else params
    return FlipManager(robot, policy or p.policy, settings or p.flip_manager)


# -- the built-in entries ------------------------------------------------------------------
_add(
    PlannerEntry(
        "follow",
        "pure pursuit on the global path (knows nothing of steering limits)",
        PlannerParams("follow", "follow", planner=FollowerSettings()),
    )
)
for _name in PAPER_CONFIGS:
    _add(
        PlannerEntry(
            _name,
            f"the paper's {_name} (Table I)",
            PlannerParams(
                _name,
                "dwa",
                paper_policy(_name),
                paper_flip_settings(),
                DwaSettings(),
                paper_critics(_name),
            ),
        )
    )
#: mpc-casadi solves what only CasADi offers here: the steering rates exact (``nlp``);
#: ``CasadiOptions(method="conic")`` is the same QP as the other backends.
_SOLVERS: dict[str, Any] = {"casadi": CasadiOptions(method="nlp")}
_SUMMARIES = {
    "casadi": "the velocity tracker in the smooth set, exact steering rates (CasADi NLP)",
}
for _backend in BACKENDS:
    _add(
        PlannerEntry(
            f"mpc-{_backend}",
            _SUMMARIES.get(_backend, f"the velocity tracker in the smooth set, on {_backend}"),
            PlannerParams(
                f"mpc-{_backend}",
                "mpc",
                planner=MpcPlannerSettings(solver=_SOLVERS.get(_backend)),
                backend=_backend,
            ),
        )
    )
_add(
    PlannerEntry(
        "dwa-mpc",
        "the tracker with baseline-1's DWA choice as its reference",
        PlannerParams(
            "dwa-mpc",
            "dwa-mpc",
            planner=MpcPlannerSettings(),
            critics=paper_critics("baseline-1"),
            reference=DwaSettings(),
            backend="osqp",
        ),
    )
)
