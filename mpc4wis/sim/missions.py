"""Missions: a map, a start pose and goals put together from command-line pieces.

A mission is a :class:`~mpc4wis.sim.scenarios.Scenario` built from

* a shipped or user scenario (``--scenario``), whose goals a single ``--goal X,Y[,YAW_DEG]``
  or a goals file (``--goals``) may replace, or
* a map (``--map``): a ROS ``map_server`` ``.yaml`` (:func:`~mpc4wis.io.ros_map.load_ros_map`)
  or a scenario-format ``.toml`` whose ``[map]`` (and ``[start]``) is used, with the goals
  of ``--goal`` or ``--goals``, or
* ``--goal`` alone: an open floor around the start (``--start``, else the origin) and the
  goal, walled at :data:`OPEN_FLOOR_MARGIN_M` beyond both;

and a start pose: ``--start X,Y,YAW_DEG``, else the goals file's ``[start]``, else the
scenario's (or the ``.toml`` map's) ``[start]``. A goals file has the layout of a
scenario's goals::

    [start]                  # optional
    x_m = 0.0
    y_m = 0.0
    yaw_deg = 0.0

    [goal_defaults]          # optional
    xy_tolerance_m = 0.25

    [[goals]]
    x_m = 4.0
    y_m = 1.0
    yaw_deg = "none"

Every goal must lie in free space and be reachable from the start through free space, as
in a scenario file; each mistake raises :class:`~mpc4wis.errors.ConfigurationError` naming
the option or the file and key it came from.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from mpc4wis.errors import ConfigurationError
from mpc4wis.geometry import FloatArray, wrap_angle
from mpc4wis.io.ros_map import load_ros_map
from mpc4wis.planning.costmap import Costmap, OccupancyGrid
from mpc4wis.planning.interfaces import Goal
from mpc4wis.schema import (
    MAX_TIME_LIMIT_S,
    GoalDefaults,
    GoalsFile,
    MapFile,
    MapTable,
    read_toml,
    validate,
)
from mpc4wis.sim.scenarios import (
    Scenario,
    _check_connected,
    _costmap,
    _goal_problem,
    _goals,
    _start,
    _start_problem,
    load_scenario,
)

__all__ = ["MIN_TIME_LIMIT_S", "costmap_of_grid", "load_goals", "load_mission", "parse_pose"]

#: The shortest time limit [s] of a mission whose limit is estimated.
MIN_TIME_LIMIT_S = 60.0
#: An estimated time limit is this many times the estimated travel time.
_TIME_LIMIT_FACTOR = 10.0
#: A scenario's ``[map]`` defaults (robot and inflation radii), also those of a ROS map.
_DEFAULT_MAP = MapTable()
#: With a larger ``robot_radius_m`` the inflation radius keeps at least the default gap.
_INFLATION_GAP_M = _DEFAULT_MAP.inflation_radius_m - _DEFAULT_MAP.robot_radius_m
_POSE_FORM = "X,Y or X,Y,YAW_DEG (metres and degrees; YAW_DEG may be 'none')"
_ROS_SUFFIXES = (".yaml", ".yml")


def parse_pose(text: str, name: str = "--goal") -> tuple[float, float, float | None]:
    """Parse ``"X,Y"`` or ``"X,Y,YAW_DEG"`` into ``(x, y, yaw)`` in [m, m, rad].

    The yaw is None when it is missing or ``none`` (a free heading).

    Parameters
    ----------
    text
        The option's value.
    name
        The option, for messages.

    Raises
    ------
    ConfigurationError
        For anything else, naming the option and showing the expected form.
    """
    parts = [p.strip() for p in str(text).split(",")]
    bad = ConfigurationError(f"{name}: expected {_POSE_FORM}, got {text!r}")
    if len(parts) not in (2, 3):
        raise bad
    yaw_text = parts[2] if len(parts) == 3 else "none"
    try:
        x, y = float(parts[0]), float(parts[1])
        yaw_deg = None if yaw_text.lower() in ("none", "free") else float(yaw_text)
    except ValueError:
        raise bad from None
    if not all(math.isfinite(v) for v in (x, y, 0.0 if yaw_deg is None else yaw_deg)):
        raise bad
    return x, y, None if yaw_deg is None else wrap_angle(math.radians(yaw_deg))


def load_goals(path: str | Path, costmap: Costmap) -> tuple[tuple[Goal, ...], FloatArray | None]:
    """Read a goals file (an optional ``[start]``, ``[goal_defaults]`` and ``[[goals]]``).

    Parameters
    ----------
    path
        The TOML file; its tables are those of a scenario file.
    costmap
        The map the goals (and the start) must lie in the free space of.

    Returns
    -------
    tuple
        The goals (the last one stops) and the ``(3,)`` start pose ``(x, y, yaw)`` in
        [m, m, rad], or None when the file has no ``[start]``.

    Raises
    ------
    ConfigurationError
        For a missing file, invalid TOML, a wrong key, or a goal or start outside free
        space, naming the file, the key and its line.
    """
    doc = read_toml(path, _GOALS_KIND)
    spec = validate(GoalsFile, doc)
    goals = _goals(doc, spec, costmap)
    if not goals[-1].stop:
        goals = (*goals[:-1], replace(goals[-1], stop=True))
    start = None if spec.start is None else _start(doc, spec.start, costmap)
    return goals, start


_GOALS_KIND = "goals file"
_MAP_KIND = "map file"


def load_mission(
    *,
    scenario: str | Path | None = None,
    map_path: str | Path | None = None,
    goals_path: str | Path | None = None,
    goal: str | None = None,
    start: str | None = None,
    robot_radius_m: float | None = None,
) -> Scenario:
    """Build a mission from command-line pieces (see the module docstring).

    Parameters
    ----------
    scenario
        ``--scenario``: a shipped scenario's name or a scenario file.
    map_path
        ``--map``: a ROS map ``.yaml`` or a scenario-format ``.toml`` (its ``[map]`` and
        ``[start]``). Exactly one of ``scenario`` and ``map_path`` is required.
    goals_path
        ``--goals``: a goals file; replaces a scenario's goals.
    goal
        ``--goal``: ``"X,Y"`` or ``"X,Y,YAW_DEG"``, one goal that stops; replaces a
        scenario's goals. With a map, one of ``goals_path`` and ``goal`` is required.
    start
        ``--start``: ``"X,Y,YAW_DEG"`` (a missing yaw is 0); overrides every other start.
    robot_radius_m
        ``--robot-radius``: the costmap's lethal radius in [m], instead of the map's (0.3
        by default); the inflation radius grows with it when needed, to keep its default
        distance (0.25 m) beyond the robot.

    Returns
    -------
    Scenario
        Named after its pieces (``"maze+goal"``, ``"mymap+goals"``). A scenario keeps its
        time limit and jitter; a map's mission has no jitter and a time limit of
        ``max(60 s, 10 x`` the estimated travel time), at most
        :data:`~mpc4wis.schema.MAX_TIME_LIMIT_S`. The nominal travel time is estimated
        whenever the start or the goals are not the scenario's.

    Raises
    ------
    ConfigurationError
        For a missing or extra piece, a bad file or option value, a start or goal outside
        free space, or a goal not reachable from the start; naming the option or file.
    """
    if goals_path is not None and goal is not None:
        raise ConfigurationError(
            "mission: give either --goal X,Y[,YAW_DEG] or --goals FILE, not both"
        )
    if robot_radius_m is not None and not (
        math.isfinite(robot_radius_m) and robot_radius_m >= 0.0
    ):
        raise ConfigurationError(
            f"--robot-radius: must be a finite number of metres >= 0, got {robot_radius_m!r}"
        )
    if scenario is not None and map_path is None:
        return _from_scenario(scenario, goals_path, goal, start, robot_radius_m)
    if map_path is not None and scenario is None:
        return _from_map(Path(map_path), goals_path, goal, start, robot_radius_m)
    if scenario is None and goal is not None:
        return _open_floor(goal, start, robot_radius_m)
    raise ConfigurationError(
        "mission: give exactly one of --scenario NAME_OR_FILE and --map FILE (or --goal "
        "alone, on an open floor), got " + ("both" if scenario is not None else "neither")
    )


#: How far the open floor of a lone ``--goal`` reaches beyond its start and goal [m].
OPEN_FLOOR_MARGIN_M = 3.0


def _open_floor(goal: str, start: str | None, robot_radius_m: float | None) -> Scenario:
    """Return the mission of a lone ``--goal``: an empty walled floor around start and goal."""
    from mpc4wis.planning.costmap import OccupancyGrid

    gx, gy, _ = parse_pose(goal, "--goal")
    sx, sy, syaw = (0.0, 0.0, 0.0) if start is None else parse_pose(start, "--start")
    m = OPEN_FLOOR_MARGIN_M
    bounds = (min(sx, gx) - m, min(sy, gy) - m, max(sx, gx) + m, max(sy, gy) + m)
    grid = OccupancyGrid.empty(bounds, _DEFAULT_MAP.resolution_m, border_m=0.1)
    radius = _DEFAULT_MAP.robot_radius_m if robot_radius_m is None else robot_radius_m
    costmap = Costmap(
        grid,
        inflation_radius_m=max(_DEFAULT_MAP.inflation_radius_m, radius + _INFLATION_GAP_M),
        robot_radius_m=radius,
    )
    mission = Scenario(
        name="open-floor+goal",
        costmap=costmap,
        start_pose=np.array([sx, sy, 0.0 if syaw is None else syaw]),
        goals=(_goal_option(goal, costmap),),
        time_limit_s=MAX_TIME_LIMIT_S,
        nominal_travel_time_s=1.0,
        description="a lone --goal on an open floor",
        jitter_m=0.0,
    )
    return _connected(mission, None, goal, start, keep_time_limit=False)


def _from_scenario(
    name_or_path: str | Path,
    goals_path: str | Path | None,
    goal: str | None,
    start: str | None,
    robot_radius_m: float | None,
) -> Scenario:
    """Return a scenario with its goals, start or robot radius replaced."""
    base = load_scenario(name_or_path)
    if goals_path is None and goal is None and start is None and robot_radius_m is None:
        return base
    costmap = base.costmap
    if robot_radius_m is not None:
        costmap = _with_radius(costmap, robot_radius_m)
    start_pose = _start_option(start, costmap)
    found = _goals_of(goals_path, goal, costmap)
    if found is not None:
        goals, file_start, suffix = found
        start_pose = start_pose if start_pose is not None else file_start
    else:
        goals = base.goals
        _check_own_goals(goals, costmap, robot_radius_m)
        suffix = "start" if start is not None else "radius"
    if start_pose is None:
        start_pose = np.array(base.start_pose)
        if robot_radius_m is not None:
            problem = _start_problem(costmap, float(start_pose[0]), float(start_pose[1]))
            if problem is not None:
                raise ConfigurationError(
                    f"--robot-radius {robot_radius_m}: scenario {base.name}: {problem}"
                )
    mission = replace(
        base, name=f"{base.name}+{suffix}", costmap=costmap, start_pose=start_pose, goals=goals
    )
    return _connected(mission, goals_path, goal, start, keep_time_limit=True)


def _from_map(
    path: Path,
    goals_path: str | Path | None,
    goal: str | None,
    start: str | None,
    robot_radius_m: float | None,
) -> Scenario:
    """Return the mission on a ROS map or a scenario-format map file."""
    if goals_path is None and goal is None:
        raise _no_goals(path)
    map_start: Callable[[], FloatArray] | None = None
    if path.suffix.lower() in _ROS_SUFFIXES:
        costmap = costmap_of_grid(load_ros_map(path), robot_radius_m)
    elif path.suffix.lower() == ".toml":
        doc = read_toml(path, _MAP_KIND)
        spec = validate(MapFile, doc)
        table = spec.map
        if robot_radius_m is not None:
            table = table.model_copy(
                update={
                    "robot_radius_m": robot_radius_m,
                    "inflation_radius_m": max(
                        table.inflation_radius_m, robot_radius_m + _INFLATION_GAP_M
                    ),
                }
            )
        costmap = _costmap(doc, table)
        if spec.start is not None:
            map_start = functools.partial(_start, doc, spec.start, costmap)
    else:
        raise ConfigurationError(
            f"--map {path}: expected a ROS map .yaml or a scenario-format .toml file, got "
            f"{path.suffix or 'no suffix'!r}"
        )
    start_pose = _start_option(start, costmap)
    found = _goals_of(goals_path, goal, costmap)
    if found is None:
        raise _no_goals(path)
    goals, file_start, suffix = found
    start_pose = start_pose if start_pose is not None else file_start
    if start_pose is None and map_start is not None:
        start_pose = map_start()
    if start_pose is None:
        raise ConfigurationError(
            f"--map {path}: the map has no start pose; give --start X,Y,YAW_DEG"
            + (" or a [start] table in the goals file" if goals_path is not None else "")
        )
    mission = Scenario(
        name=f"{path.stem}+{suffix}",
        costmap=costmap,
        start_pose=start_pose,
        goals=goals,
        time_limit_s=MAX_TIME_LIMIT_S,
        nominal_travel_time_s=1.0,
        description=f"mission on the map {path}",
        jitter_m=0.0,
        source=str(path),
    )
    return _connected(mission, goals_path, goal, start, keep_time_limit=False)


def costmap_of_grid(grid: OccupancyGrid, robot_radius_m: float | None = None) -> Costmap:
    """Return the costmap of a map's grid (a ROS map file, ROS 2's ``/map``).

    The robot radius defaults to a scenario's ``[map]`` default; the inflation radius
    keeps at least the default gap beyond it.
    """
    radius = _DEFAULT_MAP.robot_radius_m if robot_radius_m is None else robot_radius_m
    return Costmap(
        grid,
        inflation_radius_m=max(_DEFAULT_MAP.inflation_radius_m, radius + _INFLATION_GAP_M),
        robot_radius_m=radius,
    )


def _connected(
    mission: Scenario,
    goals_path: str | Path | None,
    goal: str | None,
    start: str | None,
    *,
    keep_time_limit: bool,
) -> Scenario:
    """Check that every goal is reachable and estimate the travel time (and time limit)."""

    def error(i: int, message: str) -> ConfigurationError:
        if goals_path is not None:
            doc = read_toml(goals_path, _GOALS_KIND)
            return doc.error(("goals", i, "x_m"), message)
        if goal is not None:
            return ConfigurationError(f"--goal {goal}: {message}")
        if start is not None:
            return ConfigurationError(f"--start {start}: {message}")
        return ConfigurationError(f"mission {mission.name}: {message}")

    planner = _check_connected(mission, error)
    nominal = mission.estimate_travel_time_s(planner=planner)
    time_limit = mission.time_limit_s
    if not keep_time_limit:
        time_limit = min(MAX_TIME_LIMIT_S, max(MIN_TIME_LIMIT_S, _TIME_LIMIT_FACTOR * nominal))
    return replace(mission, nominal_travel_time_s=nominal, time_limit_s=time_limit)


def _no_goals(path: Path) -> ConfigurationError:
    """Return the error for a map without goals."""
    return ConfigurationError(
        f"--map {path}: a map has no goals; give --goal X,Y[,YAW_DEG] or --goals FILE"
    )


def _goals_of(
    goals_path: str | Path | None, goal: str | None, costmap: Costmap
) -> tuple[tuple[Goal, ...], FloatArray | None, str] | None:
    """Return the goals of ``--goals`` or ``--goal``, the file's start and a name suffix."""
    if goals_path is not None:
        goals, start = load_goals(goals_path, costmap)
        return goals, start, Path(goals_path).stem
    if goal is not None:
        return (_goal_option(goal, costmap),), None, "goal"
    return None


def _with_radius(costmap: Costmap, robot_radius_m: float) -> Costmap:
    """Return the costmap of the same grid with another robot radius."""
    return Costmap(
        costmap.grid,
        inflation_radius_m=max(costmap.inflation_radius_m, robot_radius_m + _INFLATION_GAP_M),
        robot_radius_m=robot_radius_m,
        cost_scaling_1_m=costmap.cost_scaling_1_m,
        interpolation=costmap.interpolation,
    )


def _start_option(text: str | None, costmap: Costmap) -> FloatArray | None:
    """Return the pose of ``--start`` (in free space), or None without one."""
    if text is None:
        return None
    x, y, yaw = parse_pose(text, "--start")
    problem = _start_problem(costmap, x, y)
    if problem is not None:
        raise ConfigurationError(f"--start {text}: {problem}")
    return np.array([x, y, 0.0 if yaw is None else yaw])


def _goal_option(text: str, costmap: Costmap) -> Goal:
    """Return the goal of ``--goal`` (in free space, stopping, default tolerances)."""
    x, y, yaw = parse_pose(text, "--goal")
    problem = _goal_problem(costmap, x, y)
    if problem is not None:
        raise ConfigurationError(f"--goal {text}: {problem}")
    defaults = GoalDefaults()
    return Goal(x, y, yaw, defaults.xy_tolerance_m, math.radians(defaults.yaw_tolerance_deg), True)


def _check_own_goals(
    goals: tuple[Goal, ...], costmap: Costmap, robot_radius_m: float | None
) -> None:
    """Check a scenario's own goals against a costmap of another robot radius."""
    if robot_radius_m is None:
        return
    for goal in goals:
        problem = _goal_problem(costmap, goal.x_m, goal.y_m)
        if problem is not None:
            raise ConfigurationError(f"--robot-radius {robot_radius_m}: {problem}")
