from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from mpc4wis.errors import ConfigurationError
from mpc4wis.io.ros_map import save_ros_map
from mpc4wis.planning.costmap import Costmap, OccupancyGrid
from mpc4wis.planning.global_planner import GlobalPlanner
from mpc4wis.schema import MAX_TIME_LIMIT_S
from mpc4wis.sim.missions import MIN_TIME_LIMIT_S, load_goals, load_mission, parse_pose
from mpc4wis.sim.scenarios import load_scenario, scenario_path

RESOLUTION_M = 0.1
ORIGIN_M = (-1.0, -1.0)
#: In the room's free space, on either side of its inner wall, and inside a closed box.
LEFT_XY, RIGHT_XY, BOXED_XY = (0.0, 0.0), (4.5, 3.0), (5.8, 0.3)


def room_grid() -> OccupancyGrid:
    """An 8 m x 5 m room: a wall at x = 3 with a gap above y = 2.6, a closed box at x ~ 5.8."""
    occ = np.zeros((50, 80), dtype=bool)
    occ[[0, -1], :] = occ[:, [0, -1]] = True
    occ[:36, 40] = True
    occ[5:21, 60] = occ[5:21, 75] = occ[5, 60:76] = occ[20, 60:76] = True
    return OccupancyGrid(occ, RESOLUTION_M, np.array(ORIGIN_M))


@pytest.fixture
def room_yaml(tmp_path: Path) -> Path:
    path = tmp_path / "room.yaml"
    save_ros_map(room_grid(), path)
    return path


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


GOALS = """
[start]
x_m = 0.0
y_m = 0.0
yaw_deg = 90.0

[goal_defaults]
xy_tolerance_m = 0.3

[[goals]]
x_m = 1.0
y_m = 3.0

[[goals]]
x_m = 4.5
y_m = 3.0
yaw_deg = -90.0
xy_tolerance_m = 0.2
"""

MAZE_GOALS = """
[[goals]]
x_m = 7.0
y_m = 1.25

[[goals]]
x_m = 12.75
y_m = 3.75
yaw_deg = 90.0
"""


# -- parse_pose ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("1,2", (1.0, 2.0, None)),
        (" 1.5 , -2 , 90 ", (1.5, -2.0, math.pi / 2)),
        ("1,2,none", (1.0, 2.0, None)),
        ("1,2,None", (1.0, 2.0, None)),
        ("0,0,270", (0.0, 0.0, -math.pi / 2)),
    ],
)
def test_parse_pose(text: str, expected: tuple[float, float, float | None]) -> None:
    x, y, yaw = parse_pose(text)
    assert (x, y) == expected[:2]
    if expected[2] is None:
        assert yaw is None
    else:
        assert yaw == pytest.approx(expected[2])


@pytest.mark.parametrize("text", ["1", "1,2,3,4", "a,2", "1,2,north", "1,nan", "inf,0", ""])
def test_a_bad_pose_names_the_option_and_the_form(text: str) -> None:
    with pytest.raises(ConfigurationError, match=r"^--start: expected X,Y or X,Y,YAW_DEG"):
        parse_pose(text, "--start")
    with pytest.raises(ConfigurationError, match=r"^--goal: expected .*got"):
        parse_pose(text)


# -- load_goals ------------------------------------------------------------------------------
def test_load_goals_reads_start_defaults_and_goals(tmp_path: Path) -> None:
    costmap = Costmap(room_grid())
    goals, start = load_goals(write(tmp_path / "g.toml", GOALS), costmap)
    assert start is not None
    np.testing.assert_allclose(start, [0.0, 0.0, math.pi / 2])
    assert [(g.x_m, g.y_m) for g in goals] == [(1.0, 3.0), RIGHT_XY]
    assert goals[0].yaw_rad is None
    assert goals[0].xy_tolerance_m == 0.3
    assert goals[1].xy_tolerance_m == 0.2
    assert goals[1].yaw_rad == pytest.approx(-math.pi / 2)
    assert [g.stop for g in goals] == [False, True]


def test_load_goals_without_a_start(tmp_path: Path) -> None:
    goals, start = load_goals(
        write(tmp_path / "g.toml", MAZE_GOALS), load_scenario("maze").costmap
    )
    assert start is None
    assert len(goals) == 2


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        (
            "x_m = 4.5\ny_m = 3.0",
            "x_m = 3.0\ny_m = 1.0",
            r"line 15: goals\[1\]\.x_m: goal \(3.0, 1.0\) is closer than",
        ),
        ("x_m = 0.0", "x_m = 3.0", r"line 3: start\.x_m: the start \(3.0, 0.0\) is closer"),
        ("xy_tolerance_m = 0.2", "xy_tol = 0.2", r"goals\[1\]\.xy_tol: unknown key"),
        ("yaw_deg = -90.0", 'yaw_deg = "west"', r"goals\[1\]\.yaw_deg: expected a number, or"),
        ("[goal_defaults]", "[defaults]", r"defaults: unknown table"),
    ],
)
def test_goals_file_errors_name_the_key(tmp_path: Path, old: str, new: str, match: str) -> None:
    path = write(tmp_path / "g.toml", GOALS.replace(old, new))
    with pytest.raises(ConfigurationError, match=match) as info:
        load_goals(path, Costmap(room_grid()))
    assert str(info.value).startswith(f"goals file {path}")


def test_a_goals_file_needs_goals(tmp_path: Path) -> None:
    path = write(tmp_path / "g.toml", "[start]\nx_m = 0.0\ny_m = 0.0\n")
    with pytest.raises(
        ConfigurationError, match=r"goals: missing; add at least one \[\[goals\]\]"
    ):
        load_goals(path, Costmap(room_grid()))


def test_a_missing_goals_file_is_reported(tmp_path: Path) -> None:
    with pytest.raises(ConfigurationError, match=r"goals file .*none\.toml: cannot be read"):
        load_goals(tmp_path / "none.toml", Costmap(room_grid()))


# -- load_mission: which pieces --------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({}, r"exactly one of --scenario NAME_OR_FILE and --map FILE \(or --goal.*got neither"),
        ({"scenario": "maze", "map_path": "m.yaml"}, r"exactly one of .* got both"),
        ({"scenario": "maze", "goal": "1,1", "goals_path": "g.toml"}, r"--goal .* or --goals"),
        ({"scenario": "maze", "robot_radius_m": -0.1}, r"--robot-radius: must be a finite"),
        ({"scenario": "maze", "robot_radius_m": math.nan}, r"--robot-radius: must be a finite"),
        ({"map_path": "m.yaml"}, r"--map m.yaml: a map has no goals; give --goal"),
        ({"map_path": "m.png", "goal": "1,1"}, r"expected a ROS map .yaml or .* got '.png'"),
        ({"scenario": "nowhere", "goal": "1,1"}, r"unknown scenario 'nowhere'"),
    ],
)
def test_pieces_that_do_not_make_a_mission(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        load_mission(**kwargs)  # type: ignore[arg-type]


def test_a_scenario_alone_is_the_scenario() -> None:
    assert load_mission(scenario="maze") is load_scenario("maze")


def test_a_goal_replaces_a_shipped_scenarios_goals() -> None:
    maze = load_scenario("maze")
    mission = load_mission(scenario="maze", goal="12.75,3.75,90")
    assert mission.name == "maze+goal"
    assert not mission.shipped
    assert len(mission.goals) == 1
    (goal,) = mission.goals
    assert (goal.x_m, goal.y_m, goal.stop) == (12.75, 3.75, True)
    assert goal.yaw_rad == pytest.approx(math.pi / 2)
    np.testing.assert_array_equal(mission.start_pose, maze.start_pose)
    assert mission.costmap is maze.costmap
    assert (mission.time_limit_s, mission.jitter_m) == (maze.time_limit_s, maze.jitter_m)
    # about 14 m of path: far less than the whole maze
    assert 20.0 < mission.nominal_travel_time_s < 0.5 * maze.nominal_travel_time_s


def test_a_goals_file_replaces_a_scenarios_goals_and_start(tmp_path: Path) -> None:
    path = write(
        tmp_path / "east.toml", "[start]\nx_m = 2.0\ny_m = 1.25\nyaw_deg = 180.0\n" + MAZE_GOALS
    )
    mission = load_mission(scenario="maze", goals_path=path)
    assert mission.name == "maze+east"
    assert [(g.x_m, g.y_m) for g in mission.goals] == [(7.0, 1.25), (12.75, 3.75)]
    np.testing.assert_allclose(mission.start_pose, [2.0, 1.25, math.pi])
    started = load_mission(scenario="maze", goals_path=path, start="1.25,1.25,0")
    np.testing.assert_allclose(started.start_pose, [1.25, 1.25, 0.0])
    assert started.nominal_travel_time_s > mission.nominal_travel_time_s


def test_a_start_alone_keeps_the_scenarios_goals() -> None:
    maze = load_scenario("maze")
    mission = load_mission(scenario="maze", start="2,1.25")
    assert mission.name == "maze+start"
    assert mission.goals == maze.goals
    np.testing.assert_allclose(mission.start_pose, [2.0, 1.25, 0.0])
    assert mission.nominal_travel_time_s < maze.nominal_travel_time_s


def test_a_robot_radius_rebuilds_a_scenarios_costmap() -> None:
    mission = load_mission(scenario="maze", goal="4,1.25", robot_radius_m=0.4)
    assert mission.costmap.robot_radius_m == 0.4
    assert mission.costmap.inflation_radius_m == pytest.approx(0.65)
    assert load_scenario("maze").costmap.robot_radius_m == 0.3
    # the maze's goal 1 (5.3, 1.7) passes a baffle top 0.7 m below it: not for a 0.8 m robot
    with pytest.raises(ConfigurationError, match=r"^--robot-radius 0.8: goal \(5.3, 1.7\)"):
        load_mission(scenario="maze", robot_radius_m=0.8)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"goal": "5.3,0.5"}, r"^--goal 5.3,0.5: goal \(5.3, 0.5\) is closer than robot_radius_m"),
        (
            {"goal": "4,1.25", "start": "0.1,1"},
            r"^--start 0.1,1: the start \(0.1, 1.0\) is closer",
        ),
        ({"goal": "4,1.25", "start": "1,x"}, r"^--start: expected X,Y or X,Y,YAW_DEG"),
        ({"goal": "40,1.25"}, r"^--goal 40,1.25: goal \(40.0, 1.25\) .* outside the map"),
    ],
)
def test_option_errors_name_the_option(kwargs: dict[str, str], match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        load_mission(scenario="maze", **kwargs)  # type: ignore[arg-type]


# -- load_mission on a ROS map ---------------------------------------------------------------
def test_a_ros_map_round_trip_makes_a_mission_the_planner_can_drive(
    room_yaml: Path, tmp_path: Path
) -> None:
    goals = write(tmp_path / "goals.toml", GOALS)
    mission = load_mission(map_path=room_yaml, goals_path=goals)
    assert mission.name == "room+goals"
    assert mission.source == str(room_yaml)
    assert mission.jitter_m == 0.0
    np.testing.assert_array_equal(mission.costmap.grid.occupied, room_grid().occupied)
    assert mission.costmap.robot_radius_m == 0.3
    assert mission.costmap.inflation_radius_m == 0.55
    np.testing.assert_allclose(mission.start_pose, [0.0, 0.0, math.pi / 2])
    planner = GlobalPlanner(mission.costmap)
    previous = mission.start_pose[:2]
    for goal in mission.goals:
        path = planner.plan(previous, goal.xy)
        np.testing.assert_array_equal(path[-1], goal.xy)
        assert np.all(mission.costmap.cost_at(path, "bilinear") < 1.0)
        previous = goal.xy
    # from the start to the east of the wall at x = 3: through the gap above y = 2.6
    crossing = planner.plan(mission.start_pose[:2], (4.5, 0.0))
    at_wall = crossing[np.abs(crossing[:, 0] - 3.05) < 0.1]
    assert len(at_wall) > 0
    assert at_wall[:, 1].min() > 2.6 + 0.3
    straight_m = math.dist(LEFT_XY, (1.0, 3.0)) + math.dist((1.0, 3.0), RIGHT_XY)
    assert mission.nominal_travel_time_s > straight_m / 0.5
    assert mission.time_limit_s == pytest.approx(
        min(MAX_TIME_LIMIT_S, max(MIN_TIME_LIMIT_S, 10 * mission.nominal_travel_time_s))
    )
    assert mission.time_limit_s > MIN_TIME_LIMIT_S


def test_a_short_mission_gets_the_shortest_time_limit(room_yaml: Path) -> None:
    mission = load_mission(map_path=room_yaml, goal="0.5,0", start="0,0,0")
    assert mission.name == "room+goal"
    assert mission.time_limit_s == MIN_TIME_LIMIT_S
    np.testing.assert_array_equal(mission.start_pose, [0.0, 0.0, 0.0])


def test_a_ros_map_needs_a_start(room_yaml: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigurationError, match=r"no start pose; give --start X,Y,YAW_DEG$"):
        load_mission(map_path=room_yaml, goal="1,1")
    no_start = write(tmp_path / "g.toml", "[[goals]]" + GOALS.split("[[goals]]", 1)[1])
    with pytest.raises(ConfigurationError, match=r"--start X,Y,YAW_DEG or a \[start\] table"):
        load_mission(map_path=room_yaml, goals_path=no_start)


def test_a_robot_radius_overrides_a_ros_maps_default(room_yaml: Path) -> None:
    mission = load_mission(map_path=room_yaml, goal="1,1", start="0,0,0", robot_radius_m=0.45)
    assert mission.costmap.robot_radius_m == 0.45
    assert mission.costmap.inflation_radius_m == pytest.approx(0.7)


def test_a_goal_in_a_closed_box_is_not_connected(room_yaml: Path, tmp_path: Path) -> None:
    boxed = "{},{}".format(*BOXED_XY)
    with pytest.raises(
        ConfigurationError, match=rf"^--goal {boxed}: goal \(5.8, 0.3\) is not connected to the"
    ):
        load_mission(map_path=room_yaml, goal=boxed, start="0,0,0")
    path = write(
        tmp_path / "g.toml", GOALS.replace("x_m = 4.5\ny_m = 3.0", "x_m = 5.8\ny_m = 0.3")
    )
    with pytest.raises(
        ConfigurationError,
        match=r"goals file .*g\.toml, line 15: goals\[1\]\.x_m: goal \(5.8, 0.3\) is not "
        r"connected to the previous goal",
    ):
        load_mission(map_path=room_yaml, goals_path=path)


def test_a_bad_ros_map_is_reported(tmp_path: Path) -> None:
    with pytest.raises(ConfigurationError, match=r"ROS map file .*none\.yaml: cannot be read"):
        load_mission(map_path=tmp_path / "none.yaml", goal="1,1", start="0,0,0")


# -- load_mission on a scenario-format map ---------------------------------------------------
MAP_TOML = """
[map]
resolution_m = 0.1
bounds_m = [0.0, 0.0, 6.0, 4.0]
border_m = 0.1
circles = [[3.0, 2.0, 0.5]]

[start]
x_m = 1.0
y_m = 2.0
yaw_deg = 0.0
"""


def test_a_toml_map_gives_its_map_and_start(tmp_path: Path) -> None:
    path = write(tmp_path / "hall.toml", MAP_TOML)
    mission = load_mission(map_path=path, goal="5,2")
    assert mission.name == "hall+goal"
    np.testing.assert_array_equal(mission.start_pose, [1.0, 2.0, 0.0])
    assert mission.costmap.grid.bounds_m == (0.0, 0.0, 6.0, 4.0)
    assert mission.costmap.collides(np.array([3.0, 2.0, 0.0]), 0.1)
    assert mission.jitter_m == 0.0
    moved = load_mission(map_path=path, goal="5,2", start="1,1,45", robot_radius_m=0.2)
    np.testing.assert_allclose(moved.start_pose, [1.0, 1.0, math.pi / 4])
    assert moved.costmap.robot_radius_m == 0.2


def test_a_whole_scenario_file_serves_as_a_map() -> None:
    maze = load_scenario("maze")
    mission = load_mission(map_path=scenario_path("maze"), goal="12.75,1.25")
    assert mission.name == "maze+goal"
    np.testing.assert_array_equal(mission.costmap.grid.occupied, maze.costmap.grid.occupied)
    np.testing.assert_array_equal(mission.start_pose, maze.start_pose)
    assert mission.jitter_m == 0.0
    assert mission.time_limit_s == pytest.approx(10 * mission.nominal_travel_time_s)


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        (
            "[start]\nx_m = 1.0",
            "[start]\nx_m = 3.0",
            r"line 9: start\.x_m: the start \(3.0, 2.0\)",
        ),
        ("border_m", "border", r"map\.border: unknown key; did you mean border_m"),
        ("[map]", "[mapp]", r"mapp: unknown table"),
    ],
)
def test_toml_map_errors_name_the_key(tmp_path: Path, old: str, new: str, match: str) -> None:
    path = write(tmp_path / "hall.toml", MAP_TOML.replace(old, new))
    with pytest.raises(ConfigurationError, match=match) as info:
        load_mission(map_path=path, goal="5,2")
    assert str(info.value).startswith(f"map file {path}")


def test_a_toml_maps_start_is_not_needed_with_another(tmp_path: Path) -> None:
    path = write(tmp_path / "hall.toml", MAP_TOML.replace("x_m = 1.0", "x_m = 3.0"))
    mission = load_mission(map_path=path, goal="5,2", start="1,2,0")
    np.testing.assert_array_equal(mission.start_pose, [1.0, 2.0, 0.0])


def test_a_toml_map_without_a_start_needs_one(tmp_path: Path) -> None:
    path = write(tmp_path / "hall.toml", MAP_TOML.split("[start]")[0])
    with pytest.raises(ConfigurationError, match=r"hall\.toml: the map has no start pose"):
        load_mission(map_path=path, goal="5,2")


def test_a_lone_goal_is_driven_to_on_an_open_floor() -> None:
    from mpc4wis.sim.missions import OPEN_FLOOR_MARGIN_M

    mission = load_mission(goal="2,1,90", start="-1,0,0")
    assert mission.name == "open-floor+goal" and mission.jitter_m == 0.0
    assert mission.goals[0].stop and mission.goals[0].yaw_rad == pytest.approx(math.pi / 2)
    assert np.allclose(mission.start_pose, [-1.0, 0.0, 0.0])
    x0, y0, x1, y1 = mission.costmap.grid.bounds_m
    m = OPEN_FLOOR_MARGIN_M
    assert (x0, y0) == pytest.approx((-1.0 - m, -m), abs=0.06)
    assert (x1, y1) == pytest.approx((2.0 + m, 1.0 + m), abs=0.06)
    assert mission.time_limit_s >= 60.0
