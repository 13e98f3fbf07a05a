"""Closed-loop simulation speed: simulated seconds per wall-clock second with the follower.

Run with ``pytest benchmarks/bench_closed_loop.py`` (pytest-benchmark) or stand-alone with
``python benchmarks/bench_closed_loop.py`` for a table of real-time factors per scenario.
The target of issue 3 is at least 50x real time (DESIGN.md asks >= 20x).
"""

from __future__ import annotations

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


def main() -> int:
    """Print the real-time factor of one follower run per scenario."""
    _run("rectangle")  # warm caches (imports, c2d, region maps)
    worst = float("inf")
    for name in SCENARIO_NAMES:
        t0, c0 = time.perf_counter(), time.process_time()
        result = _run(name)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        factor = result.sim_time_s / wall
        worst = min(worst, factor)
        print(
            f"{name:>10}: {result.sim_time_s:6.1f} s simulated in {wall:5.2f} s wall = "
            f"{factor:5.1f}x real time ({result.sim_time_s / cpu:5.1f}x per CPU second, "
            f"reached={result.reached})"
        )
    print(f"worst: {worst:.1f}x (target {TARGET_FACTOR:.0f}x)")
    return 0 if worst >= TARGET_FACTOR else 1


if __name__ == "__main__":
    sys.exit(main())
