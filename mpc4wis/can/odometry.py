"""The wheels' joints and odometry of each cycle of the CAN loop, integrated once.

A :class:`WheelOdometry` turns the drives' feedback of each cycle of
:class:`~mpc4wis.can.loop.CanLoop` into a :class:`WheelState`: the measured steering
angles and drive speeds, the steering rates (differences between cycles: the feedback
carries none), the drive joints' angles (their speeds integrated with the trapezoid rule:
the feedback carries no encoder angle), the body velocity of the forward kinematics and
the wheel odometry (that velocity held since the previous cycle, integrated from the
``odom`` origin at the first cycle).

The cycle hooks that publish or record these (:class:`~mpc4wis.ros2.bridge.LoopPublisher`,
:class:`~mpc4wis.can.recording.LoopRecorder`) each make one unless given one; given the
same instance, the first of them to see a cycle integrates it and the others read that
cycle's state, so that the topics published and the recording carry the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from mpc4wis.geometry import FloatArray, step_pose
from mpc4wis.model import BodyVelocityFit

if TYPE_CHECKING:
    from mpc4wis.can.loop import CycleInfo
    from mpc4wis.model import Robot

__all__ = ["WheelOdometry", "WheelState"]


@dataclass(frozen=True)
class WheelState:
    """The wheels after one cycle (arrays are the state's own: do not modify them).

    Parameters
    ----------
    cycle
        The loop's cycle number.
    t_s
        The loop time of the cycle in [s].
    steer_rad, speed_rad_s
        (N,) the measured steering angles [rad] and drive speeds [rad/s].
    steer_rate_rad_s
        (N,) the steering rates in [rad/s]: the change of the angles since the previous
        cycle over the time between (0 at the first cycle).
    drive_rad
        (N,) the drive joints' angles in [rad] (not wrapped: a drive's turns count), the
        speeds integrated with the trapezoid rule from 0 at the first cycle.
    velocity
        (3,) the body velocity ``(vx, vy, wz)`` of the forward kinematics of the
        measured wheels [m/s, m/s, rad/s].
    odom_pose
        (3,) the wheel odometry ``(x, y, yaw)`` in the ``odom`` frame [m, m, rad]: the
        body velocity measured at each cycle held since the previous one (as the loop's
        fusion holds it), integrated from the origin at the first cycle; yaw wrapped.
    """

    cycle: int
    t_s: float
    steer_rad: FloatArray
    speed_rad_s: FloatArray
    steer_rate_rad_s: FloatArray
    drive_rad: FloatArray
    velocity: FloatArray
    odom_pose: FloatArray


class WheelOdometry:
    """The joints and wheel odometry of the loop's cycles (one instance per run).

    Parameters
    ----------
    robot
        The drive (its kinematics).

    Attributes
    ----------
    state
        The newest cycle's :class:`WheelState` (None before the first).
    """

    def __init__(self, robot: Robot) -> None:
        self.robot = robot
        self._fit = BodyVelocityFit(robot)
        self.state: WheelState | None = None

    def update(self, info: CycleInfo) -> WheelState:
        """Return the state after the cycle of ``info``, integrating it on its first call.

        Further calls for the same cycle (another hook's) return the same state.
        """
        last = self.state
        if last is not None and info.cycle == last.cycle:
            return last
        snap = info.snapshot
        t = float(info.t_s)
        steer = np.array(snap.steer_rad, dtype=np.float64)
        speed = np.array(snap.speed_rad_s, dtype=np.float64)
        v, _ = self._fit(steer, speed)
        velocity = np.asarray(v, dtype=np.float64)
        if last is None:
            rate, drive, odom = np.zeros_like(steer), np.zeros_like(speed), np.zeros(3)
        else:
            dt = t - last.t_s
            rate = (steer - last.steer_rad) / dt if dt > 0.0 else np.zeros_like(steer)
            drive = last.drive_rad + 0.5 * (speed + last.speed_rad_s) * max(dt, 0.0)
            odom = step_pose(last.odom_pose, velocity, dt) if dt > 0.0 else last.odom_pose
        self.state = WheelState(info.cycle, t, steer, speed, rate, drive, velocity, odom)
        return self.state
