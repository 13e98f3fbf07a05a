"""Compare the OSQP tracker's tick times of this checkout against another one, alternately.

A shared host drifts by tens of per cent within minutes, so two versions are timed in
turns (``--runs`` times each, alternating which goes first), each run a fresh process that
times ``tracker.solve`` alone (three rounds of 300 ticks per case). The cases are those of
``mpc4wis bench`` (``track``, ``boundary``, ``rest``) plus the closed-loop replay, whose
calls this checkout records once and both replay. Prints the medians over the runs of
each case's p50 and p99 and their ratio (this / other). Run::

    git worktree add /tmp/base <commit>
    .venv/bin/python benchmarks/bench_compare.py --base /tmp/base [--runs 3]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pickle
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

CASES = [("track", 10), ("track", 20), ("boundary", 10), ("boundary", 20), ("rest", 10)]
CASES += [("rest", 20), ("closed-loop", 10)]


def _reference(kind: str, k: int, horizon: int, dt_s: float) -> np.ndarray:
    """The references of ``mpc4wis bench`` (repeated here: the other checkout may lack them)."""
    t = k * dt_s + dt_s * np.arange(1, horizon + 1)
    if kind == "track":
        ang, speed, wz = (
            0.7 * np.sin(0.25 * t),
            0.35 + 0.05 * np.sin(0.4 * t),
            0.4 * np.sin(0.3 * t),
        )
    else:
        ang = math.radians(150.0) + math.radians(50.0) * np.sin(0.2 * t)
        speed, wz = np.full_like(t, 0.35), 0.2 * np.sin(0.5 * t)
    return np.stack([speed * np.cos(ang), speed * np.sin(ang), wz], axis=-1)


def _ticker(kind: str, horizon: int, calls: list[dict[str, Any] | None]) -> Callable[[], float]:
    from mpc4wis.model import Robot
    from mpc4wis.mpc import TrackerSettings, make_tracker

    robot = Robot.paper()
    # the other checkout may predate TrackerSettings.of (settings split into parts)
    of = getattr(TrackerSettings, "of", TrackerSettings)
    tracker = make_tracker("osqp", robot, of(horizon=horizon))
    tracker.prepare()
    rng = np.random.default_rng(0)
    state = {"k": 0, "v": np.zeros(3)}

    def tick() -> float:
        k = state["k"]
        state["k"] += 1
        if kind == "closed-loop":
            while True:
                if k and k % len(calls) == 0:
                    tracker.reset()  # a new run
                kwargs = calls[k % len(calls)]
                if kwargs is not None:
                    break
                tracker.reset()  # the planner reset it here (after a flip)
                k = state["k"]
                state["k"] += 1
        elif kind == "rest":
            ref = rng.uniform(-1.0, 1.0, 3) * robot.max_body_velocity
            kwargs = {"v0": np.zeros(3), "reference": ref, "branches": (1,) * 4}
        else:
            ref = _reference(kind, k, horizon, 0.05)
            kwargs = {"v0": state["v"], "reference": ref, "branches": (1,) * 4}
        t0 = time.perf_counter()
        sol = tracker.solve(**kwargs)
        elapsed = time.perf_counter() - t0
        if kind in ("track", "boundary"):
            state["v"] = sol.command
        return elapsed

    return tick


def worker(calls_file: Path) -> dict[str, list[float]]:
    """Time every case in this process's checkout; return ``{case: [p50_ms, p99_ms]}``."""
    calls = pickle.loads(calls_file.read_bytes())
    tickers = {f"{k}-N{n}": _ticker(k, n, calls) for k, n in CASES}
    for tick in tickers.values():
        for _ in range(20):
            tick()
    rounds: dict[str, list[tuple[float, float]]] = {name: [] for name in tickers}
    for _ in range(3):
        for name, tick in tickers.items():
            ms = np.array([tick() for _ in range(300)]) * 1e3
            rounds[name].append((float(np.median(ms)), float(np.percentile(ms, 99))))
    return {n: [float(np.median([r[i] for r in rs])) for i in (0, 1)] for n, rs in rounds.items()}


def main() -> int:
    """Run both checkouts alternately and print the comparison."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--base", type=Path, help="the other checkout (a git worktree)")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--worker", type=Path, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker is not None:
        print(json.dumps(worker(args.worker)))
        return 0
    if args.base is None or not (args.base / "mpc4wis").is_dir():
        parser.error("--base: expected a checkout of mpc4wis (a directory with mpc4wis/)")
    from mpc4wis.bench import record_tracker_calls

    here = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        calls_file = Path(tmp) / "calls.pkl"
        run = record_tracker_calls("osqp", 10)
        calls = [None if c is None else dict(c) for c in run.calls]
        calls_file.write_bytes(pickle.dumps(calls))
        results: dict[str, list[dict[str, list[float]]]] = {"other": [], "this": []}
        trees = [("other", args.base.resolve()), ("this", here)]
        for run_index in range(args.runs):
            # alternate which goes first, so that a drifting host favours neither
            for label, tree in trees if run_index % 2 == 0 else trees[::-1]:
                env = {**os.environ, "PYTHONPATH": str(tree)}
                out = subprocess.run(
                    [sys.executable, str(Path(__file__).resolve()), "--worker", str(calls_file)],
                    cwd=tree,
                    env=env,
                    capture_output=True,
                    text=True,
                    check=True,
                )
                results[label].append(json.loads(out.stdout))
    print(
        f"{'case':<16} {'other p50':>9} {'this p50':>9} {'ratio':>6}  "
        f"{'other p99':>9} {'this p99':>9} {'ratio':>6}   (ms, medians of {args.runs} runs)"
    )
    for name in results["this"][0]:
        med = {
            lab: [float(np.median([r[name][i] for r in results[lab]])) for i in (0, 1)]
            for lab in results
        }
        o, t = med["other"], med["this"]
        print(
            f"{name:<16} {o[0]:>9.3f} {t[0]:>9.3f} {t[0] / o[0]:>6.2f}  "
            f"{o[1]:>9.3f} {t[1]:>9.3f} {t[1] / o[1]:>6.2f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
