from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from mpc4wis.errors import ConfigurationError
from mpc4wis.model import Robot
from mpc4wis.planning.costmap import Costmap, OccupancyGrid
from mpc4wis.planning.follower import FollowerSettings, PathFollower
from mpc4wis.planning.interfaces import Goal, LocalPlanner, PlannerContext
from mpc4wis.sim.scenarios import SCENARIO_NAMES

ROBOT = Robot.paper()
COSTMAP = Costmap(OccupancyGrid.empty((-5.0, -5.0, 15.0, 5.0), 0.1))


def context(
    pose=(0.0, 0.0, 0.0),
    path=None,
    goal: Goal | None = None,
    last=(0.0, 0.0, 0.0),
    t_s: float = 0.0,
) -> PlannerContext:
    goal = Goal(10.0, 0.0) if goal is None else goal
    if path is None:
        path = np.stack(
            [np.linspace(pose[0], goal.x_m, 200), np.linspace(pose[1], goal.y_m, 200)], 1
        )
    return PlannerContext(
        t_s=t_s,
        pose=np.array(pose, dtype=float),
        velocity=np.zeros(3),
        last_command=np.array(last, dtype=float),
        path=np.asarray(path, dtype=float),
        goal=goal,
        costmap=COSTMAP,
        robot=ROBOT,
        branches=np.ones(4, dtype=np.int8),
    )


def test_follower_is_a_local_planner() -> None:
    f = PathFollower(ROBOT)
    assert isinstance(f, LocalPlanner)
    assert f.name == "follow"


def test_straight_path_drives_forward_at_full_speed() -> None:
    f = PathFollower(ROBOT)
    v = f.plan(context(last=(0.5, 0.0, 0.0))).velocity
    np.testing.assert_allclose(v, [0.5, 0.0, 0.0], atol=1e-9)


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, math.pi, -2.0])
def test_translation_is_along_the_path_in_the_body_frame(yaw: float) -> None:
    f = PathFollower(ROBOT)
    goal = Goal(10.0, 0.0, yaw_rad=yaw)  # the goal's heading is held: sideways / backwards
    v = f.plan(context(pose=(0.0, 0.0, yaw), goal=goal, last=(0, 0, 0))).velocity
    world = np.array(
        [math.cos(yaw) * v[0] - math.sin(yaw) * v[1], math.sin(yaw) * v[0] + math.cos(yaw) * v[1]]
    )
    assert world[0] > 0.0 and abs(world[1]) < 1e-9
    assert abs(v[2]) < 1e-12


def test_heading_turns_towards_the_goal_yaw_and_along_a_free_path() -> None:
    f = PathFollower(ROBOT)
    v = f.plan(context(goal=Goal(10.0, 0.0, yaw_rad=1.0))).velocity
    assert v[2] > 0
    f.reset(ROBOT)
    north = np.stack([np.zeros(100), np.linspace(0.0, 5.0, 100)], 1)
    v = f.plan(context(path=north, goal=Goal(0.0, 5.0))).velocity
    assert v[2] > 0  # free heading: turn to face north
    f.reset(ROBOT)
    v = f.plan(context(pose=(0, 0, 0.01), goal=Goal(10.0, 0.0, yaw_rad=0.0))).velocity
    assert v[2] == 0.0  # inside the yaw deadband


def test_output_change_is_limited_by_the_acceleration() -> None:
    f = PathFollower(ROBOT)
    v = f.plan(context(last=(0.0, 0.0, 0.0))).velocity
    assert np.all(np.abs(v) <= ROBOT.max_body_accel * 0.2 + 1e-12)
    v2 = f.plan(context(last=tuple(v), t_s=0.2)).velocity
    assert np.all(np.abs(v2 - v) <= ROBOT.max_body_accel * 0.2 + 1e-12)


def test_speed_falls_towards_a_stop_goal_and_is_zero_on_it() -> None:
    goal = Goal(2.0, 0.0, stop=True)
    agile = Robot.rectangular(max_body_accel=[100.0, 100.0, 100.0])  # no rate limit here
    speeds = []
    for x in (0.0, 1.0, 1.6, 1.9, 1.95):
        f = PathFollower(agile)
        ctx = context(pose=(x, 0.0, 0.0), goal=goal, last=(0.5, 0, 0))
        v = f.plan(replace(ctx, robot=agile)).velocity
        speeds.append(math.hypot(v[0], v[1]))
    assert speeds == sorted(speeds, reverse=True)
    assert speeds[-1] == 0.0
    passing = (
        PathFollower(ROBOT)
        .plan(context(pose=(1.95, 0, 0), goal=Goal(2.0, 0.0), last=(0.5, 0, 0)))
        .velocity
    )
    assert passing[0] > 0.2  # a goal without a stop is passed at speed


def test_curved_path_slows_down() -> None:
    s = np.linspace(0.0, math.pi, 300)
    arc = np.stack([np.sin(s), 1.0 - np.cos(s)], 1)  # radius 1 m
    f = PathFollower(ROBOT, FollowerSettings(lateral_accel_m_s2=0.1))
    v = f.plan(context(path=arc, goal=Goal(0.0, 2.0), last=(0.5, 0, 0))).velocity
    assert math.hypot(v[0], v[1]) < 0.45


def test_degenerate_path_falls_back_to_the_goal() -> None:
    f = PathFollower(ROBOT)
    v = f.plan(context(path=np.zeros((1, 2)), last=(0.5, 0, 0))).velocity
    assert v[0] > 0 and np.all(np.isfinite(v))


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ConfigurationError, match="lookahead_m"):
        FollowerSettings(lookahead_m=0.0)
    with pytest.raises(ConfigurationError, match="max_speed_m_s"):
        FollowerSettings(max_speed_m_s=float("nan"))


@pytest.mark.parametrize("scenario", SCENARIO_NAMES)
def test_follower_reaches_every_goal_without_collision(scenario: str, paper_run) -> None:  # type: ignore[no-untyped-def]
    result = paper_run(scenario, "follow")  # the sticky policy, seed 0
    assert result.reached, (result.goals_reached, result.n_goals)
    assert result.goals_reached == result.n_goals
    assert result.collisions == 0
    assert result.min_clearance_m > 0.0
    assert result.travel_time_s < result.world.time_limit_s
    # The last goal is reached at rest.
    assert np.linalg.norm(result.log.velocity_actual[-1, :2]) < 0.05
