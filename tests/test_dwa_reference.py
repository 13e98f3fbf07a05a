import dataclasses
import itertools
import math
import pickle

import numpy as np
import pytest
from fakes import DiscMap
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc4wis.dwa_reference import (
    PAPER_CONFIGS,
    DwaContext,
    DwaPlanner,
    DwaSettings,
    PathDistCritic,
    Polyline,
    SmoothnessCritic,
    SwerveConstraintCritic,
    dynamic_window,
    make_planner,
    paper_swerve_scale,
    rollout,
    sample_velocities,
)
from mpc4wis.errors import ConfigurationError
from mpc4wis.model import Robot
from mpc4wis.planning.dwa import presets
from mpc4wis.planning.interfaces import Goal, LocalPlanner, PlannerContext
from mpc4wis.planning.registry import planner_params

PAPER = Robot.paper()


def context(pose, velocity, path, goal, costmap=None, last_command=None):
    return PlannerContext(
        t_s=0.0,
        pose=np.asarray(pose, dtype=float),
        velocity=np.asarray(velocity, dtype=float),
        last_command=np.asarray(velocity if last_command is None else last_command, dtype=float),
        path=np.asarray(path, dtype=float),
        goal=goal,
        costmap=costmap or DiscMap(),
        robot=PAPER,
        branches=np.ones(4, dtype=np.int8),
    )


def drive(planner, start, goal, path, costmap=None, cycles=150, dt_s=0.2):
    """Kinematic closed loop: the command is realised exactly for one planning period."""
    pose = np.asarray(start, dtype=float)
    v = np.zeros(3)
    poses = [pose.copy()]
    outputs = []
    for _ in range(cycles):
        out = planner.plan(context(pose, v, path, goal, costmap))
        outputs.append(out)
        v = out.velocity
        pose = rollout(pose, v[None], [dt_s])[0, 0]
        poses.append(pose.copy())
        if np.hypot(*(pose[:2] - goal.xy)) < 0.05 and (
            goal.yaw_rad is None or abs(math.remainder(pose[2] - goal.yaw_rad, 2 * math.pi)) < 0.05
        ):
            break
    return np.array(poses), outputs


def straight(x1, y1=0.0, n=101):
    return np.stack([np.linspace(0.0, x1, n), np.linspace(0.0, y1, n)], axis=-1)


# -- settings ------------------------------------------------------------------------------------
def test_default_settings_follow_ros():
    s = DwaSettings()
    assert s.sim_time_s == 1.7
    assert s.n_grid_samples >= 2000
    assert s.forward_point_distance_m == 0.325
    assert s.times_s[-1] == pytest.approx(1.7) and s.times_s.size == 17


@pytest.mark.parametrize(
    "kwargs",
    [
        {"sim_time_s": 0.0},
        {"sim_dt_s": -0.1},
        {"sim_dt_s": 2.0},
        {"samples": (13, 13)},
        {"samples": (13, 0, 13)},
        {"max_velocity": (0.5, 0.5)},
        {"max_accel": (1.0, -1.0, 1.0)},
        {"max_speed_xy_m_s": 0.0},
        {"window_center": "imu"},
        {"forward_point_distance_m": -1.0},
        {"planning_period_s": math.nan},
    ],
)
def test_bad_settings_raise(kwargs):
    with pytest.raises(ConfigurationError):
        DwaSettings(**kwargs)


# -- sampling ------------------------------------------------------------------------------------
def test_dynamic_window_is_clipped_to_the_limits():
    lo, hi = dynamic_window([0.45, -0.1, 0.0], [0.5, 0.5, 1.0], [1.0, 1.0, 2.0], 0.2)
    np.testing.assert_allclose(lo, [0.25, -0.3, -0.4])
    np.testing.assert_allclose(hi, [0.5, 0.1, 0.4])


@pytest.mark.parametrize("center", [(0.0, 0.0, 0.0), (0.3, -0.2, 0.5), (0.5, 0.5, 1.0)])
def test_samples_cover_the_window_and_include_stop_and_present(center):
    s = DwaSettings()
    v, lo, hi = sample_velocities(s, PAPER, center)
    assert v.shape == (s.n_grid_samples + 2, 3)
    np.testing.assert_array_equal(v[-2], 0.0)
    np.testing.assert_allclose(v[-1], center)
    grid = v[:-2]
    assert np.all(grid >= lo - 1e-12) and np.all(grid <= hi + 1e-12)
    for k in range(3):
        assert np.unique(grid[:, k]).size == s.samples[k]
    assert np.all(np.abs(v) <= PAPER.max_body_velocity + 1e-12)


@pytest.mark.parametrize("center", [(0.0, 0.0, 0.0), (0.3, -0.2, 0.5), (0.5, 0.5, 1.0)])
def test_translational_speed_limit_drops_faster_samples(center):
    s = DwaSettings(max_speed_xy_m_s=0.5)
    v, lo, hi = sample_velocities(s, PAPER, center)
    assert np.all(np.hypot(v[:, 0], v[:, 1]) <= 0.5 + 1e-12)
    assert np.all(v[:-2] >= lo - 1e-12) and np.all(v[:-2] <= hi + 1e-12)
    c = np.asarray(center)
    if np.hypot(*c[:2]) <= 0.5:
        np.testing.assert_allclose(v[-1], c)
    else:  # the present velocity is scaled onto the speed circle
        assert np.hypot(*v[-1, :2]) == pytest.approx(0.5)


def test_limits_from_settings_override_the_robot():
    s = DwaSettings(max_velocity=(0.2, 0.1, 0.3), max_accel=(10.0, 10.0, 10.0))
    v, _, _ = sample_velocities(s, PAPER, (0.0, 0.0, 0.0))
    np.testing.assert_allclose(np.max(np.abs(v), axis=0), [0.2, 0.1, 0.3])


# -- planner -------------------------------------------------------------------------------------
def test_planner_implements_the_local_planner_protocol():
    planner = DwaPlanner(PAPER)
    assert isinstance(planner, LocalPlanner)
    out = planner.plan(context([0, 0, 0], [0, 0, 0], straight(3.0), Goal(3.0, 0.0)))
    assert out.info["status"] == "ok"
    assert out.info["n_samples"] >= 2000
    assert out.solve_time_s > 0
    assert out.branches is None
    assert out.horizon is not None and out.horizon.shape == (17, 3)
    assert set(out.info["critic_costs"]) == {c.name for c in planner.critics}


def test_planner_rejects_objects_without_the_critic_interface():
    with pytest.raises(ConfigurationError, match="critics\\[0\\]"):
        DwaPlanner(PAPER, critics=[object()])  # type: ignore[list-item]


@pytest.mark.parametrize("name", ["baseline-1", "aug-DWA-2"])
def test_planner_drives_to_the_goal_on_an_empty_map(name):
    planner = make_planner(name, PAPER)
    goal = Goal(3.0, 1.0, stop=True)
    path = straight(3.0, 1.0)
    poses, outputs = drive(planner, [0.0, 0.0, 0.0], goal, path)
    assert np.hypot(*(poses[-1, :2] - goal.xy)) < 0.1
    assert max(np.hypot(*o.velocity[:2]) for o in outputs) > 0.3  # it really drives
    # It follows the straight path closely.
    dist, _ = Polyline(path).project(poses[:, :2])
    assert np.max(dist) < 0.15


def test_planner_reaches_a_goal_heading():
    planner = DwaPlanner(PAPER)
    goal = Goal(1.5, 0.0, yaw_rad=math.pi / 2, stop=True)
    poses, _ = drive(planner, [0.0, 0.0, 0.0], goal, straight(1.5), cycles=200)
    assert np.hypot(*(poses[-1, :2] - goal.xy)) < 0.1
    assert abs(math.remainder(poses[-1, 2] - math.pi / 2, 2 * math.pi)) < 0.1


def test_planner_avoids_an_obstacle():
    # A disc blocks the straight line; the global path detours around it.
    costmap = DiscMap([(1.5, 0.0, 0.25)])
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.5, 0.7], [2.0, 0.0], [3.0, 0.0]])
    dense = np.vstack(
        [np.linspace(a, b, 20, endpoint=False) for a, b in itertools.pairwise(path)] + [path[-1:]]
    )
    goal = Goal(3.0, 0.0, stop=True)
    poses, outputs = drive(DwaPlanner(PAPER), [0.0, 0.0, 0.0], goal, dense, costmap)
    clearance = costmap.clearance_at(poses[:, :2])
    assert np.min(clearance) > 0.3  # the footprint never touches the disc
    assert np.hypot(*(poses[-1, :2] - goal.xy)) < 0.15
    assert all(o.info["status"] == "ok" for o in outputs)


def test_chosen_rollout_is_collision_free_in_front_of_a_wall():
    costmap = DiscMap([(1.0, y, 0.1) for y in np.linspace(-2, 2, 41)])
    planner = DwaPlanner(PAPER)
    out = planner.plan(
        context([0.0, 0.0, 0.0], [0.4, 0.0, 0.0], straight(3.0), Goal(3.0, 0.0), costmap)
    )
    assert out.info["status"] == "ok"
    assert np.isfinite(out.info["critic_costs"]["Obstacle"])
    end = rollout([0.0, 0.0, 0.0], out.velocity[None], DwaSettings().times_s)[0]
    assert np.min(costmap.clearance_at(end[:, :2])) >= 0.3


@given(
    st.floats(-0.5, 0.5),
    st.floats(-0.5, 0.5),
    st.floats(-1.0, 1.0),
)
@settings(max_examples=20, deadline=None)
def test_planner_respects_the_dynamic_window(vx, vy, wz):
    s = DwaSettings(samples=(7, 7, 7))
    planner = DwaPlanner(PAPER, s)
    present = np.array([vx, vy, wz])
    out = planner.plan(context([0, 0, 0], present, straight(-3.0, 2.0), Goal(-3.0, 2.0)))
    lo, hi = out.info["window_lo"], out.info["window_hi"]
    v = out.velocity
    inside = np.all(v >= lo - 1e-9) and np.all(v <= hi + 1e-9)
    assert inside or np.all(v == 0.0)
    reach = np.array([0.2, 0.2, 0.4])  # accel limits (1, 1, 2) times the 0.2 s period
    np.testing.assert_allclose(lo, np.clip(present - reach, -PAPER.max_body_velocity, None))
    np.testing.assert_allclose(hi, np.clip(present + reach, None, PAPER.max_body_velocity))


def test_no_admissible_sample_stops_the_robot():
    everywhere = DiscMap([(0.0, 0.0, 5.0)])
    out = DwaPlanner(PAPER).plan(
        context([0, 0, 0], [0.3, 0, 0], straight(3.0), Goal(3.0, 0.0), everywhere)
    )
    assert out.info["status"] == "no_admissible"
    np.testing.assert_array_equal(out.velocity, 0.0)
    assert out.info["n_admissible"] == 0


def test_swerve_critic_keeps_the_aug_planner_out_of_forbidden_regions():
    # The goal lies behind: the stock planner may back up (region 1); the forward-only
    # simple critic forbids jumping from region 0 into region 1.
    path = straight(-2.0)
    goal = Goal(-2.0, 0.0)
    present = np.array([0.2, 0.0, 0.0])
    aug = make_planner("aug-DWA-3", PAPER)
    out = aug.plan(context([0, 0, 0], present, path, goal))
    from mpc4wis.constraints import region_map

    assert region_map(PAPER).region_of(out.velocity) == 0


def test_reset_clears_critic_state():
    planner = make_planner("aug-DWA-1", PAPER)
    ctx = context([0, 0, 0], [0.2, 0, 0], straight(3.0), Goal(3.0, 0.0))
    first = planner.plan(ctx).velocity
    planner.plan(context([0, 0, 0], [-0.2, 0, 0], straight(-3.0), Goal(-3.0, 0.0)))
    planner.reset(PAPER)
    np.testing.assert_array_equal(planner.plan(ctx).velocity, first)


# -- presets -------------------------------------------------------------------------------------
TABLE_I = {
    "baseline-1": ("basic", None, None),
    "baseline-2": ("shortest", None, None),
    "aug-DWA-1": ("basic", "distance", (0,)),
    "aug-DWA-2": ("basic", "distance", (0, 1)),
    "aug-DWA-3": ("basic", "simple", (0,)),
    "aug-DWA-4": ("basic", "simple", (0, 1)),
}


@pytest.mark.parametrize("name", PAPER_CONFIGS)
def test_presets_follow_table_i(name):
    policy, mode, preferred = TABLE_I[name]
    params = planner_params(name)
    planner = make_planner(name, PAPER)
    assert params.policy == policy and planner.name == name
    row = presets.TABLE_I[name]
    assert (row.policy, row.scoring_mode, row.preferred_regions) == (policy, mode, preferred)
    assert row.shortest_transition == (policy == "shortest")
    swerve = [c for c in planner.critics if isinstance(c, SwerveConstraintCritic)]
    smooth = [c for c in planner.critics if isinstance(c, SmoothnessCritic)]
    if mode is None:
        assert not swerve and not smooth
    else:
        (critic,) = swerve
        assert critic.mode == mode and critic.preferred == preferred
        assert critic.metric == "paper"
        assert (critic.alpha_swerve, critic.gamma) == (5.0, 20.0)
        (sm,) = smooth
        assert (sm.alpha_smoothness, sm.dv_max) == (2.0, 0.2)
        assert sm.scale * sm.alpha_smoothness < critic.scale * critic.alpha_swerve
        assert critic.scale == paper_swerve_scale(PAPER)  # the "paper" rule
    # The paper's motion controller has no thrash guard; the wheels align before driving.
    assert params.flip_manager.thrash_guard is False
    assert params.flip_manager.align_drive is True
    if mode is not None:
        assert critic.present_velocity == "last_command"
        assert critic.stationary_threshold_m_s == params.flip_manager.moving_speed_m_s
    clone = pickle.loads(pickle.dumps(params))  # parameters travel to worker processes
    built = make_planner(clone, PAPER)
    assert isinstance(built, DwaPlanner) and built.name == name
    assert [c.name for c in built.critics] == [c.name for c in planner.critics]


def test_unknown_configuration_raises():
    with pytest.raises(ConfigurationError, match="aug-DWA-1"):
        make_planner("aug-DWA-9", PAPER)


def test_swerve_parameters_can_be_overridden():
    params = planner_params("aug-DWA-1")
    chain = tuple(
        c.replace(metric="exact") if c.kind == "SwerveConstraint" else c for c in params.critics
    )
    planner = make_planner(dataclasses.replace(params, critics=chain), PAPER)
    (critic,) = [c for c in planner.critics if isinstance(c, SwerveConstraintCritic)]
    assert critic.metric == "exact" and critic.present_velocity == "last_command"


def test_the_paper_scale_follows_the_chain_s_path_and_goal_weights():
    params = planner_params("aug-DWA-2")
    chain = tuple(c.replace(scale=64.0) if c.kind == "PathDist" else c for c in params.critics)
    planner = make_planner(dataclasses.replace(params, critics=chain), PAPER)
    (critic,) = [c for c in planner.critics if isinstance(c, SwerveConstraintCritic)]
    (path,) = [c for c in planner.critics if isinstance(c, PathDistCritic)]
    assert path.scale == 64.0
    assert critic.scale == pytest.approx(paper_swerve_scale(PAPER, path_weight=64.0))
    assert critic.scale > paper_swerve_scale(PAPER)


def test_local_plan_starts_at_the_robot_and_is_pruned():
    s = DwaSettings()
    path = straight(10.0, n=201)
    ctx = context([2.0, 0.3, 0.0], [0, 0, 0], path, Goal(10.0, 0.0))
    dctx = DwaContext.build(ctx, s, (np.zeros(3), np.zeros(3)))
    np.testing.assert_allclose(dctx.local_path.points[0], [2.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(dctx.local_goal, [2.0 + s.local_plan_length_m, 0.0], atol=1e-9)
    assert dctx.local_goal_arc_m == pytest.approx(s.local_plan_length_m)
    assert not dctx.reaches_goal and dctx.heading_blend == 0.0
    spacing = np.diff(dctx.local_path.cumulative)
    assert np.all(spacing[:-2] >= s.path_spacing_m - 1e-9)


def test_local_plan_of_a_self_crossing_path_follows_the_start():
    # A loop that comes back through the robot's position later on.
    theta = np.linspace(0, 2 * np.pi, 400)
    loop = np.stack([2 * np.sin(theta), 1 - np.cos(theta)], axis=-1)  # starts and ends at 0
    path = np.vstack([loop, [[0.0, 0.0], [-2.0, 0.0]]])
    ctx = context([0.0, 0.0, 0.0], [0, 0, 0], path, Goal(-2.0, 0.0))
    dctx = DwaContext.build(ctx, DwaSettings(), (np.zeros(3), np.zeros(3)))
    # The local plan heads along the start of the loop (+x, +y), not the final leg (-x).
    assert dctx.local_path.points[1, 0] > 0.0


def test_empty_path_falls_back_to_a_straight_line_to_the_goal():
    planner = DwaPlanner(PAPER)
    out = planner.plan(context([0, 0, 0], [0.2, 0, 0], np.zeros((0, 2)), Goal(2.0, 0.0)))
    assert out.info["status"] == "ok" and out.velocity[0] > 0.2
