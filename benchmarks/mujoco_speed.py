"""How fast the closed loop runs on each plant: simulated time per wall-clock time.

The follower (``follow``: the global path followed by a pure-pursuit-like local planner,
the cheapest planner) on the four paper scenarios, once per plant, the plants taking turns
over ``--rounds`` rounds (a shared machine is noisy: the median of each scenario's
real-time factors over the rounds). The plant's own share is timed as well: the wall time
of ``plant.step`` per 10 ms control period over a run's recorded commands. Run::

    PYTHONPATH=. .venv/bin/python benchmarks/mujoco_speed.py [--rounds 3]
        [--scenarios rectangle,figure-8] [--json out/mujoco_speed.json] [--check]

``--check`` exits 1 when the MuJoCo loop runs slower than 20× real time (the median over
scenarios and rounds), naming the figure on stderr.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from mpc4wis.bench import machine_info
from mpc4wis.model import Robot, WheelCommand
from mpc4wis.sim.plants import PLANT_NAMES, make_plant
from mpc4wis.sim.runner import run_closed_loop
from mpc4wis.sim.scenarios import load_scenario

SCENARIOS = ("rectangle", "figure-x", "figure-8", "maze")
TARGET_RTF = 20.0


def loop_speed(scenario: str, plant: str, seed: int = 0) -> dict[str, Any]:
    """Return one follower run's simulated and wall time and its real-time factor."""
    result = run_closed_loop(scenario, "follow", seed=seed, plant=plant)
    return {
        "sim_time_s": result.sim_time_s,
        "wall_time_s": result.wall_time_s,
        "real_time_factor": result.real_time_factor,
        "reached": result.reached,
        "commands": None
        if result.log is None
        else (result.log.steer_command_rad, result.log.speed_command_rad_s),
    }


def plant_step_us(plant: str, scenario: str, commands: tuple[np.ndarray, np.ndarray]) -> float:
    """Return the median wall time in [µs] of one 10 ms ``step`` over recorded commands."""
    world = load_scenario(scenario)
    physics = make_plant(
        plant, Robot.paper(), seed=0, initial_pose=world.start_pose, grid=world.costmap.grid
    )
    steer, speed = commands
    times = np.empty(len(steer))
    for k in range(len(steer)):
        t0 = time.perf_counter()
        physics.step(WheelCommand(steer[k], speed[k]), 0.01)
        times[k] = time.perf_counter() - t0
    return float(np.median(times) * 1e6)


def measure(scenarios: tuple[str, ...], rounds: int) -> dict[str, Any]:
    """Run every scenario on every plant, the plants in turns, ``rounds`` times."""
    rtf: dict[str, dict[str, list[float]]] = {p: {s: [] for s in scenarios} for p in PLANT_NAMES}
    step: dict[str, list[float]] = {p: [] for p in PLANT_NAMES}
    reached: dict[str, bool] = {}
    for r in range(rounds):
        for scenario in scenarios:
            for plant in PLANT_NAMES if r % 2 == 0 else PLANT_NAMES[::-1]:
                run = loop_speed(scenario, plant)
                rtf[plant][scenario].append(run["real_time_factor"])
                reached[f"{plant}/{scenario}"] = bool(run["reached"])
                if r == 0 and scenario == scenarios[0] and run["commands"] is not None:
                    for p in PLANT_NAMES:
                        step[p].append(plant_step_us(p, scenario, run["commands"]))
                print(
                    f"round {r + 1}/{rounds} {scenario:>10} {plant:>9}: "
                    f"{run['real_time_factor']:6.1f}x real time",
                    file=sys.stderr,
                )
    table = {plant: {s: statistics.median(v) for s, v in by.items()} for plant, by in rtf.items()}
    overall = {
        plant: statistics.median([x for v in by.values() for x in v]) for plant, by in rtf.items()
    }
    return {
        "scenarios": list(scenarios),
        "rounds": rounds,
        "real_time_factor": table,
        "real_time_factor_median": overall,
        "plant_step_us_median": {p: statistics.median(v) for p, v in step.items() if v},
        "reached": reached,
        "target_real_time_factor": TARGET_RTF,
        "machine": machine_info(),
    }


def print_table(out: dict[str, Any]) -> None:
    """Print the real-time factors per scenario and plant."""
    scenarios = out["scenarios"]
    print("| plant | " + " | ".join(scenarios) + " | median | step per 10 ms [µs] |")
    print("|---|" + "---:|" * (len(scenarios) + 2))
    for plant in PLANT_NAMES:
        cells = " | ".join(f"{out['real_time_factor'][plant][s]:.1f}×" for s in scenarios)
        step = out["plant_step_us_median"].get(plant)
        step_text = "-" if step is None else f"{step:.0f}"
        print(
            f"| {plant} | {cells} | {out['real_time_factor_median'][plant]:.1f}× | {step_text} |"
        )
    print(f"\nmachine: {out['machine']['processor']}, {out['machine']['cpus']} cores")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--scenarios", default=",".join(SCENARIOS))
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--check", action="store_true", help="exit 1 below 20x real time")
    args = parser.parse_args(argv)
    scenarios = tuple(s.strip() for s in args.scenarios.split(",") if s.strip())
    out = measure(scenarios, args.rounds)
    print_table(out)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    rtf = out["real_time_factor_median"]["mujoco"]
    if args.check and rtf < TARGET_RTF:
        print(
            f"mujoco_speed: the MuJoCo loop ran at {rtf:.1f}x real time, below the target "
            f"{TARGET_RTF:.0f}x",
            file=sys.stderr,
        )
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
