"""Benchmarks of the simulator's building blocks: plant step, costmap look-ups, global plans.

Run with ``make bench`` (pytest-benchmark) or directly for median / p99::

    .venv/bin/python benchmarks/bench_plant.py

Targets: a closed loop at 100 Hz control with 2 ms physics must run >= 50x real time, so
``Plant.step(command, 0.01)`` (five physics steps) should cost well under 0.2 ms; the DWA
evaluates ~35,000 points per cycle, so ``Costmap.clearance_at`` on them should take ~1 ms;
a 1 Hz global replan should take a few ms.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

import numpy as np
import pytest

from mpc4wis.model import Robot, WheelCommand, inverse_kinematics
from mpc4wis.planning.costmap import Costmap, OccupancyGrid
from mpc4wis.planning.global_planner import GlobalPlanner
from mpc4wis.sim.plant import Plant, PlantSettings
from mpc4wis.sim.scenarios import load_scenario

ROBOT = Robot.paper()
CONTROL_DT_S = 0.01


def _tracking_commands(n: int = 400) -> list[WheelCommand]:
    """Smoothly varying consistent commands, as the motion controller sends while tracking."""
    t = np.arange(n) * CONTROL_DT_S
    v = np.stack([0.4 * np.cos(0.5 * t), 0.2 * np.sin(0.3 * t), 0.3 * np.cos(0.2 * t)], -1)
    steer = None
    out = []
    for row in v:
        command = inverse_kinematics(ROBOT, row, "shortest", steer)
        steer = command.steer_rad
        out.append(command)
    return out


def _saturating_commands(n: int = 400) -> list[WheelCommand]:
    """Steering jumps of 2 rad every 0.3 s: rate limit and anti-windup act all the time."""
    return [
        WheelCommand(np.full(4, 1.0 if (k // 30) % 2 else -1.0), np.full(4, 4.0)) for k in range(n)
    ]


def _stepper(settings: PlantSettings, commands: list[WheelCommand]) -> Callable[[], None]:
    plant = Plant(ROBOT, settings, seed=0)
    state = {"k": 0}

    def step() -> None:
        k = state["k"]
        plant.step(commands[k % len(commands)], CONTROL_DT_S)
        state["k"] = k + 1

    for _ in range(50):
        step()
    return step


def _dwa_points() -> tuple[Costmap, np.ndarray]:
    costmap = load_scenario("maze").costmap
    rng = np.random.default_rng(0)
    centre = np.array([6.0, 3.75])
    return costmap, centre + rng.uniform(-2.0, 2.0, size=(2059, 17, 2))


def _big_map() -> Costmap:
    grid = OccupancyGrid.empty((0.0, 0.0, 20.0, 20.0), 0.05, border_m=0.1)
    walls = [(5.0, 0.0, 5.2, 15.0), (10.0, 5.0, 10.2, 20.0), (15.0, 0.0, 15.2, 15.0)]
    return Costmap(grid.with_rectangles(walls))


@pytest.mark.parametrize("noisy", [False, True], ids=["noiseless", "noisy"])
def test_plant_step_tracking(benchmark: pytest.FixtureRequest, noisy: bool) -> None:
    settings = PlantSettings() if noisy else PlantSettings.noiseless()
    benchmark(_stepper(settings, _tracking_commands()))  # type: ignore[operator]


def test_plant_step_saturating(benchmark: pytest.FixtureRequest) -> None:
    benchmark(_stepper(PlantSettings(), _saturating_commands()))  # type: ignore[operator]


@pytest.mark.parametrize("interpolation", ["nearest", "bilinear"])
def test_clearance_at_35k_points(benchmark: pytest.FixtureRequest, interpolation: str) -> None:
    costmap, points = _dwa_points()
    benchmark(costmap.clearance_at, points, interpolation)  # type: ignore[operator]


def test_global_replan_20m_map(benchmark: pytest.FixtureRequest) -> None:
    planner = GlobalPlanner(_big_map())
    planner.plan((1.0, 1.0), (19.0, 1.0))
    starts = [(1.0 + 0.05 * k, 1.0) for k in range(40)]
    state = {"k": 0}

    def replan() -> None:
        planner.plan(starts[state["k"] % len(starts)], (19.0, 1.0))
        state["k"] += 1

    benchmark(replan)  # type: ignore[operator]


def test_global_first_plan_20m_map(benchmark: pytest.FixtureRequest) -> None:
    costmap = _big_map()

    def first_plan() -> None:
        GlobalPlanner(costmap).plan((1.0, 1.0), (19.0, 1.0))

    benchmark(first_plan)  # type: ignore[operator]


def _timings_ms(fn: Callable[[], object], repeats: int) -> np.ndarray:
    out = np.empty(repeats)
    for k in range(repeats):
        t0 = time.perf_counter()
        fn()
        out[k] = (time.perf_counter() - t0) * 1e3
    return out


def main() -> int:
    """Print median and p99 of every benchmark; exit 1 when a target is missed."""
    costmap, points = _dwa_points()
    planner = GlobalPlanner(_big_map())
    planner.plan((1.0, 1.0), (19.0, 1.0))
    rng = np.random.default_rng(0)
    cases: list[tuple[str, Callable[[], object], int, float]] = [
        (
            "plant step 10 ms, tracking, noiseless",
            _stepper(PlantSettings.noiseless(), _tracking_commands()),
            4000,
            0.2,
        ),
        (
            "plant step 10 ms, tracking, noisy",
            _stepper(PlantSettings(), _tracking_commands()),
            4000,
            0.2,
        ),
        (
            "plant step 10 ms, saturating, noisy",
            _stepper(PlantSettings(), _saturating_commands()),
            2000,
            0.4,
        ),
        ("clearance_at 35k points, nearest", lambda: costmap.clearance_at(points), 200, 1.5),
        (
            "clearance_at 35k points, bilinear",
            lambda: costmap.clearance_at(points, "bilinear"),
            100,
            5.0,
        ),
        (
            "global replan, 20 m x 20 m map",
            lambda: planner.plan((1.0 + 0.01 * rng.random(), 1.0), (19.0, 1.0)),
            100,
            10.0,
        ),
    ]
    failed = False
    for name, fn, repeats, target_ms in cases:
        ms = _timings_ms(fn, repeats)
        median, p99 = float(np.median(ms)), float(np.percentile(ms, 99))
        ok = median <= target_ms
        failed |= not ok
        print(
            f"{name:42s} median {median:7.3f} ms  p99 {p99:7.3f} ms  "
            f"(target median <= {target_ms} ms) {'ok' if ok else 'MISSED'}"
        )
    step_ms = float(np.median(_timings_ms(_stepper(PlantSettings(), _tracking_commands()), 2000)))
    print(f"plant alone: {CONTROL_DT_S * 1e3 / step_ms:.0f}x real time at 100 Hz control")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
