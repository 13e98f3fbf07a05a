"""What a tick time budget costs: truncated ticks and tracking-cost loss per budget.

Cold ticks from rest (every piece of the smooth set is a candidate, warm starts are of
little use) are where a budget binds. The same seeded sequence of such ticks is given to
an unbudgeted tracker and to trackers with budgets; per budget the table gives the tick
times, the share of ticks cut short or decelerating, and the relative cost increase over
the unbudgeted tick. Run::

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

from mpc4wis.bench_cli import machine_info
from mpc4wis.model import Robot
from mpc4wis.mpc import TrackerSettings, make_tracker

BUDGETS_MS = (0.5, 1.0, 1.5, 2.0)


def rest_references(robot: Robot, ticks: int, seed: int = 0) -> np.ndarray:
    """Return (ticks, 3) random constant references within the velocity box."""
    rng = np.random.default_rng(seed)
    out: np.ndarray = rng.uniform(-1.0, 1.0, (ticks, 3)) * robot.max_body_velocity
    return out


def run(
    backend: str, horizon: int, ticks: int, budgets_ms: tuple[float, ...] = BUDGETS_MS
) -> list[dict[str, Any]]:
    """Return one record per budget (None first: no budget) for one backend and horizon."""
    robot = Robot.paper()
    refs = rest_references(robot, ticks + 20)
    branches = (1,) * robot.n_wheels
    trackers = {
        b: make_tracker(
            backend,
            robot,
            TrackerSettings(horizon=horizon, time_budget_s=None if b is None else b * 1e-3),
        )
        for b in (None, *budgets_ms)
    }
    costs = {b: np.empty(ticks) for b in trackers}
    times = {b: np.empty(ticks) for b in trackers}
    flags = {b: np.zeros((ticks, 2), dtype=bool) for b in trackers}
    zero = np.zeros(3)
    for i, ref in enumerate(refs):
        for b, tracker in trackers.items():  # the budgets take turns on each tick
            t0 = time.perf_counter()
            sol = tracker.solve(zero, ref, branches)
            elapsed = time.perf_counter() - t0
            if i >= 20:  # warm-up ticks untimed
                j = i - 20
                costs[b][j], times[b][j] = sol.cost, elapsed * 1e3
                flags[b][j] = (sol.truncated, sol.fallback)
    out = []
    for b in trackers:
        loss = (costs[b] - costs[None]) / np.maximum(np.abs(costs[None]), 1e-9)
        out.append(
            {
                "backend": backend,
                "horizon": horizon,
                "budget_ms": b,
                "ticks": ticks,
                "p50_ms": round(float(np.percentile(times[b], 50)), 4),
                "p99_ms": round(float(np.percentile(times[b], 99)), 4),
                "max_ms": round(float(np.max(times[b])), 4),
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
    tracker = make_tracker(backend, robot, TrackerSettings(time_budget_s=1e-3))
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
    args = parser.parse_args()
    records = []
    print(
        f"{'backend':<7} {'N':>3} {'budget':>7} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7} "
        f"{'cut':>6} {'decel':>6} {'loss p50':>9} {'loss p99':>9} {'loss max':>9}"
    )
    for backend in ("osqp", "daqp"):
        for horizon in (10, 20):
            for r in run(backend, horizon, args.ticks):
                records.append(r)
                budget = "none" if r["budget_ms"] is None else f"{r['budget_ms']:g} ms"
                print(
                    f"{backend:<7} {horizon:>3} {budget:>7} {r['p50_ms']:>7.3f} "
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
