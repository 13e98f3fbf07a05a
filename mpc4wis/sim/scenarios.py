"""Scenarios: a map, a start pose and a sequence of goals, read from TOML files.

The four scenarios of the paper ship with the package (``mpc4wis/scenarios/*.toml``):
``rectangle``, ``figure-x``, ``figure-8`` and ``maze``. :func:`load_scenario` takes one of
those names or the path of a user's file in the same format::

    name = "my-room"
    description = "optional text"
    time_limit_s = 120.0             # the run is abandoned after this time
    nominal_travel_time_s = 40.0     # optional; estimated from the paths when missing
    jitter_m = 0.08                  # optional; largest seeded goal displacement per run

    [map]
    resolution_m = 0.05
    bounds_m = [-1.5, -1.5, 7.5, 5.0]   # x_min, y_min, x_max, y_max
    border_m = 0.1                      # optional wall along the bounds
    robot_radius_m = 0.3                # optional (costmap lethal radius)
    inflation_radius_m = 0.55           # optional (cost reaches 0 here)
    rectangles = [[1.0, 1.0, 5.0, 2.5]] # optional boxes [x_min, y_min, x_max, y_max]
    circles = [[3.0, 2.0, 0.4]]         # optional discs [x, y, radius]
    walls = [[0.0, 2.5, 10.0, 2.5]]     # optional segments [x0, y0, x1, y1] ...
    wall_thickness_m = 0.2              # ... this thick
    # or an ASCII map instead of bounds_m: rows = ["#####", "#...#", ...] (first row on top,
    # '#' occupied) with origin_m = [x, y] of its lower-left corner

    [start]
    x_m = 0.0
    y_m = 0.0
    yaw_deg = 0.0

    [goal_defaults]                     # optional
    xy_tolerance_m = 0.25
    yaw_tolerance_deg = 20.0

    [[goals]]
    x_m = 6.0
    y_m = 0.0
    yaw_deg = "none"                    # "none" (free heading) or a number; default "none"
    stop = false                        # optional; the last goal always stops

Angles are in degrees in the file and in radians in :class:`Scenario`. Any mistake raises
:class:`~mpc4wis.errors.ConfigurationError` naming the file, the key and its line.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mpc4wis.errors import ConfigurationError, InfeasibleProblemError
from mpc4wis.geometry import FloatArray, wrap_angle
from mpc4wis.planning.costmap import Costmap, OccupancyGrid
from mpc4wis.planning.interfaces import Goal
from mpc4wis.schema import (
    Document,
    GoalsFile,
    MapTable,
    ScenarioFile,
    StartTable,
    parse_toml,
    read_toml,
    validate,
)

if TYPE_CHECKING:
    from mpc4wis.planning.global_planner import GlobalPlanner

__all__ = [
    "SCENARIO_NAMES",
    "Scenario",
    "estimate_travel_time_s",
    "load_scenario",
    "parse_scenario",
    "scenario_path",
]


#: The scenarios shipped with the package (files ``mpc4wis/scenarios/<name>.toml``).
SCENARIO_NAMES: tuple[str, ...] = ("rectangle", "figure-x", "figure-8", "maze")

_SAME_POSITION_M = 1e-6


@dataclass(frozen=True, eq=False)
class Scenario:
    """A map, a start pose and the goals the robot must reach in order.

    Attributes
    ----------
    name
        The scenario's name.
    costmap
        The inflated costmap of the map.
    start_pose
        (3,) start pose ``(x, y, yaw)`` in [m, m, rad].
    goals
        The goals, in order; the last one has ``stop=True``.
    time_limit_s
        Simulated time in [s] after which a run is abandoned.
    nominal_travel_time_s
        Time in [s] a good planner needs (about the paper's simulated travel times).
    description
        Free text from the file.
    jitter_m
        Largest displacement in [m] that :meth:`jittered` applies to a goal.
    source
        The file the scenario was read from ("" when built in code).
    """

    name: str
    costmap: Costmap
    start_pose: FloatArray
    goals: tuple[Goal, ...]
    time_limit_s: float
    nominal_travel_time_s: float
    description: str = ""
    jitter_m: float = 0.08
    source: str = ""
    _jitter_margin_m: float = field(default=0.05, repr=False)

    def __post_init__(self) -> None:
        pose = np.array(self.start_pose, dtype=np.float64)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ConfigurationError(
                f"start_pose: expected (x, y, yaw) finite, got {self.start_pose!r}"
            )
        pose.setflags(write=False)
        object.__setattr__(self, "start_pose", pose)
        goals = tuple(self.goals)
        if not goals:
            raise ConfigurationError("goals: a scenario needs at least one goal; add [[goals]]")
        if not goals[-1].stop:
            goals = (*goals[:-1], replace(goals[-1], stop=True))
        object.__setattr__(self, "goals", goals)
        for key in ("time_limit_s", "nominal_travel_time_s"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ConfigurationError(f"{key}: must be a positive number of seconds")

    @property
    def goal_positions_m(self) -> FloatArray:
        """(K, 2) goal positions in [m]."""
        return np.array([[g.x_m, g.y_m] for g in self.goals], dtype=np.float64)

    @property
    def shipped(self) -> bool:
        """True when the scenario is one of :data:`SCENARIO_NAMES`, read from its own file."""
        return self.name in SCENARIO_NAMES and self.source == str(scenario_path(self.name))

    def jittered(self, rng: np.random.Generator) -> Scenario:
        """Return a copy whose goals are moved by up to ``jitter_m`` (seeded by ``rng``).

        Each goal moves in a random direction by between half and all of ``jitter_m``;
        a displacement that would bring the goal closer than the robot radius plus a small
        margin to an obstacle is redrawn (the goal stays put after 20 failed draws).
        Consecutive goals at the same position (an in-place rotation) move together. The
        start pose and the headings are unchanged.
        """
        if self.jitter_m <= 0:
            return self
        costmap = self.costmap
        need = costmap.robot_radius_m + self._jitter_margin_m
        goals: list[Goal] = []
        offset = np.zeros(2)
        previous: Goal | None = None
        for goal in self.goals:
            same = (
                previous is not None
                and math.hypot(goal.x_m - previous.x_m, goal.y_m - previous.y_m)
                <= _SAME_POSITION_M
            )
            if not same:
                offset = np.zeros(2)
                base_clearance = float(costmap.clearance_at(goal.xy, "bilinear"))
                for _ in range(20):
                    angle = rng.uniform(-math.pi, math.pi)
                    radius = rng.uniform(0.5, 1.0) * self.jitter_m
                    trial = radius * np.array([math.cos(angle), math.sin(angle)])
                    clearance = float(costmap.clearance_at(goal.xy + trial, "bilinear"))
                    if clearance >= min(need, base_clearance):
                        offset = trial
                        break
            previous = goal
            goals.append(
                replace(goal, x_m=goal.x_m + float(offset[0]), y_m=goal.y_m + float(offset[1]))
            )
        return replace(self, goals=tuple(goals))

    def nominal_path(self, planner: GlobalPlanner | None = None) -> FloatArray:
        """Return the (M, 2) global-planner path from the start through every goal."""
        from mpc4wis.planning.global_planner import GlobalPlanner

        planner = planner or GlobalPlanner(self.costmap)
        points = [self.start_pose[:2], *(g.xy for g in self.goals)]
        pieces = [planner.plan(a, b) for a, b in itertools.pairwise(points)]
        return np.vstack([pieces[0], *(p[1:] for p in pieces[1:])])

    def estimate_travel_time_s(
        self,
        max_speed_m_s: float = 0.5,
        max_yaw_rate_rad_s: float = 1.0,
        max_accel_m_s2: float = 1.0,
        planner: GlobalPlanner | None = None,
    ) -> float:
        """Estimate a good planner's travel time in [s]; see :func:`estimate_travel_time_s`."""
        return estimate_travel_time_s(
            self, max_speed_m_s, max_yaw_rate_rad_s, max_accel_m_s2, planner=planner
        )


def estimate_travel_time_s(
    scenario: Scenario,
    max_speed_m_s: float = 0.5,
    max_yaw_rate_rad_s: float = 1.0,
    max_accel_m_s2: float = 1.0,
    planner: GlobalPlanner | None = None,
) -> float:
    """Estimate the time a good planner needs for a scenario.

    The estimate is the length of the global-planner path through all goals at
    ``max_speed_m_s``, plus ``(1 - cos Δ) v / a`` for every change Δ of travel direction at a
    goal (a reversal costs a full stop and restart), ``v / a`` for every stop, and
    ``|Δyaw| / max_yaw_rate_rad_s`` for every in-place rotation (consecutive goals at one
    position with different headings).
    """
    from mpc4wis.planning.global_planner import GlobalPlanner

    planner = planner or GlobalPlanner(scenario.costmap)
    v, a = max_speed_m_s, max_accel_m_s2
    total = 0.0
    position = scenario.start_pose[:2].copy()
    yaw = float(scenario.start_pose[2])
    heading: FloatArray | None = None
    for goal in scenario.goals:
        delta = goal.xy - position
        if float(np.linalg.norm(delta)) <= 1e-3:
            if goal.yaw_rad is not None:
                total += abs(wrap_angle(goal.yaw_rad - yaw)) / max_yaw_rate_rad_s
        else:
            path = planner.plan(position, goal.xy)
            steps = np.diff(path, axis=0)
            total += float(np.linalg.norm(steps, axis=1).sum()) / v
            first = steps[0] / max(float(np.linalg.norm(steps[0])), 1e-12)
            if heading is not None:
                total += (1.0 - float(heading @ first)) * v / a
            last = steps[-1] / max(float(np.linalg.norm(steps[-1])), 1e-12)
            heading = last
        if goal.stop:
            total += v / a
            heading = None
        if goal.yaw_rad is not None:
            yaw = goal.yaw_rad
        position = goal.xy
    return total


# -- file handling ----------------------------------------------------------------------------
def scenario_path(name: str) -> Path:
    """Return the file of a shipped scenario; unknown names list the valid ones."""
    if name not in SCENARIO_NAMES:
        raise ConfigurationError(
            f"scenario: unknown scenario {name!r}; choose one of {', '.join(SCENARIO_NAMES)} "
            "or pass the path of a .toml scenario file"
        )
    ref = resources.files("mpc4wis").joinpath("scenarios", f"{name}.toml")
    return Path(str(ref))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a shipped scenario by name or a user's scenario file by path.

    Parameters
    ----------
    name_or_path
        One of :data:`SCENARIO_NAMES`, or the path of a TOML file in the format described
        in this module's docstring.

    Raises
    ------
    ConfigurationError
        For an unknown name (listing the valid ones), a missing or unreadable file, invalid
        TOML (with its line and column) or a wrong key (with its name and line).
    """
    if isinstance(name_or_path, str) and name_or_path in SCENARIO_NAMES:
        path = scenario_path(name_or_path)
    else:
        path = Path(name_or_path)
        looks_like_file = isinstance(name_or_path, Path) or any(
            c in str(name_or_path) for c in "/\\."
        )
        if not looks_like_file:
            scenario_path(str(name_or_path))  # raises with the valid names
        if not path.is_file():
            raise ConfigurationError(
                f"scenario: no scenario file at {str(path)!r} and no shipped scenario of that "
                f"name; choose one of {', '.join(SCENARIO_NAMES)} or give an existing .toml file"
            )
    document = read_toml(path, _KIND)
    return parse_scenario(document.text, source=document.source)


def parse_scenario(text: str, source: str = "<scenario>") -> Scenario:
    """Build a :class:`Scenario` from the text of a scenario file.

    Scenarios are immutable, so the result is cached by text and source: loading the same
    file for many runs builds its costmap and checks its goals once.
    """
    return _parse_cached(text, source)


_KIND = "scenario file"


@functools.lru_cache(maxsize=16)
def _parse_cached(text: str, source: str) -> Scenario:
    document = parse_toml(text, source, _KIND)
    return _build(document, validate(ScenarioFile, document))


def _build(doc: Document, spec: ScenarioFile) -> Scenario:
    """Build the scenario of a checked file; what needs the map is checked here."""
    costmap = _costmap(doc, spec.map)
    start = _start(doc, spec.start, costmap)
    goals = _goals(doc, spec, costmap)
    scenario = Scenario(
        name=spec.name or Path(doc.source).stem,
        costmap=costmap,
        start_pose=start,
        goals=goals,
        time_limit_s=spec.time_limit_s,
        nominal_travel_time_s=1.0,
        description=spec.description,
        jitter_m=spec.jitter_m,
        source=doc.source,
    )
    planner = _check_connected(scenario, lambda i, m: doc.error(("goals", i, "x_m"), m))
    nominal = spec.nominal_travel_time_s
    if nominal is None:
        nominal = scenario.estimate_travel_time_s(planner=planner)
    return replace(scenario, nominal_travel_time_s=nominal)


def _check_connected(
    scenario: Scenario, error: Callable[[int, str], ConfigurationError]
) -> GlobalPlanner:
    """Plan from the start through every goal; a goal that cannot be reached is an error.

    ``error(i, message)`` makes the error for goal ``i`` (naming where the goal came from).
    """
    from mpc4wis.planning.global_planner import GlobalPlanner

    planner = GlobalPlanner(scenario.costmap)
    previous = scenario.start_pose[:2]
    for i, goal in enumerate(scenario.goals):
        try:
            planner.plan(previous, goal.xy)
        except InfeasibleProblemError as exc:
            raise error(
                i,
                f"goal ({goal.x_m}, {goal.y_m}) is not connected to the "
                f"{'start' if i == 0 else 'previous goal'} through free space ({exc}); "
                "open a passage or move the goal",
            ) from exc
        previous = goal.xy
    return planner


def _costmap(doc: Document, spec: MapTable) -> Costmap:
    """Build the costmap from ``[map]``."""
    given = spec.model_fields_set
    if spec.rows is not None:
        for key, message in (
            ("bounds_m", "give either rows (ASCII map) or bounds_m, not both"),
            ("border_m", "border_m belongs to a bounds_m map; draw the border into the rows"),
        ):
            if key in given:
                raise doc.error(("map", key if key == "border_m" else "rows"), message)
        try:
            grid = OccupancyGrid.from_rows(
                spec.rows, spec.resolution_m, spec.origin_m or (0.0, 0.0)
            )
        except ConfigurationError as exc:
            raise doc.error(("map", "rows"), str(exc)) from exc
    else:
        if spec.origin_m is not None:
            raise doc.error(
                ("map", "origin_m"), "origin_m belongs to an ASCII map (rows); use bounds_m"
            )
        if spec.bounds_m is None:
            raise doc.error(
                ("map",), "missing; add bounds_m = [x_min, y_min, x_max, y_max] (or rows)"
            )
        try:
            grid = OccupancyGrid.empty(
                list(spec.bounds_m), spec.resolution_m, spec.border_m or 0.0
            )
        except ConfigurationError as exc:
            raise doc.error(("map", "bounds_m"), str(exc)) from exc
    steps: list[tuple[str, Callable[[OccupancyGrid], OccupancyGrid]]] = [
        ("rectangles", lambda g: g.with_rectangles([list(r) for r in spec.rectangles])),
        ("circles", lambda g: g.with_circles([list(c) for c in spec.circles])),
        ("walls", lambda g: g.with_walls([list(w) for w in spec.walls], spec.wall_thickness_m)),
    ]
    for key, build in steps:
        if getattr(spec, key):
            try:
                grid = build(grid)
            except ConfigurationError as exc:
                raise doc.error(("map", key), str(exc)) from exc
    try:
        return Costmap(
            grid, inflation_radius_m=spec.inflation_radius_m, robot_radius_m=spec.robot_radius_m
        )
    except ConfigurationError as exc:
        raise doc.error(("map", "inflation_radius_m"), str(exc)) from exc


def _start_problem(costmap: Costmap, x: float, y: float) -> str | None:
    """Return why a start at ``(x, y)`` is not in free space, or None when it is."""
    if bool(costmap.collides(np.array([x, y]), costmap.robot_radius_m)):
        return (
            f"the start ({x}, {y}) is closer than robot_radius_m = {costmap.robot_radius_m} m "
            "to an obstacle or outside the map; move it into free space"
        )
    return None


def _goal_problem(costmap: Costmap, x: float, y: float) -> str | None:
    """Return why a goal at ``(x, y)`` is not in free space, or None when it is."""
    if not bool(costmap.is_free(np.array([x, y]))):
        return (
            f"goal ({x}, {y}) is closer than robot_radius_m = {costmap.robot_radius_m} m "
            "to an obstacle or outside the map; move it into free space"
        )
    return None


def _start(doc: Document, spec: StartTable, costmap: Costmap) -> FloatArray:
    """Return the start pose of ``[start]`` (in free space)."""
    x, y = spec.x_m, spec.y_m
    problem = _start_problem(costmap, x, y)
    if problem is not None:
        raise doc.error(("start", "x_m"), problem)
    return np.array([x, y, wrap_angle(math.radians(spec.yaw_deg))])


def _goals(doc: Document, spec: ScenarioFile | GoalsFile, costmap: Costmap) -> tuple[Goal, ...]:
    """Return the goals of ``[[goals]]`` (each in free space)."""
    defaults = spec.goal_defaults
    goals: list[Goal] = []
    for i, item in enumerate(spec.goals):
        x, y = item.x_m, item.y_m
        problem = _goal_problem(costmap, x, y)
        if problem is not None:
            raise doc.error(("goals", i, "x_m"), problem)
        yaw = None if item.yaw_deg is None else wrap_angle(math.radians(item.yaw_deg))
        tol = defaults.xy_tolerance_m if item.xy_tolerance_m is None else item.xy_tolerance_m
        yaw_tol = (
            defaults.yaw_tolerance_deg
            if item.yaw_tolerance_deg is None
            else item.yaw_tolerance_deg
        )
        goals.append(Goal(x, y, yaw, tol, math.radians(yaw_tol), item.stop))
    return tuple(goals)
