"""The exact steering-rate tracker (``mpc-casadi``) against the linearised one in closed loop.

``mpc-casadi`` solves each piece's QP (the steering-rate rows linearised) and then the
exact NLP warm-started from it (:class:`~mpc4wis.tracker.backends.casadi.CasadiTracker`,
``method="nlp"``; IPOPT on compiled C); ``mpc-daqp`` solves the linearised QP only (its
first step then checked exactly and shortened where a wheel turns too fast,
:mod:`mpc4wis.tracker.steering`). Both run the shipped scenarios in closed loop (seeded);
per run:

``step``
    the largest steering change of one horizon step over ``max_steer_rate·dt`` along the
    executed part of every tracking tick's plan (``v_0, v_1..v_s``, ``s`` the steps to the
    next tick), and the ticks where it exceeds 1.01;
``cmd``
    the largest steering change between consecutive commands (``v_0`` to the command
    sent, one plan period apart) over ``max_steer_rate`` times that period;
discontinuities, wheel flips, travel time, reached, collisions
    the run's metrics (:class:`~mpc4wis.sim.result.RunResult`);
tick p50 / p99
    the tracker's solve time of the tracking ticks in [ms] (pricing calls excluded);
NLPs, failed
    ``mpc-casadi``: the NLPs its tracking tracker solved (a piece whose QP solution is
    already exact needs none) and those that failed (the QP's solution then stood).

The steering changes are computed independently of the trackers, from the angles the
model commands on the tick's branch vector (:func:`mpc4wis.model.steer_for_branches`),
so a turn the long way round a limited shaft counts as long; wheels slower than the
tracker's ``steer_singular_speed_m_s`` at a step's start are not counted (their direction
is undefined there). Run::

    PYTHONPATH=. .venv/bin/python benchmarks/casadi_exact.py [--seeds 2]
        [--scenarios rectangle maze] [--planners mpc-casadi mpc-casadi/sqpmethod mpc-daqp]
        [--json results/casadi_exact.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mpc4wis.bench import machine_info, watched_mpc_planner
from mpc4wis.model import Robot, contact_velocities, steer_for_branches
from mpc4wis.planning.registry import planner_params
from mpc4wis.sim.runner import run_closed_loop

SCENARIOS = ("rectangle", "figure-x", "figure-8", "maze")
PLANNERS = ("mpc-casadi", "mpc-daqp")
PLAN_RATE_HZ = 5.0


def turn_ratio(
    robot: Robot,
    v_from: np.ndarray,
    v_to: np.ndarray,
    branches: tuple[int, ...],
    period_s: float,
    singular_m_s: float,
) -> float:
    """Return the largest steering change ``v_from -> v_to`` over ``max_steer_rate·period``."""
    start, _ = steer_for_branches(robot, v_from, branches)
    end, _ = steer_for_branches(robot, v_to, branches, start.steer_rad)
    moving = np.linalg.norm(contact_velocities(robot, v_from), axis=-1) >= singular_m_s
    change = np.abs(end.steer_rad - start.steer_rad)[moving]
    return float(np.max(change, initial=0.0)) / (robot.max_steer_rate_rad_s * period_s)


def planner_of(name: str) -> Any:
    """Return the parameters of ``name``, or of ``mpc-casadi/<nlp_solver>[:<qp_solver>]``."""
    base, _, variant = name.partition("/")
    params = planner_params(base)
    if variant:
        nlp_solver, _, qp_solver = variant.partition(":")
        solver = dataclasses.replace(params.planner.solver, nlp_solver=nlp_solver)
        if qp_solver:
            solver = dataclasses.replace(solver, qp_solver=qp_solver)
        params = dataclasses.replace(
            params, planner=dataclasses.replace(params.planner, solver=solver), label=name
        )
    return params


def one_run(name: str, scenario: str, seed: int) -> dict[str, Any]:
    """Return the steering-rate measures, tick times and metrics of one closed-loop run."""
    robot = Robot.paper()
    params = planner_of(name)
    assert params.backend is not None
    step_ratios: list[float] = []
    cmd_ratios: list[float] = []
    times: list[float] = []

    problem = params.planner.tracker.problem

    def watched(call: Mapping[str, Any], sol: Any) -> None:
        if not call["update_state"]:
            return
        key, steps = call["branches"], int(call["shift_steps"])
        start = np.asarray(call["v0"], dtype=np.float64)
        path = np.vstack([start, sol.horizon[:steps]])
        dt, singular = problem.dt_s, problem.steer_singular_speed_m_s
        step_ratios.append(
            max(turn_ratio(robot, a, b, key, dt, singular) for a, b in itertools.pairwise(path))
        )
        sent = sol.command if sol.fallback else sol.horizon[steps - 1]
        cmd_ratios.append(turn_ratio(robot, start, sent, key, 1.0 / PLAN_RATE_HZ, singular))
        times.append(sol.solve_time_s)

    planner = watched_mpc_planner(
        watched, None, None, params.backend, params.planner, params.run_label
    )
    wall = time.perf_counter()
    result = run_closed_loop(scenario, planner, seed=seed, robot=robot, plan_rate_hz=PLAN_RATE_HZ)
    wall = time.perf_counter() - wall
    # counted over the tracker's life (the tracker is rebuilt only for a new robot)
    failures = int(getattr(planner.tracker, "nlp_failures", 0))
    solves = int(getattr(planner.tracker, "nlp_solves", 0))
    steps, cmds, t_ms = np.asarray(step_ratios), np.asarray(cmd_ratios), np.asarray(times) * 1e3
    return {
        "planner": name,
        "scenario": scenario,
        "seed": seed,
        "ticks": int(steps.size),
        "step_ratio_max": float(np.max(steps, initial=0.0)),
        "step_over_1pct": int(np.sum(steps > 1.01)),
        "cmd_ratio_max": float(np.max(cmds, initial=0.0)),
        "nlp_solves": solves,
        "nlp_failures": failures,
        "discontinuities": int(result.discontinuities),
        "wheel_flips": int(result.wheel_flips),
        "travel_time_s": float(result.travel_time_s),
        "reached": bool(result.reached),
        "collisions": int(result.collisions),
        "tick_ms_p50": float(np.median(t_ms)) if t_ms.size else 0.0,
        "tick_ms_p99": float(np.quantile(t_ms, 0.99)) if t_ms.size else 0.0,
        "wall_s": wall,
    }


def summary(runs: list[dict[str, Any]], name: str) -> dict[str, Any]:
    """Return one planner's totals over its runs (tick quantiles of the pooled ticks)."""
    mine = [r for r in runs if r["planner"] == name]
    return {
        "planner": name,
        "runs": len(mine),
        "reached": sum(r["reached"] for r in mine),
        "step_ratio_max": max(r["step_ratio_max"] for r in mine),
        "step_over_1pct": sum(r["step_over_1pct"] for r in mine),
        "cmd_ratio_max": max(r["cmd_ratio_max"] for r in mine),
        "discontinuities": sum(r["discontinuities"] for r in mine),
        "wheel_flips": sum(r["wheel_flips"] for r in mine),
        "travel_time_s": sum(r["travel_time_s"] for r in mine),
        "tick_ms_p50_median": float(np.median([r["tick_ms_p50"] for r in mine])),
        "tick_ms_p99_max": max(r["tick_ms_p99"] for r in mine),
        "nlp_solves": sum(r["nlp_solves"] for r in mine),
        "nlp_failures": sum(r["nlp_failures"] for r in mine),
    }


HEADER = (
    f"{'planner':<20} {'scenario':<10} {'seed':>4} {'ticks':>5} {'step max':>8} "
    f"{'>1.01':>5} {'cmd max':>7} {'disc':>4} {'flips':>5} {'travel s':>8} {'reached':>7} "
    f"{'p50 ms':>7} {'p99 ms':>7} {'NLPs':>5} {'failed':>6}"
)


def row(r: dict[str, Any]) -> str:
    """Return one run as a line of the table."""
    return (
        f"{r['planner']:<20} {r['scenario']:<10} {r['seed']:>4} {r['ticks']:>5} "
        f"{r['step_ratio_max']:>8.3f} {r['step_over_1pct']:>5} {r['cmd_ratio_max']:>7.3f} "
        f"{r['discontinuities']:>4} {r['wheel_flips']:>5} {r['travel_time_s']:>8.1f} "
        f"{r['reached']!s:>7} {r['tick_ms_p50']:>7.2f} {r['tick_ms_p99']:>7.2f} "
        f"{r['nlp_solves']:>5} {r['nlp_failures']:>6}"
    )


def main(argv: list[str] | None = None) -> int:
    """Run the comparison; print the table (and write JSON with ``--json``)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=SCENARIOS)
    parser.add_argument(
        "--planners",
        nargs="+",
        default=list(PLANNERS),
        help="tracker configurations; mpc-casadi/sqpmethod:daqp runs mpc-casadi on "
        "sqpmethod with daqp for its QPs",
    )
    parser.add_argument("--seeds", type=int, default=1, help="seeds 0..N-1 (default 1)")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error("--seeds must be at least 1")
    for name in args.planners:
        if planner_of(name).kind != "mpc":
            parser.error(f"--planners: {name!r} is not a tracker configuration")
    runs = []
    print(HEADER, flush=True)
    for scenario in args.scenarios:
        for seed in range(args.seeds):
            for name in args.planners:
                r = one_run(name, scenario, seed)
                runs.append(r)
                print(row(r), flush=True)
    totals = [summary(runs, name) for name in args.planners]
    print()
    print(
        f"{'planner':<20} {'runs':>4} {'reached':>7} {'step max':>8} {'>1.01':>5} "
        f"{'cmd max':>7} {'disc':>4} {'flips':>5} {'travel s':>8} {'p50 ms':>7} {'p99 ms':>7} "
        f"{'NLPs':>5} {'failed':>6}"
    )
    for t in totals:
        print(
            f"{t['planner']:<20} {t['runs']:>4} {t['reached']:>7} {t['step_ratio_max']:>8.3f} "
            f"{t['step_over_1pct']:>5} {t['cmd_ratio_max']:>7.3f} {t['discontinuities']:>4} "
            f"{t['wheel_flips']:>5} {t['travel_time_s']:>8.1f} {t['tick_ms_p50_median']:>7.2f} "
            f"{t['tick_ms_p99_max']:>7.2f} {t['nlp_solves']:>5} {t['nlp_failures']:>6}"
        )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        doc: dict[str, Any] = {
            "machine": machine_info(),
            "args": vars(args) | {"json": str(args.json)},
            "runs": runs,
            "totals": totals,
        }
        args.json.write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
