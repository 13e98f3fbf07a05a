"""The ``mpc4wis experiment`` subcommand (registered by :mod:`mpc4wis.cli`).

Example::

    mpc4wis experiment --scenarios all --configs paper --runs 10 --jobs 2 -o results/
    mpc4wis experiment --scenarios maze --configs baseline-2,aug-DWA-2 --runs 1 -o out/
    mpc4wis experiment ... --executor dask --scheduler tcp://10.0.0.5:8786
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from mpc4wis.cli.common import add_robot_arguments, robot_from_args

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
        "-o", "--output", type=Path, default=Path("results"), help="output directory"
    )
    add_robot_arguments(parser)
    parser.set_defaults(func=_cmd_experiment)


def _cmd_experiment(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    from mpc4wis.experiments import run_sweep
    from mpc4wis.planning.params import load_params

    params = [load_params(path) for path in args.config]
    sweep = run_sweep(
        args.scenarios,
        args.configs,
        runs=args.runs,
        jobs=args.jobs,
        executor=args.executor,
        scheduler=args.scheduler,
        out_dir=args.output,
        seed=args.seed,
        time_limit_s=args.time_limit_s,
        figures=not args.no_figures,
        progress=not args.quiet,
        robot=robot_from_args(args),
        params=params,
    )
    if not args.quiet:
        print(sweep.table)
        failed = sum(r["status"] == "failed" for r in sweep.records)
        timeouts = sum(r["status"] == "timeout" for r in sweep.records)
        print(
            f"{len(sweep.records)} runs ({failed} failed, {timeouts} timed out); wrote "
            f"{args.output / 'results.json'}, {args.output / 'table.md'}"
            + "".join(f", {p}" for p in sweep.figures)
            + (f", {args.output / 'traces.npz'}" if sweep.figures else "")
        )
    return 0
