"""The ROS 2 bridge's parts without DDS: a fake participant hands messages in and out."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import pytest

from mpc4wis.errors import ConfigurationError
from mpc4wis.model import Robot
from mpc4wis.ros2 import convert
from mpc4wis.ros2 import messages as m
from mpc4wis.ros2.bridge import (
    BridgeSettings,
    CmdVelSource,
    LoopPublisher,
    Ros2PoseSource,
    WallClock,
)

#: Against the wall clock (loops, threads, processes): run apart from parallel tests.
pytestmark = pytest.mark.realtime


class Endpoint:
    def __init__(self, topic: str) -> None:
        self.topic = topic
        self.inbox: list[Any] = []
        self.sent: list[Any] = []

    def take(self) -> list[Any]:
        out, self.inbox = self.inbox, []
        return out

    def write(self, msg: Any) -> None:
        self.sent.append(msg)

    def close(self) -> None:
        pass


class FakeParticipant:
    def __init__(self) -> None:
        self.endpoints: dict[str, Endpoint] = {}

    def _get(self, topic: str) -> Endpoint:
        return self.endpoints.setdefault(topic, Endpoint(topic))

    def subscriber(self, topic: str, msg_type: Any, qos: str = "default") -> Endpoint:
        return self._get(topic)

    def publisher(self, topic: str, msg_type: Any, qos: str = "default") -> Endpoint:
        return self._get(topic)


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_the_newest_command_wins_and_the_dead_man_stops_the_robot() -> None:
    p, clock = FakeParticipant(), Clock()
    src = CmdVelSource(p, BridgeSettings(cmd_timeout_s=0.5), clock=clock)  # type: ignore[arg-type]
    assert np.array_equal(src(0.0, np.zeros(3), np.zeros(3)), np.zeros(3))  # nothing yet
    inbox = p.endpoints["/cmd_vel_in"].inbox
    inbox += [convert.twist_stamped(0.0, 0.1, 0.0, 0.0), convert.twist_stamped(0.0, 0.2, 0.1, 0.3)]
    assert np.allclose(src(0.0, np.zeros(3), np.zeros(3)), [0.2, 0.1, 0.3])
    clock.t += 0.4
    assert np.allclose(src(0.4, np.zeros(3), np.zeros(3)), [0.2, 0.1, 0.3])  # held
    clock.t += 0.2
    assert np.array_equal(src(0.6, np.zeros(3), np.zeros(3)), np.zeros(3))  # dead man
    assert src.stats() == {"received": 2, "timeouts": 1}
    # unstamped commands (stamp 0) count from their arrival
    assert src.queries[1][1] == 100.0


def test_a_stamped_command_counts_its_age_from_its_stamp() -> None:
    p, clock = FakeParticipant(), Clock()
    wall = WallClock(clock)
    src = CmdVelSource(p, clock=clock, wall=wall)  # type: ignore[arg-type]
    stamp = wall.wall_s(clock.t - 0.03)  # published 30 ms ago
    p.endpoints["/cmd_vel_in"].inbox.append(convert.twist_stamped(stamp, 0.1, 0.0, 0.0))
    src(0.0, np.zeros(3), np.zeros(3))
    assert src.queries[-1][1] == pytest.approx(clock.t - 0.03)


def test_pose_fixes_come_back_onto_the_loops_clock() -> None:
    p, clock = FakeParticipant(), Clock()
    wall = WallClock(clock)
    src = Ros2PoseSource(p, wall=wall)  # type: ignore[arg-type]
    cov = [0.0] * 36
    cov[0] = cov[7] = 0.01
    cov[35] = 0.02
    msg = m.PoseWithCovarianceStamped(
        header=m.Header(stamp=convert.stamp(wall.wall_s(99.9)), frame_id="map"),
        pose=m.PoseWithCovariance(
            pose=m.Pose(
                position=m.Point(1.0, 2.0, 0.0), orientation=convert.quaternion_from_yaw(0.5)
            ),
            covariance=cov,
        ),
    )
    p.endpoints["/amcl_pose"].inbox.append(msg)
    (fix,) = src.poll(clock.t)
    assert fix.stamp_s == pytest.approx(99.9, abs=1e-6)
    assert np.allclose(fix.pose, [1.0, 2.0, 0.5]) and fix.covariance[2, 2] == pytest.approx(0.02)
    assert src.received == 1 and src.poll(clock.t) == []


def test_a_publishing_fault_is_counted_not_raised() -> None:
    p = FakeParticipant()
    pub = LoopPublisher(p, Robot.paper())  # type: ignore[arg-type]

    class Broken:
        t_s, cycle, loop = 0.0, 0, None

        @property
        def snapshot(self) -> Any:
            raise RuntimeError("no feedback")

    pub(Broken())  # type: ignore[arg-type]
    assert pub.errors == 1 and pub.last_error == "RuntimeError: no feedback"


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"cmd_vel_in": "cmd_vel"}, "cmd_vel_in: a ROS 2 topic name starting with '/'"),
        ({"cmd_timeout_s": 0.0}, "cmd_timeout_s"),
        ({"stamped": 1}, "stamped"),
    ],
)
def test_bridge_settings_are_checked(kwargs: dict, message: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(ConfigurationError, match=message):
        BridgeSettings(**kwargs)


def test_the_wall_clock_is_fixed_at_creation() -> None:
    clock = Clock()
    wall = WallClock(clock)
    assert wall.wall_s(clock.t) == pytest.approx(time.time(), abs=1.0)
    assert wall.monotonic_s(wall.wall_s(42.0)) == pytest.approx(42.0)


def test_under_recording_the_published_joints_and_odometry_are_the_recorded_ones(
    tmp_path,
) -> None:
    from mpc4wis.can.loop import run_virtual
    from mpc4wis.can.odometry import WheelOdometry
    from mpc4wis.can.recording import LoopRecorder
    from mpc4wis.can.sources import ScriptedSource, Segment
    from mpc4wis.flip_manager import FlipManager
    from mpc4wis.io.recording import read_mcap

    robot = Robot.paper()
    controller = FlipManager(robot)
    p, wheels = FakeParticipant(), WheelOdometry(robot)
    # every cycle published, as every cycle is recorded (at most the loop's rate)
    settings = BridgeSettings(odom_rate_hz=1000.0, joint_rate_hz=1000.0)
    pub = LoopPublisher(p, robot, settings=settings, wheels=wheels)  # type: ignore[arg-type]
    path = tmp_path / "run.mcap"
    recorder = LoopRecorder(path, robot, controller, wheels=wheels)

    def hook(info: Any) -> None:  # as `mpc4wis ros2 --record` calls them
        pub(info)
        recorder(info)

    source = ScriptedSource([Segment(0.4, vx=0.2, wz=0.4), Segment(0.4, vx=-0.1, vy=0.15)])
    try:
        run_virtual(robot, source, flip_manager=controller, cycle_hook=hook)
    finally:
        recorder.close()
    assert pub.errors == 0
    recorded: dict[str, list[Any]] = {"/joint_states": [], "/odom": []}
    for r in read_mcap(path):
        if r.topic in recorded:
            recorded[r.topic].append(r.message)
    published = p.endpoints["/joint_states"].sent
    assert len(published) == len(recorded["/joint_states"]) > 20
    for sent, kept in zip(published, recorded["/joint_states"], strict=True):
        assert list(sent.name) == list(kept.name)
        np.testing.assert_array_equal(sent.position, kept.position)
        np.testing.assert_array_equal(sent.velocity, kept.velocity)
    assert np.all(np.abs(np.asarray(published[-1].position)[4:]) > 0.1)  # the drives turned
    odom = p.endpoints["/odom"].sent
    assert len(odom) == len(recorded["/odom"])
    for sent, kept in zip(odom, recorded["/odom"], strict=True):
        a, b = sent.pose.pose, kept.pose.pose
        assert (a.position.x, a.position.y) == (b.position.x, b.position.y)
        assert convert.yaw_from_quaternion(a.orientation) == pytest.approx(
            convert.yaw_from_quaternion(b.orientation), abs=1e-12
        )
    # it moved (how far depends on the host: the script is timed from the loop's start, a
    # slow arming eats into its first segment and the second drives back: 2-6 cm seen)
    assert max(math.hypot(m.pose.pose.position.x, m.pose.pose.position.y) for m in odom) > 0.01
