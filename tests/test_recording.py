import math
import time

import numpy as np
import pytest
import yaml

from mpc4wis.errors import ConfigurationError
from mpc4wis.io.recording import (
    ODOM_FRAMES,
    TOPICS,
    UNOBSERVED_VARIANCE,
    McapRecorder,
    map_to_odom,
    read_mcap,
)
from mpc4wis.sim.runner import run_closed_loop

#: Against the wall clock (loops, threads, processes): run apart from parallel tests.
pytestmark = pytest.mark.realtime

OFFICIAL = {t for t in TOPICS.values() if not t.startswith("mpc4wis_msgs/")}


@pytest.fixture(scope="module")
def short_run():
    return run_closed_loop("maze", "follow", "basic", seed=3, time_limit_s=12.0)


def _yaw(q) -> float:
    return 2 * math.atan2(q.z, q.w)


def _pose(p) -> np.ndarray:
    return np.array([p.position.x, p.position.y, _yaw(p.orientation)])


def _tf_pose(tf) -> np.ndarray:
    t = tf.transform
    return np.array([t.translation.x, t.translation.y, _yaw(t.rotation)])


def _stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def _read_bag(path):
    """Every message of a bag directory, deserialised with rosbags' own definitions."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(path) as reader:
        connections = {c.topic: c for c in reader.connections}
        for c in reader.connections:
            if c.msgtype not in OFFICIAL:  # our own type: its definition in the bag
                store.register(get_types_from_msg(c.msgdef.data, c.msgtype))
        messages = [
            (c.topic, t, store.deserialize_cdr(raw, c.msgtype)) for c, t, raw in reader.messages()
        ]
    return connections, messages


def test_run_round_trips_through_mcap(short_run, tmp_path) -> None:
    path = tmp_path / "run.mcap"
    counts = short_run.save_mcap(path)
    messages = list(read_mcap(path))
    topics = {m.topic for m in messages}
    n = len(short_run.log)
    assert counts["/ground_truth/odom"] == counts["/odom"] == counts["/tf"] == n
    assert counts["/tf_static"] == 1
    assert counts["/discontinuity_events"] == len(short_run.events)
    assert topics == {t for t, c in counts.items() if c > 0}
    truth = [m for m in messages if m.topic == "/ground_truth/odom"]
    stamps = np.array([m.log_time_ns for m in truth]) * 1e-9
    np.testing.assert_allclose(stamps, short_run.log.t_s, atol=1e-9)  # simulated: t = 0 start
    for m in messages:
        tf = m.topic.startswith("/tf")
        assert _stamp_ns((m.message.transforms[0] if tf else m.message).header) == m.log_time_ns
    last = truth[-1].message
    assert last.header.frame_id == "map" and last.child_frame_id == "base_link"
    assert last.pose.pose.position.x == pytest.approx(short_run.log.pose[-1, 0])
    yaw = _yaw(last.pose.pose.orientation)
    assert math.cos(yaw - short_run.log.pose[-1, 2]) == pytest.approx(1.0)
    cmd = next(m.message for m in messages if m.topic == "/cmd_vel")
    assert cmd.header.frame_id == "base_link" and hasattr(cmd.twist, "linear")
    joints = [m.message for m in messages if m.topic == "/joint_states"]
    assert len(joints[0].name) == 8 and joints[0].name[0] == "front_left_steer"
    drive = np.array([j.position[4:] for j in joints])
    speed = np.array([j.velocity[4:] for j in joints])
    # the drive angles integrate the speeds (trapezoid over the ticks)
    expected = np.sum(0.5 * (speed[1:] + speed[:-1]) * np.diff(short_run.log.t_s)[:, None], 0)
    np.testing.assert_allclose(drive[-1], expected, rtol=1e-9)
    assert np.all(np.abs(drive[-1]) > 1.0)
    steer_rate = np.array([j.velocity[:4] for j in joints])
    assert np.max(np.abs(steer_rate)) > 0.01


def test_odometry_frames_covariances_and_tf_line_up(short_run, tmp_path) -> None:
    path = tmp_path / "run.mcap"
    short_run.save_mcap(path)
    messages = list(read_mcap(path))
    odom = [m.message for m in messages if m.topic == "/odom"]
    est = [m.message for m in messages if m.topic == "/localization/odom"]
    tfs = [m.message for m in messages if m.topic == "/tf"]
    assert odom[0].header.frame_id == "odom" and odom[0].child_frame_id == "base_link"
    assert est[0].header.frame_id == "map"
    np.testing.assert_allclose(_pose(odom[0].pose.pose), 0.0, atol=1e-12)  # the odom origin
    cov = np.reshape(odom[-1].pose.covariance, (6, 6))
    assert np.all(np.diag(cov)[[2, 3, 4]] == UNOBSERVED_VARIANCE)
    assert np.all(np.diag(cov)[[0, 1, 5]] > 0) and np.all(np.diag(cov)[[0, 1, 5]] < 1)
    # the wheel odometry moved, and map -> odom -> base_link is the localisation estimate
    k = len(tfs) - 1
    frames = {(t.header.frame_id, t.child_frame_id): _tf_pose(t) for t in tfs[k].transforms}
    assert set(frames) == {("map", "odom"), ("odom", "base_link")}
    np.testing.assert_allclose(frames["odom", "base_link"], _pose(odom[k].pose.pose), atol=1e-9)
    assert np.hypot(*frames["odom", "base_link"][:2]) > 0.5
    c, s = math.cos(frames["map", "odom"][2]), math.sin(frames["map", "odom"][2])
    ox, oy, oyaw = frames["odom", "base_link"]
    xy = frames["map", "odom"][:2] + np.array([c * ox - s * oy, s * ox + c * oy])
    np.testing.assert_allclose(xy, _pose(est[k].pose.pose)[:2], atol=1e-9)
    assert math.cos(frames["map", "odom"][2] + oyaw - _pose(est[k].pose.pose)[2]) == (
        pytest.approx(1.0)
    )


def test_bag_directory_reads_with_rosbags(short_run, tmp_path) -> None:
    bag = tmp_path / "run"
    counts = short_run.save_mcap(bag, rate_hz=20.0)
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml", "run_0.mcap"]
    connections, messages = _read_bag(bag)
    assert {t: c.msgtype for t, c in connections.items()} == {
        t: TOPICS[t] for t, n in counts.items() if n > 0
    }
    assert len(messages) == sum(counts.values())
    qos = {t: c.ext.offered_qos_profiles[0] for t, c in connections.items()}
    assert qos["/tf_static"].durability.name == "TRANSIENT_LOCAL" and qos["/tf_static"].depth == 1
    assert qos["/joint_states"].reliability.name == "BEST_EFFORT"
    assert qos["/odom"].reliability.name == "RELIABLE" and qos["/odom"].depth == 10
    assert qos["/odom"].durability.name == "VOLATILE"
    static = next(m for topic, _, m in messages if topic == "/tf_static").transforms
    robot = short_run.robot
    assert [t.child_frame_id for t in static] == [f"{w}_steer_link" for w in robot.wheel_names]
    assert {t.header.frame_id for t in static} == {"base_link"}
    xy = [[t.transform.translation.x, t.transform.translation.y] for t in static]
    np.testing.assert_allclose(xy, robot.wheel_positions_m)
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap" and meta["message_count"] == len(messages)


def test_a_lone_mcap_file_follows_the_ros2_profile(short_run, tmp_path) -> None:
    from mcap.reader import make_reader

    path = tmp_path / "run.mcap"
    counts = short_run.save_mcap(path, rate_hz=10.0)
    with path.open("rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert header.profile == "ros2"
    assert {s.name for s in summary.schemas.values()} == {
        TOPICS[t] for t, n in counts.items() if n
    }
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    for channel in summary.channels.values():
        assert channel.message_encoding == "cdr"
        profiles = yaml.safe_load(channel.metadata["offered_qos_profiles"])
        assert profiles[0]["history"] == "keep_last"
        assert channel.metadata["topic_type_hash"].startswith("RIHS01_")
    bag = yaml.safe_load(metadata["rosbag2"]["serialized_metadata"])
    assert bag["relative_file_paths"] == ["run.mcap"]


def test_decimated_recording(short_run, tmp_path) -> None:
    counts = short_run.save_mcap(tmp_path / "slow.mcap", rate_hz=10.0)
    assert counts["/cmd_vel"] == pytest.approx(len(short_run.log) / 10, abs=2)
    with pytest.raises(ConfigurationError, match="rate_hz"):
        short_run.save_mcap(tmp_path / "bad.mcap", rate_hz=-1.0)


def test_recording_paths_are_checked(tmp_path) -> None:
    with pytest.raises(ConfigurationError, match=r"\.mcap"):
        McapRecorder(tmp_path / "run.bag", ["a", "b"])
    (tmp_path / "taken").mkdir()
    with pytest.raises(ConfigurationError, match="exists already"):
        McapRecorder(tmp_path / "taken", ["a", "b"])


def test_recorder_writes_events_with_their_fields(tmp_path) -> None:
    path = tmp_path / "ev.mcap"
    with McapRecorder(path, ["a", "b"], start_time_ns=5_000_000_000) as rec:
        rec.twist("/cmd_vel", 0.5, (0.1, 0.0, float("nan")))
        rec.event(1.25, (1,), (1, 1), (1, -1), (0.2, 0.0, 0.1), "basic")
    msgs = list(read_mcap(path))
    assert [m.topic for m in msgs] == ["/cmd_vel", "/discontinuity_events"]
    assert msgs[0].message.twist.angular.z == 0.0  # NaN is never written
    ev = msgs[1].message
    assert msgs[1].log_time_ns == 6_250_000_000 == _stamp_ns(ev.header)
    assert list(ev.to_branches) == [1, -1] and ev.cause == "basic"


def test_recorder_checks_its_input(tmp_path) -> None:
    with McapRecorder(tmp_path / "bad.mcap", ["a", "b"]) as rec:
        with pytest.raises(ConfigurationError, match="not a recording topic"):
            rec.twist("/cmd", 0.0, (0.0, 0.0, 0.0))
        with pytest.raises(ConfigurationError, match="carries no odometry"):
            rec.odometry("/cmd_vel", 0.0, (0, 0, 0), (0, 0, 0))
        with pytest.raises(ConfigurationError, match="pose_covariance"):
            rec.odometry("/odom", 0.0, (0, 0, 0), (0, 0, 0), pose_covariance=np.eye(2))
        with pytest.raises(ConfigurationError, match="speed_rad_s"):
            rec.joints(0.0, (0.0, 0.0), None, (1.0,))
        with pytest.raises(ConfigurationError, match="wheel_positions_m"):
            rec.static_wheel_frames(np.zeros((3, 2)))


def test_recorder_integrates_the_joints_it_is_not_given(tmp_path) -> None:
    path = tmp_path / "joints.mcap"
    cov = np.array([[0.04, 0.01, 0.0], [0.01, 0.09, 0.0], [0.0, 0.0, 0.01]])
    with McapRecorder(path, ["a", "b"]) as rec:
        rec.joints(0.0, (0.0, 0.1), None, (2.0, 0.0))
        rec.joints(0.5, (0.2, 0.1), None, (4.0, 0.0))
        rec.joints(1.0, (0.2, 0.1), (0.3, 0.0), (4.0, 0.0), drive_position_rad=(7.0, 1.0))
        rec.odometry("/localization/odom", 1.0, (1, 2, 0.5), (0, 0, 0), pose_covariance=cov)
    msgs = [m.message for m in read_mcap(path)]
    assert list(msgs[0].position) == [0.0, 0.1, 0.0, 0.0]
    np.testing.assert_allclose(msgs[1].position, [0.2, 0.1, 1.5, 0.0])  # (2 + 4) / 2 * 0.5
    np.testing.assert_allclose(msgs[1].velocity, [0.4, 0.0, 4.0, 0.0])  # 0.2 rad in 0.5 s
    np.testing.assert_allclose(msgs[2].position, [0.2, 0.1, 7.0, 1.0])
    np.testing.assert_allclose(msgs[2].velocity, [0.3, 0.0, 4.0, 0.0])
    full = np.reshape(msgs[3].pose.covariance, (6, 6))
    np.testing.assert_allclose(full[np.ix_([0, 1, 5], [0, 1, 5])], cov)
    np.testing.assert_allclose(np.diag(full)[2:5], UNOBSERVED_VARIANCE)
    assert full[0, 2] == 0.0


def test_map_to_odom_composes_into_the_estimate() -> None:
    est = np.array([[2.0, -1.0, 3.0], [0.5, 0.2, -0.4]])
    odom = np.array([[0.3, 0.7, -2.9], [-1.0, 0.0, 1.0]])
    tf = map_to_odom(est, odom)
    c, s = np.cos(tf[:, 2]), np.sin(tf[:, 2])
    x = tf[:, 0] + c * odom[:, 0] - s * odom[:, 1]
    y = tf[:, 1] + s * odom[:, 0] + c * odom[:, 1]
    np.testing.assert_allclose(np.stack([x, y], 1), est[:, :2], atol=1e-12)
    np.testing.assert_allclose(np.cos(tf[:, 2] + odom[:, 2] - est[:, 2]), 1.0)
    assert set(ODOM_FRAMES.values()) == {"odom", "map"}


def test_can_loop_records_wall_clock_rosbag(tmp_path) -> None:
    from mpc4wis.can.loop import run_virtual
    from mpc4wis.can.recording import LoopRecorder
    from mpc4wis.can.sources import ScriptedSource, Segment
    from mpc4wis.flip_manager import FlipManager
    from mpc4wis.model import Robot

    robot = Robot.paper()
    controller = FlipManager(robot)
    bag = tmp_path / "loop"
    before = time.time_ns()
    recorder = LoopRecorder(bag, robot, controller)
    source = ScriptedSource([Segment(0.6, vx=0.2), Segment(0.6, vx=-0.2, vy=0.15)])
    try:
        run = run_virtual(robot, source, flip_manager=controller, cycle_hook=recorder)
    finally:
        recorder.close()
    after = time.time_ns()
    counts = recorder.counts
    assert counts["/joint_states"] == counts["/odom"] >= run.report.stats.cycles - 1
    assert counts["/discontinuity_events"] == len(controller.events)
    assert counts["/tf_static"] == 1
    connections, messages = _read_bag(bag)
    assert {"/odom", "/localization/odom", "/tf", "/tf_static", "/cmd_vel"} <= set(connections)
    times = [t for topic, t, _ in messages if topic == "/joint_states"]
    assert times == sorted(times)
    assert before <= recorder.start_time_ns <= times[0] <= times[-1] <= after  # wall clock
    for topic, t, msg in messages:
        header = msg.transforms[0].header if topic.startswith("/tf") else msg.header
        assert _stamp_ns(header) == t
    joints = [m for topic, _, m in messages if topic == "/joint_states"]
    assert np.all(np.abs(joints[-1].position[4:]) > 0.1)  # the drives turned
    odom = [m for topic, _, m in messages if topic == "/odom"]
    # it moved (how far depends on the host: the script is timed from the loop's start,
    # and a slow arming eats into its first segment: 4-10 cm seen)
    assert (
        odom[-1].header.frame_id == "odom"
        and np.hypot(odom[-1].pose.pose.position.x, odom[-1].pose.pose.position.y) > 0.01
    )
    est = [m for topic, _, m in messages if topic == "/localization/odom"]
    assert est[-1].header.frame_id == "map"
    cov = np.reshape(est[-1].pose.covariance, (6, 6))
    assert cov[0, 0] > 0 and cov[2, 2] == UNOBSERVED_VARIANCE  # the fusion's, grown by motion
    tf = [m for topic, _, m in messages if topic == "/tf"][-1].transforms
    assert {(t.header.frame_id, t.child_frame_id) for t in tf} == {
        ("map", "odom"),
        ("odom", "base_link"),
    }
