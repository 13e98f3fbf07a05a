"""Parameter files: every parameter of a registry entry as TOML, and back.

``mpc4wis config --dump aug-DWA-2`` writes an entry's complete parameters
(:func:`params_to_toml`); ``--config FILE`` on ``simulate``, ``experiment`` and ``robot``
reads them back (:func:`load_params`), so that a dumped file reproduces the preset
exactly and an edited one changes only what it says. The layout follows Nav2's: one table
per component, ::

    name = "aug-DWA-2"        # the registry entry these parameters configure
    policy = "basic"          # the flip manager's policy
    label = "my-dwa"          # optional: the name runs and results carry

    [planner]                 # the planner's settings (DWA: with the critic chain in order)
    critics = ["Oscillation", "Obstacle", ...]
    [critics.SwerveConstraint]    # each critic's constructor arguments
    [reference]               # dwa-mpc: the settings of the DWA that supplies the reference
    [tracker]                 # mpc-*: backend = "daqp", and its tables:
    [tracker.problem]         #   the QP of one piece
    [tracker.search]          #   the branch and bound over the pieces
    [tracker.daqp]            #   the backend's solver options
    [flip_advisor]            # mpc-*: when a flip pays
    [flip_manager]            # the flip manager's thresholds
    [progress]                # the progress monitor: stall window, recoveries, guard

A key left out keeps the entry's value; ``"none"`` leaves an optional setting unset (its
default rule, e.g. the robot's limits), and a swerve critic's ``scale = "paper"`` is the
paper's weighting rule. Unknown tables and keys are errors that name the file, the key and
its line, and so are values the settings refuse.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Mapping
from functools import cache
from pathlib import Path
from typing import Any, Literal

import tomli_w
from pydantic import StrictFloat, create_model

from mpc4wis.errors import ConfigurationError
from mpc4wis.model import POLICIES
from mpc4wis.mpc import backend_class
from mpc4wis.planning.dwa.presets import check_critic
from mpc4wis.planning.dwa.registry import (
    CriticParams,
    constructor_parameters,
    critic_class,
)
from mpc4wis.planning.mpc_planner import MpcPlannerSettings
from mpc4wis.planning.registry import PlannerParams, planner_entry
from mpc4wis.schema import Document, model_for, parse_toml, read_toml, validate
from mpc4wis.tracker.settings import TrackerSettings

__all__ = [
    "load_params",
    "params_from_document",
    "params_from_text",
    "params_to_mapping",
    "params_to_toml",
]

_KIND = "parameter file"
#: Keys of MpcPlannerSettings that are tables of their own in a file.
_MPC_PARTS = ("tracker", "solver", "flip")
#: The words a file writes for None.
_NONE = "none"


# ---------------------------------------------------------------------------------------
# Settings <-> tables
# ---------------------------------------------------------------------------------------
def _value(value: Any) -> Any:
    """Return a setting's value as TOML has it (None as "none", tuples as lists)."""
    if value is None:
        return _NONE
    if isinstance(value, tuple | list):
        return [_value(v) for v in value]
    return value


def _table(obj: Any, skip: tuple[str, ...] = ()) -> dict[str, Any]:
    """Return the fields of a settings dataclass as a TOML table."""
    return {
        f.name: _value(getattr(obj, f.name))
        for f in dataclasses.fields(obj)
        if f.name not in skip and not f.name.startswith("_")
    }


_LAYOUTS: dict[tuple[type, tuple[str, ...]], Any] = {}


def _layout(cls: type, skip: tuple[str, ...] = ()) -> Any:
    """Return the layout of a settings dataclass's table (every field optional)."""
    key = (cls, skip)
    if key not in _LAYOUTS:
        hints = typing.get_type_hints(cls)
        fields = {
            f.name: hints[f.name]
            for f in dataclasses.fields(cls)
            if f.name not in skip and f.init and not f.name.startswith("_")
        }
        _LAYOUTS[key] = model_for(f"{cls.__name__}Table", fields)
    return _LAYOUTS[key]


def _given(doc: Document, loc: tuple[str | int, ...], table: Any, layout: Any) -> dict[str, Any]:
    """Return the keys a table of the file sets, checked against ``layout``."""
    if table is None:
        return {}
    if not isinstance(table, Mapping):
        raise doc.error(loc, f"expected a table, got {table!r}")
    checked = validate(layout, doc, table, loc)
    return {key: getattr(checked, key) for key in checked.model_fields_set}


def _replace(doc: Document, loc: tuple[str | int, ...], base: Any, changes: dict[str, Any]) -> Any:
    """Return ``base`` with ``changes``; a value the settings refuse names its key and line."""
    if not changes:
        return base
    try:
        return dataclasses.replace(base, **changes)
    except ConfigurationError as exc:
        key = str(exc).split(":", 1)[0]
        raise doc.error(loc + ((key,) if key in changes else ()), str(exc)) from exc


def _merge(doc: Document, loc: tuple[str, ...], base: Any, skip: tuple[str, ...] = ()) -> Any:
    """Return the settings ``base`` with the table at ``loc`` of the file applied."""
    table: Any = doc.data
    for part in loc:
        table = table.get(part) if isinstance(table, Mapping) else None
    changes = _given(doc, loc, table, _layout(type(base), skip))
    return _replace(doc, loc, base, changes)


# ---------------------------------------------------------------------------------------
# Critics
# ---------------------------------------------------------------------------------------
@cache
def _critic_layout(kind: str) -> Any:
    """Return the layout of ``[critics.<name>]`` for a critic class: its arguments, ``class``."""
    cls = critic_class(kind)
    hints = typing.get_type_hints(cls.__init__)
    names = [p for p in constructor_parameters(cls) if p != "scale"]
    base = model_for(f"{kind}Critic", {"class": str, **{n: hints[n] for n in names}})
    # scale: a number, or "none" (the class's default weight); the swerve critic's also
    # "paper" (the paper's weighting rule)
    words = ("paper", _NONE) if kind == "SwerveConstraint" else (_NONE,)
    scale: Any = StrictFloat | Literal[words] | None
    return create_model(f"{kind}CriticTable", __base__=base, scale=(scale, None))


def _critic_table(critic: CriticParams) -> dict[str, Any]:
    out = {key: _value(value) for key, value in critic.values}
    if critic.kind != critic.name:
        out = {"class": critic.kind, **out}
    return out


def _critics(
    doc: Document, chain_loc: tuple[str, ...], base: tuple[CriticParams, ...]
) -> tuple[CriticParams, ...]:
    """Return the chain: ``critics = [...]`` of the table at ``chain_loc``, then each table."""
    table = doc.data.get(chain_loc[0]) if isinstance(doc.data, Mapping) else None
    names = [c.name for c in base]
    if isinstance(table, Mapping) and "critics" in table:
        listed = table["critics"]
        if not isinstance(listed, list) or not all(isinstance(n, str) for n in listed):
            raise doc.error((*chain_loc, "critics"), "expected a list of critic names")
        names = list(listed)
    tables = doc.data.get("critics", {})
    if not isinstance(tables, Mapping):
        raise doc.error(("critics",), "expected [critics.<name>] tables")
    for name in tables:
        if name not in names:
            raise doc.error(
                ("critics", name),
                f"{name!r} is not in the chain {names}; add it to {chain_loc[0]}.critics",
            )
    by_name = {c.name: c for c in base}
    out: list[CriticParams] = []
    for name in names:
        given = tables.get(name)
        kind = given.get("class") if isinstance(given, Mapping) else None
        old = by_name.get(name)
        kind = kind or (old.kind if old is not None else name)
        try:
            critic_class(kind)
        except ConfigurationError as exc:
            raise doc.error(("critics", name), f"{exc} (or give `class = ...`)") from exc
        changes = _given(doc, ("critics", name), given, _critic_layout(kind))
        changes.pop("class", None)
        if changes.get("scale") == _NONE:
            changes["scale"] = None
        start = old if old is not None and old.kind == kind else CriticParams(name, kind)
        try:
            critic = start.replace(**changes)
            check_critic(critic)
        except ConfigurationError as exc:
            raise doc.error(("critics", name), str(exc)) from exc
        out.append(critic)
    return tuple(out)


# ---------------------------------------------------------------------------------------
# The tracker
# ---------------------------------------------------------------------------------------
def _tracker(doc: Document, base: MpcPlannerSettings, backend: str) -> tuple[Any, str]:
    """Return the MPC settings with ``[tracker]`` / ``[flip_advisor]`` applied, and the backend."""
    table = doc.data.get("tracker", {})
    if not isinstance(table, Mapping):
        raise doc.error(("tracker",), "expected a table [tracker]")
    new_backend = table.get("backend", backend)
    try:
        options_type = backend_class(new_backend).options_type
    except ConfigurationError as exc:
        raise doc.error(("tracker", "backend"), str(exc)) from exc
    allowed = ("backend", "problem", "search", new_backend)
    for key in table:
        if key not in allowed:
            raise doc.error(
                ("tracker", key),
                f"unknown key; [tracker] takes {', '.join(allowed)} (the backend's options "
                f"table is [tracker.{new_backend}])",
            )
    problem = _merge(doc, ("tracker", "problem"), base.tracker.problem)
    search = _merge(doc, ("tracker", "search"), base.tracker.search)
    defaults = options_type()
    solver = base.solver if new_backend == backend else None
    solver = _merge(doc, ("tracker", new_backend), solver or defaults)
    if solver == defaults:
        solver = None  # the backend's defaults, as the presets say them
    settings = dataclasses.replace(
        base,
        tracker=TrackerSettings(problem=problem, search=search),
        solver=solver,
        flip=_merge(doc, ("flip_advisor",), base.flip),
    )
    return _merge(doc, ("planner",), settings, _MPC_PARTS), new_backend


# ---------------------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------------------
_TOP = (
    "name",
    "label",
    "policy",
    "planner",
    "critics",
    "reference",
    "tracker",
    "flip_advisor",
    "flip_manager",
    "progress",
)
_TABLES_OF_KIND: dict[str, tuple[str, ...]] = {
    "follow": ("planner", "flip_manager", "progress"),
    "dwa": ("planner", "critics", "flip_manager", "progress"),
    "mpc": ("planner", "tracker", "flip_advisor", "flip_manager", "progress"),
    "dwa-mpc": (
        "planner",
        "critics",
        "reference",
        "tracker",
        "flip_advisor",
        "flip_manager",
        "progress",
    ),
    "custom": ("flip_manager", "progress"),
}


def params_from_document(doc: Document, name: str | None = None) -> PlannerParams:
    """Return the parameters a parsed parameter file gives (on top of its entry's).

    Parameters
    ----------
    doc
        The parsed file.
    name
        The registry entry when the file names none (``--planner``); when both name one,
        they must agree.
    """
    data = doc.data
    for key in data:
        if key not in _TOP:
            raise doc.error((key,), f"unknown key; a parameter file takes {', '.join(_TOP)}")
    own = data.get("name")
    if own is not None and not isinstance(own, str):
        raise doc.error(("name",), f"expected a registry name, got {own!r}")
    if own is not None and name is not None and own != name:
        raise doc.error(
            ("name",), f"the file configures {own!r}, but {name!r} was asked for; drop one"
        )
    entry_name = own or name
    if entry_name is None:
        raise doc.error(("name",), "missing; add `name = <registry entry>` (or pass --planner)")
    try:
        base = planner_entry(entry_name).params
    except ConfigurationError as exc:
        raise doc.error(("name",), str(exc)) from exc
    allowed = _TABLES_OF_KIND[base.kind]
    for key in data:
        if key in _TOP and key not in ("name", "label", "policy") and key not in allowed:
            raise doc.error(
                (key,), f"a {base.kind} planner has no [{key}]; its tables: {', '.join(allowed)}"
            )
    changes: dict[str, Any] = {}
    for key in ("policy", "label"):
        if key in data:
            value = data[key]
            if not isinstance(value, str) or (key == "policy" and value not in POLICIES):
                choices = f"one of {POLICIES}" if key == "policy" else "a string"
                raise doc.error((key,), f"expected {choices}, got {value!r}")
            changes[key] = value
    changes["flip_manager"] = _merge(doc, ("flip_manager",), base.flip_manager)
    changes["progress"] = _merge(doc, ("progress",), base.progress)
    if base.kind in ("follow", "dwa"):
        changes["planner"] = _merge_planner(doc, base.planner, chain=base.kind == "dwa")
    if base.kind in ("dwa", "dwa-mpc"):
        chain_loc = ("planner",) if base.kind == "dwa" else ("reference",)
        changes["critics"] = _critics(doc, chain_loc, base.critics)
    if base.kind == "dwa-mpc":
        assert base.reference is not None
        changes["reference"] = _merge_planner(doc, base.reference, True, "reference")
    if base.kind in ("mpc", "dwa-mpc"):
        assert base.backend is not None
        changes["planner"], changes["backend"] = _tracker(doc, base.planner, base.backend)
    try:
        return dataclasses.replace(base, **changes)
    except ConfigurationError as exc:
        raise doc.error((), str(exc)) from exc


def _merge_planner(doc: Document, base: Any, chain: bool, table: str = "planner") -> Any:
    """Apply ``[planner]`` (or ``[reference]``) to settings; a DWA's also lists its critics."""
    data = doc.data.get(table)
    if chain and isinstance(data, Mapping):
        data = {k: v for k, v in data.items() if k != "critics"}
    changes = _given(doc, (table,), data, _layout(type(base)))
    return _replace(doc, (table,), base, changes)


def load_params(path: str | Path, name: str | None = None) -> PlannerParams:
    """Read a parameter file; see :func:`params_from_document`."""
    return params_from_document(read_toml(path, _KIND), name)


def params_from_text(
    text: str, source: str = "<parameters>", name: str | None = None
) -> PlannerParams:
    """Parse parameter-file text; see :func:`params_from_document`."""
    return params_from_document(parse_toml(text, source, _KIND), name)


def params_to_mapping(params: PlannerParams) -> dict[str, Any]:
    """Return every parameter of ``params`` as the tables of a parameter file."""
    out: dict[str, Any] = {"name": params.name, "policy": params.policy}
    if params.label is not None:
        out["label"] = params.label
    kind = params.kind
    if kind in ("follow", "dwa"):
        out["planner"] = _table(params.planner)
    if kind == "dwa":
        out["planner"]["critics"] = [c.name for c in params.critics]
    if kind in ("mpc", "dwa-mpc"):
        s: MpcPlannerSettings = params.planner
        out["planner"] = _table(s, _MPC_PARTS)
        if kind == "dwa-mpc":
            assert params.reference is not None
            out["reference"] = {
                **_table(params.reference),
                "critics": [c.name for c in params.critics],
            }
        assert params.backend is not None
        solver = s.solver or backend_class(params.backend).options_type()
        out["tracker"] = {
            "backend": params.backend,
            "problem": _table(s.tracker.problem),
            "search": _table(s.tracker.search),
            params.backend: _table(solver),
        }
        out["flip_advisor"] = _table(s.flip)
    if kind in ("dwa", "dwa-mpc"):
        out["critics"] = {c.name: _critic_table(c) for c in params.critics}
    out["flip_manager"] = _table(params.flip_manager)
    out["progress"] = _table(params.progress)
    return out


def params_to_toml(params: PlannerParams) -> str:
    """Return every parameter of ``params`` as a parameter file (see the module notes)."""
    head = (
        f"# Every parameter of {params.name!r} ({planner_entry(params.name).summary}).\n"
        "# Written by `mpc4wis config --dump`; give it to simulate, experiment or robot with\n"
        '# --config. Keys left out keep the entry\'s values; "none" leaves a setting unset.\n\n'
    )
    return head + tomli_w.dumps(params_to_mapping(params))
