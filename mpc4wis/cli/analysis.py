"""The ``planes`` and ``regions`` subcommands: the discontinuity half-planes and the regions."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mpc4wis.cli.common import FIGURE_SUFFIXES, add_robot_arguments, check_output, robot_from_args
from mpc4wis.errors import ConfigurationError

if TYPE_CHECKING:
    from mpc4wis.model import Robot

__all__ = ["region_table", "register"]


def _cmd_planes(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    from mpc4wis.io.plotting import plot_planes_figure

    check_output(args.output, FIGURE_SUFFIXES, "-o", creates_folder=True)
    if args.dpi < 1:
        raise ConfigurationError(f"--dpi {args.dpi}: must be at least 1; e.g. --dpi 110")
    robot = robot_from_args(args)
    fig = plot_planes_figure(robot)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.output, dpi=args.dpi)
    print(f"wrote {args.output}")
    return 0


def region_table(robot: Robot) -> list[dict[str, object]]:
    """Return one row per region: id, signature count, preferred, a sample velocity."""
    from mpc4wis.constraints import region_map

    rmap = region_map(robot)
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
    rmap = region_map(robot)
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


def register(subparsers: Any) -> None:
    """Add the ``planes`` and ``regions`` subcommands."""
    planes = subparsers.add_parser(
        "planes", help="draw the discontinuity half-planes and the regions"
    )
    add_robot_arguments(planes)
    planes.add_argument(
        "-o",
        "--output",
        type=Path,
        default=Path("planes.png"),
        help="the figure (.png, .svg or .pdf; its folder is created; default planes.png)",
    )
    planes.add_argument("--dpi", type=int, default=110, help="dots per inch (default 110)")
    planes.set_defaults(func=_cmd_planes)
    regions = subparsers.add_parser("regions", help="print the regions of the velocity space")
    add_robot_arguments(regions)
    regions.add_argument("--json", action="store_true", help="print one JSON object")
    regions.set_defaults(func=_cmd_regions)
