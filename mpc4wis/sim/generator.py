"""Seeded generators of courses (scenario files) and robots for robustness sweeps.

A sweep runs many robots over many courses. :func:`generate_courses` draws the courses and
:func:`generate_robots` the robots, both from an integer seed; :func:`write_generated`
writes them as files that :func:`~mpc4wis.sim.scenarios.load_scenario` and
:meth:`~mpc4wis.model.Robot.from_toml` read back.

Courses come in four families (:data:`FAMILIES`), each about 8-16 m of route (a good
planner needs some 15-35 s at 0.5 m/s):

``posts``
    Thin posts (discs of radius 0.04-0.10 m) to weave through: either a slalom of 3-6 posts
    roughly on a line with goals alternately on either side of each post, or a staggered
    double row that the route crosses three times from one side to the other. A last goal
    beyond the posts stops the robot.
``corridor``
    A corridor 1.3-1.7 m wide folded by one or two islands into two or three parallel legs
    joined by hairpins (U-turns around the island tips): the route drives out along the
    first leg, round the hairpin (a goal inside it) and back along the next leg, with goals
    every 1.2-2.5 m, into the dead end of the last leg. With held headings a return leg is
    driven backwards or sideways relative to the body.
``bays``
    An aisle with a wall along one side into which 1-3 bays (recesses 1.3-1.6 m wide and
    0.8-1.2 m deep) open. At each bay the route drives past it and stops, backs or slides
    into it (a stopping goal inside), comes out and goes on; it ends with a stop at the far
    end of the aisle.
``open``
    An open floor of about 7 m x 6 m with two to five random boxes and discs (a box may
    stand against a wall) and 3-6 random goals at least 1.5 m apart, the last one at rest.

Every course is drawn in a canonical frame and then turned by a random symmetry of the
square (a multiple of 90 deg, perhaps mirrored). Its headings follow one of
:data:`HEADINGS`: ``free`` (every goal ``yaw_deg = "none"``), ``held`` (the start and every
goal one random heading) or ``changing`` (each goal its own heading, consecutive ones
45-180 deg apart). The layout of a course depends only on (seed, index, family), so the
three heading modes of one index share their map and goals.

Every course is built for the robots of :func:`generate_robots` (steering axes within
0.33 m of the body origin, footprint the wheels' hull dilated by 0.1 m, so a circumscribed
radius of at most 0.43 m): passages are at least 1.3 m wide (obstacle edge to obstacle
edge) wherever the route goes, goals and the start keep at least 0.6 m from every
obstacle, and ``[map]`` sets ``robot_radius_m = 0.35`` and ``inflation_radius_m = 0.6``.
A draw is parsed and checked (goals and start in free space and connected, the clearances
of the goals and of the global planner's path, the route's length); a draw that fails is
redrawn with the next attempt counter in its seed, at most :data:`MAX_ATTEMPTS` times.
Every course's file opens with comments that describe it. It gives the estimate of
:meth:`~mpc4wis.sim.scenarios.Scenario.estimate_travel_time_s` as
``nominal_travel_time_s``, ``time_limit_s = max(60, 3 x nominal + 20)`` rounded up to 5 s,
``jitter_m = 0.05`` and the shipped goal tolerances (0.25 m, 20 deg).

Robots come in four kinds (:data:`ROBOT_KINDS`): four wheels at the corners of a random
rectangle (``rect-*``) or 2, 3, 5 or 6 wheels at random angles and radii around the origin
(``irregular-*``), with one symmetric steering limit ±L for every wheel (``*-sym``) or
independent asymmetric limits per wheel (``*-asym``).

:func:`write_generated` writes::

    <out_dir>/courses/<course name>.toml     # e.g. posts-held-007.toml, a scenario file
    <out_dir>/robots/<robot name>.toml       # e.g. gen-rect-asym-01.toml, a robot file
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from mpc4wis.errors import ConfigurationError
from mpc4wis.geometry import FloatArray
from mpc4wis.model import Robot
from mpc4wis.planning.global_planner import GlobalPlanner
from mpc4wis.sim.scenarios import Scenario, parse_scenario

__all__ = [
    "FAMILIES",
    "HEADINGS",
    "ROBOT_KINDS",
    "GeneratedCourse",
    "generate_course",
    "generate_courses",
    "generate_robot",
    "generate_robots",
    "write_generated",
]

#: The course families, in the order :func:`generate_courses` cycles through them.
FAMILIES: tuple[str, ...] = ("posts", "corridor", "bays", "open")
#: The heading modes: free headings, one held heading, a changing heading per goal.
HEADINGS: tuple[str, ...] = ("free", "held", "changing")
#: The robot kinds, in the order :func:`generate_robots` cycles through them.
ROBOT_KINDS: tuple[str, ...] = ("rect-sym", "rect-asym", "irregular-sym", "irregular-asym")

# -- what every course guarantees ------------------------------------------------------------
#: Cell size of every course's map in [m]; all geometry sits on multiples of it.
RESOLUTION_M = 0.05
#: Thickness of the wall along every course's bounds in [m].
BORDER_M = 0.1
#: Lethal radius of every course's costmap in [m].
ROBOT_RADIUS_M = 0.35
#: Inflation radius of every course's costmap in [m].
INFLATION_RADIUS_M = 0.6
#: Narrowest passage in [m] (obstacle edge to obstacle edge) where a route may go.
MIN_PASSAGE_M = 1.3
#: Smallest clearance in [m] of every goal and of the start.
MIN_GOAL_CLEARANCE_M = 0.6
#: Smallest clearance in [m] of the global planner's path (the goal clearance less a cell).
MIN_PATH_CLEARANCE_M = MIN_GOAL_CLEARANCE_M - RESOLUTION_M
#: Range of a course's route length in [m] along the global planner's path.
ROUTE_LENGTH_RANGE_M: tuple[float, float] = (8.0, 16.0)
#: Largest goal displacement in [m] of a jittered run.
JITTER_M = 0.05
#: Goal tolerances written into ``[goal_defaults]`` ([m] and [deg]), as the shipped files.
XY_TOLERANCE_M = 0.25
YAW_TOLERANCE_DEG = 20.0
#: Draws tried per course before :func:`generate_course` gives up.
MAX_ATTEMPTS = 25

# -- what every robot guarantees -------------------------------------------------------------
#: Largest distance in [m] of a steering axis from the body origin.
MAX_WHEEL_RADIUS_FROM_ORIGIN_M = 0.33
#: Smallest distance in [m] between two steering axes.
MIN_WHEEL_SPACING_M = 0.15
#: Range of the wheel radius in [m].
WHEEL_RADIUS_RANGE_M: tuple[float, float] = (0.06, 0.09)
#: Range of a symmetric limit L in [deg] (and of |steer_min| and steer_max when asymmetric).
STEER_LIMIT_RANGE_DEG: tuple[float, float] = (100.0, 170.0)
#: Smallest difference in [deg] of |steer_min| and steer_max of one wheel of an asym robot.
MIN_ASYMMETRY_DEG = 20.0
#: The wheel counts of irregular robots, cycled with the index.
IRREGULAR_WHEEL_COUNTS: tuple[int, ...] = (2, 3, 5, 6)

# Domain tags that keep the seed streams of layouts, headings and robots apart.
_LAYOUT_STREAM = 0x1A7
_HEADING_STREAM = 0x4E4
_ROBOT_STREAM = 0x20B
# Geometric margins of the draws (the checks on the parsed costmap decide).
_GAP_M = MIN_PASSAGE_M + 0.05
_GOAL_GAP_M = MIN_GOAL_CLEARANCE_M + 0.1
_SAMPLE_TRIES = 200

Box = tuple[float, float, float, float]
Disc = tuple[float, float, float]
Point = tuple[float, float]


# -- the course --------------------------------------------------------------------------------
@dataclass(frozen=True)
class GeneratedCourse:
    """One generated course: its identity and the text of its scenario file.

    Attributes
    ----------
    name
        ``<family>-<headings>-<index>``, e.g. ``"posts-held-007"``; also the scenario name.
    family
        One of :data:`FAMILIES`.
    headings
        One of :data:`HEADINGS`.
    seed
        The integer seed the course was drawn from (with its index).
    text
        The TOML text of a valid scenario file, with a header comment describing it.
    """

    name: str
    family: str
    headings: str
    seed: int
    text: str

    def scenario(self) -> Scenario:
        """Return the parsed scenario (cached by text, see :func:`parse_scenario`)."""
        return parse_scenario(self.text, source=f"<generated {self.name}>")


class _RedrawError(Exception):
    """A draw broke a rule; the message says which (the next attempt redraws)."""


@dataclass(frozen=True)
class _GoalSpec:
    """A goal of a layout: position in [m], whether it stops, and a comment."""

    x_m: float
    y_m: float
    stop: bool = False
    note: str = ""


@dataclass(frozen=True)
class _Layout:
    """A course before its headings: map, start, goals and the words describing them."""

    bounds_m: Box
    start_xy_m: Point
    goals: tuple[_GoalSpec, ...]
    summary: tuple[str, ...]
    description: str
    rectangles: tuple[tuple[Box, str], ...] = ()
    circles: tuple[tuple[Disc, str], ...] = ()
    symmetry: str = ""


def _check_choice(value: object, valid: Sequence[str], what: str) -> str:
    """Return ``value`` when it is one of ``valid``, else raise listing the valid names."""
    if not isinstance(value, str) or value not in valid:
        raise ConfigurationError(
            f"{what}: unknown {what} {value!r}; choose one of {', '.join(valid)}"
        )
    return value


def _check_int(value: object, name: str, minimum: int) -> int:
    """Return ``value`` when it is an int (not a bool) of at least ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ConfigurationError(f"{name}: must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _choices(
    values: Sequence[str] | str, valid: Sequence[str], what: str, one: str
) -> tuple[str, ...]:
    """Check a non-empty list of names (a single string counts as one name).

    ``what`` names the list in messages (``"families"``), ``one`` an item (``"family"``).
    """
    items = (values,) if isinstance(values, str) else tuple(values)
    if not items:
        raise ConfigurationError(
            f"{what}: give at least one {one}; choose from {', '.join(valid)}"
        )
    for item in items:
        _check_choice(item, valid, one)
    return items


def _rng(*words: int) -> np.random.Generator:
    """Return a generator seeded by a :class:`numpy.random.SeedSequence` of ``words``."""
    return np.random.default_rng(np.random.SeedSequence(list(words)))


# -- numbers and geometry ----------------------------------------------------------------------
def _q(value: float, step: float = RESOLUTION_M) -> float:
    """Round ``value`` to a multiple of ``step`` (the map's cells), as a clean float."""
    return round(round(value / step) * step, 4) + 0.0


def _uq(rng: np.random.Generator, low: float, high: float) -> float:
    """Draw uniformly in ``[low, high]`` and round to the map's cells (staying inside)."""
    lo, hi = math.ceil(low / RESOLUTION_M - 1e-9), math.floor(high / RESOLUTION_M + 1e-9)
    return _q(int(rng.integers(lo, hi + 1)) * RESOLUTION_M)


def _num(value: float) -> str:
    """Format a coordinate or length for the file: at most 3 decimals, at least one."""
    text = f"{round(value, 3) + 0.0:.3f}".rstrip("0")
    return text + "0" if text.endswith(".") else text


def _wrap_deg(angle_deg: int) -> int:
    """Wrap integer degrees into (-180, 180]."""
    wrapped = (angle_deg + 180) % 360 - 180
    return 180 if wrapped == -180 else wrapped


def _point_box_m(p: Point, box: Box) -> float:
    """Return the distance in [m] from a point to an axis-aligned box (0 inside)."""
    dx = max(box[0] - p[0], 0.0, p[0] - box[2])
    dy = max(box[1] - p[1], 0.0, p[1] - box[3])
    return math.hypot(dx, dy)


def _gap_m(a: Box | Disc, b: Box | Disc) -> float:
    """Return the edge-to-edge distance in [m] of two boxes or discs (0 if they overlap)."""
    if len(a) == 3 and len(b) == 3:
        return max(math.hypot(a[0] - b[0], a[1] - b[1]) - a[2] - b[2], 0.0)
    if len(a) == 3 and len(b) == 4:
        return max(_point_box_m((a[0], a[1]), b) - a[2], 0.0)
    if len(a) == 4 and len(b) == 3:
        return max(_point_box_m((b[0], b[1]), a) - b[2], 0.0)
    if len(a) == 4 and len(b) == 4:
        dx = max(a[0] - b[2], b[0] - a[2], 0.0)
        dy = max(a[1] - b[3], b[1] - a[3], 0.0)
        return math.hypot(dx, dy)
    raise AssertionError("unreachable")  # pragma: no cover


def _inner(bounds: Box) -> Box:
    """Return the free floor inside the border of ``bounds``."""
    x0, y0, x1, y1 = bounds
    return (x0 + BORDER_M, y0 + BORDER_M, x1 - BORDER_M, y1 - BORDER_M)


def _border_gaps_m(shape: Box | Disc, bounds: Box) -> tuple[float, float, float, float]:
    """Return the gaps in [m] from an obstacle to the west, east, south and north walls.

    A gap of 0 or less means that the obstacle touches that wall (no passage there).
    """
    x0, y0, x1, y1 = _inner(bounds)
    if len(shape) == 3:
        cx, cy, r = shape
        return (cx - r - x0, x1 - cx - r, cy - r - y0, y1 - cy - r)
    return (shape[0] - x0, x1 - shape[2], shape[1] - y0, y1 - shape[3])


def _clearance_m(p: Point, bounds: Box, shapes: Sequence[Box | Disc]) -> float:
    """Return the distance in [m] from a point to the nearest obstacle or the border."""
    x0, y0, x1, y1 = _inner(bounds)
    out = min(p[0] - x0, x1 - p[0], p[1] - y0, y1 - p[1])
    for s in shapes:
        if len(s) == 3:
            out = min(out, math.hypot(p[0] - s[0], p[1] - s[1]) - s[2])
        else:
            out = min(out, _point_box_m(p, s))
    return out


def _polyline_m(points: Sequence[Point]) -> float:
    """Return the length in [m] of the polyline through ``points``."""
    return sum(math.dist(a, b) for a, b in itertools.pairwise(points))


def _check_gaps(bounds: Box, shapes: Sequence[Box | Disc], what: str) -> None:
    """Redraw unless obstacles leave passages between them and to the walls (or touch these)."""
    for i, a in enumerate(shapes):
        if any(1e-9 < gap < _GAP_M - 1e-6 for gap in _border_gaps_m(a, bounds)):
            raise _RedrawError(f"{what} {i} leaves less than {_GAP_M} m to the border")
        for j in range(i):
            if _gap_m(a, shapes[j]) < _GAP_M - 1e-6:
                raise _RedrawError(f"{what}s {j} and {i} leave less than {_GAP_M} m between them")


def _check_length(points: Sequence[Point], low_m: float = 8.5, high_m: float = 15.0) -> float:
    """Return the polyline length of a route, redrawing when it is far from 8-16 m."""
    length = _polyline_m(points)
    if not low_m <= length <= high_m:
        raise _RedrawError(f"the straight-line route is {length:.1f} m, not {low_m}-{high_m} m")
    return length


# -- the families ------------------------------------------------------------------------------
def _posts(rng: np.random.Generator) -> _Layout:
    """Draw a slalom through posts on a line, or across a staggered double row."""
    if rng.random() < 0.5:
        return _posts_line(rng)
    return _posts_rows(rng)


def _posts_line(rng: np.random.Generator) -> _Layout:
    """Draw 3-6 posts about a line, the goals alternately on either side of each post."""
    n = int(rng.integers(3, 7))
    spacing = _uq(rng, 1.6, 2.1 - 0.1 * (n - 3))
    offset = rng.uniform(0.75, 0.95 - 0.05 * (n - 3))
    side = 1.0 if rng.random() < 0.5 else -1.0
    posts: list[Disc] = []
    goals: list[_GoalSpec] = []
    for k in range(n):
        radius = round(float(rng.uniform(0.04, 0.10)), 2)
        x, y = _q(k * spacing), _q(float(rng.uniform(-0.1, 0.1)))
        posts.append((x, y, radius))
        gy = _q(y + side * (radius + offset))
        where = "one side" if side > 0 else "the other side"
        goals.append(_GoalSpec(x, gy, note=f"beside post {k + 1}, on {where}"))
        side = -side
    lead = (1.2, 1.6) if n >= 5 else (1.4, 2.2)
    start = (-_uq(rng, *lead), 0.0)
    end = (_q(posts[-1][0] + float(rng.uniform(*lead))), 0.0)
    goals.append(_GoalSpec(*end, stop=True, note="beyond the last post, at rest"))
    _check_length(_route_points(start, goals), 8.5, 15.5)
    reach = max(abs(g.y_m) for g in goals) + 1.0
    bounds = (_q(start[0] - 1.0), -_q(reach), _q(end[0] + 1.0), _q(reach))
    _check_gaps(bounds, posts, "post")
    return _Layout(
        bounds_m=bounds,
        start_xy_m=start,
        goals=tuple(goals),
        circles=tuple((p, f"post {k + 1}") for k, p in enumerate(posts)),
        summary=(
            f"A slalom through {n} thin posts (radius 0.04-0.10 m) {spacing:.2f} m apart",
            "about a line; the goals lie alternately on either side of each post, and a",
            "last goal beyond the posts stops the robot.",
        ),
        description=f"Slalom through {n} posts on a line",
    )


def _posts_rows(rng: np.random.Generator) -> _Layout:
    """Draw two staggered rows of posts; the route crosses both rows three times."""
    m = int(rng.integers(3, 5))
    spacing = _uq(rng, 1.7, 2.1)
    radii = [round(float(rng.uniform(0.04, 0.10)), 2) for _ in range(2 * m)]
    r_max = max(radii)
    # Diagonal neighbours (one per row) must leave a passage too.
    need = math.sqrt(max((_GAP_M + 2 * r_max) ** 2 - (0.5 * spacing) ** 2, 0.0))
    half = _q(math.ceil((0.5 * need + float(rng.uniform(0.0, 0.15))) / RESOLUTION_M) * 0.05)
    posts: list[Disc] = []
    for k in range(m):
        posts.append((_q(k * spacing), half, radii[2 * k]))
        posts.append((_q((k + 0.5) * spacing), -half, radii[2 * k + 1]))
    reach = _q(half + r_max + float(rng.uniform(0.75, 0.9)))
    side = 1.0 if rng.random() < 0.5 else -1.0
    goals: list[_GoalSpec] = []
    for j in range(3):
        x = _q(spacing * (0.25 + j * (m - 1) / 2))
        goals.append(_GoalSpec(x, side * reach, note=f"beyond row {'A' if side > 0 else 'B'}"))
        side = -side
    start = (-_uq(rng, 1.4, 2.0), 0.0)
    end = (_q((m - 0.5) * spacing + float(rng.uniform(1.3, 2.0))), 0.0)
    goals.append(_GoalSpec(*end, stop=True, note="beyond the rows, at rest"))
    _check_length(_route_points(start, goals))
    bounds = (_q(start[0] - 1.0), -_q(reach + 1.0), _q(end[0] + 1.0), _q(reach + 1.0))
    _check_gaps(bounds, posts, "post")
    return _Layout(
        bounds_m=bounds,
        start_xy_m=start,
        goals=tuple(goals),
        circles=tuple(
            (p, f"post {k // 2 + 1} of row {'A' if k % 2 == 0 else 'B'}")
            for k, p in enumerate(posts)
        ),
        summary=(
            f"Two staggered rows of {m} thin posts (radius 0.04-0.10 m), {spacing:.2f} m apart",
            f"in a row and {2 * half:.2f} m between the rows A and B; the goals lie",
            "alternately beyond row A and beyond row B, so the route weaves across both",
            "rows three times, and a last goal beyond the rows stops the robot.",
        ),
        description=f"Weave three times across two staggered rows of {m} posts",
    )


def _corridor(rng: np.random.Generator) -> _Layout:
    """Draw a corridor folded into 2-3 legs by islands, with hairpins between them."""
    legs = int(rng.choice([2, 2, 3]))
    width = _uq(rng, 1.3, 1.7)
    gap = _uq(rng, 1.3, 1.7)
    island = _uq(rng, 0.2, 0.4)
    target = float(rng.uniform(9.5, 14.0))
    # The route: two end legs of about X - 0.95 - gap / 2, middle legs of X - 0.2 - gap and
    # a leg's pitch across for every hairpin.
    ends, middle = 2 * (0.95 + 0.5 * gap), (legs - 2) * (0.2 + gap)
    length = (target - (legs - 1) * (width + island) + ends + middle) / legs
    length_x = _q(min(max(length, gap + 2.4), 9.0))
    height = _q(2 * BORDER_M + legs * width + (legs - 1) * island)
    bounds = (0.0, 0.0, length_x, height)
    lo, hi = BORDER_M, length_x - BORDER_M

    def centre(k: int) -> float:
        return BORDER_M + k * (width + island) + 0.5 * width

    rectangles: list[tuple[Box, str]] = []
    turns: list[Point] = []
    for j in range(legs - 1):
        y0 = BORDER_M + (j + 1) * width + j * island
        if j % 2 == 0:  # attached to the west wall, the hairpin in the east
            box = (0.0, y0, _q(hi - gap), _q(y0 + island))
            turns.append((_q(hi - 0.5 * gap, 0.025), _q(y0 + 0.5 * island, 0.025)))
        else:
            box = (_q(lo + gap), y0, length_x, _q(y0 + island))
            turns.append((_q(lo + 0.5 * gap, 0.025), _q(y0 + 0.5 * island, 0.025)))
        rectangles.append((box, f"island {j + 1}, between legs {j + 1} and {j + 2}"))
    end_margin = MIN_GOAL_CLEARANCE_M + 0.15
    start = (lo + end_margin, _q(centre(0), 0.025))
    goals: list[_GoalSpec] = []
    entry: Point = start
    for k in range(legs):
        east, last = k % 2 == 0, k == legs - 1
        y = _q(centre(k), 0.025)
        far: Point = turns[k] if not last else (hi - end_margin if east else lo + end_margin, y)
        # Goals on the leg's centre line, about evenly spread, 1.2-2.5 m apart.
        run, rise_in, rise_out = abs(far[0] - entry[0]), abs(entry[1] - y), abs(far[1] - y)
        longest = math.sqrt(2.5**2 - max(rise_in, rise_out) ** 2)
        fewest = 0 if math.hypot(run, rise_in + rise_out) <= 2.5 else 1
        fewest = max(fewest, math.ceil(run / longest) - 1)
        count = int(rng.integers(fewest, max(math.floor(run / 1.2) - 1, fewest) + 1))
        pitch = (far[0] - entry[0]) / (count + 1)
        wiggle = min(0.15 * abs(pitch), 0.5 * (abs(pitch) - 1.2), longest - abs(pitch))
        wiggle = max(wiggle, 0.0)
        for j in range(count):
            x = entry[0] + (j + 1) * pitch + float(rng.uniform(-wiggle, wiggle))
            goals.append(_GoalSpec(_q(x, 0.025), y, note=f"leg {k + 1}"))
        if last:
            goals.append(_GoalSpec(_q(far[0], 0.025), y, stop=True, note="dead end, at rest"))
        else:
            goals.append(_GoalSpec(*far, note=f"in hairpin {k + 1}"))
        entry = far
    _check_length(_route_points(start, goals), 8.0, 15.0)
    return _Layout(
        bounds_m=bounds,
        start_xy_m=start,
        goals=tuple(goals),
        rectangles=tuple(rectangles),
        summary=(
            f"A corridor {width:.2f} m wide folded into {legs} parallel legs by {legs - 1} "
            f"island{'s' if legs > 2 else ''} {island:.2f} m thick,",
            f"joined by hairpins {gap:.2f} m wide round the island tips. The route drives out",
            "along the first leg, round the hairpin (a goal in it) and back along the next leg,",
            "with goals every 1.2-2.5 m, into the dead end of the last leg; with a held",
            "heading the return leg is driven backwards or sideways.",
        ),
        description=f"Corridor of {legs} legs joined by hairpins",
    )


def _route_points(start: Point, goals: Sequence[_GoalSpec]) -> list[Point]:
    """Return the start and the goals as points."""
    return [start, *((g.x_m, g.y_m) for g in goals)]


def _bays(rng: np.random.Generator) -> _Layout:
    """Draw an aisle along a wall with 1-3 bays: past each, stop, into it, out again."""
    n = int(rng.integers(1, 4))
    # Three bays fit into 16 m of route only when they are compact.
    compact = n == 3
    aisle = _uq(rng, 1.5, 1.7 if compact else 2.0)
    wall_y = BORDER_M + aisle
    lane = _q(BORDER_M + 0.5 * aisle, 0.025)
    depths = [_uq(rng, 0.8, 0.9 if compact else 1.2) for _ in range(n)]
    widths = [_uq(rng, 1.3, 1.4 if compact else 1.6) for _ in range(n)]
    top = _q(wall_y + max(depths) + BORDER_M)
    start = (BORDER_M + 0.75, lane)
    west = _q(start[0] + float(rng.uniform(0.5, 1.0) if compact else rng.uniform(1.0, 2.0)))
    edges: list[float] = []
    goals: list[_GoalSpec] = []
    for i in range(n):
        edges.append(west)
        east = west + widths[i]
        centre = _q(west + 0.5 * widths[i], 0.025)
        past = _q(east + float(rng.uniform(0.3, 0.45 if compact else 0.8)), 0.025)
        goals.append(_GoalSpec(past, lane, stop=True, note=f"past bay {i + 1}, stop"))
        inside = _q(wall_y + depths[i] - MIN_GOAL_CLEARANCE_M - 0.05, 0.025)
        goals.append(_GoalSpec(centre, inside, stop=True, note=f"inside bay {i + 1}, stop"))
        west = _q(east + _uq(rng, 0.4, 0.7 if compact else 1.6))
    sofar = _polyline_m(_route_points(start, goals))
    dy = goals[-1].y_m - lane
    wanted = min(max(float(rng.uniform(9.5, 14.0)) - sofar, 1.2), 5.0)
    dx = math.sqrt(max(wanted**2 - dy**2, 0.0))
    end_x = _q(max(goals[-1].x_m + dx, goals[-2].x_m + 1.0), 0.025)
    goals.append(_GoalSpec(end_x, lane, stop=True, note="end of the aisle, at rest"))
    length_x = _q(end_x + 0.8)
    _check_length(_route_points(start, goals))
    rectangles: list[tuple[Box, str]] = [((0.0, wall_y, edges[0], top), "wall before bay 1")]
    for i in range(n):
        east = _q(edges[i] + widths[i])
        nxt = edges[i + 1] if i + 1 < n else length_x
        what = f"wall between bays {i + 1} and {i + 2}" if i + 1 < n else "wall after the last bay"
        rectangles.append(((east, wall_y, nxt, top), what))
        if wall_y + depths[i] < top - BORDER_M - 1e-9:
            rectangles.append(
                (
                    (edges[i], _q(wall_y + depths[i]), east, top),
                    f"back of bay {i + 1} ({depths[i]:.2f} m deep)",
                )
            )
    sizes = ", ".join(f"{w:.2f} x {d:.2f} m" for w, d in zip(widths, depths, strict=True))
    return _Layout(
        bounds_m=(0.0, 0.0, length_x, top),
        start_xy_m=start,
        goals=tuple(goals),
        rectangles=tuple(rectangles),
        summary=(
            f"An aisle {aisle:.2f} m wide along a wall with {n} bay{'s' if n > 1 else ''} "
            f"(width x depth: {sizes}).",
            "At each bay the route drives past it and stops, backs or slides into it (a",
            "stopping goal inside), comes out and goes on; it stops at the end of the aisle.",
        ),
        description=f"Aisle with {n} bay{'s' if n > 1 else ''} to stop in",
    )


def _open(rng: np.random.Generator) -> _Layout:
    """Draw an open floor with a few boxes and discs and 3-6 goals 1.5 m apart."""
    bounds = (0.0, 0.0, _uq(rng, 6.5, 8.0), _uq(rng, 5.5, 7.0))
    x0, y0, x1, y1 = _inner(bounds)
    shapes: list[Box | Disc] = []
    disc_first = rng.random() < 0.5
    for k in range(int(rng.integers(2, 6))):
        for _ in range(_SAMPLE_TRIES // 4):
            shape: Box | Disc
            if (k % 2 == 0) == disc_first:
                r = round(float(rng.uniform(0.2, 0.5)), 2)
                m = _GAP_M + r
                shape = (_uq(rng, x0 + m, x1 - m), _uq(rng, y0 + m, y1 - m), r)
            else:
                w, h = _uq(rng, 0.4, 1.2), _uq(rng, 0.4, 1.2)
                bx = _uq(rng, x0 + _GAP_M, x1 - _GAP_M - w)
                by = _uq(rng, y0 + _GAP_M, y1 - _GAP_M - h)
                shape = (bx, by, _q(bx + w), _q(by + h))
                wall = int(rng.integers(0, 6))  # 0-3: pushed against that wall, else free
                if wall == 0:
                    shape = (bounds[0], by, _q(x0 + w), _q(by + h))
                elif wall == 1:
                    shape = (_q(x1 - w), by, bounds[2], _q(by + h))
                elif wall == 2:
                    shape = (bx, bounds[1], _q(bx + w), _q(y0 + h))
                elif wall == 3:
                    shape = (bx, _q(y1 - h), _q(bx + w), bounds[3])
            if all(_gap_m(shape, s) >= _GAP_M - 1e-6 for s in shapes):
                try:
                    _check_gaps(bounds, [*shapes, shape], "obstacle")
                except _RedrawError:
                    continue
                shapes.append(shape)
                break
    if len(shapes) < 2:
        raise _RedrawError("fewer than two obstacles could be placed with passages between")

    def free_point(others: Sequence[Point], reach: tuple[float, float] | None) -> Point:
        for _ in range(_SAMPLE_TRIES):
            if reach is None or not others:
                p = (
                    _uq(rng, x0 + _GOAL_GAP_M, x1 - _GOAL_GAP_M),
                    _uq(rng, y0 + _GOAL_GAP_M, y1 - _GOAL_GAP_M),
                )
            else:
                angle, distance = rng.uniform(-math.pi, math.pi), rng.uniform(*reach)
                p = (
                    _q(others[-1][0] + distance * math.cos(angle)),
                    _q(others[-1][1] + distance * math.sin(angle)),
                )
            if _clearance_m(p, bounds, shapes) >= _GOAL_GAP_M and all(
                math.dist(p, q) >= 1.5 for q in others
            ):
                return p
        raise _RedrawError("no free point 1.5 m from the other goals")

    n_goals = int(rng.integers(3, 7))
    for _ in range(_SAMPLE_TRIES // 4):
        step = float(rng.uniform(9.5, 13.5)) / n_goals
        points = [free_point([], None)]
        try:
            for _ in range(n_goals):
                points.append(free_point(points, (max(1.5, 0.6 * step), 1.4 * step)))
        except _RedrawError:
            continue
        if 8.5 <= _polyline_m(points) <= 14.0:
            break
    else:
        raise _RedrawError(f"no {n_goals} goals 1.5 m apart make a route of 8.5-14 m")
    goals = tuple(
        _GoalSpec(*p, stop=k == n_goals - 1, note=f"goal {k + 1}")
        for k, p in enumerate(points[1:])
    )
    n_discs = sum(len(shape) == 3 for shape in shapes)
    return _Layout(
        bounds_m=bounds,
        start_xy_m=points[0],
        goals=goals,
        rectangles=tuple(
            (s, f"box {k + 1}") for k, s in enumerate(s for s in shapes if len(s) == 4)
        ),
        circles=tuple(
            (s, f"disc {k + 1}") for k, s in enumerate(s for s in shapes if len(s) == 3)
        ),
        summary=(
            f"An open floor {bounds[2]:.2f} m x {bounds[3]:.2f} m with {len(shapes) - n_discs} "
            f"box{'es' if len(shapes) - n_discs != 1 else ''} and {n_discs} "
            f"disc{'s' if n_discs != 1 else ''},",
            f"at least {MIN_PASSAGE_M} m apart, and {n_goals} random goals at least 1.5 m "
            "apart, the last one at rest.",
        ),
        description=f"Open floor with {len(shapes)} obstacles and {n_goals} random goals",
    )


_FAMILY_BUILDERS: dict[str, Callable[[np.random.Generator], _Layout]] = {
    "posts": _posts,
    "corridor": _corridor,
    "bays": _bays,
    "open": _open,
}


# -- symmetry, headings and text -------------------------------------------------------------
def _turned(layout: _Layout, rng: np.random.Generator) -> _Layout:
    """Apply a random symmetry of the square (rotation by k x 90 deg, maybe mirrored)."""
    quarter = int(rng.integers(0, 4))
    mirror = bool(rng.random() < 0.5)

    def f(x: float, y: float) -> Point:
        if mirror:
            y = -y
        for _ in range(quarter):
            x, y = -y, x
        return (x + 0.0, y + 0.0)

    def box(b: Box) -> Box:
        (ax, ay), (bx, by) = f(b[0], b[1]), f(b[2], b[3])
        return (min(ax, bx), min(ay, by), max(ax, bx), max(ay, by))

    return replace(
        layout,
        bounds_m=box(layout.bounds_m),
        start_xy_m=f(*layout.start_xy_m),
        goals=tuple(
            replace(g, x_m=f(g.x_m, g.y_m)[0], y_m=f(g.x_m, g.y_m)[1]) for g in layout.goals
        ),
        rectangles=tuple((box(b), note) for b, note in layout.rectangles),
        circles=tuple(((*f(c[0], c[1]), c[2]), note) for c, note in layout.circles),
        symmetry=f"{'mirrored, then ' if mirror else ''}turned by {90 * quarter} deg",
    )


def _headings(
    rng: np.random.Generator, mode: str, layout: _Layout
) -> tuple[float, list[int | None], str]:
    """Return the start yaw in [deg], each goal's yaw in [deg] (None = free) and a note."""
    n = len(layout.goals)
    if mode == "free":
        (sx, sy), first = layout.start_xy_m, layout.goals[0]
        toward = round(math.degrees(math.atan2(first.y_m - sy, first.x_m - sx)))
        return float(_wrap_deg(toward)), [None] * n, "every goal's heading is free"
    heading = int(rng.integers(-179, 181))
    if mode == "held":
        return float(heading), [heading] * n, f"the start and every goal face {heading} deg"
    start = heading
    yaws: list[int | None] = []
    for _ in range(n):
        sign = 1 if rng.random() < 0.5 else -1
        heading = _wrap_deg(heading + sign * int(rng.integers(45, 181)))
        yaws.append(heading)
    return float(start), yaws, "each goal has its own heading, 45-180 deg from the previous"


def _render(
    name: str,
    family: str,
    mode: str,
    seed: int,
    index: int,
    layout: _Layout,
    start_yaw_deg: float,
    yaws: Sequence[int | None],
    heading_note: str,
    time_limit_s: float,
    nominal: tuple[float, float] | None,
) -> str:
    """Return the scenario file's text (``nominal`` = route length [m] and time [s])."""
    lines = [
        f"# Generated course {name} (mpc4wis.sim.generator, seed {seed}, index {index}):",
        f'# family "{family}", headings "{mode}".',
        *(f"# {line}" for line in layout.summary),
        f"# (Drawn in a canonical frame, {layout.symmetry}.)",
        f"# Headings {mode}: {heading_note}.",
        f"# Passages >= {MIN_PASSAGE_M} m wide, goals >= {MIN_GOAL_CLEARANCE_M} m from "
        "obstacles: built for robots whose",
        "# footprint's circumscribed radius is at most 0.43 m.",
    ]
    if nominal is not None:
        lines.append(
            f"# Route {nominal[0]:.1f} m (global planner); a good planner at 0.5 m/s needs "
            f"about {nominal[1]:.0f} s."
        )
    description = f"{layout.description}; {heading_note}."
    lines += [
        f'name = "{name}"',
        f'description = "{description}"',
        f"time_limit_s = {_num(time_limit_s)}",
    ]
    if nominal is not None:
        lines.append(f"nominal_travel_time_s = {nominal[1]:.1f}")
    lines += [
        f"jitter_m = {_num(JITTER_M)}",
        "",
        "[map]",
        f"resolution_m = {_num(RESOLUTION_M)}",
        f"bounds_m = [{', '.join(_num(v) for v in layout.bounds_m)}]   # x_min, y_min, x_max, "
        "y_max [m]",
        f"border_m = {_num(BORDER_M)}",
        f"robot_radius_m = {_num(ROBOT_RADIUS_M)}",
        f"inflation_radius_m = {_num(INFLATION_RADIUS_M)}",
    ]
    for key, items in (("rectangles", layout.rectangles), ("circles", layout.circles)):
        if items:
            lines.append(f"{key} = [")
            lines += [
                f"    [{', '.join(_num(v) for v in values)}],   # {note}" for values, note in items
            ]
            lines.append("]")
    lines += [
        "",
        "[start]",
        f"x_m = {_num(layout.start_xy_m[0])}",
        f"y_m = {_num(layout.start_xy_m[1])}",
        f"yaw_deg = {_num(start_yaw_deg)}",
        "",
        "[goal_defaults]",
        f"xy_tolerance_m = {_num(XY_TOLERANCE_M)}",
        f"yaw_tolerance_deg = {_num(YAW_TOLERANCE_DEG)}",
    ]
    for goal, yaw in zip(layout.goals, yaws, strict=True):
        lines += [
            "",
            f"[[goals]]   # {goal.note}",
            f"x_m = {_num(goal.x_m)}",
            f"y_m = {_num(goal.y_m)}",
            'yaw_deg = "none"' if yaw is None else f"yaw_deg = {_num(yaw)}",
        ]
        if goal.stop:
            lines.append("stop = true")
    return "\n".join(lines) + "\n"


def _checked(scenario: Scenario) -> float:
    """Return the route length in [m] of a parsed draw, or redraw saying what failed."""
    costmap = scenario.costmap
    points = np.vstack([scenario.start_pose[:2], scenario.goal_positions_m])
    clear = costmap.clearance_at(points)
    if float(clear.min()) < MIN_GOAL_CLEARANCE_M:
        k = int(np.argmin(clear))
        what = "the start" if k == 0 else f"goal {k}"
        raise _RedrawError(
            f"{what} has a clearance of {float(clear[k]):.2f} m < {MIN_GOAL_CLEARANCE_M} m"
        )
    path: FloatArray = scenario.nominal_path(GlobalPlanner(costmap))
    for mode in ("nearest", "bilinear"):
        lowest = float(costmap.clearance_at(path, mode).min())
        if lowest < MIN_PATH_CLEARANCE_M:
            raise _RedrawError(
                f"the global path comes within {lowest:.2f} m < {MIN_PATH_CLEARANCE_M} m of "
                "an obstacle"
            )
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    low, high = ROUTE_LENGTH_RANGE_M
    if not low <= length <= high:
        raise _RedrawError(f"the route is {length:.1f} m long, not {low}-{high} m")
    return length


def _time_limit_s(nominal_s: float) -> float:
    """Return the time limit in [s]: ``max(60, 3 x nominal + 20)`` rounded up to 5 s."""
    return max(60.0, 5.0 * math.ceil((3.0 * nominal_s + 20.0) / 5.0))


# -- public: courses ---------------------------------------------------------------------------
def generate_course(index: int, seed: int, family: str, headings: str) -> GeneratedCourse:
    """Draw one course of a family and heading mode.

    Parameters
    ----------
    index
        Index of the course in its sweep (>= 0); in the name and the seed.
    seed
        The sweep's seed (>= 0).
    family
        One of :data:`FAMILIES`.
    headings
        One of :data:`HEADINGS`.

    Returns
    -------
    GeneratedCourse
        The course, named ``<family>-<headings>-<index:03d>``. Its layout depends only on
        ``(seed, index, family)`` and its headings on all four arguments.

    Raises
    ------
    ConfigurationError
        For a bad argument (listing the valid names), or when no valid draw was found in
        :data:`MAX_ATTEMPTS` attempts (saying what the last one broke).
    """
    index = _check_int(index, "index", 0)
    seed = _check_int(seed, "seed", 0)
    family = _check_choice(family, FAMILIES, "family")
    headings = _check_choice(headings, HEADINGS, "headings")
    name = f"{family}-{headings}-{index:03d}"
    source = f"<generated {name}>"
    family_code, heading_code = FAMILIES.index(family), HEADINGS.index(headings)
    reason = ""
    for attempt in range(MAX_ATTEMPTS):
        layout_rng = _rng(_LAYOUT_STREAM, seed, index, family_code, attempt)
        try:
            layout = _turned(_FAMILY_BUILDERS[family](layout_rng), layout_rng)
            heading_rng = _rng(_HEADING_STREAM, seed, index, family_code, heading_code, attempt)
            start_yaw, yaws, note = _headings(heading_rng, headings, layout)
            args = (name, family, headings, seed, index, layout, start_yaw, yaws, note)
            try:
                draft = parse_scenario(_render(*args, 1000.0, None), source)
            except ConfigurationError as exc:
                raise _RedrawError(str(exc)) from exc
            length_m = _checked(draft)
        except _RedrawError as exc:
            reason = str(exc)
            continue
        nominal_s = draft.nominal_travel_time_s
        text = _render(*args, _time_limit_s(nominal_s), (length_m, nominal_s))
        return GeneratedCourse(name, family, headings, seed, text)
    raise ConfigurationError(
        f"course {name} (seed {seed}): no valid draw in {MAX_ATTEMPTS} attempts; the last "
        f"one failed because {reason}"
    )


def generate_courses(
    n: int,
    seed: int = 0,
    families: Sequence[str] = FAMILIES,
    headings: Sequence[str] = HEADINGS,
) -> list[GeneratedCourse]:
    """Draw ``n`` courses, stratified over families and heading modes.

    Course ``i`` has family ``families[i % len(families)]`` and heading mode
    ``headings[(i // len(families)) % len(headings)]``, and depends only on ``i``, ``seed``
    and those two (not on ``n``): the first ``k`` courses of a longer sweep are the ``k``
    courses of a shorter one.

    Parameters
    ----------
    n
        Number of courses (>= 1).
    seed
        The sweep's seed (>= 0).
    families
        Families to cycle through, each one of :data:`FAMILIES` (a single name is allowed).
    headings
        Heading modes to cycle through, each one of :data:`HEADINGS`.

    Returns
    -------
    list of GeneratedCourse
        The courses, in index order.

    Raises
    ------
    ConfigurationError
        For a bad argument, naming the valid values.
    """
    n = _check_int(n, "n", 1)
    seed = _check_int(seed, "seed", 0)
    fams = _choices(families, FAMILIES, "families", "family")
    heads = _choices(headings, HEADINGS, "headings", "heading")
    return [
        generate_course(i, seed, fams[i % len(fams)], heads[(i // len(fams)) % len(heads)])
        for i in range(n)
    ]


# -- public: robots ----------------------------------------------------------------------------
def _file_stable_rad(angles_deg: Sequence[float]) -> FloatArray:
    """Return radians that survive a trip through a robot file (degrees and back)."""
    out = np.radians(np.asarray(angles_deg, dtype=np.float64))
    for _ in range(8):
        again = np.radians([math.degrees(float(a)) for a in out])
        if np.array_equal(again, out):
            break
        out = again
    return out


def _wheels_ok(positions: FloatArray) -> bool:
    """Return True when every axis is near enough the origin and far enough from the rest."""
    if float(np.linalg.norm(positions, axis=1).max()) > MAX_WHEEL_RADIUS_FROM_ORIGIN_M:
        return False
    gaps = np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=-1)
    gaps[np.diag_indices(len(positions))] = np.inf
    return float(gaps.min()) >= MIN_WHEEL_SPACING_M


def _rect_wheels(rng: np.random.Generator) -> FloatArray:
    """Draw four wheels at the corners of a rectangle (front-left first, anticlockwise)."""
    for _ in range(_SAMPLE_TRIES):
        a = round(float(rng.uniform(0.15, 0.25)), 3)
        b = round(float(rng.uniform(0.12, 0.22)), 3)
        positions = np.array([[a, b], [-a, b], [-a, -b], [a, -b]], dtype=np.float64)
        if _wheels_ok(positions):
            return positions
    raise ConfigurationError("robot: no rectangle of wheels fits; report this as a bug")


def _irregular_wheels(rng: np.random.Generator, n: int) -> FloatArray:
    """Draw ``n`` wheels at random angles (sorted, spread out) and radii 0.18-0.33 m."""
    for _ in range(_SAMPLE_TRIES):
        if n == 2:
            front = float(rng.uniform(-20.0, 20.0))
            angles = np.array([front, front + 180.0 + float(rng.uniform(-10.0, 10.0))])
        else:
            pitch = 360.0 / n
            jitter = rng.uniform(-0.2, 0.2, n) * pitch
            angles = float(rng.uniform(0.0, 360.0)) + np.arange(n) * pitch + jitter
        angles = np.sort(np.mod(angles, 360.0))
        radii = rng.uniform(0.18, MAX_WHEEL_RADIUS_FROM_ORIGIN_M, n)
        theta = np.radians(angles)
        positions = np.round(np.stack([radii * np.cos(theta), radii * np.sin(theta)], 1), 3)
        positions += 0.0
        if _wheels_ok(positions):
            return positions
    raise ConfigurationError(f"robot: no placement of {n} wheels fits; report this as a bug")


def _limits_deg(rng: np.random.Generator, n: int, symmetric: bool) -> tuple[FloatArray, ...]:
    """Draw steering limits in [deg]: one ±L for all, or per-wheel asymmetric ones."""
    low, high = STEER_LIMIT_RANGE_DEG
    if symmetric:
        limit = round(float(rng.uniform(low, high)), 1)
        return np.full(n, -limit), np.full(n, limit)
    for _ in range(_SAMPLE_TRIES):
        lo = -np.round(rng.uniform(low, high, n), 1)
        hi = np.round(rng.uniform(low, high, n), 1)
        if float(np.abs(np.abs(lo) - hi).max()) >= MIN_ASYMMETRY_DEG:
            return lo, hi
    raise ConfigurationError("robot: no asymmetric limits drawn; report this as a bug")


def generate_robot(index: int, seed: int, kind: str) -> Robot:
    """Draw one robot of a kind.

    Every robot has its steering axes within 0.33 m of the body origin, any two of them at
    least 0.15 m apart, a wheel radius of 0.06-0.09 m and steering limits with
    ``|steer_min|`` and ``steer_max`` in 100-170 deg. ``rect-*`` robots have four wheels at
    the corners of a rectangle of half-lengths 0.15-0.25 m and half-widths 0.12-0.22 m;
    ``irregular-*`` robots have :data:`IRREGULAR_WHEEL_COUNTS` wheels (2, 3, 5 or 6, cycled
    with ``index``) at random angles and radii 0.18-0.33 m. ``*-sym`` robots share one limit
    ±L; ``*-asym`` robots draw each wheel's limits, at least one wheel's ``|steer_min|``
    and ``steer_max`` differing by 20 deg or more. Other fields keep their defaults.

    Parameters
    ----------
    index
        Index of the robot in its sweep (>= 0); in the name and the seed.
    seed
        The sweep's seed (>= 0).
    kind
        One of :data:`ROBOT_KINDS`.

    Returns
    -------
    Robot
        The robot, named ``gen-<kind>-<index:02d>``.

    Raises
    ------
    ConfigurationError
        For a bad argument, naming the valid values.
    """
    index = _check_int(index, "index", 0)
    seed = _check_int(seed, "seed", 0)
    kind = _check_choice(kind, ROBOT_KINDS, "kind")
    rng = _rng(_ROBOT_STREAM, seed, index, ROBOT_KINDS.index(kind))
    if kind.startswith("rect"):
        positions = _rect_wheels(rng)
    else:
        counts = IRREGULAR_WHEEL_COUNTS
        positions = _irregular_wheels(rng, counts[(index + index // 4) % len(counts)])
    lo, hi = _limits_deg(rng, len(positions), kind.endswith("-sym"))
    low_r, high_r = WHEEL_RADIUS_RANGE_M
    return Robot(
        wheel_positions_m=positions,
        steer_min_rad=_file_stable_rad(lo.tolist()),
        steer_max_rad=_file_stable_rad(hi.tolist()),
        wheel_radius_m=round(float(rng.uniform(low_r, high_r)), 3),
        name=f"gen-{kind}-{index:02d}",
    )


def generate_robots(n: int, seed: int = 0, kinds: Sequence[str] = ROBOT_KINDS) -> list[Robot]:
    """Draw ``n`` robots; robot ``i`` has kind ``kinds[i % len(kinds)]``.

    Robot ``i`` depends only on ``i``, ``seed`` and its kind (not on ``n``).

    Parameters
    ----------
    n
        Number of robots (>= 1).
    seed
        The sweep's seed (>= 0).
    kinds
        Kinds to cycle through, each one of :data:`ROBOT_KINDS` (a single name is allowed).

    Returns
    -------
    list of Robot
        The robots, in index order (see :func:`generate_robot`).

    Raises
    ------
    ConfigurationError
        For a bad argument, naming the valid values.
    """
    n = _check_int(n, "n", 1)
    seed = _check_int(seed, "seed", 0)
    chosen = _choices(kinds, ROBOT_KINDS, "kinds", "kind")
    return [generate_robot(i, seed, chosen[i % len(chosen)]) for i in range(n)]


# -- public: files -----------------------------------------------------------------------------
def write_generated(
    out_dir: str | Path, courses: Sequence[GeneratedCourse], robots: Sequence[Robot]
) -> dict[str, list[Path]]:
    """Write courses and robots as files.

    Parameters
    ----------
    out_dir
        Directory to write into (created with its parents when missing). Existing files of
        the same names are overwritten.
    courses
        Courses, written as ``<out_dir>/courses/<name>.toml`` (scenario files that
        :func:`~mpc4wis.sim.scenarios.load_scenario` reads).
    robots
        Robots, written as ``<out_dir>/robots/<name>.toml`` (robot files that
        :meth:`~mpc4wis.model.Robot.from_toml` reads back to an equal robot).

    Returns
    -------
    dict
        ``{"courses": [paths], "robots": [paths]}``, in the order given.

    Raises
    ------
    ConfigurationError
        When two courses or two robots share a name (one file would overwrite the other).
    """
    for what, names in (
        ("courses", [c.name for c in courses]),
        ("robots", [r.name for r in robots]),
    ):
        repeated = sorted({x for x in names if names.count(x) > 1})
        if repeated:
            raise ConfigurationError(
                f"{what}: names must be unique (one file each), repeated: {', '.join(repeated)}"
            )
    root = Path(out_dir)
    written: dict[str, list[Path]] = {"courses": [], "robots": []}
    if courses:
        (root / "courses").mkdir(parents=True, exist_ok=True)
    for course in courses:
        path = root / "courses" / f"{course.name}.toml"
        path.write_text(course.text, encoding="utf-8")
        written["courses"].append(path)
    if robots:
        (root / "robots").mkdir(parents=True, exist_ok=True)
    for robot in robots:
        path = root / "robots" / f"{robot.name}.toml"
        robot.to_toml(path)
        written["robots"].append(path)
    return written
