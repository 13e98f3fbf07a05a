"""Ros2Participant on loopback DDS: topics, domains, QoS behaviour and two processes.

Every participant here runs on the loopback configuration (set below before any is
created) in a domain of its own for this test run, so nothing leaves the machine and
parallel runs on one host do not hear each other.
"""

import json
import os
import subprocess
import sys
import textwrap
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TypeVar

import pytest

from mpc4wis.errors import ConfigurationError
from mpc4wis.ros2 import messages as m
from mpc4wis.ros2.participant import (
    CYCLONEDDS_URI,
    MAX_DOMAIN_ID,
    ROS_DOMAIN_ID,
    Ros2Participant,
    Ros2TransportError,
    Subscriber,
    dds_topic_name,
    domain_id_from_env,
    loopback_config,
    use_loopback_if_unset,
)

#: Against the wall clock (loops, threads, processes): run apart from parallel tests.
pytestmark = pytest.mark.realtime

# Before any participant of this process: Cyclone reads its configuration once.
os.environ[CYCLONEDDS_URI] = loopback_config()

ROOT = Path(__file__).resolve().parent.parent
DOMAIN = 150 + os.getpid() % 80
DEADLINE_S = 10.0
M = TypeVar("M", m.TwistStamped, m.TFMessage)


@pytest.fixture
def node() -> Iterator[Ros2Participant]:
    with Ros2Participant(DOMAIN) as participant:
        yield participant


def _collect(sub: Subscriber[M], count: int) -> list[M]:
    """Take from ``sub`` until ``count`` messages arrived or the deadline passed."""
    got: list[M] = []
    deadline = time.monotonic() + DEADLINE_S
    while len(got) < count and time.monotonic() < deadline:
        got.extend(sub.take())
        time.sleep(0.01)
    return got


def _poll(check: Callable[[], bool], timeout_s: float = DEADLINE_S) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if check():
            return True
        time.sleep(0.01)
    return False


# -- names, domains, configuration ---------------------------------------------------------
@pytest.mark.parametrize(
    ("topic", "dds"),
    [("/cmd_vel", "rt/cmd_vel"), ("cmd_vel", "rt/cmd_vel"), ("/robot1/odom", "rt/robot1/odom")],
)
def test_topic_names_take_the_rt_prefix(topic: str, dds: str) -> None:
    assert dds_topic_name(topic) == dds


@pytest.mark.parametrize("topic", ["", "/", "/cmd_vel/", "//odom", "/1odom", "/a b", "~/x", 3])
def test_bad_topic_names(topic: object) -> None:
    with pytest.raises(ConfigurationError, match=r"topic: .* is not a ROS 2 topic name"):
        dds_topic_name(topic)  # type: ignore[arg-type]


def test_domain_id_from_env() -> None:
    assert domain_id_from_env({}) == 0
    assert domain_id_from_env({ROS_DOMAIN_ID: ""}) == 0
    assert domain_id_from_env({ROS_DOMAIN_ID: " 42 "}) == 42
    assert domain_id_from_env({ROS_DOMAIN_ID: str(MAX_DOMAIN_ID)}) == MAX_DOMAIN_ID


@pytest.mark.parametrize("value", ["233", "-1", "abc", "1.5"])
def test_bad_ros_domain_id(value: str) -> None:
    with pytest.raises(
        ConfigurationError, match=r"ROS_DOMAIN_ID: must be an integer from 0 to 232"
    ):
        domain_id_from_env({ROS_DOMAIN_ID: value})


@pytest.mark.parametrize("domain_id", [-1, 233, True, 1.0])
def test_bad_domain_id_argument(domain_id: object) -> None:
    with pytest.raises(ConfigurationError, match=r"domain_id: must be an integer from 0 to 232"):
        Ros2Participant(domain_id)  # type: ignore[arg-type]


def test_participant_reads_ros_domain_id(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(ROS_DOMAIN_ID, str(DOMAIN))
    with Ros2Participant() as participant:
        assert participant.domain_id == DOMAIN


def test_loopback_config_keeps_traffic_local() -> None:
    root = ET.fromstring(loopback_config(peers=("127.0.0.1", "::1"), max_participants=8))
    general = root.find("Domain/General")
    assert general is not None
    iface = general.find("Interfaces/NetworkInterface")
    assert iface is not None and iface.get("address") == "127.0.0.1"
    assert general.findtext("AllowMulticast") == "false"
    assert root.findtext("Domain/Discovery/ParticipantIndex") == "auto"
    assert root.findtext("Domain/Discovery/MaxAutoParticipantIndex") == "7"
    peers = [p.get("address") for p in root.iterfind("Domain/Discovery/Peers/Peer")]
    assert peers == ["127.0.0.1", "::1"]


def test_bad_loopback_config() -> None:
    with pytest.raises(ConfigurationError, match=r"peers: 'localhost\"/>' is not an IP address"):
        loopback_config(peers=('localhost"/>',))
    with pytest.raises(ConfigurationError, match="peers: give at least one address"):
        loopback_config(peers=())
    with pytest.raises(ConfigurationError, match="max_participants: must be an integer >= 1"):
        loopback_config(max_participants=0)


def test_use_loopback_if_unset_keeps_a_users_setting(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(CYCLONEDDS_URI, "file:///etc/cyclone.xml")
    assert use_loopback_if_unset() is False
    assert os.environ[CYCLONEDDS_URI] == "file:///etc/cyclone.xml"
    monkeypatch.delenv(CYCLONEDDS_URI)
    assert use_loopback_if_unset() is True
    assert os.environ[CYCLONEDDS_URI] == loopback_config()


# -- one process -----------------------------------------------------------------------------
def test_take_returns_oldest_first_and_never_blocks(node: Ros2Participant) -> None:
    pub = node.publisher("/cmd_vel", m.TwistStamped)
    sub = node.subscriber("/cmd_vel", m.TwistStamped)
    assert pub.dds_topic == "rt/cmd_vel" and sub.dds_topic == "rt/cmd_vel"
    assert _poll(lambda: sub.matched_publishers() == 1)
    t0 = time.monotonic()
    assert sub.take() == []
    assert time.monotonic() - t0 < 0.05
    for i in range(3):
        pub.write(m.TwistStamped(m.Header(m.Time(sec=i), "base_link")))
    got = _collect(sub, 3)
    assert [msg.header.stamp.sec for msg in got] == [0, 1, 2]


def test_keep_last_depth_drops_the_oldest(node: Ros2Participant) -> None:
    pub = node.publisher("/scan_like", m.Vector3, "sensor_data")
    sub = node.subscriber("/scan_like", m.Vector3, "sensor_data")
    assert _poll(lambda: sub.matched_publishers() == 1)
    for i in range(8):
        pub.write(m.Vector3(x=float(i)))
    time.sleep(0.2)
    assert [v.x for v in sub.take()] == [3.0, 4.0, 5.0, 6.0, 7.0]


def test_transient_local_reaches_a_late_subscriber(node: Ros2Participant) -> None:
    pub = node.publisher("/tf_static", m.TFMessage, "tf_static")
    for child in ("lidar", "imu"):
        pub.write(m.TFMessage([m.TransformStamped(m.Header(frame_id="base_link"), child)]))
    late = node.subscriber("/tf_static", m.TFMessage, "tf_static")
    got = _collect(late, 1)
    time.sleep(0.1)
    got.extend(late.take())
    assert [msg.transforms[0].child_frame_id for msg in got] == ["imu"]  # depth 1: the last


def test_wrong_message_type_is_refused(node: Ros2Participant) -> None:
    pub = node.publisher("/cmd_vel", m.TwistStamped)
    with pytest.raises(ConfigurationError, match=r"msg: the publisher of /cmd_vel writes Twist"):
        pub.write(m.Twist())  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match=r"msg_type: /cmd_vel already carries"):
        node.subscriber("/cmd_vel", m.Twist)
    with pytest.raises(ConfigurationError, match="msg_type: expected a message type"):
        node.publisher("/x", dict)  # type: ignore[type-var]
    with pytest.raises(ConfigurationError, match="profile_name: no ROS 2 QoS profile"):
        node.publisher("/y", m.Twist, "latched")


def test_closed_participant(node: Ros2Participant) -> None:
    pub = node.publisher("/cmd_vel", m.TwistStamped)
    sub = node.subscriber("/cmd_vel", m.TwistStamped)
    node.close()
    node.close()
    assert node.closed and sub.take() == [] and pub.matched_subscribers() == 0
    with pytest.raises(Ros2TransportError, match="the publisher of /cmd_vel is closed"):
        pub.write(m.TwistStamped())
    with pytest.raises(Ros2TransportError, match="the participant is closed"):
        node.subscriber("/odom", m.Odometry)


# -- two processes ---------------------------------------------------------------------------
_CHILD_PUBLISH = """
    import time
    from mpc4wis.ros2 import messages as m
    from mpc4wis.ros2.participant import Ros2Participant
    with Ros2Participant() as node:
        pub = node.publisher("/cmd_vel", m.TwistStamped)
        deadline = time.monotonic() + {deadline}
        while pub.matched_subscribers() == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        for i in range(5):
            twist = m.Twist(m.Vector3(x=0.5, y=-0.25), m.Vector3(z=0.125 * i))
            pub.write(m.TwistStamped(m.Header(m.Time(sec=100, nanosec=i), "base_link"), twist))
            time.sleep(0.02)
        time.sleep(0.5)
"""

_CHILD_SUBSCRIBE = """
    import json, time
    from mpc4wis.ros2 import messages as m
    from mpc4wis.ros2.participant import Ros2Participant
    with Ros2Participant() as node:
        sub = node.subscriber("/odom", m.Odometry)
        deadline = time.monotonic() + {deadline}
        got = []
        while not got and time.monotonic() < deadline:
            got = sub.take()
            time.sleep(0.01)
        odom = got[0]
        pose = odom.pose
        print(json.dumps([odom.child_frame_id, pose.pose.position.x, pose.covariance[35]]))
"""


def _child(code: str) -> subprocess.Popen[str]:
    env = {
        **os.environ,
        "PYTHONPATH": str(ROOT),
        CYCLONEDDS_URI: loopback_config(),
        ROS_DOMAIN_ID: str(DOMAIN),
    }
    return subprocess.Popen(
        [sys.executable, "-W", "error", "-c", textwrap.dedent(code.format(deadline=DEADLINE_S))],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_another_process_publishes_cmd_vel(node: Ros2Participant) -> None:
    sub = node.subscriber("/cmd_vel", m.TwistStamped)
    child = _child(_CHILD_PUBLISH)
    try:
        got = _collect(sub, 5)
    finally:
        _, err = child.communicate(timeout=DEADLINE_S + 5)
    assert child.returncode == 0, err
    assert [msg.header.stamp.nanosec for msg in got] == [0, 1, 2, 3, 4]
    assert got[3].header.frame_id == "base_link" and got[3].twist.angular.z == 0.375
    assert got[0].twist.linear == m.Vector3(0.5, -0.25, 0.0)


def test_another_process_subscribes_to_odometry(node: Ros2Participant) -> None:
    pub = node.publisher("/odom", m.Odometry)
    child = _child(_CHILD_SUBSCRIBE)
    odom = m.Odometry(
        m.Header(m.Time(sec=7), "odom"),
        "base_link",
        m.PoseWithCovariance(m.Pose(m.Point(x=1.5)), [0.01 * i for i in range(36)]),
    )
    try:
        deadline = time.monotonic() + DEADLINE_S
        while child.poll() is None and time.monotonic() < deadline:
            if pub.matched_subscribers():
                pub.write(odom)
            time.sleep(0.02)
    finally:
        out, err = child.communicate(timeout=5)
    assert child.returncode == 0, err
    assert json.loads(out) == ["base_link", 1.5, 0.35000000000000003]
