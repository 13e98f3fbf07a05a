from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from mpc4wis.errors import ConfigurationError
from mpc4wis.planning.global_planner import GlobalPlanner
from mpc4wis.planning.interfaces import Goal
from mpc4wis.sim.scenarios import (
    SCENARIO_NAMES,
    Scenario,
    estimate_travel_time_s,
    load_scenario,
    parse_scenario,
    scenario_path,
)

#: The paper's simulated travel times of the best configurations (Table II), in [s].
PAPER_TRAVEL_TIME_S = {"rectangle": 40.0, "figure-x": 55.0, "figure-8": 37.0, "maze": 125.0}


@pytest.fixture(scope="module", params=SCENARIO_NAMES)
def scenario(request: pytest.FixtureRequest) -> Scenario:
    return load_scenario(request.param)


# -- the shipped scenarios ---------------------------------------------------------------------
def test_the_names_are_the_papers() -> None:
    assert SCENARIO_NAMES == ("rectangle", "figure-x", "figure-8", "maze")


def test_every_scenario_loads_with_free_start_and_goals(scenario: Scenario) -> None:
    costmap = scenario.costmap
    assert not costmap.collides(scenario.start_pose, costmap.robot_radius_m)
    goals = scenario.goal_positions_m
    assert np.all(costmap.is_free(goals))
    assert scenario.goals[-1].stop
    assert scenario.time_limit_s >= 2 * scenario.nominal_travel_time_s
    assert scenario.nominal_travel_time_s == PAPER_TRAVEL_TIME_S[scenario.name]


def test_consecutive_goals_are_connected_by_the_global_planner(scenario: Scenario) -> None:
    planner = GlobalPlanner(scenario.costmap)
    points = [scenario.start_pose[:2], *(g.xy for g in scenario.goals)]
    for a, b in itertools.pairwise(points):
        path = planner.plan(a, b)
        np.testing.assert_array_equal(path[0], a)
        np.testing.assert_array_equal(path[-1], b)
        assert np.all(scenario.costmap.cost_at(path, "bilinear") < 1.0)


def test_corridors_leave_room_for_the_robot(scenario: Scenario) -> None:
    path = scenario.nominal_path()
    # Corridors >= 1.2 m wide: the path keeps more than 0.55 m from every obstacle.
    assert scenario.costmap.clearance_at(path, "bilinear").min() > 0.55


def test_paths_are_sized_to_the_papers_travel_times(scenario: Scenario) -> None:
    estimate = scenario.estimate_travel_time_s()
    assert estimate == pytest.approx(PAPER_TRAVEL_TIME_S[scenario.name], rel=0.1)
    # A straight-line check of the estimate: the polyline through the goals at 0.5 m/s.
    points = np.vstack([scenario.start_pose[:2], scenario.goal_positions_m])
    straight_s = float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum()) / 0.5
    assert straight_s <= estimate <= straight_s * 1.25


def _segments(scenario: Scenario) -> list[tuple[Goal, Goal]]:
    return list(zip(scenario.goals[:-1], scenario.goals[1:], strict=True))


def test_the_maze_forces_every_manoeuvre_the_paper_lists() -> None:
    maze = load_scenario("maze")
    in_place, sideways, backwards, reversals = 0, 0, 0, 0
    for a, b in _segments(maze):
        travel = b.xy - a.xy
        if np.linalg.norm(travel) < 1e-6:
            if a.yaw_rad is not None and b.yaw_rad is not None:
                in_place += abs(math.remainder(b.yaw_rad - a.yaw_rad, 2 * math.pi)) > 1.0
            continue
        direction = math.atan2(travel[1], travel[0])
        if a.yaw_rad is not None and b.yaw_rad is not None and a.yaw_rad == b.yaw_rad:
            off = abs(math.remainder(direction - b.yaw_rad, 2 * math.pi))
            sideways += abs(off - math.pi / 2) < 0.1  # heading held across the travel
            backwards += off > math.pi - 0.1  # heading held against the travel
    headings = [
        math.atan2(*(b.xy - a.xy)[::-1])
        for a, b in _segments(maze)
        if np.linalg.norm(b.xy - a.xy) > 1e-6
    ]
    for h0, h1 in itertools.pairwise(headings):
        reversals += abs(math.remainder(h1 - h0, 2 * math.pi)) > math.pi - 0.1
    turns = sum(
        0.3 < abs(math.remainder(h1 - h0, 2 * math.pi)) < math.pi - 0.1
        for h0, h1 in itertools.pairwise(headings)
    )
    assert in_place >= 2
    assert sideways >= 2
    assert backwards >= 2
    assert reversals >= 1
    assert turns >= 6


def test_the_figure_8_holds_the_heading_so_the_travel_turns_round_the_robot() -> None:
    fig8 = load_scenario("figure-8")
    assert all(g.yaw_rad == pytest.approx(math.pi / 2) for g in fig8.goals)
    points = np.vstack([fig8.start_pose[:2], fig8.goal_positions_m])
    chords = np.diff(points, axis=0)
    # Direction of travel in the body frame (heading north) along each quarter loop.
    body = np.degrees(np.arctan2(chords[:, 1], chords[:, 0])) - 90.0
    body = (body + 180.0) % 360.0 - 180.0
    # Each loop's quarters run along all four body diagonals: the velocity turns once
    # round the robot and passes both rear diagonals, where the ±130° planes lie.
    np.testing.assert_allclose(np.sort(body), [-135, -135, -45, -45, 45, 45, 135, 135], atol=1)
    assert body[:4].tolist() != body[4:].tolist()  # the loops turn opposite ways


def test_free_headings_are_none() -> None:
    figure_x = load_scenario("figure-x")
    assert [g.yaw_rad for g in figure_x.goals[:-1]] == [None] * 5
    assert figure_x.goals[-1].yaw_rad == pytest.approx(math.radians(45.0))
    assert figure_x.goals[0].yaw_tolerance_rad == pytest.approx(math.radians(20.0))


def test_the_rectangle_holds_the_heading_so_two_legs_run_along_the_rear_diagonals() -> None:
    rectangle = load_scenario("rectangle")
    heading = math.radians(45.0)
    assert rectangle.start_pose[2] == pytest.approx(heading)
    assert all(g.yaw_rad == pytest.approx(heading) for g in rectangle.goals)
    points = np.vstack([rectangle.start_pose[:2], rectangle.goal_positions_m])
    chords = np.diff(points, axis=0)
    body = np.degrees(np.arctan2(chords[:, 1], chords[:, 0]) - heading)
    body = (body + 180.0) % 360.0 - 180.0
    np.testing.assert_allclose(body, [-45.0, 45.0, 135.0, -135.0], atol=1e-9)


# -- jitter ----------------------------------------------------------------------------------
def test_jitter_is_seeded_small_and_stays_in_free_space(scenario: Scenario) -> None:
    a = scenario.jittered(np.random.default_rng(1))
    b = scenario.jittered(np.random.default_rng(1))
    c = scenario.jittered(np.random.default_rng(2))
    np.testing.assert_array_equal(a.goal_positions_m, b.goal_positions_m)
    assert not np.allclose(a.goal_positions_m, c.goal_positions_m)
    moved = np.linalg.norm(a.goal_positions_m - scenario.goal_positions_m, axis=1)
    assert np.all(moved <= scenario.jitter_m + 1e-12)
    assert np.mean(moved) > 0.3 * scenario.jitter_m
    assert np.all(a.costmap.is_free(a.goal_positions_m))
    assert [g.yaw_rad for g in a.goals] == [g.yaw_rad for g in scenario.goals]
    np.testing.assert_array_equal(a.start_pose, scenario.start_pose)
    assert a.goal_positions_m is not scenario.goal_positions_m


def test_jitter_keeps_in_place_rotations_in_place() -> None:
    maze = load_scenario("maze").jittered(np.random.default_rng(5))
    original = load_scenario("maze")
    for (a, b), (oa, ob) in zip(_segments(maze), _segments(original), strict=True):
        if np.linalg.norm(ob.xy - oa.xy) < 1e-9:
            np.testing.assert_array_equal(a.xy, b.xy)


def test_jitter_never_moves_a_goal_towards_a_wall_into_the_lethal_zone() -> None:
    text = scenario_path("rectangle").read_text()
    # A goal 0.36 m from the island: most displacements towards it would be refused.
    text = text.replace("x_m = 6.0\ny_m = 0.0", "x_m = 3.0\ny_m = 0.64")
    tight = parse_scenario(text.replace("jitter_m = 0.08", "jitter_m = 0.1"))
    for seed in range(30):
        jittered = tight.jittered(np.random.default_rng(seed))
        assert np.all(jittered.costmap.is_free(jittered.goal_positions_m))


# -- user files and errors -------------------------------------------------------------------
def test_a_user_file_works_wherever_a_name_does(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(scenario_path("figure-8").read_text().replace('"figure-8"', '"mine"'))
    for arg in (path, str(path)):
        mine = load_scenario(arg)
        assert mine.name == "mine" and mine.source == str(path)
        assert len(mine.goals) == len(load_scenario("figure-8").goals)


MINIMAL = """
name = "tiny"
time_limit_s = 60.0

[map]
bounds_m = [0.0, 0.0, 6.0, 4.0]
border_m = 0.1

[start]
x_m = 1.0
y_m = 1.0
yaw_deg = 0.0

[[goals]]
x_m = 5.0
y_m = 3.0
"""


def test_a_minimal_file_gets_defaults_and_an_estimated_time() -> None:
    tiny = parse_scenario(MINIMAL)
    assert tiny.goals == (Goal(5.0, 3.0, None, 0.25, math.radians(20.0), True),)
    straight_s = math.hypot(4.0, 2.0) / 0.5
    assert tiny.nominal_travel_time_s == pytest.approx(straight_s + 0.5, rel=0.05)
    assert tiny.costmap.grid.resolution_m == 0.05


def test_an_ascii_map_can_replace_the_bounds() -> None:
    text = MINIMAL.replace(
        "bounds_m = [0.0, 0.0, 6.0, 4.0]\nborder_m = 0.1",
        'resolution_m = 0.5\norigin_m = [0.0, 0.0]\nrows = [\n  "############",\n'
        + '  "#..........#",\n' * 6
        + '  "############",\n]',
    ).replace("x_m = 5.0\ny_m = 3.0", "x_m = 3.0\ny_m = 2.0")
    tiny = parse_scenario(text)
    assert tiny.costmap.grid.shape == (8, 12)
    assert tiny.costmap.grid.occupied[0].all() and not tiny.costmap.grid.occupied[3, 3]


def test_unknown_names_list_the_valid_ones() -> None:
    with pytest.raises(ConfigurationError, match=r"rectangle, figure-x, figure-8, maze"):
        load_scenario("figure-9")


def test_a_missing_file_is_reported(tmp_path: Path) -> None:
    with pytest.raises(ConfigurationError, match="no scenario file"):
        load_scenario(tmp_path / "nothing.toml")


@pytest.mark.parametrize(
    "old, new, key, line",
    [
        ("time_limit_s = 60.0", 'time_limit_s = "long"', "time_limit_s", 3),
        ("time_limit_s = 60.0", "time_limt_s = 60.0", "time_limt_s", 3),
        ("y_m = 1.0", "", r"start\.y_m", 9),  # missing: the table's line
        ("yaw_deg = 0.0", "yaw_deg = true", r"start\.yaw_deg", 12),
        ("y_m = 3.0", 'y_m = 3.0\nyaw_deg = "north"', r"goals\[0\]\.yaw_deg", 17),
        ("y_m = 3.0", "y_m = 3.0\nstop = 1", r"goals\[0\]\.stop", 17),
        ("y_m = 3.0", "y_m = 3.0\nspeed = 1", r"goals\[0\]\.speed", 17),
        ("x_m = 5.0", "x_m = 5.95", r"goals\[0\]\.x_m", 15),
        ("x_m = 1.0", "x_m = 0.1", r"start\.x_m", 10),
        ("border_m = 0.1", "border_m = -0.1", r"map\.border_m", 7),
        (
            "border_m = 0.1",
            'rectangles = [\n  [1.0, 2.0, 1.5, 2.5],  # "a" [box]\n]\nborder_m = -0.1',
            r"map\.border_m",
            10,
        ),
        (
            "bounds_m = [0.0, 0.0, 6.0, 4.0]",
            'origin_m = [0.0, 0.0]\nrows = [\n  "#[##",\n  "#..#",\n]',
            r"map\.border_m",
            11,
        ),
        ("bounds_m = [0.0, 0.0, 6.0, 4.0]", "bounds_m = [0.0, 0.0, 6.0]", r"map\.bounds_m", 6),
        (
            "bounds_m = [0.0, 0.0, 6.0, 4.0]",
            "bounds_m = [0, 0, 6, 4]\ncircles = [[1, 2]]",
            r"map\.circles",
            7,
        ),
    ],
)
def test_schema_errors_name_the_key_and_its_line(old: str, new: str, key: str, line: int) -> None:
    assert old in MINIMAL
    text = MINIMAL.replace(old, new, 1)
    with pytest.raises(ConfigurationError, match=rf"mine\.toml, line {line}: {key}\b"):
        parse_scenario(text, source="mine.toml")


def test_the_second_goal_is_located_by_its_own_table() -> None:
    text = MINIMAL + '\n[[goals]]\nx_m = 2.0\ny_m = "up"\n'
    with pytest.raises(ConfigurationError, match=r"line 20: goals\[1\]\.y_m"):
        parse_scenario(text, source="mine.toml")


def test_toml_syntax_errors_give_line_and_column(tmp_path: Path) -> None:
    path = tmp_path / "broken.toml"
    path.write_text(MINIMAL.replace("x_m = 5.0", "x_m = 5.0.0"))
    with pytest.raises(ConfigurationError, match=r"broken\.toml: not valid TOML.*line 15"):
        load_scenario(path)


@pytest.mark.parametrize(
    "text, match",
    [
        (MINIMAL.split("[[goals]]")[0], "goals"),
        (MINIMAL.replace("[start]", "[begin]"), r"begin"),
        (MINIMAL.replace("x_m = 5.0\ny_m = 3.0", "x_m = 5.0\ny_m = 9.0"), r"goals\[0\]"),
    ],
)
def test_missing_or_misplaced_tables_are_reported(text: str, match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        parse_scenario(text)


def test_disconnected_goals_are_a_configuration_error() -> None:
    walled = MINIMAL.replace("border_m = 0.1", "border_m = 0.1\nwalls = [[3.0, 0.0, 3.0, 4.0]]")
    cases = ((walled, 16), (walled.replace("[map]", "nominal_travel_time_s = 9.0\n[map]"), 17))
    for text, line in cases:
        with pytest.raises(ConfigurationError, match=rf"line {line}: goals\[0\]\.x_m.*not conn"):
            parse_scenario(text, source="mine.toml")


def test_estimate_function_matches_the_method() -> None:
    rectangle = load_scenario("rectangle")
    assert estimate_travel_time_s(rectangle) == rectangle.estimate_travel_time_s()
    faster = rectangle.estimate_travel_time_s(max_speed_m_s=1.0)
    assert faster < rectangle.estimate_travel_time_s()
