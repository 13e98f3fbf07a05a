"""The joints and wheel odometry of the loop's cycles, integrated once per cycle."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from mpc4wis.can.odometry import WheelOdometry
from mpc4wis.geometry import step_pose
from mpc4wis.model import Robot, forward_kinematics, inverse_kinematics


def cycle(k: int, t_s: float, steer: np.ndarray, speed: np.ndarray) -> SimpleNamespace:
    return SimpleNamespace(
        cycle=k, t_s=t_s, snapshot=SimpleNamespace(steer_rad=steer, speed_rad_s=speed)
    )


def test_each_cycle_is_integrated_once_and_read_by_every_hook() -> None:
    robot = Robot.paper()
    wheels = WheelOdometry(robot)
    a = inverse_kinematics(robot, [0.2, 0.0, 0.3])
    b = inverse_kinematics(robot, [0.1, 0.1, 0.0])
    first = wheels.update(cycle(0, 1.0, a.steer_rad, a.speed_rad_s))  # type: ignore[arg-type]
    assert np.array_equal(first.odom_pose, np.zeros(3))
    assert np.array_equal(first.drive_rad, np.zeros(4))
    assert np.array_equal(first.steer_rate_rad_s, np.zeros(4))
    second = wheels.update(cycle(1, 1.02, b.steer_rad, b.speed_rad_s))  # type: ignore[arg-type]
    # another hook of the same cycle reads the same state
    assert wheels.update(cycle(1, 1.02, b.steer_rad, b.speed_rad_s)) is second  # type: ignore[arg-type]
    dt = second.t_s - first.t_s
    np.testing.assert_allclose(second.steer_rate_rad_s, (b.steer_rad - a.steer_rad) / dt)
    # the drive angles: the trapezoid rule; the odometry: the velocity now held since the last
    np.testing.assert_allclose(second.drive_rad, 0.5 * (a.speed_rad_s + b.speed_rad_s) * dt)
    v, _ = forward_kinematics(robot, b.steer_rad, b.speed_rad_s)
    np.testing.assert_allclose(second.velocity, v, atol=1e-12)
    np.testing.assert_allclose(second.odom_pose, step_pose(np.zeros(3), v, dt))
