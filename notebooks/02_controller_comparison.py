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
# The paper's six configurations (Table I) and the MPC trackers on the four scenarios:
# the Table II layout with the paper's numbers beside ours, box plots of discontinuities
# and travel time, trajectories like the paper's Fig. 5 with × at each discontinuity
# event, and wheel scrub per configuration.
#
# With `RESULTS` pointing at a sweep written by
# `mpc4wis experiment --scenarios all --configs all --runs 10 --jobs 2 -o results/all`
# the notebook reads it; otherwise it runs the sweep itself at the size below.

# %% tags=["parameters"]
import os
from pathlib import Path

SIZE = os.environ.get("MPC4WIS_NB_SIZE", "full")
RESULTS = Path(os.environ.get("MPC4WIS_RESULTS", "../results/all"))
if SIZE == "ci":
    SCENARIOS, CONFIGS, RUNS = ["rectangle"], ["baseline-2", "aug-DWA-2", "mpc-osqp"], 1
else:
    SCENARIOS, CONFIGS, RUNS = ["rectangle", "figure-x", "figure-8", "maze"], ["all"], 10

# %%
import json

import matplotlib.pyplot as plt
import numpy as np

from mpc4wis.experiments import run_sweep
from mpc4wis.io.plotting import plot_run
from mpc4wis.paper import SIM_TABLE_II

results_file = RESULTS / "results.json"
kept = {}
if SIZE != "ci" and results_file.exists():
    runs = json.loads(results_file.read_text())["runs"]
else:
    sweep = run_sweep(SCENARIOS, CONFIGS, runs=RUNS, jobs=min(2, os.cpu_count() or 1))
    runs, kept = sweep.records, sweep.results
scenarios = list(dict.fromkeys(r["scenario"] for r in runs))
configs = list(dict.fromkeys(r["config"] for r in runs))
print(len(runs), "runs:", scenarios, configs)


def ok_runs(scenario: str | None, config: str) -> list[dict]:
    """The successful runs of one configuration (in one scenario, or in all)."""
    return [
        r
        for r in runs
        if r["config"] == config and r["status"] == "ok" and scenario in (None, r["scenario"])
    ]


assert all(r["status"] in ("ok", "timeout", "failed") for r in runs)

# %% [markdown]
# ## Table II layout, ours beside the paper's (simulation) numbers

# %%
rows = []
for s in scenarios:
    for c in configs:
        sel = ok_runs(s, c)
        n = np.median([r["discontinuities"] for r in sel]) if sel else np.nan
        t = np.median([r["travel_time_s"] for r in sel]) if sel else np.nan
        paper = SIM_TABLE_II.get(s, {}).get(c) or (np.nan,) * 6
        rows.append((s, c, len(sel), n, t, paper[1], paper[4]))
print(f"{'scenario':>10} {'config':>11} {'runs':>4} | {'ours: count':>11} {'time s':>7} | "
      f"{'paper: count':>12} {'time s':>7}")  # fmt: skip
for s, c, k, n, t, pn, pt in rows:
    print(f"{s:>10} {c:>11} {k:>4} | {n:>11.1f} {t:>7.1f} | {pn:>12.1f} {pt:>7.1f}")

# %% [markdown]
# ## Distributions per scenario

# %%
fig, axes = plt.subplots(2, len(scenarios), figsize=(4.5 * len(scenarios), 7), squeeze=False)
for j, s in enumerate(scenarios):
    for i, metric in enumerate(("discontinuities", "travel_time_s")):
        data = [[r[metric] for r in ok_runs(s, c)] for c in configs]
        axes[i, j].boxplot(data)
        axes[i, j].set_xticks(range(1, len(configs) + 1), configs, rotation=60, fontsize=8)
        axes[i, j].set_title(f"{s}: {metric}")
fig.tight_layout()

# %% [markdown]
# ## Scrub per configuration (lateral wheel slip integrated over the run)

# %%
fig, ax = plt.subplots(figsize=(8, 3.5))
scrub = [[r["scrub_m"] for r in ok_runs(None, c)] for c in configs]
ax.boxplot(scrub)
ax.set_xticks(range(1, len(configs) + 1), configs, rotation=30)
ax.set_ylabel("scrub [m]")
fig.tight_layout()

# %% [markdown]
# ## Trajectories with the discontinuity events (first seed)

# %%
if kept:
    pairs = [(s, c) for s in scenarios for c in configs if (s, c) in kept]
    fig, axes = plt.subplots(1, len(pairs), figsize=(5 * len(pairs), 4.5), squeeze=False)
    for ax, key in zip(axes[0], pairs, strict=True):
        plot_run(kept[key], ax=ax)
    fig.tight_layout()
else:
    print("trajectory figures of the sweep:", sorted(str(p) for p in RESULTS.glob("*.png")))
