"""ROS 2's QoS profiles as cyclonedds ``Qos``, and as rosbag2 writes them in recordings.

=============== =========== =============== ===== =========================================
profile         reliability durability      depth used by
=============== =========== =============== ===== =========================================
``default``     reliable    volatile        10    ``rclcpp::QoS(10)``, most topics
``sensor_data`` best effort volatile        5     ``rmw_qos_profile_sensor_data``
``tf``          reliable    volatile        100   ``tf2_ros::DynamicBroadcasterQoS``
``tf_static``   reliable    transient local 1     ``tf2_ros::StaticBroadcasterQoS``
``map``         reliable    transient local 1     ``nav2_map_server``'s ``/map``
=============== =========== =============== ===== =========================================

All keep the last ``depth`` samples, with no deadline, lifespan or liveliness lease
(infinite) and automatic liveliness. A transient-local writer keeps its last ``depth``
samples for subscribers that join later (a "latched" topic); a subscriber must request
transient local too to get them. A best-effort writer matches either kind of reader; a
reliable reader matches only a reliable writer.

Recordings. rosbag2 stores the QoS a topic's publishers offered as a YAML list in
``offered_qos_profiles`` (MCAP channel metadata; the topics table of ``.db3``), as
``rosbag2_storage::serialize_rclcpp_qos_vector`` writes it: yaml-cpp's block style, the
policies by name (``keep_last``, ``reliable``, ``transient_local``, ``automatic``) since
metadata version 9 (Jazzy) and by their ``rmw`` enum numbers before (Humble, version 8), an
infinite duration as ``RMW_DURATION_INFINITE`` (9223372036 s 854775807 ns).
:func:`offered_qos_yaml` gives that text; :func:`rosbags_qos` gives rosbags' own record of
it, for rosbags' writer.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

from cyclonedds.core import Policy
from cyclonedds.qos import Qos
from cyclonedds.util import duration
from rosbags.interfaces import (
    Qos as RosbagsQos,
)
from rosbags.interfaces import (
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

from mpc4wis.errors import ConfigurationError

__all__ = [
    "DURATION_INFINITE",
    "PROFILES",
    "QosProfile",
    "dds_qos",
    "offered_qos_yaml",
    "profile",
    "rosbags_qos",
]

#: ``RMW_DURATION_INFINITE`` as rosbag2 writes it: ``(sec, nsec)``.
DURATION_INFINITE: Final = (9_223_372_036, 854_775_807)
#: How long a reliable writer blocks on a full history before ``write`` fails [s]
#: (Cyclone's and ``rmw_cyclonedds``'s default).
_MAX_BLOCKING_S = 0.1
#: The current rosbag2 metadata version (Jazzy and later).
_METADATA_VERSION = 9


@dataclass(frozen=True)
class QosProfile:
    """One ROS 2 QoS profile (keep-last history, infinite deadline, lifespan and lease).

    Parameters
    ----------
    name
        The profile's name in :data:`PROFILES`.
    reliable
        Reliable (True) or best effort (False).
    transient_local
        Transient local (True: kept for late-joining subscribers) or volatile (False).
    depth
        Samples kept (``KEEP_LAST`` depth), at least 1.
    """

    name: str
    reliable: bool
    transient_local: bool
    depth: int

    def __post_init__(self) -> None:
        if isinstance(self.depth, bool) or not isinstance(self.depth, int) or self.depth < 1:
            raise ConfigurationError(
                f"depth: the samples a QoS profile keeps must be an integer >= 1, "
                f"got {self.depth!r}"
            )


#: ROS 2's profiles by name (see the module docstring for their sources).
PROFILES: Final[dict[str, QosProfile]] = {
    p.name: p
    for p in (
        QosProfile("default", reliable=True, transient_local=False, depth=10),
        QosProfile("sensor_data", reliable=False, transient_local=False, depth=5),
        QosProfile("tf", reliable=True, transient_local=False, depth=100),
        QosProfile("tf_static", reliable=True, transient_local=True, depth=1),
        QosProfile("map", reliable=True, transient_local=True, depth=1),
    )
}


def profile(profile_name: str | QosProfile) -> QosProfile:
    """Return the profile of that name (a :class:`QosProfile` is returned as it is).

    Raises
    ------
    ConfigurationError
        For a name not in :data:`PROFILES`; the message lists the names.
    """
    if isinstance(profile_name, QosProfile):
        return profile_name
    try:
        return PROFILES[profile_name]
    except (KeyError, TypeError):
        raise ConfigurationError(
            f"profile_name: no ROS 2 QoS profile {profile_name!r}; use one of "
            f"{', '.join(PROFILES)}"
        ) from None


def dds_qos(profile_name: str | QosProfile) -> Qos:
    """Return the cyclonedds ``Qos`` of a profile, for a writer or a reader.

    The data representation is XCDR1, the plain CDR ROS 2 uses.
    """
    p = profile(profile_name)
    return Qos(
        Policy.Reliability.Reliable(duration(seconds=_MAX_BLOCKING_S))
        if p.reliable
        else Policy.Reliability.BestEffort,
        Policy.Durability.TransientLocal if p.transient_local else Policy.Durability.Volatile,
        Policy.History.KeepLast(p.depth),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )


def rosbags_qos(profile_name: str | QosProfile) -> RosbagsQos:
    """Return a profile as rosbags records an offered QoS (for ``rosbags.rosbag2.Writer``)."""
    p = profile(profile_name)
    infinite = QosTime(*DURATION_INFINITE)
    return RosbagsQos(
        history=QosHistory.KEEP_LAST,
        depth=p.depth,
        reliability=QosReliability.RELIABLE if p.reliable else QosReliability.BEST_EFFORT,
        durability=QosDurability.TRANSIENT_LOCAL if p.transient_local else QosDurability.VOLATILE,
        deadline=infinite,
        lifespan=infinite,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=infinite,
        avoid_ros_namespace_conventions=False,
    )


def offered_qos_yaml(
    profile_name: str | QosProfile, *, metadata_version: int = _METADATA_VERSION
) -> str:
    """Return a profile as rosbag2's ``offered_qos_profiles`` text (a one-entry YAML list).

    Parameters
    ----------
    profile_name
        A name in :data:`PROFILES`, or a :class:`QosProfile`.
    metadata_version
        The rosbag2 metadata version the recording declares: 9 and later (Jazzy on) name
        the policies, earlier versions (Humble writes 8) number them as ``rmw`` does.

    Returns
    -------
    str
        The YAML, byte for byte as rosbag2 writes it: one policy a line from
        ``- history: keep_last`` to ``  avoid_ros_namespace_conventions: false``, with no
        final newline.
    """
    if isinstance(metadata_version, bool) or not isinstance(metadata_version, int):
        raise ConfigurationError(
            f"metadata_version: expected a rosbag2 metadata version (an integer, e.g. 9), "
            f"got {metadata_version!r}"
        )
    q = rosbags_qos(profile_name)

    def policy(value: QosHistory | QosReliability | QosDurability | QosLiveliness) -> str:
        return value.name.lower() if metadata_version >= 9 else str(value.value)

    def time(key: str, t: QosTime) -> list[str]:
        return [f"  {key}:", f"    sec: {t.sec}", f"    nsec: {t.nsec}"]

    lines = [
        f"- history: {policy(q.history)}",
        f"  depth: {q.depth}",
        f"  reliability: {policy(q.reliability)}",
        f"  durability: {policy(q.durability)}",
        *time("deadline", q.deadline),
        *time("lifespan", q.lifespan),
        f"  liveliness: {policy(q.liveliness)}",
        *time("liveliness_lease_duration", q.liveliness_lease_duration),
        f"  avoid_ros_namespace_conventions: {str(q.avoid_ros_namespace_conventions).lower()}",
    ]
    return "\n".join(lines)
