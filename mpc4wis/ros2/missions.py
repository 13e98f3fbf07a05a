"""Goals from ROS 2 topics: ``/goal_pose`` (navigator mode) and ``/plan`` (controller mode).

:class:`GoalTopics` takes the newest message of its topic each cycle and hands it to the
stack as a :meth:`~mpc4wis.stack.NavigationStack.update_mission`: a ``PoseStamped`` goal
is a goal that needs rest at its position and heading (as RViz's "2D Goal Pose" and
Nav2's ``NavigateToPose`` mean it), planned on the stack's map; a ``Path`` is followed as
it is, its last pose the goal. Messages in a frame other than ``map`` are refused
(counted): the stack plans in the map frame.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from mpc4wis.errors import ConfigurationError
from mpc4wis.planning.interfaces import Goal
from mpc4wis.ros2 import convert
from mpc4wis.ros2 import messages as msg

if TYPE_CHECKING:
    from mpc4wis.planning.costmap import Costmap
    from mpc4wis.ros2.bridge import WallClock
    from mpc4wis.ros2.participant import Ros2Participant
    from mpc4wis.stack import NavigationStack

__all__ = ["GoalTopics", "goal_from_pose", "wait_for_map"]

#: The topic of each mode.
TOPICS = {"navigator": "/goal_pose", "controller": "/plan"}


def wait_for_map(
    participant: Ros2Participant,
    timeout_s: float,
    topic: str = "/map",
    robot_radius_m: float | None = None,
    sleep: Callable[[float], None] = time.sleep,
) -> Costmap:
    """Return the costmap of the first ``nav_msgs/OccupancyGrid`` on ``topic``.

    ``/map`` is latched (transient-local, as Nav2's map_server publishes it), so a map
    published before this call arrives too.

    Raises
    ------
    ConfigurationError
        No map within ``timeout_s`` [s], or a map that cannot be used (rotated origin,
        wrong size), naming the topic.
    """
    from mpc4wis.sim.missions import costmap_of_grid

    sub: Any = participant.subscriber(topic, msg.OccupancyGrid, "map")
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            maps = sub.take()
            if maps:
                try:
                    grid = convert.occupancy_grid_from_msg(maps[-1])
                except ConfigurationError as exc:
                    raise ConfigurationError(f"{topic}: {exc}") from exc
                return costmap_of_grid(grid, robot_radius_m)
            if time.monotonic() >= deadline:
                raise ConfigurationError(
                    f"{topic}: no map within {timeout_s:g} s; start a map server (Nav2's "
                    "map_server publishes it latched) or give --scenario"
                )
            sleep(0.05)
    finally:
        sub.close()


def goal_from_pose(x: float, y: float, yaw: float, **tolerances: float) -> Goal:
    """Return a goal that needs rest at ``(x, y)`` [m] with heading ``yaw`` [rad]."""
    return Goal(float(x), float(y), yaw_rad=float(yaw), stop=True, **tolerances)


class GoalTopics:
    """Feed a stack's goals from ``/goal_pose`` or ``/plan``.

    Parameters
    ----------
    participant
        The DDS participant.
    stack
        A goal stack that holds at rest for new goals (``StackSettings.hold``).
    mode
        ``"navigator"`` (``/goal_pose``) or ``"controller"`` (``/plan``).
    wall
        The wall clock (reserved for stamps; goals are taken on arrival).
    frame_id
        The frame the stack plans in.

    Attributes
    ----------
    received, taken, refused
        Messages seen; handed to the stack; refused (another frame, an empty path).
    """

    def __init__(
        self,
        participant: Ros2Participant,
        stack: NavigationStack,
        mode: str,
        wall: WallClock | None = None,
        frame_id: str = "map",
    ) -> None:
        if mode not in TOPICS:
            raise ConfigurationError(f"mode: expected one of {sorted(TOPICS)}, got {mode!r}")
        if not stack.settings.hold:
            raise ConfigurationError("stack: goals from topics need a stack that holds at rest")
        self.stack, self.mode, self.frame_id, self.wall = stack, mode, frame_id, wall
        kind: Any = msg.PoseStamped if mode == "navigator" else msg.Path
        self._sub: Any = participant.subscriber(TOPICS[mode], kind)
        self.received = self.taken = self.refused = 0
        self.last_refusal: str | None = None

    def poll(self) -> None:
        """Take the newest message, if any, as the stack's new goals."""
        messages = self._sub.take()
        if not messages:
            return
        self.received += len(messages)
        newest = messages[-1]
        try:
            if newest.header.frame_id not in (self.frame_id, ""):
                raise ConfigurationError(
                    f"frame_id: {newest.header.frame_id!r}, the stack plans in {self.frame_id!r}"
                )
            if self.mode == "navigator":
                self.stack.update_mission([goal_from_pose(*convert.pose_from_msg(newest))])
            else:
                self._take_path(newest)
        except ConfigurationError as exc:
            self.refused += 1
            self.last_refusal = str(exc)
            return
        self.taken += 1

    def _take_path(self, path: msg.Path) -> None:
        xy = convert.path_to_xy(path)
        if len(xy) < 2:
            raise ConfigurationError("path: fewer than two poses")
        # consecutive duplicates (planners repeat the start) would give zero-length legs
        keep = np.concatenate([[True], np.any(np.diff(xy, axis=0) != 0.0, axis=1)])
        xy = xy[keep]
        if len(xy) < 2:
            raise ConfigurationError("path: all its poses are at one point")
        x, y, yaw = convert.pose_from_msg(path.poses[-1].pose)
        self.stack.update_mission([goal_from_pose(x, y, yaw)], path=xy)

    def stats(self) -> dict[str, Any]:
        """Return the counters and the newest refusal."""
        return {
            "received": self.received,
            "taken": self.taken,
            "refused": self.refused,
            "last_refusal": self.last_refusal,
        }

    def close(self) -> None:
        """Stop listening."""
        self._sub.close()
