"""Arguments and helpers that several subcommands share."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mpc4wis.errors import ConfigurationError

if TYPE_CHECKING:
    from mpc4wis.can.loop import LoopSettings
    from mpc4wis.model import Robot
    from mpc4wis.planning.registry import PlannerParams

#: The figure formats the commands write (matplotlib knows more; these are the ones kept).
FIGURE_SUFFIXES = (".png", ".svg", ".pdf")

__all__ = [
    "FIGURE_SUFFIXES",
    "PLANT_CHOICES",
    "PROFILE_CHOICES",
    "add_loop_arguments",
    "add_planner_arguments",
    "add_robot_arguments",
    "add_world_arguments",
    "check_output",
    "check_output_dir",
    "check_port",
    "check_recording",
    "loop_settings_from_args",
    "params_from_args",
    "physics_from_args",
    "robot_from_args",
    "robots_from_args",
    "world_options",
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


#: The plants and profiles the commands offer: the names of ``mpc4wis.sim.plants`` and
#: ``mpc4wis.sim.profiles``, spelled here so that building the parser imports no physics
#: (a test keeps them equal).
PLANT_CHOICES: tuple[str, ...] = ("kinematic", "mujoco")
PROFILE_CHOICES: tuple[str, ...] = ("simulation", "physical")


def add_world_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--plant`` and ``--profile``: the physics and the world's profile of a run."""
    parser.add_argument(
        "--plant",
        choices=PLANT_CHOICES,
        default="kinematic",
        help="the physics: the kinematic plant (default) or MuJoCo (pip install '.[mujoco]')",
    )
    parser.add_argument(
        "--profile",
        choices=PROFILE_CHOICES,
        default="simulation",
        help="the world: simulation (default) or physical (the paper's physical robot: slower "
        "steering, a less predictable floor, localisation disturbed by clutter)",
    )


def world_options(args: argparse.Namespace) -> dict[str, Any]:
    """Return ``plant`` and ``profile`` from :func:`add_world_arguments`'s options."""
    return {
        "plant": getattr(args, "plant", "kinematic"),
        "profile": getattr(args, "profile", "simulation"),
    }


def physics_from_args(args: argparse.Namespace, robot: Robot, world: Any = None) -> Any:
    """Return the simulated drives' physics: the world's plant, else one at the origin.

    None when the options ask for the default (the kinematic plant of the ``simulation``
    profile), which the simulated drives build themselves.
    """
    if world is not None:
        return world.physics
    options = world_options(args)
    if options == {"plant": "kinematic", "profile": "simulation"}:
        return None
    from mpc4wis.sim.plants import make_plant

    return make_plant(
        options["plant"],
        robot,
        seed=int(getattr(args, "seed", 0)),
        initial_pose=(0.0, 0.0, 0.0),
        profile=options["profile"],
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
    """Return the planner parameters that ``--planner`` and ``--config`` select.

    With ``--config`` the file's parameters (of the planner ``--planner`` names, when
    given); without it the registry's parameters of ``--planner``, else of the parser's
    ``default_planner`` (set by :func:`add_planner_arguments`; a command whose
    ``--planner`` always has a value needs none).
    """
    from mpc4wis.planning.params import load_params
    from mpc4wis.planning.registry import planner_params

    if args.config is not None:
        return load_params(args.config, args.planner)
    return planner_params(args.planner or args.default_planner)


def add_loop_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the CAN loop's options: ``--rt-priority``, ``--clear-errors``, ``--allow-no-watchdog``.

    :func:`loop_settings_from_args` makes the loop's settings of them.
    """
    parser.add_argument(
        "--rt-priority",
        type=int,
        default=None,
        metavar="PRIO",
        help="request SCHED_FIFO at this priority (1..99)",
    )
    parser.add_argument(
        "--clear-errors", action="store_true", help="send Clear_Errors before arming"
    )
    parser.add_argument(
        "--allow-no-watchdog",
        action="store_true",
        help="arm even when the drives' watchdogs cannot be verified (off, longer than "
        "[can].drive_watchdog_s, silent, or no [can].endpoints_file): a hung host then lets "
        "the robot drive on; the report says so",
    )


def loop_settings_from_args(args: argparse.Namespace, command: str) -> LoopSettings:
    """Return the CAN loop's settings of :func:`add_loop_arguments`' options.

    With ``--allow-no-watchdog`` a warning goes to stderr, headed by ``command`` (the
    subcommand's name, e.g. ``"robot"``).
    """
    from mpc4wis.can.loop import LoopSettings

    if args.allow_no_watchdog:
        print(
            f"{command}: WARNING --allow-no-watchdog: the drives' watchdogs may be off; if "
            "this process hangs, the robot drives on",
            file=sys.stderr,
        )
    return LoopSettings(
        realtime_priority=args.rt_priority,
        clear_errors_on_arm=args.clear_errors,
        allow_no_watchdog=args.allow_no_watchdog,
    )


def _one_of(words: tuple[str, ...]) -> str:
    """Return ``".a"`` or ``"one of .a, .b"``."""
    return words[0] if len(words) == 1 else f"one of {', '.join(words)}"


def check_output(
    path: Path | None, suffixes: tuple[str, ...], option: str, *, creates_folder: bool = False
) -> None:
    """Refuse an output file before a run: an unknown suffix, a missing folder, a directory.

    A command creates no folder for a file unless it says so (``creates_folder``; then the
    folder must be one it can create): a mistyped folder is an error here, not a surprise
    directory (nor a traceback after a long run).
    """
    if path is None:
        return
    if path.suffix.lower() not in suffixes:
        raise ConfigurationError(
            f"{option} {path}: cannot write {path.suffix or 'a file without a suffix'}; "
            f"give a file ending in {_one_of(suffixes)}"
        )
    if path.is_dir():
        raise ConfigurationError(f"{option} {path}: is a directory; give a file name")
    folder = path.parent
    if creates_folder:
        check_output_dir(folder, option, path)
    elif not folder.is_dir():
        raise ConfigurationError(
            f"{option} {path}: the folder {folder} does not exist; create it or write elsewhere"
        )


def check_recording(path: Path | None, option: str) -> None:
    """Refuse a recording path before a run (see :mod:`mpc4wis.io.recording`).

    A ``.mcap`` file is checked as :func:`check_output`; a path without a suffix is a bag
    directory to create: it must not exist, its folder must.
    """
    if path is None or path.suffix:
        check_output(path, (".mcap",), option)
        return
    if path.exists():
        raise ConfigurationError(
            f"{option} {path}: the bag directory exists already; give a new name or remove it"
        )
    if not path.parent.is_dir():
        raise ConfigurationError(
            f"{option} {path}: the folder {path.parent} does not exist; create it or write "
            "elsewhere"
        )


def check_output_dir(path: Path, option: str, file: Path | None = None) -> None:
    """Refuse an output directory before a run: a file, or a place nothing can be created.

    The directory and its parents need not exist (the command creates them when it
    writes); the nearest existing one must be a directory this process may write in.
    ``file``, when given, is the output file that ``path`` is the folder of.
    """
    existing = path if path.exists() else next(p for p in path.parents if p.exists())
    head = f"{option} {path}: " if file is None else f"{option} {file}: the folder {path} "
    if not existing.is_dir():
        what = "is a file" if existing == path else f"lies under the file {existing}"
        raise ConfigurationError(f"{head}{what}, not a directory; give a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ConfigurationError(
            f"{head}cannot be created in {existing} (permission denied); write elsewhere"
        )


def check_port(port: int, option: str, minimum: int = 1) -> int:
    """Return a UDP port number, or raise naming ``option`` (ports are 16-bit)."""
    if not minimum <= port <= 65535:
        free = " (0 picks a free one)" if minimum == 0 else ""
        raise ConfigurationError(
            f"{option} {port}: a port is between {minimum} and 65535{free}; pick one there"
        )
    return port
