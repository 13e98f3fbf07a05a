"""The ``mpc4wis experiment`` subcommand (registered by :mod:`mpc4wis.cli`).

Example::

    mpc4wis experiment --scenarios all --configs paper --runs 10 --jobs 2 -o results/
    mpc4wis experiment --scenarios maze --configs baseline-2,aug-DWA-2 --runs 1 -o out/
    mpc4wis experiment ... --executor dask --scheduler tcp://10.0.0.5:8786
    mpc4wis experiment --generate 40 --generate-seed 0 --configs aug-DWA-1,mpc-daqp -o rob/
    mpc4wis experiment --merge rob-dwa/ rob-mpc/ -o rob/
    mpc4wis experiment --scenarios all --configs paper,mpc-daqp --plant mujoco \
        --profile physical -o p/
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from mpc4wis.cli.common import (
    add_robot_arguments,
    add_world_arguments,
    check_output_dir,
    robots_from_args,
)
from mpc4wis.errors import check_integer

__all__ = ["register"]


def register(subparsers: Any) -> None:
    """Add the ``experiment`` subcommand to the ``mpc4wis`` parser."""
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "experiment",
        help="run a sweep of scenarios x configurations x seeds (the paper's Table II)",
        description=(
            "Run every scenario with every configuration for --runs seeds in closed loop "
            "and write results.json, table.md and one trajectory figure per scenario."
        ),
    )
    parser.add_argument(
        "--scenarios",
        default="all",
        help="'all' or comma-separated scenario names / .toml files (default: all)",
    )
    parser.add_argument(
        "--configs",
        default="paper",
        help="'paper' (Table I), 'all' (every registry name) or comma-separated names",
    )
    parser.add_argument(
        "--config",
        type=Path,
        action="append",
        default=[],
        metavar="PARAMS.toml",
        help="a parameter file; its configuration (its label, else its name) runs with these "
        "parameters, and is added to --configs when missing (repeatable)",
    )
    parser.add_argument("--runs", type=int, default=10, help="seeds per scenario and config")
    parser.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument(
        "--executor", choices=("process", "dask"), default="process", help="where runs execute"
    )
    parser.add_argument(
        "--scheduler", default=None, help="dask scheduler address (with --executor dask)"
    )
    parser.add_argument(
        "--time-limit-s", type=float, default=None, help="override every scenario's time limit"
    )
    parser.add_argument(
        "--no-figures", action="store_true", help="skip the trajectory figures and traces.npz"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar, no table")
    parser.add_argument(
        "-o",
        "--output",
        type=Path,
        default=Path("results"),
        help="output directory (created with its parents; default results)",
    )
    gen = parser.add_argument_group(
        "generated courses and robots",
        "run a robustness sweep over seeded courses and robots instead of --scenarios: the "
        "files go to OUTPUT/generated/ (replay any run with `mpc4wis simulate`), the "
        "report to OUTPUT/robustness.md",
    )
    gen.add_argument("--generate", type=int, default=None, metavar="N", help="N courses")
    gen.add_argument(
        "--generate-seed", type=int, default=0, metavar="S", help="seed of the courses and robots"
    )
    gen.add_argument(
        "--family",
        action="append",
        default=None,
        help="course families (repeatable or comma-separated: posts, corridor, bays, open; "
        "default all)",
    )
    gen.add_argument(
        "--generate-robots",
        type=int,
        default=4,
        metavar="K",
        help="K generated robots when no --robot is given (default 4)",
    )
    gen.add_argument(
        "--merge",
        nargs="+",
        type=Path,
        default=None,
        metavar="DIR",
        help="merge the OUTPUT directories of parts of one generated sweep (run with "
        "different --configs, or on other machines) into OUTPUT, with the report; a "
        "configuration that a later part ran replaces its runs in the parts before",
    )
    add_robot_arguments(parser, multiple=True)
    add_world_arguments(parser)
    parser.set_defaults(func=_cmd_experiment)


def _cmd_experiment(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    from mpc4wis.experiments import run_sweep
    from mpc4wis.planning.params import load_params

    check_output_dir(args.output, "-o")
    params = [load_params(path) for path in args.config]
    if args.merge is not None:
        from mpc4wis.robustness import merge_sweeps

        records, report = merge_sweeps(
            args.merge, args.output, worst_figures=0 if args.no_figures else 4
        )
        if not args.quiet:
            print(report.to_markdown())
            print(f"{_counts(records)}; wrote {args.output / 'results.json'}")
        return _exit_code(records)
    if args.generate is not None:
        return _generated(args, params)
    sweep = run_sweep(
        args.scenarios,
        args.configs,
        out_dir=args.output,
        seed=args.seed,
        figures=not args.no_figures,
        robot=robots_from_args(args),
        **_sweep_options(args, params),
    )
    if not args.quiet:
        print(sweep.table)
        print(
            f"{_counts(sweep.records)}; wrote "
            f"{args.output / 'results.json'}, {args.output / 'table.md'}"
            + "".join(f", {p}" for p in sweep.figures)
            + (f", {args.output / 'traces.npz'}" if sweep.figures else "")
        )
    return _exit_code(sweep.records)


def _sweep_options(args: argparse.Namespace, params: list[Any]) -> dict[str, Any]:
    """Return the options that both kinds of sweep take from the command line."""
    return {
        "runs": args.runs,
        "jobs": args.jobs,
        "executor": args.executor,
        "scheduler": args.scheduler,
        "time_limit_s": args.time_limit_s,
        "progress": not args.quiet,
        "params": params,
        "plant": args.plant,
        "profile": args.profile,
    }


def _counts(records: list[dict[str, Any]]) -> str:
    statuses = [r["status"] for r in records]
    return (
        f"{len(records)} runs ({statuses.count('failed')} failed, "
        f"{statuses.count('timeout')} timed out, {statuses.count('goal-failed')} gave a goal up)"
    )


def _exit_code(records: list[dict[str, Any]]) -> int:
    """Return 1 when any run failed (raised), else 0; say how many on stderr.

    A timeout or a goal given up is a result that the tables report; a run that raised
    is not, so even one makes the sweep's exit status say so (also with ``--quiet``).
    """
    failed = [r for r in records if r["status"] == "failed"]
    if not failed:
        return 0
    first = failed[0]
    print(
        f"mpc4wis experiment: {len(failed)} of {len(records)} runs failed (the first: "
        f"{first['scenario']} / {first['config']} / seed {first['seed']}: "
        f"{first.get('error') or 'no error recorded'}); results.json has every error",
        file=sys.stderr,
    )
    return 1


def _generated(args: argparse.Namespace, params: list[Any]) -> int:
    from mpc4wis.robustness import run_generated_sweep

    check_integer(args.generate, "--generate")
    check_integer(args.generate_robots, "--generate-robots")
    families = None
    if args.family:
        families = [f.strip() for item in args.family for f in item.split(",") if f.strip()]
    robots = robots_from_args(args) if args.robot or args.steer_limit_deg is not None else []
    sweep, report = run_generated_sweep(
        args.output,
        args.generate,
        args.configs,
        seed=args.generate_seed,
        families=families,
        n_robots=args.generate_robots,
        robots=robots,
        worst_figures=0 if args.no_figures else 4,
        first_seed=args.seed,
        **_sweep_options(args, params),
    )
    if not args.quiet:
        print(report.to_markdown())
        print(
            f"{_counts(sweep.records)}; wrote {args.output / 'results.json'}, "
            f"{args.output / 'robustness.md'}, {args.output / 'generated'}/"
        )
    return _exit_code(sweep.records)
