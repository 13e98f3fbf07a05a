"""The ``config`` subcommand: the planner registry's names and their parameter files.

``mpc4wis config --list``
    every registry name with its kind, policy and summary;
``mpc4wis config --dump aug-DWA-2 > p.toml``
    every parameter of one entry as a parameter file (``--config p.toml`` reproduces it);
``mpc4wis config --check p.toml``
    read a parameter file and say what it changes against its entry.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

__all__ = ["register"]


def register(subparsers: Any) -> None:
    """Add the ``config`` subcommand."""
    parser = subparsers.add_parser(
        "config",
        help="list the planner registry, dump an entry's parameters as TOML, check a file",
        description="Every planner of the registry with its complete parameters: dump them "
        "as a parameter file, edit it, and give it to simulate, experiment or robot with "
        "--config.",
    )
    action = parser.add_mutually_exclusive_group(required=True)
    action.add_argument("--list", action="store_true", help="list the registry's names")
    action.add_argument(
        "--dump", metavar="NAME", help="print every parameter of a registry entry as TOML"
    )
    action.add_argument(
        "--check", type=Path, metavar="FILE", help="read a parameter file, print what it changes"
    )
    parser.set_defaults(func=_cmd_config)


def _cmd_config(args: argparse.Namespace) -> int:
    from mpc4wis.planning.params import load_params, params_to_mapping, params_to_toml
    from mpc4wis.planning.registry import PLANNERS, planner_params

    if args.list:
        print(f"{'name':<12} {'kind':<8} {'policy':<9} summary")
        for name, entry in PLANNERS.items():
            p = entry.params
            print(f"{name:<12} {p.kind:<8} {p.policy:<9} {entry.summary}")
        return 0
    if args.dump is not None:
        print(params_to_toml(planner_params(args.dump)), end="")
        return 0
    params = load_params(args.check)
    base = params_to_mapping(planner_params(params.name))
    changed = _differences(base, params_to_mapping(params))
    label = f" (runs as {params.label!r})" if params.label else ""
    print(f"{args.check}: parameters of {params.name!r}{label}")
    if not changed:
        print("  the same as the registry's")
    for key, (old, new) in changed.items():
        print(f"  {key}: {old!r} -> {new!r}")
    return 0


def _differences(
    old: dict[str, Any], new: dict[str, Any], prefix: str = ""
) -> dict[str, tuple[Any, Any]]:
    """Return ``{key path: (old, new)}`` of every value that differs."""
    out: dict[str, tuple[Any, Any]] = {}
    for key in dict.fromkeys([*old, *new]):
        a, b = old.get(key), new.get(key)
        path = f"{prefix}.{key}" if prefix else key
        if isinstance(a, dict) and isinstance(b, dict):
            out.update(_differences(a, b, path))
        elif a != b:
            out[path] = (a, b)
    return out
