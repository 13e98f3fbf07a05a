"""The ``bench`` subcommand: time the tracker (and the DWA cycle) against the control period."""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path

from mpc4wis.cli.common import FIGURE_SUFFIXES, check_output
from mpc4wis.errors import ConfigurationError

__all__ = ["register"]


def _cmd_bench(args: argparse.Namespace) -> int:
    from mpc4wis.bench import (
        BENCH_CASES,
        CONTROL_PERIOD_MS,
        cpu_name,
        machine_info,
        run_cases,
    )

    if args.list:
        for name, case in BENCH_CASES.items():
            print(f"{name:<22} target {case.target_stat} <= {case.target_ms:g} ms")
        return 0
    if args.ticks < 1:
        raise ConfigurationError(f"--ticks: must be at least 1, got {args.ticks}")
    if args.rounds < 1:
        raise ConfigurationError(f"--rounds: must be at least 1, got {args.rounds}")
    if args.budget_ms is not None and not (math.isfinite(args.budget_ms) and args.budget_ms > 0):
        raise ConfigurationError(f"--budget-ms: must be a positive number, got {args.budget_ms}")
    check_output(args.plot, FIGURE_SUFFIXES, "--plot", creates_folder=True)
    results = run_cases(
        args.cases, args.ticks, args.rounds, args.budget_ms, progress=not args.json
    )
    if args.plot is not None:
        import matplotlib

        matplotlib.use("Agg")
        from mpc4wis.io.plotting import plot_bench

        fig = plot_bench(results, CONTROL_PERIOD_MS)
        args.plot.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.plot, dpi=110)
    if args.json:
        print(
            json.dumps(
                {
                    "machine": machine_info(),
                    "control_period_ms": CONTROL_PERIOD_MS,
                    "rounds": args.rounds,
                    "budget_ms": args.budget_ms,
                    "cases": results,
                }
            )
        )
        return 0
    budget = "none" if args.budget_ms is None else f"{args.budget_ms:g} ms"
    print(
        f"one tick per case: {args.rounds} rounds of {args.ticks} ticks (medians over the "
        f"rounds), control period {CONTROL_PERIOD_MS:g} ms, time budget {budget}"
    )
    print(f"machine: {cpu_name()}, {os.cpu_count()} cpus")
    print(
        f"{'case':<22} {'p50 ms':>8} {'p99 ms':>8} {'p99 range':>15} {'max ms':>8} "
        f"{'pieces':>7} {'fallb':>5} {'trunc':>5}  target"
    )
    for r in results:
        verdict = "ok" if r["meets_target"] else "MISSED"
        lo, hi = r["p99_range_ms"]
        print(
            f"{r['case']:<22} {r['p50_ms']:>8.3f} {r['p99_ms']:>8.3f} {lo:>7.3f}-{hi:<7.3f} "
            f"{r['max_ms']:>8.3f} {r['pieces_mean']:>7.2f} {r['fallbacks']:>5} "
            f"{r['truncated']:>5}  {r['target_stat']} <= {r['target_ms']:g} ms {verdict}"
        )
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``bench`` subcommand to the ``mpc4wis`` command."""
    parser = subparsers.add_parser(
        "bench", help="time the MPC tracker (and the DWA cycle) against the control period"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--cases", nargs="+", metavar="CASE", help="cases to run (default: all; see --list)"
    )
    parser.add_argument("--ticks", type=int, default=300, help="timed ticks per case and round")
    parser.add_argument(
        "--rounds", type=int, default=5, help="rounds, the cases taking turns (medians)"
    )
    parser.add_argument(
        "--budget-ms",
        type=float,
        default=None,
        metavar="MS",
        help="the trackers' time budget per tick (default: none)",
    )
    parser.add_argument("--list", action="store_true", help="list the cases and exit")
    parser.add_argument(
        "--plot",
        type=Path,
        default=None,
        metavar="PNG",
        help="also draw p50/p99 per case (.png, .svg or .pdf; its folder is created)",
    )
    parser.set_defaults(func=_cmd_bench)
