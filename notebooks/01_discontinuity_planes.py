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
# # 01 — Discontinuity planes and regions
#
# The steering limits of each wheel cut two half-planes into the body-velocity space
# `v = (vx, vy, wz)`. This notebook draws them for several limits (the paper's Fig. 2),
# maps the regions they leave (Fig. 4), and compares the paper's distance metric (eq. 13
# with the auxiliary-plane rule) with the exact Euclidean distance to the half-planes.

# %% tags=["parameters"]
import os

# Sizes come from one cell so CI can run the notebook small (MPC4WIS_NB_SIZE=ci).
SIZE = os.environ.get("MPC4WIS_NB_SIZE", "full")
GRID = 61 if SIZE == "ci" else 241  # resolution of the distance fields
LIMITS_DEG = [90.0, 120.0, 130.0, 150.0]

# %%
import matplotlib.pyplot as plt
import numpy as np

from mpc4wis import Robot
from mpc4wis.constraints import DistanceField, RegionMap
from mpc4wis.io.plotting import plot_discontinuity_planes, plot_region_map

# %% [markdown]
# ## Half-planes in 3-D, symmetric limits

# %%
fig = plt.figure(figsize=(16, 4.2))
for k, deg in enumerate(LIMITS_DEG):
    ax = fig.add_subplot(1, len(LIMITS_DEG), k + 1, projection="3d")
    plot_discontinuity_planes(Robot.rectangular(steer_min_deg=-deg, steer_max_deg=deg), ax)
fig.tight_layout()

# %% [markdown]
# ## Regions: symmetric and an asymmetric range
# Every region is a cone, so a map over all directions shows them all. The counts are
# computed from the plane arrangement, not looked up.

# %%
robots = {
    f"±{deg:g}°": Robot.rectangular(steer_min_deg=-deg, steer_max_deg=deg) for deg in LIMITS_DEG
}
robots["[-100°, 160°]"] = Robot.rectangular(steer_min_deg=-100, steer_max_deg=160)
fig, axes = plt.subplots(len(robots), 1, figsize=(8, 3.6 * len(robots)))
for ax, (label, robot) in zip(axes, robots.items(), strict=True):
    plot_region_map(robot, ax)
    ax.set_title(f"{label}: " + ax.get_title())
fig.tight_layout()
for label, robot in robots.items():
    rmap = RegionMap(robot)
    print(f"{label:>14}: {rmap.n_signatures:3d} signatures, {rmap.n_regions:3d} regions")

# %% [markdown]
# ## Distance fields: paper metric vs exact
# A slice at wz = 0.3 rad/s of the paper robot. The paper metric measures the distance to
# full planes (with a detour via the auxiliary planes in region 0); the exact metric is the
# distance to the half-planes themselves, with wz weighted by the RMS wheel radius.

# %%
robot = Robot.paper()
vx, vy = np.meshgrid(np.linspace(-1, 1, GRID), np.linspace(-1, 1, GRID))
v = np.stack([vx, vy, np.full_like(vx, 0.3)], axis=-1)
fields = {
    "paper (eq. 13)": DistanceField(robot, "paper").distance(v),
    "exact": DistanceField(robot, "exact").distance(v),
}
fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), sharey=True)
for ax, (name, d) in zip(axes, fields.items(), strict=True):
    im = ax.pcolormesh(vx, vy, d, shading="auto", cmap="viridis")
    regions = RegionMap(robot).region_of(v)
    ax.contour(vx, vy, regions, levels=np.arange(12) + 0.5, colors="w", linewidths=0.6)
    ax.set_title(name)
    ax.set_xlabel("vx [m/s]")
    fig.colorbar(im, ax=ax, label="distance")
axes[0].set_ylabel("vy [m/s]")
fig.tight_layout()
assert np.all(np.isfinite(fields["exact"]))
