# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 03 — Solver timing against the control budgets
#
# Per-tick time distributions of the OSQP, CasADi and DAQP trackers and of one DWA cycle,
# against the 10 ms control period (100 Hz) and the 200 ms planning period (5 Hz), and
# how they grow with the horizon N and the number of DWA samples. The cases are those of
# `mpc4wis bench` (see `mpc4wis/bench.py`): `track` follows a reference inside the
# smooth set, `boundary` rides the edge of the set, `rest` starts every tick from rest
# (every piece is a candidate, warm starts are of little use), `closed-loop` replays the
# tracker's own calls of a closed-loop figure-8 run (the ticks a robot asks for; the first
# use records the run, a few seconds). Timings depend on the machine and its load: read
# ratios, not absolute numbers, from a shared machine.

# %% tags=["parameters"]
import os

SIZE = os.environ.get("MPC4WIS_NB_SIZE", "full")
TICKS = 30 if SIZE == "ci" else 400
HORIZONS = [5, 10] if SIZE == "ci" else [5, 10, 20, 30]
DWA_GRIDS = [5, 9] if SIZE == "ci" else [5, 9, 13, 17]

# %%
import platform
import time

import matplotlib.pyplot as plt
import numpy as np

from mpc4wis.bench import BENCH_CASES, CONTROL_PERIOD_MS, make_ticker


def tick_times_ms(ticker, ticks: int, warmup: int = 10) -> np.ndarray:
    """Time `ticks` calls of `ticker` after a few untimed ones, in [ms].

    A bench ticker reports the time of the tracker's call alone (`seconds`, not the making
    of its test reference); any other callable is timed whole.
    """
    for _ in range(warmup):
        ticker()
    out = np.empty(ticks)
    for i in range(ticks):
        t0 = time.perf_counter()
        report = ticker()
        elapsed = time.perf_counter() - t0
        out[i] = 1e3 * (report["seconds"] if isinstance(report, dict) else elapsed)
    return out


print(platform.processor() or platform.machine(), "-", os.cpu_count(), "cores")

# %% [markdown]
# ## Distributions at the default sizes

# %%
names = ["osqp-track-N10", "osqp-boundary-N10", "osqp-rest-N10", "osqp-closed-loop-N10",
         "casadi-track-N10", "casadi-boundary-N10", "daqp-track-N10", "daqp-rest-N10",
         "daqp-closed-loop-N10", "dwa-cycle"]  # fmt: skip
samples = {name: tick_times_ms(make_ticker(BENCH_CASES[name]), TICKS) for name in names}
fig, ax = plt.subplots(figsize=(9, 4))
ax.boxplot(list(samples.values()), showfliers=True)
ax.set_xticks(range(1, len(names) + 1), names, rotation=20)
ax.axhline(CONTROL_PERIOD_MS, color="tab:red", ls="--", label="10 ms control period")
ax.axhline(200.0, color="tab:purple", ls=":", label="200 ms planning period")
ax.set_yscale("log")
ax.set_ylabel("time per tick [ms]")
ax.legend()
fig.tight_layout()
for name, ms in samples.items():
    print(f"{name:>20}: p50 {np.percentile(ms, 50):7.3f} ms  p99 {np.percentile(ms, 99):7.3f} ms")

# %% [markdown]
# ## Growth with the horizon (tracker) and the samples (DWA)

# %%
from mpc4wis.model import Robot
from mpc4wis.mpc import TrackerSettings, make_tracker

robot = Robot.paper()


def tracker_ticker(backend: str, horizon: int):
    tracker = make_tracker(backend, robot, TrackerSettings.of(horizon=horizon))
    rng = np.random.default_rng(0)
    state = {"v": np.zeros(3)}

    def tick():
        ref = np.tile([0.35, 0.1 * rng.standard_normal(), 0.2], (horizon, 1))
        sol = tracker.solve(state["v"], ref, (1,) * robot.n_wheels)
        state["v"] = sol.command

    return tick


growth = {
    backend: [np.median(tick_times_ms(tracker_ticker(backend, n), TICKS)) for n in HORIZONS]
    for backend in ("osqp", "casadi", "daqp")
}

# %%
import dataclasses

from mpc4wis.bench import dwa_bench_context
from mpc4wis.planning.dwa.core import DwaSettings
from mpc4wis.planning.registry import make_planner, planner_params

context = dwa_bench_context(robot)
dwa_medians = []
for n in DWA_GRIDS:
    params = planner_params("aug-DWA-4")
    grid = dataclasses.replace(params, planner=DwaSettings(samples=(n, n, n)))
    planner = make_planner(grid, robot)
    dwa_medians.append(np.median(tick_times_ms(lambda p=planner: p.plan(context), TICKS)))

fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
for backend, med in growth.items():
    a1.plot(HORIZONS, med, "o-", label=backend)
a1.axhline(CONTROL_PERIOD_MS, color="tab:red", ls="--")
a1.set_xlabel("horizon N")
a1.set_ylabel("median time per tick [ms]")
a1.legend()
a2.plot([n**3 for n in DWA_GRIDS], dwa_medians, "o-", color="tab:green")
a2.axhline(CONTROL_PERIOD_MS, color="tab:red", ls="--", label="10 ms")
a2.set_xlabel("DWA samples per cycle")
a2.set_ylabel("median cycle time [ms]")
a2.legend()
fig.tight_layout()

# %% [markdown]
# ## Cold ticks under a time budget
#
# From rest, OSQP's ADMM needs hundreds of iterations (a dual active-set method such as
# DAQP, a few dozen). `TrackerSettings.time_budget_s` bounds the tick: no further piece is
# started once it is spent and the solvers get the time left as their limit. The price is
# ticks cut short (`truncated`): fewer pieces compared, or a safe deceleration. For the
# cost of each budget in tracking cost, run `python benchmarks/bench_budget.py`.

# %%
budget_rows = {}
rng = np.random.default_rng(1)
refs = rng.uniform(-1.0, 1.0, (TICKS + 10, 3)) * robot.max_body_velocity
for backend in ("osqp", "daqp"):
    for budget_ms in (None, 1.0):
        tracker = make_tracker(
            backend,
            robot,
            TrackerSettings.of(time_budget_s=None if budget_ms is None else 1e-3 * budget_ms),
        )
        times, cut = [], 0
        for i, ref in enumerate(refs):
            t0 = time.perf_counter()
            sol = tracker.solve(np.zeros(3), ref, (1,) * robot.n_wheels)
            if i >= 10:
                times.append((time.perf_counter() - t0) * 1e3)
                cut += sol.truncated
        label = f"{backend}, {'no budget' if budget_ms is None else f'{budget_ms:g} ms budget'}"
        budget_rows[label] = (np.array(times), cut / TICKS)

fig, ax = plt.subplots(figsize=(8, 3.5))
ax.boxplot([t for t, _ in budget_rows.values()], showfliers=True)
ax.set_xticks(range(1, len(budget_rows) + 1), list(budget_rows), rotation=15)
ax.axhline(1.0, color="k", ls=":", label="1 ms")
ax.set_yscale("log")
ax.set_ylabel("cold tick from rest [ms]")
ax.legend()
fig.tight_layout()
for label, (t, share) in budget_rows.items():
    print(
        f"{label:>24}: p50 {np.median(t):6.3f} ms  p99 {np.percentile(t, 99):6.3f} ms  "
        f"max {t.max():6.3f} ms  cut short {share:.0%}"
    )
