"""A carrot (pure-pursuit) path follower: the simplest local planner that closes the loop.

The follower steers the holonomic base towards a *carrot* a fixed arc length ahead of the
robot on the global path. Its speed is the largest that respects the robot's limits, the
curvature of the path ahead (a lateral-acceleration bound), a stop at goals that require
one (a braking curve) and a reduced passing speed at the other goals. The heading turns
towards the goal's yaw when the goal has one, else towards the direction of the path, so
the base may drive sideways or backwards while it turns. It knows nothing about the
steering limits: it is the reference that proves the simulator, not a planner to compare.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mpc4wis.errors import ConfigurationError, check_fields
from mpc4wis.geometry import FloatArray, Polyline, wrap_angle
from mpc4wis.model import Robot
from mpc4wis.planning.interfaces import PlannerContext, PlannerOutput

__all__ = ["FollowerSettings", "PathFollower"]


@dataclass(frozen=True)
class FollowerSettings:
    """Parameters of the carrot follower.

    Parameters
    ----------
    lookahead_m
        Arc length in [m] from the point of the path nearest the robot to the carrot.
    max_speed_m_s
        Largest translational speed in [m/s]; None = the smaller of the robot's vx and vy
        limits.
    max_yaw_rate_rad_s
        Largest yaw rate in [rad/s]; None = the robot's wz limit.
    brake_accel_m_s2
        Deceleration in [m/s²] of the braking curve towards goals; None = 60 % of the
        robot's vx acceleration limit.
    lateral_accel_m_s2
        Largest centripetal acceleration in [m/s²] on a curved path.
    passing_speed_m_s
        Speed in [m/s] at which a goal without a stop is passed.
    position_gain_1_s
        Gain in [1/s] of the final approach: the speed never exceeds this times the
        remaining distance.
    yaw_gain_1_s
        Proportional gain of the heading loop in [1/s].
    stop_radius_m
        Within this distance in [m] of a goal that requires a stop the translation is
        zero (the goal tolerance must be larger).
    yaw_deadband_rad
        Heading errors below this [rad] command no rotation (a tiny yaw correction would
        otherwise swing the wheels of a robot at rest).
    """

    lookahead_m: float = 0.6
    max_speed_m_s: float | None = None
    max_yaw_rate_rad_s: float | None = None
    brake_accel_m_s2: float | None = None
    lateral_accel_m_s2: float = 0.5
    passing_speed_m_s: float = 0.3
    position_gain_1_s: float = 1.2
    yaw_gain_1_s: float = 1.5
    stop_radius_m: float = 0.08
    yaw_deadband_rad: float = 0.03

    def __post_init__(self) -> None:
        check_fields(
            self,
            positive=(
                "lookahead_m",
                "lateral_accel_m_s2",
                "passing_speed_m_s",
                "position_gain_1_s",
                "yaw_gain_1_s",
                "stop_radius_m",
                "yaw_deadband_rad",
                "max_speed_m_s",
                "max_yaw_rate_rad_s",
                "brake_accel_m_s2",
            ),
            optional=True,
        )


class PathFollower:
    """The ``"follow"`` local planner: pure pursuit on the global path.

    Parameters
    ----------
    robot
        The drive (its limits bound speed, yaw rate and acceleration); None = take it from
        the first :meth:`reset` or planning context.
    settings
        Follower parameters.
    """

    name = "follow"

    def __init__(self, robot: Robot | None = None, settings: FollowerSettings | None = None):
        self.settings = FollowerSettings() if settings is None else settings
        if not isinstance(self.settings, FollowerSettings):
            raise ConfigurationError(
                f"settings: expected FollowerSettings, got {type(self.settings)!r}"
            )
        self._robot: Robot | None = None
        self._last_t_s: float | None = None
        if robot is not None:
            self.reset(robot)

    def reset(self, robot: Robot) -> None:
        """Forget all state before a new run and adopt the robot's limits."""
        s = self.settings
        self._robot = robot
        limits = robot.max_body_velocity
        self._v_max = float(s.max_speed_m_s or min(limits[0], limits[1]))
        self._w_max = float(s.max_yaw_rate_rad_s or limits[2])
        self._brake = float(s.brake_accel_m_s2 or 0.6 * robot.max_body_accel[0])
        self._accel = np.array(robot.max_body_accel, dtype=np.float64)
        self._last_t_s = None

    # -- geometry ----------------------------------------------------------------------------
    def _carrot(self, xy: FloatArray, path: FloatArray) -> tuple[FloatArray, float, float]:
        """Return the carrot, the remaining path length [m] and the curvature ahead [1/m]."""
        line = Polyline(path)
        s_here = line.arc_of(xy)
        total = line.length_m
        remaining = max(total - s_here, 0.0)
        s_carrot = min(s_here + self.settings.lookahead_m, total)
        carrot = line.point_at(s_carrot)
        # Curvature: heading change of the path between here and the carrot per arc length.
        n_seg = line.lengths.size
        i = line.segment_at(s_here)
        j = int(np.searchsorted(line.cumulative, s_carrot, side="left"))
        j = min(max(j, i + 1), n_seg - 1) if n_seg > 1 else 0
        span = max(float(line.cumulative[j] - line.cumulative[i]), 1e-3)
        turn = wrap_angle(float(line.headings[j] - line.headings[i]))
        curvature = abs(turn) / span if span > 0.05 else 0.0
        return carrot, remaining, curvature

    # -- planning ----------------------------------------------------------------------------
    def plan(self, context: PlannerContext) -> PlannerOutput:
        """Return the body velocity that chases the carrot."""
        if self._robot is None or self._robot is not context.robot:
            self.reset(context.robot)
        s = self.settings
        pose = np.asarray(context.pose, dtype=np.float64)
        xy, yaw = pose[:2], float(pose[2])
        goal = context.goal
        goal_xy = goal.xy
        path = np.asarray(context.path, dtype=np.float64)
        if path.ndim != 2 or path.shape[0] < 2 or path.shape[1] != 2:
            path = np.vstack([xy, goal_xy])
        carrot, remaining, curvature = self._carrot(xy, path)
        to_goal = float(np.hypot(*(goal_xy - xy)))
        remaining = max(remaining, to_goal) if to_goal < s.lookahead_m else remaining
        direction = carrot - xy
        dist = float(np.hypot(direction[0], direction[1]))
        # Speed law.
        speed = self._v_max
        if curvature > 1e-9:
            speed = min(speed, math.sqrt(s.lateral_accel_m_s2 / curvature))
        if goal.stop:
            speed = min(speed, math.sqrt(2.0 * self._brake * remaining))
            speed = min(speed, s.position_gain_1_s * remaining)
            if to_goal <= s.stop_radius_m:
                speed = 0.0
        else:
            speed = min(speed, math.sqrt(s.passing_speed_m_s**2 + 2.0 * self._brake * remaining))
        v_world = direction / dist * speed if dist > 1e-9 and speed > 0 else np.zeros(2)
        # Heading.
        if goal.yaw_rad is not None:
            yaw_ref = float(goal.yaw_rad)
        elif dist > 0.2 and speed > 0:
            yaw_ref = math.atan2(direction[1], direction[0])
        else:
            yaw_ref = yaw
        yaw_err = wrap_angle(yaw_ref - yaw)
        if abs(yaw_err) < s.yaw_deadband_rad:
            yaw_err = 0.0
        wz = float(np.clip(s.yaw_gain_1_s * yaw_err, -self._w_max, self._w_max))
        c, sn = math.cos(yaw), math.sin(yaw)
        v_body = np.array(
            [c * v_world[0] + sn * v_world[1], -sn * v_world[0] + c * v_world[1], wz]
        )
        v_body = self._rate_limited(context, v_body)
        return PlannerOutput(
            velocity=v_body,
            info={"carrot": carrot, "curvature_1_m": curvature, "remaining_m": remaining},
        )

    def _rate_limited(self, context: PlannerContext, v: FloatArray) -> FloatArray:
        """Limit the change from the last command to the acceleration over one period."""
        dt = 0.2 if self._last_t_s is None else min(max(context.t_s - self._last_t_s, 0.01), 1.0)
        self._last_t_s = context.t_s
        last = np.asarray(context.last_command, dtype=np.float64)
        if last.shape != (3,) or not np.all(np.isfinite(last)):
            return v
        delta = v - last
        ratio = float(np.max(np.abs(delta) / (self._accel * dt)))
        return last + delta / ratio if ratio > 1.0 else v
