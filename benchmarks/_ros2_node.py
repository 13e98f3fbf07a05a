"""The pose a ROS 2 benchmark node tracks: ``/odom`` and ``map → odom`` of ``/tf``.

Imported by the benchmark scripts beside it (``ros2_filter.py``, ``ros2_modes.py``), whose
folder is the first entry of ``sys.path`` when they run as ``python benchmarks/<name>.py``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mpc4wis.geometry import compose_pose
from mpc4wis.ros2 import convert
from mpc4wis.ros2 import messages as m


class OdomTfTracker:
    """The newest ``/odom`` pose and twist and ``map → odom`` transform of a DDS node.

    Parameters
    ----------
    node
        The node's :class:`~mpc4wis.ros2.participant.Ros2Participant`.

    Attributes
    ----------
    odom
        (3,) the newest ``/odom`` pose ``(x, y, yaw)`` [m, m, rad] in ``odom`` (None
        before one).
    twist
        (3,) its body velocity ``(vx, vy, wz)`` [m/s, m/s, rad/s] (zero before one).
    map_to_odom
        (3,) the newest ``map → odom`` transform of ``/tf`` (None before one).
    """

    def __init__(self, node: Any) -> None:
        self._odom_sub = node.subscriber("/odom", m.Odometry)
        self._tf_sub = node.subscriber("/tf", m.TFMessage, "tf")
        self.odom: np.ndarray | None = None
        self.twist = np.zeros(3)
        self.map_to_odom: np.ndarray | None = None

    def poll(self) -> None:
        """Take every message that arrived (the newest wins)."""
        for msg in self._odom_sub.take():
            self.odom = np.array(convert.pose_from_msg(msg.pose.pose))
            self.twist = np.array(convert.twist_from_msg(msg.twist.twist))
        for msg in self._tf_sub.take():
            for tf in msg.transforms:
                if tf.header.frame_id == "map" and tf.child_frame_id == "odom":
                    tr = tf.transform.translation
                    yaw = convert.yaw_from_quaternion(tf.transform.rotation)
                    self.map_to_odom = np.array([tr.x, tr.y, yaw])

    @property
    def pose(self) -> np.ndarray | None:
        """(3,) the robot's pose in ``map``, ``map → odom ∘ odom → base_link`` (or None)."""
        if self.odom is None or self.map_to_odom is None:
            return None
        return compose_pose(self.map_to_odom, self.odom)
