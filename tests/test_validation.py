from __future__ import annotations

import math

import matplotlib
import numpy as np
import pytest

from mpc4wis.errors import ConfigurationError
from mpc4wis.model import Robot, WheelCommand
from mpc4wis.sim.mujoco_plant import (
    MujocoPlant,
    MujocoPlantSettings,
    build_mjcf,
    mujoco_available,
)
from mpc4wis.sim.plant import PlantSettings
from mpc4wis.sim.validation import (
    PlantComparison,
    Segment,
    ValidationScript,
    compare_plants,
    script_commands,
    step_metrics,
    validation_script,
)

matplotlib.use("Agg")

ROBOT = Robot.paper()
needs_mujoco = pytest.mark.skipif(not mujoco_available(), reason="needs the mujoco package")

#: Position divergence allowed after 2 s straight ahead at 0.3 m/s from rest [m]. Both
#: plants reach the commanded speed and hold it; what separates them is how far each
#: drive lags its ramped set-point: the kinematic drive is a first-order lag of
#: tau = 0.05 s (PlantSettings.drive_time_constant_s), tau * 0.3 m/s = 15 mm behind the
#: commanded path, MuJoCo's velocity servo 5.5 mm (measured: 9.5 mm between the plants,
#: 13 mm with MuJoCo's implicitfast integrator; the same for any hold). 20 mm leaves room
#: for that and none for a broken plant: a 5 % error in the wheel speeds adds 30 mm over
#: the segment, a wrong sign or axis metres.
STRAIGHT_TOLERANCE_M = 0.02
#: Lateral divergence [m] and yaw divergence [rad] allowed on the same segment: by
#: symmetry zero in both plants (measured: 1e-6 m and 3e-7 rad).
STRAIGHT_LATERAL_TOLERANCE_M = 1e-4
STRAIGHT_YAW_TOLERANCE_RAD = 1e-4


def short_script() -> ValidationScript:
    return validation_script(hold_s=1.0)


@pytest.fixture(scope="module")
def comparison() -> PlantComparison:
    return compare_plants(
        ROBOT, short_script(), PlantSettings.noiseless(), MujocoPlantSettings.noiseless(), seed=0
    )


# -- the script --------------------------------------------------------------------------
def test_script_commands_ramp_within_the_robot_limits() -> None:
    script = short_script()
    commands = script_commands(ROBOT, script)
    k = int(script.ticks.sum())
    assert len(commands) == k
    assert commands.velocity.shape == (k, 3)
    assert commands.steer_rad.shape == commands.speed_rad_s.shape == (k, ROBOT.n_wheels)
    np.testing.assert_allclose(commands.boundaries_s[-1], script.duration_s)
    assert np.all(np.abs(commands.velocity) <= ROBOT.max_body_velocity + 1e-12)
    accel = np.abs(np.diff(commands.velocity, axis=0, prepend=0.0)) / script.dt_s
    assert np.all(accel <= ROBOT.max_body_accel + 1e-9)
    assert np.all(commands.steer_rad >= ROBOT.steer_min_rad - 1e-12)
    assert np.all(commands.steer_rad <= ROBOT.steer_max_rad + 1e-12)
    # Every motion segment reaches its target and holds it.
    for j, seg in enumerate(script.segments):
        last = commands.velocity[commands.segment == j][-1]
        np.testing.assert_array_equal(last, seg.velocity)


def test_realigning_segment_turns_the_wheels_at_rest() -> None:
    commands = script_commands(ROBOT, short_script())
    seg = commands.segment == commands.names.index("sideways")
    steer, speed = commands.steer_rad[seg], commands.speed_rad_s[seg]
    at_rest = np.all(commands.velocity[seg] == 0.0, axis=1)
    turned = np.all(steer == math.pi / 2, axis=1)
    # Stopping from forward with the wheels at 0, turning them at rest (3 rad/s: 0.52 s,
    # then 0.2 s to settle), and only then moving, without turning them any more.
    first_turned = int(np.argmax(turned))
    assert np.all(steer[:first_turned] == 0.0)
    assert np.all(turned[first_turned:])
    turning = at_rest & turned
    assert turning.sum() == math.ceil((math.pi / 2 / ROBOT.max_steer_rate_rad_s + 0.2) / 0.01)
    assert np.all(speed[turning] == 0.0)
    assert np.all(at_rest[first_turned : first_turned + int(turning.sum())])
    assert np.all(speed[first_turned + int(turning.sum()) :] > 0.0)


def test_steer_step_starts_at_rest_from_the_previous_angle() -> None:
    commands = script_commands(ROBOT, short_script())
    j = commands.step_segment
    assert j is not None
    seg = commands.segment == j
    k0 = int(np.argmax(seg))
    np.testing.assert_array_equal(commands.velocity[k0 - 1], 0.0)
    np.testing.assert_allclose(
        commands.steer_rad[seg],
        np.broadcast_to(commands.steer_rad[k0 - 1] + math.pi / 2, commands.steer_rad[seg].shape),
    )
    np.testing.assert_array_equal(commands.speed_rad_s[seg], 0.0)


def test_reference_pose_integrates_the_command() -> None:
    script = ValidationScript((Segment("turn", 2.0, (0.0, 0.0, 0.5)),))
    pose = script_commands(ROBOT, script).reference_pose()
    # Ramped at 2 rad/s² to 0.5 rad/s: 0.25 s of ramp, then 1.75 s at full rate.
    assert pose[-1, 2] == pytest.approx(0.5 * 0.25 / 2 + 0.5 * 1.75 + 0.005 * 0.5 / 2, abs=3e-3)
    np.testing.assert_allclose(pose[:, :2], 0.0, atol=1e-12)


def test_step_metrics_of_a_first_order_response() -> None:
    tau = 0.1
    t = np.linspace(0.0, 1.0, 10_001)
    y = 2.0 * (1.0 - np.exp(-t / tau))
    m = step_metrics(t, np.stack([y, 0.5 * y], axis=1), np.array([2.0, 1.0]))
    assert m.rise_time_s == pytest.approx(tau * math.log(9.0), rel=1e-3)
    assert m.settling_time_s == pytest.approx(-tau * math.log(0.02), rel=1e-3)
    assert m.overshoot == 0.0
    # An overshoot of 10 % and a response that stays outside the band.
    z = np.minimum(1.1 * t / 0.5, 1.1)
    m = step_metrics(t, z[:, None], np.array([1.0]))
    assert m.overshoot == pytest.approx(0.1)
    assert m.settling_time_s is None
    assert m.rise_time_s == pytest.approx(0.8 * 0.5 / 1.1, rel=1e-3)
    assert step_metrics(t[:50], z[:50, None], np.array([1.0])).rise_time_s is None


# -- bad scripts ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: ValidationScript(()), "at least one segment"),
        (lambda: ValidationScript(("forward",)), "must be a Segment"),  # type: ignore[arg-type]
        (lambda: ValidationScript((Segment("a", 1.0), Segment("a", 1.0))), "unique"),
        (lambda: ValidationScript((Segment("a", 0.015),)), "whole number"),
        (lambda: ValidationScript((Segment("a", 1.0),), dt_s=0.0), "dt_s"),
        (lambda: Segment("a", -1.0), "duration_s"),
        (lambda: Segment("", 1.0), "name"),
        (lambda: Segment("a", 1.0, (0.1, 0.0)), "3 finite numbers"),  # type: ignore[arg-type]
        (lambda: Segment("a", 1.0, (math.nan, 0.0, 0.0)), "3 finite numbers"),
        (lambda: Segment("a", 1.0, (0.1, 0.0, 0.0), steer_step_rad=1.0), "at rest"),
        (lambda: Segment("a", 1.0, steer_step_rad=0.0), "non-zero"),
        (lambda: Segment("a", 1.0, realign=1), "realign"),  # type: ignore[arg-type]
        (
            lambda: ValidationScript(
                (Segment("a", 1.0, steer_step_rad=0.5), Segment("b", 1.0, steer_step_rad=-0.5))
            ),
            "at most one steering step",
        ),
        (lambda: validation_script(hold_s=0.0), "hold_s"),
    ],
)
def test_bad_script_is_refused(make, match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        make()


@pytest.mark.parametrize(
    ("segments", "match"),
    [
        ((Segment("fast", 2.0, (0.8, 0.0, 0.0)),), "max_body_velocity"),
        (
            (Segment("go", 1.0, (0.3, 0.0, 0.0)), Segment("step", 1.0, steer_step_rad=0.5)),
            "must start at rest",
        ),
        ((Segment("step", 1.0, steer_step_rad=3.0),), "outside their steering ranges"),
        (
            (Segment("go", 1.0, (0.3, 0.0, 0.0)), Segment("side", 0.5, (0, 0.3, 0), realign=True)),
            "to stop and turn",
        ),
    ],
)
def test_script_beyond_the_robot_is_refused(segments, match: str) -> None:
    script = ValidationScript(segments)
    with pytest.raises(ConfigurationError, match=match):
        script_commands(ROBOT, script)
    if mujoco_available():
        with pytest.raises(ConfigurationError, match=match):
            compare_plants(ROBOT, script)


def test_compare_plants_refuses_a_non_script() -> None:
    with pytest.raises(ConfigurationError, match="ValidationScript"):
        compare_plants(ROBOT, [Segment("a", 1.0)])  # type: ignore[arg-type]


# -- the comparison --------------------------------------------------------------------------
@needs_mujoco
def test_summary_numbers_agree_with_the_arrays(comparison: PlantComparison) -> None:
    c = comparison
    k = len(c.commands)
    assert c.t_s.shape == (k + 1,)
    for array in (c.kinematic_pose, c.mujoco_pose, c.reference_pose):
        assert array.shape == (k + 1, 3)
    np.testing.assert_allclose(
        c.divergence_m, np.linalg.norm(c.mujoco_pose[:, :2] - c.kinematic_pose[:, :2], axis=1)
    )
    assert np.all(np.abs(c.yaw_divergence_rad) <= math.pi)
    assert c.max_divergence_m == float(np.max(c.divergence_m))
    assert c.max_yaw_divergence_rad == float(np.max(np.abs(c.yaw_divergence_rad)))
    assert c.scrub_kinematic_m == c.kinematic_scrub_m[-1]
    assert c.scrub_mujoco_m == c.mujoco_scrub_m[-1]
    assert c.scrub_ratio == pytest.approx(c.scrub_mujoco_m / c.scrub_kinematic_m)
    assert np.all(np.diff(c.kinematic_scrub_m) >= 0) and np.all(np.diff(c.mujoco_scrub_m) >= 0)
    assert sum(s.scrub_mujoco_m for s in c.segments) == pytest.approx(c.scrub_mujoco_m)
    assert sum(s.scrub_kinematic_m for s in c.segments) == pytest.approx(c.scrub_kinematic_m)
    assert [s.name for s in c.segments] == list(c.commands.names)
    for s in c.segments:
        a, b = np.searchsorted(c.t_s, [s.start_s - 1e-9, s.end_s - 1e-9])
        assert s.divergence_m == c.divergence_m[b]
        assert s.growth_m == pytest.approx(c.divergence_m[b] - c.divergence_m[a])
        assert s.max_divergence_m == float(np.max(c.divergence_m[a : b + 1]))
        assert s.yaw_divergence_rad == c.yaw_divergence_rad[b]
    assert max(s.max_divergence_m for s in c.segments) == c.max_divergence_m
    # The step response: the arrays are the segment's, the metrics computed from them.
    step = c.segment("steer step")
    m = len(c.step_t_s)
    assert m == round((step.end_s - step.start_s) / c.commands.dt_s) + 1
    a = int(np.searchsorted(c.t_s, step.start_s - 1e-9))
    np.testing.assert_array_equal(c.step_kinematic_rad, c.kinematic_steer_rad[a : a + m])
    np.testing.assert_array_equal(c.step_mujoco_rad, c.mujoco_steer_rad[a : a + m])
    for angles, metrics in (
        (c.step_kinematic_rad, c.step_kinematic),
        (c.step_mujoco_rad, c.step_mujoco),
    ):
        assert metrics == step_metrics(c.step_t_s, angles, c.step_command_rad[0])
    summary = c.summary()
    assert summary["max_divergence_m"] == c.max_divergence_m
    assert len(summary["segments"]) == len(c.segments)
    with pytest.raises(ConfigurationError, match="no segment"):
        c.segment("nowhere")


@needs_mujoco
def test_straight_segment_stays_within_tolerance() -> None:
    script = ValidationScript((Segment("forward", 2.0, (0.3, 0.0, 0.0)), Segment("stop", 0.5)))
    c = compare_plants(
        ROBOT, script, PlantSettings.noiseless(), MujocoPlantSettings.noiseless(), seed=0
    )
    forward = c.segment("forward")
    # MuJoCo's contact creeps while the drives accelerate (0.003 m of slip over the four
    # wheels, converged in the timestep); an integrator letting the chassis outrun its
    # wheels made it 0.02 m.
    assert forward.scrub_mujoco_m < 0.01
    assert forward.divergence_m < STRAIGHT_TOLERANCE_M
    assert forward.max_divergence_m < STRAIGHT_TOLERANCE_M
    delta = c.mujoco_pose - c.kinematic_pose
    assert np.max(np.abs(delta[:, 1])) < STRAIGHT_LATERAL_TOLERANCE_M
    assert c.max_yaw_divergence_rad < STRAIGHT_YAW_TOLERANCE_RAD
    # Each plant against the commanded path: behind it by its drive's lag, never ahead.
    end = c.reference_pose[-1, 0]
    for pose in (c.kinematic_pose, c.mujoco_pose):
        lag = c.reference_pose[:, 0] - pose[:, 0]
        assert np.all(lag > -2e-3) and np.all(lag < STRAIGHT_TOLERANCE_M)
        assert pose[-1, 0] == pytest.approx(end, abs=5e-3)


@needs_mujoco
def test_both_steering_servos_follow_the_rate_limit(comparison: PlantComparison) -> None:
    # 90° at 3 rad/s: the 10-90 % rise of a rate-limited ramp is 0.8 * (π/2) / 3 = 0.42 s.
    ramp_rise = 0.8 * (math.pi / 2) / ROBOT.max_steer_rate_rad_s
    for m in (comparison.step_kinematic, comparison.step_mujoco):
        assert m is not None
        assert m.rise_time_s == pytest.approx(ramp_rise, rel=0.05)
        assert m.settling_time_s is not None and m.settling_time_s < 1.5 * ramp_rise / 0.8
        assert m.overshoot < 0.02
        assert m.final_error_rad < 0.01


@needs_mujoco
def test_plot_draws_the_four_panels(comparison: PlantComparison) -> None:
    from matplotlib.figure import Figure

    fig = comparison.plot()
    assert isinstance(fig, Figure)
    xy, div, scrub, step, yaw = fig.axes  # the divergence's twin (yaw) comes last
    assert (xy.get_xlabel(), xy.get_ylabel()) == ("x [m]", "y [m]")
    assert div.get_ylabel() == "position divergence [m]"
    assert yaw.get_ylabel() == "yaw divergence [deg]"
    assert scrub.get_ylabel() == "integrated scrub [m]"
    assert step.get_ylabel() == "steering angle [deg]"
    assert [t.get_text() for t in xy.get_legend().get_texts()] == [
        "commanded",
        "kinematic",
        "MuJoCo",
    ]
    assert len(step.get_lines()) == 1 + 2 * ROBOT.n_wheels
    # Segment boundaries on the divergence and scrub panels.
    boundaries = len(comparison.segments) - 1
    assert len(div.get_lines()) == 1 + boundaries
    assert len(scrub.get_lines()) == 2 + boundaries
    fig.canvas.draw()
    # On given axes: the same figure back.
    other = Figure()
    axes = other.subplots(2, 2)
    assert comparison.plot(axes) is other
    with pytest.raises(ConfigurationError, match="4 axes"):
        comparison.plot(axes[0])


# -- what the comparison found in the MuJoCo plant ----------------------------------------------
@needs_mujoco
def test_mujoco_chassis_never_outruns_its_wheels() -> None:
    plant = MujocoPlant(ROBOT, MujocoPlantSettings.noiseless())
    for k in range(40):  # ramping to 0.3 m/s at 1 m/s²
        v = min(0.3, 0.01 * (k + 1))
        state = plant.step(WheelCommand(np.zeros(4), np.full(4, v / 0.08)), 0.01)
        rolling = float(np.mean(state.speed_rad_s)) * ROBOT.wheel_radius_m
        assert state.body_velocity[0] <= rolling + 1e-3


def test_mujoco_drive_gain_beyond_the_integrator_is_refused() -> None:
    with pytest.raises(ConfigurationError, match="drive_kv_nms_rad"):
        build_mjcf(ROBOT, MujocoPlantSettings(drive_kv_nms_rad=15.0))
    build_mjcf(ROBOT, MujocoPlantSettings(drive_kv_nms_rad=15.0, timestep_s=2e-4))
