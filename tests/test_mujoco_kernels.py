import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc4wis.sim.mujoco_kernels import (
    ramp_controls,
    ramp_controls_reference,
    slip_speeds,
    slip_speeds_reference,
)


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(2, 6), n_sub=st.integers(1, 8))
def test_the_ramp_kernel_equals_its_twin_bit_for_bit(seed: int, n: int, n_sub: int) -> None:
    rng = np.random.default_rng(seed)
    steer_set, speed_set = rng.uniform(-2, 2, n), rng.uniform(-10, 10, n)
    steer_ref, speed_ref = rng.uniform(-4, 4, n), rng.uniform(-20, 20, n)
    steer_ref[0] = steer_set[0]  # a wheel already at its set-point
    lo, hi = -rng.uniform(1.5, 3.0, n), rng.uniform(1.5, 3.0, n)
    steps = np.arange(1, n_sub + 1) * rng.uniform(5e-4, 3e-3)
    rate, accel = rng.uniform(0.5, 4.0), rng.uniform(5.0, 40.0)
    out = np.empty((n_sub, 2 * n))
    ramp_controls(
        steer_set, speed_set, steer_ref, speed_ref, lo, hi, 12.0, steps, rate, accel, out
    )
    ref = ramp_controls_reference(
        steer_set, speed_set, steer_ref, speed_ref, lo, hi, 12.0, steps, rate, accel
    )
    np.testing.assert_array_equal(out, ref)
    # the set-points stay in range and move by at most the ramp
    assert np.all(out[:, :n] >= np.minimum(lo, steer_set) - 1e-12)
    assert np.all(np.abs(out[0, :n] - steer_set) <= steps[0] * rate + 1e-12)
    assert np.all(np.abs(out[:, n:]) <= np.maximum(12.0, np.abs(speed_set)) + 1e-9)


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(2, 6), k=st.integers(1, 8))
def test_the_slip_kernel_equals_its_twin(seed: int, n: int, k: int) -> None:
    rng = np.random.default_rng(seed)
    nq, nv = 7 + 2 * n, 6 + 2 * n
    qpos, qvel = rng.normal(size=(k, nq)), rng.normal(size=(k, nv))
    quat = qpos[:, 3:7]
    qpos[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    px, py = rng.uniform(-0.4, 0.4, n), rng.uniform(-0.4, 0.4, n)
    steer_q, drive_v = 7 + 2 * np.arange(n), 7 + 2 * np.arange(n)
    out = np.empty((k, n))
    slip_speeds(qpos, qvel, px, py, steer_q, drive_v, 0.08, out)
    np.testing.assert_array_equal(
        out, slip_speeds_reference(qpos, qvel, px, py, steer_q, drive_v, 0.08)
    )


def test_a_wheel_rolling_with_the_chassis_does_not_slip() -> None:
    # chassis at yaw 0 moving along x at 0.4 m/s; every wheel straight, rolling 0.4 m/s
    qpos = np.zeros((1, 15))
    qpos[0, 3] = 1.0
    qvel = np.zeros((1, 14))
    qvel[0, 0] = 0.4
    drive_v = np.array([7, 9, 11, 13])
    qvel[0, drive_v] = 0.4 / 0.08
    px, py = np.array([0.2, -0.2, -0.2, 0.2]), np.array([0.2, 0.2, -0.2, -0.2])
    out = np.empty((1, 4))
    slip_speeds(qpos, qvel, px, py, np.array([8, 10, 12, 14]), drive_v, 0.08, out)
    np.testing.assert_allclose(out, 0.0, atol=1e-15)
    qvel[0, 5] = 1.0  # the chassis also turns: each wheel slips by |ω × r| = 0.283 m/s
    slip_speeds(qpos, qvel, px, py, np.array([8, 10, 12, 14]), drive_v, 0.08, out)
    np.testing.assert_allclose(out, np.hypot(0.2, 0.2), rtol=1e-12)
