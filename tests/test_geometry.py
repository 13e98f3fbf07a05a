"""Shared geometry: one angle wrap, one polyline, exact pose rollouts."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc4wis.errors import ConfigurationError
from mpc4wis.geometry import (
    Polyline,
    compose_pose,
    invert_pose,
    rollout,
    rollout_steps,
    step_pose,
    wrap_angle,
    wrap_angles,
)

angles = st.floats(-50.0, 50.0, allow_nan=False)


@given(angles)
def test_wrap_is_one_convention_for_scalars_and_arrays(a):
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)
    assert wrap_angles(np.array([a]))[0] == w


def test_wrap_keeps_pi_and_maps_minus_pi_to_it():
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    np.testing.assert_array_equal(
        wrap_angles([-math.pi, 0.0, 3 * math.pi]), [math.pi, 0.0, math.pi]
    )


poses = st.tuples(st.floats(-20.0, 20.0), st.floats(-20.0, 20.0), angles)


def same_pose(a, b, atol=1e-9):
    """Positions equal; yaws equal on the circle (a yaw near ±π may wrap either way)."""
    a, b = np.asarray(a), np.asarray(b)
    np.testing.assert_allclose(a[..., :2], b[..., :2], atol=atol)
    np.testing.assert_allclose(wrap_angles(a[..., 2] - b[..., 2]), 0.0, atol=atol)


@given(poses)
def test_a_pose_composed_with_its_inverse_is_the_identity(a):
    inverse = invert_pose(a)
    assert -math.pi < inverse[2] <= math.pi
    same_pose(compose_pose(a, inverse), np.zeros(3))
    same_pose(compose_pose(inverse, a), np.zeros(3))
    same_pose(invert_pose(inverse), [a[0], a[1], wrap_angle(a[2])])


@given(poses, poses, poses)
def test_pose_composition_is_associative(a, b, c):
    left = compose_pose(compose_pose(a, b), c)
    right = compose_pose(a, compose_pose(b, c))
    assert -math.pi < left[2] <= math.pi and -math.pi < right[2] <= math.pi
    same_pose(left, right, atol=1e-8)


@given(poses, poses)
def test_the_inverse_of_a_composition_reverses_it(a, b):
    same_pose(invert_pose(compose_pose(a, b)), compose_pose(invert_pose(b), invert_pose(a)))


def test_pose_composition_moves_a_child_frame_into_its_parent_and_broadcasts():
    odom_in_map = np.array([1.0, 2.0, math.pi / 2])
    np.testing.assert_allclose(compose_pose(odom_in_map, [1.0, 0.0, 0.0]), [1.0, 3.0, math.pi / 2])
    np.testing.assert_allclose(compose_pose([0.0, 0.0, 3.0], [0.0, 0.0, 0.5])[2], wrap_angle(3.5))
    many = np.array([[0.3, -0.2, 0.1], [2.0, 1.0, -2.5], [0.0, 0.0, math.pi]])
    together = compose_pose(odom_in_map, many)
    assert together.shape == (3, 3)
    for k in range(3):
        np.testing.assert_array_equal(together[k], compose_pose(odom_in_map, many[k]))
    np.testing.assert_allclose(compose_pose(many, invert_pose(many)), 0.0, atol=1e-12)


def test_pure_rotation_turns_in_place():
    poses = rollout([1.0, 2.0, 0.3], [[0.0, 0.0, 0.8]], [0.5, 1.0])
    np.testing.assert_allclose(poses[0, :, :2], [[1.0, 2.0], [1.0, 2.0]], atol=1e-12)
    np.testing.assert_allclose(poses[0, :, 2], [0.3 + 0.4, 0.3 + 0.8])


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, -2.0])
def test_lateral_velocity_moves_left(yaw):
    poses = rollout([0.0, 0.0, yaw], [[0.0, 0.25, 0.0]], [2.0])
    left = np.array([-math.sin(yaw), math.cos(yaw)])
    np.testing.assert_allclose(poses[0, 0, :2], 0.5 * left, atol=1e-12)


def test_arc_has_the_right_radius():
    v, w = 0.4, 0.8
    poses = rollout([0.0, 0.0, 0.0], [[v, 0.0, w]], np.linspace(0.1, 3.0, 30))
    centre = np.array([0.0, v / w])
    np.testing.assert_allclose(np.linalg.norm(poses[0, :, :2] - centre, axis=1), v / w)


@given(
    st.floats(-0.5, 0.5),
    st.floats(-0.5, 0.5),
    st.floats(-1.0, 1.0),
    st.floats(-math.pi, math.pi),
)
@settings(max_examples=40, deadline=None)
def test_rollout_matches_fine_numerical_integration(vx, vy, wz, yaw):
    t_end, n = 1.7, 4000
    dt = t_end / n
    pose = np.array([0.3, -0.2, yaw])
    for _ in range(n):  # midpoint rule
        mid = pose[2] + 0.5 * wz * dt
        pose = pose + dt * np.array(
            [vx * math.cos(mid) - vy * math.sin(mid), vx * math.sin(mid) + vy * math.cos(mid), wz]
        )
    exact = rollout([0.3, -0.2, yaw], [[vx, vy, wz]], [t_end])[0, 0]
    np.testing.assert_allclose(exact, pose, atol=1e-6)


def test_polyline_projection():
    path = Polyline([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]])
    dist, arc = path.project([[1.0, 0.5], [3.0, 1.0], [-1.0, 0.0], [2.0, 3.0]])
    np.testing.assert_allclose(dist, [0.5, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(arc, [1.0, 3.0, 0.0, 4.0])
    np.testing.assert_allclose(path.point_at(3.0), [2.0, 1.0])
    assert path.length_m == 4.0


@given(
    st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=2, max_size=12),
    st.lists(st.tuples(st.floats(-6, 6), st.floats(-6, 6)), min_size=1, max_size=20),
)
@settings(max_examples=60, deadline=None)
def test_projection_matches_brute_force(vertices, points):
    path = Polyline(vertices)
    p = np.asarray(vertices, dtype=float)
    q = np.asarray(points, dtype=float)
    a, d = p[:-1], p[1:] - p[:-1]
    len2 = np.maximum(np.sum(d * d, axis=1), 1e-18)
    t = np.clip(np.einsum("pkj,kj->pk", q[:, None] - a, d) / len2, 0, 1)
    foot = a + t[..., None] * d
    brute = np.min(np.linalg.norm(q[:, None] - foot, axis=-1), axis=1)
    dist, arc = path.project(q)
    np.testing.assert_allclose(dist, brute, atol=1e-5)
    assert np.all(arc >= -1e-12) and np.all(arc <= path.length_m + 1e-9)
    # The arc length names a foot point at that distance.
    feet = np.array([path.point_at(s) for s in arc])
    np.testing.assert_allclose(np.linalg.norm(q - feet, axis=1), dist, atol=1e-5)


@given(
    st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-1.0, 1.0)),
    st.floats(-math.pi, math.pi),
)
@settings(max_examples=40, deadline=None)
def test_steps_of_one_velocity_equal_one_constant_twist(v, yaw):
    start = np.array([1.0, 2.0, yaw])
    poses = rollout_steps(start, np.tile(v, (20, 1)), 0.05)
    assert poses.shape == (20, 3)
    once = rollout(start, [v], np.arange(1, 21) * 0.05)[0]
    np.testing.assert_allclose(poses, once, atol=1e-12)
    travelled = np.sum(np.hypot(*np.diff(np.vstack([start[:2], poses[:, :2]]), axis=0).T))
    # chords of an arc: a shade shorter than the arc itself
    assert travelled == pytest.approx(math.hypot(v[0], v[1]) * 1.0, rel=1e-3, abs=1e-9)


def test_steps_follow_changing_velocities():
    v = np.array([[0.5, 0.0, 0.0], [0.0, 0.0, math.pi], [0.5, 0.0, 0.0]])
    poses = rollout_steps([0.0, 0.0, 0.0], v, 1.0)
    np.testing.assert_allclose(poses[-1], [0.0, 0.0, math.pi], atol=1e-12)  # there and back
    np.testing.assert_allclose(
        step_pose([0.0, 0.0, 3.0], [0.0, 0.0, 1.0], 1.0)[2], 4.0 - 2 * math.pi
    )


def test_steps_of_their_own_lengths_chain_single_steps():
    v = np.array([[0.5, 0.1, 0.3], [0.2, -0.4, -1.0], [0.0, 0.3, 2.0]])
    dt = np.array([0.1, 0.25, 0.02])
    poses = rollout_steps([1.0, -2.0, 0.4], v, dt)
    pose = np.array([1.0, -2.0, 0.4])
    for k in range(3):
        pose = step_pose(pose, v[k], float(dt[k]))
        np.testing.assert_allclose(poses[k, :2], pose[:2], atol=1e-12)
    assert poses[-1, 2] == pytest.approx(0.4 + 0.03 - 0.25 + 0.04)


def test_polyline_keeps_repeated_points_and_handles_one_point():
    line = Polyline([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    assert line.points.shape == (5, 2) and line.length_m == pytest.approx(2.0)
    # a zero-length segment keeps its neighbour's heading (no spurious turn)
    np.testing.assert_allclose(line.headings, [0.0, 0.0, 0.0, math.pi / 2])
    dist, arc = line.project([[0.5, -0.5], [1.5, 0.5]])
    np.testing.assert_allclose(dist, [0.5, 0.5])
    np.testing.assert_allclose(arc, [0.5, 1.5])
    np.testing.assert_allclose(
        line.point_at([0.0, 1.0, 1.5, 9.0]), [[0, 0], [1, 0], [1, 0.5], [1, 1]]
    )
    assert line.segment_at(1.5) == 3 and line.segment_at(9.0) == 3
    dot = Polyline([[2.0, 3.0]])
    assert dot.length_m == 0.0
    dist, arc = dot.project([[2.0, 4.0]])
    np.testing.assert_allclose([dist[0], arc[0]], [1.0, 0.0])
    np.testing.assert_allclose(dot.point_at(5.0), [2.0, 3.0])
    with pytest.raises(ConfigurationError, match="finite"):
        Polyline([[0.0, math.nan]])
