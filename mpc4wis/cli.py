"""The ``mpc4wis`` command.

Each area of the package owns its subcommands through a ``register(subparsers)`` function;
this module only gathers them, so importing it stays cheap (solvers and plotting load when
a subcommand runs).
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from mpc4wis.errors import Mpc4wisError

__all__ = ["build_parser", "main", "robot_from_args"]

#: Modules that add subcommands through ``register(subparsers)``.
_COMMAND_MODULES: tuple[str, ...] = (
    "mpc4wis.sim.cli",
    "mpc4wis.experiments_cli",
    "mpc4wis.can.cli",
    "mpc4wis.bench_cli",
)


def add_robot_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--robot FILE`` / ``--steer-limit-deg DEG`` (mutually exclusive) to a parser."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--robot", type=Path, help="robot TOML file (default: the paper robot)")
    group.add_argument(
        "--steer-limit-deg",
        type=float,
        help="the paper robot with symmetric limits ±DEG instead of ±130",
    )


def robot_from_args(args: argparse.Namespace) -> object:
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


def _cmd_planes(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    from mpc4wis.io.plotting import plot_planes_figure

    robot = robot_from_args(args)
    fig = plot_planes_figure(robot)  # type: ignore[arg-type]
    args.output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.output, dpi=args.dpi)
    print(f"wrote {args.output}")
    return 0


def region_table(robot: object) -> list[dict[str, object]]:
    """Return one row per region: id, signature count, preferred, a sample velocity."""
    from mpc4wis.constraints import region_map

    rmap = region_map(robot)  # type: ignore[arg-type]
    rows: list[dict[str, object]] = []
    for r in range(rmap.n_regions):
        sample = rmap.sample_velocity(r)
        rows.append(
            {
                "region": r,
                "signatures": int(rmap.signatures_of_region(r).size),
                "preferred": {0: "forward", 1: "backward"}.get(r, "no")
                if rmap.n_regions > 1
                else "all",
                "solid_angle_fraction": round(rmap.solid_angle_fraction(r), 4),
                "sample_velocity": [round(float(x), 4) for x in sample],
            }
        )
    return rows


def _cmd_regions(args: argparse.Namespace) -> int:
    from mpc4wis.constraints import region_map

    robot = robot_from_args(args)
    rows = region_table(robot)
    rmap = region_map(robot)  # type: ignore[arg-type]
    if args.json:
        print(
            json.dumps(
                {
                    "robot": getattr(robot, "name", "robot"),
                    "n_signatures": rmap.n_signatures,
                    "n_regions": rmap.n_regions,
                    "regions": rows,
                }
            )
        )
        return 0
    print(
        f"robot {getattr(robot, 'name', '')}: {rmap.n_signatures} signatures "
        f"in {rmap.n_regions} regions"
    )
    print(f"{'region':>6} {'sigs':>5} {'preferred':>9} {'share':>6}  sample (vx, vy, wz)")
    for row in rows:
        sample: list[float] = row["sample_velocity"]  # type: ignore[assignment]
        vx, vy, wz = sample
        print(
            f"{row['region']:>6} {row['signatures']:>5} {row['preferred']!s:>9} "
            f"{row['solid_angle_fraction']:>6.3f}  ({vx:+.3f}, {vy:+.3f}, {wz:+.3f})"
        )
    return 0


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser with every available subcommand."""
    parser = argparse.ArgumentParser(
        prog="mpc4wis",
        description="Planning and control for 4WIS drives with limited steering range.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    planes = sub.add_parser("planes", help="draw the discontinuity half-planes and the regions")
    add_robot_arguments(planes)
    planes.add_argument("-o", "--output", type=Path, default=Path("planes.png"))
    planes.add_argument("--dpi", type=int, default=110)
    planes.set_defaults(func=_cmd_planes)
    regions = sub.add_parser("regions", help="print the regions of the velocity space")
    add_robot_arguments(regions)
    regions.add_argument("--json", action="store_true", help="print one JSON object")
    regions.set_defaults(func=_cmd_regions)
    for name in _COMMAND_MODULES:
        module = importlib.import_module(name)
        register: Callable[[argparse._SubParsersAction], None] = module.register  # type: ignore[type-arg]
        register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except Mpc4wisError as exc:
        print(f"mpc4wis {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"mpc4wis {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
