import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mpc4wis.constraints import (
    DistanceField,
    HalfSpaces,
    RegionMap,
    constraint_matrix,
    distance_to_discontinuity,
    edge_directions,
    in_smooth_set,
    is_feasible,
    region_map,
    side_matrix,
    signature,
    smooth_set,
)
from mpc4wis.errors import ConfigurationError
from mpc4wis.model import Robot, contact_velocities, wheel_directions

PAPER = Robot.paper()
unit = st.floats(-1.0, 1.0, allow_nan=False)
velocities = arrays(np.float64, (3,), elements=unit)
branch_vectors = st.tuples(*[st.sampled_from([1, -1])] * 4)


def limited_robots() -> st.SearchStrategy[Robot]:
    return st.builds(
        lambda lf, lr, wl, wr, lo, hi: Robot.rectangular(lf, lr, wl, wr, -lo, hi),
        st.floats(0.1, 0.5),
        st.floats(0.1, 0.5),
        st.floats(0.1, 0.5),
        st.floats(0.1, 0.5),
        st.floats(95.0, 170.0),
        st.floats(95.0, 170.0),
    )


def paper_rows(delta_max: float, delta_min: float, lf=0.2, lr=0.2, wl=0.2, wr=0.2) -> np.ndarray:
    """Eq. (10) of the paper, typed in from the LaTeX."""
    tmax, tmin = math.tan(delta_max), math.tan(delta_min)
    return np.array(
        [
            [-tmax, 1, lf + wl * tmax],
            [-tmax, 1, -(lr - wl * tmax)],
            [-tmax, 1, -(lr + wr * tmax)],
            [-tmax, 1, lf - wr * tmax],
            [tmin, -1, -(lf + wl * tmin)],
            [tmin, -1, lr - wl * tmin],
            [tmin, -1, lr + wr * tmin],
            [tmin, -1, -(lf - wr * tmin)],
        ]
    )


@pytest.mark.parametrize("deg", [100.0, 120.0, 130.0, 150.0, 170.0])
@pytest.mark.parametrize("geometry", [(0.2, 0.2, 0.2, 0.2), (0.3, 0.25, 0.2, 0.15)])
def test_rows_are_positive_multiples_of_eq10(deg: float, geometry: tuple) -> None:
    robot = Robot.rectangular(*geometry, steer_min_deg=-deg, steer_max_deg=deg)
    b = constraint_matrix(robot)
    ref = paper_rows(math.radians(deg), -math.radians(deg), *geometry)
    for row, expected in zip(b, ref, strict=True):
        ratio = row / expected
        assert np.all(ratio > 0)
        np.testing.assert_allclose(ratio, ratio[0], rtol=1e-9)


def test_signature_bits() -> None:
    b = constraint_matrix(PAPER)
    v = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    np.testing.assert_array_equal(signature(b, v), [255, 0])
    bits = (b @ np.array([0.1, 0.4, 0.9])) > 0
    assert signature(b, np.array([0.1, 0.4, 0.9])) == sum(1 << j for j in range(8) if bits[j])


def test_paper_counts() -> None:
    rmap = RegionMap(PAPER)
    assert rmap.n_signatures == 46
    assert rmap.n_regions == 12
    assert rmap.region_of(np.array([1.0, 0.0, 0.0])) == 0
    assert rmap.region_of(np.array([-1.0, 0.0, 0.0])) == 1
    # Region 0 is the largest, region 1 the second largest (paper, section III-B).
    sizes = [rmap.solid_angle_fraction(r) for r in range(12)]
    assert sizes[0] == max(sizes) and sizes[1] == max(sizes[1:])
    # Region 1 is bounded by four half-planes: δ2, δ4 (one limit) and δ1, δ3 (the other).
    rows = rmap.bounding_rows(1)
    assert len(rows) == 4
    assert sorted(r % 4 for r in rows) == [0, 1, 2, 3]


def test_ninety_degrees_collapse_to_two_planes_and_four_regions() -> None:
    robot = Robot.rectangular(steer_min_deg=-90, steer_max_deg=90)
    b = constraint_matrix(robot)
    normals = b / np.linalg.norm(b, axis=1, keepdims=True)
    distinct = {tuple(np.round(n * np.sign(n[0]), 9)) for n in normals}
    assert len(distinct) == 2
    assert RegionMap(robot).n_regions == 4


@pytest.mark.parametrize("deg", [180.0, 200.0])
def test_full_range_has_no_discontinuity(deg: float) -> None:
    robot = Robot.rectangular(steer_min_deg=-deg, steer_max_deg=deg)
    assert not np.any(constraint_matrix(robot))
    assert RegionMap(robot).n_regions == 1
    assert np.all(np.isinf(distance_to_discontinuity(robot, np.ones((3, 3)))))


def test_other_limits_give_other_counts() -> None:
    counts = {
        deg: RegionMap(Robot.rectangular(steer_min_deg=-deg, steer_max_deg=deg)).n_regions
        for deg in (120.0, 150.0)
    }
    assert counts[120.0] == 12
    assert counts[150.0] != 12
    asym = Robot.rectangular(steer_min_deg=-100, steer_max_deg=160)
    assert RegionMap(asym).n_regions >= 2


def test_half_planes_hold_the_limit_rays() -> None:
    rng = np.random.default_rng(1)
    b, s = constraint_matrix(PAPER), side_matrix(PAPER)
    e = edge_directions(PAPER)
    np.testing.assert_allclose(
        contact_velocities(PAPER, e)[np.arange(4), np.arange(4)], 0.0, atol=1e-12
    )
    for j in range(8):
        wheel, limit = j % 4, (PAPER.steer_max_rad if j < 4 else PAPER.steer_min_rad)[j % 4]
        basis = np.linalg.svd(b[j][None])[2][1:]  # two vectors spanning plane j
        pts = rng.normal(size=(200, 2)) @ basis
        on_half = pts @ s[j] > 1e-9
        theta = wheel_directions(PAPER, pts[on_half])[:, wheel]
        np.testing.assert_allclose(np.cos(theta - limit), 1.0, atol=1e-9)


def _crosses_half_plane(robot: Robot, a: np.ndarray, c: np.ndarray) -> bool:
    """True when the segment a-c crosses some discontinuity half-plane."""
    b, s = constraint_matrix(robot), side_matrix(robot)
    pa, pc = b @ a, b @ c
    for j in np.flatnonzero(np.sign(pa) != np.sign(pc)):
        x = a + pa[j] / (pa[j] - pc[j]) * (c - a)
        if s[j] @ x > -1e-12:
            return True
    return False


@settings(max_examples=60, deadline=None)
@given(limited_robots(), velocities, velocities)
def test_region_changes_only_across_half_planes(
    robot: Robot, a: np.ndarray, c: np.ndarray
) -> None:
    # every half-plane meets at the origin (the apex of every cone): a segment through it,
    # or through its subnormal neighbourhood, has no region there to change
    d = c - a
    t = float(np.clip(-(a @ d) / (d @ d), 0.0, 1.0)) if d @ d > 0.0 else 0.0
    assume(float(np.linalg.norm(a + t * d)) > 1e-6)
    rmap = RegionMap(robot)
    path = a + np.linspace(0.0, 1.0, 400)[:, None] * (c - a)
    regions = rmap.region_of(path)
    for k in np.flatnonzero(np.diff(regions) != 0):
        assert _crosses_half_plane(robot, path[k], path[k + 1])


@settings(max_examples=60, deadline=None)
@given(limited_robots(), velocities)
def test_signatures_map_to_regions(robot: Robot, v: np.ndarray) -> None:
    rmap = RegionMap(robot)
    b = constraint_matrix(robot)
    assume(np.min(np.abs(b @ v)) > 1e-9)  # on a plane the signature is ambiguous
    sig = int(signature(b, v))
    assert sig in rmap.signatures
    assert rmap.region_of_signature(sig) == rmap.region_of(v)


def _brute_force_distance(robot: Robot, v: np.ndarray, rho: float) -> float:
    """Sample every half-plane densely (in the yaw-weighted metric) and take the nearest."""
    w = np.array([1.0, 1.0, rho])
    x = v * w
    b, s = constraint_matrix(robot) / w, side_matrix(robot) / w
    e = edge_directions(robot) * w
    best = math.inf
    for j in range(b.shape[0]):
        edge = e[j % robot.n_wheels] / np.linalg.norm(e[j % robot.n_wheels])
        normal = b[j] / np.linalg.norm(b[j])
        inward = np.cross(normal, edge)
        if s[j] @ inward < 0:
            inward = -inward
        alpha = np.linspace(-3, 3, 601)
        beta = np.linspace(0, 3, 301)
        pts = alpha[:, None, None] * edge + beta[None, :, None] * inward
        best = min(best, float(np.min(np.linalg.norm(pts - x, axis=-1))))
    return best


@settings(max_examples=25, deadline=None)
@given(velocities)
def test_exact_distance_agrees_with_brute_force(v: np.ndarray) -> None:
    rho = 0.5
    exact = float(distance_to_discontinuity(PAPER, v, "exact", yaw_weight_m=rho))
    brute = _brute_force_distance(PAPER, v, rho)
    assert exact <= brute + 1e-9
    assert brute - exact < 0.02


def test_exact_distance_is_zero_on_a_half_plane_and_positive_off_it() -> None:
    b, s = constraint_matrix(PAPER), side_matrix(PAPER)
    basis = np.linalg.svd(b[0][None])[2][1:]
    for p in basis:
        x = p if s[0] @ p > 0 else -p
        assert distance_to_discontinuity(PAPER, x) < 1e-12
    assert distance_to_discontinuity(PAPER, [0.5, 0.0, 0.0]) > 0.1


def test_paper_metric_by_hand() -> None:
    field = DistanceField(PAPER, "paper")
    b = constraint_matrix(PAPER)
    unit_rows = b / np.linalg.norm(b, axis=1, keepdims=True)
    # Region 0, ahead of both auxiliary planes vx - 0.2 wz = 0 and vx + 0.2 wz = 0.
    v = np.array([0.4, 0.1, 0.5])
    assert RegionMap(PAPER).region_of(v) == 0
    a = np.array([1.0, 0.0, -0.2]) / math.hypot(1.0, 0.2)  # nearest: |0.4 - 0.1| < |0.4 + 0.1|
    proj = v - (a @ v) * a
    expected = abs(a @ v) + np.min(np.abs(unit_rows @ proj))
    assert field.distance(v) == pytest.approx(expected)
    # A non-preferred region: the minimum over all eight planes (eq. 13).
    rmap = RegionMap(PAPER)
    w = rmap.sample_velocity(5)
    assert field.distance(w) == pytest.approx(np.min(np.abs(unit_rows @ w)))
    # Region 1: the four planes that bound it.
    u = np.array([-0.5, 0.05, 0.1])
    assert rmap.region_of(u) == 1
    rows = rmap.bounding_rows(1)
    assert field.distance(u) == pytest.approx(np.min(np.abs(unit_rows[rows] @ u)))


@settings(max_examples=40, deadline=None)
@given(branch_vectors)
def test_union_of_pieces_is_the_smooth_set(branches: tuple) -> None:
    rng = np.random.default_rng(abs(hash(branches)) % 2**32)
    v = rng.uniform(-1, 1, size=(4000, 3))
    pieces = smooth_set(PAPER, branches)
    assert all(isinstance(p, HalfSpaces) for p in pieces)
    union = np.any([p.contains(v) for p in pieces], axis=0)
    direct = in_smooth_set(PAPER, v, branches)
    np.testing.assert_array_equal(union, direct)


@settings(max_examples=40, deadline=None)
@given(limited_robots(), branch_vectors, velocities, st.floats(0.0, 0.01))
def test_moved_inside_meets_every_row_by_the_shortest_move_along_the_centre(
    robot: Robot, branches: tuple, v: np.ndarray, margin: float
) -> None:
    for piece in smooth_set(robot, branches):
        assume(piece.depth > 1e-6)
        moved = piece.moved_inside(v, margin)
        assert piece.margin_of(moved) >= margin - 1e-12
        # along the centre only, and no further than the row that binds needs
        t = float(np.dot(moved - v, piece.center))
        np.testing.assert_allclose(moved - v, t * piece.center, atol=1e-12)
        assert t >= 0.0
        if t > 1e-12:
            assert piece.margin_of(v + 0.999 * t * piece.center) < margin
        else:
            assert piece.margin_of(v) >= margin - 1e-12


def test_moved_inside_leaves_what_is_inside_and_is_vectorised() -> None:
    rng = np.random.default_rng(5)
    v = rng.uniform(-1, 1, size=(500, 3))
    piece = smooth_set(PAPER, (1, 1, 1, 1))[0]
    moved = piece.moved_inside(v)
    inside = piece.contains(v)
    assert inside.any() and not inside.all()
    np.testing.assert_array_equal(moved[inside], v[inside])
    assert piece.contains(moved, -1e-12).all()
    assert not np.shares_memory(moved, v)
    # a hair outside (a solver's tolerance) moves by at most that hair over the depth
    edge = v[~inside][0]
    near = edge * (1e-4 / -piece.margin_of(edge))  # (rows are linear: margin -1e-4)
    assert piece.margin_of(near) == pytest.approx(-1e-4)
    assert 0.0 < np.linalg.norm(piece.moved_inside(near) - near) <= 1e-4 / piece.depth + 1e-12


def test_moved_inside_of_a_cone_without_interior_changes_nothing() -> None:
    flat = HalfSpaces.from_rows([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    assert flat.depth == 0.0
    v = np.array([-0.2, 0.1, 0.3])
    np.testing.assert_array_equal(flat.moved_inside(v), v)


def test_smooth_set_matches_wheel_angles() -> None:
    rng = np.random.default_rng(3)
    v = rng.uniform(-1, 1, size=(3000, 3))
    theta = wheel_directions(PAPER, v)
    fwd_ok = np.all(np.abs(theta) <= PAPER.steer_max_rad, axis=-1)
    np.testing.assert_array_equal(in_smooth_set(PAPER, v, (1, 1, 1, 1)), fwd_ok)
    rev = np.angle(np.exp(1j * (theta - math.pi)))
    rev_ok = np.all(np.abs(rev) <= PAPER.steer_max_rad, axis=-1)
    np.testing.assert_array_equal(in_smooth_set(PAPER, v, (-1, -1, -1, -1)), rev_ok)


def test_region_zero_lies_in_the_forward_smooth_set() -> None:
    rng = np.random.default_rng(4)
    v = rng.uniform(-1, 1, size=(5000, 3))
    in_zero = region_map(PAPER).region_of(v) == 0
    assert np.all(in_smooth_set(PAPER, v[in_zero], (1, 1, 1, 1)))
    in_one = region_map(PAPER).region_of(v) == 1
    assert np.all(in_smooth_set(PAPER, v[in_one], (-1, -1, -1, -1)))


def test_narrow_range_feasibility() -> None:
    robot = Robot.rectangular(steer_min_deg=-60, steer_max_deg=60, allow_narrow_range=True)
    assert is_feasible(robot, [1.0, 0.0, 0.0])
    assert is_feasible(robot, [-1.0, 0.0, 0.0])
    assert not is_feasible(robot, [0.0, 1.0, 0.0])  # sideways needs 90 deg
    assert is_feasible(PAPER, np.random.default_rng(0).normal(size=(100, 3))).all()
    assert len(smooth_set(robot, (1, 1, 1, 1))) == 1


def test_bad_inputs() -> None:
    with pytest.raises(ConfigurationError, match="branches"):
        smooth_set(PAPER, (1, 0, 1, 1))
    with pytest.raises(ConfigurationError, match="metric"):
        DistanceField(PAPER, "manhattan")
    with pytest.raises(ConfigurationError, match="signature"):
        RegionMap(PAPER).region_of_signature(1 << 7)
    with pytest.raises(ConfigurationError, match="shape"):
        signature(constraint_matrix(PAPER), np.zeros(2))


def test_region_of_on_a_plane_and_at_rest() -> None:
    rmap = RegionMap(PAPER)
    assert rmap.region_of(np.zeros(3)) == 0
    assert rmap.region_of(np.zeros((2, 5, 3))).shape == (2, 5)


def test_sampled_signatures_all_occur_in_the_map() -> None:
    v = np.random.default_rng(5).normal(size=(200_000, 3))
    sampled = set(signature(constraint_matrix(PAPER), v).tolist())
    known = set(RegionMap(PAPER).signatures.tolist())
    assert sampled <= known
    assert len(sampled) >= 40
