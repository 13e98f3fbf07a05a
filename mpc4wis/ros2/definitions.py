"""Our own ROS 2 message definitions, and a rosbags type store that knows them.

The ``.msg`` files live in ``mpc4wis/ros2/msg/`` (package data): a recording that carries
one of these types embeds the text, and a ROS 2 package ``mpc4wis_msgs`` built from the
same files decodes it.
"""

from __future__ import annotations

from importlib import resources
from typing import Final

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

__all__ = [
    "CUSTOM_MESSAGES",
    "DISCONTINUITY_EVENT",
    "ROS_DISTRIBUTION_STORE",
    "custom_msg_text",
    "typestore",
]

#: The ROS 2 name of the steering-discontinuity event.
DISCONTINUITY_EVENT: Final = "mpc4wis_msgs/msg/DiscontinuityEvent"
#: This project's message types: ROS 2 name -> ``.msg`` file in ``mpc4wis/ros2/msg/``.
CUSTOM_MESSAGES: Final[dict[str, str]] = {DISCONTINUITY_EVENT: "DiscontinuityEvent.msg"}
#: The ROS 2 distribution whose message definitions the generated types follow.
ROS_DISTRIBUTION_STORE: Final = Stores.ROS2_JAZZY


def custom_msg_text(ros_type: str) -> str:
    """Return the ``.msg`` text of one of this project's message types.

    Parameters
    ----------
    ros_type
        The ROS 2 name, e.g. ``"mpc4wis_msgs/msg/DiscontinuityEvent"``.

    Raises
    ------
    KeyError
        For a name not in :data:`CUSTOM_MESSAGES`.
    """
    filename = CUSTOM_MESSAGES[ros_type]
    return resources.files("mpc4wis.ros2").joinpath("msg", filename).read_text(encoding="utf-8")


def typestore() -> Typestore:
    """Return a rosbags type store of ROS 2 Jazzy's messages and this project's own.

    Each call builds a new store (registering types changes a store), in about 10 ms.
    """
    store = get_typestore(ROS_DISTRIBUTION_STORE)
    for ros_type in CUSTOM_MESSAGES:
        store.register(get_types_from_msg(custom_msg_text(ros_type), ros_type))
    return store
