"""The navigator: one plan per request, goal bookkeeping, a picklable recipe."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from mpc4wis.errors import ConfigurationError
from mpc4wis.model import Robot
from mpc4wis.navigator import MissionUpdate, Navigator, NavigatorSpec, PlanRequest, goal_reached
from mpc4wis.planning.costmap import Costmap, OccupancyGrid
from mpc4wis.planning.interfaces import Goal, PlannerContext, PlannerOutput

PAPER = Robot.paper()
OPEN = Costmap(OccupancyGrid.empty((-3.0, -3.0, 3.0, 3.0), 0.05, border_m=0.1))


class Echo:
    name = "echo"

    def __init__(self, branches=None) -> None:  # type: ignore[no-untyped-def]
        self.branches = branches
        self.contexts: list[PlannerContext] = []

    def reset(self, robot: Robot) -> None:
        self.contexts = []

    def plan(self, context: PlannerContext) -> PlannerOutput:
        self.contexts.append(context)
        return PlannerOutput(
            velocity=np.array([0.2, 0.0, 0.0]), solve_time_s=1e-4, branches=self.branches
        )


def req(t_s: float, pose=(0.0, 0.0, 0.0), odom=(0.0, 0.0, 0.0)) -> PlanRequest:  # type: ignore[no-untyped-def]
    return PlanRequest(t_s, np.array(pose, float), np.array(odom, float), np.ones(4, np.int8))


def test_a_plan_carries_the_velocity_the_branches_and_the_goal() -> None:
    wanted = np.array([1, -1, 1, 1], dtype=np.int8)
    nav = Navigator(PAPER, Echo(wanted), (Goal(2.0, 0.0, stop=True),), OPEN)
    plan = nav.plan(req(0.4))
    assert plan.t_s == 0.4 and plan.goal_index == 0 and not plan.finished
    assert np.array_equal(plan.velocity, [0.2, 0.0, 0.0])
    assert np.array_equal(plan.branches, wanted)
    assert plan.planner_time_s > 0.0 and plan.error is None
    ctx = nav.local_planner.contexts[0]
    assert np.array_equal(ctx.branches, np.ones(4)) and ctx.path.shape[1] == 2
    assert np.array_equal(nav.last_command, [0.2, 0.0, 0.0])


def test_the_planner_sees_the_goals_after_the_active_one() -> None:
    goals = (Goal(0.0, 0.0), Goal(1.0, 0.0), Goal(2.0, 0.0, stop=True))
    nav = Navigator(PAPER, Echo(), goals, OPEN)
    nav.plan(req(0.0))  # the first goal is reached at once: the second is active
    assert nav.local_planner.contexts[-1].goal == goals[1]
    assert nav.local_planner.contexts[-1].upcoming == goals[2:]


def test_goals_are_counted_and_the_mission_ends_at_rest() -> None:
    goals = (Goal(0.0, 0.0), Goal(1.0, 0.0, stop=True))
    nav = Navigator(PAPER, Echo(), goals, OPEN)
    assert nav.plan(req(0.0)).goal_index == 1
    assert not nav.plan(req(0.2, pose=(1.0, 0.0, 0.0), odom=(0.2, 0.0, 0.0))).finished
    done = nav.plan(req(0.4, pose=(1.0, 0.0, 0.0)))
    assert done.finished and done.goal_index == 2 and done.goal_failure is None
    assert nav.stats.goal_times_s == [0.0, 0.4] and nav.stats.finished_at_s == 0.4


def test_reset_forgets_the_mission() -> None:
    nav = Navigator(PAPER, Echo(), (Goal(0.0, 0.0),), OPEN)
    nav.plan(req(0.0))
    nav.reset()
    assert nav.goal_index == 0 and nav.stats.goal_times_s == [] and nav.path is None


def test_the_recipe_pickles_and_builds_the_same_navigator() -> None:
    spec = NavigatorSpec(PAPER, "follow", (Goal(2.0, 0.0, stop=True),), OPEN)
    again = pickle.loads(pickle.dumps(spec))
    a, b = spec.build(), again.build()
    assert np.array_equal(a.plan(req(0.0)).velocity, b.plan(req(0.0)).velocity)
    assert a.summary().recoveries == () and a.summary().guard_stops == 0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"local_planner": object()}, "local_planner"),
        ({"goals": ()}, "goals / costmap"),
        ({"costmap": None}, "goals / costmap"),
    ],
)
def test_a_navigator_must_be_whole(kwargs, match) -> None:  # type: ignore[no-untyped-def]
    args = {"local_planner": Echo(), "goals": (Goal(1.0, 0.0),), "costmap": OPEN, **kwargs}
    with pytest.raises(ConfigurationError, match=match):
        Navigator(PAPER, args["local_planner"], args["goals"], args["costmap"])


def test_goal_reached_needs_rest_only_where_asked() -> None:
    goal = Goal(0.0, 0.0)
    moving = np.array([0.3, 0.0, 0.0])
    assert goal_reached(goal, np.zeros(3), moving, False, 0.03, 0.05)
    assert not goal_reached(goal, np.zeros(3), moving, True, 0.03, 0.05)


def update_req(t_s: float, update, pose=(0.0, 0.0, 0.0)) -> PlanRequest:  # type: ignore[no-untyped-def]
    return PlanRequest(t_s, np.array(pose, float), np.zeros(3), np.ones(4, np.int8), update=update)


def test_a_holding_navigator_waits_at_rest_for_goals_and_counts_every_update() -> None:
    nav = Navigator(PAPER, Echo(), (), OPEN, hold=True)
    idle = nav.plan(req(0.0))
    assert not idle.finished and np.array_equal(idle.velocity, np.zeros(3))
    assert idle.goal_index == 0 and nav.local_planner.contexts == []
    first = MissionUpdate((Goal(1.0, 0.0, stop=True),), serial=1)
    moving = nav.plan(update_req(0.2, first))
    assert np.array_equal(moving.velocity, [0.2, 0.0, 0.0]) and moving.goal_index == 0
    reached = nav.plan(update_req(0.4, first, pose=(1.0, 0.0, 0.0)))  # the same update again
    assert reached.goal_index == 1 and not reached.finished  # taken once: not restarted
    assert np.array_equal(reached.velocity, np.zeros(3))
    second = MissionUpdate((Goal(1.0, 1.0, stop=True),), serial=2)
    assert nav.plan(update_req(0.6, second, pose=(1.0, 0.0, 0.0))).goal_index == 1
    assert nav.plan(req(0.8, pose=(1.0, 1.0, 0.0))).goal_index == 2  # cumulative
    assert nav.stats.goal_times_s == [0.4, 0.8]
    # an older update never comes back after a newer one
    assert nav.plan(update_req(1.0, first, pose=(1.0, 1.0, 0.0))).goal_index == 2


def test_a_path_given_with_the_goal_is_followed_not_replanned() -> None:
    nav = Navigator(PAPER, Echo(), (), OPEN, hold=True, global_rate_hz=10.0)
    path = np.array([[0.0, 0.0], [0.5, 0.5], [1.0, 0.0]])
    nav.plan(update_req(0.0, MissionUpdate((Goal(1.0, 0.0, stop=True),), path, serial=1)))
    for t in (0.2, 0.4, 0.6):
        nav.plan(req(t, pose=(0.1, 0.1, 0.0)))
        assert np.array_equal(nav.path, path)
    assert np.array_equal(nav.local_planner.contexts[-1].path, path)


def test_without_hold_a_navigator_needs_goals_and_an_update_needs_one() -> None:
    with pytest.raises(ConfigurationError, match="at least one goal"):
        Navigator(PAPER, Echo(), (), OPEN)
    with pytest.raises(ConfigurationError, match="at least one Goal"):
        MissionUpdate(())
    with pytest.raises(ConfigurationError, match=r"path: expected \(M, 2\)"):
        MissionUpdate((Goal(1.0, 0.0),), np.zeros((1, 2)))
