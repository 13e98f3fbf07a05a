"""Arguments and helpers that several subcommands share."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from mpc4wis.model import Robot

__all__ = ["add_robot_arguments", "robot_from_args"]


def add_robot_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--robot FILE`` / ``--steer-limit-deg DEG`` (mutually exclusive) to a parser."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--robot", type=Path, help="robot TOML file (default: the paper robot)")
    group.add_argument(
        "--steer-limit-deg",
        type=float,
        help="the paper robot with symmetric limits ±DEG instead of ±130",
    )


def robot_from_args(args: argparse.Namespace) -> Robot:
    """Return the robot selected by :func:`add_robot_arguments`."""
    from mpc4wis.model import Robot

    if getattr(args, "robot", None) is not None:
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
