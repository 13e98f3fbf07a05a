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
import re
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mpc4wis.errors import ConfigurationError, InfeasibleProblemError
from mpc4wis.geometry import FloatArray, wrap_angle
from mpc4wis.planning.costmap import Costmap, OccupancyGrid
from mpc4wis.planning.interfaces import Goal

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
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigurationError(f"scenario file {path}: cannot be read ({exc})") from exc
    return parse_scenario(text, source=str(path))


def parse_scenario(text: str, source: str = "<scenario>") -> Scenario:
    """Build a :class:`Scenario` from the text of a scenario file.

    Scenarios are immutable, so the result is cached by text and source: loading the same
    file for many runs builds its costmap and checks its goals once.
    """
    return _parse_cached(text, source)


@functools.lru_cache(maxsize=16)
def _parse_cached(text: str, source: str) -> Scenario:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigurationError(
            f"scenario file {source}: not valid TOML: {exc}; fix the syntax there"
        ) from exc
    return _Parser(text, source).scenario(data)


_HEADER = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_\-.\" ]+?)\s*\]\]?\s*$")


def _code_of(line: str) -> str:
    """Return ``line`` without its comment and with the insides of strings blanked."""
    out: list[str] = []
    quote: str | None = None
    for ch in line:
        if quote is not None:
            if ch == quote:
                quote = None
                out.append(ch)
            else:
                out.append("_")
        elif ch in "\"'":
            quote = ch
            out.append(ch)
        elif ch == "#":
            break
        else:
            out.append(ch)
    return "".join(out)


class _Parser:
    """Turns parsed TOML into a Scenario; every error names the key and its line."""

    def __init__(self, text: str, source: str) -> None:
        self.lines = text.splitlines()
        self.source = source

    # -- locating keys in the text -----------------------------------------------------------
    def line_of(self, table: str | None, index: int | None, key: str | None) -> int | None:
        """Return the 1-based line of ``key`` in ``[table]`` (or the ``index``-th one).

        Without ``key`` (or when the key is absent) the line of the table's header; None
        when neither is found. Comments, strings and multi-line arrays are skipped.
        """
        current: str | None = None
        count = -1
        header_line: int | None = None
        depth = 0  # bracket depth of a multi-line value
        key_pattern = None if key is None else re.compile(rf"^\s*\"?{re.escape(key)}\"?\s*=")
        for number, raw in enumerate(self.lines, start=1):
            code = _code_of(raw)
            if depth == 0:
                header = _HEADER.match(code)
                if header:
                    name = header.group(2).replace('"', "").replace(" ", "")
                    if name == table:
                        count += 1
                    current = name
                    if current == table and (index is None or count == index):
                        header_line = number
                        if key is None:
                            return number
                    continue
                in_table = current == table and (index is None or count == index)
                if in_table and key_pattern is not None and key_pattern.match(code):
                    return number
            depth = max(
                0, depth + code.count("[") + code.count("{") - code.count("]") - code.count("}")
            )
        return header_line

    def fail(
        self,
        message: str,
        table: str | None = None,
        index: int | None = None,
        key: str | None = None,
    ) -> ConfigurationError:
        """Return an error naming the file, the key path and its line."""
        where = ".".join(
            part
            for part in (
                f"{table}[{index}]" if index is not None else table,
                key,
            )
            if part
        )
        line = self.line_of(table, index, key)
        if line is None and key is not None:
            line = self.line_of(table, index, None)
        at = f", line {line}" if line is not None else ""
        return ConfigurationError(f"scenario file {self.source}{at}: {where or 'file'}: {message}")

    # -- typed getters -------------------------------------------------------------------------
    def number(
        self,
        data: Mapping[str, Any],
        key: str,
        table: str | None,
        index: int | None = None,
        default: float | None = None,
        positive: bool = False,
        minimum: float | None = None,
    ) -> float:
        """Return ``data[key]`` as a finite float (``default`` when absent and given)."""
        if key not in data:
            if default is not None:
                return default
            raise self.fail(f"missing; add `{key} = <number>`", table, index, key)
        value = data[key]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(f"expected a number, got {value!r}", table, index, key)
        value = float(value)
        if not math.isfinite(value):
            raise self.fail(f"must be finite, got {value!r}", table, index, key)
        if positive and value <= 0:
            raise self.fail(f"must be positive, got {value!r}", table, index, key)
        if minimum is not None and value < minimum:
            raise self.fail(f"must be >= {minimum}, got {value!r}", table, index, key)
        return value

    def numbers(
        self,
        data: Mapping[str, Any],
        key: str,
        table: str,
        length: int,
    ) -> list[list[float]]:
        """Return ``data[key]``, a list of ``length``-number lists."""
        value = data.get(key, [])
        if not isinstance(value, list):
            raise self.fail(f"expected a list of [{length} numbers] lists", table, None, key)
        out: list[list[float]] = []
        for k, item in enumerate(value):
            ok = (
                isinstance(item, list)
                and len(item) == length
                and all(isinstance(v, int | float) and not isinstance(v, bool) for v in item)
                and all(math.isfinite(float(v)) for v in item)
            )
            if not ok:
                raise self.fail(
                    f"item {k} must be a list of {length} finite numbers, got {item!r}",
                    table,
                    None,
                    key,
                )
            out.append([float(v) for v in item])
        return out

    def table(self, data: Mapping[str, Any], key: str, required: bool = True) -> dict[str, Any]:
        """Return the sub-table ``[key]``."""
        value = data.get(key)
        if value is None:
            if required:
                raise self.fail(f"missing table; add a [{key}] section", None, None, key)
            return {}
        if not isinstance(value, dict):
            raise self.fail(f"expected a table [{key}], got {value!r}", None, None, key)
        return value

    def check_keys(
        self,
        data: Mapping[str, Any],
        allowed: Sequence[str],
        table: str | None,
        index: int | None = None,
    ) -> None:
        """Refuse keys that are not in ``allowed`` (typos)."""
        for key in data:
            if key not in allowed:
                raise self.fail(
                    f"unknown key; allowed keys are {', '.join(allowed)}", table, index, key
                )

    # -- the scenario --------------------------------------------------------------------------
    def scenario(self, data: Mapping[str, Any]) -> Scenario:
        """Validate ``data`` and build the scenario."""
        top = (
            "name",
            "description",
            "time_limit_s",
            "nominal_travel_time_s",
            "jitter_m",
            "map",
            "start",
            "goal_defaults",
            "goals",
        )
        self.check_keys(data, top, None)
        name = data.get("name", Path(self.source).stem)
        if not isinstance(name, str) or not name:
            raise self.fail(f"expected a non-empty string, got {name!r}", None, None, "name")
        description = data.get("description", "")
        if not isinstance(description, str):
            raise self.fail("expected a string", None, None, "description")
        time_limit = self.number(data, "time_limit_s", None, positive=True)
        jitter = self.number(data, "jitter_m", None, default=0.08, minimum=0.0)
        costmap = self.costmap(self.table(data, "map"))
        start = self.start(self.table(data, "start"), costmap)
        defaults = self.table(data, "goal_defaults", required=False)
        self.check_keys(defaults, ("xy_tolerance_m", "yaw_tolerance_deg"), "goal_defaults")
        xy_tol = self.number(
            defaults, "xy_tolerance_m", "goal_defaults", default=0.25, positive=True
        )
        yaw_tol = self.number(
            defaults, "yaw_tolerance_deg", "goal_defaults", default=20.0, positive=True
        )
        goals = self.goals(data, costmap, xy_tol, yaw_tol)
        scenario = Scenario(
            name=name,
            costmap=costmap,
            start_pose=start,
            goals=goals,
            time_limit_s=time_limit,
            nominal_travel_time_s=1.0,
            description=description,
            jitter_m=jitter,
            source=self.source,
        )
        planner = self.check_connected(scenario)
        if "nominal_travel_time_s" in data:
            nominal = self.number(data, "nominal_travel_time_s", None, positive=True)
        else:
            nominal = scenario.estimate_travel_time_s(planner=planner)
        return replace(scenario, nominal_travel_time_s=nominal)

    def check_connected(self, scenario: Scenario) -> GlobalPlanner:
        """Plan from the start through every goal; a goal that cannot be reached is an error."""
        from mpc4wis.planning.global_planner import GlobalPlanner

        planner = GlobalPlanner(scenario.costmap)
        previous = scenario.start_pose[:2]
        for i, goal in enumerate(scenario.goals):
            try:
                planner.plan(previous, goal.xy)
            except InfeasibleProblemError as exc:
                raise self.fail(
                    f"goal ({goal.x_m}, {goal.y_m}) is not connected to the "
                    f"{'start' if i == 0 else 'previous goal'} through free space ({exc}); "
                    "open a passage or move the goal",
                    "goals",
                    i,
                    "x_m",
                ) from exc
            previous = goal.xy
        return planner

    def costmap(self, table: Mapping[str, Any]) -> Costmap:
        """Build the costmap from ``[map]``."""
        allowed = (
            "resolution_m",
            "bounds_m",
            "border_m",
            "robot_radius_m",
            "inflation_radius_m",
            "rectangles",
            "circles",
            "walls",
            "wall_thickness_m",
            "rows",
            "origin_m",
        )
        self.check_keys(table, allowed, "map")
        res = self.number(table, "resolution_m", "map", default=0.05, positive=True)
        if res > 0.5:
            raise self.fail(f"{res} m is too coarse; use 0.02-0.1 m", "map", None, "resolution_m")
        if "rows" in table:
            if "bounds_m" in table:
                raise self.fail(
                    "give either rows (ASCII map) or bounds_m, not both", "map", None, "rows"
                )
            if "border_m" in table:
                raise self.fail(
                    "border_m belongs to a bounds_m map; draw the border into the rows",
                    "map",
                    None,
                    "border_m",
                )
            rows = table["rows"]
            if not isinstance(rows, list) or not all(isinstance(r, str) for r in rows):
                raise self.fail("expected a list of strings ('#' = occupied)", "map", None, "rows")
            origin = self.numbers(
                {"origin_m": [table.get("origin_m", [0.0, 0.0])]}, "origin_m", "map", 2
            )[0]
            try:
                grid = OccupancyGrid.from_rows(rows, res, origin)
            except ConfigurationError as exc:
                raise self.fail(str(exc), "map", None, "rows") from exc
        else:
            if "origin_m" in table:
                raise self.fail(
                    "origin_m belongs to an ASCII map (rows); use bounds_m",
                    "map",
                    None,
                    "origin_m",
                )
            bounds = table.get("bounds_m")
            ok = (
                isinstance(bounds, list)
                and len(bounds) == 4
                and all(isinstance(b, int | float) and not isinstance(b, bool) for b in bounds)
            )
            if not ok:
                raise self.fail(
                    f"expected [x_min, y_min, x_max, y_max], got {bounds!r}",
                    "map",
                    None,
                    "bounds_m" if "bounds_m" in table else None,
                )
            assert isinstance(bounds, list)
            border = self.number(table, "border_m", "map", default=0.0, minimum=0.0)
            try:
                grid = OccupancyGrid.empty([float(b) for b in bounds], res, border)
            except ConfigurationError as exc:
                raise self.fail(str(exc), "map", None, "bounds_m") from exc
        thickness = self.number(table, "wall_thickness_m", "map", default=0.2, positive=True)
        steps: list[tuple[str, Callable[[OccupancyGrid, list[list[float]]], OccupancyGrid]]] = [
            ("rectangles", lambda g, v: g.with_rectangles(v)),
            ("circles", lambda g, v: g.with_circles(v)),
            ("walls", lambda g, v: g.with_walls(v, thickness)),
        ]
        lengths = {"rectangles": 4, "circles": 3, "walls": 4}
        for key, build in steps:
            values = self.numbers(table, key, "map", lengths[key])
            if values:
                try:
                    grid = build(grid, values)
                except ConfigurationError as exc:
                    raise self.fail(str(exc), "map", None, key) from exc
        robot_radius = self.number(table, "robot_radius_m", "map", default=0.3, minimum=0.0)
        inflation = self.number(table, "inflation_radius_m", "map", default=0.55, positive=True)
        try:
            return Costmap(grid, inflation_radius_m=inflation, robot_radius_m=robot_radius)
        except ConfigurationError as exc:
            raise self.fail(str(exc), "map", None, "inflation_radius_m") from exc

    def start(self, table: Mapping[str, Any], costmap: Costmap) -> FloatArray:
        """Return the start pose from ``[start]``."""
        self.check_keys(table, ("x_m", "y_m", "yaw_deg"), "start")
        x = self.number(table, "x_m", "start")
        y = self.number(table, "y_m", "start")
        yaw = math.radians(self.number(table, "yaw_deg", "start", default=0.0))
        if bool(costmap.collides(np.array([x, y]), costmap.robot_radius_m)):
            raise self.fail(
                f"the start ({x}, {y}) is closer than robot_radius_m = {costmap.robot_radius_m} m "
                "to an obstacle or outside the map; move it into free space",
                "start",
                None,
                "x_m",
            )
        return np.array([x, y, wrap_angle(yaw)])

    def goals(
        self, data: Mapping[str, Any], costmap: Costmap, xy_tol: float, yaw_tol_deg: float
    ) -> tuple[Goal, ...]:
        """Return the goals from ``[[goals]]``."""
        raw = data.get("goals")
        if not isinstance(raw, list) or not raw:
            raise self.fail(
                "missing; add at least one [[goals]] table with x_m and y_m",
                None,
                None,
                "goals" if "goals" in data else None,
            )
        allowed = ("x_m", "y_m", "yaw_deg", "xy_tolerance_m", "yaw_tolerance_deg", "stop")
        goals: list[Goal] = []
        for i, item in enumerate(raw):
            if not isinstance(item, dict):
                raise self.fail(f"expected a table, got {item!r}", "goals", i, None)
            self.check_keys(item, allowed, "goals", i)
            x = self.number(item, "x_m", "goals", i)
            y = self.number(item, "y_m", "goals", i)
            yaw_value = item.get("yaw_deg", "none")
            yaw: float | None
            if isinstance(yaw_value, str):
                if yaw_value.strip().lower() not in ("none", "free"):
                    raise self.fail(
                        f'expected a number or "none" (free heading), got {yaw_value!r}',
                        "goals",
                        i,
                        "yaw_deg",
                    )
                yaw = None
            else:
                yaw = wrap_angle(math.radians(self.number(item, "yaw_deg", "goals", i)))
            tol = self.number(item, "xy_tolerance_m", "goals", i, default=xy_tol, positive=True)
            yaw_tol = self.number(
                item, "yaw_tolerance_deg", "goals", i, default=yaw_tol_deg, positive=True
            )
            stop = item.get("stop", False)
            if not isinstance(stop, bool):
                raise self.fail(f"expected true or false, got {stop!r}", "goals", i, "stop")
            if not bool(costmap.is_free(np.array([x, y]))):
                raise self.fail(
                    f"goal ({x}, {y}) is closer than robot_radius_m = {costmap.robot_radius_m} m "
                    "to an obstacle or outside the map; move it into free space",
                    "goals",
                    i,
                    "x_m",
                )
            goals.append(Goal(x, y, yaw, tol, math.radians(yaw_tol), stop))
        return tuple(goals)
