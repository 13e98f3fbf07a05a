"""A DDS participant that ROS 2 nodes see as one of theirs, without a ROS install.

ROS 2 (``rmw_cyclonedds``, ``rmw_fastrtps``) maps a topic ``/cmd_vel`` to the DDS topic
``rt/cmd_vel`` of the type ``geometry_msgs::msg::dds_::Twist_`` and joins the DDS domain
``ROS_DOMAIN_ID`` (0 when unset). :class:`Ros2Participant` does the same with the types of
:mod:`mpc4wis.ros2.messages` and the profiles of :mod:`mpc4wis.ros2.qos`::

    use_loopback_if_unset()          # before the first participant of the process
    with Ros2Participant() as node:
        cmd = node.publisher("/cmd_vel", TwistStamped)
        odom = node.subscriber("/odom", Odometry)
        cmd.write(TwistStamped(...))
        for msg in odom.take():      # never blocks; oldest first, newest last
            ...

Network. Cyclone DDS reads its configuration from ``CYCLONEDDS_URI`` (an XML text or a
file URI) when a process creates its first participant; later changes to the variable
have no effect in that process. :func:`loopback_config` is a configuration that keeps all
traffic on this machine (the loopback interface, no multicast, unicast discovery of the
peers on 127.0.0.1), and :func:`use_loopback_if_unset` installs it unless the variable is
already set, so a configuration given by the user wins.
"""

from __future__ import annotations

import ipaddress
import os
import re
from collections.abc import Iterable, Mapping
from types import TracebackType
from typing import Final, Generic, TypeVar
from xml.sax.saxutils import quoteattr

from cyclonedds.core import DDSException
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.internal import InvalidSample
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from mpc4wis.errors import ConfigurationError, Mpc4wisError, check_integer
from mpc4wis.ros2.qos import QosProfile, dds_qos

__all__ = [
    "CYCLONEDDS_URI",
    "MAX_DOMAIN_ID",
    "ROS_DOMAIN_ID",
    "Publisher",
    "Ros2Participant",
    "Ros2TransportError",
    "Subscriber",
    "dds_topic_name",
    "domain_id_from_env",
    "loopback_config",
    "use_loopback_if_unset",
]

#: The environment variables read: Cyclone's configuration, and ROS 2's domain.
CYCLONEDDS_URI: Final = "CYCLONEDDS_URI"
ROS_DOMAIN_ID: Final = "ROS_DOMAIN_ID"
#: The largest domain id ROS 2 allows (the RTPS port arithmetic leaves no room above).
MAX_DOMAIN_ID: Final = 232
#: The DDS prefix of a ROS 2 topic (``rt``: ROS topic).
_TOPIC_PREFIX = "rt"
#: A fully qualified or relative ROS 2 topic name without substitutions (``~``, ``{}``).
_TOPIC_RE = re.compile(r"/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*")
#: Samples taken from the reader per call of Cyclone's ``take`` (looped until empty).
_TAKE_BATCH = 256

M = TypeVar("M", bound=IdlStruct)


class Ros2TransportError(Mpc4wisError):
    """DDS refused an operation (creating an entity, writing a sample)."""


def domain_id_from_env(environ: Mapping[str, str] | None = None) -> int:
    """Return ``ROS_DOMAIN_ID`` (0 when unset or empty), checked to lie in 0..232.

    Parameters
    ----------
    environ
        The environment to read (by default ``os.environ``).

    Raises
    ------
    ConfigurationError
        For a value that is not an integer in 0..232.
    """
    env = os.environ if environ is None else environ
    text = env.get(ROS_DOMAIN_ID, "").strip()
    if not text:
        return 0
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= MAX_DOMAIN_ID:
        raise ConfigurationError(
            f"{ROS_DOMAIN_ID}: must be an integer from 0 to {MAX_DOMAIN_ID}, got {text!r}; "
            "set it to the domain of the ROS 2 nodes (or unset it for domain 0)"
        )
    return value


def dds_topic_name(topic: str) -> str:
    """Return the DDS name of a ROS 2 topic: ``"/cmd_vel"`` -> ``"rt/cmd_vel"``.

    A relative name (``"cmd_vel"``) is resolved in the root namespace, as a node without
    a namespace resolves it.

    Raises
    ------
    ConfigurationError
        For a name that is not a ROS 2 topic name (empty, a trailing or double ``/``, a
        token starting with a digit, a character other than letters, digits and ``_``).
    """
    if not isinstance(topic, str) or _TOPIC_RE.fullmatch(topic) is None:
        raise ConfigurationError(
            f"topic: {topic!r} is not a ROS 2 topic name; use tokens of letters, digits and "
            "'_' (not starting with a digit) separated by '/', e.g. '/cmd_vel'"
        )
    return f"{_TOPIC_PREFIX}/{topic.lstrip('/')}"


def loopback_config(peers: Iterable[str] = ("127.0.0.1",), max_participants: int = 30) -> str:
    """Return a Cyclone DDS configuration that keeps all traffic on this machine.

    The participants use the loopback interface only, no multicast, and find each other
    by unicast discovery at ``peers``; each takes the next free participant index, which
    fixes its ports, so up to ``max_participants`` of them can run on one host (across
    processes).

    Parameters
    ----------
    peers
        IP addresses to look for participants at (loopback ones keep traffic local).
    max_participants
        The most participants on this host (``MaxAutoParticipantIndex`` + 1).

    Returns
    -------
    str
        The XML, for ``CYCLONEDDS_URI``; it applies to every domain id.

    Raises
    ------
    ConfigurationError
        For a peer that is not an IP address, no peers, or ``max_participants`` < 1.
    """
    check_integer(max_participants, "max_participants", minimum=1)
    addresses = [peers] if isinstance(peers, str) else list(peers)
    if not addresses:
        raise ConfigurationError("peers: give at least one address, e.g. ('127.0.0.1',)")
    for peer in addresses:
        try:
            ipaddress.ip_address(peer)
        except ValueError:
            raise ConfigurationError(
                f"peers: {peer!r} is not an IP address; give addresses such as '127.0.0.1'"
            ) from None
    peer_xml = "".join(f"<Peer address={quoteattr(p)}/>" for p in addresses)
    return (
        '<CycloneDDS><Domain id="any">'
        '<General><Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces>'
        "<AllowMulticast>false</AllowMulticast></General>"
        "<Discovery><ParticipantIndex>auto</ParticipantIndex>"
        f"<MaxAutoParticipantIndex>{max_participants - 1}</MaxAutoParticipantIndex>"
        f"<Peers>{peer_xml}</Peers></Discovery>"
        "</Domain></CycloneDDS>"
    )


def use_loopback_if_unset() -> bool:
    """Set ``CYCLONEDDS_URI`` to :func:`loopback_config` unless it is set already.

    Call it before the process creates its first participant: Cyclone DDS reads the
    configuration once, then.

    Returns
    -------
    bool
        True when the variable was set here, False when it was already set.
    """
    if os.environ.get(CYCLONEDDS_URI):
        return False
    os.environ[CYCLONEDDS_URI] = loopback_config()
    return True


class Publisher(Generic[M]):
    """Writes messages of one type to one ROS 2 topic (made by :meth:`Ros2Participant.publisher`).

    Attributes
    ----------
    topic
        The ROS 2 topic name, as given.
    dds_topic
        Its DDS name (``rt/...``).
    msg_type
        The message type.
    """

    def __init__(self, topic: str, dds_topic: Topic[M], msg_type: type[M], writer: DataWriter[M]):
        self.topic = topic
        self.dds_topic = str(dds_topic.name)
        self.msg_type = msg_type
        self._writer: DataWriter[M] | None = writer

    def write(self, msg: M) -> None:
        """Publish one message (a reliable writer may block up to 100 ms on a full queue).

        Raises
        ------
        ConfigurationError
            For a message of another type.
        Ros2TransportError
            When the publisher is closed or DDS refuses the sample.
        """
        if type(msg) is not self.msg_type:
            raise ConfigurationError(
                f"msg: the publisher of {self.topic} writes {self.msg_type.__name__}, got "
                f"{type(msg).__name__}; create a publisher of that type"
            )
        if self._writer is None:
            raise Ros2TransportError(f"the publisher of {self.topic} is closed")
        try:
            self._writer.write(msg)
        except DDSException as exc:
            raise Ros2TransportError(f"writing to {self.topic} failed: {exc}") from exc

    def matched_subscribers(self) -> int:
        """Return how many subscribers (in any process) this publisher has matched now."""
        if self._writer is None:
            return 0
        return len(self._writer.get_matched_subscriptions())

    def close(self) -> None:
        """Delete the DDS writer (idempotent)."""
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.__del__()


class Subscriber(Generic[M]):
    """Takes messages of one type from a ROS 2 topic (made by :meth:`Ros2Participant.subscriber`).

    Attributes
    ----------
    topic
        The ROS 2 topic name, as given.
    dds_topic
        Its DDS name (``rt/...``).
    msg_type
        The message type.
    """

    def __init__(self, topic: str, dds_topic: Topic[M], msg_type: type[M], reader: DataReader[M]):
        self.topic = topic
        self.dds_topic = str(dds_topic.name)
        self.msg_type = msg_type
        self._reader: DataReader[M] | None = reader

    def take(self) -> list[M]:
        """Return the messages received since the last call, oldest first (never blocks).

        At most the profile's depth of messages is kept between calls; older ones are
        dropped. A closed subscriber returns an empty list.
        """
        if self._reader is None:
            return []
        out: list[M] = []
        while True:
            batch = self._reader.take(N=_TAKE_BATCH)
            out.extend(s for s in batch if not isinstance(s, InvalidSample))
            if len(batch) < _TAKE_BATCH:
                return out

    def matched_publishers(self) -> int:
        """Return how many publishers (in any process) this subscriber has matched now."""
        if self._reader is None:
            return 0
        return len(self._reader.get_matched_publications())

    def close(self) -> None:
        """Delete the DDS reader (idempotent)."""
        reader, self._reader = self._reader, None
        if reader is not None:
            reader.__del__()


class Ros2Participant:
    """A DDS domain participant speaking ROS 2's topic and type conventions.

    Parameters
    ----------
    domain_id
        The DDS domain, 0..232; by default ``ROS_DOMAIN_ID`` (0 when unset).

    Raises
    ------
    ConfigurationError
        For a domain id out of range (or a bad ``ROS_DOMAIN_ID``).
    Ros2TransportError
        When Cyclone DDS cannot create the participant (e.g. a bad ``CYCLONEDDS_URI``).

    Notes
    -----
    Set ``CYCLONEDDS_URI`` (e.g. with :func:`use_loopback_if_unset`) before the first
    participant of the process. Close the participant (or use it as a context manager) to
    leave the domain at once; its publishers and subscribers close with it.
    """

    def __init__(self, domain_id: int | None = None) -> None:
        if domain_id is None:
            domain_id = domain_id_from_env()
        elif (
            isinstance(domain_id, bool)
            or not isinstance(domain_id, int)
            or not 0 <= domain_id <= MAX_DOMAIN_ID
        ):
            raise ConfigurationError(
                f"domain_id: must be an integer from 0 to {MAX_DOMAIN_ID}, got {domain_id!r}"
            )
        self.domain_id = domain_id
        try:
            self._participant: DomainParticipant | None = DomainParticipant(domain_id)
        except DDSException as exc:
            raise Ros2TransportError(
                f"cannot create a DDS participant in domain {domain_id} ({exc}); check "
                f"{CYCLONEDDS_URI}={os.environ.get(CYCLONEDDS_URI, '')!r}"
            ) from exc
        self._topics: dict[str, Topic[IdlStruct]] = {}
        self._endpoints: list[Publisher[IdlStruct] | Subscriber[IdlStruct]] = []

    @property
    def closed(self) -> bool:
        """True once :meth:`close` was called."""
        return self._participant is None

    def _live(self) -> DomainParticipant:
        """Return the DDS participant, or raise :class:`Ros2TransportError` once closed."""
        if self._participant is None:
            raise Ros2TransportError("the participant is closed")
        return self._participant

    def _topic(self, topic: str, msg_type: type[M]) -> Topic[M]:
        """Return the DDS topic of a ROS 2 topic (one per name and participant)."""
        participant = self._live()
        if not (isinstance(msg_type, type) and issubclass(msg_type, IdlStruct)):
            raise ConfigurationError(
                f"msg_type: expected a message type of mpc4wis.ros2.messages, got {msg_type!r}"
            )
        name = dds_topic_name(topic)
        existing = self._topics.get(name)
        if existing is not None:
            if existing.data_type is not msg_type:
                raise ConfigurationError(
                    f"msg_type: {topic} already carries {existing.data_type.__name__} in this "
                    f"participant, got {msg_type.__name__}; one topic has one type"
                )
            return existing  # type: ignore[return-value]
        try:
            created: Topic[M] = Topic(participant, name, msg_type)
        except DDSException as exc:
            raise Ros2TransportError(f"cannot create the DDS topic {name}: {exc}") from exc
        self._topics[name] = created  # type: ignore[assignment]
        return created

    def publisher(
        self, topic: str, msg_type: type[M], qos: str | QosProfile = "default"
    ) -> Publisher[M]:
        """Return a publisher of ``msg_type`` on the ROS 2 ``topic``.

        Parameters
        ----------
        topic
            The ROS 2 topic name, e.g. ``"/cmd_vel"``.
        msg_type
            A type of :mod:`mpc4wis.ros2.messages`.
        qos
            A profile name of :data:`mpc4wis.ros2.qos.PROFILES` or a profile.
        """
        dds_topic = self._topic(topic, msg_type)
        try:
            writer: DataWriter[M] = DataWriter(self._live(), dds_topic, qos=dds_qos(qos))
        except DDSException as exc:
            raise Ros2TransportError(f"cannot create a writer on {topic}: {exc}") from exc
        pub = Publisher(topic, dds_topic, msg_type, writer)
        self._endpoints.append(pub)  # type: ignore[arg-type]
        return pub

    def subscriber(
        self, topic: str, msg_type: type[M], qos: str | QosProfile = "default"
    ) -> Subscriber[M]:
        """Return a subscriber of ``msg_type`` on the ROS 2 ``topic``.

        Parameters
        ----------
        topic
            The ROS 2 topic name, e.g. ``"/odom"``.
        msg_type
            A type of :mod:`mpc4wis.ros2.messages`.
        qos
            A profile name of :data:`mpc4wis.ros2.qos.PROFILES` or a profile; its depth
            is how many messages wait between two :meth:`Subscriber.take`.
        """
        dds_topic = self._topic(topic, msg_type)
        try:
            reader: DataReader[M] = DataReader(self._live(), dds_topic, qos=dds_qos(qos))
        except DDSException as exc:
            raise Ros2TransportError(f"cannot create a reader on {topic}: {exc}") from exc
        sub = Subscriber(topic, dds_topic, msg_type, reader)
        self._endpoints.append(sub)  # type: ignore[arg-type]
        return sub

    def close(self) -> None:
        """Close the publishers, subscribers and the participant (idempotent)."""
        participant, self._participant = self._participant, None
        if participant is None:
            return
        for endpoint in self._endpoints:
            endpoint.close()
        self._endpoints.clear()
        for topic in self._topics.values():
            topic.__del__()
        self._topics.clear()
        participant.__del__()

    def __enter__(self) -> Ros2Participant:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
