"""All matplotlib figures of mpc4wis (elsewhere: type hints, and the CLI saving them).

Every function takes optional axes and returns the figure it drew on, so notebooks can
compose them and the CLI can save them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from mpc4wis.constraints import constraint_matrix, edge_directions, region_map, side_matrix
from mpc4wis.errors import ConfigurationError

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from mpc4wis.model import Robot

__all__ = [
    "RunLike",
    "plot_bench",
    "plot_discontinuity_planes",
    "plot_planes_figure",
    "plot_plant_comparison",
    "plot_region_map",
    "plot_run",
    "plot_scenario_runs",
    "plot_wheel_traces",
    "save_scenario_figure",
]


class RunLike(Protocol):
    """What the run figures read of a run (a :class:`mpc4wis.sim.result.RunResult`)."""

    @property
    def scenario(self) -> str: ...  # noqa: D102
    @property
    def planner(self) -> str: ...  # noqa: D102
    @property
    def policy(self) -> str: ...  # noqa: D102
    @property
    def seed(self) -> int: ...  # noqa: D102
    @property
    def reached(self) -> bool: ...  # noqa: D102
    @property
    def goals_reached(self) -> int: ...  # noqa: D102
    @property
    def n_goals(self) -> int: ...  # noqa: D102
    @property
    def discontinuities(self) -> int: ...  # noqa: D102
    @property
    def wheel_flips(self) -> int: ...  # noqa: D102
    @property
    def collisions(self) -> int: ...  # noqa: D102
    @property
    def travel_time_s(self) -> float: ...  # noqa: D102
    @property
    def goals(self) -> tuple[Any, ...]: ...  # noqa: D102
    @property
    def paths(self) -> tuple[NDArray[np.float64], ...]: ...  # noqa: D102
    @property
    def event_poses(self) -> NDArray[np.float64]: ...  # noqa: D102
    @property
    def log(self) -> Any: ...  # noqa: D102
    @property
    def world(self) -> Any: ...  # noqa: D102


_WHEEL_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def _half_plane_mesh(
    normal: np.ndarray, side: np.ndarray, edge: np.ndarray, extent: np.ndarray, n: int = 40
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grid over one half-plane, clipped to the box ``|v_k| <= extent_k`` (NaN outside)."""
    edge = edge / np.linalg.norm(edge)
    inward = np.cross(normal, edge)
    inward /= np.linalg.norm(inward)
    if side @ inward < 0:
        inward = -inward
    reach = 2.0 * float(np.linalg.norm(extent))
    a, b = np.meshgrid(np.linspace(-reach, reach, n), np.linspace(0.0, reach, n // 2))
    pts = a[..., None] * edge + b[..., None] * inward
    outside = np.any(np.abs(pts) > extent * (1 + 1e-9), axis=-1)
    pts[outside] = np.nan
    return pts[..., 0], pts[..., 1], pts[..., 2]


def plot_discontinuity_planes(robot: Robot, ax: Any = None, wz_max_rad_s: float = 1.0) -> Figure:
    """Draw each wheel's discontinuity half-planes in (vx, vy, wz), like the paper's Fig. 2.

    Parameters
    ----------
    robot
        The drive.
    ax
        A 3-D axes (``projection="3d"``); a new figure is made when None.
    wz_max_rad_s
        Half-height of the drawn box along wz in [rad/s]; vx, vy span ±1 m/s.
    """
    import matplotlib.pyplot as plt

    if ax is None:
        fig = plt.figure(figsize=(6, 5))
        ax = fig.add_subplot(projection="3d")
    b, s, e = constraint_matrix(robot), side_matrix(robot), edge_directions(robot)
    extent = np.array([1.0, 1.0, wz_max_rad_s])
    n = robot.n_wheels
    for j in range(b.shape[0]):
        if not np.any(b[j]):
            continue
        wheel = j % n
        x, y, z = _half_plane_mesh(b[j], s[j], e[wheel], extent)
        colour = _WHEEL_COLOURS[wheel % len(_WHEEL_COLOURS)]
        ax.plot_surface(x, y, z, color=colour, alpha=0.35 if j < n else 0.2, linewidth=0)
    for wheel in range(n):
        colour = _WHEEL_COLOURS[wheel % len(_WHEEL_COLOURS)]
        ax.plot([], [], color=colour, lw=6, alpha=0.5, label=robot.wheel_names[wheel])
    ax.set_xlabel("vx [m/s]")
    ax.set_ylabel("vy [m/s]")
    ax.set_zlabel("wz [rad/s]")
    ax.set_xlim(-1, 1)
    ax.set_ylim(-1, 1)
    ax.set_zlim(-wz_max_rad_s, wz_max_rad_s)
    limits = np.degrees(robot.steer_limits_rad)
    ax.set_title(f"discontinuity half-planes, limits {_limits_label(limits)}")
    ax.legend(loc="upper left", fontsize="small")
    return ax.figure


def _limits_label(limits_deg: np.ndarray) -> str:
    uniq = np.unique(np.round(limits_deg, 1), axis=0)
    return ", ".join(f"[{lo:g}°, {hi:g}°]" for lo, hi in uniq)


def plot_region_map(
    robot: Robot, ax: Axes | None = None, yaw_weight_m: float | None = None, n: int = 361
) -> Figure:
    """Draw the regions over all directions of (vx, vy, ρ·wz) as an azimuth/elevation map.

    Because every region is a cone, a direction determines its region; the map shows all
    of them at once, with each region's id at its largest patch (preferred ones in red).
    """
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    if ax is None:
        _, ax = plt.subplots(figsize=(7, 3.8))
    rmap = region_map(robot)
    rho = yaw_weight_m or robot.characteristic_radius_m
    az = np.linspace(-math.pi, math.pi, n)
    el = np.linspace(-math.pi / 2, math.pi / 2, n // 2)
    a, e = np.meshgrid(az, el)
    dirs = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e) / rho], axis=-1)
    regions = rmap.region_of(dirs)
    k = rmap.n_regions
    ax.pcolormesh(
        np.degrees(a),
        np.degrees(e),
        regions,
        cmap=ListedColormap(_region_colours(k)),
        vmin=-0.5,
        vmax=k - 0.5,
        shading="auto",
    )
    _label_regions(ax, regions, np.degrees(a), np.degrees(e))
    ax.set_xlabel("azimuth of (vx, vy) [deg]")
    ax.set_ylabel(f"elevation of wz·{rho:.2f} m [deg]")
    ax.set_title(f"{k} regions, {rmap.n_signatures} signatures (red: preferred 0 and 1)")
    return ax.figure  # type: ignore[return-value]


def _region_colours(k: int) -> list[tuple[float, float, float, float]]:
    """Red shades for the preferred regions, a qualitative palette without reds for the rest."""
    import matplotlib.pyplot as plt

    palette = plt.get_cmap("tab20")
    others = [palette(i) for i in range(20) if i not in (6, 7)]
    colours = [(0.84, 0.15, 0.16, 1.0), (0.99, 0.6, 0.45, 1.0)][: min(k, 2)]
    colours += [others[i % len(others)] for i in range(max(k - 2, 0))]
    return colours


def _label_regions(ax: Axes, regions: np.ndarray, x: np.ndarray, y: np.ndarray) -> None:
    """Write each region's id at the point of its largest patch farthest from any border."""
    from scipy import ndimage

    for r in np.unique(regions):
        mask = regions == r
        labels, count = ndimage.label(mask)
        if count == 0:
            continue
        sizes = ndimage.sum(mask, labels, index=np.arange(1, count + 1))
        patch = labels == int(np.argmax(sizes)) + 1
        depth = ndimage.distance_transform_edt(np.pad(patch, 1))[1:-1, 1:-1]
        i, j = np.unravel_index(int(np.argmax(depth)), depth.shape)
        ax.text(float(x[i, j]), float(y[i, j]), str(r), ha="center", va="center", weight="bold")


def plot_planes_figure(robot: Robot) -> Figure:
    """Return the two-panel figure of ``mpc4wis planes``: half-planes in 3-D and the regions."""
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(13, 5.2))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    plot_discontinuity_planes(robot, ax3)
    ax2 = fig.add_subplot(1, 2, 2)
    plot_region_map(robot, ax2)
    fig.tight_layout()
    return fig


# -- closed-loop runs --------------------------------------------------------------------
def plot_run(result: RunLike, ax: Axes | None = None) -> Axes:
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


def plot_wheel_traces(result: Any, axes: Any = None) -> Any:
    """Draw a run's wheel angles (with the limits) and its body velocity over time.

    Parameters
    ----------
    result
        A run or a trace whose ``log`` has ``t_s``, ``steer_rad``, ``velocity_commanded``
        and ``velocity_actual``, and its ``steer_limits_rad`` ((N, 2), empty: none drawn).
    axes
        Two axes (wheel angles, velocity); None = a new figure.

    Returns
    -------
    numpy.ndarray
        The two axes.
    """
    import matplotlib.pyplot as plt

    log = result.log
    if log is None or len(log) == 0:
        raise ConfigurationError("result.log: the run has no log; run it with its log kept")
    if axes is None:
        _, axes = plt.subplots(2, 1, figsize=(9.0, 5.5), sharex=True)
    ax_s, ax_v = axes[0], axes[1]
    t = np.asarray(log.t_s)
    steer = np.degrees(np.asarray(log.steer_rad))
    for i in range(steer.shape[1]):
        ax_s.plot(t, steer[:, i], lw=0.9, color=_WHEEL_COLOURS[i % len(_WHEEL_COLOURS)])
    for value in np.unique(np.degrees(np.asarray(result.steer_limits_rad)).round(6)):
        ax_s.axhline(value, color="0.5", ls="--", lw=0.7)
    ax_s.set_ylabel("wheel angle [deg]")
    ax_s.set_title(
        f"{result.scenario} · {result.planner}: {result.discontinuities} discontinuities, "
        f"{result.wheel_flips} wheel flips",
        fontsize=9,
    )
    cmd, act = np.asarray(log.velocity_commanded), np.asarray(log.velocity_actual)
    for k, (label, colour) in enumerate(
        (("vx [m/s]", "tab:blue"), ("vy [m/s]", "tab:orange"), ("wz [rad/s]", "tab:green"))
    ):
        ax_v.plot(t, cmd[:, k], color=colour, lw=1.0, label=label)
        ax_v.plot(t, act[:, k], color=colour, lw=0.8, ls=":")
    ax_v.set_xlabel("t [s]")
    ax_v.set_ylabel("body velocity\n(solid: commanded, dotted: actual)", fontsize=8)
    ax_v.legend(fontsize=7, ncol=3, loc="lower right")
    return axes


# -- solver timing -----------------------------------------------------------------------
def plot_bench(cases: list[dict[str, Any]], control_period_ms: float = 10.0) -> Figure:
    """Draw p50, p99 and max per benchmark case (log scale) against its target and the period.

    Parameters
    ----------
    cases
        The records of :func:`mpc4wis.bench.run_cases`.
    control_period_ms
        The control period drawn as a red line in [ms].
    """
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(max(6.0, 0.6 * len(cases) + 2), 4.2))
    x = np.arange(len(cases))
    p50 = [c["p50_ms"] for c in cases]
    p99 = [c["p99_ms"] for c in cases]
    ax.bar(x - 0.2, p50, 0.4, label="p50", color="tab:blue")
    spread = None
    if all("p99_range_ms" in c for c in cases):  # lowest and highest round
        spread = np.array(
            [
                [c["p99_ms"] - c["p99_range_ms"][0], c["p99_range_ms"][1] - c["p99_ms"]]
                for c in cases
            ]
        ).T
    ax.bar(
        x + 0.2, p99, 0.4, yerr=spread, capsize=2, label="p99 (rounds: range)", color="tab:orange"
    )
    if all("max_ms" in c for c in cases):
        ax.scatter(
            x + 0.2, [c["max_ms"] for c in cases], marker="x", s=14, color="0.3", label="max"
        )
    targets = [np.nan if c.get("target_ms") is None else c["target_ms"] for c in cases]
    ax.scatter(x, targets, marker="_", s=400, color="k", label="target")
    ax.axhline(
        control_period_ms, color="tab:red", ls="--", label=f"{control_period_ms:g} ms period"
    )
    ax.set_xticks(x, [c["case"] for c in cases], rotation=60, ha="right", fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("time per tick [ms]")
    ax.legend(fontsize="small")
    fig.tight_layout()
    return fig


# -- plant validation -------------------------------------------------------------------
def plot_plant_comparison(comparison: Any, axes: Any = None) -> Figure:
    """Draw a kinematic-against-MuJoCo plant comparison in four panels.

    The xy paths of both plants (and of the commanded velocity); the position and yaw
    divergence against time with the segments' boundaries; both plants' scrub against
    time; the steering step response of both against the command (every wheel).

    Parameters
    ----------
    comparison
        A :class:`mpc4wis.sim.validation.PlantComparison`.
    axes
        Four axes (paths, divergence, scrub, step); None = a new figure, made without
        pyplot (no window, no figure registry: safe on any backend, Agg included).

    Returns
    -------
    matplotlib.figure.Figure
        The figure of the axes.
    """
    c = comparison
    if axes is None:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(12.0, 8.5), layout="constrained")
        axes = fig.subplots(2, 2).ravel()
    else:
        axes = list(np.ravel(np.asarray(axes, dtype=object)))
        if len(axes) != 4:
            raise ConfigurationError(f"axes: expected 4 axes, got {len(axes)}")
        fig = axes[0].figure
    ax_xy, ax_div, ax_scrub, ax_step = axes
    kin, mj = "tab:blue", "tab:orange"
    ref = np.asarray(c.reference_pose)
    ax_xy.plot(ref[:, 0], ref[:, 1], color="0.6", lw=0.8, ls="--", label="commanded")
    ax_xy.plot(
        c.kinematic_pose[:, 0], c.kinematic_pose[:, 1], color=kin, lw=1.2, label="kinematic"
    )
    ax_xy.plot(c.mujoco_pose[:, 0], c.mujoco_pose[:, 1], color=mj, lw=1.0, label="MuJoCo")
    edges = np.searchsorted(c.t_s, np.asarray(c.commands.boundaries_s[1:-1]) - 1e-9)
    ax_xy.scatter(c.kinematic_pose[edges, 0], c.kinematic_pose[edges, 1], s=10, color=kin)
    ax_xy.scatter(c.mujoco_pose[edges, 0], c.mujoco_pose[edges, 1], s=10, color=mj, marker="x")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.set_xlabel("x [m]")
    ax_xy.set_ylabel("y [m]")
    ax_xy.set_title(f"paths ({c.robot.name}, seed {c.seed}; dots: segment ends)", fontsize=9)
    ax_xy.legend(fontsize=7)

    ax_div.plot(c.t_s, c.divergence_m, color="k", lw=1.0, label="|Δxy| [m]")
    ax_yaw = ax_div.twinx()
    ax_yaw.plot(c.t_s, np.degrees(c.yaw_divergence_rad), color="tab:red", lw=0.9)
    ax_yaw.set_ylabel("yaw divergence [deg]", color="tab:red")
    ax_div.set_xlabel("t [s]")
    ax_div.set_ylabel("position divergence [m]")
    ax_div.set_title(f"MuJoCo − kinematic (max {c.max_divergence_m:.3f} m)", fontsize=9)
    ax_scrub.plot(c.t_s, c.kinematic_scrub_m, color=kin, label="kinematic")
    ax_scrub.plot(c.t_s, c.mujoco_scrub_m, color=mj, label="MuJoCo")
    ax_scrub.set_xlabel("t [s]")
    ax_scrub.set_ylabel("integrated scrub [m]")
    ax_scrub.set_title("scrub (sum over wheels)", fontsize=9)
    ax_scrub.legend(fontsize=7)
    bounds = np.asarray(c.commands.boundaries_s)
    for ax in (ax_div, ax_scrub):
        for b in bounds[1:-1]:
            ax.axvline(b, color="0.75", lw=0.7)
    for name, a, b in zip(c.commands.names, bounds[:-1], bounds[1:], strict=True):
        ax_div.text(
            0.5 * (a + b),
            0.98,
            name,
            ha="center",
            va="top",
            fontsize=7,
            rotation=90,
            transform=ax_div.get_xaxis_transform(),
        )

    if len(c.step_t_s):
        t = c.step_t_s
        # The set-point in force before the step, then the step's.
        ax_step.plot(
            np.concatenate([t[:1], t]),
            np.degrees(np.concatenate([c.step_kinematic_rad[:1, 0], c.step_command_rad[:, 0]])),
            color="k",
            lw=1.0,
            ls=":",
            drawstyle="steps-post",
            label="command",
        )
        for i in range(c.step_kinematic_rad.shape[1]):
            first = i == 0
            ax_step.plot(
                t,
                np.degrees(c.step_kinematic_rad[:, i]),
                color=kin,
                lw=1.0,
                label="kinematic" if first else None,
            )
            ax_step.plot(
                t,
                np.degrees(c.step_mujoco_rad[:, i]),
                color=mj,
                lw=0.9,
                label="MuJoCo" if first else None,
            )

        def describe(m: Any) -> str:
            rise = "-" if m.rise_time_s is None else f"{m.rise_time_s:.3f}"
            settle = "-" if m.settling_time_s is None else f"{m.settling_time_s:.3f}"
            return f"rise {rise} s, settle {settle} s, overshoot {100 * m.overshoot:.1f} %"

        ax_step.set_title(
            f"steering step: kinematic {describe(c.step_kinematic)}\n"
            f"MuJoCo {describe(c.step_mujoco)}",
            fontsize=8,
        )
        ax_step.legend(fontsize=7, loc="lower right")
    else:
        ax_step.set_title("no steering step in the script", fontsize=9)
    ax_step.set_xlabel("t from the step [s]")
    ax_step.set_ylabel("steering angle [deg]")
    for ax in (ax_div, ax_scrub, ax_step):
        ax.grid(alpha=0.3)
    return fig


# -- experiment sweeps -------------------------------------------------------------------
def plot_scenario_runs(results: Sequence[RunLike], title: str = "") -> Figure:
    """Draw one panel per run of one scenario, like the paper's Fig. 5.

    Each panel shows the map, the global paths, the trajectory and a × at every
    discontinuity event (:func:`mpc4wis.io.plotting.plot_run`), titled with the
    configuration, its discontinuity count and its travel time.

    Parameters
    ----------
    results
        The runs (each with its ``world`` and ``log``), typically one per configuration.
    title
        Figure title.
    """
    import matplotlib.pyplot as plt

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


def save_scenario_figure(results: Sequence[RunLike], path: str | Path, title: str = "") -> Path:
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
