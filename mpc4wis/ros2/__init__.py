"""ROS 2 on the wire without a ROS install: a DDS participant through ``cyclonedds``.

ROS 2 nodes are DDS participants; a ROS topic ``/cmd_vel`` is the DDS topic ``rt/cmd_vel``
of the type ``geometry_msgs::msg::dds_::Twist_``, serialised as XCDR1 (plain CDR). This
package speaks those conventions directly:

* :mod:`mpc4wis.ros2.messages`: the message types, generated from the official ``.msg``
  definitions by ``scripts/gen_ros2_messages.py``;
* :mod:`mpc4wis.ros2.definitions`: this project's own ``.msg`` definitions and a rosbags
  type store that knows them;
* :mod:`mpc4wis.ros2.qos`: ROS 2's QoS profiles, and as rosbag2 writes them in recordings;
* :mod:`mpc4wis.ros2.participant`: the participant, publishers and subscribers;
* :mod:`mpc4wis.ros2.convert`: conversions between our arrays and the messages.

The submodules are not imported here, so that ``import mpc4wis.ros2`` stays cheap.
"""
