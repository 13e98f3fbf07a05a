"""What the multipliers' bound spares: the DAQP search with and without it, same ticks.

``SearchSettings.prune_dual_bound`` ends a tick's piece search once a solved piece's
multipliers bound every other piece's cost within the optimality gap. Two DAQP trackers,
one with it and one without, take turns on each tick of the same sequence in one process
(so that the host's speed, which drifts from minute to minute on a shared VM, is the same
for both), on the kinds of :mod:`bench_budget` (cold ticks from rest; the replayed calls
of a closed-loop figure-8 run). Per kind and horizon the table gives the tick's wall
time, DAQP's own time, the QPs solved per tick and the cost of the chosen plan against
the tracker without the bound (the search may choose another piece within the gap,
whose steering passes can then end lower or higher). Run::

    .venv/bin/python benchmarks/bench_dual_bound.py [--ticks 300] [--json out/dual_bound.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
from bench_budget import relative_cost, take_turns, tick_calls, tick_stats

from mpc4wis.bench import machine_info
from mpc4wis.model import Robot
from mpc4wis.mpc import TrackerSettings, make_tracker


def run(horizon: int, ticks: int, kind: str) -> list[dict[str, Any]]:
    """Return one record per setting (the bound off, then on) for one kind and horizon."""
    warmup = 20
    calls = tick_calls("daqp", horizon, kind, ticks + warmup)
    trackers = {
        flag: make_tracker(
            "daqp", Robot.paper(), TrackerSettings.of(horizon=horizon, prune_dual_bound=flag)
        )
        for flag in (False, True)
    }
    for tracker in trackers.values():
        tracker.prepare()
    ticks = take_turns(trackers, calls, warmup)  # the two take turns on each tick
    n = len(ticks[False])
    wall = {f: np.array([ms for ms, _ in ticks[f]]) for f in trackers}
    own = {f: np.array([sol.solver_time_s * 1e3 for _, sol in ticks[f]]) for f in trackers}
    solved = {f: np.array([sol.n_pieces_solved for _, sol in ticks[f]]) for f in trackers}
    costs = {f: np.array([sol.cost for _, sol in ticks[f]]) for f in trackers}
    out = []
    for f in trackers:
        more = relative_cost(costs[f], costs[False])
        out.append(
            {
                "kind": kind,
                "horizon": horizon,
                "dual_bound": f,
                "ticks": n,
                **tick_stats(wall[f]),
                "solver_p50_ms": round(float(np.percentile(own[f], 50)), 4),
                "solver_p99_ms": round(float(np.percentile(own[f], 99)), 4),
                "qps_mean": round(float(np.mean(solved[f])), 3),
                "qps_max": int(np.max(solved[f])),
                "cost_min": round(float(np.min(more)), 6),
                "cost_max": round(float(np.max(more)), 6),
            }
        )
    return out


def main() -> int:
    """Print the table and optionally write JSON."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--ticks", type=int, default=300)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--kinds", nargs="+", default=["rest", "closed-loop"])
    parser.add_argument("--horizons", nargs="+", type=int, default=[10, 20])
    args = parser.parse_args()
    records = []
    print(
        f"{'kind':<11} {'N':>3} {'bound':>5} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7} "
        f"{'solver p50':>10} {'p99':>6} {'QPs':>5} {'max':>4} {'cost vs off':>17}"
    )
    for kind in args.kinds:
        for horizon in args.horizons:
            for r in run(horizon, args.ticks, kind):
                records.append(r)
                print(
                    f"{kind:<11} {horizon:>3} {'on' if r['dual_bound'] else 'off':>5} "
                    f"{r['p50_ms']:>7.3f} {r['p99_ms']:>7.3f} {r['max_ms']:>7.3f} "
                    f"{r['solver_p50_ms']:>10.3f} {r['solver_p99_ms']:>6.3f} "
                    f"{r['qps_mean']:>5.2f} {r['qps_max']:>4d} "
                    f"{r['cost_min']:>+8.2%} {r['cost_max']:>+8.2%}"
                )
    info = machine_info()
    print(f"machine: {info['processor']}, {info['cpus']} cpus")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"machine": machine_info(), "records": records}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
