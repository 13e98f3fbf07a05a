from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc4wis.errors import ConfigurationError
from mpc4wis.planning.costmap import Costmap, OccupancyGrid
from mpc4wis.planning.interfaces import CostmapLike
from mpc4wis.sim.world import LocalisationNoise


def single_block_grid(resolution_m: float = 0.05) -> OccupancyGrid:
    """A 10 m x 10 m free room with one 1 m x 1 m block centred at (5, 5)."""
    return OccupancyGrid.empty((0.0, 0.0, 10.0, 10.0), resolution_m).with_rectangles(
        [(4.5, 4.5, 5.5, 5.5)]
    )


def box_distance(xy: np.ndarray, box: tuple[float, float, float, float]) -> np.ndarray:
    """Exact distance from points to an axis-aligned box (0 inside)."""
    x0, y0, x1, y1 = box
    dx = np.maximum(np.maximum(x0 - xy[..., 0], 0.0), xy[..., 0] - x1)
    dy = np.maximum(np.maximum(y0 - xy[..., 1], 0.0), xy[..., 1] - y1)
    return np.hypot(dx, dy)


# -- occupancy grid ------------------------------------------------------------------------
def test_empty_grid_has_the_requested_extent_and_border() -> None:
    grid = OccupancyGrid.empty((-1.0, -2.0, 3.0, 2.0), 0.1, border_m=0.2)
    assert grid.shape == (40, 40)
    assert grid.bounds_m == pytest.approx((-1.0, -2.0, 3.0, 2.0))
    assert grid.occupied[0].all() and grid.occupied[-1].all()
    assert grid.occupied[:, 0].all() and grid.occupied[:, -1].all()
    assert not grid.occupied[5:-5, 5:-5].any()
    assert not grid.occupied.flags.writeable


def test_ascii_rows_put_the_first_row_on_top() -> None:
    grid = OccupancyGrid.from_rows(["#..", "..."], 1.0, origin_m=(10.0, 20.0))
    assert grid.shape == (2, 3)
    assert grid.occupied_at(np.array([10.5, 21.5]))  # top-left cell
    assert not grid.occupied_at(np.array([10.5, 20.5]))
    assert grid.occupied_at(np.array([100.0, 0.0]))  # outside counts as occupied


def test_cell_of_and_cell_centres_are_inverse() -> None:
    grid = single_block_grid()
    rows, cols = np.mgrid[0:200:7, 0:200:11]
    centres = grid.cell_centres_m(rows, cols)
    r2, c2 = grid.cell_of(centres)
    np.testing.assert_array_equal(r2, rows)
    np.testing.assert_array_equal(c2, cols)


def test_walls_and_circles_occupy_their_cells() -> None:
    grid = OccupancyGrid.empty((0.0, 0.0, 4.0, 4.0), 0.05)
    grid = grid.with_walls([(1.0, 0.0, 1.0, 3.0)], thickness_m=0.2).with_circles([(3.0, 3.0, 0.4)])
    assert grid.occupied_at(np.array([1.05, 1.5]))
    assert not grid.occupied_at(np.array([1.2, 1.5]))
    assert not grid.occupied_at(np.array([1.0, 3.3]))
    assert grid.occupied_at(np.array([3.2, 3.2]))
    assert not grid.occupied_at(np.array([3.35, 3.35]))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"occupied": np.zeros(5, dtype=bool), "resolution_m": 0.1},
        {"occupied": np.zeros((5, 5), dtype=bool), "resolution_m": 0.0},
        {"occupied": np.zeros((5, 5), dtype=bool), "resolution_m": float("nan")},
        {"occupied": np.zeros((5, 5), dtype=bool), "resolution_m": 0.1, "origin_m": [0.0]},
    ],
)
def test_bad_grids_are_refused(kwargs: dict[str, object]) -> None:
    with pytest.raises(ConfigurationError):
        OccupancyGrid(**kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "call",
    [
        lambda g: g.with_rectangles([(1.0, 1.0, 0.5, 2.0)]),
        lambda g: g.with_rectangles([(1.0, 1.0, 2.0)]),
        lambda g: g.with_circles([(1.0, 1.0, -0.5)]),
        lambda g: g.with_walls([(1.0, 1.0, 2.0)], 0.1),
        lambda g: OccupancyGrid.empty((0.0, 0.0, -1.0, 1.0)),
        lambda g: OccupancyGrid.from_rows(["##", "#"], 0.1),
    ],
)
def test_bad_shapes_name_the_field(call: object) -> None:
    grid = OccupancyGrid.empty((0.0, 0.0, 3.0, 3.0), 0.1)
    with pytest.raises(ConfigurationError, match=r"rectangles|circles|walls|bounds_m|rows"):
        call(grid)  # type: ignore[operator]


# -- costmap -------------------------------------------------------------------------------
def test_costmap_implements_the_protocol() -> None:
    assert isinstance(Costmap(single_block_grid()), CostmapLike)


@pytest.mark.parametrize("interpolation", ["nearest", "bilinear"])
def test_clearance_matches_the_exact_distance_to_the_block(interpolation: str) -> None:
    costmap = Costmap(single_block_grid(), interpolation=interpolation)  # type: ignore[arg-type]
    rng = np.random.default_rng(3)
    xy = rng.uniform(2.0, 8.0, size=(500, 2))
    to_edge = np.minimum(xy, 10.0 - xy).min(axis=-1)  # outside the map counts as occupied
    exact = np.minimum(box_distance(xy, (4.5, 4.5, 5.5, 5.5)), to_edge)
    got = costmap.clearance_at(xy)
    tol = 0.05 * math.sqrt(2.0) + 1e-9  # one cell
    np.testing.assert_array_less(np.abs(got - exact), tol)


def test_clearance_is_zero_on_obstacles_and_outside_the_map() -> None:
    costmap = Costmap(single_block_grid())
    pts = np.array([[5.0, 5.0], [-1.0, 5.0], [5.0, 10.5], [1e6, -1e6]])
    for mode in ("nearest", "bilinear"):
        np.testing.assert_array_equal(costmap.clearance_at(pts, mode), 0.0)  # type: ignore[arg-type]
        np.testing.assert_array_equal(costmap.cost_at(pts, mode), 1.0)  # type: ignore[arg-type]


def test_map_edge_counts_as_an_obstacle() -> None:
    costmap = Costmap(OccupancyGrid.empty((0.0, 0.0, 10.0, 10.0), 0.05))
    assert float(costmap.clearance_at(np.array([0.5, 5.0]))) == pytest.approx(0.5, abs=0.05)
    assert float(costmap.clearance_at(np.array([5.0, 5.0]))) == pytest.approx(5.0, abs=0.05)


def test_cost_is_lethal_inside_the_robot_radius_and_zero_beyond_inflation() -> None:
    costmap = Costmap(single_block_grid(), inflation_radius_m=0.8, robot_radius_m=0.3)
    d = np.linspace(0.0, 1.5, 301)
    xy = np.stack([5.5 + d, np.full_like(d, 5.0)], axis=-1)
    clearance = costmap.clearance_at(xy, "bilinear")
    cost = costmap.cost_at(xy, "bilinear")
    assert np.all((cost >= 0.0) & (cost <= 1.0))
    assert np.all(cost[clearance <= 0.3] == 1.0)
    assert np.all(cost[clearance >= 0.8] == 0.0)
    between = (clearance > 0.3) & (clearance < 0.8)
    assert between.sum() > 10
    assert np.all(cost[between] < 1.0) and np.all(cost[between] > 0.0)
    assert np.all(np.diff(cost) <= 1e-12)  # decreasing away from the obstacle


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(-3.0, 13.0), st.floats(-3.0, 13.0)), min_size=1, max_size=40))
def test_lookups_are_finite_bounded_and_never_mutate(points: list[tuple[float, float]]) -> None:
    costmap = Costmap(single_block_grid())
    xy = np.array(points)
    before = xy.copy()
    for mode in ("nearest", "bilinear"):
        c = costmap.clearance_at(xy, mode)  # type: ignore[arg-type]
        k = costmap.cost_at(xy, mode)  # type: ignore[arg-type]
        assert c.shape == (len(points),) and k.shape == (len(points),)
        assert np.all(np.isfinite(c)) and np.all(c >= 0.0)
        assert np.all((k >= 0.0) & (k <= 1.0))
    np.testing.assert_array_equal(xy, before)


def test_lookups_broadcast_over_leading_axes() -> None:
    costmap = Costmap(single_block_grid())
    xy = np.random.default_rng(0).uniform(0.0, 10.0, size=(7, 5, 17, 2))
    assert costmap.clearance_at(xy).shape == (7, 5, 17)
    assert costmap.cost_at(xy).shape == (7, 5, 17)
    flat = costmap.clearance_at(xy.reshape(-1, 2)).reshape(7, 5, 17)
    np.testing.assert_array_equal(costmap.clearance_at(xy), flat)


def test_nearest_and_bilinear_agree_within_a_cell() -> None:
    costmap = Costmap(single_block_grid())
    xy = np.random.default_rng(1).uniform(0.5, 9.5, size=(2000, 2))
    gap = np.abs(costmap.clearance_at(xy, "nearest") - costmap.clearance_at(xy, "bilinear"))
    assert gap.max() <= 0.05 * math.sqrt(2.0) + 1e-9


def test_collides_uses_the_footprint_radius() -> None:
    costmap = Costmap(single_block_grid())
    poses = np.array([[6.0, 5.0, 0.0], [6.4, 5.0, 1.0], [5.0, 5.0, 0.0], [-1.0, 0.0, 0.0]])
    np.testing.assert_array_equal(costmap.collides(poses, 0.3), [False, False, True, True])
    np.testing.assert_array_equal(costmap.collides(poses, 0.7), [True, False, True, True])
    assert costmap.collides(poses[:, :2], 0.7).shape == (4,)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"inflation_radius_m": 0.2, "robot_radius_m": 0.3},
        {"inflation_radius_m": -1.0},
        {"robot_radius_m": float("nan")},
        {"interpolation": "cubic"},
        {"cost_scaling_1_m": 0.0},
    ],
)
def test_bad_costmap_settings_are_refused(kwargs: dict[str, object]) -> None:
    with pytest.raises(ConfigurationError):
        Costmap(single_block_grid(), **kwargs)  # type: ignore[arg-type]


def test_bad_points_are_refused() -> None:
    costmap = Costmap(single_block_grid())
    with pytest.raises(ConfigurationError, match="xy_m"):
        costmap.clearance_at(np.zeros((4, 3)))
    with pytest.raises(ConfigurationError, match="pose_or_poses"):
        costmap.collides(np.zeros(4))


# -- localisation noise --------------------------------------------------------------------
def test_no_noise_reports_the_true_pose() -> None:
    noise = LocalisationNoise.none()
    rng = np.random.default_rng(0)
    pose = np.array([1.0, 2.0, 0.5])
    np.testing.assert_array_equal(noise.observe(pose, rng), pose)
    np.testing.assert_array_equal(noise.localiser(rng).observe(pose, 0.0), pose)


def test_white_noise_has_the_configured_spread_and_is_seeded() -> None:
    noise = LocalisationNoise(xy_std_m=0.02, yaw_std_rad=0.01)
    pose = np.array([1.0, -2.0, 3.1])
    a = np.array([noise.observe(pose, np.random.default_rng(5)) for _ in range(3)])
    np.testing.assert_array_equal(a[0], a[1])
    rng = np.random.default_rng(7)
    samples = np.array([noise.observe(pose, rng) for _ in range(4000)])
    err = samples - pose
    err[:, 2] = (err[:, 2] + math.pi) % (2 * math.pi) - math.pi  # wrapped near ±π
    assert np.std(err[:, 0]) == pytest.approx(0.02, rel=0.1)
    assert np.std(err[:, 2]) == pytest.approx(0.01, rel=0.1)
    assert np.all(np.abs(samples[:, 2]) <= math.pi)


def test_localiser_bias_varies_slowly() -> None:
    noise = LocalisationNoise(
        xy_std_m=0.0, yaw_std_rad=0.0, bias_xy_std_m=0.05, bias_time_constant_s=5.0
    )
    loc = noise.localiser(np.random.default_rng(11))
    pose = np.zeros(3)
    errors = np.array([loc.observe(pose, 0.01 * k)[0] for k in range(3000)])
    steps = np.diff(errors)
    assert np.std(errors) > 0.01  # it wanders over 30 s ...
    assert np.std(steps) < 0.2 * np.std(errors)  # ... but 10 ms apart it barely changes
    assert np.corrcoef(errors[:-1], errors[1:])[0, 1] > 0.99
    again = noise.localiser(np.random.default_rng(11))
    assert again.observe(pose, 0.0)[0] == errors[0]


def test_bad_noise_settings_are_refused() -> None:
    with pytest.raises(ConfigurationError, match="xy_std_m"):
        LocalisationNoise(xy_std_m=-1.0)
    with pytest.raises(ConfigurationError, match="true_pose"):
        LocalisationNoise().observe(np.zeros(2), np.random.default_rng(0))


def test_single_points_give_zero_dimensional_answers() -> None:
    costmap = Costmap(single_block_grid())
    for mode in ("nearest", "bilinear"):
        value = costmap.clearance_at(np.array([7.0, 5.0]), mode)  # type: ignore[arg-type]
        assert np.ndim(value) == 0 and float(value) == pytest.approx(1.5, abs=0.05)
    assert not bool(costmap.collides(np.array([7.0, 5.0, 0.0])))
