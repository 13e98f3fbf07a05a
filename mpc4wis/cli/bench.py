"""The ``bench`` subcommand: time the tracker (and the DWA cycle) against the control period."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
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
        missed_targets,
        run_cases,
    )

    if args.list:
        for name, case in BENCH_CASES.items():
            targets = ", ".join(t.describe() for t in case.targets) or "none (informational)"
            print(f"{name:<22} targets: {targets}")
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
    missed = missed_targets(results)
    if args.json:
        print(
            json.dumps(
                {
                    "machine": machine_info(),
                    "control_period_ms": CONTROL_PERIOD_MS,
                    "rounds": args.rounds,
                    "budget_ms": args.budget_ms,
                    "cases": results,
                    "missed": missed,
                }
            )
        )
        return _verdict(args.check, missed)
    budget = "none" if args.budget_ms is None else f"{args.budget_ms:g} ms"
    print(
        f"one tick per case: {args.rounds} rounds of {args.ticks} ticks (medians over the "
        f"rounds), control period {CONTROL_PERIOD_MS:g} ms, time budget {budget}"
    )
    print(f"machine: {cpu_name()}, {os.cpu_count()} cpus")
    print(
        "wall: the tick's wall time; solver: the solver's own time in the tick; cpu: the "
        "thread's CPU time (wall above cpu: the thread was preempted)"
    )
    print(
        f"{'case':<22} {'p50 ms':>8} {'p99 ms':>8} {'p99 range':>15} {'max ms':>8} "
        f"{'solver p50':>10} {'p99':>7} {'ratio':>6} {'cpu p50':>8} {'p99':>7} "
        f"{'pieces':>6} {'fallb':>5} {'trunc':>5}  targets"
    )
    for r in results:
        lo, hi = r["p99_range_ms"]
        ratio = "-" if r["solver_ratio_p50"] is None else f"{r['solver_ratio_p50']:.1f}"
        targets = ", ".join(
            f"{c['target']} {'ok' if c['met'] else 'MISSED'}" for c in r["targets"]
        )
        print(
            f"{r['case']:<22} {r['p50_ms']:>8.3f} {r['p99_ms']:>8.3f} {lo:>7.3f}-{hi:<7.3f} "
            f"{r['max_ms']:>8.3f} {r['solver_p50_ms']:>10.3f} {r['solver_p99_ms']:>7.3f} "
            f"{ratio:>6} {r['cpu_p50_ms']:>8.3f} {r['cpu_p99_ms']:>7.3f} "
            f"{r['pieces_mean']:>6.2f} {r['fallbacks']:>5} {r['truncated']:>5}  "
            f"{targets or 'none'}"
        )
    return _verdict(args.check, missed)


def _verdict(check: bool, missed: list[str]) -> int:
    """Return the exit status: 1 when ``check`` and a target was missed (named on stderr)."""
    if not check or not missed:
        return 0
    print(f"mpc4wis bench --check: {len(missed)} target(s) missed:", file=sys.stderr)
    for line in missed:
        print(f"  {line}", file=sys.stderr)
    return 1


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
        "--check",
        action="store_true",
        help="exit with status 1 when a case misses a target (each named on stderr)",
    )
    parser.add_argument(
        "--plot",
        type=Path,
        default=None,
        metavar="PNG",
        help="also draw p50/p99 per case (.png, .svg or .pdf; its folder is created)",
    )
    parser.set_defaults(func=_cmd_bench)
