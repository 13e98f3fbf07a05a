import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mpc4wis.errors import ConfigurationError, Mpc4wisError
from mpc4wis.model import (
    BRANCH_FORWARD,
    BRANCH_REVERSED,
    BodyVelocityFit,
    Robot,
    branches_from_wheel_state,
    contact_velocities,
    count_flips,
    flip_mask,
    forward_kinematics,
    inverse_kinematics,
    steer_for_branches,
    wheel_directions,
    wheel_kinematics,
)

PAPER = Robot.paper()
finite = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)
velocities = arrays(np.float64, (3,), elements=finite)
limits_deg = st.floats(95.0, 175.0)
POLICY_NAMES = ["basic", "shortest"]


def robots() -> st.SearchStrategy[Robot]:
    """Rectangular robots with random geometry and symmetric or asymmetric limits."""
    return st.builds(
        lambda lf, lr, wl, wr, lo, hi: Robot.rectangular(lf, lr, wl, wr, -lo, hi),
        st.floats(0.1, 0.6),
        st.floats(0.1, 0.6),
        st.floats(0.1, 0.6),
        st.floats(0.1, 0.6),
        limits_deg,
        limits_deg,
    )


def test_paper_robot_geometry() -> None:
    assert PAPER.n_wheels == 4
    np.testing.assert_allclose(
        PAPER.wheel_positions_m, [[0.2, 0.2], [-0.2, 0.2], [-0.2, -0.2], [0.2, -0.2]]
    )
    np.testing.assert_allclose(PAPER.steer_max_rad, np.radians(130.0))
    np.testing.assert_allclose(PAPER.steer_min_rad, -np.radians(130.0))
    assert PAPER.wheel_radius_m == 0.08
    assert PAPER.wheel_names == ("front_left", "rear_left", "rear_right", "front_right")


def test_arrays_are_read_only_and_copied() -> None:
    pos = np.array([[0.2, 0.2], [-0.2, 0.2], [-0.2, -0.2]])
    robot = Robot(pos, np.full(3, -2.5), np.full(3, 2.5))
    pos[0, 0] = 9.0
    assert robot.wheel_positions_m[0, 0] == 0.2
    with pytest.raises(ValueError):
        robot.wheel_positions_m[0, 0] = 1.0


def test_contact_velocities_match_eq1() -> None:
    v = np.array([0.3, -0.1, 0.7])
    lf = lr = wl = wr = 0.2
    expected = np.arctan2(
        [v[1] + lf * v[2], v[1] - lr * v[2], v[1] - lr * v[2], v[1] + lf * v[2]],
        [v[0] - wl * v[2], v[0] - wl * v[2], v[0] + wr * v[2], v[0] + wr * v[2]],
    )
    np.testing.assert_allclose(wheel_directions(PAPER, v), expected)
    assert contact_velocities(PAPER, np.zeros((5, 7, 3))).shape == (5, 7, 4, 2)


@settings(max_examples=200, deadline=None)
@given(robots(), velocities, st.sampled_from(["basic", "shortest"]))
def test_fk_inverts_ik(robot: Robot, v: np.ndarray, policy: str) -> None:
    prev = np.random.default_rng(0).uniform(robot.steer_min_rad, robot.steer_max_rad)
    cmd = inverse_kinematics(robot, v, policy, previous_steer_rad=prev)
    v_back, residual = forward_kinematics(robot, cmd.steer_rad, cmd.speed_rad_s)
    np.testing.assert_allclose(v_back, v, atol=1e-9)
    assert np.all(residual < 1e-9)


@settings(max_examples=200, deadline=None)
@given(robots(), velocities, st.sampled_from(["basic", "shortest"]))
def test_ik_within_limits(robot: Robot, v: np.ndarray, policy: str) -> None:
    cmd = inverse_kinematics(robot, v, policy)
    assert np.all(cmd.steer_rad >= robot.steer_min_rad - 1e-12)
    assert np.all(cmd.steer_rad <= robot.steer_max_rad + 1e-12)


@settings(max_examples=200, deadline=None)
@given(velocities)
def test_basic_matches_eq5(v: np.ndarray) -> None:
    delta = wheel_directions(PAPER, v)
    speed = np.linalg.norm(contact_velocities(PAPER, v), axis=-1) / PAPER.wheel_radius_m
    inside = np.abs(delta) <= np.radians(130.0)
    expected_delta = np.where(inside, delta, delta - math.pi * np.sign(delta))
    expected_speed = np.where(inside, speed, -speed)
    cmd = inverse_kinematics(PAPER, v, "basic")
    moving = speed > 1e-6
    np.testing.assert_allclose(cmd.steer_rad[moving], expected_delta[moving], atol=1e-12)
    np.testing.assert_allclose(cmd.speed_rad_s[moving], expected_speed[moving], atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(velocities, arrays(np.float64, (4,), elements=st.floats(-2.2, 2.2)))
def test_shortest_never_turns_farther(v: np.ndarray, prev: np.ndarray) -> None:
    cmd = inverse_kinematics(PAPER, v, "shortest", previous_steer_rad=prev)
    speed = np.linalg.norm(contact_velocities(PAPER, v), axis=-1)
    theta = wheel_directions(PAPER, v)
    lo, hi = PAPER.steer_min_rad, PAPER.steer_max_rad
    for i in np.flatnonzero(speed > 1e-6):
        options = [
            a for a in (theta[i], theta[i] - math.pi * np.sign(theta[i])) if lo[i] <= a <= hi[i]
        ]
        assert abs(cmd.steer_rad[i] - prev[i]) <= min(abs(a - prev[i]) for a in options) + 1e-12


@settings(max_examples=100, deadline=None)
@given(
    robots(), arrays(np.float64, (6, 3), elements=finite), st.sampled_from(["basic", "shortest"])
)
def test_batches_equal_single_velocities(robot: Robot, v: np.ndarray, policy: str) -> None:
    # the flip manager's 100 Hz step calls the kinematics one velocity at a time
    batch = inverse_kinematics(robot, v, policy)
    kin = wheel_kinematics(robot)
    assert wheel_kinematics(robot) is kin
    for k in range(v.shape[0]):
        one = inverse_kinematics(robot, v[k], policy)
        np.testing.assert_allclose(one.steer_rad, batch.steer_rad[k], atol=1e-12)
        np.testing.assert_allclose(one.speed_rad_s, batch.speed_rad_s[k], atol=1e-12)
        ux, uy = kin.contact(v[k])
        np.testing.assert_allclose(np.stack([ux, uy], -1), contact_velocities(robot, v[k]))


def test_narrow_ranges_steer_to_the_nearer_limit() -> None:
    robot = Robot.rectangular(
        steer_min_deg=[-100, -80, -150, -60],
        steer_max_deg=[60, 90, 20, 100],
        allow_narrow_range=True,
    )
    rng = np.random.default_rng(1)
    v = rng.normal(size=(500, 3))
    cmd, ok = steer_for_branches(robot, v, np.ones(4))
    assert np.all(cmd.steer_rad >= robot.steer_min_rad - 1e-12)
    assert np.all(cmd.steer_rad <= robot.steer_max_rad + 1e-12)
    assert not ok.all()  # some directions lie outside a wedge under 180 deg
    # where a wheel cannot align, it drives the projection of its contact velocity
    u = contact_velocities(robot, v)
    along = u[..., 0] * np.cos(cmd.steer_rad) + u[..., 1] * np.sin(cmd.steer_rad)
    np.testing.assert_allclose(cmd.speed_rad_s[~ok] * robot.wheel_radius_m, along[~ok])


def test_singular_wheel_keeps_previous_angle() -> None:
    prev = np.array([0.1, -0.2, 0.3, -0.4])
    cmd = inverse_kinematics(PAPER, np.zeros(3), previous_steer_rad=prev)
    np.testing.assert_array_equal(cmd.steer_rad, prev)
    np.testing.assert_array_equal(cmd.speed_rad_s, 0.0)
    # Rotation about the front-left wheel: v = wz (p_y, -p_x, 1) puts wheel 0 on its singular line.
    v = 0.5 * np.array([0.2, -0.2, 1.0])
    cmd = inverse_kinematics(PAPER, v, previous_steer_rad=prev)
    assert cmd.steer_rad[0] == prev[0] and cmd.speed_rad_s[0] == 0.0
    assert np.all(cmd.speed_rad_s[1:] != 0.0)


def test_steer_for_branches_reports_needed_flip() -> None:
    v = np.array([-0.5, 0.0, 0.0])  # pure backward: forward wheels would need 180 deg
    cmd, ok = steer_for_branches(PAPER, v, np.full(4, BRANCH_FORWARD))
    assert not ok.any()
    assert np.all(np.abs(cmd.steer_rad) <= PAPER.steer_max_rad)
    cmd, ok = steer_for_branches(PAPER, v, np.full(4, BRANCH_REVERSED))
    assert ok.all()
    np.testing.assert_allclose(cmd.steer_rad, 0.0, atol=1e-12)
    np.testing.assert_allclose(cmd.speed_rad_s, -0.5 / 0.08)


def test_branches_from_wheel_state_keeps_previous_at_rest() -> None:
    out = branches_from_wheel_state([1.0, -1.0, 0.0, 0.0], previous=[1, 1, -1, 1])
    np.testing.assert_array_equal(out, [1, -1, -1, 1])


def test_forward_kinematics_residual_for_inconsistent_wheels() -> None:
    steer = np.array([0.0, 0.0, 0.0, math.pi / 2])
    _, residual = forward_kinematics(PAPER, steer, np.full(4, 5.0))
    assert np.all(residual > 0.01)


def test_toml_round_trip(tmp_path) -> None:
    robot = Robot.rectangular(0.3, 0.25, 0.2, 0.22, [-120, -130, -140, -150], 135, name="custom")
    path = tmp_path / "r.toml"
    robot.to_toml(path)
    assert Robot.from_toml(path) == robot


def test_three_wheels_anywhere() -> None:
    pos = [[0.4, 0.0], [-0.2, 0.3], [-0.2, -0.3]]
    robot = Robot(pos, np.radians([-150, -150, -150]), np.radians([150, 150, 150]))
    cmd = inverse_kinematics(robot, [0.2, 0.1, 0.3])
    v, _ = forward_kinematics(robot, *cmd)
    np.testing.assert_allclose(v, [0.2, 0.1, 0.3], atol=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"steer_min_rad": np.full(4, 2.0), "steer_max_rad": np.full(4, -2.0)}, "inverted"),
        ({"steer_min_rad": np.full(4, np.nan)}, "finite"),
        ({"steer_max_rad": np.full(3, 2.0)}, "shape"),
        ({"wheel_positions_m": np.zeros((4, 2))}, "same point"),
        ({"wheel_positions_m": np.zeros((1, 2))}, "at least 2"),
        (
            {"steer_min_rad": np.full(4, -1.0), "steer_max_rad": np.full(4, 1.0)},
            "allow_narrow_range",
        ),
        ({"wheel_radius_m": -0.1}, "wheel_radius_m"),
        ({"max_body_accel": np.array([1.0, np.inf, 2.0])}, "finite"),
    ],
)
def test_bad_robot_raises_naming_the_field(kwargs: dict, match: str) -> None:
    base = {
        "wheel_positions_m": PAPER.wheel_positions_m,
        "steer_min_rad": PAPER.steer_min_rad,
        "steer_max_rad": PAPER.steer_max_rad,
    }
    with pytest.raises(ConfigurationError, match=match):
        Robot(**{**base, **kwargs})


def test_narrow_range_allowed_with_flag() -> None:
    robot = Robot.rectangular(steer_min_deg=-60, steer_max_deg=60, allow_narrow_range=True)
    assert robot.steer_range_rad[0] < math.pi


WHEELS = "".join(
    f"[[wheels]]\nx_m = {x}\ny_m = {y}\nsteer_min_deg = -130\nsteer_max_deg = 130\n"
    for x, y in [(0.2, 0.2), (-0.2, 0.2)]
)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[robot\nname = 1", "not valid TOML"),
        ("[robot]\nwheel_radius_m = 0.08\n", r"\[\[wheels\]\]"),
        ("[[wheels]]\nx_m = 0\n[[wheels]]\nx_m = 1\n", "missing"),
        ("[robot]\nradius = 3\n" + WHEELS, "unknown key"),
        ("[robot]\nwheel_radius_m = 'big'\n" + WHEELS, "wheel_radius_m"),
        ("[bogus]\n" + WHEELS, "unknown table"),
        (WHEELS.replace("-130", "130", 1), "inverted"),
    ],
)
def test_bad_toml_raises(tmp_path, text: str, match: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(Mpc4wisError, match=match):
        Robot.from_toml(path)


def test_missing_toml_file(tmp_path) -> None:
    with pytest.raises(ConfigurationError, match="cannot be read"):
        Robot.from_toml(tmp_path / "nope.toml")


def test_unknown_policy_and_bad_velocity() -> None:
    with pytest.raises(ConfigurationError, match="policy"):
        inverse_kinematics(PAPER, np.zeros(3), "fastest")
    with pytest.raises(ConfigurationError, match="shape"):
        inverse_kinematics(PAPER, np.zeros(2))
    with pytest.raises(ConfigurationError, match="NaN"):
        contact_velocities(PAPER, [np.nan, 0, 0])


@settings(max_examples=200, deadline=None)
@given(
    robots(),
    arrays(np.float64, (2, 4), elements=st.floats(-3.0, 3.0)),
    arrays(np.float64, (2, 4), elements=st.floats(-40.0, 40.0)),
)
def test_the_fit_of_one_robot_is_forward_kinematics(
    robot: Robot, steer: np.ndarray, speed: np.ndarray
) -> None:
    fit = BodyVelocityFit(robot)
    for s, w in ((steer[0], speed[0]), (steer, speed)):  # one sample and a batch
        v, residual = fit(s, w)
        v_ref, residual_ref = forward_kinematics(robot, s, w)
        assert v.shape == v_ref.shape and residual.shape == residual_ref.shape
        np.testing.assert_allclose(v, v_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(residual, residual_ref, rtol=1e-12, atol=1e-12)


def test_the_fit_says_which_shapes_it_expected() -> None:
    with pytest.raises(ConfigurationError, match="expected 4 values per sample"):
        BodyVelocityFit(PAPER)(np.zeros(3), np.zeros(4))


@pytest.mark.parametrize(
    ("swing_deg", "changed", "flip"),
    [
        (10.0, True, False),  # the contact velocity turned round: the drive reverses
        (89.0, True, False),
        (91.0, True, True),  # a re-orientation to the other branch
        (180.0, True, True),
        (179.0, False, False),  # the same branch: a large swing is a plain steer
        (269.0, False, False),
        (271.0, False, True),  # a wrap-around on the same branch
    ],
)
def test_flip_mask_classifies_a_swing(swing_deg, changed, flip) -> None:
    for sign in (1.0, -1.0):
        mask = flip_mask([sign * math.radians(swing_deg)], [0.0], [changed])
        assert mask.tolist() == [flip]


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-math.pi, math.pi),
    st.floats(-math.pi, math.pi),
    st.lists(st.sampled_from([1, -1]), min_size=4, max_size=4),
)
def test_count_flips_is_what_the_motion_controller_counts(start, heading, new) -> None:
    # at rest, a command only the new branches realise: the controller switches to them
    # and counts its flips from the angles the wheels stood at
    from mpc4wis.flip_manager import FlipManager

    steer = np.clip(np.full(4, start), PAPER.steer_min_rad, PAPER.steer_max_rad)
    v = np.array([0.05 * math.cos(heading), 0.05 * math.sin(heading), 0.0])
    _, valid = steer_for_branches(PAPER, v, new)
    if not valid.all():
        return  # the new branches cannot realise it: no switch to compare
    mc = FlipManager(PAPER, "sticky")
    mc.reset(steer_rad=steer, branches=np.ones(4, dtype=np.int8))
    mc.step(0.0, v, steer, np.zeros(4), 0.01, requested_branches=np.array(new, dtype=np.int8))
    if not np.array_equal(mc.branches, new):
        return  # the present branches realise it too and the controller kept them
    assert mc.wheel_flips == count_flips(PAPER, v, np.ones(4), new, steer)
