import math
from dataclasses import replace

import numpy as np
import pytest

from mpc4wis.constraints import in_smooth_set
from mpc4wis.errors import ConfigurationError
from mpc4wis.geometry import Polyline, rollout_steps, wrap_angle
from mpc4wis.model import Robot
from mpc4wis.planning.costmap import Costmap, OccupancyGrid
from mpc4wis.planning.interfaces import Goal, LocalPlanner, PlannerContext
from mpc4wis.planning.mpc_planner import (
    DwaMpcPlanner,
    MpcPlanner,
    MpcPlannerSettings,
    nearest_heading_offset,
    path_curvature,
    plan_branches,
    preferred_direction,
)
from mpc4wis.planning.registry import make_planner, planner_names

PAPER = Robot.paper()
FORWARD = np.ones(4, dtype=np.int8)
REVERSED = -FORWARD
OPEN = Costmap(OccupancyGrid.empty((-5.0, -5.0, 5.0, 5.0), 0.05, border_m=0.1))
AHEAD = Goal(4.0, 0.0, stop=True)


def context(
    pose=(0.0, 0.0, 0.0),
    velocity=(0.0, 0.0, 0.0),
    goal=AHEAD,
    path=None,
    branches=FORWARD,
    costmap=OPEN,
    t_s=0.0,
    upcoming=(),
    robot=PAPER,
):
    pose = np.array(pose, dtype=float)
    if path is None:
        path = np.linspace(pose[:2], goal.xy, 40)
    v = np.array(velocity, dtype=float)
    return PlannerContext(
        t_s=t_s,
        pose=pose,
        velocity=v,
        last_command=v,
        path=np.asarray(path, dtype=float),
        goal=goal,
        costmap=costmap,
        robot=robot,
        branches=np.asarray(branches, dtype=np.int8),
        upcoming=tuple(upcoming),
    )


def test_preferred_direction():
    assert preferred_direction(PAPER, (1, 1, 1, 1)) == pytest.approx(0.0, abs=1e-9)
    assert abs(abs(preferred_direction(PAPER, (-1, -1, -1, -1))) - math.pi) < 1e-9
    lopsided = Robot.rectangular(steer_min_deg=-100, steer_max_deg=150)
    assert preferred_direction(lopsided, (1, 1, 1, 1)) == pytest.approx(math.radians(25), abs=0.01)
    assert preferred_direction(lopsided, (-1, -1, -1, -1)) == pytest.approx(
        math.radians(25 - 180), abs=0.01
    )


def test_path_curvature():
    geo = Polyline([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]])
    assert path_curvature(geo, 0.0, 1.0) == 0.0
    assert path_curvature(geo, 1.5, 2.5) == pytest.approx((math.pi / 2) / 1.0)
    assert path_curvature(geo, 1.9, 2.0) == pytest.approx((math.pi / 2) / 0.2)  # 0.2 m at least
    assert path_curvature(Polyline([[1.0, 1.0], [1.0, 1.0]]), 0.0, 1.0) == 0.0


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("lookahead_m", 0.0),
        ("min_speed_scale", 2.0),
        ("collision_margin_m", -1.0),
        ("goal_yaw_window", 1.5),
        ("turn_clearance_rad", 0.0),
        ("lookahead_legs", -1),
        ("nearest_clearance_rad", -0.1),
        ("rest_swing_rad", -0.1),
        ("clearance_push", -1.0),
        ("push_fade_m", -0.5),
    ],
)
def test_settings_are_checked(field, value):
    with pytest.raises(ConfigurationError, match=field):
        MpcPlannerSettings(**{field: value})


def test_unknown_backend():
    with pytest.raises(ConfigurationError, match="backend"):
        MpcPlanner(PAPER, backend="cvx")


@pytest.mark.parametrize("backend", ["osqp", "casadi"])
def test_planner_output_is_finite_and_in_the_smooth_set(backend):
    planner = MpcPlanner(PAPER, backend)
    assert isinstance(planner, LocalPlanner)
    v = np.zeros(3)
    for k in range(15):
        out = planner.plan(context(velocity=v, t_s=0.2 * k))
        assert out.branches is None
        assert np.all(np.isfinite(out.velocity))
        assert in_smooth_set(PAPER, out.velocity, FORWARD, margin=-5e-4)
        assert in_smooth_set(PAPER, out.horizon, FORWARD, margin=-5e-4).all()
        v = out.velocity
    assert v[0] > 0.3  # it drives towards the goal straight ahead
    assert out.info["heading_policy"] == "smooth-set"


def test_heading_policy_faces_the_direction_of_travel():
    straight = replace(MpcPlannerSettings(), cruise_diagonal=False)
    planner = MpcPlanner(PAPER, settings=straight)
    # goal to the left, heading free: the reference turns the body towards it
    out = planner.plan(context(goal=Goal(0.0, 3.0, stop=True)))
    assert out.info["yaw_ref_rad"] == pytest.approx(math.pi / 2, abs=0.05)
    # on reversed branches the robot backs towards it instead
    planner.reset(PAPER)
    out = planner.plan(context(goal=Goal(0.0, 3.0, stop=True), branches=REVERSED))
    assert abs(out.info["yaw_ref_rad"] - (-math.pi / 2)) < 0.05


def test_a_free_heading_cruises_along_a_body_diagonal_where_the_box_allows_more_speed():
    planner = MpcPlanner(PAPER)
    out = planner.plan(context(goal=Goal(0.0, 3.0, stop=True)))
    # the travel (north) lies 45 deg off the body's x axis: up to sqrt(2) x 0.5 m/s
    body = wrap_angle(math.pi / 2 - out.info["yaw_ref_rad"])
    assert abs(body) == pytest.approx(math.pi / 4, abs=0.05)


def test_sideways_heading_is_held_when_the_set_allows_it():
    planner = MpcPlanner(PAPER)
    goal = Goal(0.0, 3.0, yaw_rad=0.0)  # move left, keep facing +x: 90 deg, inside 130
    out = planner.plan(context(goal=goal, velocity=(0.0, 0.2, 0.0)))
    assert out.info["heading_policy"] == "goal"
    assert out.info["yaw_ref_rad"] == 0.0


@pytest.mark.parametrize("angle_deg", [-170.0, -120.0, 0.0, 45.0, 100.0, 150.0, 179.0])
@pytest.mark.parametrize("branches", [(1, 1, 1, 1), (-1, -1, -1, -1), (1, -1, 1, -1)])
def test_the_nearest_heading_is_the_smallest_turn_that_keeps_the_clearance(angle_deg, branches):
    robot = Robot.rectangular(steer_min_deg=-100, steer_max_deg=140)
    angles = np.radians([angle_deg, angle_deg + 5.0])
    depth = 0.4
    turn = nearest_heading_offset(robot, branches, angles, depth)
    assert turn is not None

    def clearance(d: float) -> float:
        per_wheel = []
        for w, b in enumerate(branches):
            rel = angles - d - (0.0 if b > 0 else math.pi)
            lo, hi = robot.steer_min_rad[w], robot.steer_max_rad[w]
            centre = 0.5 * (lo + hi)
            off = (rel - centre + math.pi) % (2 * math.pi) - math.pi
            per_wheel.append(np.min(0.5 * (hi - lo) - np.abs(off)))
        return float(min(per_wheel))

    assert clearance(turn) >= depth - 1e-9
    # no turn of a smaller magnitude (on the same 1 deg grid) keeps it
    smaller = np.radians(np.arange(-180.0, 181.0, 1.0))
    smaller = smaller[np.abs(smaller) < abs(turn) - 1e-9]
    assert all(clearance(d) < depth for d in smaller)
    if clearance(0.0) >= depth:
        assert turn == 0.0


def test_no_heading_keeps_a_clearance_deeper_than_half_the_range():
    robot = Robot.rectangular(steer_min_deg=-100, steer_max_deg=100)
    assert nearest_heading_offset(robot, (1, 1, 1, 1), np.zeros(1), math.radians(101)) is None


@pytest.mark.parametrize("nearest", [True, False])
def test_a_held_heading_turns_only_as_far_as_the_set_needs(nearest):
    # 3 m to the left (-x) at a held heading of 10 deg: 170 deg from the body's x axis,
    # past the 130 deg limit; moving at 0.3 m/s, far from the goal
    settings = MpcPlannerSettings(nearest_heading=nearest, leg_flips=False)
    planner = MpcPlanner(PAPER, settings=settings)
    heading = math.radians(10.0)
    goal = Goal(-3.0, 0.0, yaw_rad=heading)
    out = planner.plan(context(pose=(0.0, 0.0, heading), velocity=(-0.3, 0.0, 0.0), goal=goal))
    turn = abs(wrap_angle(out.info["yaw_ref_rad"] - heading))
    if nearest:
        # the travel (170 deg) must lie 1.2 rad inside +-130 deg: a turn of about 109 deg
        assert out.info["heading_policy"] == "nearest"
        needed = math.radians(170.0) - (math.radians(130.0) - settings.nearest_clearance_rad)
        assert turn == pytest.approx(needed, abs=math.radians(1.5))
    else:
        # to the set's cruise direction (the body's x axis or a diagonal): 125 deg or more
        assert out.info["heading_policy"] == "smooth-set"
        assert turn > math.radians(120.0)


def _slalom(heading: float) -> tuple[Goal, ...]:
    # at a held heading of 0: a first leg at 112 deg of the body's x axis (both branch
    # sets hold it, the forward one 18 deg inside its 130 deg limit), then legs at 177 and
    # 110 deg, which only the reversed branches hold deep enough
    return (
        Goal(-0.6, 1.5, yaw_rad=heading),
        Goal(-2.8, 1.6, yaw_rad=heading),
        Goal(-3.3, 3.0, yaw_rad=heading, stop=True),
    )


@pytest.mark.parametrize(("lookahead", "switch"), [(4, True), (1, False), (0, False)])
def test_at_rest_the_branches_that_hold_the_legs_ahead_are_taken(lookahead, switch):
    goals = _slalom(0.0)
    planner = MpcPlanner(PAPER, settings=MpcPlannerSettings(lookahead_legs=lookahead))
    out = planner.plan(context(goal=goals[0], upcoming=goals[1:]))
    if switch:
        # the wheels swing 68 deg (from 0 to -68): a drive reversal, no flip
        assert out.info.get("leg_flip") == (-1, -1, -1, -1)
        assert out.branches is not None and tuple(out.branches) == (-1, -1, -1, -1)
        assert in_smooth_set(PAPER, out.velocity, REVERSED)  # the creep, on the new set
        assert planner.leg_reversals == 1
    else:
        assert out.info.get("leg_flip") is None


def test_a_switch_for_the_legs_ahead_weighs_the_switches_after_it():
    # a fourth leg straight ahead (+x, body 0 deg) that only the forward branches hold:
    # on the reversed ones the robot switches back there, from -70 deg to 0 deg, a drive
    # reversal; on the forward ones it would flip at the second goal (from 112 deg to
    # -3 deg). So the reversed branches are taken now, as with three legs in view
    goals = (*_slalom(0.0)[:2], Goal(-3.3, 3.0, yaw_rad=0.0), Goal(-1.0, 3.0, yaw_rad=0.0))
    for lookahead in (3, 4):
        planner = MpcPlanner(PAPER, settings=MpcPlannerSettings(lookahead_legs=lookahead))
        out = planner.plan(context(goal=goals[0], upcoming=goals[1:]))
        assert out.info.get("leg_flip") == (-1, -1, -1, -1)


def test_a_leg_the_present_branches_cannot_drive_switches_to_a_shallow_but_deeper_set():
    # limits -50..150 deg: a leg at 160 deg lies 10 deg past the forward branches' limit;
    # the reversed ones hold it 30 deg deep (less than heading_clearance_rad, 34 deg),
    # with the wheels at -20 deg from 0 (a drive reversal at rest), quicker than turning
    # the body by 110 deg
    robot = Robot.rectangular(steer_min_deg=-50, steer_max_deg=150)
    d = math.radians(160.0)
    goal = Goal(3.0 * math.cos(d), 3.0 * math.sin(d))
    planner = MpcPlanner(robot)
    out = planner.plan(context(goal=goal, robot=robot))
    assert out.info.get("leg_flip") == (-1, -1, -1, -1)
    assert planner.leg_reversals == 1


def _legs_deg(*legs: tuple[float, ...]) -> list[list[float]]:
    return [[math.radians(a) for a in leg] for leg in legs]


def test_plan_branches_scores_legs_flips_and_stops():
    fwd, rev = (1, 1, 1, 1), (-1, -1, -1, -1)
    legs = _legs_deg((112.0, 112.0), (177.0,), (110.0,), (0.0,))
    held = np.array(
        [
            [True, False, False, True],  # forward: 18 deg inside +-130 deg at 112 deg
            [True, True, True, False],
        ]
    )
    scores, first = plan_branches(
        PAPER, [fwd, rev], held, legs, np.zeros(4), legs[0][0], moving=False, swing_rad=1.54
    )
    # forward: the switch at the second goal turns the wheels from 112 to -3 deg (4
    # flips), the one back at the fourth from -70 to 0 deg (a reversal): 2 stops
    assert scores[0] == (0, 4, 2)
    # reversed at rest: the wheels swing from 0 to -68 deg (no flip, no stop), and back
    # to forward at the fourth goal: 1 stop
    assert scores[1] == (0, 0, 1)
    assert first == [0, 0]
    # moving, the switch here is a stop too; from wheels at 60 deg it flips all four
    scores, first = plan_branches(
        PAPER, [fwd, rev], held, legs, np.full(4, math.radians(60.0)), legs[0][0], True, 1.54
    )
    assert first == [0, 4] and scores[1] == (0, 4, 2)


@pytest.mark.parametrize("moving", [False, True])
def test_plan_branches_with_one_leg_counts_only_the_switch_before_it(moving):
    fwd, rev = (1, 1, 1, 1), (-1, -1, -1, -1)
    legs = _legs_deg((30.0, 30.0))
    held = np.array([[True], [False]])
    scores, first = plan_branches(
        PAPER, [fwd, rev], held, legs, np.zeros(4), legs[0][0], moving, swing_rad=1.54
    )
    assert scores[0] == (0, 0, 0)
    # reversed: the wheels would turn from 0 to -150 deg (past the -130 deg limit, so
    # to -130: a flip of each) for a leg they do not hold
    assert scores[1] == (1, 4, int(moving)) and first[1] == 4


@pytest.mark.parametrize(
    ("steer_deg", "switch"),
    [
        (17.0, True),  # a swing of 85 deg to -68: the drive reverses
        (25.0, False),  # 93 deg: past a quarter turn, the controller would count a flip
        (60.0, False),  # 128 deg
    ],
)
def test_a_switch_for_the_legs_ahead_is_not_made_when_a_wheel_would_flip(steer_deg, switch):
    goals = _slalom(0.0)
    planner = MpcPlanner(PAPER)
    planner._steer = np.full(4, math.radians(steer_deg))
    out = planner.plan(context(goal=goals[0], upcoming=goals[1:]))
    assert (out.info.get("leg_flip") == (-1, -1, -1, -1)) is switch


def _bend(second_deg: float) -> tuple[Goal, ...]:
    # at a held heading of 0: a leg at 100 deg of the body's x axis (the forward branches
    # hold it 30 deg inside their 130 deg limit), then one at ``second_deg``
    first = (1.5 * math.cos(math.radians(100.0)), 1.5 * math.sin(math.radians(100.0)))
    step = (1.5 * math.cos(math.radians(second_deg)), 1.5 * math.sin(math.radians(second_deg)))
    return (
        Goal(first[0], first[1], yaw_rad=0.0),
        Goal(first[0] + step[0], first[1] + step[1], yaw_rad=0.0, stop=True),
    )


def _moving(direction_deg: float) -> tuple[float, float, float]:
    d = math.radians(direction_deg)
    return (0.3 * math.cos(d), 0.3 * math.sin(d), 0.0)


def test_moving_a_switch_now_that_saves_a_flip_later_is_made():
    # moving along -20 deg when the leg to 100 deg begins; the next leg (170 deg) only
    # the reversed branches hold. Switching there, from 100 deg forward to -10 deg
    # reversed, swings the wheels 110 deg (a flip); here, from -20 deg to -80 deg, 60 deg
    # (a drive reversal at a stop)
    goals = _bend(170.0)
    planner = MpcPlanner(PAPER)
    out = planner.plan(context(velocity=_moving(-20.0), goal=goals[0], upcoming=goals[1:]))
    assert out.info.get("leg_flip") == (-1, -1, -1, -1)
    assert planner.leg_reversals == 1 and planner.leg_flips == 0
    # the stop comes first: nothing is requested while the robot moves
    assert out.branches is None


@pytest.mark.parametrize(
    ("moving_deg", "second_deg", "why"),
    [
        (60.0, 170.0, "the switch here would swing the wheels 140 deg: a flip"),
        (-20.0, -120.0, "the switch there is a drive reversal too (100 to 60 deg)"),
        (-20.0, 60.0, "the forward branches hold the next leg"),
    ],
)
def test_moving_no_switch_is_made_that_saves_nothing(moving_deg, second_deg, why):
    goals = _bend(second_deg)
    planner = MpcPlanner(PAPER)
    out = planner.plan(context(velocity=_moving(moving_deg), goal=goals[0], upcoming=goals[1:]))
    assert out.info.get("leg_flip") is None, why
    assert planner.leg_reversals == 0


def test_a_switch_at_rest_is_priced_at_the_present_heading():
    # at rest at a heading of 90 deg before a leg along the world's -x axis held at a
    # heading of 0: there the travel lies at 180 deg of the body, which only the reversed
    # branches hold, their wheels at 0 deg (no swing). But the switch happens here, where
    # the travel lies at 90 deg of the body and the reversed wheels point at -90 deg: a
    # quarter turn from 0, priced as a flip
    goal = Goal(-3.0, 0.0, yaw_rad=0.0)
    planner = MpcPlanner(PAPER)
    price = planner._switch_time
    seen: list[tuple[float, int]] = []

    def spy(robot, branches, wanted, now, body_rad, speed_now):
        need, flips = price(robot, branches, wanted, now, body_rad, speed_now)
        seen.append((body_rad, flips))
        return need, flips

    planner._switch_time = spy  # type: ignore[method-assign]
    planner.plan(context(pose=(0.0, 0.0, math.pi / 2), goal=goal))
    assert seen, "the leg decision priced no switch"
    for body_rad, flips in seen:
        assert wrap_angle(body_rad - math.pi / 2) == pytest.approx(0.0, abs=0.05)
        assert flips == 4


def test_a_turn_at_a_corner_keeps_the_travel_inside_the_set():
    # moving west at yaw 60 deg (body direction 120 deg, near the 130 deg limit) when the
    # path turns south: the short way round (clockwise) would sweep the direction of
    # travel through the rear gap; the planner turns anticlockwise and slows down
    planner = MpcPlanner(PAPER)
    yaw = math.radians(60.0)
    body = math.radians(120.0)
    west = (0.4 * math.cos(body), 0.4 * math.sin(body), 0.0)
    out = planner.plan(context(pose=(0.0, 0.0, yaw), velocity=west, goal=Goal(0.0, -3.0)))
    assert out.info["heading_policy"] == "smooth-set"
    ref, _ = planner.reference(
        context(pose=(0.0, 0.0, yaw), velocity=west, goal=Goal(0.0, -3.0)), (1, 1, 1, 1)
    )
    assert ref[0, 2] > 0.5
    assert np.hypot(ref[0, 0], ref[0, 1]) < 0.1


def test_diagonal_travel_uses_the_per_axis_limits():
    planner = MpcPlanner(PAPER)
    yaw = math.pi / 4  # travel along +x is along the body's front-right diagonal
    goal = Goal(5.0, 0.0, yaw_rad=yaw)
    out = planner.plan(context(pose=(0.0, 0.0, yaw), goal=goal, velocity=(0.3, -0.3, 0.0)))
    assert out.info["speed_ref_m_s"] == pytest.approx(0.5 * math.sqrt(2.0), rel=0.02)
    capped = MpcPlanner(PAPER, settings=MpcPlannerSettings(max_speed_m_s=0.5))
    out = capped.plan(context(pose=(0.0, 0.0, yaw), goal=goal, velocity=(0.3, -0.3, 0.0)))
    assert out.info["speed_ref_m_s"] <= 0.5 + 1e-9


def test_an_obstacle_ahead_stops_the_robot():
    grid = OccupancyGrid.empty((-5.0, -5.0, 5.0, 5.0), 0.05, border_m=0.1)
    wall = Costmap(grid.with_rectangles([(1.2, -2.0, 1.4, 2.0)]))
    # the goal lies behind the wall and the (bad) path goes straight through it
    planner = MpcPlanner(PAPER)
    pose, v = np.zeros(3), np.array([0.4, 0.0, 0.0])
    for k in range(60):
        out = planner.plan(context(pose=pose, velocity=v, costmap=wall, t_s=0.2 * k))
        v = out.velocity
        pose = rollout_steps(pose, np.tile(v, (4, 1)), 0.05)[-1]  # 0.2 s at the command
        assert wall.clearance_at(pose[None, :2])[0] >= 0.3  # never in contact
    # it does not drive on into the wall: it waits or steps away from it
    assert v[0] < 0.05
    handled = planner.collision_stops + planner.collision_slowdowns + planner.collision_escapes
    assert handled > 0


def _wall_at(y_m: float) -> Costmap:
    """Return a costmap with a long wall whose lower face runs along ``y = y_m``."""
    grid = OccupancyGrid.empty((-5.0, -5.0, 5.0, 5.0), 0.05, border_m=0.1)
    return Costmap(grid.with_rectangles([(-4.0, y_m, 4.5, y_m + 0.3)]))


def _first_direction(planner: MpcPlanner, ctx: PlannerContext) -> float:
    """Return the direction [rad] of the reference's first step (yaw 0: world = body)."""
    ref, _ = planner.reference(ctx, (1, 1, 1, 1))
    return math.atan2(ref[0, 1], ref[0, 0])


@pytest.mark.parametrize("gap_m", [0.02, 0.08, 0.15])
def test_the_reference_leans_away_from_a_wall_beside_the_path(gap_m):
    probe = context()
    wall = _wall_at(probe.footprint_radius_m + gap_m)  # above the path, inside slow_clearance_m
    goal = Goal(4.0, 0.0)
    ctx = context(velocity=(0.4, 0.0, 0.0), goal=goal, costmap=wall)
    pushed = _first_direction(MpcPlanner(PAPER), ctx)
    blind = _first_direction(
        MpcPlanner(PAPER, settings=MpcPlannerSettings(clearance_push=0.0)), ctx
    )
    assert blind == pytest.approx(0.0, abs=1e-6)
    assert pushed < -0.05  # away from the wall, still forward
    assert abs(pushed) < math.pi / 2


def test_a_closer_wall_pushes_harder():
    probe = context()
    angles = [
        _first_direction(
            MpcPlanner(PAPER),
            context(
                velocity=(0.4, 0.0, 0.0),
                goal=Goal(4.0, 0.0),
                costmap=_wall_at(probe.footprint_radius_m + gap),
            ),
        )
        for gap in (0.18, 0.12, 0.06)
    ]
    assert angles[0] > angles[1] > angles[2]


@pytest.mark.parametrize(
    "costmap",
    [
        OPEN,
        # a wall straight across the path: leaning away would only slow progress
        Costmap(
            OccupancyGrid.empty((-5.0, -5.0, 5.0, 5.0), 0.05, border_m=0.1).with_rectangles(
                [(0.6, -2.0, 0.8, 2.0)]
            )
        ),
    ],
)
def test_no_push_in_the_open_or_against_progress(costmap):
    ctx = context(velocity=(0.3, 0.0, 0.0), goal=Goal(4.0, 0.0), costmap=costmap)
    ref, _ = MpcPlanner(PAPER).reference(ctx, (1, 1, 1, 1))
    blind, _ = MpcPlanner(PAPER, settings=MpcPlannerSettings(clearance_push=0.0)).reference(
        ctx, (1, 1, 1, 1)
    )
    np.testing.assert_allclose(ref, blind, atol=1e-9)


def test_the_push_fades_out_at_a_goal_beside_a_wall():
    probe = context()
    wall = _wall_at(probe.footprint_radius_m + 0.05)
    settings = MpcPlannerSettings(push_fade_m=0.6)
    planner = MpcPlanner(PAPER, settings=settings)
    far = _first_direction(planner, context(goal=Goal(4.0, 0.0), costmap=wall))
    # at 0.15 m from the goal a quarter of the lean is left
    near = _first_direction(planner, context(goal=Goal(0.15, 0.0), costmap=wall))
    assert far < 0.0
    assert math.tan(abs(near)) == pytest.approx(0.25 * math.tan(abs(far)), rel=0.05)
    unfaded = MpcPlanner(PAPER, settings=replace(settings, push_fade_m=0.0))
    near_unfaded = _first_direction(unfaded, context(goal=Goal(0.15, 0.0), costmap=wall))
    assert near_unfaded == pytest.approx(far, abs=0.05)


@pytest.mark.parametrize("start_x", [0.78, 0.80, 0.83])
def test_a_slow_approach_to_a_wall_keeps_the_margin(start_x):
    # Start near the margin (footprint + 9 cm) and creep on: the slowest try must stop
    # with the margin left (it stands for the pose estimate's error, which a slower plan
    # does not shrink), wherever the pose falls on the costmap's cells.
    grid = OccupancyGrid.empty((-5.0, -5.0, 5.0, 5.0), 0.05, border_m=0.1)
    wall = Costmap(grid.with_rectangles([(1.2, -2.0, 1.4, 2.0)]))
    settings = MpcPlannerSettings()
    planner = MpcPlanner(PAPER, settings=settings)
    pose, v = np.array([start_x, 0.0, 0.0]), np.array([0.05, 0.0, 0.0])
    ctx = context(pose=pose, velocity=v, costmap=wall)
    floor = ctx.footprint_radius_m + settings.collision_margin_m
    start = float(wall.clearance_at(pose[None, :2], "bilinear")[0])
    for k in range(80):
        out = planner.plan(context(pose=pose, velocity=v, costmap=wall, t_s=0.2 * k))
        v = out.velocity
        pose = rollout_steps(pose, np.tile(v, (4, 1)), 0.05)[-1]
        gap = float(wall.clearance_at(pose[None, :2], "bilinear")[0])
        assert gap >= min(floor, start) - 0.005


def test_a_flip_is_requested_at_rest_when_the_goal_heading_needs_it():
    planner = MpcPlanner(PAPER)
    # drive 3 m in +x while facing -x: backwards, outside the forward set
    goal = Goal(3.0, 0.0, yaw_rad=math.pi)
    out = planner.plan(context(pose=(0.0, 0.0, math.pi), goal=goal))
    assert out.branches is not None and tuple(out.branches) == (-1, -1, -1, -1)
    assert not in_smooth_set(PAPER, out.velocity, FORWARD)
    assert in_smooth_set(PAPER, out.velocity, REVERSED)
    # the request is repeated until the controller has switched ...
    again = planner.plan(context(pose=(0.0, 0.0, math.pi), goal=goal, t_s=0.2))
    assert again.branches is not None
    # ... and then the tracker drives on the new branches
    done = planner.plan(context(pose=(0.0, 0.0, math.pi), goal=goal, branches=REVERSED, t_s=0.4))
    assert done.branches is None and in_smooth_set(PAPER, done.velocity, REVERSED)


def test_a_leg_request_the_controller_does_not_take_is_dropped():
    planner = MpcPlanner(PAPER, settings=MpcPlannerSettings(flip_request_timeout_s=1.0))
    goal = Goal(3.0, 0.0, yaw_rad=math.pi)
    out = planner.plan(context(pose=(0.0, 0.0, math.pi), goal=goal))
    assert out.branches is not None
    # the controller never switches: past the timeout the leg is driven on these branches
    late = planner.plan(context(pose=(0.0, 0.0, math.pi), goal=goal, t_s=1.2))
    assert planner.leg_requests_dropped == 1
    assert late.info.get("leg_flip") is None
    again = planner.plan(context(pose=(0.0, 0.0, math.pi), goal=goal, t_s=1.4))
    assert again.info.get("leg_flip") is None and planner.leg_requests_dropped == 1


@pytest.mark.parametrize(("all_wheels_s", "flips"), [(0.0, True), (2.0, True), (8.0, False)])
def test_the_wheels_a_leg_switch_flips_raise_the_saving_it_needs(all_wheels_s, flips):
    # sideways at 0.3 m/s (wheels at 90 deg), next leg straight back with the heading held:
    # the reversed branches hold it with every wheel turning a quarter turn (a flip each)
    planner = MpcPlanner(PAPER, settings=MpcPlannerSettings(leg_flip_all_wheels_s=all_wheels_s))
    goal = Goal(-3.0, 0.0, yaw_rad=0.0)
    out = planner.plan(context(velocity=(0.0, 0.3, 0.0), goal=goal))
    assert (out.info.get("leg_flip") == (-1, -1, -1, -1)) is flips
    assert planner.leg_flips == int(flips)


def test_a_switch_just_made_is_not_asked_back():
    # the leg's switch to the reversed branches is made; when the controller comes back
    # to the forward ones, neither the leg nor the advisor asks for it again at once
    planner = MpcPlanner(PAPER)
    goal = Goal(3.0, 0.0, yaw_rad=math.pi)
    pose = (0.0, 0.0, math.pi)
    out = planner.plan(context(pose=pose, goal=goal))
    assert out.branches is not None and tuple(out.branches) == (-1, -1, -1, -1)
    planner.plan(context(pose=pose, goal=goal, branches=REVERSED, t_s=0.2))
    back = planner.plan(context(pose=pose, goal=goal, branches=FORWARD, t_s=0.4))
    assert back.branches is None and back.info.get("leg_flip") is None
    refractory = planner.settings.flip.refractory_time_s
    assert planner._undoes_switch((-1, -1, -1, -1), 0.4 + refractory - 0.1)
    assert not planner._undoes_switch((-1, -1, -1, -1), 0.4 + refractory + 0.1)
    assert not planner._undoes_switch((1, -1, 1, -1), 0.5)


def test_a_flip_request_whose_command_comes_too_close_is_not_sent():
    # the leg needs the reversed branches; its creep towards the wall 10 cm ahead would
    # take the footprint inside the margin: no request, the leg goes on these branches
    grid = OccupancyGrid.empty((-5.0, -5.0, 5.0, 5.0), 0.05, border_m=0.1)
    wall = Costmap(grid.with_rectangles([(0.4, -2.0, 0.6, 2.0)]))
    goal = Goal(3.0, 0.0, yaw_rad=math.pi)
    planner = MpcPlanner(PAPER)
    out = planner.plan(context(pose=(0.0, 0.0, math.pi), goal=goal, costmap=wall))
    assert out.branches is None
    assert planner.flip_requests_blocked == 1 and planner.leg_requests_dropped == 1
    again = planner.plan(context(pose=(0.0, 0.0, math.pi), goal=goal, costmap=wall, t_s=0.2))
    assert again.branches is None and again.info.get("leg_flip") is None
    # in the open the same leg asks for the flip
    free = MpcPlanner(PAPER).plan(context(pose=(0.0, 0.0, math.pi), goal=goal))
    assert free.branches is not None


@pytest.mark.parametrize("travel_deg", [0, 45, 90, 135, 180, -45, -90, -135])
@pytest.mark.parametrize("wanted", [(1, 1, 1, 1), (-1, -1, -1, -1), (1, -1, 1, -1)])
def test_a_leg_creep_lies_in_the_wanted_set_on_every_wheel(travel_deg, wanted):
    # the flip manager takes requested branches only when they realise the command on
    # every wheel: the creep must, whatever the leg's direction of travel
    lopsided = Robot.rectangular(steer_min_deg=-100, steer_max_deg=140)
    creep = MpcPlanner._leg_creep(lopsided, wanted, {"travel_body_rad": math.radians(travel_deg)})
    assert np.hypot(creep[0], creep[1]) == pytest.approx(0.05)
    assert in_smooth_set(lopsided, creep, wanted)


def test_no_flips_when_disabled():
    planner = MpcPlanner(PAPER, settings=MpcPlannerSettings(flips=False))
    goal = Goal(3.0, 0.0, yaw_rad=math.pi)
    out = planner.plan(context(pose=(0.0, 0.0, math.pi), goal=goal))
    assert out.branches is None
    assert in_smooth_set(PAPER, out.velocity, FORWARD, margin=-5e-4)


def test_dwa_mpc_keeps_the_dwa_choice_in_the_smooth_set():
    planner = make_planner("dwa-mpc", PAPER)
    assert planner.name == "dwa-mpc"
    v = np.zeros(3)
    for k in range(5):
        out = planner.plan(context(velocity=v, t_s=0.2 * k))
        assert in_smooth_set(PAPER, out.velocity, FORWARD, margin=-5e-4)
        v = out.velocity
    assert v[0] > 0.0


def test_registration():
    assert {"mpc-osqp", "mpc-casadi", "mpc-daqp", "dwa-mpc"} <= set(planner_names())
    planner = make_planner("mpc-casadi", PAPER)
    assert isinstance(planner, MpcPlanner) and planner.name == "mpc-casadi"
    assert planner.backend == "casadi"
    dwa_mpc = make_planner("dwa-mpc", PAPER)
    assert isinstance(dwa_mpc, DwaMpcPlanner) and dwa_mpc.name == "dwa-mpc"


@pytest.mark.parametrize("scenario", ["rectangle", "figure-x", "figure-8", "maze"])
def test_mpc_osqp_reaches_every_goal(scenario, paper_run):
    result = paper_run(scenario, "mpc-osqp")
    summary = result.summary()
    assert result.reached, summary
    assert summary["collisions"] == 0
    # the heading policy turns the body so that no goal needs a flip
    assert summary["discontinuities"] == 0, summary
