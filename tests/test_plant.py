from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc4wis.errors import ConfigurationError
from mpc4wis.model import Robot, WheelCommand, forward_kinematics, inverse_kinematics
from mpc4wis.sim.plant import Plant, PlantSettings

ROBOT = Robot.paper()
CONTROL_DT_S = 0.01


def aligned_plant(v: np.ndarray, settings: PlantSettings | None = None, seed: int = 0) -> Plant:
    """A plant whose wheels already point along the command for ``v``."""
    command = inverse_kinematics(ROBOT, v)
    return Plant(ROBOT, settings or PlantSettings.noiseless(), seed, (0, 0, 0), command.steer_rad)


def run(plant: Plant, command: WheelCommand, seconds: float) -> None:
    for _ in range(round(seconds / CONTROL_DT_S)):
        plant.step(command, CONTROL_DT_S)


# -- steering limits -------------------------------------------------------------------------
command_steps = st.lists(
    st.tuples(
        st.lists(st.floats(-4.0, 4.0), min_size=4, max_size=4),
        st.floats(-12.0, 12.0),
        st.sampled_from([0.002, 0.005, 0.01, 0.013, 0.02]),
    ),
    min_size=1,
    max_size=25,
)


@settings(max_examples=60, deadline=None)
@given(command_steps, st.booleans(), st.booleans())
def test_steering_never_exceeds_its_rate_or_limits(
    steps: list[tuple[list[float], float, float]], noisy: bool, fast_path: bool
) -> None:
    base = PlantSettings() if noisy else PlantSettings.noiseless()
    plant = Plant(ROBOT, PlantSettings(**{**base.__dict__, "linear_fast_path": fast_path}))
    lo, hi = ROBOT.steer_min_rad, ROBOT.steer_max_rad
    rate = ROBOT.max_steer_rate_rad_s
    previous = plant.state.steer_rad
    for steer, speed, dt_s in steps:
        # Hold each command long enough to reach targets beyond the hard stops.
        for _ in range(8):
            state = plant.step(WheelCommand(np.array(steer), np.full(4, speed)), dt_s)
            assert np.all(state.steer_rad >= lo) and np.all(state.steer_rad <= hi)
            assert np.all(np.abs(state.steer_rate_rad_s) <= rate + 1e-12)
            assert np.all(np.abs(state.steer_rad - previous) <= rate * dt_s + 1e-12)
            assert np.all(np.abs(state.speed_rad_s) <= ROBOT.max_wheel_speed_rad_s + 1.0)
            assert np.all(np.isfinite(state.pose)) and np.isfinite(state.scrub_m)
            previous = state.steer_rad


def test_a_target_beyond_the_limit_stops_at_the_hard_stop() -> None:
    plant = Plant(ROBOT, PlantSettings.noiseless())
    run(plant, WheelCommand(np.full(4, 3.0), np.zeros(4)), 1.5)
    state = plant.state
    np.testing.assert_allclose(state.steer_rad, ROBOT.steer_max_rad)
    np.testing.assert_array_equal(state.steer_rate_rad_s, 0.0)
    # ... and it leaves the stop again as soon as it is asked to.
    run(plant, WheelCommand(np.zeros(4), np.zeros(4)), 1.5)
    np.testing.assert_allclose(plant.state.steer_rad, 0.0, atol=2e-3)


@pytest.mark.parametrize("target_rad", [0.05, 0.5, 1.0, -2.0])
def test_steering_step_response_is_fast_and_well_damped(target_rad: float) -> None:
    plant = Plant(ROBOT, PlantSettings.noiseless())
    command = WheelCommand(np.full(4, target_rad), np.zeros(4))
    angles = []
    for _ in range(150):
        angles.append(plant.step(command, CONTROL_DT_S).steer_rad[0])
    angle = np.array(angles)
    slew_s = abs(target_rad) / ROBOT.max_steer_rate_rad_s
    reach = int(np.argmax(np.abs(angle - target_rad) < 0.1 * abs(target_rad)))
    assert reach * CONTROL_DT_S <= slew_s + 0.1
    overshoot = np.max(np.sign(target_rad) * (angle - target_rad))
    assert overshoot <= 0.02 * abs(target_rad) + 1e-4
    assert abs(angle[-1] - target_rad) < 0.005 * abs(target_rad) + 1e-4


def test_the_drive_respects_its_acceleration_limit() -> None:
    plant = Plant(ROBOT, PlantSettings.noiseless())
    limit = plant.drive_max_accel_rad_s2
    previous = plant.state.speed_rad_s
    for k in range(60):
        target = 10.0 if k < 30 else -10.0
        state = plant.step(WheelCommand(np.zeros(4), np.full(4, target)), CONTROL_DT_S)
        assert np.all(np.abs(state.speed_rad_s - previous) <= limit * CONTROL_DT_S + 1e-9)
        previous = state.speed_rad_s
    assert limit * ROBOT.wheel_radius_m >= ROBOT.max_body_accel[0]


def test_drive_speed_is_clipped_at_the_wheel_limit() -> None:
    plant = Plant(ROBOT, PlantSettings.noiseless())
    run(plant, WheelCommand(np.zeros(4), np.full(4, 100.0)), 3.0)
    np.testing.assert_allclose(plant.state.speed_rad_s, ROBOT.max_wheel_speed_rad_s, rtol=1e-6)


# -- contact and scrub -----------------------------------------------------------------------
CONSISTENT = [
    np.array([0.3, 0.0, 0.0]),
    np.array([0.2, 0.2, 0.0]),
    np.array([0.0, -0.3, 0.0]),
    np.array([0.3, 0.1, 0.4]),
    np.array([0.0, 0.0, 0.8]),
    np.array([-0.25, 0.1, -0.3]),
]


@pytest.mark.parametrize("v", CONSISTENT, ids=str)
def test_a_consistent_wheel_set_does_not_scrub(v: np.ndarray) -> None:
    plant = aligned_plant(v)
    # Ramp up within the body limits (as the motion controller does), then hold.
    for k in range(200):
        plant.step(inverse_kinematics(ROBOT, v * min(1.0, (k + 1) / 50)), CONTROL_DT_S)
    travelled = 2.0 * float(np.abs(inverse_kinematics(ROBOT, v).speed_rad_s).sum()) * 0.08
    assert plant.state.scrub_m <= 1e-6 * travelled


@pytest.mark.parametrize(
    "steer, speed",
    [
        (np.zeros(4), np.array([2.0, 2.0, 4.0, 4.0])),  # left and right disagree on speed
        (np.array([0.0, 0.0, 0.6, 0.6]), np.full(4, 3.0)),  # ... or on direction
        (np.array([0.5, -0.5, 0.5, -0.5]), np.full(4, 3.0)),
    ],
)
def test_an_inconsistent_wheel_set_scrubs(steer: np.ndarray, speed: np.ndarray) -> None:
    plant = Plant(ROBOT, PlantSettings.noiseless(), initial_steer_rad=steer)
    run(plant, WheelCommand(steer, speed), 2.0)
    travelled = 2.0 * float(np.abs(speed).sum()) * 0.08
    assert plant.state.scrub_m >= 0.05 * travelled


@pytest.mark.parametrize("v", CONSISTENT, ids=str)
def test_a_constant_consistent_command_converges_to_its_body_velocity(v: np.ndarray) -> None:
    plant = Plant(ROBOT, PlantSettings.noiseless())  # wheels start at 0: they must steer first
    run(plant, inverse_kinematics(ROBOT, v), 2.5)
    np.testing.assert_allclose(plant.state.body_velocity, v, atol=2e-3)


def test_with_noise_the_mean_velocity_still_matches_the_command() -> None:
    v = np.array([0.4, -0.1, 0.3])
    plant = aligned_plant(v, PlantSettings(), seed=4)
    command = inverse_kinematics(ROBOT, v)
    run(plant, command, 1.0)
    samples = np.array([plant.step(command, CONTROL_DT_S).body_velocity for _ in range(200)])
    np.testing.assert_allclose(samples.mean(axis=0), v, atol=0.01)
    assert np.all(samples.std(axis=0) > 0)  # the noise is there


def test_pose_follows_the_circle_of_a_constant_twist() -> None:
    v = np.array([0.3, 0.0, 0.3])  # a 1 m radius circle, half a lap in pi / 0.3 s
    plant = aligned_plant(v)
    for k in range(round(math.pi / 0.3 / CONTROL_DT_S) + 25):  # + the delay of the ramp
        command = inverse_kinematics(ROBOT, v * min(1.0, (k + 1) / 50))
        x, y, yaw = plant.step(command, CONTROL_DT_S).pose
        assert math.hypot(x, y - 1.0) == pytest.approx(1.0, abs=1e-4)  # on the circle ...
        tangent = math.atan2(y - 1.0, x) + math.pi / 2  # ... heading along its tangent
        assert math.remainder(yaw - tangent, 2 * math.pi) == pytest.approx(0.0, abs=1e-4)
        assert -math.pi < yaw <= math.pi
    assert x == pytest.approx(0.0, abs=0.06) and y == pytest.approx(2.0, abs=0.01)


def test_pose_is_integrated_in_the_world_frame() -> None:
    v = np.array([0.0, 0.3, 0.0])  # sideways left in the body frame
    command = inverse_kinematics(ROBOT, v)
    plant = Plant(ROBOT, PlantSettings.noiseless(), 0, (1.0, 2.0, math.pi / 2), command.steer_rad)
    run(plant, command, 2.0)
    x, y, yaw = plant.state.pose
    assert x == pytest.approx(1.0 - 0.6, abs=0.03)  # facing north, left is west
    assert y == pytest.approx(2.0, abs=1e-6)
    assert yaw == pytest.approx(math.pi / 2, abs=1e-9)


# -- determinism and the fast path -------------------------------------------------------------
def scripted_run(seed: int, settings: PlantSettings) -> np.ndarray:
    plant = Plant(ROBOT, settings, seed)
    rows = []
    for k in range(120):
        v = np.array([0.3 * math.cos(0.05 * k), 0.2 * math.sin(0.03 * k), 0.3])
        command = inverse_kinematics(ROBOT, v)
        if k in (40, 41, 80):  # a few saturating jumps
            command = WheelCommand(-command.steer_rad, command.speed_rad_s)
        state = plant.step(command, CONTROL_DT_S)
        rows.append(
            np.concatenate([state.pose, state.body_velocity, state.steer_rad, [state.scrub_m]])
        )
    return np.array(rows)


def test_same_seed_same_result_and_different_seeds_differ() -> None:
    a = scripted_run(3, PlantSettings())
    np.testing.assert_array_equal(a, scripted_run(3, PlantSettings()))
    assert not np.allclose(a, scripted_run(4, PlantSettings()))


@pytest.mark.parametrize("noisy", [False, True])
def test_the_linear_fast_path_equals_the_step_by_step_recursion(noisy: bool) -> None:
    base = PlantSettings() if noisy else PlantSettings.noiseless()
    fast = scripted_run(1, base)
    slow = scripted_run(1, PlantSettings(**{**base.__dict__, "linear_fast_path": False}))
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-9)


def test_both_integration_paths_are_used() -> None:
    plant = Plant(ROBOT)
    run(plant, inverse_kinematics(ROBOT, [0.3, 0.0, 0.0]), 0.5)
    run(plant, WheelCommand(np.full(4, 1.5), np.zeros(4)), 0.3)
    assert plant.fast_steps > 0 and plant.loop_steps > 0


def test_periods_that_are_not_multiples_of_the_physics_step() -> None:
    plant = Plant(ROBOT, PlantSettings.noiseless())
    command = inverse_kinematics(ROBOT, [0.2, 0.0, 0.0])
    for _ in range(100):
        plant.step(command, 0.0073)
    assert plant.state.t_s == pytest.approx(0.73)
    assert plant.state.pose[0] == pytest.approx(0.2 * 0.73, abs=0.02)


def test_state_arrays_are_read_only_snapshots() -> None:
    plant = Plant(ROBOT)
    state = plant.state
    with pytest.raises(ValueError, match="read-only"):
        state.steer_rad[0] = 1.0
    steer = np.full(4, 0.3)
    plant.step(WheelCommand(steer, np.zeros(4)), CONTROL_DT_S)
    np.testing.assert_array_equal(steer, 0.3)  # the caller's array is untouched
    assert plant.state.t_s == pytest.approx(CONTROL_DT_S) and state.t_s == 0.0


def test_other_wheel_counts_work() -> None:
    tricycle = Robot(
        wheel_positions_m=np.array([[0.3, 0.0], [-0.2, 0.2], [-0.2, -0.2]]),
        steer_min_rad=np.full(3, -2.0),
        steer_max_rad=np.full(3, 2.0),
    )
    v = np.array([0.2, 0.1, 0.2])
    plant = Plant(tricycle, PlantSettings.noiseless())
    run(plant, inverse_kinematics(tricycle, v), 2.0)
    np.testing.assert_allclose(plant.state.body_velocity, v, atol=2e-3)


# -- bad input -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "command, match",
    [
        (WheelCommand(np.full(4, np.nan), np.zeros(4)), "NaN"),
        (WheelCommand(np.zeros(3), np.zeros(4)), "4 values"),
        (WheelCommand(np.zeros(4), np.array([0, 0, np.inf, 0])), "NaN or infinite"),
    ],
)
def test_bad_commands_are_refused(command: WheelCommand, match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        Plant(ROBOT).step(command, CONTROL_DT_S)


@pytest.mark.parametrize("dt_s", [0.0, -0.01, float("nan")])
def test_bad_periods_are_refused(dt_s: float) -> None:
    with pytest.raises(ConfigurationError, match="dt_s"):
        Plant(ROBOT).step(WheelCommand(np.zeros(4), np.zeros(4)), dt_s)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"physics_dt_s": 0.0}, "physics_dt_s"),
        ({"physics_dt_s": 0.05}, "physics_dt_s"),
        ({"steer_kp_1_s": -1.0}, "steer_kp_1_s"),
        ({"slip_lateral_std": -0.1}, "slip_lateral_std"),
        ({"drive_max_accel_m_s2": 0.0}, "drive_max_accel_m_s2"),
    ],
)
def test_bad_settings_name_the_field(kwargs: dict[str, float], match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        PlantSettings(**kwargs)


def test_bad_initial_state_is_refused() -> None:
    with pytest.raises(ConfigurationError, match="initial_steer_rad"):
        Plant(ROBOT, initial_steer_rad=np.full(4, 3.0))
    with pytest.raises(ConfigurationError, match="initial_pose"):
        Plant(ROBOT, initial_pose=(0.0, np.nan, 0.0))


def test_body_velocity_is_the_models_least_squares_fit() -> None:
    steer = np.array([0.3, -0.2, 0.5, 0.1])  # deliberately inconsistent
    speed = np.array([3.0, 2.0, 4.0, 1.0])
    plant = Plant(ROBOT, PlantSettings.noiseless(), initial_steer_rad=steer)
    run(plant, WheelCommand(steer, speed), 1.0)
    state = plant.state
    v, residual = forward_kinematics(ROBOT, state.steer_rad, state.speed_rad_s)
    np.testing.assert_allclose(state.body_velocity, v, atol=1e-9)
    before = state.scrub_m
    plant.step(WheelCommand(steer, speed), CONTROL_DT_S)
    assert plant.state.scrub_m - before == pytest.approx(residual.sum() * CONTROL_DT_S, rel=1e-6)
