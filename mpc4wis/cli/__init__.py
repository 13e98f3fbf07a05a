"""The ``mpc4wis`` command.

Each subcommand lives in its own module of this package with a ``register(subparsers)``
function; solvers, plotting and hardware load only when a subcommand runs, so building
the parser stays cheap. ``python -m mpc4wis.cli`` runs the same command.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from mpc4wis.cli import analysis, bench, config, experiment, robot, ros2, simulate
from mpc4wis.errors import Mpc4wisError

__all__ = ["build_parser", "main"]

#: The subcommand modules, in the order of ``mpc4wis --help``.
_COMMANDS = (analysis, simulate, experiment, config, robot, ros2, bench)


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="mpc4wis",
        description="Planning and control for 4WIS drives with limited steering range.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in _COMMANDS:
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code = int(args.func(args))
        sys.stdout.flush()  # here, so that a reader gone early is handled below
        return code
    except Mpc4wisError as exc:
        print(f"mpc4wis {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"mpc4wis {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader left (`mpc4wis regions | head`): say nothing more, as cat does; point
        # stdout at /dev/null so that the interpreter's final flush does not fail again.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
