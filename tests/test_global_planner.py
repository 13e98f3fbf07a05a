from __future__ import annotations

import math

import numpy as np
import pytest

from mpc4wis.errors import ConfigurationError, InfeasibleProblemError
from mpc4wis.planning.costmap import Costmap, OccupancyGrid
from mpc4wis.planning.global_planner import GlobalPlanner


def room(walls: list[tuple[float, float, float, float]] | None = None) -> Costmap:
    grid = OccupancyGrid.empty((0.0, 0.0, 10.0, 8.0), 0.05, border_m=0.1)
    if walls:
        grid = grid.with_rectangles(walls)
    return Costmap(grid)


#: A wall across the room with a gap at the top: the path must go up and around.
WALL_WITH_GAP = (4.9, 0.0, 5.1, 6.0)
#: A U-shaped pocket around the goal, open to the right.
POCKET = [(4.3, 2.0, 6.5, 2.2), (4.3, 5.8, 6.5, 6.0), (4.3, 2.0, 4.5, 6.0)]


def path_length(path: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


@pytest.mark.parametrize(
    "walls, start, goal",
    [
        ([], (1.0, 1.0), (9.0, 7.0)),
        ([WALL_WITH_GAP], (2.0, 2.0), (8.0, 2.0)),
        (POCKET, (1.0, 4.0), (5.5, 4.0)),
    ],
)
@pytest.mark.parametrize("planning_resolution_m", [None, 0.1])
def test_path_connects_start_and_goal_through_free_space(
    walls: list[tuple[float, float, float, float]],
    start: tuple[float, float],
    goal: tuple[float, float],
    planning_resolution_m: float | None,
) -> None:
    costmap = room(walls)
    planner = GlobalPlanner(costmap, planning_resolution_m=planning_resolution_m)
    path = planner.plan(start, goal)
    assert path.ndim == 2 and path.shape[1] == 2 and len(path) >= 2
    np.testing.assert_array_equal(path[0], start)
    np.testing.assert_array_equal(path[-1], goal)
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert steps.max() <= 0.1 + 1e-9  # densely sampled
    # Every sample and the segments between them stay out of the lethal zone.
    dense = (
        path[:-1, None, :]
        + np.linspace(0, 1, 5)[None, :, None] * np.diff(path, axis=0)[:, None, :]
    )
    assert np.all(costmap.clearance_at(dense, "bilinear") > costmap.robot_radius_m)
    assert not np.any(costmap.collides(path, costmap.robot_radius_m))


def test_open_room_path_is_nearly_straight() -> None:
    path = GlobalPlanner(room()).plan((1.0, 1.0), (9.0, 7.0))
    assert path_length(path) <= 1.03 * math.hypot(8.0, 6.0)


def test_path_detours_around_the_wall() -> None:
    path = GlobalPlanner(room([WALL_WITH_GAP])).plan((2.0, 2.0), (8.0, 2.0))
    crossing = path[np.argmin(np.abs(path[:, 0] - 5.0))]
    assert crossing[1] > 6.0  # through the gap above the wall
    assert path_length(path) > 2 * math.hypot(3.0, 4.3)


def test_paths_keep_away_from_obstacles_when_they_can() -> None:
    costmap = room([(4.0, 0.0, 6.0, 3.0)])
    path = GlobalPlanner(costmap, cost_weight=3.0).plan((1.0, 4.0), (9.0, 4.0))
    # The corridor above the block is 4.9 m wide: the path stays beyond the inflation.
    assert costmap.cost_at(path, "bilinear").max() < 0.05


def test_replanning_to_the_same_goal_from_elsewhere_is_consistent() -> None:
    planner = GlobalPlanner(room([WALL_WITH_GAP]))
    first = planner.plan((2.0, 2.0), (8.0, 2.0))
    midway = first[len(first) // 2]
    second = planner.plan(midway, (8.0, 2.0))
    assert path_length(second) == pytest.approx(path_length(first) / 2, rel=0.1)
    np.testing.assert_array_equal(planner.plan((2.0, 2.0), (8.0, 2.0)), first)


def test_unreachable_goal_raises() -> None:
    planner = GlobalPlanner(room([*POCKET, (6.5, 2.0, 6.7, 6.0)]))
    with pytest.raises(InfeasibleProblemError, match="not reachable"):
        planner.plan((1.0, 4.0), (5.5, 4.0))


@pytest.mark.parametrize("goal", [(5.0, 3.0), (-3.0, 4.0), (20.0, 20.0)])
def test_goal_in_an_obstacle_or_off_the_map_raises(goal: tuple[float, float]) -> None:
    planner = GlobalPlanner(room([WALL_WITH_GAP]))
    with pytest.raises(InfeasibleProblemError, match="goal_xy"):
        planner.plan((2.0, 2.0), goal)


def test_start_in_the_lethal_zone_is_snapped_to_free_space() -> None:
    costmap = room([WALL_WITH_GAP])
    planner = GlobalPlanner(costmap)
    start = (4.75, 2.0)  # 0.15 m from the wall: inside the robot radius
    assert costmap.cost_at(np.array(start)) == 1.0
    path = planner.plan(start, (1.0, 2.0))
    np.testing.assert_array_equal(path[0], start)
    away = np.linalg.norm(path - start, axis=1) > 0.2  # once out of the lethal zone ...
    assert away.sum() > 10
    assert np.all(costmap.cost_at(path[away], "bilinear") < 1.0)  # ... it stays out


def test_due_follows_the_replan_period() -> None:
    planner = GlobalPlanner(room(), replan_period_s=1.0)
    assert planner.due(0.0)
    planner.plan((1.0, 1.0), (2.0, 2.0), t_s=0.0)
    assert not planner.due(0.5)
    assert planner.due(1.0)
    assert planner.last_path is not None


def test_start_equal_to_goal_gives_a_two_point_path() -> None:
    path = GlobalPlanner(room()).plan((3.0, 3.0), (3.0, 3.0))
    assert path.shape == (2, 2)
    np.testing.assert_array_equal(path, [[3.0, 3.0], [3.0, 3.0]])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"replan_period_s": 0.0}, "replan_period_s"),
        ({"planning_resolution_m": 0.07}, "planning_resolution_m"),
        ({"cost_weight": -1.0}, "cost_weight"),
        ({"spacing_m": float("nan")}, "spacing_m"),
    ],
)
def test_bad_settings_are_refused(kwargs: dict[str, float], match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        GlobalPlanner(room(), **kwargs)  # type: ignore[arg-type]


def test_bad_points_are_refused() -> None:
    planner = GlobalPlanner(room())
    with pytest.raises(ConfigurationError, match="start_xy"):
        planner.plan((1.0, 2.0, 3.0), (4.0, 4.0))
    with pytest.raises(ConfigurationError, match="finite"):
        planner.plan((1.0, np.nan), (4.0, 4.0))
