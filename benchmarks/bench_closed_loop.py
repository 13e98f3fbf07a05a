"""Closed-loop simulation speed: simulated seconds per wall-clock second with the follower.

Run with ``pytest benchmarks/bench_closed_loop.py`` (pytest-benchmark) or stand-alone with
``python benchmarks/bench_closed_loop.py`` for a table of real-time factors per scenario.
The target is at least 50x real time (the floor is 20x).
"""

from __future__ import annotations

import statistics
import sys
import time

import pytest

from mpc4wis.sim.runner import RunSettings, run_closed_loop
from mpc4wis.sim.scenarios import SCENARIO_NAMES

TARGET_FACTOR = 50.0


def _run(scenario: str, seed: int = 0, log: bool = True):
    return run_closed_loop(scenario, "follow", "sticky", seed, settings=RunSettings(log=log))


@pytest.mark.parametrize("scenario", ["rectangle", "maze"])
def test_closed_loop_real_time_factor(benchmark, scenario: str) -> None:
    result = benchmark.pedantic(_run, args=(scenario,), rounds=3, iterations=1, warmup_rounds=1)
    assert result.reached
    factor = result.sim_time_s / benchmark.stats.stats.median
    benchmark.extra_info["sim_time_s"] = result.sim_time_s
    benchmark.extra_info["real_time_factor"] = factor
    print(
        f"\n{scenario}: {result.sim_time_s:.1f} s simulated, {factor:.1f}x real time "
        f"(target {TARGET_FACTOR:.0f}x)"
    )


def main(repeats: int = 5) -> int:
    """Print the real-time factor per scenario: median and best of ``repeats`` runs.

    The machines here are shared: one run can be slowed by a neighbour by 2x, so the table
    reports the median (typical) and the best (least disturbed) of several seeded runs.
    """
    _run("rectangle")  # warm caches (imports, c2d, region maps)
    worst_median = float("inf")
    for name in SCENARIO_NAMES:
        factors = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            result = _run(name)
            factors.append(result.sim_time_s / (time.perf_counter() - t0))
        median = statistics.median(factors)
        worst_median = min(worst_median, median)
        print(
            f"{name:>10}: {result.sim_time_s:6.1f} s simulated; real-time factor median "
            f"{median:5.1f}x, best {max(factors):5.1f}x, worst {min(factors):5.1f}x over "
            f"{repeats} runs (reached={result.reached})"
        )
    print(f"lowest median: {worst_median:.1f}x (target {TARGET_FACTOR:.0f}x)")
    return 0 if worst_median >= TARGET_FACTOR else 1


if __name__ == "__main__":
    sys.exit(main())
