"""Conversions between our arrays and ROS 2 messages (pure; no DDS)."""

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from mpc4wis.errors import ConfigurationError
from mpc4wis.planning.costmap import OccupancyGrid
from mpc4wis.ros2 import convert as c
from mpc4wis.ros2 import messages as m
from mpc4wis.ros2.definitions import typestore

finite = st.floats(-1e6, 1e6, allow_nan=False)
angles = st.floats(-20.0, 20.0, allow_nan=False)


def _angle_diff(a: float, b: float) -> float:
    return abs(math.remainder(a - b, math.tau))


def _cov3(draw: Any) -> np.ndarray:
    a = draw(hnp.arrays(np.float64, (3, 3), elements=st.floats(-10.0, 10.0)))
    return a @ a.T


covariances = st.composite(_cov3)()


# -- time ------------------------------------------------------------------------------------
@given(st.floats(-2e9, 2e9, allow_nan=False))
def test_stamp_round_trip(t: float) -> None:
    time = c.stamp(t)
    assert 0 <= time.nanosec < 1_000_000_000
    assert abs(c.seconds(time) - t) <= 5e-10 + 1e-15 * abs(t) * 1e6


def test_stamp_examples_and_errors() -> None:
    assert c.stamp(12.5) == m.Time(12, 500_000_000)
    assert c.stamp(-0.25) == m.Time(-1, 750_000_000)
    assert c.stamp(0.9999999999) == m.Time(1, 0)
    with pytest.raises(ConfigurationError, match="t_s: must be a finite number"):
        c.stamp(math.nan)
    with pytest.raises(ConfigurationError, match=r"t_s: .* outside builtin_interfaces/Time"):
        c.stamp(3e9)


# -- rotations -------------------------------------------------------------------------------
@given(angles)
def test_yaw_quaternion_round_trip(yaw: float) -> None:
    q = c.quaternion_from_yaw(yaw)
    assert math.isclose(q.x**2 + q.y**2 + q.z**2 + q.w**2, 1.0, rel_tol=1e-12)
    assert q.x == 0.0 and q.y == 0.0 and q.w >= 0.0
    assert _angle_diff(c.yaw_from_quaternion(q), yaw) < 1e-9


@given(angles, st.floats(1e-3, 1e3))
def test_yaw_of_an_unnormalised_quaternion(yaw: float, scale: float) -> None:
    q = c.quaternion_from_yaw(yaw)
    scaled = m.Quaternion(0.0, 0.0, q.z * scale, q.w * scale)
    assert _angle_diff(c.yaw_from_quaternion(scaled), yaw) < 1e-6


def test_zero_quaternion_is_refused() -> None:
    with pytest.raises(ConfigurationError, match="orientation: a zero quaternion"):
        c.yaw_from_quaternion(m.Quaternion(0.0, 0.0, 0.0, 0.0))


# -- covariances -----------------------------------------------------------------------------
@given(covariances)
def test_covariance_block_placement(cov3: np.ndarray) -> None:
    c6 = np.array(c.covariance6(cov3)).reshape(6, 6)
    planar = [0, 1, 5]
    np.testing.assert_allclose(c6[np.ix_(planar, planar)], 0.5 * (cov3 + cov3.T), atol=1e-12)
    np.testing.assert_array_equal(np.diag(c6)[[2, 3, 4]], c.UNOBSERVED_VARIANCE)
    off = np.ones((6, 6), dtype=bool)
    off[np.ix_(planar, planar)] = False
    off[[2, 3, 4], [2, 3, 4]] = False
    assert np.all(c6[off] == 0.0)
    np.testing.assert_allclose(c.covariance3(c6.ravel()), 0.5 * (cov3 + cov3.T), atol=1e-12)


@given(finite, finite, angles, covariances, st.floats(0.0, 1e4))
def test_pose_fix_from_msg(x: float, y: float, yaw: float, cov3: np.ndarray, t: float) -> None:
    msg = m.PoseWithCovarianceStamped(
        m.Header(c.stamp(3.0), "map"),
        m.PoseWithCovariance(c.pose_stamped(3.0, x, y, yaw).pose, c.covariance6(cov3)),
    )
    fix = c.pose_fix_from_msg(msg, t)
    assert fix.stamp_s == t
    np.testing.assert_allclose(fix.pose[:2], [x, y])
    assert _angle_diff(float(fix.pose[2]), yaw) < 1e-9
    np.testing.assert_allclose(fix.covariance, 0.5 * (cov3 + cov3.T), atol=1e-9)


def test_bad_covariances() -> None:
    with pytest.raises(ConfigurationError, match=r"pose_cov3: expected a finite \(3, 3\)"):
        c.odometry(0.0, [0, 0, 0], [0, 0, 0], np.eye(2), np.eye(3))
    with pytest.raises(ConfigurationError, match="twist_cov3: must be symmetric"):
        c.odometry(0.0, [0, 0, 0], [0, 0, 0], np.eye(3), [[1, 2, 0], [0, 1, 0], [0, 0, 1]])
    with pytest.raises(ConfigurationError, match="covariance: expected ROS's 36 numbers"):
        c.covariance3([0.0] * 9)


# -- poses, twists, odometry -----------------------------------------------------------------
@given(finite, finite, angles)
def test_pose_stamped_round_trip(x: float, y: float, yaw: float) -> None:
    msg = c.pose_stamped(1.5, x, y, yaw, frame_id="odom")
    assert msg.header.frame_id == "odom" and msg.header.stamp == m.Time(1, 500_000_000)
    px, py, pyaw = c.pose_from_msg(msg)
    assert (px, py) == (x, y) and _angle_diff(pyaw, yaw) < 1e-9
    assert c.pose_from_msg(msg.pose)[:2] == (x, y)


@given(finite, finite, finite)
def test_twist_round_trip(vx: float, vy: float, wz: float) -> None:
    msg = c.twist_stamped(2.0, vx, vy, wz)
    assert msg.header.frame_id == "base_link"
    assert c.twist_from_msg(msg) == (vx, vy, wz) == c.twist_from_msg(msg.twist)


def test_odometry_fields() -> None:
    pose_cov = np.diag([0.01, 0.02, 0.03])
    twist_cov = np.diag([0.1, 0.2, 0.3])
    odom = c.odometry(4.0, [1.0, 2.0, math.pi / 2], [0.5, 0.1, -0.2], pose_cov, twist_cov)
    assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")
    assert c.pose_from_msg(odom.pose.pose) == pytest.approx((1.0, 2.0, math.pi / 2))
    assert c.twist_from_msg(odom.twist.twist) == (0.5, 0.1, -0.2)
    assert odom.pose.covariance[0] == 0.01 and odom.pose.covariance[35] == 0.03
    assert odom.twist.covariance[7] == 0.2 and odom.twist.covariance[14] == 1e6
    theirs: Any = typestore().deserialize_cdr(odom.serialize(), "nav_msgs/msg/Odometry")
    assert theirs.pose.covariance[35] == 0.03


def test_bad_pose_and_velocity() -> None:
    with pytest.raises(ConfigurationError, match=r"pose: expected finite \(x, y, yaw\)"):
        c.odometry(0.0, [0, 0], [0, 0, 0], np.eye(3), np.eye(3))
    with pytest.raises(ConfigurationError, match=r"velocity: expected finite \(vx, vy, wz\)"):
        c.twist_stamped(0.0, math.inf, 0.0, 0.0)
    with pytest.raises(ConfigurationError, match="frame_id: expected a string"):
        c.pose_stamped(0.0, 0.0, 0.0, 0.0, frame_id=None)  # type: ignore[arg-type]


def test_transform_stamped() -> None:
    tf = c.transform_stamped("odom", "base_link", 1.0, 3.0, -1.0, 0.5)
    assert (tf.header.frame_id, tf.child_frame_id) == ("odom", "base_link")
    assert (tf.transform.translation.x, tf.transform.translation.y) == (3.0, -1.0)
    assert c.yaw_from_quaternion(tf.transform.rotation) == pytest.approx(0.5)
    with pytest.raises(ConfigurationError, match="child: expected a frame name"):
        c.transform_stamped("odom", "", 1.0, 0.0, 0.0, 0.0)


def test_joint_state() -> None:
    names = ["fl_steer", "fr_steer"]
    js = c.joint_state(1.0, names, np.array([0.1, -0.2]), (1.0, 2.0))
    assert js.name == names and js.position == [0.1, -0.2] and js.velocity == [1.0, 2.0]
    assert js.effort == []
    with pytest.raises(ConfigurationError, match=r"positions, velocities: expected one of each"):
        c.joint_state(1.0, names, [0.1], [1.0, 2.0])


@given(hnp.arrays(np.float64, st.tuples(st.integers(0, 20), st.just(3)), elements=finite))
def test_path_round_trip(poses: np.ndarray) -> None:
    msg = c.path_msg(5.0, poses)
    assert len(msg.poses) == len(poses)
    np.testing.assert_array_equal(c.path_to_xy(msg), poses[:, :2].reshape(-1, 2))
    assert c.path_to_xy(msg).shape == (len(poses), 2)


# -- occupancy grids -------------------------------------------------------------------------
resolutions = st.integers(1, 100_000).map(lambda k: k / 10_000)


@given(
    hnp.arrays(np.bool_, st.tuples(st.integers(2, 30), st.integers(2, 30))),
    resolutions,
    st.tuples(finite, finite),
)
def test_occupancy_grid_round_trip(
    occupied: np.ndarray, resolution: float, origin: tuple[float, float]
) -> None:
    grid = OccupancyGrid(occupied, resolution, np.array(origin))
    msg = c.occupancy_grid_to_msg(grid, 7.0)
    assert (msg.info.width, msg.info.height) == (occupied.shape[1], occupied.shape[0])
    assert set(msg.data) <= {0, 100}
    back = c.occupancy_grid_from_msg(msg)
    np.testing.assert_array_equal(back.occupied, occupied)
    assert back.resolution_m == resolution
    np.testing.assert_array_equal(back.origin_m, origin)


def test_occupancy_grid_layout_is_rows_of_x_from_the_bottom() -> None:
    occupied = np.zeros((3, 4), dtype=bool)
    occupied[0, 3] = True  # bottom row, rightmost column
    grid = OccupancyGrid(occupied, 0.5, np.array([-1.0, 2.0]))
    msg = c.occupancy_grid_to_msg(grid, 0.0)
    assert msg.data.index(100) == 3  # first row of data is the bottom row (y index 0)
    # the occupied cell's centre, via our grid and via the ROS layout
    x = msg.info.origin.position.x + (3 + 0.5) * msg.info.resolution
    y = msg.info.origin.position.y + (0 + 0.5) * msg.info.resolution
    assert grid.occupied_at([x, y])
    theirs: Any = typestore().deserialize_cdr(msg.serialize(), "nav_msgs/msg/OccupancyGrid")
    assert theirs.data.dtype == np.int8 and theirs.data[3] == 100 and theirs.info.width == 4


def test_occupancy_values_unknown_and_thresholds() -> None:
    info = m.MapMetaData(resolution=0.05, width=5, height=2)
    msg = m.OccupancyGrid(info=info, data=[0, 19, 20, 100, -1, 0, 0, 0, 0, 0])
    grid = c.occupancy_grid_from_msg(msg)
    assert grid.occupied[0].tolist() == [False, False, True, True, True]
    assert grid.resolution_m == 0.05
    assert c.occupancy_grid_from_msg(msg, free_below=21).occupied[0, 2] == np.False_


def test_bad_occupancy_grids() -> None:
    info = m.MapMetaData(resolution=0.05, width=3, height=2)
    with pytest.raises(
        ConfigurationError, match=r"data: an occupancy grid of 3 x 2 cells needs 6"
    ):
        c.occupancy_grid_from_msg(m.OccupancyGrid(info=info, data=[0] * 5))
    rotated = m.MapMetaData(
        resolution=0.05, width=3, height=2, origin=m.Pose(orientation=c.quaternion_from_yaw(0.3))
    )
    with pytest.raises(ConfigurationError, match=r"info.origin.orientation: a rotated"):
        c.occupancy_grid_from_msg(m.OccupancyGrid(info=rotated, data=[0] * 6))
    with pytest.raises(ConfigurationError, match="free_below: expected an integer occupancy"):
        c.occupancy_grid_from_msg(m.OccupancyGrid(info=info, data=[0] * 6), free_below=0)


# -- diagnostics and events ------------------------------------------------------------------
def test_diagnostic_array() -> None:
    arr = c.diagnostic_array(
        3.0,
        [
            c.Diagnostic("mpc4wis: solver", m.DiagnosticStatus.OK, "ok", values={"ms": "1.2"}),
            c.Diagnostic("mpc4wis: can", m.DiagnosticStatus.ERROR, "bus off", "can0"),
        ],
    )
    assert [s.level for s in arr.status] == [0, 2]
    assert arr.status[0].values == [m.KeyValue("ms", "1.2")]
    assert arr.status[1].hardware_id == "can0"
    theirs: Any = typestore().deserialize_cdr(
        arr.serialize(), "diagnostic_msgs/msg/DiagnosticArray"
    )
    assert theirs.status[1].message == "bus off"
    with pytest.raises(ConfigurationError, match=r"level: expected DiagnosticStatus.OK"):
        c.Diagnostic("x", 4)


def test_discontinuity_event() -> None:
    # wheels 0 and 3 flip; the branch vectors are the whole robot's (four wheels)
    ev = c.discontinuity_event(
        2.5, np.array([0, 3]), [1, 1, 1, -1], [-1, 1, 1, 1], (0.2, 0.0, 0.4), "steering limit"
    )
    assert ev.wheels == [0, 3] and ev.from_branches == [1, 1, 1, -1]
    assert ev.to_branches == [-1, 1, 1, 1]
    assert ev.velocity == m.Vector3(0.2, 0.0, 0.4) and ev.cause == "steering limit"
    assert ev.header.frame_id == "base_link"
    theirs: Any = typestore().deserialize_cdr(
        ev.serialize(), "mpc4wis_msgs/msg/DiscontinuityEvent"
    )
    assert theirs.from_branches.tolist() == [1, 1, 1, -1] and theirs.cause == "steering limit"
    with pytest.raises(ConfigurationError, match="from_branches, to_branches: expected one"):
        c.discontinuity_event(0.0, [0, 1], [1], [1, 1], (0, 0, 0), "x")
    with pytest.raises(ConfigurationError, match=r"the flipped wheels \[0, 5\]"):
        c.discontinuity_event(0.0, [0, 5], [1] * 4, [1] * 4, (0, 0, 0), "x")
    with pytest.raises(ConfigurationError, match=r"to_branches: values must lie in -128..127"):
        c.discontinuity_event(0.0, [0], [1], [200], (0, 0, 0), "x")
    with pytest.raises(ConfigurationError, match="wheels: expected a 1-D array of integers"):
        c.discontinuity_event(0.0, [0.5], [1], [1], (0, 0, 0), "x")
