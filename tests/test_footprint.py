from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc4wis.errors import ConfigurationError
from mpc4wis.footprint import Footprint, convex_hull
from mpc4wis.model import Robot
from mpc4wis.sim.scenarios import load_scenario


class PointObstacle:
    """An exact distance field: one obstacle point at ``o``."""

    def __init__(self, o: tuple[float, float]) -> None:
        self.o = np.asarray(o, dtype=float)

    def clearance_at(self, xy, interpolation=None):
        xy = np.asarray(xy, dtype=float)
        return np.hypot(xy[..., 0] - self.o[0], xy[..., 1] - self.o[1])


def _segment_distance(p, a, b):
    t = np.clip(((p - a) @ (b - a)) / max((b - a) @ (b - a), 1e-24), 0.0, 1.0)
    return float(np.hypot(*(a + t * (b - a) - p)))


def _polygon_distance(p, hull):
    if len(hull) == 1:
        return float(np.hypot(*(p - hull[0])))
    closed = np.vstack([hull, hull[:1]])
    return min(_segment_distance(p, a, b) for a, b in itertools.pairwise(closed))


def _inside(p, hull):
    if len(hull) < 3:
        return False
    e = np.roll(hull, -1, axis=0) - hull
    cross = e[:, 0] * (p[1] - hull[:, 1]) - e[:, 1] * (p[0] - hull[:, 0])
    return bool(np.all(cross >= -1e-12))


points = st.lists(
    st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5)), min_size=1, max_size=8
).map(np.array)


@settings(max_examples=60, deadline=None)
@given(points)
def test_hull_holds_every_point_and_is_ccw(pts):
    hull = convex_hull(pts)
    assert all(any(np.allclose(v, p) for p in pts) for v in hull)
    if len(hull) >= 3:
        e = np.roll(hull, -1, axis=0) - hull
        area = 0.5 * np.sum(
            hull[:, 0] * np.roll(hull[:, 1], -1) - np.roll(hull[:, 0], -1) * hull[:, 1]
        )
        assert area > 0
        for p in pts:
            cross = e[:, 0] * (p[1] - hull[:, 1]) - e[:, 1] * (p[0] - hull[:, 0])
            assert np.all(cross >= -1e-9)


@settings(max_examples=60, deadline=None)
@given(
    points,
    st.floats(0.0, 0.2),
    st.tuples(st.floats(-2, 2), st.floats(-2, 2)),
    st.floats(-math.pi, math.pi),
)
def test_clearance_is_the_distance_to_the_rounded_polygon(pts, margin, obstacle, yaw):
    fp = Footprint.around(pts, margin)
    o = np.array(obstacle)
    # the obstacle in the body frame
    c, s = math.cos(yaw), math.sin(yaw)
    body = np.array([[c, s], [-s, c]]) @ o
    if _inside(body, fp.hull_m):
        return
    exact = _polygon_distance(body, fp.hull_m) - margin
    got = float(fp.clearance(PointObstacle(obstacle), np.array([0.0, 0.0, yaw])))
    assert exact - 1e-9 <= got <= exact + 0.5 * fp.spacing_m + 1e-9
    assert bool(fp.collides(PointObstacle(obstacle), np.array([[0.0, 0.0, yaw]]))[0]) == (got < 0)


def test_circle_is_centre_clearance_minus_radius():
    scenario = load_scenario("maze")
    poses = np.array([[1.25, 1.25, 0.3], [2.0, 1.0, -1.0], [0.0, 0.0, 0.0]])
    got = Footprint.circle(0.3).clearance(scenario.costmap, poses)
    want = scenario.costmap.clearance_at(poses[:, :2], "bilinear") - 0.3
    np.testing.assert_allclose(got, want)


def test_paper_robot_footprint_is_a_rounded_square():
    fp = Robot.paper().footprint
    assert fp.hull_m.shape == (4, 2)
    assert fp.inscribed_radius_m == pytest.approx(0.3)
    assert fp.circumscribed_radius_m == pytest.approx(0.2 * math.sqrt(2) + 0.1)
    outline = fp.outline_m()
    assert np.max(np.hypot(outline[:, 0], outline[:, 1])) == pytest.approx(
        fp.circumscribed_radius_m, abs=1e-3
    )


@pytest.mark.parametrize(
    ("pts", "n"),
    [([[0.0, 0.0]], 1), ([[0.2, 0.0], [-0.2, 0.0]], 2), ([[0, 0], [1, 0], [2, 0]], 2)],
)
def test_degenerate_hulls(pts, n):
    fp = Footprint.around(pts, 0.1)
    assert len(fp.hull_m) == n
    assert fp.inscribed_radius_m <= fp.circumscribed_radius_m


def test_robot_margin_in_the_file_round_trips(tmp_path):
    robot = Robot.rectangular(0.25, 0.25, 0.18, 0.18, name="wide", footprint_margin_m=0.12)
    path = tmp_path / "wide.toml"
    robot.to_toml(path)
    again = Robot.from_toml(path)
    assert again == robot and again.footprint_margin_m == 0.12
    assert again.digest == robot.digest != Robot.paper().digest


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: Footprint.circle(-1.0), "radius_m"),
        (lambda: Footprint.around([[0.0, math.nan]], 0.1), "points"),
        (lambda: Footprint.circle(0.3).clearance(PointObstacle((0, 0)), [1.0, 2.0]), "poses"),
        (lambda: Robot.rectangular(footprint_margin_m=-0.1), "footprint_margin_m"),
    ],
)
def test_bad_arguments_say_what(call, match):
    with pytest.raises(ConfigurationError, match=match):
        call()
