"""Figures of experiment sweeps (matplotlib; to be folded into :mod:`mpc4wis.plotting`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from mpc4wis.errors import ConfigurationError

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from mpc4wis.sim.result import RunResult

__all__ = ["plot_scenario_runs", "save_scenario_figure"]


def plot_scenario_runs(results: Sequence[RunResult], title: str = "") -> Figure:
    """Draw one panel per run of one scenario, like the paper's Fig. 5.

    Each panel shows the map, the global paths, the trajectory and a × at every
    discontinuity event (:func:`mpc4wis.plotting.plot_run`), titled with the
    configuration, its discontinuity count and its travel time.

    Parameters
    ----------
    results
        The runs (each with its ``world`` and ``log``), typically one per configuration.
    title
        Figure title.
    """
    import matplotlib.pyplot as plt

    from mpc4wis.plotting import plot_run

    if not results:
        raise ConfigurationError("results: nothing to plot; pass at least one run")
    n = len(results)
    cols = min(3, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 4.4 * rows), squeeze=False)
    for ax, result in zip(axes.flat, results, strict=False):
        plot_run(result, ax=ax)
        status = "" if result.reached else " (not reached)"
        ax.set_title(
            f"{result.planner}: {result.discontinuities} discontinuities, "
            f"{result.travel_time_s:.1f} s{status}",
            fontsize=9,
        )
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def save_scenario_figure(results: Sequence[RunResult], path: str | Path, title: str = "") -> Path:
    """Draw :func:`plot_scenario_runs` into ``path`` (PNG, SVG, PDF) and close it."""
    import matplotlib.pyplot as plt

    fig = plot_scenario_runs(results, title)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        fig.savefig(out, dpi=110)
    finally:
        plt.close(fig)
    return out
