"""CAN real-time loop for the physical robot: protocol, driver, simulated drives and the loop.

Modules
-------
``protocol``
    The DBC (ODrive "CAN Simple" layout) and a :mod:`cantools` codec.
``config``
    Node ids, directions, gear ratios and timeouts per axis (the ``[can]`` robot-TOML table).
``driver``
    :class:`~mpc4wis.can.driver.DriveBus`: arms, commands and listens to the drives on any
    python-can bus.
``sim_drives``
    :class:`~mpc4wis.can.sim_drives.SimulatedDrives`: eight controllers on a python-can bus,
    backed by the simulator's plant, with injectable faults.
``sources``
    The velocity source of a velocity mission of the stack: a scripted TOML file.
``bus``
    :func:`~mpc4wis.can.bus.open_bus`: a python-can bus by interface name (virtual,
    loopback-scoped UDP multicast, SocketCAN).
``loop``
    :class:`~mpc4wis.can.loop.CanLoop`: the 100 Hz loop around the
    :class:`~mpc4wis.stack.NavigationStack`, with its safety reactions;
    ``python -m mpc4wis.can.loop --bench 60`` times it.
``odometry``
    :class:`~mpc4wis.can.odometry.WheelOdometry`: the joints and wheel odometry of each
    cycle, integrated once for every hook that publishes or records them.
``recording``
    The loop's run as a ROS 2 recording (MCAP), with the topics of a simulated run and
    wall-clock stamps.

The ``robot`` and ``drives-sim`` subcommands are in :mod:`mpc4wis.cli.robot`.
Importing this package imports only the configuration and protocol layers; the loop, the
driver and the simulated drives are imported from their modules.
"""

from mpc4wis.can.config import AxisConfig, CanSettings, load_can_settings, load_robot_file
from mpc4wis.can.protocol import AxisError, AxisState, Cmd, Codec

__all__ = [
    "AxisConfig",
    "AxisError",
    "AxisState",
    "CanSettings",
    "Cmd",
    "Codec",
    "load_can_settings",
    "load_robot_file",
]
