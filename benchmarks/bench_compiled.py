"""The compiled tick against its numpy reference: same answers, and how much faster.

Replays the tracker calls of a closed-loop run (the ``closed-loop`` cases of
``mpc4wis bench``: ``mpc-<backend>`` on figure-8, seed 0) into two fresh trackers, one
with ``compiled=True`` (the default: numba kernels, DAQP's least-distance problem
through its C function) and one with ``compiled=False`` (the numpy references, the QP
handed to the solver as it is). They take turns call by call, so a busy spell of a
shared host falls on both alike, and each call is timed by the thread's CPU time and by
the wall clock. Reported per backend and horizon: p50 / p99 of both, their ratio, and
the largest relative difference of the solutions' costs (the replay's check that the
results are the same).

    python benchmarks/bench_compiled.py                      # daqp and osqp, N = 10 and 20
    python benchmarks/bench_compiled.py --backends daqp --horizons 10 --rounds 8 --json out/c.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from mpc4wis.bench import machine_info, record_tracker_calls
from mpc4wis.model import Robot
from mpc4wis.mpc import TrackerSettings, make_tracker


def compare(backend: str, horizon: int, rounds: int) -> dict[str, Any]:
    """Return the timing and cost agreement of compiled against reference on one replay."""
    run = record_tracker_calls(backend, horizon)
    trackers = {}
    for compiled in (True, False):
        settings = TrackerSettings.of(horizon=horizon, compiled=compiled)
        tracker = make_tracker(backend, Robot.paper(), settings)
        tracker.prepare()
        trackers[compiled] = tracker
    cpu: dict[bool, list[float]] = {True: [], False: []}
    wall: dict[bool, list[float]] = {True: [], False: []}
    costs: dict[bool, list[float]] = {True: [], False: []}
    for _ in range(rounds):
        for call in run.calls:
            for compiled, tracker in trackers.items():
                if call is None:
                    tracker.reset()
                    continue
                c0, t0 = time.thread_time(), time.perf_counter()
                sol = tracker.solve(**call)
                wall[compiled].append(time.perf_counter() - t0)
                cpu[compiled].append(time.thread_time() - c0)
                costs[compiled].append(sol.cost)
    ref, new = np.array(costs[False]), np.array(costs[True])
    out: dict[str, Any] = {"backend": backend, "horizon": horizon, "ticks": len(costs[True])}
    for name, samples in (("cpu", cpu), ("wall", wall)):
        for compiled, label in ((True, "compiled"), (False, "reference")):
            ms = np.array(samples[compiled]) * 1e3
            out[f"{label}_{name}_p50_ms"] = round(float(np.percentile(ms, 50)), 4)
            out[f"{label}_{name}_p99_ms"] = round(float(np.percentile(ms, 99)), 4)
        out[f"{name}_speedup_p50"] = round(
            out[f"reference_{name}_p50_ms"] / out[f"compiled_{name}_p50_ms"], 2
        )
    out["cost_rel_diff_max"] = float(np.max(np.abs(new - ref) / (1.0 + np.abs(ref))))
    return out


def main(argv: list[str] | None = None) -> int:
    """Print the comparison table; optionally write JSON."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--backends", nargs="+", default=["daqp", "osqp"])
    parser.add_argument("--horizons", nargs="+", type=int, default=[10, 20])
    parser.add_argument("--rounds", type=int, default=5, help="passes over the replay")
    parser.add_argument("--json", type=Path, default=None, metavar="PATH")
    args = parser.parse_args(argv)
    rows = [compare(b, n, args.rounds) for b in args.backends for n in args.horizons]
    print(f"machine: {machine_info()['processor']}, {machine_info()['cpus']} cpus")
    print(
        f"{'backend':<8} {'N':>3} {'ticks':>6}  {'cpu p50 new/ref [ms]':>21} {'x':>5}  "
        f"{'cpu p99 new/ref [ms]':>21}  {'wall p50 new/ref [ms]':>22}  {'cost diff':>9}"
    )
    for r in rows:
        print(
            f"{r['backend']:<8} {r['horizon']:>3} {r['ticks']:>6}  "
            f"{r['compiled_cpu_p50_ms']:>9.3f} / {r['reference_cpu_p50_ms']:<9.3f} "
            f"{r['cpu_speedup_p50']:>5.1f}  "
            f"{r['compiled_cpu_p99_ms']:>9.3f} / {r['reference_cpu_p99_ms']:<9.3f}  "
            f"{r['compiled_wall_p50_ms']:>10.3f} / {r['reference_wall_p50_ms']:<9.3f}  "
            f"{r['cost_rel_diff_max']:>9.1e}"
        )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"machine": machine_info(), "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
