"""What a tick time budget costs: truncated ticks and tracking-cost loss per budget.

Two kinds of ticks, where a budget binds:

``rest``
    cold ticks from rest with random references (every piece of the smooth set is a
    candidate, warm starts are of little use);
``closed-loop``
    the tracker's calls of a closed-loop figure-8 run of ``mpc-<backend>``
    (:func:`mpc4wis.bench.record_tracker_calls`), replayed: the ticks a robot asks for.

The same sequence of ticks is given to an unbudgeted tracker and to trackers with
budgets; per budget the table gives the tick times, the share of ticks cut short or
decelerating, and the relative cost increase over the unbudgeted tick. Run::

    .venv/bin/python benchmarks/bench_budget.py [--ticks 300] [--json results/budget.json]

``make bench`` runs it after the pytest-benchmark cases.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mpc4wis.bench import machine_info, record_tracker_calls
from mpc4wis.model import Robot
from mpc4wis.mpc import TrackerSettings, make_tracker

BUDGETS_MS = (0.5, 1.0, 1.5, 2.0)


def rest_references(robot: Robot, ticks: int, seed: int = 0) -> np.ndarray:
    """Return (ticks, 3) random constant references within the velocity box."""
    rng = np.random.default_rng(seed)
    out: np.ndarray = rng.uniform(-1.0, 1.0, (ticks, 3)) * robot.max_body_velocity
    return out


def tick_calls(backend: str, horizon: int, kind: str, ticks: int) -> list[dict[str, Any] | None]:
    """Return at least ``ticks`` keyword sets of ``Tracker.solve`` (None: reset the tracker)."""
    robot = Robot.paper()
    if kind == "rest":
        branches = (1,) * robot.n_wheels
        return [
            {"v0": np.zeros(3), "reference": ref, "branches": branches}
            for ref in rest_references(robot, ticks)
        ]
    recorded = [
        None if c is None else dict(c) for c in record_tracker_calls(backend, horizon).calls
    ]
    out: list[dict[str, Any] | None] = []
    while sum(c is not None for c in out) < ticks:
        if out:
            out.append(None)  # a new run
        out.extend(recorded)  # None where the planner reset the tracker (after a flip)
    return out


def take_turns(
    trackers: dict[Any, Any], calls: list[dict[str, Any] | None], warmup: int
) -> dict[Any, list[tuple[float, Any]]]:
    """Solve every call with every tracker in turn; per tracker ``(ms, solution)`` of each tick.

    The trackers take turns on each tick, so that the host's speed is the same for all;
    a None among ``calls`` resets them all; the first ``warmup`` ticks are not kept.
    """
    out: dict[Any, list[tuple[float, Any]]] = {key: [] for key in trackers}
    i = 0
    for call in calls:
        if call is None:
            for tracker in trackers.values():
                tracker.reset()
            continue
        for key, tracker in trackers.items():
            t0 = time.perf_counter()
            sol = tracker.solve(**call)
            elapsed = time.perf_counter() - t0
            if i >= warmup:  # warm-up ticks untimed
                out[key].append((elapsed * 1e3, sol))
        i += 1
    return out


def tick_stats(times_ms: np.ndarray) -> dict[str, float]:
    """Return the p50, p99 and largest tick time [ms] of ``times_ms`` (rounded to 0.1 µs)."""
    return {
        "p50_ms": round(float(np.percentile(times_ms, 50)), 4),
        "p99_ms": round(float(np.percentile(times_ms, 99)), 4),
        "max_ms": round(float(np.max(times_ms)), 4),
    }


def relative_cost(costs: np.ndarray, base: np.ndarray) -> np.ndarray:
    """Return each tick's cost relative to ``base``'s, (cost - base) / |base|."""
    return (costs - base) / np.maximum(np.abs(base), 1e-9)


def run(
    backend: str,
    horizon: int,
    ticks: int,
    budgets_ms: tuple[float, ...] = BUDGETS_MS,
    kind: str = "rest",
) -> list[dict[str, Any]]:
    """Return one record per budget (None first: no budget) for one backend and horizon."""
    robot = Robot.paper()
    warmup = 20
    calls = tick_calls(backend, horizon, kind, ticks + warmup)
    trackers = {
        b: make_tracker(
            backend,
            robot,
            TrackerSettings.of(horizon=horizon, time_budget_s=None if b is None else b * 1e-3),
        )
        for b in (None, *budgets_ms)
    }
    for tracker in trackers.values():
        tracker.prepare()
    ticks = take_turns(trackers, calls, warmup)  # the budgets take turns on each tick
    n = len(ticks[None])
    times = {b: np.array([ms for ms, _ in ticks[b]]) for b in trackers}
    costs = {b: np.array([sol.cost for _, sol in ticks[b]]) for b in trackers}
    flags = {
        b: np.array([(sol.truncated, sol.fallback) for _, sol in ticks[b]], dtype=bool)
        for b in trackers
    }
    out = []
    for b in trackers:
        loss = relative_cost(costs[b], costs[None])
        out.append(
            {
                "kind": kind,
                "backend": backend,
                "horizon": horizon,
                "budget_ms": b,
                "ticks": n,
                **tick_stats(times[b]),
                "truncated_share": round(float(np.mean(flags[b][:, 0])), 4),
                "fallback_share": round(float(np.mean(flags[b][:, 1])), 4),
                "cost_loss_p50": round(float(np.percentile(loss, 50)), 5),
                "cost_loss_p99": round(float(np.percentile(loss, 99)), 5),
                "cost_loss_max": round(float(np.max(loss)), 5),
            }
        )
    return out


@pytest.mark.parametrize("backend", ["osqp", "daqp"])
def test_budgeted_cold_tick(benchmark, backend):  # type: ignore[no-untyped-def]
    robot = Robot.paper()
    tracker = make_tracker(backend, robot, TrackerSettings.of(time_budget_s=1e-3))
    refs = iter(rest_references(robot, 10_000))
    zero, branches = np.zeros(3), (1,) * robot.n_wheels

    def tick() -> bool:
        return tracker.solve(zero, next(refs), branches).fallback

    benchmark.pedantic(tick, rounds=200, iterations=1, warmup_rounds=5)


def main() -> int:
    """Print the table and optionally write JSON."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--ticks", type=int, default=300)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--kinds", nargs="+", default=["rest", "closed-loop"])
    args = parser.parse_args()
    records = []
    print(
        f"{'kind':<11} {'backend':<7} {'N':>3} {'budget':>7} {'p50 ms':>7} {'p99 ms':>7} "
        f"{'max ms':>7} {'cut':>6} {'decel':>6} {'loss p50':>9} {'loss p99':>9} {'loss max':>9}"
    )
    for kind in args.kinds:
        for backend in ("osqp", "daqp"):
            for horizon in (10, 20):
                for r in run(backend, horizon, args.ticks, kind=kind):
                    records.append(r)
                    budget = "none" if r["budget_ms"] is None else f"{r['budget_ms']:g} ms"
                    print(
                        f"{kind:<11} {backend:<7} {horizon:>3} {budget:>7} {r['p50_ms']:>7.3f} "
                        f"{r['p99_ms']:>7.3f} {r['max_ms']:>7.3f} {r['truncated_share']:>6.1%} "
                        f"{r['fallback_share']:>6.1%} {r['cost_loss_p50']:>9.2%} "
                        f"{r['cost_loss_p99']:>9.2%} {r['cost_loss_max']:>9.2%}"
                    )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"machine": machine_info(), "records": records}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
