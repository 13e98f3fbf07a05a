import math

import numpy as np
import pytest
from fakes import DiscMap
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc4wis.constraints import constraint_matrix, distance_to_discontinuity, region_map
from mpc4wis.dwa_reference import (
    CRITICS,
    DwaContext,
    DwaSettings,
    GoalAlignCritic,
    GoalDistCritic,
    GoalHeadingCritic,
    ObstacleCritic,
    OscillationCritic,
    PathAlignCritic,
    PathDistCritic,
    SmoothnessCritic,
    SwerveConstraintCritic,
    Trajectories,
    distance_swerve_cost,
    make_critic,
    paper_swerve_scale,
    simple_swerve_cost,
    smoothness_cost,
)
from mpc4wis.errors import ConfigurationError
from mpc4wis.footprint import Footprint
from mpc4wis.model import Robot
from mpc4wis.planning.interfaces import Goal, PlannerContext

PAPER = Robot.paper()
RMAP = region_map(PAPER)
ALPHA = 5.0
GAMMA = 20.0


def planner_context(
    velocity=(0.0, 0.0, 0.0),
    last_command=None,
    pose=(0.0, 0.0, 0.0),
    path=None,
    goal=None,
    costmap=None,
):
    goal = goal or Goal(5.0, 0.0)
    if path is None:
        path = np.stack([np.linspace(0.0, 5.0, 101), np.zeros(101)], axis=-1)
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


def dwa_context(settings=None, **kwargs):
    s = settings or DwaSettings()
    window = (np.full(3, -1.0), np.full(3, 1.0))
    return DwaContext.build(planner_context(**kwargs), s, window)


def trajectories(velocities, pose=(0.0, 0.0, 0.0), settings=None):
    s = settings or DwaSettings()
    return Trajectories.simulate(pose, np.atleast_2d(velocities), s.times_s)


def scored(critic, velocities, **kwargs):
    ctx = dwa_context(**kwargs)
    critic.prepare(ctx)
    return critic.score(trajectories(velocities, pose=kwargs.get("pose", (0.0, 0.0, 0.0))))


def region_velocity(region, speed=0.3):
    v = RMAP.sample_velocity(region)
    return speed * v / np.linalg.norm(v)


FORWARD = np.array([0.3, 0.0, 0.0])
BACKWARD = np.array([-0.3, 0.0, 0.0])


def test_reference_velocities_lie_in_the_expected_regions():
    assert RMAP.region_of(FORWARD) == 0
    assert RMAP.region_of(BACKWARD) == 1
    assert RMAP.n_regions == 12
    for r in range(RMAP.n_regions):
        assert RMAP.region_of(region_velocity(r)) == r


# -- simple scoring: every rule of section IV-B --------------------------------------------
@pytest.mark.parametrize("preferred", [(0,), (0, 1)])
def test_simple_same_preferred_region_is_free(preferred):
    critic = SwerveConstraintCritic("simple", preferred)
    cost = scored(critic, [FORWARD, [0.2, 0.1, 0.0], [0.4, 0.0, 0.1]], velocity=FORWARD)
    assert critic.present_region == 0
    np.testing.assert_array_equal(cost, 0.0)


def test_simple_same_non_preferred_region_costs_half_the_maximum():
    v2 = region_velocity(2)
    critic = SwerveConstraintCritic("simple", (0, 1), alpha_swerve=ALPHA)
    cost = scored(critic, [v2, 1.2 * v2], velocity=v2)
    np.testing.assert_allclose(cost, ALPHA / 2)
    # Region 1 is non-preferred in forward-only mode.
    critic = SwerveConstraintCritic("simple", (0,), alpha_swerve=ALPHA)
    np.testing.assert_allclose(scored(critic, [BACKWARD], velocity=BACKWARD), ALPHA / 2)


@pytest.mark.parametrize("target", [2, 3, 5, 11])
def test_simple_transition_into_a_non_preferred_region_is_inadmissible(target):
    critic = SwerveConstraintCritic("simple", (0, 1))
    cost = scored(critic, [region_velocity(target)], velocity=FORWARD)
    assert cost[0] == np.inf
    # ... also from another non-preferred region.
    source = 4 if target != 4 else 6
    cost = scored(critic, [region_velocity(target)], velocity=region_velocity(source))
    assert cost[0] == np.inf


def test_simple_forward_only_makes_backward_inadmissible_from_forward():
    critic = SwerveConstraintCritic("simple", (0,))
    assert scored(critic, [BACKWARD], velocity=FORWARD)[0] == np.inf


@pytest.mark.parametrize(
    ("preferred", "present", "candidate"),
    [
        ((0, 1), FORWARD, BACKWARD),  # between the two preferred regions
        ((0, 1), BACKWARD, FORWARD),
        ((0,), BACKWARD, FORWARD),  # from non-preferred back into the preferred region
        ((0, 1), region_velocity(2), FORWARD),
        ((0, 1), region_velocity(7), BACKWARD),
    ],
)
def test_simple_other_transitions_cost_the_maximum(preferred, present, candidate):
    critic = SwerveConstraintCritic("simple", preferred, alpha_swerve=ALPHA)
    assert scored(critic, [candidate], velocity=present)[0] == pytest.approx(ALPHA)


@pytest.mark.parametrize("present", [(0.0, 0.0, 0.0), (0.005, -0.005, 0.01), (0.03, 0.0, 0.0)])
def test_stationary_robot_may_enter_every_region(present):
    candidates = [region_velocity(r) for r in range(RMAP.n_regions)]
    # Simple scoring: every candidate is free.
    simple = SwerveConstraintCritic("simple", (0,), stationary_threshold_m_s=0.05)
    cost = scored(simple, candidates, velocity=present)
    assert simple.stationary
    np.testing.assert_array_equal(cost, 0.0)
    # Distance scoring lifts the transition rules but keeps eq. (12) of the candidate.
    distance = SwerveConstraintCritic("distance", (0,), stationary_threshold_m_s=0.05)
    cost = scored(distance, candidates, velocity=present)
    assert distance.stationary and np.all(np.isfinite(cost))
    d = distance_to_discontinuity(PAPER, np.array(candidates), "paper", yaw_weight_m=1.0)
    np.testing.assert_allclose(cost, ALPHA * np.exp(-GAMMA * d))
    off = SwerveConstraintCritic("distance", (0,), stationary_proximity=False)
    np.testing.assert_array_equal(scored(off, candidates, velocity=present), 0.0)


def test_stationary_needs_both_the_odometry_and_the_last_command_at_rest():
    critic = SwerveConstraintCritic("simple", (0,), stationary_threshold_m_s=0.05)
    # The robot has barely moved yet, but the planner already commands backwards driving.
    cost = scored(critic, [BACKWARD], velocity=(0.01, 0.0, 0.0), last_command=(-0.3, 0.0, 0.0))
    assert not critic.stationary
    assert cost[0] == ALPHA / 2  # stays in region 1, non-preferred
    scored(critic, [BACKWARD], velocity=(0.2, 0.0, 0.0), last_command=(0.0, 0.0, 0.0))
    assert not critic.stationary  # still rolling
    scored(critic, [BACKWARD], velocity=(0.04, 0.0, 0.0), last_command=(0.0, 0.0, 0.0))
    assert critic.stationary


@pytest.mark.parametrize("speed_m_s", [0.0, 0.02, 0.05, 0.07, 0.1, 0.2])
def test_eq12_fades_out_at_low_speed(speed_m_s):
    # Translation: every wheel's contact speed is the body speed.
    v = np.array([speed_m_s, 0.0, 0.0])
    critic = SwerveConstraintCritic("distance", (0,), stationary_threshold_m_s=0.05)
    cost = scored(critic, [v], velocity=FORWARD)[0]
    d = float(distance_to_discontinuity(PAPER, v, "paper", yaw_weight_m=1.0))
    fade = min(max(speed_m_s / 0.05 - 1.0, 0.0), 1.0)
    assert cost == pytest.approx(fade * ALPHA * math.exp(-GAMMA * d))
    plain = SwerveConstraintCritic("distance", (0,), low_speed_fade=False)
    assert scored(plain, [v], velocity=FORWARD)[0] == pytest.approx(ALPHA * math.exp(-GAMMA * d))


@pytest.mark.parametrize("mode", ["simple", "distance"])
def test_the_stop_never_changes_region(mode):
    # From a non-preferred region, stopping is neither inadmissible nor a transition.
    v2 = region_velocity(2)
    critic = SwerveConstraintCritic(mode, (0,), alpha_swerve=ALPHA)
    cost = scored(critic, [np.zeros(3), region_velocity(3)], velocity=v2)
    assert RMAP.region_of(np.zeros(3)) == 0
    assert cost[1] == np.inf  # a real transition into another non-preferred region
    assert cost[0] == (ALPHA / 2 if mode == "simple" else 0.0)


def test_simple_cost_function_matches_the_rules_table():
    regions = np.array([0, 1, 2, 3])
    np.testing.assert_array_equal(
        simple_swerve_cost(0, regions, (0, 1), 5.0), [0.0, 5.0, np.inf, np.inf]
    )
    np.testing.assert_array_equal(
        simple_swerve_cost(2, regions, (0, 1), 5.0), [5.0, 5.0, 2.5, np.inf]
    )
    np.testing.assert_array_equal(
        simple_swerve_cost(1, regions, (0,), 4.0), [4.0, 2.0, np.inf, np.inf]
    )


@pytest.mark.parametrize("source", ["odometry", "last_command"])
def test_present_velocity_source(source):
    critic = SwerveConstraintCritic("simple", (0,), present_velocity=source)
    cost = scored(critic, [BACKWARD], velocity=FORWARD, last_command=BACKWARD)
    # From odometry (forward) backward is a jump into a non-preferred region; from the last
    # command (backward) it stays in region 1.
    assert cost[0] == (np.inf if source == "odometry" else ALPHA / 2)


# -- distance-based scoring ------------------------------------------------------------------
def eq13_all_planes(v):
    """Eq. (13) by hand: min_j |B_j v| / ||B_j|| over the eight rows."""
    b = constraint_matrix(PAPER)
    return float(np.min(np.abs(b @ v) / np.linalg.norm(b, axis=1)))


def test_distance_cost_in_a_non_preferred_region_uses_eq13_over_all_planes():
    v = region_velocity(3, speed=0.25)
    d = eq13_all_planes(v)
    critic = SwerveConstraintCritic("distance", (0, 1), metric="paper", alpha_swerve=ALPHA)
    cost = scored(critic, [v], velocity=1.1 * v)
    assert cost[0] == pytest.approx(ALPHA * math.exp(-GAMMA * d))


def test_distance_cost_in_region0_ahead_of_the_auxiliary_planes():
    v = np.array([0.3, 0.0, 0.5])
    assert RMAP.region_of(v) == 0
    # Auxiliary planes v_x - w_l psi = 0 and v_x + w_r psi = 0 (w_l = w_r = 0.2).
    aux = np.array([[1.0, 0.0, -0.2], [1.0, 0.0, 0.2]]) / math.sqrt(1.04)
    ahead = aux @ v
    assert np.all(ahead > 0)
    k = int(np.argmin(ahead))
    projected = v - ahead[k] * aux[k]
    d = ahead[k] + eq13_all_planes(projected)
    critic = SwerveConstraintCritic("distance", (0,), metric="paper")
    cost = scored(critic, [v], velocity=FORWARD)
    assert cost[0] == pytest.approx(ALPHA * math.exp(-GAMMA * d))


def test_distance_cost_with_the_exact_metric():
    v = np.array([0.35, 0.1, -0.2])
    assert RMAP.region_of(v) == 0
    d = float(distance_to_discontinuity(PAPER, v, "exact"))
    critic = SwerveConstraintCritic("distance", (0,), metric="exact")
    assert scored(critic, [v], velocity=FORWARD)[0] == pytest.approx(ALPHA * math.exp(-GAMMA * d))


def test_distance_cost_decays_with_distance_from_the_planes():
    slow, fast = np.array([0.12, 0.0, 0.0]), np.array([0.5, 0.0, 0.0])
    critic = SwerveConstraintCritic("distance", (0,))
    cost = scored(critic, [slow, fast], velocity=FORWARD)
    assert 0 < cost[1] < cost[0] < ALPHA


@pytest.mark.parametrize(
    ("preferred", "present", "candidate", "expected"),
    [
        ((0,), FORWARD, BACKWARD, np.inf),
        ((0, 1), FORWARD, BACKWARD, ALPHA),
        ((0, 1), FORWARD, region_velocity(2), np.inf),
        ((0,), BACKWARD, FORWARD, ALPHA),
    ],
)
def test_distance_mode_scores_cross_region_transitions_like_simple_mode(
    preferred, present, candidate, expected
):
    critic = SwerveConstraintCritic("distance", preferred)
    assert scored(critic, [candidate], velocity=present)[0] == expected


def test_distance_swerve_cost_formula():
    np.testing.assert_allclose(
        distance_swerve_cost([0.0, 0.05, 0.1], 5.0, 20.0), 5.0 * np.exp([0.0, -1.0, -2.0])
    )


@pytest.mark.parametrize(
    "kwargs",
    [
        {"mode": "fancy"},
        {"metric": "manhattan"},
        {"preferred": ()},
        {"preferred": (-1,)},
        {"alpha_swerve": 0.0},
        {"gamma": -1.0},
        {"present_velocity": "imu"},
        {"scale": -1.0},
    ],
)
def test_swerve_critic_rejects_bad_parameters(kwargs):
    with pytest.raises(ConfigurationError):
        SwerveConstraintCritic(**kwargs)


# -- smoothness ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("proposed", "present", "expected"),
    [
        ((0.1, 0.0, 0.0), (0.1, 0.0, 0.0), 0.0),
        ((0.2, 0.0, 0.0), (0.1, 0.0, 0.0), 2.0 * 0.1 / 0.2),
        ((0.1, 0.06, 0.08), (0.1, 0.0, 0.0), 2.0 * 0.1 / 0.2),
        ((0.3, 0.0, 0.0), (0.1, 0.0, 0.0), 2.0),  # exactly dv_max: the maximum
        ((0.5, 0.0, 0.0), (0.1, 0.0, 0.0), 2.0),  # capped
    ],
)
def test_smoothness_cost_by_hand(proposed, present, expected):
    assert smoothness_cost(proposed, present, 2.0, 0.2) == pytest.approx(expected)
    critic = SmoothnessCritic(alpha_smoothness=2.0, dv_max=0.2)
    cost = scored(critic, [proposed], velocity=(9.0, 9.0, 9.0), last_command=present)
    assert cost[0] == pytest.approx(expected)


@given(
    st.lists(st.floats(-1, 1), min_size=3, max_size=3),
    st.lists(st.floats(-1, 1), min_size=3, max_size=3),
)
@settings(max_examples=50, deadline=None)
def test_smoothness_cost_is_bounded_and_monotone(a, b):
    a, b = np.array(a), np.array(b)
    c1 = float(smoothness_cost(a, b))
    c2 = float(smoothness_cost(b + 2 * (a - b), b))
    assert 0.0 <= c1 <= 2.0
    assert c2 >= c1 - 1e-12


def test_smoothness_from_odometry():
    critic = SmoothnessCritic(present_velocity="odometry")
    cost = scored(critic, [(0.2, 0.0, 0.0)], velocity=(0.1, 0.0, 0.0), last_command=(0, 0, 0))
    assert cost[0] == pytest.approx(1.0)


# -- stock critics ------------------------------------------------------------------------------
def test_path_distance_is_the_lateral_offset_of_the_end_point():
    s = DwaSettings()
    cost = scored(PathDistCritic(), [(0.0, 0.2, 0.0), (0.3, -0.1, 0.0)])
    np.testing.assert_allclose(cost, [0.2 * s.sim_time_s, 0.1 * s.sim_time_s], atol=1e-12)


def test_goal_distance_is_measured_along_the_path_to_the_local_goal():
    s = DwaSettings()
    # The local plan is 3 m of the 5 m path: the local goal is (3, 0).
    cost = scored(GoalDistCritic(), [(0.4, 0.0, 0.0), (0.0, 0.2, 0.0), (0.0, 0.0, 0.0)])
    end = 0.4 * s.sim_time_s
    np.testing.assert_allclose(cost, [3.0 - end, 3.0 + 0.2 * s.sim_time_s, 3.0], atol=1e-9)


def test_goal_distance_penalises_overshoot():
    s = DwaSettings()
    path = np.array([[0.0, 0.0], [0.5, 0.0]])
    cost = scored(GoalDistCritic(), [(0.5, 0.0, 0.0)], path=path, goal=Goal(0.5, 0.0))
    assert cost[0] == pytest.approx(0.5 * s.sim_time_s - 0.5)


def test_path_align_measures_the_nose_offset():
    s = DwaSettings()
    wz = 0.5
    yaw = wz * s.sim_time_s
    cost = scored(PathAlignCritic(), [(0.0, 0.0, wz), (0.3, 0.0, 0.0)])
    assert cost[0] == pytest.approx(s.forward_point_distance_m * math.sin(yaw))
    assert cost[1] == pytest.approx(0.0, abs=1e-12)


def test_goal_align_targets_the_front_goal():
    s = DwaSettings()
    cost = scored(GoalAlignCritic(), [(0.4, 0.0, 0.0)])
    nose = 0.4 * s.sim_time_s + s.forward_point_distance_m
    assert cost[0] == pytest.approx(3.0 + s.forward_point_distance_m - nose)


def test_alignment_critics_switch_off_next_to_the_goal():
    path = np.array([[0.0, 0.0], [0.2, 0.0]])
    for critic in (PathAlignCritic(), GoalAlignCritic()):
        cost = scored(critic, [(0.0, 0.0, 1.0)], path=path, goal=Goal(0.2, 0.0))
        assert cost[0] == 0.0


def test_obstacle_critic_takes_the_worst_cost_and_rejects_collisions():
    costmap = DiscMap([(1.0, 0.0, 0.2)])
    velocities = [(0.5, 0.0, 0.0), (0.0, 0.3, 0.0), (0.0, -0.05, 0.0), (-0.3, 0.0, 0.0)]
    cost = scored(ObstacleCritic(), velocities, costmap=costmap)
    assert cost[0] == np.inf  # drives into the disc
    traj = trajectories(velocities)
    worst = np.max(costmap.cost_at(traj.poses[..., :2]), axis=1)
    np.testing.assert_allclose(cost[1:], worst[1:])
    assert cost[3] == 0.0  # away from the obstacle, beyond the inflation


@pytest.mark.parametrize(
    ("footprint", "lethal"),
    [
        (Footprint.circle(0.45), True),  # the disc's edge is 0.4 m away: under 0.45 m
        (Footprint.circle(0.35), False),
        # a long thin footprint reaches 0.3 m + 0.15 m sideways, towards the disc: lethal
        (Footprint.around([[0.0, -0.3], [0.0, 0.3]], 0.15), True),
        (Footprint.around([[-0.3, 0.0], [0.3, 0.0]], 0.15), False),  # along x: 0.15 m
    ],
)
def test_obstacle_critic_uses_the_footprint(footprint, lethal):
    costmap = DiscMap([(0.0, 0.6, 0.2)], robot_radius_m=0.1, inflation_radius_m=0.2)
    ctx = planner_context(costmap=costmap)
    shaped = PlannerContext(**{**ctx.__dict__, "footprint": footprint})
    critic = ObstacleCritic()
    window = (np.full(3, -1.0), np.full(3, 1.0))
    critic.prepare(DwaContext.build(shaped, DwaSettings(), window))
    score = critic.score(trajectories([(0.0, 0.0, 0.0)]))[0]
    assert (score == np.inf) == lethal


def test_goal_heading_blends_in_near_a_goal_with_a_yaw():
    s = DwaSettings()
    goal = Goal(0.5, 0.0, yaw_rad=math.pi / 2)
    path = np.array([[0.0, 0.0], [0.5, 0.0]])
    ctx = dwa_context(path=path, goal=goal)
    assert ctx.heading_blend == pytest.approx(1.0 - 0.5 / s.goal_heading_activation_m)
    critic = GoalHeadingCritic()
    critic.prepare(ctx)
    cost = critic.score(trajectories([(0.0, 0.0, 0.0), (0.0, 0.0, 0.5)]))
    expected = ctx.heading_blend * np.abs([math.pi / 2, math.pi / 2 - 0.5 * s.sim_time_s])
    np.testing.assert_allclose(cost, expected)
    # Without a yaw, or far away, it is silent.
    assert np.all(scored(GoalHeadingCritic(), [(0.0, 0.0, 0.5)]) == 0.0)


def test_oscillation_critic_forbids_reversing_until_the_robot_moves():
    critic = OscillationCritic(reset_dist_m=0.05)
    samples = [(0.2, 0.0, 0.0), (-0.2, 0.0, 0.0)]
    critic.prepare(dwa_context())
    critic.debrief(np.array([0.2, 0.0, 0.0]))
    critic.prepare(dwa_context())
    critic.debrief(np.array([-0.2, 0.0, 0.0]))  # the sign flips: forward is now forbidden
    critic.prepare(dwa_context(pose=(0.01, 0.0, 0.0)))
    cost = critic.score(trajectories(samples))
    assert cost[0] == np.inf and cost[1] == 0.0
    critic.debrief(np.array([-0.2, 0.0, 0.0]))
    critic.prepare(dwa_context(pose=(-0.1, 0.0, 0.0)))
    critic.debrief(np.array([-0.2, 0.0, 0.0]))  # moved 0.1 m: flags reset
    critic.prepare(dwa_context(pose=(-0.1, 0.0, 0.0)))
    np.testing.assert_array_equal(critic.score(trajectories(samples)), 0.0)
    critic.reset()
    critic.prepare(dwa_context())
    np.testing.assert_array_equal(critic.score(trajectories(samples)), 0.0)


def test_oscillation_critic_ignores_components_within_its_deadband():
    critic = OscillationCritic(deadband=0.01)
    critic.prepare(dwa_context())
    critic.debrief(np.array([0.2, 0.0, 0.0]))
    critic.prepare(dwa_context())
    critic.debrief(np.array([-0.2, 0.0, 0.0]))  # forward (vx > 0) is now forbidden
    critic.prepare(dwa_context(pose=(0.01, 0.0, 0.0)))
    # A rotation in place sampled around a noisy, near-zero odometry is not "forward".
    samples = [(0.004, -0.003, 0.5), (0.02, 0.0, 0.5), (-0.2, 0.0, 0.0)]
    np.testing.assert_array_equal(critic.score(trajectories(samples)), [0.0, np.inf, 0.0])
    strict = OscillationCritic(deadband=0.0)
    strict.prepare(dwa_context())
    strict.debrief(np.array([0.2, 0.0, 0.0]))
    strict.prepare(dwa_context())
    strict.debrief(np.array([-0.2, 0.0, 0.0]))
    strict.prepare(dwa_context(pose=(0.01, 0.0, 0.0)))
    assert strict.score(trajectories(samples))[0] == np.inf
    with pytest.raises(ConfigurationError, match="deadband"):
        OscillationCritic(deadband=-1.0)


# -- registry and weights -----------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(CRITICS))
def test_registry_builds_every_critic(name):
    critic = make_critic(name, scale=2.0)
    assert critic.name == name and critic.scale == 2.0


def test_registry_rejects_unknown_names_and_parameters():
    with pytest.raises(ConfigurationError, match="unknown critic"):
        make_critic("Nope")
    with pytest.raises(ConfigurationError, match="bad parameters"):
        make_critic("PathDist", colour="red")


def test_score_before_prepare_raises():
    with pytest.raises(ConfigurationError, match="prepare"):
        PathDistCritic().score(trajectories([(0.1, 0.0, 0.0)]))


def test_paper_swerve_scale_is_sixty_percent_of_the_path_goal_spread():
    s = DwaSettings()
    scale = paper_swerve_scale(PAPER, s)
    spread = 2 * 1.0 * s.planning_period_s * s.sim_time_s
    assert scale * 5.0 == pytest.approx(0.6 * 28.0 * spread)
    assert scale == pytest.approx(2.2848)
