"""How often the tracker's first step turns a wheel faster than ``max_steer_rate``.

The tracker limits the steering change per step by rows linearised about a previous
horizon; at slow wheels the linearisation breaks down. ``steer_rate_check`` (on by
default) checks the first step exactly and shortens it where it fails. This script
measures the first step's largest steering change over ``max_steer_rate·dt`` (the
*ratio*) with the check off (the tracker as it was) and on:

``fuzz``
    random reachable states: a previous command inside the smooth set of a random branch
    vector (a third of them with one wheel at 0.05-0.13 m/s, a third with every wheel that
    slow), a random reference (held or a ramp), then a chain of ticks as the 5 Hz planner
    makes them (each from the velocity the last one planned four steps on);
``closed-loop``
    the tracking calls of closed-loop runs of ``mpc-<backend>`` (figure-8, rectangle,
    figure-x, maze; seed 0 unless ``--seeds``), with the run's metrics;
``timing``
    the tick time with the check off and on: the tracker calls of one figure-8 run
    replayed through both trackers, the two taking turns over five rounds (a shared
    machine is noisy: the medians over the rounds of each round's median and p99), and
    the cost of the check itself (:meth:`~mpc4wis.tracker.steering.SteerStep.within`)
    on a passing step.

The ratio is computed independently of the tracker, from the steering angles the model
commands on the branch vector (:func:`mpc4wis.model.steer_for_branches`); wheels slower
than ``steer_singular_speed_m_s`` at the start are not counted (their direction is
undefined there, module notes of :mod:`mpc4wis.tracker.steering`). Run::

    PYTHONPATH=. .venv/bin/python benchmarks/bench_steer_rate.py [--states 400]
        [--backends osqp daqp] [--closed-loop] [--timing] [--json results/steer_rate.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import time
import timeit
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mpc4wis.bench import machine_info, record_tracker_calls, watched_mpc_planner
from mpc4wis.constraints import in_smooth_set
from mpc4wis.model import Robot, contact_velocities, steer_for_branches
from mpc4wis.mpc import TrackerSettings, make_tracker
from mpc4wis.planning.registry import planner_params
from mpc4wis.sim.runner import run_closed_loop

SLOW_M_S = (0.05, 0.13)
CHAIN = 4  # ticks per state: a cold one, then three on the plan
SHIFT = 4  # horizon steps between the planner's ticks (5 Hz, dt 0.05 s)
SCENARIOS = ("figure-8", "rectangle", "figure-x", "maze")


def step_ratio(
    robot: Robot, v0: np.ndarray, v1: np.ndarray, branches: tuple[int, ...], dt_s: float
) -> float:
    """Return the largest steering change from ``v0`` to ``v1`` over ``max_steer_rate·dt``."""
    start, _ = steer_for_branches(robot, v0, branches)
    end, _ = steer_for_branches(robot, v1, branches, start.steer_rad)
    moving = np.linalg.norm(contact_velocities(robot, v0), axis=-1) >= 0.02
    change = np.abs(end.steer_rad - start.steer_rad)[moving]
    return float(np.max(change, initial=0.0)) / (robot.max_steer_rate_rad_s * dt_s)


def random_state(
    robot: Robot, rng: np.random.Generator
) -> tuple[np.ndarray, tuple[int, ...], np.ndarray]:
    """Return a start velocity inside the smooth set, its branch vector and a reference."""
    n_h = 10
    vmax = robot.max_body_velocity
    while True:
        branches = (
            (1,) * robot.n_wheels
            if rng.random() < 0.5
            else tuple(int(b) for b in rng.choice((1, -1), robot.n_wheels))
        )
        v0 = rng.uniform(-1.0, 1.0, 3) * vmax
        speeds = np.linalg.norm(contact_velocities(robot, v0), axis=-1)
        kind = rng.integers(3)
        if kind == 1:  # one wheel slow
            v0 *= rng.uniform(*SLOW_M_S) / speeds[rng.integers(robot.n_wheels)]
        elif kind == 2:  # every wheel slow
            v0 *= rng.uniform(*SLOW_M_S) / np.max(speeds)
        if np.all(np.abs(v0) <= vmax) and in_smooth_set(robot, v0, branches, margin=1e-4):
            break
    a, b = rng.uniform(-1.0, 1.0, (2, 3)) * vmax
    ramp = rng.random() < 0.5
    ref = a + np.linspace(0.0, 1.0, n_h)[:, None] * (b - a) if ramp else np.tile(a, (n_h, 1))
    return v0, branches, ref


def fuzz(backend: str, states: int, check: bool, seed: int = 0) -> dict[str, Any]:
    """Return the ratios and tick times of chains of ticks from random states."""
    robot = Robot.paper()
    settings = TrackerSettings.of(steer_rate_check=check)
    tracker = make_tracker(backend, robot, settings)
    tracker.prepare()
    dt = settings.problem.dt_s
    rng = np.random.default_rng(seed)
    ratios, times, outside, corrections, shortened = [], [], 0, 0, 0
    for _ in range(states):
        v0, branches, ref = random_state(robot, rng)
        corrections += tracker.steer_corrections  # reset() clears the counter
        tracker.reset()
        for j in range(CHAIN):
            sol = tracker.solve(v0, ref, branches, shift_steps=SHIFT if j else 1)
            ratios.append(step_ratio(robot, v0, sol.command, branches, dt))
            times.append(sol.solve_time_s)
            shortened += int(sol.steer_scale < 1.0)
            outside += int(not in_smooth_set(robot, sol.command, branches, margin=-1e-3))
            v0 = sol.horizon[SHIFT - 1]
            ref = ref + rng.normal(0.0, 0.02, 3) * robot.max_body_velocity
    return {
        **summary(ratios, times),
        "corrections": corrections + tracker.steer_corrections,
        "shortened": shortened,
        "outside_smooth_set": outside,
    }


def summary(ratios: list[float], times: list[float]) -> dict[str, Any]:
    """Return the share of ticks over the rate by more than 5 %, ratio and time quantiles."""
    r, t = np.asarray(ratios), np.asarray(times) * 1e3
    return {
        "ticks": int(r.size),
        "over_5pct": int(np.sum(r > 1.05)),
        "share_over_5pct": float(np.mean(r > 1.05)) if r.size else 0.0,
        "ratio_p99": float(np.quantile(r, 0.99)) if r.size else 0.0,
        "ratio_max": float(np.max(r, initial=0.0)),
        "tick_ms_median": float(np.median(t)) if t.size else 0.0,
        "tick_ms_p99": float(np.quantile(t, 0.99)) if t.size else 0.0,
    }


def closed_loop(backend: str, scenario: str, check: bool, seed: int = 0) -> dict[str, Any]:
    """Return the ratios of the tracking calls of one closed-loop run, and its metrics."""
    params = planner_params(f"mpc-{backend}")
    planner_settings = params.planner
    tracker_settings = planner_settings.tracker.replace(steer_rate_check=check)
    settings = dataclasses.replace(planner_settings, tracker=tracker_settings)
    ratios: list[float] = []
    times: list[float] = []
    scales: list[float] = []
    corrected: list[bool] = []

    dt = settings.tracker.problem.dt_s

    def watched(call: Mapping[str, Any], sol: Any) -> None:
        if call["update_state"] and not sol.fallback:
            v0, robot = np.asarray(call["v0"]), planner.tracker.robot
            ratios.append(step_ratio(robot, v0, sol.command, call["branches"], dt))
            times.append(sol.solve_time_s)
            scales.append(sol.steer_scale)
            corrected.append(sol.steer_corrected)

    planner = watched_mpc_planner(watched, None, None, backend, settings, params.run_label)
    result = run_closed_loop(scenario, planner, seed=seed)
    return {
        **summary(ratios, times),
        # counted per call: the planner resets the tracker (and its counters) after a flip
        "corrections": int(np.sum(corrected)),
        "shortened": int(np.sum(np.asarray(scales) < 1.0)),
        "reached": bool(result.reached),
        "travel_time_s": float(result.travel_time_s),
        "discontinuities": int(result.discontinuities),
        "wheel_flips": int(result.wheel_flips),
        "collisions": int(result.collisions),
        "scrub_m": float(result.scrub_m),
    }


def timing(backend: str, rounds: int = 5) -> dict[str, Any]:
    """Return the tick times in [ms] of a replayed figure-8 run with the check off and on."""
    robot = Robot.paper()
    calls = record_tracker_calls(backend, 10).calls
    trackers = {
        check: make_tracker(backend, robot, TrackerSettings.of(steer_rate_check=check))
        for check in (False, True)
    }
    for tracker in trackers.values():
        tracker.prepare()
    per_round: dict[bool, list[tuple[float, float]]] = {False: [], True: []}
    for _ in range(rounds):
        for check, tracker in trackers.items():
            tracker.reset()
            times = []
            for call in calls:
                if call is None:
                    tracker.reset()
                    continue
                start = time.perf_counter()
                tracker.solve(**call)
                times.append(time.perf_counter() - start)
            t = np.asarray(times) * 1e3
            per_round[check].append((float(np.median(t)), float(np.quantile(t, 0.99))))
    out: dict[str, Any] = {"ticks": sum(c is not None for c in calls), "rounds": rounds}
    for check, values in per_round.items():
        arr = np.asarray(values)
        name = "on" if check else "off"
        out[f"median_ms_{name}"] = float(np.median(arr[:, 0]))
        out[f"p99_ms_{name}"] = float(np.median(arr[:, 1]))
    check_step = trackers[True]._steer
    v0, v1 = np.array([0.3, 0.05, 0.2]), np.array([0.31, 0.05, 0.21])
    tiny = np.ones(4)

    def per_call_us(call: Any) -> float:
        return min(timeit.repeat(call, number=2000, repeat=20)) / 2000 * 1e6

    out["check_us"] = per_call_us(lambda: check_step.within(v0, v1, (1, 1, 1, 1)))
    # the machine's speed at the time: one numpy call on four numbers
    out["tiny_numpy_call_us"] = per_call_us(lambda: tiny + tiny)
    return out


def _row(name: str, rec: dict[str, Any]) -> str:
    return (
        f"{name:34s} {rec['ticks']:6d} {100 * rec['share_over_5pct']:7.2f} "
        f"{rec['ratio_p99']:7.2f} {rec['ratio_max']:7.2f} {rec['corrections']:6d} "
        f"{rec['shortened']:6d} "
        f"{rec['tick_ms_median']:7.3f} {rec['tick_ms_p99']:7.3f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=400)
    parser.add_argument("--backends", nargs="+", default=["osqp", "daqp"])
    parser.add_argument("--closed-loop", action="store_true")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    parser.add_argument("--timing", action="store_true")
    parser.add_argument(
        "--checked-only",
        action="store_true",
        help="closed-loop runs with the check on only (the shipped tracker)",
    )
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    header = f"{'case':34s} {'ticks':>6s} {'>5% %':>7s} {'p99':>7s} {'max':>7s}"
    print(header + f" {'corr':>6s} {'short':>6s} {'med ms':>7s} {'p99 ms':>7s}")
    records: list[dict[str, Any]] = []
    for backend in args.backends:
        for check in (False, True):
            start = time.perf_counter()
            rec = fuzz(backend, args.states, check)
            name = f"fuzz {backend} check={'on' if check else 'off'}"
            rec |= {"case": name, "wall_s": time.perf_counter() - start}
            records.append(rec)
            print(_row(name, rec), flush=True)
    if args.closed_loop:
        for backend in args.backends:
            for scenario, seed in itertools.product(args.scenarios, args.seeds):
                for check in (True,) if args.checked_only else (False, True):
                    rec = closed_loop(backend, scenario, check, seed)
                    name = f"{scenario}/{seed} mpc-{backend} check={'on' if check else 'off'}"
                    rec |= {"case": name}
                    records.append(rec)
                    print(
                        _row(name, rec) + f"  travel {rec['travel_time_s']:.1f} s, disc "
                        f"{rec['discontinuities']}, flips {rec['wheel_flips']}",
                        flush=True,
                    )
    if args.timing:
        for backend in args.backends:
            rec = timing(backend)
            records.append({"case": f"timing figure-8 replay {backend}", **rec})
            print(
                f"timing {backend} figure-8 replay ({rec['ticks']} ticks, {rec['rounds']} "
                f"rounds): median {rec['median_ms_off']:.3f} -> {rec['median_ms_on']:.3f} ms, "
                f"p99 {rec['p99_ms_off']:.3f} -> {rec['p99_ms_on']:.3f} ms, check "
                f"{rec['check_us']:.1f} us (a numpy add of 4 numbers "
                f"{rec['tiny_numpy_call_us']:.2f} us)",
                flush=True,
            )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        out = {"machine": machine_info(), "states": args.states, "records": records}
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
