"""The ``robot`` and ``drives-sim`` subcommands.

``mpc4wis robot --interface virtual --simulate --commands examples/commands.toml``
    runs the loop against simulated drives in this process;
``mpc4wis robot --interface udp_multicast --simulate --commands ...``
    starts ``mpc4wis drives-sim`` in a second process and talks to it over UDP multicast
    on this machine (interface-local IPv6 group, hop limit 0: nothing leaves the host);
``mpc4wis drives-sim --interface udp_multicast``
    runs only the simulated drives (start it first, then ``robot`` without ``--simulate``);
``mpc4wis robot --interface socketcan --channel can0 --commands ...``
    drives the real robot.

:func:`register` adds both subcommands to an :mod:`argparse` subparsers object.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mpc4wis.can.bus import (
    DEFAULT_MULTICAST_GROUP,
    DEFAULT_MULTICAST_PORT,
    INTERFACES,
    open_bus,
)
from mpc4wis.can.config import load_robot_file
from mpc4wis.cli.common import check_output, check_port
from mpc4wis.errors import BusFaultError, ConfigurationError, check_positive
from mpc4wis.model import POLICIES

__all__ = ["register"]

_READY = "drives-sim: ready"


def _add_bus_arguments(parser: argparse.ArgumentParser, interfaces: Sequence[str]) -> None:
    parser.add_argument(
        "--interface",
        choices=interfaces,
        default=interfaces[0],
        help=f"python-can interface (default {interfaces[0]})",
    )
    parser.add_argument(
        "--channel",
        default=None,
        help="channel: virtual name, multicast group "
        f"(default {DEFAULT_MULTICAST_GROUP}) or SocketCAN device (can0)",
    )
    parser.add_argument(
        "--port",
        type=int,
        default=DEFAULT_MULTICAST_PORT,
        help=f"UDP port of the multicast bus (default {DEFAULT_MULTICAST_PORT})",
    )
    parser.add_argument(
        "--robot",
        type=Path,
        default=None,
        help="robot TOML with an optional [can] table (default: paper robot)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the simulated plant")


def register(subparsers: Any) -> None:
    """Add the ``robot`` and ``drives-sim`` subcommands to an argparse subparsers object."""
    robot = subparsers.add_parser(
        "robot",
        help="run the 100 Hz CAN loop (simulated drives, or the real robot)",
        description="Run the real-time CAN loop: feedback -> odometry -> motion controller "
        "-> drive commands. Prints the cycle statistics and the safety events on exit.",
    )
    _add_bus_arguments(robot, INTERFACES)
    robot.add_argument(
        "--simulate",
        action="store_true",
        help="simulate the drives (in this process on 'virtual', in a second process otherwise)",
    )
    src = robot.add_mutually_exclusive_group(required=True)
    src.add_argument("--commands", type=Path, help="scripted commands TOML ([[segments]])")
    src.add_argument(
        "--udp-commands",
        type=int,
        metavar="PORT",
        help="take JSON velocity commands from UDP 127.0.0.1:PORT",
    )
    robot.add_argument(
        "--repeat",
        action="store_true",
        help="loop the scripted commands (with --duration-s for a long run)",
    )
    robot.add_argument(
        "--duration-s",
        type=float,
        default=None,
        help="stop after this run time (default: when the commands end)",
    )
    robot.add_argument(
        "--log",
        type=Path,
        default=None,
        help="log every frame (python-can Logger: .asc, .blf, .csv, .log or .trc)",
    )
    robot.add_argument(
        "--record",
        type=Path,
        default=None,
        metavar="RUN.mcap",
        help="record odometry, joints, commands and events as MCAP (ROS 2 messages)",
    )
    robot.add_argument(
        "--policy",
        default=None,
        choices=POLICIES,
        help="the flip manager's policy (default: the --config file's, else sticky)",
    )
    robot.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="PARAMS.toml",
        help="a parameter file: its policy and [flip_manager] settings",
    )
    robot.add_argument(
        "--rt-priority",
        type=int,
        default=None,
        metavar="PRIO",
        help="request SCHED_FIFO at this priority (1..99)",
    )
    robot.add_argument(
        "--clear-errors", action="store_true", help="send Clear_Errors before arming"
    )
    robot.add_argument("--json", action="store_true", help="print the report as JSON")
    robot.set_defaults(func=_cmd_robot)

    sim = subparsers.add_parser(
        "drives-sim",
        help="run only the simulated drives (for a second-process loop)",
        description="Simulate the drive controllers on a bus until interrupted.",
    )
    _add_bus_arguments(sim, ("udp_multicast", "socketcan"))
    sim.add_argument(
        "--duration-s",
        type=float,
        default=None,
        help="exit after this long (default: until SIGINT/SIGTERM)",
    )
    sim.add_argument("--json", action="store_true", help="print the final state as JSON")
    sim.set_defaults(func=_cmd_drives_sim)


def _cmd_drives_sim(args: argparse.Namespace) -> int:
    from mpc4wis.can.sim_drives import SimulatedDrives

    check_port(args.port, "--port")
    robot, settings = load_robot_file(args.robot)
    bus = open_bus(args.interface, args.channel, args.port)
    done = threading.Event()

    def stop(signum: int, frame: Any) -> None:
        done.set()

    previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    sim = SimulatedDrives(bus, robot, settings, seed=args.seed, own_bus=True)
    try:
        sim.start()
        print(_READY, flush=True)
        done.wait(timeout=args.duration_s)
    finally:
        sim.close()
        for s, handler in previous.items():
            signal.signal(s, handler)
    pose = [float(v) for v in sim.pose]
    state: dict[str, Any] = {
        "pose": pose,
        "axis_states": {str(k): v.name for k, v in sim.axis_states().items()},
        "axis_errors": {str(k): v for k, v in sim.axis_errors().items()},
        "counters": sim.counters.__dict__,
    }
    if args.json:
        print(json.dumps(state), flush=True)
    else:
        x, y, yaw = pose
        print(
            f"drives-sim: final pose x {x:.3f} m, y {y:.3f} m, yaw {math.degrees(yaw):.1f} deg;"
            f" counters {state['counters']}",
            flush=True,
        )
    return 0


def _spawn_drives(args: argparse.Namespace, channel: str | None) -> subprocess.Popen[str]:
    cmd = [
        sys.executable,
        "-m",
        "mpc4wis.cli",
        "drives-sim",
        "--interface",
        args.interface,
        "--port",
        str(args.port),
        "--seed",
        str(args.seed),
        "--json",
    ]
    if channel is not None:
        cmd += ["--channel", channel]
    if args.robot is not None:
        cmd += ["--robot", str(args.robot)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, start_new_session=True)
    assert proc.stdout is not None
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        if line.strip() == _READY:
            return proc
    proc.kill()
    proc.wait()
    raise BusFaultError(
        f"drives-sim: the simulated drives did not start on {args.interface} "
        f"(exit code {proc.returncode}); run `mpc4wis drives-sim --interface {args.interface}`"
        " by hand to see why"
    )


#: How long the loop waits for the drives' heartbeats to confirm a disarm [s].
_DISARM_WAIT_S = 1.0


def _stop_drives(proc: subprocess.Popen[str]) -> dict[str, Any] | None:
    proc.send_signal(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=10.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        return None
    for line in reversed(out.splitlines()):
        if line.startswith("{"):
            parsed: dict[str, Any] = json.loads(line)
            return parsed
    return None


#: The frame-log formats python-can writes without extra packages.
_LOG_SUFFIXES = (".asc", ".blf", ".csv", ".log", ".trc")


def _check_robot_arguments(args: argparse.Namespace) -> None:
    """Refuse bad ports and output paths before a bus opens or a drive arms."""
    check_port(args.port, "--port")
    if args.udp_commands is not None:
        check_port(args.udp_commands, "--udp-commands", minimum=0)
    if args.duration_s is not None:
        check_positive(args.duration_s, "--duration-s")
    check_output(args.log, _LOG_SUFFIXES, "--log")
    check_output(args.record, (".mcap",), "--record")
    if args.interface == "virtual" and not args.simulate:
        raise ConfigurationError(
            "--interface virtual: nothing else is on an in-process virtual bus; add --simulate"
        )


def _cmd_robot(args: argparse.Namespace) -> int:
    from mpc4wis.can.driver import DriveBus
    from mpc4wis.can.loop import CanLoop, LoopSettings, run_virtual, velocity_stack
    from mpc4wis.can.sources import ScriptedSource, UdpJsonSource
    from mpc4wis.flip_manager import FlipManager
    from mpc4wis.planning.params import load_params
    from mpc4wis.planning.registry import make_flip_manager
    from mpc4wis.stack import VelocitySource

    _check_robot_arguments(args)
    robot, settings = load_robot_file(args.robot)
    loop_settings = LoopSettings(
        realtime_priority=args.rt_priority, clear_errors_on_arm=args.clear_errors
    )
    udp: UdpJsonSource | None = None
    source: VelocitySource
    if args.commands is not None:
        source = ScriptedSource.from_toml(args.commands, repeat=args.repeat)
    else:
        udp = UdpJsonSource("127.0.0.1", args.udp_commands)
        source = udp
        print(
            f"robot: listening for JSON commands on udp://127.0.0.1:{udp.address[1]}",
            file=sys.stderr,
        )
    extra: dict[str, Any] = {}
    params = load_params(args.config) if args.config is not None else None
    if params is None:
        fm = FlipManager(robot, args.policy or "sticky")
    else:
        fm = make_flip_manager(params, robot, args.policy)
    stack = velocity_stack(robot, source, settings, fm)
    recorder = None
    if args.record is not None:
        from mpc4wis.can.recording import LoopRecorder

        recorder = LoopRecorder(args.record, robot, stack.flip_manager)
    try:
        if args.interface == "virtual":
            result = run_virtual(
                robot,
                stack,
                can_settings=settings,
                cycle_hook=recorder,
                duration_s=args.duration_s,
                loop_settings=loop_settings,
                frame_log=args.log,
                seed=args.seed,
                channel=args.channel,
            )
            report = result.report
            extra["true_pose"] = [float(v) for v in result.true_pose]
        else:
            proc = _spawn_drives(args, args.channel) if args.simulate else None
            try:
                bus = open_bus(args.interface, args.channel, args.port)
                # Not started here: CanLoop.run starts the receive thread after asking for
                # SCHED_FIFO, so that the thread inherits the loop's priority.
                drives = DriveBus(bus, settings, frame_log=args.log, own_bus=True)
                try:
                    loop = CanLoop(robot, drives, stack, loop_settings, cycle_hook=recorder)
                    report = loop.run(args.duration_s)
                    # The IDLE requests are sent; before the bus (and the simulated
                    # drives) close, wait for every heartbeat to confirm them.
                    extra["disarm_confirmed"] = drives.wait_disarmed(_DISARM_WAIT_S)
                    if not extra["disarm_confirmed"]:
                        print(
                            "robot: not every axis reported IDLE within "
                            f"{_DISARM_WAIT_S:g} s of the disarm; check the drives",
                            file=sys.stderr,
                        )
                finally:
                    drives.close()
            finally:
                if proc is not None:
                    sim_state = _stop_drives(proc)
                    if sim_state is not None:
                        extra["true_pose"] = sim_state["pose"]
                        extra["sim"] = sim_state
    finally:
        if udp is not None:
            udp.close()
        if recorder is not None:
            recorder.close()
            extra["recording"] = str(args.record)
    extra["robot"] = {"name": robot.name, "sha256": robot.digest}
    if args.json:
        print(json.dumps({**report.to_dict(), **extra}, indent=2))
    else:
        print(f"robot {robot.name} ({robot.digest})")
        print(report.format_text())
        if "true_pose" in extra:
            x, y, yaw = extra["true_pose"]
            print(f"simulated true pose x {x:.3f} m, y {y:.3f} m, yaw {math.degrees(yaw):.1f} deg")
    return 1 if report.faults else 0
