r"""A stand-in for a ROS 2 controller that knows nothing of steering limits.

Publishes ``geometry_msgs/TwistStamped`` on ``/cmd_vel_in`` at 20 Hz: 0.3 m/s at a heading
of 120° for 3 s, then 140° (past the paper robot's ±130° wheels), and counts the
``/odom`` it hears back. Run it beside ``mpc4wis ros2 --mode filter``::

    python examples/ros2_teleop.py 10 &
    mpc4wis ros2 --mode filter --interface virtual --simulate --duration-s 7 \
        --robot examples/robot_sim_host.toml

Without ``CYCLONEDDS_URI`` both stay on the loopback interface.
"""

from __future__ import annotations

import math
import sys
import time

from mpc4wis.ros2 import convert
from mpc4wis.ros2 import messages as m
from mpc4wis.ros2.participant import Ros2Participant, use_loopback_if_unset


def main(seconds: float) -> None:
    """Publish the heading sweep for ``seconds`` and report the odometry heard."""
    use_loopback_if_unset()
    with Ros2Participant() as node:
        pub = node.publisher("/cmd_vel_in", m.TwistStamped)
        odom = node.subscriber("/odom", m.Odometry)
        t0, heard, last = time.time(), 0, None
        while time.time() - t0 < seconds:
            heading = math.radians(120.0 if time.time() - t0 < 3.0 else 140.0)
            vx, vy = 0.3 * math.cos(heading), 0.3 * math.sin(heading)
            pub.write(convert.twist_stamped(time.time(), vx, vy, 0.0))
            got = odom.take()
            heard += len(got)
            last = got[-1] if got else last
            time.sleep(0.05)
    where = (
        "none"
        if last is None
        else f"{last.pose.pose.position.x:.2f}, {last.pose.pose.position.y:.2f}"
    )
    print(f"ros2_teleop: heard {heard} /odom messages; last odometry position {where}")


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 10.0)
