# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 02 — Controller comparison
#
# The paper's six configurations (Table I) and our trackers on the four scenarios: the
# Table II layout with the paper's numbers beside ours, the distributions of
# discontinuities and travel time, wheel scrub, trajectories like the paper's Fig. 5
# (× at each discontinuity event) and, for one scenario, the wheel angles and body
# velocities of baseline-2, the best aug-DWA configuration and `mpc-daqp`.
#
# By default the notebook reads the sweep shipped in `docs/sweep` (`results.json`, one
# record per run, and `traces.npz`, the first seed of every cell), which `make figures`
# regenerates with
#
# ```sh
# mpc4wis experiment --scenarios all \
#     --configs paper,mpc-osqp,mpc-casadi,mpc-daqp,dwa-mpc --runs 10 --jobs 2 -o docs/sweep
# ```
#
# With `MPC4WIS_RERUN=1` it runs the sweep itself instead (`MPC4WIS_NB_SIZE=ci`: one
# scenario, three configurations, one seed; otherwise the full 400 runs, about 10 minutes
# on two cores) into `MPC4WIS_RESULTS` (default `results/rerun`).

# %% tags=["parameters"]
import os
from pathlib import Path

SIZE = os.environ.get("MPC4WIS_NB_SIZE", "full")
RERUN = os.environ.get("MPC4WIS_RERUN", "0") == "1"
SHIPPED = Path("../docs/sweep")
RESULTS = Path(os.environ.get("MPC4WIS_RESULTS", "../results/rerun" if RERUN else SHIPPED))
TRACE_SCENARIO = "figure-8"  # the scenario whose wheel angles are drawn
if SIZE == "ci":
    SCENARIOS, CONFIGS, RUNS = ["rectangle"], ["baseline-2", "aug-DWA-2", "mpc-daqp"], 1
    TRACE_SCENARIO = "rectangle"
else:
    SCENARIOS, CONFIGS, RUNS = "all", "paper,mpc-osqp,mpc-casadi,mpc-daqp,dwa-mpc", 10

# %%
import json

import matplotlib.pyplot as plt
import numpy as np

from mpc4wis.experiments import run_sweep
from mpc4wis.paper import SIM_TABLE_II
from mpc4wis.sim.traces import load_traces

if RERUN:
    run_sweep(SCENARIOS, CONFIGS, runs=RUNS, jobs=min(2, os.cpu_count() or 1), out_dir=RESULTS)
data = json.loads((RESULTS / "results.json").read_text())
runs = data["runs"]
traces = {(t.scenario, t.planner): t for t in load_traces(RESULTS / "traces.npz")}
scenarios = list(dict.fromkeys(r["scenario"] for r in runs))
configs = list(dict.fromkeys(r["config"] for r in runs))
print(f"{len(runs)} runs from {RESULTS}: {scenarios} x {configs}")
print("machine:", data["meta"].get("machine"), "| wall time [s]:", data["meta"].get("wall_time_s"))


def ok_runs(scenario: str | None, config: str) -> list[dict]:
    """The runs of one configuration (in one scenario, or in all) that reached every goal."""
    return [
        r
        for r in runs
        if r["config"] == config and r["status"] == "ok" and scenario in (None, r["scenario"])
    ]


assert all(r["status"] in ("ok", "timeout", "failed") for r in runs)

# %% [markdown]
# ## Table II layout, ours beside the paper's (simulation) numbers
#
# Medians over the runs that reached every goal; the paper's columns are its Gazebo
# medians (– where the paper has no such configuration).

# %%
print(f"{'scenario':>10} {'config':>11} {'ok':>3} | {'disc. ours':>10} {'paper':>6} | "
      f"{'time ours':>9} {'paper':>6}")  # fmt: skip
for s in scenarios:
    for c in configs:
        sel = ok_runs(s, c)
        n = np.median([r["discontinuities"] for r in sel]) if sel else np.nan
        t = np.median([r["travel_time_s"] for r in sel]) if sel else np.nan
        paper = SIM_TABLE_II.get(s, {}).get(c) or (np.nan,) * 6
        print(f"{s:>10} {c:>11} {len(sel):>3} | {n:>10.1f} {paper[1]:>6.1f} | "
              f"{t:>9.1f} {paper[4]:>6.1f}")  # fmt: skip

# %% [markdown]
# ## Distributions per scenario

# %%
fig, axes = plt.subplots(2, len(scenarios), figsize=(4.5 * len(scenarios), 7), squeeze=False)
for j, s in enumerate(scenarios):
    for i, metric in enumerate(("discontinuities", "travel_time_s")):
        axes[i, j].boxplot([[r[metric] for r in ok_runs(s, c)] for c in configs])
        axes[i, j].set_xticks(range(1, len(configs) + 1), configs, rotation=60, fontsize=8)
        axes[i, j].set_title(f"{s}: {metric}")
fig.tight_layout()

# %% [markdown]
# ## Scrub per configuration (lateral wheel slip integrated over the run, all scenarios)

# %%
fig, ax = plt.subplots(figsize=(8, 3.5))
ax.boxplot([[r["scrub_m"] for r in ok_runs(None, c)] for c in configs])
ax.set_xticks(range(1, len(configs) + 1), configs, rotation=30)
ax.set_ylabel("scrub [m]")
fig.tight_layout()

# %% [markdown]
# ## Trajectories with the discontinuity events (first seed, as in the paper's Fig. 5)

# %%
for s in scenarios:
    kept = [traces[s, c] for c in configs if (s, c) in traces]
    cols = min(5, len(kept))
    rows = -(-len(kept) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.8 * rows), squeeze=False)
    for ax, trace in zip(axes.flat, kept, strict=False):
        trace.plot(ax=ax)
        ax.set_title(f"{trace.planner}: {trace.discontinuities} disc.", fontsize=9)
        legend = ax.get_legend()
        if legend is not None:
            legend.remove()
    for ax in list(axes.flat)[len(kept) :]:
        ax.set_visible(False)
    fig.suptitle(s)
    fig.tight_layout()

# %% [markdown]
# ## Wheel angles and body velocity on one scenario
#
# baseline-2 (the stock DWA with the shortest-rotation controller), the aug-DWA
# configuration with the fewest median discontinuities in this scenario (ties: the
# quicker), and `mpc-daqp`. Dashed lines are the steering limits: a wheel that reaches
# one must stop and flip; the tracker's wheels stay inside them.


# %%
def best_aug_dwa(scenario: str) -> str:
    """The aug-DWA configuration with the fewest median discontinuities, then the quickest."""
    candidates = [c for c in configs if c.startswith("aug-DWA") and ok_runs(scenario, c)]

    def key(c: str) -> tuple[float, float]:
        sel = ok_runs(scenario, c)
        return (
            float(np.median([r["discontinuities"] for r in sel])),
            float(np.median([r["travel_time_s"] for r in sel])),
        )

    return min(candidates, key=key)


chosen = ["baseline-2", best_aug_dwa(TRACE_SCENARIO), "mpc-daqp"]
print(TRACE_SCENARIO, "->", chosen)
fig, axes = plt.subplots(2, len(chosen), figsize=(5.5 * len(chosen), 6), squeeze=False)
for j, config in enumerate(chosen):
    traces[TRACE_SCENARIO, config].plot_wheels(axes=axes[:, j])
fig.tight_layout()
