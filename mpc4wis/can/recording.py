"""Record the real-time loop as MCAP, with the same topics as a simulated run.

A :class:`LoopRecorder` is a cycle hook of :class:`~mpc4wis.can.loop.CanLoop`: after every
cycle it writes the loop's odometry (``/localization/odom``), the wheel joints
(``/joint_states``), the controller's commanded body velocity (``/cmd_vel``) and any new
discontinuity event (``/discontinuity_events``). See :mod:`mpc4wis.io.recording`.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mpc4wis.io.recording import McapRecorder
from mpc4wis.model import forward_kinematics

if TYPE_CHECKING:
    from mpc4wis.can.loop import CycleInfo
    from mpc4wis.flip_manager import FlipManager
    from mpc4wis.model import Robot

__all__ = ["LoopRecorder"]


class LoopRecorder:
    """A cycle hook that writes every cycle of the loop to an MCAP file.

    Parameters
    ----------
    path
        Output ``.mcap`` file.
    robot
        The drive (wheel names and kinematics).
    controller
        The loop's flip manager, whose ``commanded_velocity`` and ``events`` are recorded
        (None: odometry and joints only).
    """

    def __init__(
        self, path: str | Path, robot: Robot, controller: FlipManager | None = None
    ) -> None:
        self.robot = robot
        self.controller = controller
        self._rec = McapRecorder(path, robot.wheel_names)
        self._events_seen = 0

    def __call__(self, info: CycleInfo) -> None:
        """Write the topics of one cycle (the loop's time base, [s] since the loop start)."""
        snap = info.snapshot
        t = float(info.t_s)
        v, _ = forward_kinematics(self.robot, snap.steer_rad, snap.speed_rad_s)
        self._rec.odometry("/localization/odom", t, info.pose, v)
        self._rec.joints(t, snap.steer_rad, None, snap.speed_rad_s)
        if self.controller is None:
            return
        self._rec.twist("/cmd_vel", t, np.asarray(self.controller.commanded_velocity, dtype=float))
        events = self.controller.events
        for ev in events[self._events_seen :]:
            self._rec.event(t, ev.wheels, ev.from_branches, ev.to_branches, ev.velocity, ev.cause)
        self._events_seen = len(events)

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic so far."""
        return dict(self._rec.counts)

    def close(self) -> None:
        """Finish and close the file."""
        self._rec.close()
