"""Goals from ROS 2 topics: /goal_pose and /plan as the stack's mission updates."""

from __future__ import annotations

import numpy as np
import pytest
from test_ros2_bridge import FakeParticipant

from mpc4wis.errors import ConfigurationError
from mpc4wis.flip_manager import FlipManager
from mpc4wis.model import Robot
from mpc4wis.planning.costmap import Costmap, OccupancyGrid
from mpc4wis.planning.interfaces import Goal
from mpc4wis.ros2 import convert
from mpc4wis.ros2.missions import GoalTopics, goal_from_pose
from mpc4wis.stack import NavigationStack, StackSettings

PAPER = Robot.paper()
OPEN = Costmap(OccupancyGrid.empty((-3.0, -3.0, 3.0, 3.0), 0.05, border_m=0.1))


def holding_stack() -> NavigationStack:
    return NavigationStack(
        PAPER,
        FlipManager(PAPER),
        "follow",
        costmap=OPEN,
        settings=StackSettings(hold=True),
    )


def test_a_goal_pose_becomes_a_stop_goal_at_its_heading() -> None:
    p, stack = FakeParticipant(), holding_stack()
    topics = GoalTopics(p, stack, "navigator")  # type: ignore[arg-type]
    p.endpoints["/goal_pose"].inbox.append(convert.pose_stamped(0.0, 1.0, 2.0, 0.5))
    topics.poll()
    assert stack.goals == (goal_from_pose(1.0, 2.0, 0.5),) and stack.goals[0].stop
    assert topics.stats()["taken"] == 1


def test_a_plan_is_followed_with_its_last_pose_the_goal_and_repeats_dropped() -> None:
    p, stack = FakeParticipant(), holding_stack()
    topics = GoalTopics(p, stack, "controller")  # type: ignore[arg-type]
    poses = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.5, 0.3], [2.0, 0.0, -0.2]]
    p.endpoints["/plan"].inbox.append(convert.path_msg(0.0, poses))
    topics.poll()
    assert stack.goals[0].x_m == 2.0 and stack.goals[0].yaw_rad == pytest.approx(-0.2)
    np.testing.assert_allclose(stack._update.path, [[0, 0], [1, 0.5], [2, 0]])  # type: ignore[union-attr]


@pytest.mark.parametrize(
    ("message", "why"),
    [
        (convert.path_msg(0.0, [[1.0, 1.0, 0.0]]), "fewer than two poses"),
        (convert.path_msg(0.0, [[1.0, 1.0, 0.0]] * 3), "all its poses are at one point"),
        (convert.path_msg(0.0, [[0, 0, 0], [1, 0, 0]], frame_id="odom"), "frame_id: 'odom'"),
    ],
)
def test_unusable_plans_are_refused_and_counted(message, why: str) -> None:  # type: ignore[no-untyped-def]
    p, stack = FakeParticipant(), holding_stack()
    topics = GoalTopics(p, stack, "controller")  # type: ignore[arg-type]
    p.endpoints["/plan"].inbox.append(message)
    topics.poll()
    assert topics.refused == 1 and why in (topics.last_refusal or "")
    assert stack.goals == ()


def test_goal_topics_need_a_holding_stack_and_a_known_mode() -> None:
    p = FakeParticipant()
    ending = NavigationStack(
        PAPER, FlipManager(PAPER), "follow", goals=(Goal(1.0, 0.0),), costmap=OPEN
    )
    with pytest.raises(ConfigurationError, match="holds at rest"):
        GoalTopics(p, ending, "navigator")  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="mode: expected one of"):
        GoalTopics(p, holding_stack(), "filter")  # type: ignore[arg-type]
