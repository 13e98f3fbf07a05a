from __future__ import annotations

import itertools
import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc4wis.errors import ConfigurationError
from mpc4wis.geometry import wrap_angle
from mpc4wis.model import Robot
from mpc4wis.sim.generator import (
    FAMILIES,
    HEADINGS,
    ROBOT_KINDS,
    GeneratedCourse,
    generate_course,
    generate_courses,
    generate_robot,
    generate_robots,
    write_generated,
)
from mpc4wis.sim.scenarios import Scenario, load_scenario

SEEDS = (0, 1, 2)
COMBOS = list(itertools.product(FAMILIES, HEADINGS))
#: One sweep of len(FAMILIES) x len(HEADINGS) courses covers every combination once.
N_STRATA = len(FAMILIES) * len(HEADINGS)


@pytest.fixture(scope="module")
def sweeps() -> dict[int, list[GeneratedCourse]]:
    return {seed: generate_courses(N_STRATA, seed) for seed in SEEDS}


@pytest.fixture(scope="module")
def parsed(sweeps: dict[int, list[GeneratedCourse]]) -> dict[tuple[int, str], Scenario]:
    return {(seed, c.name): c.scenario() for seed, cs in sweeps.items() for c in cs}


def _course(
    sweeps: dict[int, list[GeneratedCourse]], seed: int, family: str, headings: str
) -> GeneratedCourse:
    (course,) = [c for c in sweeps[seed] if c.family == family and c.headings == headings]
    return course


# -- courses: validity -------------------------------------------------------------------------
@pytest.mark.parametrize(("family", "headings"), COMBOS)
def test_every_family_and_heading_mode_parses(
    sweeps: dict[int, list[GeneratedCourse]],
    parsed: dict[tuple[int, str], Scenario],
    family: str,
    headings: str,
) -> None:
    for seed in SEEDS:
        course = _course(sweeps, seed, family, headings)
        scenario = parsed[(seed, course.name)]
        assert course.seed == seed
        assert scenario.name == course.name
        assert course.name.startswith(f"{family}-{headings}-")
        assert course.text.startswith(f"# Generated course {course.name}")
        data = tomllib.loads(course.text)
        assert data["jitter_m"] == 0.05
        assert data["map"]["robot_radius_m"] == 0.35
        assert data["map"]["inflation_radius_m"] == 0.6
        assert data["map"]["resolution_m"] == 0.05
        assert data["map"]["border_m"] == 0.1
        assert data["goal_defaults"] == {"xy_tolerance_m": 0.25, "yaw_tolerance_deg": 20.0}
        assert scenario.goals[-1].stop
        nominal = scenario.nominal_travel_time_s
        assert 15.0 <= nominal <= 40.0
        assert scenario.time_limit_s >= max(60.0, 3.0 * nominal + 20.0)
        assert scenario.time_limit_s <= max(60.0, 3.0 * nominal + 20.0) + 5.0


@pytest.mark.parametrize(("family", "headings"), COMBOS)
def test_goals_and_the_global_path_keep_their_clearance(
    sweeps: dict[int, list[GeneratedCourse]],
    parsed: dict[tuple[int, str], Scenario],
    family: str,
    headings: str,
) -> None:
    for seed in SEEDS:
        scenario = parsed[(seed, _course(sweeps, seed, family, headings).name)]
        costmap = scenario.costmap
        assert float(costmap.clearance_at(scenario.start_pose[:2])) >= 0.6
        for goal in scenario.goals:
            assert float(costmap.clearance_at(goal.xy)) >= 0.6, (scenario.name, goal)
        path = scenario.nominal_path()
        assert float(costmap.clearance_at(path).min()) >= 0.6 - 0.05, scenario.name
        length_m = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
        assert 8.0 <= length_m <= 16.0, (scenario.name, length_m)


def _gap_m(a: list[float], b: list[float]) -> float:
    """Edge-to-edge distance of two discs [x, y, r] or boxes [x0, y0, x1, y1]."""
    if len(a) == 4 and len(b) == 3:
        a, b = b, a
    if len(a) == 3 and len(b) == 3:
        return math.hypot(a[0] - b[0], a[1] - b[1]) - a[2] - b[2]
    if len(a) == 3:
        dx = max(b[0] - a[0], 0.0, a[0] - b[2])
        dy = max(b[1] - a[1], 0.0, a[1] - b[3])
        return math.hypot(dx, dy) - a[2]
    dx = max(a[0] - b[2], b[0] - a[2], 0.0)
    dy = max(a[1] - b[3], b[1] - a[3], 0.0)
    return math.hypot(dx, dy)


@pytest.mark.parametrize("family", ["posts", "open"])
def test_free_standing_obstacles_leave_passages(
    sweeps: dict[int, list[GeneratedCourse]], family: str
) -> None:
    for seed in SEEDS:
        for course in (c for c in sweeps[seed] if c.family == family):
            shapes = [*tomllib.loads(course.text)["map"].get("circles", [])]
            shapes += tomllib.loads(course.text)["map"].get("rectangles", [])
            assert len(shapes) >= 2
            for a, b in itertools.combinations(shapes, 2):
                assert _gap_m(a, b) >= 1.3 - 1e-9, (course.name, a, b)


def test_the_families_look_as_described(sweeps: dict[int, list[GeneratedCourse]]) -> None:
    for course in itertools.chain.from_iterable(sweeps.values()):
        data = tomllib.loads(course.text)
        goals = data["goals"]
        if course.family == "posts":
            radii = [c[2] for c in data["map"]["circles"]]
            assert len(radii) >= 3
            assert all(0.04 <= r <= 0.10 for r in radii)
            assert "rectangles" not in data["map"]
        elif course.family == "corridor":
            assert any("# in hairpin" in line for line in course.text.splitlines())
            assert len(goals) >= 4
            widths = {float(w) for w in re.findall(r"corridor ([0-9.]+) m wide", course.text)}
            assert len(widths) == 1
            assert 1.3 <= widths.pop() <= 1.7
            points = [(data["start"]["x_m"], data["start"]["y_m"])]
            points += [(g["x_m"], g["y_m"]) for g in goals]
            for p, q in itertools.pairwise(points):
                assert 1.1 <= math.dist(p, q) <= 2.5 + 1e-9, (course.name, p, q)
        elif course.family == "bays":
            inside = [line for line in course.text.splitlines() if "# inside bay" in line]
            assert 1 <= len(inside) <= 3
            assert sum(g.get("stop", False) for g in goals) == 2 * len(inside) + 1
        else:
            assert 3 <= len(goals) <= 6
            points = [(data["start"]["x_m"], data["start"]["y_m"])]
            points += [(g["x_m"], g["y_m"]) for g in goals]
            for p, q in itertools.combinations(points, 2):
                assert math.dist(p, q) >= 1.5 - 1e-9
        assert goals[-1]["stop"] is True


# -- courses: headings -------------------------------------------------------------------------
@pytest.mark.parametrize("family", FAMILIES)
def test_heading_rules(
    sweeps: dict[int, list[GeneratedCourse]],
    parsed: dict[tuple[int, str], Scenario],
    family: str,
) -> None:
    for seed in SEEDS:
        free, held, changing = (
            parsed[(seed, _course(sweeps, seed, family, h).name)] for h in HEADINGS
        )
        assert all(g.yaw_rad is None for g in free.goals)
        yaws = {g.yaw_rad for g in held.goals}
        assert len(yaws) == 1
        assert held.start_pose[2] == pytest.approx(yaws.pop())
        previous = float(changing.start_pose[2])
        for goal in changing.goals:
            assert goal.yaw_rad is not None
            assert abs(wrap_angle(goal.yaw_rad - previous)) >= math.radians(45.0) - 1e-9
            previous = goal.yaw_rad


def test_heading_modes_of_one_index_share_their_layout() -> None:
    courses = [generate_course(5, 3, "open", h) for h in HEADINGS]
    scenarios = [c.scenario() for c in courses]
    for other in scenarios[1:]:
        np.testing.assert_array_equal(other.goal_positions_m, scenarios[0].goal_positions_m)
        np.testing.assert_array_equal(
            other.costmap.grid.occupied, scenarios[0].costmap.grid.occupied
        )


# -- courses: determinism ----------------------------------------------------------------------
def test_the_same_seed_gives_the_same_text(sweeps: dict[int, list[GeneratedCourse]]) -> None:
    again = generate_courses(6, 1)
    assert [c.text for c in again] == [c.text for c in sweeps[1][:6]]
    assert again == sweeps[1][:6]


def test_course_i_does_not_depend_on_n(sweeps: dict[int, list[GeneratedCourse]]) -> None:
    assert generate_courses(3, 2) == sweeps[2][:3]
    families, headings = ("bays", "posts"), ("changing",)
    short = generate_courses(2, 0, families, headings)
    longer = generate_courses(4, 0, families, headings)
    assert short == longer[:2]
    assert [c.family for c in longer] == ["bays", "posts", "bays", "posts"]
    assert {c.headings for c in longer} == {"changing"}


def test_stratification(sweeps: dict[int, list[GeneratedCourse]]) -> None:
    courses = sweeps[0]
    for i, course in enumerate(courses):
        assert course.family == FAMILIES[i % len(FAMILIES)]
        assert course.headings == HEADINGS[(i // len(FAMILIES)) % len(HEADINGS)]
        assert course.name == f"{course.family}-{course.headings}-{i:03d}"
        assert course == generate_course(i, 0, course.family, course.headings)
    assert {(c.family, c.headings) for c in courses} == set(COMBOS)


def test_different_seeds_give_different_courses(
    sweeps: dict[int, list[GeneratedCourse]],
) -> None:
    for a, b in itertools.combinations(SEEDS, 2):
        for ca, cb in zip(sweeps[a], sweeps[b], strict=True):
            assert ca.name == cb.name
            assert ca.text != cb.text


# -- robots ------------------------------------------------------------------------------------
ROBOTS = generate_robots(24, 0)


def test_robot_kinds_cycle_and_names() -> None:
    for i, robot in enumerate(ROBOTS):
        kind = ROBOT_KINDS[i % len(ROBOT_KINDS)]
        assert robot.name == f"gen-{kind}-{i:02d}"
        assert robot == generate_robot(i, 0, kind)
    assert generate_robots(5, 0) == ROBOTS[:5]
    assert generate_robots(4, 1) != ROBOTS[:4]
    only = generate_robots(3, 0, ["irregular-asym"])
    assert [r.name for r in only] == [f"gen-irregular-asym-{i:02d}" for i in range(3)]


def _check_robot(robot: Robot, kind: str) -> None:
    positions = robot.wheel_positions_m
    assert float(np.linalg.norm(positions, axis=1).max()) <= 0.33 + 1e-12
    gaps = np.linalg.norm(positions[:, None] - positions[None, :], axis=-1)
    gaps[np.diag_indices(robot.n_wheels)] = np.inf
    assert float(gaps.min()) >= 0.15 - 1e-12
    assert 0.06 <= robot.wheel_radius_m <= 0.09
    lo, hi = np.degrees(robot.steer_min_rad), np.degrees(robot.steer_max_rad)
    assert np.all((lo >= -170.0 - 1e-9) & (lo <= -100.0 + 1e-9))
    assert np.all((hi >= 100.0 - 1e-9) & (hi <= 170.0 + 1e-9))
    assert np.all(robot.steer_range_rad >= math.radians(200.0) - 1e-9)
    if kind.startswith("rect"):
        assert robot.n_wheels == 4
        a, b = np.abs(positions[0])
        assert 0.15 <= a <= 0.25
        assert 0.12 <= b <= 0.22
        np.testing.assert_array_equal(np.abs(positions), np.tile([a, b], (4, 1)))
    else:
        assert robot.n_wheels in (2, 3, 5, 6)
        radii = np.linalg.norm(positions, axis=1)
        assert np.all(radii >= 0.18 - 1e-3)
    if kind.endswith("-sym"):
        assert np.all(lo == lo[0])
        np.testing.assert_array_equal(-robot.steer_min_rad, robot.steer_max_rad)
    else:
        assert float(np.max(np.abs(np.abs(lo) - hi))) >= 20.0 - 1e-9


@pytest.mark.parametrize("i", range(len(ROBOTS)))
def test_generated_robots_keep_the_rules(i: int) -> None:
    _check_robot(ROBOTS[i], ROBOT_KINDS[i % len(ROBOT_KINDS)])


def test_irregular_robots_cycle_through_the_wheel_counts() -> None:
    for kind in ("irregular-sym", "irregular-asym"):
        counts = [r.n_wheels for r in ROBOTS[:16] if r.name.startswith(f"gen-{kind}-")]
        assert sorted(counts) == [2, 3, 5, 6]
    only = generate_robots(4, 7, ["irregular-sym"])
    assert sorted(r.n_wheels for r in only) == [2, 3, 5, 6]


@settings(max_examples=25, deadline=None)
@given(
    index=st.integers(0, 500),
    seed=st.integers(0, 2**32),
    kind=st.sampled_from(ROBOT_KINDS),
)
def test_any_seed_gives_a_valid_robot(index: int, seed: int, kind: str) -> None:
    _check_robot(generate_robot(index, seed, kind), kind)


# -- files -------------------------------------------------------------------------------------
def test_files_round_trip(tmp_path: Path, sweeps: dict[int, list[GeneratedCourse]]) -> None:
    courses = sweeps[0][: len(FAMILIES) + 1]
    robots = ROBOTS[: len(ROBOT_KINDS) * 2]
    written = write_generated(tmp_path / "out", courses, robots)
    assert set(written) == {"courses", "robots"}
    assert written["courses"] == [tmp_path / "out" / "courses" / f"{c.name}.toml" for c in courses]
    assert written["robots"] == [tmp_path / "out" / "robots" / f"{r.name}.toml" for r in robots]
    for path, robot in zip(written["robots"], robots, strict=True):
        assert Robot.from_toml(path) == robot
    for path, course in zip(written["courses"], courses, strict=True):
        assert path.read_text(encoding="utf-8") == course.text
        loaded, built = load_scenario(path), course.scenario()
        assert loaded.source == str(path)
        assert loaded.name == built.name == course.name
        np.testing.assert_array_equal(loaded.start_pose, built.start_pose)
        assert loaded.goals == built.goals
        assert loaded.time_limit_s == built.time_limit_s
        assert loaded.nominal_travel_time_s == built.nominal_travel_time_s
        assert loaded.jitter_m == built.jitter_m
        np.testing.assert_array_equal(loaded.costmap.grid.occupied, built.costmap.grid.occupied)


def test_write_generated_refuses_repeated_names(tmp_path: Path) -> None:
    robot = ROBOTS[0]
    with pytest.raises(ConfigurationError, match="repeated: gen-rect-sym-00"):
        write_generated(tmp_path, [], [robot, robot])
    assert not (tmp_path / "robots").exists()


# -- bad arguments -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: generate_course(0, 0, "maze", "free"), "posts, corridor, bays, open"),
        (lambda: generate_course(0, 0, "posts", "fixed"), "free, held, changing"),
        (lambda: generate_course(-1, 0, "posts", "free"), "index"),
        (lambda: generate_course(0, -3, "posts", "free"), "seed"),
        (lambda: generate_courses(0), "n: must be an integer >= 1"),
        (lambda: generate_courses(2, -1), "seed: must be an integer >= 0"),
        (lambda: generate_courses(2, True), "seed"),  # type: ignore[arg-type]
        (lambda: generate_courses(2, 0, ["posts", "slalom"]), "posts, corridor, bays, open"),
        (lambda: generate_courses(2, 0, []), "posts, corridor, bays, open"),
        (lambda: generate_courses(2, 0, FAMILIES, ["free", "x"]), "free, held, changing"),
        (lambda: generate_robot(0, 0, "square"), ", ".join(ROBOT_KINDS)),
        (lambda: generate_robots(0), "n: must be an integer >= 1"),
        (lambda: generate_robots(1, -1), "seed"),
        (lambda: generate_robots(1, 0, ["rect-sym", "tri"]), ", ".join(ROBOT_KINDS)),
    ],
)
def test_bad_arguments_raise_configuration_errors(call: object, match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        call()  # type: ignore[operator]


def test_a_single_name_counts_as_one() -> None:
    (course,) = generate_courses(1, 0, "corridor", "held")
    assert course.name == "corridor-held-000"
    assert generate_robots(2, 0, "rect-asym")[1].name == "gen-rect-asym-01"


def test_a_course_that_never_validates_names_the_reason(monkeypatch: pytest.MonkeyPatch) -> None:
    from mpc4wis.sim import generator

    def refuse(scenario: Scenario) -> float:
        raise generator._RedrawError("the test refuses every draw")

    monkeypatch.setattr(generator, "_checked", refuse)
    with pytest.raises(ConfigurationError, match=r"no valid draw in 25 attempts.*refuses"):
        generate_course(0, 0, "posts", "free")


@settings(max_examples=6, deadline=None)
@given(
    index=st.integers(0, 10_000),
    seed=st.integers(0, 2**40),
    family=st.sampled_from(FAMILIES),
    headings=st.sampled_from(HEADINGS),
)
def test_any_seed_gives_a_valid_course(index: int, seed: int, family: str, headings: str) -> None:
    scenario = generate_course(index, seed, family, headings).scenario()
    costmap = scenario.costmap
    assert float(costmap.clearance_at(scenario.goal_positions_m).min()) >= 0.6
    assert float(costmap.clearance_at(scenario.nominal_path()).min()) >= 0.55
