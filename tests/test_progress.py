"""The progress monitor: stall detection, recoveries in order, goal failure, the guard."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fakes import DiscMap

from mpc4wis.errors import ConfigurationError
from mpc4wis.model import Robot
from mpc4wis.planning.interfaces import Goal, PlannerContext, PlannerOutput
from mpc4wis.planning.progress import (
    RECOVERIES,
    ProgressMonitor,
    ProgressSettings,
    best_branches,
    distance_to_go,
)
from mpc4wis.sim.runner import run_closed_loop
from mpc4wis.sim.scenarios import parse_scenario

PAPER = Robot.paper()


GOAL = Goal(3.0, 0.0)


def context(t_s=0.0, pose=(0.0, 0.0, 0.0), goal=GOAL, branches=(1, 1, 1, 1), discs=()):
    pose = np.array(pose, dtype=float)
    return PlannerContext(
        t_s=t_s,
        pose=pose,
        velocity=np.zeros(3),
        last_command=np.zeros(3),
        path=np.array([pose[:2], goal.xy]),
        goal=goal,
        costmap=DiscMap(discs),
        robot=PAPER,
        branches=np.array(branches, dtype=np.int8),
        footprint=PAPER.footprint,
    )


def test_distance_to_go_is_the_path_ahead_plus_the_weighted_heading_error():
    ctx = context(pose=(1.0, 0.0, 0.5), goal=Goal(3.0, 0.0, yaw_rad=0.0))
    assert distance_to_go(ctx, 0.3) == pytest.approx(2.0 + 0.3 * 0.5)
    assert distance_to_go(ctx, 0.0) == pytest.approx(2.0)


@pytest.mark.parametrize(
    ("angle", "want"),
    [(0.0, (1, 1, 1, 1)), (math.pi, (-1, -1, -1, -1)), (math.pi / 2, (1, 1, 1, 1))],
)
def test_best_branches_of_the_paper_robot(angle, want):
    assert best_branches(PAPER, angle) == want


def test_best_branches_follow_asymmetric_limits():
    robot = Robot.rectangular(
        steer_min_deg=[-100, -100, -170, -170], steer_max_deg=[170, 170, 100, 100]
    )
    # the left wheels turn -100..170 deg, the right ones -170..100 deg: sideways to the
    # left is deep for the left wheels forward, for the right ones reversed
    assert best_branches(robot, math.radians(90)) == (1, 1, -1, -1)


def _stall(monitor, kinds_seen, t_end=120.0, **kw):
    t = 0.0
    while t < t_end:
        action = monitor.step(context(t_s=t, **kw), 0)
        if action not in (None, "replan") and action != "fail":
            kinds_seen.append(action)
            monitor.command(context(t_s=t, **kw))
        if action == "fail":
            return t
        t += 0.2
    return None


def test_a_stalled_robot_recovers_in_order_and_then_fails_the_goal():
    monitor = ProgressMonitor(ProgressSettings(window_s=2.0, recovery_time_s=1.0))
    seen: list[str] = []
    # a post right behind the robot: backing off is possible (away from it)
    t_fail = _stall(monitor, seen, pose=(0.0, 0.0, math.pi), discs=[(-0.8, 0.0, 0.05)])
    assert t_fail is not None and t_fail < 30.0
    kinds = [r.kind for r in monitor.recoveries]
    assert kinds == [k for k in RECOVERIES if k in kinds]  # the fixed order
    assert kinds[0] == "replan" and "flip" in kinds  # facing away: the reversed branches
    assert monitor.failure is not None and "goal 0" in monitor.failure
    assert monitor.step(context(t_s=t_fail + 1), 0) == "fail"


def test_progress_restarts_the_order_and_never_fails():
    monitor = ProgressMonitor(ProgressSettings(window_s=2.0))
    for k in range(200):
        t = 0.2 * k
        x = 0.012 * k  # 6 cm/s: 0.12 m every 2 s
        assert monitor.step(context(t_s=t, pose=(x, 0.0, 0.0), goal=Goal(5.0, 0.0)), 0) is None
    assert monitor.recoveries == [] and monitor.failure is None


def test_a_new_goal_starts_a_new_window():
    monitor = ProgressMonitor(ProgressSettings(window_s=2.0))
    assert monitor.step(context(t_s=0.0), 0) is None
    assert monitor.step(context(t_s=1.9), 0) is None
    assert monitor.step(context(t_s=2.1), 1) is None  # goal 1: fresh
    assert monitor.step(context(t_s=4.0), 1) is None
    assert monitor.step(context(t_s=4.2), 1) == "replan"


def test_the_guard_stops_a_command_into_an_obstacle_and_lets_one_away_pass():
    monitor = ProgressMonitor()
    ctx = context(discs=[(0.45, 0.0, 0.1)])  # 0.05 m in front of the footprint
    ahead = np.array([0.3, 0.0, 0.0])
    away = np.array([-0.3, 0.0, 0.0])
    assert np.all(monitor.guard(ctx, ahead) == 0.0)
    assert monitor.guard(ctx, away) is away
    assert monitor.guard_stops == 1
    off = ProgressMonitor(ProgressSettings(guard=False))
    assert off.guard(ctx, ahead) is ahead


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"window_s": 0.0}, "window_s"),
        ({"progress_m": -1.0}, "progress_m"),
        ({"enabled": 1}, "enabled"),
        ({"yaw_weight_m_per_rad": math.nan}, "yaw_weight_m_per_rad"),
    ],
)
def test_bad_settings_say_which(kwargs, match):
    with pytest.raises(ConfigurationError, match=match):
        ProgressSettings(**kwargs)


# -- closed loop ----------------------------------------------------------------------------
ROOM = """
name = "room"
time_limit_s = 200.0
[map]
resolution_m = 0.05
bounds_m = [-1.0, -1.5, 5.0, 1.5]
border_m = 0.1
circles = [[2.0, 0.0, 0.1]]
[start]
x_m = 0.0
y_m = 0.0
yaw_deg = 0.0
[[goals]]
x_m = 4.0
y_m = 0.0
"""


class Frozen:
    """A planner that never moves."""

    name = "frozen"

    def reset(self, robot):
        pass

    def plan(self, context):
        return PlannerOutput(velocity=np.zeros(3))


class Ram:
    """A planner that drives straight ahead whatever is there."""

    name = "ram"

    def reset(self, robot):
        pass

    def plan(self, context):
        return PlannerOutput(velocity=np.array([0.3, 0.0, 0.0]))


def test_a_planner_that_never_moves_ends_with_the_goal_failed_not_at_the_time_limit():
    result = run_closed_loop(parse_scenario(ROOM), Frozen(), seed=0)
    assert not result.reached
    assert result.goal_failure is not None and "goal 0" in result.goal_failure
    assert result.recoveries[0] == "replan"
    assert result.travel_time_s < 100.0
    assert result.collisions == 0
    summary = result.summary()
    assert summary["recoveries"] == len(result.recoveries) and summary["goal_failure"]


def test_a_planner_that_rams_a_post_is_stopped_by_the_guard():
    result = run_closed_loop(parse_scenario(ROOM), Ram(), seed=0, time_limit_s=12.0)
    assert result.collisions == 0 and result.min_clearance_m > -0.01
    assert result.guard_stops > 0
    assert not result.reached


def test_parameter_files_carry_the_monitor_and_runs_use_it():
    from dataclasses import replace

    from mpc4wis.planning.params import params_from_text, params_to_mapping
    from mpc4wis.planning.registry import PLANNERS, planner_params, register_planner

    params = params_from_text('name = "follow"\n[progress]\nwindow_s = 2.5\nguard = false\n')
    assert params.progress.window_s == 2.5 and params.progress.guard is False
    assert params_to_mapping(planner_params("aug-DWA-2"))["progress"]["window_s"] == 8.0
    with pytest.raises(ConfigurationError, match="window_s"):
        params_from_text('name = "follow"\n[progress]\nwindow_s = -1.0\n')
    register_planner("test-ram", lambda robot: Ram())
    try:
        base = planner_params("test-ram")
        guarded = run_closed_loop(parse_scenario(ROOM), base, seed=0, time_limit_s=12.0)
        off = replace(base, progress=ProgressSettings(enabled=False, guard=False))
        rammed = run_closed_loop(parse_scenario(ROOM), off, seed=0, time_limit_s=12.0)
    finally:
        PLANNERS.pop("test-ram", None)
    assert guarded.collisions == 0 and rammed.collisions == 1


def test_best_branches_over_several_directions_is_the_best_of_all_vectors():
    import itertools

    robot = Robot.rectangular(
        steer_min_deg=[-100, -140, -140, -100], steer_max_deg=[140, 100, 100, 140]
    )
    angles = np.radians([-154.0, -90.0])

    def depth(b):
        lo, hi = robot.steer_min_rad, robot.steer_max_rad
        out = np.inf
        for i, bi in enumerate(b):
            theta = angles - (0.0 if bi > 0 else math.pi)
            c = 0.5 * (lo[i] + hi[i])
            rel = (theta - c + math.pi) % (2 * math.pi) - math.pi
            out = min(out, float(np.min(0.5 * (hi[i] - lo[i]) - np.abs(rel))))
        return out

    best = max(itertools.product((1, -1), repeat=4), key=depth)
    assert depth(best_branches(robot, angles)) == pytest.approx(depth(best))
