"""Arguments and helpers that several subcommands share."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from mpc4wis.errors import ConfigurationError

if TYPE_CHECKING:
    from mpc4wis.model import Robot
    from mpc4wis.planning.registry import PlannerParams

__all__ = [
    "add_planner_arguments",
    "add_robot_arguments",
    "check_output",
    "params_from_args",
    "robot_from_args",
    "robots_from_args",
]


def add_robot_arguments(parser: argparse.ArgumentParser, multiple: bool = False) -> None:
    """Add ``--robot FILE`` / ``--steer-limit-deg DEG`` (mutually exclusive) to a parser.

    With ``multiple``, ``--robot`` may be given several times (:func:`robots_from_args`).
    """
    group = parser.add_mutually_exclusive_group()
    if multiple:
        group.add_argument(
            "--robot",
            type=Path,
            action="append",
            help="robot TOML file (repeatable: every scenario runs with each; default: the "
            "paper robot)",
        )
    else:
        group.add_argument("--robot", type=Path, help="robot TOML file (default: the paper robot)")
    group.add_argument(
        "--steer-limit-deg",
        type=float,
        help="the paper robot with symmetric limits ±DEG instead of ±130",
    )


def robots_from_args(args: argparse.Namespace) -> list[Robot]:
    """Return the robots selected by :func:`add_robot_arguments` (``multiple=True``)."""
    from mpc4wis.model import Robot

    files = getattr(args, "robot", None)
    if files:
        return [Robot.from_toml(path) for path in files]
    return [robot_from_args(args)]


def robot_from_args(args: argparse.Namespace) -> Robot:
    """Return the robot selected by :func:`add_robot_arguments`."""
    from mpc4wis.model import Robot

    if getattr(args, "robot", None) is not None and not isinstance(args.robot, list):
        return Robot.from_toml(args.robot)
    limit = getattr(args, "steer_limit_deg", None)
    if limit is not None:
        return Robot.rectangular(
            steer_min_deg=-limit,
            steer_max_deg=limit,
            name=f"paper ±{limit:g}°",
            allow_narrow_range=limit < 90,
        )
    return Robot.paper()


def add_planner_arguments(parser: argparse.ArgumentParser, default: str = "follow") -> None:
    """Add ``--planner NAME`` and ``--config FILE`` (a parameter file)."""
    parser.add_argument(
        "--planner",
        default=None,
        metavar="NAME",
        help=f"a name of the planner registry (default: the --config file's, else {default}; "
        "`mpc4wis config --list` lists them)",
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="PARAMS.toml",
        help="a parameter file (`mpc4wis config --dump NAME` writes one)",
    )
    parser.set_defaults(default_planner=default)


def params_from_args(args: argparse.Namespace) -> PlannerParams:
    """Return the parameters selected by :func:`add_planner_arguments`."""
    from mpc4wis.planning.params import load_params
    from mpc4wis.planning.registry import planner_params

    if args.config is not None:
        return load_params(args.config, args.planner)
    return planner_params(args.planner or args.default_planner)


def check_output(path: Path | None, suffixes: tuple[str, ...], option: str) -> None:
    """Refuse an output path before a run: a missing folder or an unknown suffix."""
    if path is None:
        return
    if path.suffix.lower() not in suffixes:
        raise ConfigurationError(
            f"{option} {path}: write to a file ending in {' or '.join(suffixes)}"
        )
    folder = path.parent
    if not folder.is_dir():
        raise ConfigurationError(f"{option} {path}: the folder {folder} does not exist; create it")
