"""Benchmarks of one MPC tracker tick (OSQP, CasADi, DAQP; N = 10 and 20) and the DWA cycle.

Run with ``make bench`` (pytest-benchmark) or, for p50 / p99 per case::

    .venv/bin/mpc4wis bench            # or: .venv/bin/python benchmarks/bench_mpc.py

The cases and their targets are those of :mod:`mpc4wis.bench` (see its docstring and
``mpc4wis bench --list``); ``mpc4wis bench --check`` fails when one is missed.
"""

from __future__ import annotations

import sys

import pytest

from mpc4wis.bench import BENCH_CASES, make_ticker, run_cases

TRACKER_CASES = [name for name, case in BENCH_CASES.items() if case.backend != "dwa"]


@pytest.mark.parametrize("name", TRACKER_CASES)
def test_tracker_tick(benchmark, name):  # type: ignore[no-untyped-def]
    tick = make_ticker(BENCH_CASES[name])
    for _ in range(20):  # warm starts and caches, as in a run
        tick()
    info = benchmark.pedantic(tick, rounds=200, iterations=1, warmup_rounds=5)
    assert not info["fallback"]


def test_dwa_cycle_beside_the_tracker(benchmark):  # type: ignore[no-untyped-def]
    pytest.importorskip("mpc4wis.dwa_reference")
    tick = make_ticker(BENCH_CASES["dwa-cycle"])
    tick()
    benchmark.pedantic(tick, rounds=50, iterations=1, warmup_rounds=2)


def main() -> int:
    """Print p50 / p99 / max per case."""
    ticks = int(sys.argv[1]) if len(sys.argv) > 1 else 300
    for r in run_cases(None, ticks):
        print(
            f"{r['case']:<20} p50 {r['p50_ms']:7.3f} ms  p99 {r['p99_ms']:7.3f} ms  "
            f"max {r['max_ms']:7.3f} ms  pieces {r['pieces_mean']:.2f}  "
            + ", ".join(f"{c['target']} {'ok' if c['met'] else 'MISSED'}" for c in r["targets"])
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
