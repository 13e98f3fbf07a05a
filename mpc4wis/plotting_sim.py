"""Figures of closed-loop runs (matplotlib; to be folded into :mod:`mpc4wis.plotting`)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from mpc4wis.errors import ConfigurationError

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from mpc4wis.sim.result import RunResult

__all__ = ["plot_run"]


def plot_run(result: RunResult, ax: Axes | None = None) -> Axes:
    """Draw a run over its map: obstacles, global paths, trajectory, goals, × per event.

    Parameters
    ----------
    result
        The run (it must carry its ``world``; the trajectory needs its ``log``).
    ax
        Axes to draw into; None = a new figure.

    Returns
    -------
    matplotlib.axes.Axes
        The axes.
    """
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    if result.world is None:
        raise ConfigurationError("result.world: the run carries no map; rerun it to plot it")
    if ax is None:
        _, ax = plt.subplots(figsize=(8.0, 6.5))
    costmap = result.world.costmap
    grid = costmap.grid
    x0, y0, x1, y1 = grid.bounds_m
    extent = (x0, x1, y0, y1)
    ax.imshow(
        np.where(grid.occupied, 1.0, 0.35 * costmap.cost_grid),
        origin="lower",
        extent=extent,
        cmap="Greys",
        vmin=0.0,
        vmax=1.0,
        interpolation="nearest",
    )
    for i, path in enumerate(result.paths):
        ax.plot(
            path[:, 0],
            path[:, 1],
            "--",
            color="tab:blue",
            lw=0.8,
            alpha=0.7,
            label="global path" if i == 0 else None,
        )
    if result.log is not None and len(result.log):
        pose = result.log.pose
        ax.plot(pose[:, 0], pose[:, 1], color="tab:red", lw=1.4, label="trajectory")
    start = result.world.start_pose
    ax.plot(start[0], start[1], "o", color="tab:green", ms=7, label="start")
    for k, goal in enumerate(result.goals):
        reached = k < result.goals_reached
        colour = "tab:green" if reached else "tab:orange"
        ax.add_patch(
            Circle((goal.x_m, goal.y_m), goal.xy_tolerance_m, fill=False, color=colour, lw=1)
        )
        if goal.yaw_rad is not None:
            length = 0.35
            ax.annotate(
                "",
                xy=(
                    goal.x_m + length * math.cos(goal.yaw_rad),
                    goal.y_m + length * math.sin(goal.yaw_rad),
                ),
                xytext=(goal.x_m, goal.y_m),
                arrowprops={"arrowstyle": "->", "color": colour, "lw": 1},
            )
        ax.annotate(
            str(k), (goal.x_m, goal.y_m), textcoords="offset points", xytext=(4, 4), fontsize=7
        )
    if len(result.event_poses):
        ax.plot(
            result.event_poses[:, 0],
            result.event_poses[:, 1],
            "x",
            color="black",
            ms=9,
            mew=2,
            label=f"discontinuity ({result.discontinuities})",
        )
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    status = "reached" if result.reached else f"{result.goals_reached}/{result.n_goals} goals"
    ax.set_title(
        f"{result.scenario} · {result.planner} · {result.policy} · seed {result.seed}\n"
        f"{status}, {result.discontinuities} discontinuities, {result.wheel_flips} flips, "
        f"{result.travel_time_s:.1f} s, {result.collisions} collisions",
        fontsize=9,
    )
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, framealpha=0.8)
    return ax
