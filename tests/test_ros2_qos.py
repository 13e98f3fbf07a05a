"""ROS 2 QoS profiles: the cyclonedds policies and rosbag2's offered_qos_profiles text."""

import pytest
import yaml
from cyclonedds.core import Policy
from rosbags.interfaces import QosDurability, QosHistory, QosReliability
from rosbags.rosbag2.metadata import parse_qos

from mpc4wis.errors import ConfigurationError
from mpc4wis.ros2.qos import (
    DURATION_INFINITE,
    PROFILES,
    QosProfile,
    dds_qos,
    offered_qos_yaml,
    profile,
    rosbags_qos,
)

EXPECTED = {  # name: (reliable, transient_local, depth)
    "default": (True, False, 10),
    "sensor_data": (False, False, 5),
    "tf": (True, False, 100),
    "tf_static": (True, True, 1),
    "map": (True, True, 1),
}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_dds_qos_has_the_ros2_policies(name: str) -> None:
    reliable, transient_local, depth = EXPECTED[name]
    q = dds_qos(name)
    assert q[Policy.History] == Policy.History.KeepLast(depth)
    if reliable:
        assert isinstance(q[Policy.Reliability], Policy.Reliability.Reliable)
    else:
        assert q[Policy.Reliability] == Policy.Reliability.BestEffort
    durability = (
        Policy.Durability.TransientLocal if transient_local else Policy.Durability.Volatile
    )
    assert q[Policy.Durability] == durability
    assert q[Policy.DataRepresentation] == Policy.DataRepresentation(use_cdrv0_representation=True)


def test_offered_qos_yaml_is_rosbag2_text() -> None:
    assert offered_qos_yaml("tf_static") == (
        "- history: keep_last\n"
        "  depth: 1\n"
        "  reliability: reliable\n"
        "  durability: transient_local\n"
        "  deadline:\n"
        "    sec: 9223372036\n"
        "    nsec: 854775807\n"
        "  lifespan:\n"
        "    sec: 9223372036\n"
        "    nsec: 854775807\n"
        "  liveliness: automatic\n"
        "  liveliness_lease_duration:\n"
        "    sec: 9223372036\n"
        "    nsec: 854775807\n"
        "  avoid_ros_namespace_conventions: false"
    )


def test_offered_qos_yaml_numbers_the_policies_before_metadata_version_9() -> None:
    doc = yaml.safe_load(offered_qos_yaml("sensor_data", metadata_version=8))
    assert doc[0]["history"] == 1 and doc[0]["reliability"] == 2 and doc[0]["durability"] == 2
    assert doc[0]["liveliness"] == 1 and doc[0]["depth"] == 5


@pytest.mark.parametrize("name", sorted(EXPECTED))
@pytest.mark.parametrize("version", [8, 9])
def test_rosbags_reads_the_yaml_back(name: str, version: int) -> None:
    (parsed,) = parse_qos(offered_qos_yaml(name, metadata_version=version))
    assert parsed == rosbags_qos(name)
    reliable, transient_local, depth = EXPECTED[name]
    assert parsed.history == QosHistory.KEEP_LAST and parsed.depth == depth
    assert (parsed.reliability == QosReliability.RELIABLE) == reliable
    assert (parsed.durability == QosDurability.TRANSIENT_LOCAL) == transient_local
    assert (parsed.deadline.sec, parsed.deadline.nsec) == DURATION_INFINITE


def test_profiles_by_name_or_instance() -> None:
    custom = QosProfile("odom_fast", reliable=False, transient_local=False, depth=2)
    assert profile(custom) is custom and profile("map") is PROFILES["map"]
    assert "depth: 2" in offered_qos_yaml(custom)


def test_unknown_profile_names_the_known_ones() -> None:
    with pytest.raises(ConfigurationError, match=r"profile_name: no ROS 2 QoS profile 'latched'"):
        dds_qos("latched")
    with pytest.raises(ConfigurationError, match="default, sensor_data, tf, tf_static, map"):
        offered_qos_yaml("latched")


@pytest.mark.parametrize("depth", [0, -1, True, 2.0])
def test_bad_depth(depth: object) -> None:
    with pytest.raises(ConfigurationError, match=r"depth: .* integer >= 1"):
        QosProfile("x", reliable=True, transient_local=False, depth=depth)  # type: ignore[arg-type]


def test_bad_metadata_version() -> None:
    with pytest.raises(ConfigurationError, match="metadata_version: expected"):
        offered_qos_yaml("default", metadata_version="9")  # type: ignore[arg-type]
