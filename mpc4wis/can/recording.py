"""Record the real-time loop as ROS 2 MCAP, with the topics of a simulated run.

A :class:`LoopRecorder` is a cycle hook of :class:`~mpc4wis.can.loop.CanLoop`: it writes
``/tf_static`` (the wheels' steering frames) before the first cycle, then after every
cycle the wheel odometry (``/odom``, frame ``odom``), the loop's fused pose estimate
(``/localization/odom``, frame ``map``, with the fusion's covariance), ``/tf``
(``map → odom → base_link``), the wheel joints (``/joint_states``), the controller's
commanded body velocity (``/cmd_vel``) and any new discontinuity event
(``/discontinuity_events``). See :mod:`mpc4wis.io.recording` for the topics and files.

Stamps are wall-clock: UNIX epoch [ns] at the loop start plus the loop time, in the
headers and as log times alike. The wheel odometry and the joints are those of a
:class:`~mpc4wis.can.odometry.WheelOdometry` (shared with a ROS 2 publisher of the same
run, the recording and the topics carry the same numbers): the odometry starts at the odom
origin at the first cycle and integrates the forward kinematics of the drives' feedback
over the cycles; the drive joints' angles integrate their speeds, the steering rates are
differences between cycles (the feedback carries neither).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mpc4wis.can.odometry import WheelOdometry
from mpc4wis.io.recording import McapRecorder, map_to_odom

if TYPE_CHECKING:
    from mpc4wis.can.loop import CycleInfo
    from mpc4wis.flip_manager import FlipManager
    from mpc4wis.model import Robot

__all__ = ["LoopRecorder"]


class LoopRecorder:
    """A cycle hook that writes every cycle of the loop to a ROS 2 MCAP recording.

    Parameters
    ----------
    path
        Output ``.mcap`` file, or a bag directory to create (a path without a suffix).
    robot
        The drive (wheel names, positions and kinematics).
    controller
        The loop's flip manager, whose ``commanded_velocity`` and ``events`` are recorded
        (None: odometry, transforms and joints only).
    start_time_ns
        Wall-clock time of the loop start, UNIX epoch in [ns]; None: taken at the first
        cycle (``time.time_ns()`` less the cycle's loop time).
    wheels
        The run's joints and wheel odometry, shared with the other hooks that publish
        them (a :class:`~mpc4wis.ros2.bridge.LoopPublisher`); None: this recorder's own.
    """

    def __init__(
        self,
        path: str | Path,
        robot: Robot,
        controller: FlipManager | None = None,
        *,
        start_time_ns: int | None = None,
        wheels: WheelOdometry | None = None,
    ) -> None:
        self.robot = robot
        self.controller = controller
        self.wheels = WheelOdometry(robot) if wheels is None else wheels
        self._rec = McapRecorder(path, robot.wheel_names, start_time_ns or 0)
        self._rec.warm_up()  # before the loop runs: no cycle pays for a serializer
        self._anchor = start_time_ns is None
        self._events_seen = 0
        self._started = False

    @property
    def start_time_ns(self) -> int:
        """The wall-clock time of the loop start, UNIX epoch [ns] (0 before an anchor)."""
        return self._rec.start_time_ns

    def __call__(self, info: CycleInfo) -> None:
        """Write the topics of one cycle (at the loop's time ``info.t_s`` [s])."""
        state = self.wheels.update(info)
        t = state.t_s
        if not self._started:
            self._begin(t)
        v, odom = state.velocity, state.odom_pose
        rec = self._rec
        rec.odometry("/odom", t, odom, v)
        rec.odometry("/localization/odom", t, info.pose, v, pose_covariance=info.pose_covariance)
        rec.transforms(
            t,
            [
                ("map", "odom", map_to_odom(info.pose, odom)),
                ("odom", "base_link", odom),
            ],
        )
        rec.joints(t, state.steer_rad, state.steer_rate_rad_s, state.speed_rad_s, state.drive_rad)
        if self.controller is None:
            return
        rec.twist("/cmd_vel", t, np.asarray(self.controller.commanded_velocity, dtype=float))
        events = self.controller.events
        for ev in events[self._events_seen :]:
            rec.event(t, ev.wheels, ev.from_branches, ev.to_branches, ev.velocity, ev.cause)
        self._events_seen = len(events)

    def _begin(self, t_s: float) -> None:
        """Anchor the stamps on the wall clock (unless given) and write ``/tf_static``."""
        if self._anchor:
            self._rec.start_time_ns = time.time_ns() - round(t_s * 1e9)
        self._rec.static_wheel_frames(self.robot.wheel_positions_m, t_s)
        self._started = True

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic so far."""
        return dict(self._rec.counts)

    def close(self) -> None:
        """Finish and close the recording."""
        self._rec.close()
