"""Local planners on the MPC tracker: a path follower's reference, tracked in the smooth set.

:class:`MpcPlanner` (configurations ``mpc-osqp``, ``mpc-casadi``, ``mpc-daqp``) turns the
global path into a reference horizon and lets the tracker (:mod:`mpc4wis.mpc`) follow it
inside the smooth set of the present branch vector:

- **Reference.** A carrot on the global path ``lookahead`` ahead of the robot (the
  lookahead grows with speed); the speed is regulated like Nav2's Regulated Pure
  Pursuit: by the path's curvature (a lateral-acceleration bound), by the clearance at the
  robot and along the lookahead (slower near obstacles), by a braking curve towards
  goals that need a stop and a passing speed at the others. The horizon previews the path:
  sample k drives towards the carrot of the arc position the robot will have reached.
- **Heading policy.** Along a leg the body turns so that the direction of travel is the
  translation *deepest inside the present smooth set* (straight ahead on forward
  branches, straight back on reversed ones), unless the goal's heading already keeps it
  deep; early enough before a goal with a heading it turns to the heading inside the
  goal's tolerance that keeps the travel deepest, while moving. The way round is the one
  along which the body direction of travel never crosses the set's gap (the travel's
  turn along the path minus the body direction's unwrapped change); where the travel
  lies past the edge, the robot slows down and turns nearly on the spot. So a fixed
  heading held at every goal (the rectangle, the figure-8) needs no flip.
- **Collision check.** The planned horizon is rolled out from the pose and checked against
  the costmap's clearance; when a predicted pose comes closer than the footprint plus a
  margin, the reference speed is cut and the tracker re-run; if that does not help the
  robot decelerates to a stop.
- **Flips.** :class:`~mpc4wis.mpc.FlipAdvisor` prices the other branch vectors; when a flip
  pays, the planner asks the motion controller for it through ``PlannerOutput.branches``
  (with a command that the new branches realise) until the controller has switched.

:class:`DwaMpcPlanner` (``dwa-mpc``) takes the stock DWA's chosen velocity as the reference
instead, so that the tracker only adds the smooth-set constraint to the DWA.

The configurations ``mpc-osqp``, ``mpc-casadi``, ``mpc-daqp`` and ``dwa-mpc`` are entries of
the planner registry (:mod:`mpc4wis.planning.registry`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mpc4wis.constraints import in_smooth_set
from mpc4wis.errors import ConfigurationError, check_fields
from mpc4wis.geometry import FloatArray, Polyline, rollout_steps, wrap_angle, wrap_angles
from mpc4wis.model import Robot, contact_velocities, steer_for_branches
from mpc4wis.mpc import (
    BackendOptions,
    FlipAdvisor,
    FlipAdvisorSettings,
    Tracker,
    TrackerSettings,
    TrackerSolution,
    backend_class,
    fallback_horizon,
    make_tracker,
)
from mpc4wis.planning.interfaces import LocalPlanner, PlannerContext, PlannerOutput
from mpc4wis.planning.progress import best_branches, free_direction
from mpc4wis.tracker.advisor import request_command

__all__ = [
    "DwaMpcPlanner",
    "MpcPlanner",
    "MpcPlannerSettings",
    "path_curvature",
    "preferred_direction",
]


@dataclass(frozen=True)
class MpcPlannerSettings:
    """Parameters of the MPC planners.

    Attributes
    ----------
    tracker
        Settings of the tracker (problem and search).
    solver
        Options of the tracker's backend (:class:`~mpc4wis.mpc.OsqpOptions`,
        :class:`~mpc4wis.mpc.DaqpOptions` or :class:`~mpc4wis.mpc.CasadiOptions`, matching
        the planner's backend), or None for the backend's defaults.
    flip
        Settings of the flip advisor.
    lookahead_m
        Smallest carrot distance along the path in [m].
    lookahead_time_s
        The carrot distance grows as speed × this [s].
    max_speed_m_s
        Largest translational speed in [m/s]; None = the robot's per-axis vx and vy
        limits along the present body direction of travel (up to √2 × vx along the body
        diagonals, as the DWA's velocity box allows).
    max_yaw_rate_rad_s
        Largest yaw rate of the reference in [rad/s]; None = the robot's wz limit.
    lateral_accel_m_s2
        Curvature regulation: ``v <= sqrt(lateral_accel / κ)``.
    slow_clearance_m
        Clearance regulation: within this free distance [m] (beyond the footprint) of an
        obstacle the speed scales down linearly ...
    min_speed_scale
        ... to at most this fraction of the regulated speed.
    brake_accel_m_s2
        Deceleration of the braking curve towards a stop in [m/s²]; None = 60 % of the vx
        acceleration limit.
    passing_speed_m_s
        Speed at which a goal without a stop is passed in [m/s].
    position_gain_1_s
        Final approach: the speed never exceeds this × the remaining distance [1/s].
    yaw_gain_1_s
        Proportional gain of the heading loop [1/s].
    stop_radius_m
        Within this distance [m] of a goal that needs a stop there is no translation.
    yaw_deadband_rad
        Heading errors below this [rad] command no rotation.
    collision_margin_m
        Extra clearance [m] beyond the footprint that the predicted horizon keeps. It covers
        the pose estimate's error near obstacles: the simulator's localisation (2 cm bias
        and 1 cm jitter per axis, 1σ) put the footprint 5 cm closer than estimated. Of the
        16 generated runs that had touched, 15 touched again with 0.05 m, 5 with 0.07 m and
        none with 0.09 m (some of them 10-20 % slower). Every try of the check keeps all of
        it (the slower ones and the escape too: a slower plan does not make the estimate
        better), and so does the command of a flip request.
    goal_yaw_distance_m
        Within this distance [m] of a goal with a heading that is passed without a stop,
        the robot turns to that heading (a goal with a stop: at rest).
    align_speed_m_s
        Below this reference speed [m/s] the robot is turning on the spot at a goal.
    align_creep_m_per_rad
        While it turns on the spot the reference creeps along the deepest direction of the
        smooth set by this much per radian of turn [m/rad] (a pure rotation lies outside
        the set of uniform branches when a wheel would point past its limit).
    stall_time_s, stall_progress_rad, stall_progress_m
        While it turns on the spot, or within a stop goal's tolerance, a flip is considered
        only when neither the heading error has shrunk by ``stall_progress_rad`` nor the
        distance by ``stall_progress_m`` within ``stall_time_s``.
    settle_fraction
        Within this fraction of a stop goal's position and heading tolerances the robot
        stops turning and translating (the goal needs rest).
    heading_clearance_rad
        Farther away it holds the goal's heading only when the direction of travel at that
        heading (now and one lookahead on) keeps every wheel at least this far [rad] from
        its steering limits on the present branches; otherwise it follows the smooth-set
        heading policy.
    goal_yaw_window
        Near a goal with a heading the robot aims at the heading within this fraction of
        the goal's yaw tolerance that keeps the direction of travel deepest in the present
        set (a goal with a stop: at most 0.9 × ``settle_fraction``, so it settles without
        a turn at rest).
    goal_yaw_rate_fraction
        The turn to a goal's heading starts ``goal_yaw_distance_m`` plus the distance
        covered at the present speed while turning at this fraction of the yaw-rate limit
        before the goal.
    turn_slow_rad, turn_clearance_rad
        While moving, a turn larger than ``turn_slow_rad`` [rad] whose present direction
        of travel lies closer than ``turn_clearance_rad`` [rad] to (or past) the edge of
        the present set scales the reference speed down in proportion (to 0 past the
        edge): the robot turns nearly on the spot there instead of asking for a flip.
    flips
        Let the flip advisor request flips (False: always stay on the present branches).
    flip_request_timeout_s
        A flip request is repeated for at most this long [s] while the controller stops
        and turns the wheels.
    escape_speed_m_s
        When neither the plan nor a slower one keeps the footprint clear, the robot steps
        away from the nearest obstacle at this speed [m/s] (if its present branches allow
        it) instead of stopping beside it.
    cruise_diagonal
        Along a leg with a free heading, travel along a body diagonal when the per-axis
        velocity limits allow more speed there and the wheels stay deep in the smooth set
        (see :meth:`MpcPlanner._cruise_direction`).
    leg_flips
        Decide once per goal how to drive its leg (:meth:`MpcPlanner._leg_branches`):
        when the present branches cannot travel towards it at its heading and another
        branch vector travels there deep inside its set, compare the time of turning the
        body away and back with the time of a stop and a flip at rest, and stop and flip
        when that is faster by ``leg_flip_margin_s`` [s] (at rest a flip costs only the
        wheels' reposition). The estimate of the turn overstates its cost (the body turns
        while it translates), so the margin is large: 4 s was the fastest of 0.5-6 s on
        16 generated held-heading cases, with 36 % fewer flips than 0.5 s. Legs with a
        free heading are decided the same way at the present heading.
    leg_reversal_margin_s
        The saving [s] a switch needs when no wheel turns by more than an eighth of a
        turn (every wheel keeps its angle and its drive reverses: no flip).
    leg_flip_all_wheels_s
        On top of ``leg_flip_margin_s``, the saving [s] a switch needs when it flips every
        wheel; one that flips k of N wheels needs k/N of it. The switch is the cheaper of
        two vectors: the deepest one for the leg, and the one that flips only the wheels
        whose present branch cannot hold the leg ``heading_clearance_rad`` deep. 0 by
        default: on the 44 generated cases (of 160) that had more than a third of the best
        aug-DWA's wheel flips or were slower than it, 1 s left 15 of them with at most that
        third (0 s: 11) and 4 s 35, but cases where a turn of the body replaced the flip
        came out 10-60 % slower, and with 1 s the shipped rectangle and figure-8 were
        12-18 % slower (their legs' switches, estimated as flips while the robot brakes,
        end as drive reversals at rest).
    nearest_heading, nearest_clearance_rad
        On a leg with a goal heading that the present branches cannot travel at (the
        direction of travel closer than ``heading_clearance_rad`` to a limit), turn the
        body away from the goal's heading only as far as keeps every wheel
        ``nearest_clearance_rad`` [rad] inside its range (:func:`nearest_heading_offset`),
        and price the leg's turn so in the leg decision; False: turn it to the set's
        cruise direction, as on a free leg. 1.2 rad (69°) leaves room for the travel to
        turn at a corner: on 27 generated cases where the nearest heading cost time or a
        stop, 0.6 rad lost most (``mpc-osqp`` 981 s against 896 s without the nearest
        heading), 0.9 rad 934 s, 1.2 rad 925 s, with ``mpc-daqp`` even (863-871 s).
    lookahead_legs, rest_swing_rad
        When a leg with a held heading begins, look this many legs ahead (this one and
        the following goals'; 0: not at all) and weigh the branch vectors to drive them
        on (:func:`plan_branches`, :meth:`MpcPlanner._branches_ahead`): a switch here is
        made when it turns no wheel by more than ``rest_swing_rad`` [rad] (a drive
        reversal) and the best sequence of switches that begins with it holds more legs,
        or flips fewer wheels, or stops fewer times than every one that keeps the present
        branches. At rest it is free; moving, it costs a stop. 0.49π: just short of the
        quarter turn past which the motion controller counts a branch change as a flip
        (``FlipSettings.flip_swing_rad``). On 34 generated cases, ``mpc-daqp``, 3
        seeds (the 31 that missed a target before the plan and 3 more; the script
        ``benchmarks/pilot_cases.py``): 15 of them with at most a third of the best
        aug-DWA's wheel flips at 0.49π, 7 at 0.4π (4 before the plan).
    clearance_push, push_fade_m
        Within ``slow_clearance_m`` of an obstacle the reference's direction of travel
        leans away from it, across the path, by up to ``clearance_push`` × the path's
        direction (at contact; in proportion to how far inside ``slow_clearance_m`` the
        footprint is), fading out linearly over the last ``push_fade_m`` [m] before a
        goal (0: no fade; :meth:`MpcPlanner._clearance_push`). A plan that follows the
        path blindly into a corner is slowed or stopped by the collision check; leaning
        away keeps it moving. Pilots with ``mpc-daqp``, 3 seeds: on the 38 generated cases
        that missed a target without the lean, travel summed 3,349 s without it, 3,255 s
        at 1.0, 3,194 s at 2.0 and 3,192 s at 3.0 (fading over 0.6 m); on those and 12 that
        then lost time or stalled in bays (50 cases), 4,468 s without the lean, 4,420 s
        fading over 0.6 m (20 recoveries against 11), 4,359 s over 1.2 m (11) and 4,347 s
        over 2.0 m (10).
    rest_speed_m_s
        A leg's flip waits until the command and the odometry are both slower than this
        [m/s], so the flip manager repositions at rest (no stop while moving).
    """

    tracker: TrackerSettings = field(default_factory=TrackerSettings)
    solver: BackendOptions | None = None
    flip: FlipAdvisorSettings = field(default_factory=FlipAdvisorSettings)
    lookahead_m: float = 0.6
    lookahead_time_s: float = 1.2
    max_speed_m_s: float | None = None
    max_yaw_rate_rad_s: float | None = None
    lateral_accel_m_s2: float = 0.5
    slow_clearance_m: float = 0.2
    min_speed_scale: float = 0.6
    brake_accel_m_s2: float | None = None
    passing_speed_m_s: float = 0.35
    position_gain_1_s: float = 1.2
    yaw_gain_1_s: float = 1.5
    stop_radius_m: float = 0.08
    yaw_deadband_rad: float = 0.03
    collision_margin_m: float = 0.09
    goal_yaw_distance_m: float = 0.6
    align_speed_m_s: float = 0.05
    align_creep_m_per_rad: float = 0.06
    stall_time_s: float = 1.0
    stall_progress_rad: float = 0.05
    stall_progress_m: float = 0.02
    settle_fraction: float = 0.4
    heading_clearance_rad: float = 0.6
    goal_yaw_window: float = 0.6
    goal_yaw_rate_fraction: float = 0.7
    turn_slow_rad: float = 0.5
    turn_clearance_rad: float = 0.1
    flips: bool = True
    flip_request_timeout_s: float = 4.0
    cruise_diagonal: bool = True
    escape_speed_m_s: float = 0.1
    leg_flips: bool = True
    leg_flip_margin_s: float = 4.0
    leg_reversal_margin_s: float = 0.5
    leg_flip_all_wheels_s: float = 0.0
    rest_speed_m_s: float = 0.02
    nearest_heading: bool = True
    nearest_clearance_rad: float = 1.2
    lookahead_legs: int = 4
    rest_swing_rad: float = 0.49 * math.pi
    clearance_push: float = 2.0
    push_fade_m: float = 1.2

    def __post_init__(self) -> None:
        check_fields(
            self,
            positive=(
                "stall_time_s",
                "stall_progress_rad",
                "stall_progress_m",
                "settle_fraction",
                "lookahead_m",
                "lookahead_time_s",
                "lateral_accel_m_s2",
                "slow_clearance_m",
                "min_speed_scale",
                "passing_speed_m_s",
                "position_gain_1_s",
                "yaw_gain_1_s",
                "stop_radius_m",
                "yaw_deadband_rad",
                "flip_request_timeout_s",
                "max_speed_m_s",
                "max_yaw_rate_rad_s",
                "brake_accel_m_s2",
                "goal_yaw_window",
                "goal_yaw_rate_fraction",
                "turn_slow_rad",
                "turn_clearance_rad",
                "rest_speed_m_s",
                "escape_speed_m_s",
            ),
            optional=True,
        )
        check_fields(
            self,
            non_negative=(
                "nearest_clearance_rad",
                "leg_flip_margin_s",
                "clearance_push",
                "push_fade_m",
                "leg_reversal_margin_s",
                "leg_flip_all_wheels_s",
                "lookahead_legs",
                "rest_swing_rad",
            ),
        )
        if self.goal_yaw_window > 1.0:
            raise ConfigurationError(
                f"goal_yaw_window: must lie in (0, 1], got {self.goal_yaw_window!r}"
            )
        if self.min_speed_scale > 1.0:
            raise ConfigurationError(
                f"min_speed_scale: must lie in (0, 1], got {self.min_speed_scale!r}"
            )
        if not (math.isfinite(self.collision_margin_m) and self.collision_margin_m >= 0):
            raise ConfigurationError(
                "collision_margin_m: must be a finite number >= 0, got "
                f"{self.collision_margin_m!r}"
            )


def _wheel_clearance(robot: Robot, branches: tuple[int, ...], angles: FloatArray) -> FloatArray:
    """Return each wheel's angular clearance [rad] from its limits, shape (N, *angles).

    For a pure translation at ``angles`` (body frame) every wheel points at the angle
    (forward branch) or the angle - π (reversed); the clearance is the distance of that
    direction to the nearer limit, negative outside the range (inf without limits).
    """
    a = np.asarray(angles, dtype=np.float64)
    flip = np.where(np.asarray(branches) > 0, 0.0, math.pi)
    shape = (robot.n_wheels,) + (1,) * a.ndim
    lo, hi = robot.steer_min_rad.reshape(shape), robot.steer_max_rad.reshape(shape)
    rel = wrap_angles(a[None] - flip.reshape(shape) - 0.5 * (lo + hi))
    out = 0.5 * (hi - lo) - np.abs(rel)
    return np.where(robot.unlimited.reshape(shape), np.inf, out)


def _clearance(robot: Robot, branches: tuple[int, ...], angles: FloatArray) -> FloatArray:
    """Return the smallest angular clearance [rad] of the wheels from their limits.

    The minimum over the wheels of :func:`_wheel_clearance`.
    """
    return np.asarray(np.min(_wheel_clearance(robot, branches, angles), axis=0))


def _wheel_angles(robot: Robot, branches: tuple[int, ...], body_rad: float) -> FloatArray:
    """Return each wheel's angle [rad] for a pure translation along ``body_rad``.

    On a reversed branch the wheel points the opposite way; an angle outside the range is
    clipped to the nearer limit (where the wheel would stand when it cannot follow).
    """
    theta = body_rad - np.where(np.array(branches) > 0, 0.0, math.pi)
    lo, hi = robot.steer_min_rad, robot.steer_max_rad
    centre = 0.5 * (lo + hi)
    angle = centre + wrap_angles(theta - centre)
    return np.clip(angle, lo, hi)


def plan_branches(
    robot: Robot,
    candidates: list[tuple[int, ...]],
    held: NDArray[np.bool_],
    legs: list[list[float]],
    steer_rad: FloatArray,
    first_body_rad: float,
    moving: bool,
    swing_rad: float,
) -> tuple[list[tuple[int, int, int]], list[int]]:
    """Return the best score of the branch sequences over ``legs`` that begin with each candidate.

    A sequence drives leg ``j`` on one of ``candidates`` and switches only between legs
    (at a goal, at rest: one stop), or before the first leg (a stop when ``moving``).
    Its score, compared in order: the legs it does not hold (``held``, shape
    (candidates, legs)), the wheel flips (a wheel that changes branch and turns by more
    than ``swing_rad`` [rad] from its angle at the end of the leg before, or from
    ``steer_rad`` before the first leg, to its angle for the next leg's first
    direction), the stops. ``legs`` are body directions [rad] of pure translation per
    leg (its first and last); the first leg starts at ``first_body_rad``, the travel at
    the present heading. ``candidates[0]`` are the present branches.

    Returns
    -------
    scores
        Per candidate, the best ``(unheld legs, wheel flips, stops)`` of the sequences
        that begin with it.
    first_flips
        Per candidate, the wheels a switch to it before the first leg flips.
    """
    n_c = len(candidates)
    vec = np.array(candidates)  # (C, N)

    def angles(body_rad: float) -> FloatArray:
        return np.stack([_wheel_angles(robot, c, body_rad) for c in candidates])  # (C, N)

    def flips(before: FloatArray, after: FloatArray, b_before: NDArray[Any]) -> NDArray[np.intp]:
        changed = vec[None, :, :] != b_before[:, None, :]  # (P, C, N)
        swing = np.abs(after[None, :, :] - before[:, None, :])
        return np.asarray(np.count_nonzero(changed & (swing > swing_rad), axis=2))

    start = flips(np.asarray(steer_rad)[None, :], angles(first_body_rad), vec[:1])[0]
    first_flips = [int(f) for f in start]
    stop0 = np.where(np.arange(n_c) == 0, 0, int(moving))
    # the score as one integer: unheld legs, then flips, then stops (each < 100)
    cost = 10_000 * (~held[:, 0]) + 100 * start + stop0  # (C,) per first candidate
    # best[c0, c]: the best score of sequences that begin with c0 and drive this leg on c
    best = np.full((n_c, n_c), np.iinfo(np.int64).max // 4, dtype=np.int64)
    best[np.arange(n_c), np.arange(n_c)] = cost
    for j in range(1, len(legs)):
        trans = 100 * flips(angles(legs[j - 1][-1]), angles(legs[j][0]), vec)  # (P, C)
        trans = trans + (1 - np.eye(n_c, dtype=np.int64))  # a switch is a stop
        step = best[:, :, None] + trans[None, :, :]  # (c0, P, C)
        best = np.min(step, axis=1) + 10_000 * (~held[:, j])[None, :]
    total = np.min(best, axis=1)
    scores = [(int(t) // 10_000, int(t) % 10_000 // 100, int(t) % 100) for t in total]
    return scores, first_flips


def _box_speed(robot: Robot, body_rad: float) -> float:
    """Return the largest translational speed [m/s] along a body direction within the box."""
    vx, vy = float(robot.max_body_velocity[0]), float(robot.max_body_velocity[1])
    c, s = abs(math.cos(body_rad)), abs(math.sin(body_rad))
    return min(vx / c if c > 1e-9 else math.inf, vy / s if s > 1e-9 else math.inf)


@lru_cache(maxsize=256)
def _preferred(robot: Robot, branches: tuple[int, ...]) -> float:
    angles = np.linspace(-math.pi, math.pi, 1441)[:-1]
    clearance = _clearance(robot, branches, angles)
    if not np.all(np.isfinite(clearance)):
        return 0.0 if branches[0] > 0 else math.pi
    top = np.flatnonzero(clearance >= np.max(clearance) - 1e-9)
    resultant = np.mean(np.exp(1j * angles[top]))
    return float(np.angle(resultant)) if abs(resultant) > 0.5 else float(angles[top[0]])


def preferred_direction(robot: Robot, branches: tuple[int, ...]) -> float:
    """Return the body-frame direction of pure translation deepest in the smooth set [rad].

    "Deepest" is the direction whose wheel angles stay farthest from every steering limit
    (the largest smallest angular clearance over the wheels). For symmetric limits this
    is 0 (straight ahead) on forward branches and π on reversed ones; asymmetric limits
    shift it towards the middle of their ranges.
    """
    return _preferred(robot, tuple(int(b) for b in branches))


#: Step [m] of the central differences of the footprint's clearance (the lean away from
#: obstacles): one cell of the shipped costmaps, over which their bilinear clearance is
#: smooth.
PUSH_STEP_M = 0.05

_OFFSETS = np.deg2rad(np.arange(-180.0, 180.5, 1.0))
_OFFSET_ORDER = np.argsort(np.abs(_OFFSETS), kind="stable")


def nearest_heading_offset(
    robot: Robot, branches: tuple[int, ...], angles: FloatArray, clearance_rad: float
) -> float | None:
    """Return the smallest turn [rad] of the body that keeps translations clear of limits.

    Parameters
    ----------
    robot
        The drive.
    branches
        The present branch vector.
    angles
        Body-frame directions of travel [rad] at the heading the turn starts from.
    clearance_rad
        The angular clearance [rad] every wheel must keep from its limits, for every one
        of ``angles``.

    Returns
    -------
    float or None
        The signed turn ``d`` (1° resolution, in [-π, π]; the heading becomes heading +
        ``d``, so each direction becomes angle - ``d``) of least magnitude, or None when no
        heading keeps that clearance.
    """
    rel = np.asarray(angles, dtype=np.float64).reshape(1, -1) - _OFFSETS[:, None]
    depth = np.min(_clearance(robot, branches, rel), axis=1)
    ok = depth[_OFFSET_ORDER] >= clearance_rad
    if not np.any(ok):
        return None
    return float(_OFFSETS[_OFFSET_ORDER[int(np.argmax(ok))]])


def _arrival(geo: Polyline) -> FloatArray:
    """Return the path's last 0.6 m as a vector [m]: the direction a leg arrives in."""
    end = geo.length_m
    return geo.point_at(end) - geo.point_at(max(end - 0.6, 0.0))


def path_curvature(path: Polyline, s0: float, s1: float) -> float:
    """Return the largest heading change per arc length between two positions [1/m].

    The spread of the segment headings from arc length ``s0`` to ``s1``, over at least
    0.2 m (a short window would turn a grid path's corner into a huge curvature).
    """
    headings = path.headings
    if headings.size < 2 or s1 - s0 < 1e-6:
        return 0.0
    i0, i1 = path.segment_at(s0), path.segment_at(s1)
    if i1 <= i0:
        return 0.0
    turn = float(np.max(headings[i0 : i1 + 1]) - np.min(headings[i0 : i1 + 1]))
    return turn / max(s1 - s0, 0.2)


class MpcPlanner:
    """The ``mpc-osqp`` / ``mpc-casadi`` / ``mpc-daqp`` local planner (see the module notes).

    Parameters
    ----------
    robot
        The drive (None = taken from the first context).
    backend
        Tracker backend, a name of :data:`mpc4wis.mpc.BACKENDS` (``"osqp"``, ``"casadi"``,
        ``"daqp"``).
    settings
        Planner settings.
    label
        The planner's name in results (default ``"mpc-<backend>"``).
    """

    def __init__(
        self,
        robot: Robot | None = None,
        backend: str = "osqp",
        settings: MpcPlannerSettings | None = None,
        label: str | None = None,
    ) -> None:
        backend_class(backend)  # an unknown name fails here, before any robot is given
        self.backend = backend
        self.settings = settings if settings is not None else MpcPlannerSettings()
        self.name = label or f"mpc-{backend}"
        self._robot: Robot | None = None
        self.tracker: Tracker | None = None
        self.advisor: FlipAdvisor | None = None
        if robot is not None:
            self.reset(robot)

    # -- state ---------------------------------------------------------------------------
    def reset(self, robot: Robot) -> None:
        """Forget all state before a new run (the tracker is rebuilt for a new robot)."""
        s = self.settings
        if self._robot is not robot or self.tracker is None:
            self.tracker = make_tracker(self.backend, robot, s.tracker, s.solver)
            pricing = make_tracker(self.backend, robot, s.tracker, s.solver)
            if s.flips and robot.n_wheels <= 8:
                # every branch vector may be priced and, after a flip, tracked: find their
                # pieces now, not in a tick
                pricing.prepare()
                self.tracker.prepare()
            self.advisor = FlipAdvisor(pricing, s.flip)
        else:
            self.tracker.reset()
            assert self.advisor is not None
            self.advisor.reset()
        self._robot = robot
        limits = robot.max_body_velocity
        self._v_max = float(s.max_speed_m_s or min(limits[0], limits[1]))
        self._w_max = float(s.max_yaw_rate_rad_s or limits[2])
        self._brake = float(s.brake_accel_m_s2 or 0.6 * robot.max_body_accel[0])
        self._last_t_s: float | None = None
        self._request: tuple[tuple[int, ...], float] | None = None
        self._turn: tuple[float, float, float] | None = None
        self._cruise_offset = 0.0
        self._leg: tuple[tuple[float, float, float | None], tuple[int, ...] | None] | None = None
        self._leg_request = False
        # where the wheels point (the last moving command on the present branches) and the
        # branch vector left last, with when: a switch back soon after is thrash
        self._steer = np.zeros(robot.n_wheels)
        self._branches: tuple[int, ...] | None = None
        self._left: tuple[tuple[int, ...], float] | None = None
        self.leg_flips = 0
        self.leg_reversals = 0
        self.leg_requests_dropped = 0
        self.collision_slowdowns = 0
        self.collision_stops = 0
        self.collision_escapes = 0
        self.flip_requests_blocked = 0

    # -- the reference -------------------------------------------------------------------
    def reference(
        self, context: PlannerContext, branches: tuple[int, ...]
    ) -> tuple[FloatArray, dict[str, Any]]:
        """Return the (N, 3) body-frame reference horizon and diagnostics."""
        s, ts = self.settings, self.settings.tracker.problem
        pose = np.asarray(context.pose, dtype=np.float64)
        xy, yaw = pose[:2], float(pose[2])
        goal = context.goal
        path = np.asarray(context.path, dtype=np.float64)
        if path.ndim != 2 or path.shape[0] < 2 or path.shape[1] != 2:
            path = np.vstack([xy, goal.xy])
        geo = Polyline(path)
        s_here = geo.arc_of(xy)
        remaining = max(geo.length_m - s_here, 0.0)
        to_goal = float(np.hypot(*(goal.xy - xy)))
        if to_goal < s.lookahead_m:
            remaining = max(remaining, to_goal)
        speed_now = float(np.hypot(*np.asarray(context.last_command, dtype=np.float64)[:2]))
        lookahead = max(s.lookahead_m, speed_now * s.lookahead_time_s)
        # -- speed regulation (box limits, curvature, clearance, goals)
        speed = self._v_max
        if s.max_speed_m_s is None:
            # the per-axis limits allow more than vx_max along the body diagonals
            ahead_xy = geo.point_at(s_here + lookahead) - xy
            if float(np.hypot(*ahead_xy)) > 1e-6:
                body = math.atan2(ahead_xy[1], ahead_xy[0]) - yaw
                speed = _box_speed(context.robot, body)
        kappa = path_curvature(geo, s_here, s_here + lookahead)
        if kappa > 1e-9:
            speed = min(speed, math.sqrt(s.lateral_accel_m_s2 / kappa))
        probe = np.vstack([xy[None], geo.point_at(s_here + np.linspace(0.0, lookahead, 6))])
        probe_poses = np.column_stack([probe, np.full(len(probe), yaw)])
        clearance = float(np.min(context.footprint.clearance(context.costmap, probe_poses)))
        scale = float(np.clip(clearance / s.slow_clearance_m, s.min_speed_scale, 1.0))
        speed *= scale
        settled = False
        near_stop = goal.stop and to_goal <= float(goal.xy_tolerance_m)
        if goal.stop:
            speed = min(speed, math.sqrt(2.0 * self._brake * remaining))
            speed = min(speed, s.position_gain_1_s * remaining)
            turning = goal.yaw_rad is not None and abs(
                wrap_angle(float(goal.yaw_rad) - yaw)
            ) > s.settle_fraction * float(goal.yaw_tolerance_rad)
            inside = to_goal <= s.settle_fraction * float(goal.xy_tolerance_m)
            if to_goal <= s.stop_radius_m or (inside and turning):
                # at the goal, or well inside its tolerance while turning to its heading
                speed = 0.0
            elif inside:
                # well inside the tolerance and the heading: settle (the goal needs rest)
                speed = 0.0
                settled = True
        else:
            speed = min(speed, math.sqrt(s.passing_speed_m_s**2 + 2.0 * self._brake * remaining))
        # -- heading policy
        carrot = geo.point_at(s_here + lookahead)
        direction = carrot - xy
        dist = float(np.hypot(*direction))
        travel = math.atan2(direction[1], direction[0])
        ahead = geo.point_at(s_here + 2.0 * lookahead) - carrot
        travels = [travel]
        if float(np.hypot(*ahead)) > 1e-3:
            travels.append(math.atan2(ahead[1], ahead[0]))
        moving = dist > 0.2 and speed > 0
        assert self.advisor is not None
        last = np.asarray(context.last_command, dtype=np.float64)
        at_rest = self.advisor.at_rest(last)
        robot = context.robot
        # a goal that needs a stop settles within settle_fraction of its tolerance
        fraction = (
            min(s.goal_yaw_window, 0.9 * s.settle_fraction) if goal.stop else s.goal_yaw_window
        )
        window = fraction * float(goal.yaw_tolerance_rad)
        yaw_window = yaw
        near_goal = False
        if goal.yaw_rad is not None:
            # the heading inside the goal's tolerance window that keeps the direction of
            # travel deepest in the set (at rest: the nearest one)
            offsets = np.linspace(-window, window, 9)
            candidates = float(goal.yaw_rad) + offsets
            if moving and not at_rest:
                depth = _clearance(robot, branches, travel - candidates)
                depth = depth - 1e-3 * np.abs(offsets)
                yaw_window = float(candidates[int(np.argmax(depth))])
            else:
                # at rest: the goal's heading itself (before a leg a flip to the branches
                # that travel deepest at it costs no stop now; a stop goal settles at it)
                yaw_window = float(goal.yaw_rad)
            # start turning early enough to arrive at the heading at the present speed
            turn_time = abs(wrap_angle(yaw_window - yaw)) / (
                s.goal_yaw_rate_fraction * self._w_max
            )
            near_goal = to_goal < max(
                s.goal_yaw_distance_m, s.goal_yaw_distance_m + speed_now * turn_time
            )
        if goal.yaw_rad is not None and (near_goal or not moving or at_rest):
            yaw_ref = yaw_window
            policy = "goal"
        elif (
            goal.yaw_rad is not None
            and float(np.min(_clearance(robot, branches, np.array(travels) - goal.yaw_rad)))
            >= s.heading_clearance_rad
        ):
            # travelling at the goal's heading keeps the wheels deep inside the set
            yaw_ref = float(goal.yaw_rad)
            policy = "goal"
        elif (
            goal.yaw_rad is not None
            and s.nearest_heading
            and (
                offset := nearest_heading_offset(
                    robot, branches, np.array(travels) - goal.yaw_rad, s.nearest_clearance_rad
                )
            )
            is not None
        ):
            # turn away from the goal's heading only as far as the set needs
            yaw_ref = wrap_angle(float(goal.yaw_rad) + offset)
            policy = "nearest"
        elif moving:
            body = self._cruise_direction(context, branches, travels, probe)
            yaw_ref = wrap_angle(travel - body)
            policy = "smooth-set"
        else:
            yaw_ref = yaw
            policy = "hold"
        # -- preview: sample k heads for the carrot of where the robot will be
        n, dt = ts.horizon, ts.dt_s
        k = np.arange(1, n + 1)
        s_pred = s_here + np.minimum(speed * k * dt, remaining)
        pos_pred = geo.point_at(s_pred)
        pos_pred[0] = xy + (pos_pred[0] - geo.point_at(s_here))  # keep the lateral offset once
        targets = geo.point_at(s_pred + lookahead)
        to_target = targets - np.vstack([xy, pos_pred[:-1]])
        norms = np.hypot(to_target[:, 0], to_target[:, 1])
        unit = np.where(norms[:, None] > 1e-9, to_target / np.maximum(norms, 1e-12)[:, None], 0.0)
        push = self._clearance_push(context, unit[0], to_goal)
        if push is not None:
            unit = unit + push[None, :]
            unit /= np.maximum(np.hypot(unit[:, 0], unit[:, 1]), 1e-12)[:, None]
        if dist < 1e-6:
            unit[:] = 0.0
        ref = np.zeros((n, 3))
        # The way round: while translating, turn the way that keeps the direction of
        # travel inside the present smooth set. With the robot moving, its direction of
        # travel turns (along the path) from the present one to the carrot's while the
        # body direction of travel must not cross the set's gap: the yaw change is the
        # travel's turn minus the body direction's change, unwrapped inside the set.
        turn = wrap_angle(yaw_ref - yaw)
        speed_last = float(np.hypot(last[0], last[1]))
        if moving and abs(turn) > s.yaw_deadband_rad:
            if speed_last > s.align_speed_m_s:
                body_now = math.atan2(last[1], last[0])
                body_ref = wrap_angle(travel - yaw_ref)
                pref = preferred_direction(robot, branches)
                # body angles relative to the set's centre, unwrapped (no gap crossing)
                d_body = wrap_angle(body_ref - pref) - wrap_angle(body_now - pref)
                d_travel = wrap_angle(travel - (yaw + body_now))
                topo = d_travel - d_body
                if abs(wrap_angle(topo - turn)) < 1e-6:
                    turn = topo
            else:
                other = turn - math.copysign(2.0 * math.pi, turn)
                frac = np.linspace(0.0, 1.0, 25)

                def sweep(total: float) -> float:
                    body = travel - (yaw + frac * total)
                    return float(np.min(_clearance(robot, branches, body)))

                if sweep(turn) < 0.0 and sweep(other) > sweep(turn):
                    turn = other
            if abs(turn) > s.turn_slow_rad and not at_rest:
                # the direction of travel lies at or past the edge of the present set and
                # a large turn brings it back inside: translate only as far as the set
                # allows (at its edge the robot turns nearly on the spot)
                depth_now = float(_clearance(robot, branches, np.array([travel - yaw]))[0])
                speed *= float(np.clip(depth_now / s.turn_clearance_rad, 0.0, 1.0))
        yaw_goal = yaw + turn
        yaw_k = yaw
        for j in range(n):
            err = yaw_goal - yaw_k
            wz = 0.0 if abs(err) < s.yaw_deadband_rad or settled else s.yaw_gain_1_s * err
            wz = float(np.clip(wz, -self._w_max, self._w_max))
            mid = yaw_k + 0.5 * wz * dt
            c, sn = math.cos(mid), math.sin(mid)
            vw = speed * unit[j]
            ref[j] = (c * vw[0] + sn * vw[1], -sn * vw[0] + c * vw[1], wz)
            yaw_k += wz * dt
        if speed < s.align_speed_m_s and s.align_creep_m_per_rad > 0:
            # Turning on the spot: a pure rotation may lie outside the smooth set (a wheel
            # would point past its limit); a slight creep along the deepest direction
            # brings it inside, so that the turn needs no flip.
            pref = preferred_direction(context.robot, branches)
            creep = s.align_creep_m_per_rad * np.abs(ref[:, 2])
            ref[:, 0] += creep * math.cos(pref)
            ref[:, 1] += creep * math.sin(pref)
        leg = self._leg_branches(context, geo, branches, travel, speed_now)
        if leg is not None:
            # stop here, flip at rest, and go on along the travel on the new branches
            ref[:] = 0.0
        info = {
            "leg_flip": leg,
            "travel_body_rad": wrap_angle(travel - yaw),
            "near_stop_goal": near_stop,
            "speed_ref_m_s": speed,
            "curvature_1_m": kappa,
            "clearance_m": clearance,
            "heading_policy": policy,
            "yaw_ref_rad": yaw_ref,
            "carrot": carrot,
        }
        return ref, info

    def _clearance_push(
        self, context: PlannerContext, ahead: FloatArray, to_goal: float
    ) -> FloatArray | None:
        """Return the (2,) lean away from a near obstacle (world frame), or None.

        The reference follows the path blind to obstacles; the collision check then slows
        or stops a plan that comes within ``collision_margin_m``. Within
        ``slow_clearance_m`` of an obstacle the direction of travel leans away from it
        instead: the lean is added to the (unit) direction of travel ``ahead`` before it
        is normalised again. It runs along the footprint clearance's gradient (central
        differences over :data:`PUSH_STEP_M` at the present pose and heading), only its
        part across ``ahead`` (never against progress), in proportion to how far inside
        ``slow_clearance_m`` the footprint is, times ``clearance_push``. Within
        ``push_fade_m`` of a goal it fades out, so that goals beside walls are reached.
        """
        s = self.settings
        if s.clearance_push <= 0.0:
            return None
        pose = np.asarray(context.pose, dtype=np.float64)
        h = PUSH_STEP_M
        poses = np.tile(pose, (5, 1))
        poses[1:, :2] += np.array([[h, 0.0], [-h, 0.0], [0.0, h], [0.0, -h]])
        gap = context.footprint.clearance(context.costmap, poses)
        deficit = (s.slow_clearance_m - float(gap[0])) / s.slow_clearance_m
        if deficit <= 0.0:
            return None
        grad = np.array([gap[1] - gap[2], gap[3] - gap[4]]) / (2.0 * h)
        norm = float(np.hypot(*grad))
        if norm < 1e-6:
            return None
        grad /= norm
        across = grad - float(grad @ ahead) * ahead
        fade = min(1.0, to_goal / s.push_fade_m) if s.push_fade_m > 0.0 else 1.0
        push: FloatArray = s.clearance_push * min(deficit, 1.0) * fade * across
        return push

    def _leg_branches(
        self,
        context: PlannerContext,
        geo: Polyline,
        branches: tuple[int, ...],
        travel: float,
        speed_now: float,
    ) -> tuple[int, ...] | None:
        """Return the branch vector to stop and switch to for this goal's leg, or None.

        Decided once per goal (hysteresis by construction), by predicted time:

        - the body direction of travel the leg needs, now and on arrival (along the path's
          last 0.6 m), at the goal's heading (best in its window) or, for a free heading,
          at the present one;
        - when the present branches cannot hold it (deeper than half
          ``heading_clearance_rad``) and the branch vector deepest on arrival
          (:func:`~mpc4wis.planning.progress.best_branches`, now and on arrival) can
          (deeper than ``heading_clearance_rad``, or than the present branches by half of
          it where that is less), a stop and a switch at rest (braking, the wheels'
          largest swing at the steering rate, accelerating; the swing to the travel's
          angles at the present heading, where the switch is made) is weighed against
          turning the body: away from the goal's heading and back, or once for a free
          heading, at ``goal_yaw_rate_fraction`` of the yaw-rate limit;
        - the switch must save ``leg_flip_margin_s`` when a wheel may turn by a quarter
          turn or more (a flip; an estimate over an eighth of a turn counts, as the
          wheels move while the robot brakes) and ``leg_reversal_margin_s`` when every
          wheel keeps its angle and only the drive reverses.

        Where no switch is needed for this leg, :meth:`_branches_ahead` may still make
        one that saves a flip at a later goal.
        """
        s, goal, robot = self.settings, context.goal, context.robot
        if not (s.flips and s.leg_flips):
            return None
        key = (goal.x_m, goal.y_m, goal.yaw_rad)
        if self._leg is None or self._leg[0] != key:
            yaw = float(np.asarray(context.pose, dtype=np.float64)[2])
            last = np.asarray(context.last_command, dtype=np.float64)
            if float(np.hypot(last[0], last[1])) > s.align_speed_m_s:
                present = math.atan2(last[1], last[0])  # where the wheels point now
            else:
                present = None
            wanted = self._decide_leg(robot, geo, goal, branches, travel, yaw, present, speed_now)
            if wanted is None:
                wanted = self._branches_ahead(context, geo, branches, travel, yaw, present)
            self._leg = (key, wanted)
        wanted = self._leg[1]
        if wanted is None or wanted == branches:
            return None
        return wanted

    def _decide_leg(
        self,
        robot: Robot,
        geo: Polyline,
        goal: Any,
        branches: tuple[int, ...],
        travel: float,
        yaw: float,
        present: float | None,
        speed_now: float,
    ) -> tuple[int, ...] | None:
        s = self.settings
        arrive = _arrival(geo)
        if float(np.hypot(*arrive)) < 1e-3:
            return None
        held = goal.yaw_rad is not None
        heading = float(goal.yaw_rad) if held else yaw
        angles = np.array([travel, math.atan2(arrive[1], arrive[0])]) - heading
        # the present branches at the best heading of the goal's window (as the heading
        # policy aims): can they drive the leg?
        window = s.goal_yaw_window * float(goal.yaw_tolerance_rad) if held else 0.0
        offsets = np.linspace(-window, window, 9)
        depth = _clearance(robot, branches, angles[None, :] - offsets[:, None])
        here = float(np.max(np.min(depth, axis=1)))
        # the vector deepest for the whole leg, now and on arrival, and the one that
        # flips only the wheels whose present branch cannot hold the leg
        deepest = best_branches(robot, angles, branches)
        if deepest == branches or here >= 0.5 * s.heading_clearance_rad:
            return None
        depths = np.min(_wheel_clearance(robot, branches, angles), axis=1)
        keep = depths >= s.heading_clearance_rad
        minimal = tuple(int(b) for b in np.where(keep, branches, deepest))
        now = self._steer if present is None else _wheel_angles(robot, branches, present)
        # a vector the leg needs deep, or, where the present one cannot drive the leg at
        # all, one clearly deeper than it (else the body turns round on the present one)
        need_depth = min(s.heading_clearance_rad, here + 0.5 * s.heading_clearance_rad)
        best: tuple[float, int, tuple[int, ...]] | None = None
        for wanted in dict.fromkeys((minimal, deepest)):
            if wanted == branches:
                continue
            if float(np.min(_clearance(robot, wanted, angles))) < need_depth:
                continue
            # the switch is made at rest at the present heading: the wheels' first angles
            # on the new branches are those of the travel there, not at the goal's heading
            need, flips = self._switch_time(robot, branches, wanted, now, travel - yaw, speed_now)
            if best is None or need < best[0]:
                best = (need, flips, wanted)
        if best is None:
            return None
        need, flips, wanted = best
        # the nearest turn away and back is an option only where the present branches
        # arrive at the goal's heading (within its window) as deep as a leg needs: at
        # the edge of the set the arrival itself is slow (the rectangle's corners)
        arrives = float(np.max(depth[:, -1])) >= 0.5 * s.heading_clearance_rad
        away = self._turn_away(robot, branches, angles, held and arrives)
        turn_s = (2.0 if held else 1.0) * away / (s.goal_yaw_rate_fraction * self._w_max)
        if turn_s <= need:
            return None
        self.leg_flips += int(flips > 0)
        self.leg_reversals += int(flips == 0)
        return wanted

    def _branches_ahead(
        self,
        context: PlannerContext,
        geo: Polyline,
        branches: tuple[int, ...],
        travel: float,
        yaw: float,
        present: float | None,
    ) -> tuple[int, ...] | None:
        """Return branches to switch to here that save flips on the legs ahead, or None.

        With ``lookahead_legs`` > 0 and a held heading: the legs are this one (the travel
        now and on arrival, at the goal's heading) and up to ``lookahead_legs`` - 1 of
        the following goals' (the straight line from the goal before, at the goal's
        heading; the look ends at a free heading). :func:`plan_branches` weighs every
        sequence of branch vectors over them (the present one, all forward, all
        reversed, and per wheel the branch that holds the longer run of legs), switching
        only at goals: first the legs held (this one ``heading_clearance_rad`` / 2 deep,
        the straight legs ahead ``heading_clearance_rad``, this one always for the
        present branches, which the leg decision has kept), then the wheel flips
        (switches that turn a wheel by more than ``rest_swing_rad``), then the stops.
        The switch here is made when the best sequence that begins with it is better than
        every one that keeps the present branches for this leg, and it turns no wheel by
        more than ``rest_swing_rad`` (a drive reversal), from the wheels' angles to the
        travel's at the present heading ``yaw`` [rad]. At rest (``present`` None) it is
        free; moving along ``present`` (the body direction [rad] of the last command) it
        costs a stop here.
        """
        s, robot, goal = self.settings, context.robot, context.goal
        if s.lookahead_legs <= 0 or not (s.flips and s.leg_flips) or goal.yaw_rad is None:
            return None
        heading = float(goal.yaw_rad)
        arrive = _arrival(geo)
        legs = [[travel - heading, math.atan2(arrive[1], arrive[0]) - heading]]
        before = goal
        for nxt in context.upcoming[: s.lookahead_legs - 1]:
            if nxt.yaw_rad is None:
                break
            step = (nxt.x_m - before.x_m, nxt.y_m - before.y_m)
            if float(np.hypot(*step)) > 1e-3:
                legs.append([math.atan2(step[1], step[0]) - float(nxt.yaw_rad)])
            before = nxt
        n = robot.n_wheels
        ok = {b: self._legs_ok(robot, b, legs) for b in ((1,) * n, (-1,) * n)}
        # per wheel, the branch that holds the longer run of legs from here
        runs = {b: np.where(v.all(axis=0), len(legs), np.argmin(v, axis=0)) for b, v in ok.items()}
        fwd, rev = runs[(1,) * n], runs[(-1,) * n]
        longest = np.where(fwd > rev, 1, np.where(rev > fwd, -1, np.asarray(branches)))
        candidates = list(
            dict.fromkeys([branches, (1,) * n, (-1,) * n, tuple(int(b) for b in longest)])
        )
        held = np.stack(
            [(ok[b] if b in ok else self._legs_ok(robot, b, legs)).all(axis=1) for b in candidates]
        )  # (candidates, legs)
        held[0, 0] = True  # the leg decision has kept the present branches for this leg
        steer = self._steer if present is None else _wheel_angles(robot, branches, present)
        scores, first_flips = plan_branches(
            robot,
            candidates,
            held,
            [[float(a) for a in leg] for leg in legs],
            steer,
            travel - yaw,
            moving=present is not None,
            swing_rad=s.rest_swing_rad,
        )
        # a switch here that holds this leg and flips no wheel
        free = [c for c in range(1, len(candidates)) if held[c, 0] and first_flips[c] == 0]
        best = min(free, key=lambda c: scores[c], default=None)
        if best is None or scores[best] >= scores[0]:
            return None
        self.leg_reversals += 1
        return candidates[best]

    def _legs_ok(
        self, robot: Robot, branches: tuple[int, ...], legs: list[list[float]]
    ) -> NDArray[np.bool_]:
        """Return per leg and wheel whether ``branches`` hold the leg, shape (legs, N)."""
        depth = np.stack(
            [np.min(_wheel_clearance(robot, branches, np.array(leg)), axis=1) for leg in legs]
        )  # (legs, N)
        # the legs ahead are straight lines between goals: the path may bend round
        # obstacles, so they must hold a whole heading_clearance_rad deep
        need = np.full((len(legs), 1), self.settings.heading_clearance_rad)
        need[0] *= 0.5
        ok: NDArray[np.bool_] = depth >= need
        return ok

    def _turn_away(
        self, robot: Robot, branches: tuple[int, ...], angles: FloatArray, nearest: bool
    ) -> float:
        """Return how far [rad] the body turns to drive a leg on the present branches.

        Where the nearest turn is an option (``nearest``: a held heading that the
        present branches arrive at deep enough) and ``nearest_heading`` is set, the
        largest of the nearest turns that keep each of ``angles`` (body directions of
        travel at the goal's heading) ``nearest_clearance_rad`` deep; otherwise the turn
        that brings the arrival's direction to the set's deepest one.
        """
        s = self.settings
        if nearest and s.nearest_heading:
            turns = [
                nearest_heading_offset(robot, branches, angles[i : i + 1], s.nearest_clearance_rad)
                for i in range(len(angles))
            ]
            if all(turn is not None for turn in turns):
                return max(abs(float(turn)) for turn in turns if turn is not None)
        return abs(wrap_angle(float(angles[-1]) - preferred_direction(robot, branches)))

    def _switch_time(
        self,
        robot: Robot,
        branches: tuple[int, ...],
        wanted: tuple[int, ...],
        now: FloatArray,
        body_rad: float,
        speed_now: float,
    ) -> tuple[float, int]:
        """Return the time [s] a switch to ``wanted`` must save, and the wheels it flips.

        Braking, the wheels' largest swing at the steering rate and accelerating again,
        plus ``leg_reversal_margin_s`` when no wheel flips, else ``leg_flip_margin_s`` and
        the flipped wheels' share of ``leg_flip_all_wheels_s``. A wheel changing branch
        flips when its angle moves by more than an eighth of a turn: the wheels move while
        the robot brakes, so an estimate near a quarter turn may end as a flip.
        """
        s = self.settings
        swing = np.abs(_wheel_angles(robot, wanted, body_rad) - now)
        changed = np.asarray(wanted) != np.asarray(branches)
        flips = int(np.count_nonzero(changed & (swing > 0.25 * math.pi)))
        accel = float(robot.max_body_accel[0])
        switch_s = (
            speed_now / self._brake
            + float(np.max(swing)) / robot.max_steer_rate_rad_s
            + self._v_max / accel
        )
        if flips == 0:
            return switch_s + s.leg_reversal_margin_s, 0
        share = flips / robot.n_wheels
        return switch_s + s.leg_flip_margin_s + share * s.leg_flip_all_wheels_s, flips

    def _cruise_direction(
        self,
        context: PlannerContext,
        branches: tuple[int, ...],
        travels: list[float],
        probe: FloatArray,
    ) -> float:
        """Return the body direction of travel [rad] along a leg with a free heading.

        The deepest direction of the smooth set, or (``cruise_diagonal``) the one a
        quarter turn to either side of it when that keeps every wheel at least
        ``heading_clearance_rad`` inside the set along the lookahead and the per-axis
        limits allow more speed there (up to √2 × along a square box's diagonal) and the
        footprint, turned so, does not come closer to obstacles along the lookahead
        (``probe``, the points of the clearance regulation) than the speed regulation
        allows at full speed. The choice sticks while it stays the fastest, so the body
        does not swing between the diagonals.
        """
        s, robot = self.settings, context.robot
        pref = preferred_direction(robot, branches)
        if not s.cruise_diagonal:
            return pref
        best, best_speed = pref, _box_speed(robot, pref)
        for offset in (self._cruise_offset, math.pi / 4, -math.pi / 4):
            if offset == 0.0:
                continue
            body = pref + offset
            depth = _clearance(robot, branches, np.array(travels) - (travels[0] - body))
            if float(np.min(depth)) < s.heading_clearance_rad:
                continue
            poses = np.column_stack([probe, np.full(len(probe), travels[0] - body)])
            gap = float(np.min(context.footprint.clearance(context.costmap, poses)))
            if gap < s.slow_clearance_m:
                continue
            speed = _box_speed(robot, body)
            if speed > best_speed * 1.02:
                best, best_speed = body, speed
        self._cruise_offset = wrap_angle(best - pref)
        return best

    # -- planning ------------------------------------------------------------------------
    def plan(self, context: PlannerContext) -> PlannerOutput:
        """Return the command of this cycle (see the module notes)."""
        start = time.perf_counter()
        if self._robot is None or self._robot is not context.robot:
            self.reset(context.robot)
        assert self.tracker is not None and self.advisor is not None
        s = self.settings
        branches = tuple(int(b) for b in np.asarray(context.branches).reshape(-1))
        period = 0.2 if self._last_t_s is None else context.t_s - self._last_t_s
        self._last_t_s = context.t_s
        step = int(np.clip(round(period / s.tracker.problem.dt_s), 1, s.tracker.problem.horizon))
        self._note_wheels(context, branches)
        self._expire_request(context.t_s, branches)
        ref, info = self.reference(context, branches)
        return self._track(context, branches, ref, info, step, start)

    def _note_wheels(self, context: PlannerContext, branches: tuple[int, ...]) -> None:
        """Track where the wheels point and which branch vector the controller left."""
        if self._branches is not None and branches != self._branches:
            self._left = (self._branches, context.t_s)
        self._branches = branches
        last = np.asarray(context.last_command, dtype=np.float64)
        if not self._resting(context) and np.all(np.isfinite(last)):
            cmd, _ = steer_for_branches(context.robot, last, branches, self._steer)
            self._steer = np.array(cmd.steer_rad, dtype=np.float64)

    def _undoes_switch(self, wanted: tuple[int, ...], t_s: float) -> bool:
        """Return True when ``wanted`` is the branch vector left within the refractory time.

        Such a request undoes a switch just made (a leg's or the advisor's): the two
        would take turns, and each turn can flip wheels.
        """
        if self._left is None:
            return False
        left, since = self._left
        return wanted == left and t_s - since < self.settings.flip.refractory_time_s

    def _expire_request(self, t_s: float, branches: tuple[int, ...]) -> None:
        """Forget a flip request once the controller has switched or it timed out."""
        if self._request is None:
            return
        wanted, since = self._request
        if wanted != branches and t_s - since <= self.settings.flip_request_timeout_s:
            return
        if wanted == branches and self._leg_request and self._leg is not None:
            # the leg's switch is made: this goal's leg is decided (no second request
            # when something switches back)
            self._leg = (self._leg[0], None)
        # switched, or timed out; timed out, the controller did not take the branches and a
        # leg's switch drives the leg on the present ones rather than stop and ask again
        # (dropped before this cycle's reference, which would stop for the same request)
        self._drop_request(drop_leg=wanted != branches)

    def _drop_leg(self) -> None:
        """Drive this goal's leg on the present branches (its switch is not asked for)."""
        if self._leg is not None:
            self._leg = (self._leg[0], None)
            self.leg_requests_dropped += 1

    def _drop_request(self, drop_leg: bool = True) -> None:
        """Forget the pending flip request; a leg's request drops its switch too (``drop_leg``)."""
        if drop_leg and self._leg_request:
            self._drop_leg()
        self._request = None
        self._leg_request = False
        assert self.tracker is not None
        self.tracker.reset()

    def _turn_stalled(self, context: PlannerContext, aligning: bool, info: dict[str, Any]) -> bool:
        """Return True when the final manoeuvre at a goal has stalled for ``stall_time_s``.

        While the robot turns on the spot or settles near a goal that needs a stop, a flip
        is considered only when neither the heading error nor the distance to the goal
        has shrunk for ``stall_time_s``: a slow manoeuvre that progresses needs no flip.
        """
        if not aligning:
            self._turn = None
            return False
        s = self.settings
        err = abs(wrap_angle(float(info.get("yaw_ref_rad", 0.0)) - float(context.pose[2])))
        dist = float(np.hypot(*(context.goal.xy - np.asarray(context.pose[:2]))))
        if (
            self._turn is None
            or err < self._turn[1] - s.stall_progress_rad
            or dist < self._turn[2] - s.stall_progress_m
        ):
            self._turn = (context.t_s, err, dist)
            return False
        return context.t_s - self._turn[0] >= s.stall_time_s - 1e-9

    @staticmethod
    def _leg_creep(robot: Robot, wanted: tuple[int, ...], info: dict[str, Any]) -> FloatArray:
        """Return the creep [m/s] that makes the controller take a leg's branches at rest.

        The flip manager switches to requested branches only when they realise the command
        on every wheel: the creep runs along the leg's direction of travel when the new set
        holds it, else along that set's deepest direction.
        """
        body = float(info["travel_body_rad"])
        for direction in (body, preferred_direction(robot, wanted)):
            creep = np.array([0.05 * math.cos(direction), 0.05 * math.sin(direction), 0.0])
            if bool(in_smooth_set(robot, creep, wanted, margin=1e-3)):
                return creep
        return creep

    def _resting(self, context: PlannerContext) -> bool:
        """Return True when the last command and the odometry are both (nearly) at rest."""
        limit = self.settings.rest_speed_m_s
        robot = context.robot
        for v in (context.last_command, context.velocity):
            u = contact_velocities(robot, np.asarray(v, dtype=np.float64))
            if float(np.max(np.hypot(u[..., 0], u[..., 1]))) >= limit:
                return False
        return True

    def _start_velocity(self, context: PlannerContext, branches: tuple[int, ...]) -> FloatArray:
        """Return the tracker's start: the last command if it is still in the smooth set."""
        robot = context.robot
        for candidate in (context.last_command, context.velocity):
            v = np.asarray(candidate, dtype=np.float64)
            if v.shape == (3,) and np.all(np.isfinite(v)):
                v = np.clip(v, -robot.max_body_velocity, robot.max_body_velocity)
                if in_smooth_set(robot, v, branches, margin=-1e-4):
                    return v
        return np.zeros(3)

    def _track(
        self,
        context: PlannerContext,
        branches: tuple[int, ...],
        ref: FloatArray,
        info: dict[str, Any],
        step: int,
        start: float,
    ) -> PlannerOutput:
        assert self.tracker is not None and self.advisor is not None
        s = self.settings
        tracker = self.tracker
        # a pending flip request: repeat it until the controller has switched (while its
        # command keeps the footprint clear: else it is dropped, see _flip_output)
        if self._request is not None:
            out = self._flip_output(context, self._request[0], ref, info, start)
            if out is not None:
                return out
            self._drop_request()
        v0 = self._start_velocity(context, branches)
        leg = info.get("leg_flip")
        wanted_leg = self._leg is not None and self._leg[1] == leg  # not dropped above
        if leg is not None and wanted_leg and self._resting(context):
            # at rest: the flip is a reposition of the wheels; a creep along the travel
            # that only the new branches realise makes the controller take them
            creep = np.tile(self._leg_creep(context.robot, leg, info), (len(ref), 1))
            out = self._flip_output(context, leg, creep, info, start)
            if out is not None:
                self._request = (leg, context.t_s)
                self._leg_request = True
                return out
            self._drop_leg()
        sol = tracker.solve(v0, ref, branches, shift_steps=step)
        sol, collision = self._checked(context, v0, ref, branches, sol)
        info = {**info, "collision": collision}
        aligning = bool(info.get("near_stop_goal")) or (
            info.get("speed_ref_m_s", math.inf) < s.align_speed_m_s
        )
        stalled = self._turn_stalled(context, aligning, info)
        if s.flips and collision == "clear" and (not aligning or stalled):
            # While the robot turns on the spot at a goal a flip waits until it is at rest
            # (it comes to rest by itself when the turn stalls in the present set).
            advice = self.advisor.advise(context.t_s, sol, ref, branches, v0, self._steer)
            info["flip_stay_cost"] = advice.stay_cost
            info["flip_cost"] = advice.flip_cost
            wanted = None if advice.request is None else tuple(int(b) for b in advice.request)
            if wanted is not None and not self._undoes_switch(wanted, context.t_s):
                out = self._flip_output(context, wanted, ref, info, start)
                if out is not None:
                    self._request = (wanted, context.t_s)
                    self._leg_request = False
                    return out
        # the plan's velocity at the end of this planning period, also for a fallback's
        # stop (its first step, held for the period, braked at a quarter of its rate)
        command = sol.horizon[step - 1]
        return PlannerOutput(
            velocity=np.array(command, dtype=np.float64),
            horizon=sol.horizon.copy(),
            branches=None,
            solve_time_s=time.perf_counter() - start,
            info={
                **info,
                "status": sol.status,
                "cost": sol.cost,
                "piece": sol.piece_index,
                "pieces_solved": sol.n_pieces_solved,
                "tracker_time_s": sol.solve_time_s,
                "fallbacks": tracker.fallbacks,
            },
        )

    def _flip_output(
        self,
        context: PlannerContext,
        wanted: tuple[int, ...],
        ref: FloatArray,
        info: dict[str, Any],
        start: float,
    ) -> PlannerOutput | None:
        """Ask for ``wanted`` with a command that those branches realise and these do not.

        None when that command, held over the horizon, does not keep the footprint clear
        (:meth:`_clear`, the tracked plans' rule): the controller drives it as it is, or on
        the present branches with the wheels swinging when it does not take the request,
        so it is checked like any other command.
        """
        assert self.advisor is not None
        pricing = self.advisor.tracker
        sol = pricing.solve(np.zeros(3), ref, wanted, linearisation=ref, update_state=False)
        v = request_command(context.robot, ref, wanted, sol)
        held = np.tile(np.asarray(v, dtype=np.float64), (len(ref), 1))
        if not self._clear(context)(held, self.settings.collision_margin_m):
            self.flip_requests_blocked += 1
            return None
        return PlannerOutput(
            velocity=np.array(v, dtype=np.float64),
            horizon=sol.horizon.copy(),
            branches=np.array(wanted, dtype=np.int8),
            solve_time_s=time.perf_counter() - start,
            info={**info, "status": "flip-request", "requested_branches": wanted},
        )

    def _clear(self, context: PlannerContext) -> Callable[[FloatArray, float], bool]:
        """Return ``clear(horizon, limit)``, the collision check of a horizon from the pose.

        Clear when every predicted footprint keeps ``limit`` [m] from the obstacles; when
        the footprint is already closer than that, when the horizon moves it away (never
        closer, and clearly clearer at its end).
        """
        dt = self.settings.tracker.problem.dt_s
        pose = np.asarray(context.pose, dtype=np.float64)
        footprint, costmap = context.footprint, context.costmap
        # Bilinear (inside the footprint's look-up): the nearest cell's clearance moves in
        # steps of half a cell, and a slow approach can stay on one step until contact.
        here = float(footprint.clearance(costmap, pose[None])[0])

        def clear(horizon: FloatArray, limit: float) -> bool:
            poses = rollout_steps(pose, horizon, dt)
            gap = footprint.clearance(costmap, poses)
            if np.all(gap >= limit):
                return True
            # Already too close: only a horizon that moves the footprint away is allowed
            # (never closer, and clearly clearer at its end). Allowing "not closer" alone
            # let the robot creep along a wall on the pose estimate's drift into contact.
            return bool(np.all(gap >= here - 1e-3) and gap[-1] >= min(limit, here + 0.01))

        return clear

    def _checked(
        self,
        context: PlannerContext,
        v0: FloatArray,
        ref: FloatArray,
        branches: tuple[int, ...],
        sol: TrackerSolution,
    ) -> tuple[TrackerSolution, str]:
        """Check the predicted horizon against the costmap; slow down or stop before contact.

        Every try keeps the whole margin: it stands for the pose estimate's error, which a
        slower plan does not shrink (with half of it in the slowest try and the escape,
        the generated bays' contacts came from plans the estimate put 45-60 mm clear, with
        the estimate 50-85 mm off towards the wall).
        """
        assert self.tracker is not None
        s = self.settings
        pose = np.asarray(context.pose, dtype=np.float64)
        need = s.collision_margin_m
        clear = self._clear(context)
        if clear(sol.horizon, need):
            return sol, "clear"
        # slower, and the slowest try turns slower too (a turning footprint's corners
        # sweep towards obstacles)
        for scale in ((0.5, 0.5, 1.0), (0.2, 0.2, 0.2)):
            # a re-solve at the same instant: the warm starts need no shift
            slower = self.tracker.solve(v0, ref * np.array(scale), branches, shift_steps=0)
            if clear(slower.horizon, need):
                self.collision_slowdowns += 1
                return slower, "slowed"
        away = free_direction(context)
        if away is not None:
            # step away from the nearest obstacle rather than wait beside it
            c, sn = math.cos(pose[2]), math.sin(pose[2])
            body = s.escape_speed_m_s * np.array(
                [c * away[0] + sn * away[1], -sn * away[0] + c * away[1], 0.0]
            )
            escape = self.tracker.solve(v0, np.tile(body, (len(ref), 1)), branches, shift_steps=0)
            if clear(escape.horizon, need):
                self.collision_escapes += 1
                return escape, "escape"
        self.collision_stops += 1
        dt = s.tracker.problem.dt_s
        horizon = fallback_horizon(context.robot, v0, s.tracker.problem.horizon, dt)
        stop = TrackerSolution(
            command=horizon[0].copy(),
            horizon=horizon,
            piece_index=sol.piece_index,
            status="collision-stop",
            cost=sol.cost,
            solve_time_s=sol.solve_time_s,
            n_pieces_solved=sol.n_pieces_solved,
            fallback=True,
            branches=sol.branches,
        )
        return stop, "stop"


class DwaMpcPlanner(MpcPlanner):
    """The ``dwa-mpc`` planner: a DWA's choice as the reference of the tracker.

    Parameters
    ----------
    robot, backend, settings, label
        See :class:`MpcPlanner`.
    reference_planner
        ``reference_planner(robot)`` returns the DWA that supplies the reference (the
        registry's ``dwa-mpc`` uses the stock chain of ``baseline-1``); it is called again
        for a new robot.
    """

    def __init__(
        self,
        robot: Robot | None = None,
        backend: str = "osqp",
        settings: MpcPlannerSettings | None = None,
        label: str | None = None,
        *,
        reference_planner: Callable[[Robot], LocalPlanner],
    ) -> None:
        self._reference_planner = reference_planner
        self._dwa: LocalPlanner | None = None
        super().__init__(robot, backend, settings, label or "dwa-mpc")

    def reset(self, robot: Robot) -> None:
        """Forget all state; rebuild the DWA for a new robot."""
        if self._dwa is None or self._robot is not robot:  # _robot: the last reset's
            self._dwa = self._reference_planner(robot)
        else:
            self._dwa.reset(robot)
        super().reset(robot)

    def reference(
        self, context: PlannerContext, branches: tuple[int, ...]
    ) -> tuple[FloatArray, dict[str, Any]]:
        """Return the DWA's chosen velocity, held over the horizon."""
        assert self._dwa is not None
        out = self._dwa.plan(context)
        v = np.asarray(out.velocity, dtype=np.float64)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            v = np.zeros(3)
        ref = np.tile(v, (self.settings.tracker.problem.horizon, 1))
        return ref, {"dwa_status": out.info.get("status"), "dwa_time_s": out.solve_time_s}
