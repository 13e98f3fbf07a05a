"""Benchmark of one DWA cycle at the default sampling (13³ + 2 = 2199 samples).

Run with ``make bench`` (pytest-benchmark) or directly for median / p99::

    .venv/bin/python benchmarks/bench_dwa.py

Target: at most 10 ms median on the 2-core development machine.
"""

from __future__ import annotations

import sys
import time

import numpy as np
import pytest

from mpc4wis.dwa_reference import PAPER_CONFIGS, DwaSettings, make_planner
from mpc4wis.model import Robot
from mpc4wis.planning.costmap import Costmap, OccupancyGrid
from mpc4wis.planning.interfaces import Goal, PlannerContext

ROBOT = Robot.paper()


def _costmap() -> Costmap:
    """A 10 m x 6 m room at 0.05 m with a corridor wall and a pillar near the robot."""
    grid = OccupancyGrid.empty((-2.0, -3.0, 8.0, 3.0), 0.05, border_m=0.1)
    grid = grid.with_walls([(1.0, 1.0, 6.0, 1.0)], thickness_m=0.2)
    grid = grid.with_circles([(2.0, -0.9, 0.3)])
    return Costmap(grid)


def _context(costmap: Costmap, velocity: tuple[float, float, float]) -> PlannerContext:
    x = np.arange(0.0, 6.0, 0.05)
    path = np.stack([x, 0.2 * np.sin(x)], axis=-1)  # grid-resolution path, gently curved
    return PlannerContext(
        t_s=0.0,
        pose=np.array([0.0, 0.0, 0.1]),
        velocity=np.array(velocity),
        last_command=np.array(velocity),
        path=path,
        goal=Goal(6.0, 0.0, yaw_rad=0.0),
        costmap=costmap,
        robot=ROBOT,
        branches=np.ones(4, dtype=np.int8),
    )


COSTMAP = _costmap()
CONTEXT = _context(COSTMAP, (0.3, 0.05, 0.2))


@pytest.mark.parametrize("name", ["baseline-1", "aug-DWA-2", "aug-DWA-4"])
def test_dwa_cycle(benchmark, name):  # type: ignore[no-untyped-def]
    planner = make_planner(name, ROBOT)
    out = planner.plan(CONTEXT)
    assert out.info["n_samples"] >= 2000 and out.info["status"] == "ok"
    benchmark(planner.plan, CONTEXT)


def main() -> int:
    """Print median and p99 of the cycle time for every configuration."""
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 300
    print(f"DWA cycle, {DwaSettings().n_grid_samples} grid samples, {n} cycles each")
    for name in PAPER_CONFIGS:
        planner = make_planner(name, ROBOT)
        for _ in range(10):
            planner.plan(CONTEXT)
        times = np.empty(n)
        for k in range(n):
            t0 = time.perf_counter()
            planner.plan(CONTEXT)
            times[k] = time.perf_counter() - t0
        med, p99 = np.median(times) * 1e3, np.percentile(times, 99) * 1e3
        print(f"  {name:<11} median {med:6.2f} ms   p99 {p99:6.2f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
