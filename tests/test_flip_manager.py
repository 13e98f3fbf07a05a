from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc4wis.constraints import constraint_matrix, in_smooth_set, side_matrix
from mpc4wis.errors import ConfigurationError
from mpc4wis.flip_manager import (
    FlipManager,
    FlipSettings,
    FlipState,
    _ConeProjector,
)
from mpc4wis.model import Robot, WheelCommand

DT = 0.01
PAPER = Robot.paper()


class IdealWheels:
    """Wheels that slew at the steering-rate limit and take the drive speed at once."""

    def __init__(self, robot: Robot, steer_rad: np.ndarray | None = None) -> None:
        self.robot = robot
        self.steer = np.zeros(robot.n_wheels) if steer_rad is None else np.array(steer_rad)
        self.speed = np.zeros(robot.n_wheels)

    def apply(self, cmd: WheelCommand, dt_s: float = DT) -> None:
        step = self.robot.max_steer_rate_rad_s * dt_s
        self.steer = self.steer + np.clip(cmd.steer_rad - self.steer, -step, step)
        self.speed = np.array(cmd.speed_rad_s)


def drive(
    mc: FlipManager,
    commands: list[np.ndarray] | np.ndarray,
    wheels: IdealWheels | None = None,
    t0_s: float = 0.0,
    requested: np.ndarray | None = None,
) -> tuple[list[FlipState], np.ndarray, list[WheelCommand], IdealWheels]:
    """Run the controller over a command sequence; return states, commanded velocities."""
    wheels = IdealWheels(mc.robot) if wheels is None else wheels
    states, commanded, outputs = [], [], []
    for k, v in enumerate(commands):
        cmd = mc.step(t0_s + k * DT, v, wheels.steer, wheels.speed, DT, requested)
        wheels.apply(cmd)
        states.append(mc.state)
        commanded.append(np.array(mc.commanded_velocity))
        outputs.append(cmd)
    return states, np.array(commanded), outputs, wheels


def compress(states: list[FlipState]) -> list[FlipState]:
    out: list[FlipState] = []
    for s in states:
        if not out or out[-1] is not s:
            out.append(s)
    return out


def polar(speed: float, angle_deg: float, wz: float = 0.0) -> np.ndarray:
    a = math.radians(angle_deg)
    return np.array([speed * math.cos(a), speed * math.sin(a), wz])


def sweep_backward_to_left(n_hold: int = 150, n_sweep: int = 300, n_end: int = 100):
    """Drive backwards, then turn the velocity direction from 180 deg to 90 deg."""
    hold = [polar(0.3, 180.0)] * n_hold
    sweep = [polar(0.3, 180.0 - 90.0 * k / n_sweep) for k in range(n_sweep + 1)]
    return hold + sweep + [polar(0.3, 90.0)] * n_end


# ---------------------------------------------------------------------------------------
# Kinematics agree with mpc4wis.model
# ---------------------------------------------------------------------------------------
velocities = st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-2.0, 2.0)).map(
    np.array
)
angles = st.lists(st.floats(-2.2, 2.2), min_size=4, max_size=4).map(np.array)
branch_vectors = st.lists(st.sampled_from([1, -1]), min_size=4, max_size=4).map(
    lambda b: np.array(b, dtype=np.int8)
)


# ---------------------------------------------------------------------------------------
# Scripted sequences
# ---------------------------------------------------------------------------------------
def test_the_sweep_crosses_a_delta_max_half_plane() -> None:
    b, s = constraint_matrix(PAPER), side_matrix(PAPER)
    seq = np.array(sweep_backward_to_left())
    proj = seq @ b[:4].T
    crossing = np.flatnonzero(np.diff(np.sign(proj[:, 0])) != 0)
    assert crossing.size == 1
    k = int(crossing[0])
    assert s[0] @ seq[k] > 0  # on the half-plane side: a δmax crossing, not the other half
    # Before the crossing only the reversed branches realise it, after it both do.
    assert not in_smooth_set(PAPER, seq[k], np.ones(4))
    assert in_smooth_set(PAPER, seq[k + 1], np.ones(4))
    assert np.all(in_smooth_set(PAPER, seq, -np.ones(4)))  # reversed branches hold all of it


def test_delta_max_crossing_gives_one_event_with_basic_and_none_with_sticky() -> None:
    seq = sweep_backward_to_left()
    basic = FlipManager(PAPER, "basic")
    states, _commanded, _outputs, _ = drive(basic, seq)
    assert basic.discontinuities == 1
    assert len(basic.events) == 1
    event = basic.events[0]
    assert event.wheels == (0, 1, 2, 3)
    assert event.from_branches == (-1, -1, -1, -1)
    assert event.to_branches == (1, 1, 1, 1)
    assert event.cause == "policy"
    assert basic.wheel_flips == 4
    assert compress(states) == [
        FlipState.TRACKING,
        FlipState.STOPPING,
        FlipState.REPOSITIONING,
        FlipState.RESUMING,
        FlipState.TRACKING,
    ]
    sticky = FlipManager(PAPER, "sticky")
    states_s, *_ = drive(sticky, seq)
    assert sticky.discontinuities == 0
    assert sticky.wheel_flips == 0
    assert set(states_s) == {FlipState.TRACKING}
    assert np.all(sticky.branches == -1)


def test_stop_and_resume_stay_within_the_acceleration_limits() -> None:
    basic = FlipManager(PAPER, "basic")
    states, commanded, outputs, _ = drive(basic, sweep_backward_to_left())
    acc = np.abs(np.diff(commanded, axis=0)) / DT
    phases = np.array([s in (FlipState.STOPPING, FlipState.RESUMING) for s in states[1:]])
    assert phases.any()
    assert np.all(acc[phases] <= PAPER.max_body_accel + 1e-9)
    stop = [i for i, s in enumerate(states) if s is FlipState.REPOSITIONING]
    assert np.all(commanded[stop] == 0.0)
    assert all(np.all(outputs[i].speed_rad_s == 0.0) for i in stop)


def test_repositioning_ends_when_the_measured_steering_arrives() -> None:
    basic = FlipManager(PAPER, "basic")
    wheels = IdealWheels(PAPER)
    seq = sweep_backward_to_left()
    for k, v in enumerate(seq):
        before = basic.state
        cmd = basic.step(k * DT, v, wheels.steer, wheels.speed, DT)
        if before is FlipState.REPOSITIONING and basic.state is FlipState.RESUMING:
            tol = basic.settings.steer_tolerance_rad
            assert np.all(np.abs(wheels.steer - cmd.steer_rad) <= tol)
        wheels.apply(cmd)


def test_a_flip_at_rest_counts_but_is_no_event() -> None:
    for policy in ("basic", "shortest", "sticky"):
        mc = FlipManager(PAPER, policy)
        mc.reset(steer_rad=np.full(4, 2.0))  # near 120 deg: every policy drives forward
        seq = [polar(0.3, 120.0)] * 100 + [np.zeros(3)] * 100 + [polar(0.3, 140.0)] * 200
        states, *_ = drive(mc, seq, IdealWheels(PAPER, np.full(4, 2.0)))
        assert mc.discontinuities == 0, policy
        assert mc.wheel_flips == 4, policy
        assert np.all(mc.branches == -1)
        assert FlipState.REPOSITIONING in states
        assert states[-1] is FlipState.TRACKING


@pytest.mark.parametrize("error_deg", [0.0, 30.0, 60.0, 89.0, 90.0, 120.0, 180.0])
def test_align_drive_scales_each_wheel_by_the_cosine_of_its_steering_error(error_deg) -> None:
    v = polar(0.3, 10.0)
    aligned = FlipManager(PAPER, "basic")
    plain = FlipManager(PAPER, "basic", FlipSettings(align_drive=False))
    target = plain.step(0.0, v, np.zeros(4), np.zeros(4), DT)
    measured = target.steer_rad.copy()
    measured[1] -= math.radians(error_deg)  # wheel 1 lags behind its target
    cmd = aligned.step(0.0, v, measured, np.zeros(4), DT)
    np.testing.assert_allclose(cmd.steer_rad, target.steer_rad)
    factor = max(0.0, math.cos(math.radians(error_deg)))
    np.testing.assert_allclose(cmd.speed_rad_s[1], factor * target.speed_rad_s[1], atol=1e-12)
    np.testing.assert_allclose(cmd.speed_rad_s[[0, 2, 3]], target.speed_rad_s[[0, 2, 3]])
    # The commanded body velocity (the intention) is not scaled.
    np.testing.assert_allclose(aligned.commanded_velocity, plain.commanded_velocity)


def test_a_command_the_wheels_have_not_realised_needs_no_stop() -> None:
    # The wheels stand still although the last command asked for 0.3 m/s (they are
    # still steering towards it): a flip now needs no stop and is no event.
    mc = FlipManager(PAPER, "basic")
    rest = np.zeros(4)
    mc.step(0.0, polar(0.3, 120.0), np.full(4, math.radians(120.0)), rest, DT)
    mc.step(DT, polar(0.3, 140.0), np.full(4, math.radians(120.0)), rest, DT)
    assert mc.discontinuities == 0 and mc.wheel_flips == 4
    assert mc.state is FlipState.REPOSITIONING
    # Measured motion above moving_speed_m_s does need the stop.
    mc = FlipManager(PAPER, "basic")
    moving = np.full(4, 0.3 / PAPER.wheel_radius_m)
    mc.step(0.0, polar(0.3, 120.0), np.full(4, math.radians(120.0)), moving, DT)
    mc.step(DT, polar(0.3, 140.0), np.full(4, math.radians(120.0)), moving, DT)
    assert mc.discontinuities == 1 and mc.state is FlipState.STOPPING


def test_driving_forward_then_backward_is_a_drive_reversal_not_a_flip() -> None:
    ramp = [polar(0.2 - 0.4 * k / 40, 0.0) for k in range(41)]
    seq = [polar(0.2, 0.0)] * 50 + ramp + [polar(0.2, 180.0)] * 50
    for policy in ("basic", "shortest", "sticky"):
        mc = FlipManager(PAPER, policy)
        drive(mc, seq)
        assert mc.discontinuities == 0
        assert mc.wheel_flips == 0
        assert mc.drive_reversals == 4
        assert np.all(mc.branches == -1)


def test_sticky_honours_requested_branches() -> None:
    mc = FlipManager(PAPER, "sticky")
    seq = [polar(0.3, 100.0)] * 100
    wheels = drive(mc, seq)[3]
    assert np.all(mc.branches == 1)
    req = -np.ones(4, dtype=np.int8)
    drive(mc, [polar(0.3, 100.0)] * 300, wheels, t0_s=1.0, requested=req)
    assert mc.discontinuities == 1
    assert mc.events[0].cause == "requested"
    assert np.all(mc.branches == -1)
    assert mc.state is FlipState.TRACKING


def alternating(n_switch: int, period: int = 150) -> list[np.ndarray]:
    seq: list[np.ndarray] = []
    for k in range(n_switch):
        seq += [polar(0.3, 125.0 if k % 2 == 0 else 135.0)] * period
    return seq


def test_without_thrash_guard_an_alternating_command_flips_every_time() -> None:
    mc = FlipManager(PAPER, "basic", FlipSettings(thrash_guard=False))
    drive(mc, alternating(12))
    assert mc.discontinuities == 11
    assert mc.thrash_holds == 0


def test_thrash_guard_limits_flips_on_an_alternating_command() -> None:
    guard = FlipSettings(thrash_max_flips=3, thrash_window_s=10.0, thrash_hold_s=5.0)
    mc = FlipManager(PAPER, "basic", guard)
    _states, _commanded, outputs, _ = drive(mc, alternating(12))
    assert mc.thrash_holds >= 1
    assert mc.discontinuities < 11
    times = np.array([e.t_s for e in mc.events])
    for t in times:  # never more than K flip decisions in one window
        assert np.count_nonzero((times >= t) & (times < t + guard.thrash_window_s)) <= 3
    # While holding, the command is projected into the smooth set of the held branches.
    for cmd in outputs:
        assert np.all(cmd.steer_rad >= PAPER.steer_min_rad - 1e-12)
        assert np.all(cmd.steer_rad <= PAPER.steer_max_rad + 1e-12)


def test_cone_projection_is_the_nearest_point_of_the_smooth_set() -> None:
    rng = np.random.default_rng(3)
    branches = (1, 1, 1, 1)
    proj = _ConeProjector(PAPER, branches, 1.0)
    samples = rng.normal(size=(20000, 3))
    inside = samples[in_smooth_set(PAPER, samples, np.array(branches))]
    for _ in range(40):
        v = rng.normal(size=3)
        p = proj.project(v)
        assert in_smooth_set(PAPER, p, np.array(branches), margin=-1e-9)
        best = float(np.min(np.linalg.norm(inside - v, axis=1)))
        assert np.linalg.norm(p - v) <= best + 1e-9
        if in_smooth_set(PAPER, v, np.array(branches)):
            np.testing.assert_allclose(p, v, atol=1e-12)


def test_nan_command_is_a_counted_safe_stop() -> None:
    mc = FlipManager(PAPER, "sticky")
    nan = np.array([np.nan, 0.0, 0.0])
    seq = [polar(0.4, 30.0, 0.5)] * 100 + [nan] * 100
    _states, commanded, outputs, _ = drive(mc, seq)
    assert mc.invalid_commands == 100
    acc = np.abs(np.diff(commanded[99:], axis=0)) / DT
    assert np.all(acc <= PAPER.max_body_accel + 1e-9)
    assert np.all(commanded[-1] == 0.0)
    assert all(
        np.all(np.isfinite(c.steer_rad)) and np.all(np.isfinite(c.speed_rad_s)) for c in outputs
    )
    assert np.all(outputs[-1].speed_rad_s == 0.0)


def test_wheel_speed_limit_scales_the_velocity_uniformly() -> None:
    robot = Robot.rectangular(max_wheel_speed_rad_s=4.0)
    mc = FlipManager(robot, "sticky", FlipSettings(align_drive=False))
    v = np.array([0.5, 0.2, 1.0])
    _, commanded, outputs, _ = drive(mc, [v] * 5)
    assert np.max(np.abs(outputs[-1].speed_rad_s)) == pytest.approx(4.0)
    c = commanded[-1]
    assert np.linalg.norm(np.cross(c, v)) < 1e-12 and c @ v > 0
    assert np.linalg.norm(c) < np.linalg.norm(v)


@pytest.mark.parametrize("policy", ["basic", "shortest", "sticky"])
@settings(max_examples=30, deadline=None)
@given(
    data=st.lists(
        st.one_of(
            st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-5, 5)),
            st.just((math.nan, 0.0, 0.0)),
            st.just((0.0, 0.0, 0.0)),
        ),
        min_size=1,
        max_size=12,
    ),
    hold=st.integers(1, 40),
)
def test_outputs_stay_within_limits(policy, data, hold) -> None:
    robot = Robot.rectangular(max_wheel_speed_rad_s=8.0)
    mc = FlipManager(robot, policy, FlipSettings(thrash_guard=policy == "sticky"))
    seq = [np.array(v) for v in data for _ in range(hold)]
    _, commanded, outputs, wheels = drive(mc, seq)
    for cmd in outputs:
        assert np.all(np.isfinite(cmd.steer_rad)) and np.all(np.isfinite(cmd.speed_rad_s))
        assert np.all(cmd.steer_rad >= robot.steer_min_rad)
        assert np.all(cmd.steer_rad <= robot.steer_max_rad)
        assert np.all(np.abs(cmd.speed_rad_s) <= robot.max_wheel_speed_rad_s * (1 + 1e-12))
    assert np.all(np.abs(commanded) <= robot.max_body_velocity * (1 + 1e-12))
    assert mc.discontinuities == len(mc.events)
    # Liveness: a zero command always brings the manager back to TRACKING at rest.
    t_end = len(seq) * DT
    states, commanded, _, _ = drive(mc, [np.zeros(3)] * 600, wheels, t0_s=t_end)
    assert states[-1] is FlipState.TRACKING
    assert np.all(commanded[-1] == 0.0)


def test_bad_configuration_is_refused() -> None:
    with pytest.raises(ConfigurationError, match="policy"):
        FlipManager(PAPER, "greedy")
    with pytest.raises(ConfigurationError, match="thrash_max_flips"):
        FlipSettings(thrash_max_flips=0)
    with pytest.raises(ConfigurationError, match="align_drive"):
        FlipSettings(align_drive=1)  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="flip_swing_rad"):
        FlipSettings(flip_swing_rad=4.0)
    mc = FlipManager(PAPER)
    with pytest.raises(ConfigurationError, match="requested_branches"):
        mc.step(0.0, np.zeros(3), np.zeros(4), np.zeros(4), requested_branches=[1, 0, 1, 1])
    with pytest.raises(ConfigurationError, match="steer_rad"):
        mc.step(0.0, np.zeros(3), np.zeros(3), np.zeros(4))


def test_reset_forgets_everything() -> None:
    mc = FlipManager(PAPER, "basic")
    drive(mc, sweep_backward_to_left())
    assert mc.discontinuities == 1
    mc.reset(steer_rad=np.full(4, 0.5), branches=[-1, -1, 1, 1])
    assert mc.discontinuities == 0 and mc.wheel_flips == 0 and mc.events == ()
    assert mc.state is FlipState.TRACKING
    assert mc.branches.tolist() == [-1, -1, 1, 1]
    np.testing.assert_allclose(mc.steer_target_rad, 0.5)


def test_a_full_circle_wheel_wrapping_round_its_stop_is_a_flip() -> None:
    robot = Robot.rectangular(steer_min_deg=-180.0, steer_max_deg=180.0)
    seq = [polar(0.3, 160.0 + 40.0 * k / 200) for k in range(201)] + [polar(0.3, 200.0)] * 300
    wheels = IdealWheels(robot, np.full(4, math.radians(160.0)))
    mc = FlipManager(robot, "sticky")
    mc.reset(steer_rad=wheels.steer)
    states, *_ = drive(mc, seq, wheels)
    assert mc.discontinuities == 1
    assert mc.events[0].cause == "wrap"
    assert mc.events[0].from_branches == mc.events[0].to_branches
    assert mc.wheel_flips == 4 and mc.drive_reversals == 0
    assert states[-1] is FlipState.TRACKING
