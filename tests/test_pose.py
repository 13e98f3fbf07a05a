"""Pose fixes and their fusion with odometry: exactness, latency compensation, gates."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc4wis.errors import ConfigurationError
from mpc4wis.geometry import compose_pose, step_pose, wrap_angle
from mpc4wis.pose import (
    FixOutcome,
    FusionSettings,
    OdometryFusion,
    PoseFix,
    _step,
    check_covariance,
)

SMALL = np.eye(3) * 1e-6

twists = st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-2.0, 2.0)).map(np.array)


def truth_run(pose0: np.ndarray, vels: np.ndarray, dt: float) -> np.ndarray:
    out = [np.asarray(pose0, dtype=float)]
    for v in vels:
        out.append(step_pose(out[-1], v, dt))
    return np.array(out)


@settings(max_examples=200, deadline=None)
@given(
    st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-3.14, 3.14)),
    twists,
    st.floats(0.0, 0.5),
)
def test_the_scalar_step_is_geometry_step_pose(pose: tuple, v: np.ndarray, dt: float) -> None:
    np.testing.assert_allclose(_step(*pose, *v.tolist(), dt), step_pose(pose, v, dt), atol=1e-12)


def test_exact_odometry_and_exact_fixes_give_the_truth() -> None:
    rng = np.random.default_rng(3)
    dt = 0.01
    vels = np.cumsum(rng.normal(0.0, 0.05, (400, 3)), axis=0) + np.array([0.3, 0.1, 0.4])
    truth = truth_run(np.array([1.0, -2.0, 3.0]), vels, dt)
    fusion = OdometryFusion()
    fusion.reset(truth[0], 0.0)
    for k, v in enumerate(vels, start=1):
        fusion.predict(k * dt, v)
        if k % 10 == 0 and k > 20:
            # a fix of the truth 0.075 s old, stamped between odometry samples
            stamp_k = k - 7
            result = fusion.correct(
                PoseFix(stamp_k * dt - 0.005, _mid(truth, vels, stamp_k, dt), SMALL)
            )
            assert result.outcome is FixOutcome.ACCEPTED
            assert result.distance_m < 1e-9
        np.testing.assert_allclose(fusion.pose, truth[k], atol=1e-9)
    assert fusion.counts == {"accepted": 38, "stale": 0, "jumps": 0, "invalid": 0}


def _mid(truth: np.ndarray, vels: np.ndarray, k: int, dt: float) -> np.ndarray:
    """The true pose half a step before sample k."""
    return step_pose(truth[k - 1], vels[k - 1], dt - 0.005)


def _run(
    grid: np.ndarray,
    vels: np.ndarray,
    fixes: list[tuple[float, PoseFix]],
    s: FusionSettings,
    extra: float | None = None,
) -> OdometryFusion:
    """Predict over ``grid`` (and ``extra``) with ``vels[k]`` held up to ``grid[k+1]``.

    Each fix is corrected right after the last predict at or before its release time.
    """
    fusion = OdometryFusion(s)
    fusion.reset([0.5, -0.3, 2.9], grid[0], np.diag([0.01, 0.02, 0.003]))
    times = sorted({*grid.tolist(), *([extra] if extra is not None else [])})
    pending = sorted(fixes, key=lambda f: f[0])
    for t in times[1:]:
        k = int(np.searchsorted(grid, t, side="left")) - 1  # the step that holds t
        fusion.predict(t, vels[k])
        while pending and pending[0][0] <= t + 1e-12:
            assert fusion.correct(pending.pop(0)[1]).outcome is FixOutcome.ACCEPTED
    return fusion


@settings(max_examples=60, deadline=None)
@given(
    st.integers(20, 60),
    st.floats(0.005, 0.05),
    st.lists(twists, min_size=60, max_size=60),
    st.floats(0.2, 0.8),
    st.floats(0.0, 1.0),
    st.floats(0.001, 0.3),
    st.tuples(st.floats(-0.2, 0.2), st.floats(-0.2, 0.2), st.floats(-0.3, 0.3)),
)
def test_a_delayed_fix_gives_the_estimate_of_one_applied_at_its_stamp(
    n: int,
    dt: float,
    vel_list: list[np.ndarray],
    where: float,
    frac: float,
    latency: float,
    offset: tuple[float, float, float],
) -> None:
    # every fix is accepted (_run checks): the property is not about the jump gate
    s = FusionSettings(history_s=100.0, residual_gain=0.5, max_jump_m=1e3, max_jump_rad=9.0)
    grid = np.arange(n + 1) * dt
    vels = np.array(vel_list)[:n]
    # a first fix applied at once (an anchor away from the reset), then the delayed one
    first = PoseFix(grid[3], [0.52, -0.25, 2.95], np.diag([0.004, 0.003, 0.001]))
    stamp = grid[int(where * (n - 2))] + frac * dt  # anywhere inside a step
    second_pose = np.array([1.0, 0.5, -3.0]) + offset
    second = PoseFix(stamp, second_pose, np.diag([0.002, 0.005, 0.0005]))
    at_once = _run(grid, vels, [(grid[3], first), (stamp, second)], s, extra=stamp)
    release = min(stamp + latency, grid[-1])
    delayed = _run(grid, vels, [(grid[3], first), (release, second)], s)
    np.testing.assert_allclose(delayed.pose, at_once.pose, atol=1e-9)
    np.testing.assert_allclose(delayed.covariance, at_once.covariance, rtol=1e-7, atol=1e-12)


def test_fusion_pulls_biased_odometry_towards_the_fixes() -> None:
    rng = np.random.default_rng(7)
    dt = 0.01
    vels = np.tile([0.5, 0.1, 0.3], (3000, 1))
    truth = truth_run(np.zeros(3), vels, dt)
    biased = vels * [1.08, 1.0, 0.95]  # a wheel radius and a track width both off
    odom, fused = OdometryFusion(), OdometryFusion()
    for f in (odom, fused):
        f.reset(truth[0], 0.0, SMALL)
    fix_cov = np.diag([0.03**2, 0.03**2, 0.01**2])
    errors = []
    for k, v in enumerate(biased, start=1):
        odom.predict(k * dt, v)
        fused.predict(k * dt, v)
        if k % 10 == 0 and k >= 5:
            j = k - 5  # 50 ms latency
            noisy = truth[j] + rng.normal(0.0, [0.03, 0.03, 0.01])
            assert fused.correct(PoseFix(j * dt, noisy, fix_cov)).outcome is FixOutcome.ACCEPTED
        if k > 1000:
            errors.append(np.hypot(*(fused.pose - truth[k])[:2]))
    odom_error = np.hypot(*(odom.pose - truth[-1])[:2])
    assert odom_error > 0.5
    assert max(errors) < 0.1
    assert np.mean(errors) < 0.05 * odom_error


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_the_covariance_stays_symmetric_psd(data: st.DataObject) -> None:
    fusion = OdometryFusion(FusionSettings(history_capacity=16, residual_gain=2.0))
    fusion.reset([0.0, 0.0, 0.0], 0.0, np.diag([1e-4, 1e-4, 1e-5]))
    t = 0.0
    for _ in range(data.draw(st.integers(1, 60))):
        if data.draw(st.booleans()):
            t += data.draw(st.floats(0.0, 0.2))
            residual = data.draw(st.floats(0.0, 0.5))
            fusion.predict(t, data.draw(twists), residual)
        else:
            stamp = t - data.draw(st.floats(-0.1, 0.5))
            root = np.array(data.draw(st.lists(st.floats(-0.3, 0.3), min_size=9, max_size=9)))
            cov = root.reshape(3, 3) @ root.reshape(3, 3).T
            pose = fusion.pose + data.draw(
                st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-0.5, 0.5))
            )
            fusion.correct(PoseFix(stamp, pose, cov))
        p = fusion.covariance
        np.testing.assert_array_equal(p, p.T)
        assert np.linalg.eigvalsh(p)[0] >= -1e-12 * max(1.0, float(np.abs(p).max()))
        assert np.all(np.abs(fusion.pose[2]) <= math.pi)


def moving(settings_: FusionSettings | None = None, n: int = 50) -> OdometryFusion:
    fusion = OdometryFusion(settings_)
    fusion.reset([0.0, 0.0, 0.0], 0.0, np.diag([1e-4, 1e-4, 1e-5]))
    for k in range(1, n + 1):
        fusion.predict(k * 0.01, [0.5, 0.0, 0.0])
    return fusion


def test_a_jump_is_reported_and_not_applied() -> None:
    fusion = moving()
    before, cov = fusion.pose, fusion.covariance
    result = fusion.correct(PoseFix(0.45, [0.225 + 2.0, 0.0, 0.0], SMALL))
    assert result.outcome is FixOutcome.JUMP
    assert result.distance_m == pytest.approx(2.0)
    assert result.mahalanobis > 5.0
    np.testing.assert_array_equal(fusion.pose, before)
    np.testing.assert_array_equal(fusion.covariance, cov)
    assert fusion.jumps == 1 and fusion.accepted == 0
    # the same heading jump
    assert fusion.correct(PoseFix(0.45, [0.225, 0.0, 1.0], SMALL)).outcome is FixOutcome.JUMP
    assert fusion.jumps == 2


def test_the_jump_gate_needs_both_the_sigma_and_the_distance() -> None:
    # far in metres but within the covariance: accepted
    fusion = moving()
    wide = PoseFix(0.45, [0.225 + 0.8, 0.0, 0.0], np.eye(3))
    assert fusion.correct(wide).outcome is FixOutcome.ACCEPTED
    # many sigma off but within max_jump_m: accepted (a small correction of a tight fix)
    fusion = moving()
    near = PoseFix(0.45, [0.225 + 0.3, 0.0, 0.0], SMALL)
    result = fusion.correct(near)
    assert result.outcome is FixOutcome.ACCEPTED and result.mahalanobis > 5.0
    assert fusion.pose[0] == pytest.approx(0.25 + 0.3, abs=0.01)


def test_stale_fixes_are_counted_and_ignored() -> None:
    fusion = moving(FusionSettings(history_s=0.2))
    before = fusion.pose
    result = fusion.correct(PoseFix(0.25, [0.125, 0.0, 0.0], SMALL))  # beyond history_s
    assert result.outcome is FixOutcome.STALE and math.isnan(result.distance_m)
    assert fusion.correct(PoseFix(-1.0, [0.0, 0.0, 0.0], SMALL)).outcome is FixOutcome.STALE
    assert fusion.correct(PoseFix(0.45, [0.226, 0.0, 0.0], SMALL)).outcome is FixOutcome.ACCEPTED
    after = fusion.pose
    assert not np.array_equal(after, before)
    # older than the last accepted fix
    assert fusion.correct(PoseFix(0.44, [0.22, 0.0, 0.0], SMALL)).outcome is FixOutcome.STALE
    np.testing.assert_array_equal(fusion.pose, after)
    assert fusion.counts == {"accepted": 1, "stale": 3, "jumps": 0, "invalid": 0}


def test_the_ring_buffer_bounds_the_history() -> None:
    fusion = moving(FusionSettings(history_capacity=8, history_s=10.0), n=20)
    # entries kept: times 0.13 .. 0.20
    assert fusion.correct(PoseFix(0.125, [0.06, 0.0, 0.0], SMALL)).outcome is FixOutcome.STALE
    assert fusion.correct(PoseFix(0.13, [0.065, 0.0, 0.0], SMALL)).outcome is FixOutcome.ACCEPTED
    np.testing.assert_allclose(fusion.pose, [0.1, 0.0, 0.0], atol=1e-9)


def test_invalid_fixes() -> None:
    fusion = moving()
    assert fusion.correct(PoseFix(1.5, [0.25, 0.0, 0.0], SMALL)).outcome is FixOutcome.INVALID
    exact = OdometryFusion()
    exact.reset([0.0, 0.0, 0.0], 0.0)  # exact pose, no motion: a zero covariance
    result = exact.correct(PoseFix(0.0, [0.01, 0.0, 0.0], np.zeros((3, 3))))
    assert result.outcome is FixOutcome.INVALID
    assert fusion.invalid == 1 and exact.invalid == 1


def test_a_fix_after_the_newest_odometry_is_applied_at_the_newest_time() -> None:
    fusion = moving()
    result = fusion.correct(PoseFix(0.6, [0.3, 0.0, 0.0], SMALL))
    assert result.outcome is FixOutcome.ACCEPTED
    assert result.applied_s == fusion.t_s == pytest.approx(0.5)
    np.testing.assert_allclose(fusion.pose, [0.3, 0.0, 0.0], atol=1e-3)
    # and it is the last accepted fix: an older one is stale
    assert fusion.correct(PoseFix(0.55, [0.3, 0.0, 0.0], SMALL)).outcome is FixOutcome.STALE


def test_yaw_wraps_across_pi() -> None:
    fusion = OdometryFusion()
    fusion.reset([0.0, 0.0, 3.1], 0.0, np.diag([1e-4, 1e-4, 1e-2]))
    for k in range(1, 11):
        pose = fusion.predict(k * 0.01, [0.0, 0.0, 1.0])  # turns through +π
        assert -math.pi < pose[2] <= math.pi
    assert fusion.pose[2] == pytest.approx(wrap_angle(3.2), abs=1e-12)
    result = fusion.correct(PoseFix(0.1, [0.0, 0.0, -3.0], np.diag([1e-4, 1e-4, 1e-2])))
    assert result.outcome is FixOutcome.ACCEPTED
    assert result.innovation[2] == pytest.approx(wrap_angle(-3.0 - 3.2), abs=1e-12)
    assert abs(result.innovation[2]) < 0.1
    # halfway between 3.2 and 2π - 3.0 = 3.283, not towards zero
    assert fusion.pose[2] == pytest.approx(wrap_angle(3.2 + 0.5 * result.innovation[2]), abs=0.01)


def test_the_noise_model_is_per_metre_whatever_the_step() -> None:
    s = FusionSettings(odom_xy_std_per_m=0.1, odom_yaw_std_per_rad=0.0, odom_yaw_std_per_m=0.0)
    for steps in (1, 7, 100):
        fusion = OdometryFusion(s)
        fusion.reset([0.0, 0.0, 0.0], 0.0)
        for k in range(1, steps + 1):
            fusion.predict(k / steps, [1.0, 0.0, 0.0])
        np.testing.assert_allclose(np.diag(fusion.covariance), [0.01, 0.01, 0.0], atol=1e-15)


def test_the_residual_inflates_the_position_noise() -> None:
    s = FusionSettings(odom_xy_std_per_m=0.0, odom_yaw_std_per_rad=0.0, odom_yaw_std_per_m=0.0)
    fusion = OdometryFusion(s)
    fusion.reset([0.0, 0.0, 0.0], 0.0)
    fusion.predict(1.0, [0.0, 0.0, 0.0], residual_m_s=0.2)
    np.testing.assert_allclose(np.diag(fusion.covariance), [0.04, 0.04, 0.0], atol=1e-15)


def test_reseed_takes_the_fix_and_reapplies_the_motion_since() -> None:
    fusion = OdometryFusion()
    fusion.reseed(PoseFix(2.0, [1.0, 2.0, math.pi / 2], SMALL))
    assert fusion.t_s == 2.0 and fusion.last_fix_s == 2.0
    np.testing.assert_allclose(fusion.covariance, SMALL)
    for k in range(1, 11):
        fusion.predict(2.0 + k * 0.01, [1.0, 0.0, 0.0])
    fusion.reseed(PoseFix(2.05, [5.0, 5.0, 0.0], SMALL))
    np.testing.assert_allclose(fusion.pose, [5.05, 5.0, 0.0], atol=1e-12)
    assert fusion.correct(PoseFix(2.04, [5.0, 5.0, 0.0], SMALL)).outcome is FixOutcome.STALE


def test_results_and_fixes_are_copies() -> None:
    raw = np.array([1.0, 2.0, 7.0])
    cov = np.eye(3) * 0.01
    fix = PoseFix(0.0, raw, cov)
    raw[0] = 99.0
    cov[0, 0] = 99.0
    assert fix.pose[0] == 1.0 and fix.covariance[0, 0] == 0.01
    assert fix.pose[2] == pytest.approx(wrap_angle(7.0))
    with pytest.raises(ValueError):
        fix.pose[0] = 3.0
    fusion = OdometryFusion()
    fusion.reseed(fix)
    out = fusion.predict(0.1, np.array([0.1, 0.0, 0.0]))
    out[0] = 99.0
    fusion.pose[0] = 99.0
    fusion.covariance[0, 0] = 99.0
    assert fusion.pose[0] != 99.0 and fusion.covariance[0, 0] != 99.0


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"jump_sigma": 0.0}, "jump_sigma"),
        ({"history_s": -1.0}, "history_s"),
        ({"odom_xy_std_per_m": math.nan}, "odom_xy_std_per_m"),
        ({"residual_gain": -0.1}, "residual_gain"),
        ({"max_jump_m": 0.0}, "max_jump_m"),
        ({"history_capacity": 1}, "history_capacity"),
        ({"history_capacity": 2.5}, "history_capacity"),
    ],
)
def test_settings_name_the_bad_field(kwargs: dict[str, float], field: str) -> None:
    with pytest.raises(ConfigurationError, match=field):
        FusionSettings(**kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("stamp", "pose", "cov", "field"),
    [
        (math.nan, [0, 0, 0], SMALL, "stamp_s"),
        (True, [0, 0, 0], SMALL, "stamp_s"),
        (0.0, [0, 0], SMALL, "pose"),
        (0.0, [0, math.inf, 0], SMALL, "pose"),
        (0.0, [0, 0, 0], np.eye(2), "covariance"),
        (0.0, [0, 0, 0], [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]], "symmetric"),
        (0.0, [0, 0, 0], np.diag([1.0, -0.1, 1.0]), "semidefinite"),
        (0.0, [0, 0, 0], np.full((3, 3), math.nan), "covariance"),
    ],
)
def test_fixes_name_the_bad_field(stamp: float, pose: list, cov: object, field: str) -> None:
    with pytest.raises(ConfigurationError, match=field):
        PoseFix(stamp, pose, cov)  # type: ignore[arg-type]


def test_bad_calls_name_the_argument() -> None:
    fusion = OdometryFusion()
    with pytest.raises(ConfigurationError, match="reset"):
        fusion.predict(0.0, [0, 0, 0])
    with pytest.raises(ConfigurationError, match="reset"):
        fusion.correct(PoseFix(0.0, [0, 0, 0], SMALL))
    with pytest.raises(ConfigurationError, match="pose"):
        fusion.reset([0, 0], 0.0)
    with pytest.raises(ConfigurationError, match="t_s"):
        fusion.reset([0, 0, 0], math.nan)
    fusion.reset([0, 0, 0], 1.0)
    with pytest.raises(ConfigurationError, match="t_s"):
        fusion.predict(0.5, [0, 0, 0])
    with pytest.raises(ConfigurationError, match="velocity"):
        fusion.predict(1.5, [0, math.nan, 0])
    with pytest.raises(ConfigurationError, match="velocity"):
        fusion.predict(1.5, [0, 0])
    with pytest.raises(ConfigurationError, match="residual_m_s"):
        fusion.predict(1.5, [0, 0, 0], -1.0)
    with pytest.raises(ConfigurationError, match="settings"):
        OdometryFusion({"jump_sigma": 3.0})  # type: ignore[arg-type]
    assert fusion.t_s == 1.0  # nothing was taken


def test_check_covariance_tolerates_rounding_only() -> None:
    almost = np.eye(3)
    almost[0, 1] += 1e-12
    out = check_covariance(almost, "c")
    np.testing.assert_array_equal(out, out.T)
    check_covariance(np.diag([1.0, -1e-12, 1.0]), "c")


def test_the_estimate_is_the_map_to_odom_transform_of_the_odometry_frame() -> None:
    f = OdometryFusion()
    start = np.array([1.0, -2.0, 0.7])
    f.reset(start, 0.0)
    assert np.allclose(f.odom_pose, 0.0) and np.allclose(f.map_to_odom, start)
    for k in range(1, 101):
        f.predict(0.01 * k, [0.4, 0.1, 0.8])
    odom_before = f.odom_pose
    assert np.allclose(compose_pose(f.map_to_odom, odom_before), f.pose)
    f.correct(PoseFix(1.0, f.pose + np.array([0.05, -0.03, 0.02]), np.eye(3) * 1e-4))
    # a fix moves map -> odom, never the odometry frame's pose
    assert np.array_equal(f.odom_pose, odom_before)
    assert not np.allclose(f.map_to_odom, start)
    assert np.allclose(compose_pose(f.map_to_odom, f.odom_pose), f.pose)
