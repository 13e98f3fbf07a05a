"""The ``robot`` and ``drives-sim`` subcommands.

``mpc4wis robot --interface virtual --simulate --commands examples/commands.toml``
    runs the loop against simulated drives in this process;
``mpc4wis robot --interface udp_multicast --simulate --commands ...``
    starts ``mpc4wis drives-sim`` in a second process and talks to it over UDP multicast
    on the loopback interface (TTL 0: nothing leaves or enters the host);
``mpc4wis drives-sim --interface udp_multicast``
    runs only the simulated drives (start it first, then ``robot`` without ``--simulate``);
``mpc4wis robot --interface socketcan --channel can0 --commands ...``
    drives the real robot.

``robot`` handles SIGINT and SIGTERM from its start to its exit (:class:`_Lifetime`):
during the loop's run a signal is a controlled stop; before it, the start-up unwinds;
either way a drive simulator it started is stopped. That child also dies with its
parent when the parent is killed outright (``PR_SET_PDEATHSIG`` on Linux, and a poll of
its parent pid everywhere).

:func:`register` adds both subcommands to an :mod:`argparse` subparsers object.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import enum
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any, NoReturn, Protocol

from mpc4wis.can.bus import (
    DEFAULT_MULTICAST_GROUP,
    DEFAULT_MULTICAST_INTERFACE,
    DEFAULT_MULTICAST_PORT,
    INTERFACES,
    open_bus,
)
from mpc4wis.can.config import load_robot_file
from mpc4wis.cli.common import (
    add_loop_arguments,
    add_world_arguments,
    check_output,
    check_port,
    check_recording,
    loop_settings_from_args,
    physics_from_args,
    world_options,
)
from mpc4wis.cli.robot_mission import add_mission_arguments, check_mission_arguments
from mpc4wis.errors import BusFaultError, ConfigurationError, check_positive
from mpc4wis.model import POLICIES

__all__ = ["register"]

_READY = "drives-sim: ready"
#: The line ``robot`` writes to stderr when it has started the drive simulator.
_CHILD_PID = "robot: drives-sim pid"
#: How often a drive simulator checks that the process that started it still runs [s].
_PARENT_POLL_S = 0.1
#: How long a drive simulator gets to exit on a signal before it is killed [s].
_CHILD_GRACE_S = 1.0
#: ``prctl`` option: the signal the kernel sends a process when its parent exits.
_PR_SET_PDEATHSIG = 1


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
        "--multicast-interface",
        default=DEFAULT_MULTICAST_INTERFACE,
        metavar="IFACE",
        help="network interface of the multicast bus (default "
        f"{DEFAULT_MULTICAST_INTERFACE}: this machine only; another one, e.g. eth0, "
        "puts the bus on that link with TTL 1)",
    )
    parser.add_argument(
        "--robot",
        type=Path,
        default=None,
        help="robot TOML with an optional [can] table (default: paper robot)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the simulated plant")
    add_world_arguments(parser)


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
    src.add_argument(
        "--planner",
        metavar="NAME",
        help="drive to goals with this planner of the registry (follow, baseline-1/2, "
        "aug-DWA-1..4, mpc-osqp, mpc-daqp, ...; `mpc4wis config --list`): give the goals "
        "with --scenario, --map with --goals or --goal, or --goal alone",
    )
    src.add_argument("--commands", type=Path, help="scripted commands TOML ([[segments]])")
    # Live commands come over ROS 2 now; the old UDP/JSON option says where they went.
    src.add_argument("--udp-commands", type=int, metavar="PORT", help=argparse.SUPPRESS)
    add_mission_arguments(robot)
    robot.add_argument("--udp-host", default=None, metavar="ADDR", help=argparse.SUPPRESS)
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
        help="record odometry, tf, joints, commands and events as ROS 2 MCAP (a .mcap file, "
        "or a rosbag2 bag directory when the path has no suffix)",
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
        help="a parameter file: its policy and [flip_manager] settings (with --planner: "
        "the planner's parameters as well)",
    )
    add_loop_arguments(robot)
    _add_watchdog_argument(robot, "the simulated drives' (with --simulate)")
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
    sim.add_argument(
        "--parent-pid",
        type=int,
        default=None,
        metavar="PID",
        help="run as the child of process PID (robot --simulate passes its own): exit "
        "when it has gone, and skip the interpreter's teardown on exit",
    )
    sim.add_argument(
        "--scenario",
        default=None,
        metavar="NAME|PATH",
        help="put the drives in this scenario's world (a shipped name or a .toml file): the "
        "plant starts at its start pose, seeded from --seed as `simulate` seeds a run, and "
        "the final state carries the world's metrics (collisions, clearance, scrub)",
    )
    for option, metavar, what in (
        ("--map", "MAP", "a map (ROS .yaml or scenario-format .toml) as the world"),
        ("--goals", "GOALS.toml", "the goals of a --map world (or in place of a scenario's)"),
        ("--goal", "X,Y[,YAW_DEG]", "one goal (alone: an open-floor world)"),
        ("--start", "X,Y,YAW_DEG", "the world's start pose"),
    ):
        sim.add_argument(option, default=None, metavar=metavar, help=what)
    sim.add_argument(
        "--pose-port",
        type=int,
        default=None,
        metavar="PORT",
        help="send the scenario world's simulated localisation fixes (JSON datagrams) to "
        "127.0.0.1:PORT (needs --scenario)",
    )
    sim.add_argument("--json", action="store_true", help="print the final state as JSON")
    _add_watchdog_argument(sim, "the drives'")
    sim.set_defaults(func=_cmd_drives_sim)


def _add_watchdog_argument(parser: Any, whose: str) -> None:
    parser.add_argument(
        "--sim-watchdog-s",
        type=float,
        default=None,
        metavar="S",
        help=f"{whose} command watchdog in seconds (default [can].drive_watchdog_s, as on a "
        "set-up robot; 0 = off, as ODrive ships them)",
    )


def _sim_watchdog_s(args: argparse.Namespace, settings: Any) -> float | None:
    """Return the simulated drives' watchdog [s] from the options (None = off)."""
    value = args.sim_watchdog_s
    if value is None:
        return float(settings.drive_watchdog_s)
    if not math.isfinite(value) or value < 0:
        raise ConfigurationError(
            f"--sim-watchdog-s: expected a timeout in seconds >= 0 (0 = off), got {value!r}"
        )
    return float(value) if value > 0 else None


# -- the drive simulator's process ----------------------------------------------------------
def _prctl() -> Callable[..., int] | None:
    """Return libc's ``prctl`` (looked up once, before any fork), or None off Linux."""
    if not sys.platform.startswith("linux"):
        return None
    prctl: Callable[..., int] = ctypes.CDLL(None, use_errno=True).prctl
    return prctl


def _set_death_signal(prctl: Callable[..., int], parent_pid: int) -> None:
    """Have the kernel send SIGTERM to this process when its parent exits.

    The kernel does so when the parent *thread* that forked this process ends: ``robot``
    starts the simulator from its main thread, whose end is the process's. A parent that
    died before the call is not reported any more; hence the check afterwards.
    """
    prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    if os.getppid() != parent_pid:
        os._exit(1)


def _watch_parent(parent_pid: int, done: threading.Event) -> None:
    """Set ``done`` when the parent has gone (its orphans are adopted: a new ppid)."""
    while not done.wait(_PARENT_POLL_S):
        if os.getppid() != parent_pid:
            done.set()


def _follow_parent(parent_pid: int, done: threading.Event) -> None:
    """End this drive simulator with its parent, however the parent ends."""
    if os.getppid() != parent_pid:
        raise ConfigurationError(
            f"--parent-pid {parent_pid}: not the parent of this process (or it has gone)"
        )
    prctl = _prctl()
    if prctl is not None:  # robot has already set it before exec; others may not have
        _set_death_signal(prctl, parent_pid)
    # The portable fallback, and a second line where the signal is lost or ignored.
    threading.Thread(
        target=_watch_parent, args=(parent_pid, done), name="parent-watch", daemon=True
    ).start()


#: How often the localisation publisher polls the world's pose source [s].
_POSE_POLL_S = 0.01


def _world(args: argparse.Namespace, robot: Any) -> Any:
    """Return the ``--scenario`` world (a :class:`~mpc4wis.sim.robot_world.SimWorld`) or None."""
    pieces = {k: getattr(args, k, None) for k in ("map", "goals", "goal", "start")}
    if any(v is not None for v in pieces.values()):
        from mpc4wis.sim.missions import load_mission
        from mpc4wis.sim.robot_world import SimWorld

        mission = load_mission(
            scenario=args.scenario,
            map_path=pieces["map"],
            goals_path=pieces["goals"],
            goal=pieces["goal"],
            start=pieces["start"],
        )
        return SimWorld(mission, robot, args.seed, **world_options(args))
    if args.scenario is None:
        if args.pose_port is not None:
            raise ConfigurationError(
                "--pose-port: the localisation needs a world; add --scenario NAME|PATH"
            )
        return None
    from mpc4wis.sim.robot_world import SimWorld

    return SimWorld(args.scenario, robot, args.seed, **world_options(args))


def _publish_poses(world: Any, port: int, done: threading.Event) -> threading.Thread:
    """Start a thread that sends the world's localisation fixes to 127.0.0.1:``port``.

    The fixes are stamped with ``time.perf_counter`` (the drives' clock; on Linux the
    monotonic clock every process on the machine shares).
    """
    from mpc4wis.io.pose_link import UdpPosePublisher

    publisher = UdpPosePublisher(port)
    source = world.pose_source(clock_start_s=time.perf_counter())

    def run() -> None:
        try:
            while not done.wait(_POSE_POLL_S):
                now = time.perf_counter()
                for fix in source.poll(now):
                    publisher.publish(fix, now)
        finally:
            source.close()
            publisher.close()

    thread = threading.Thread(target=run, name="pose-publisher", daemon=True)
    thread.start()
    return thread


def _cmd_drives_sim(args: argparse.Namespace) -> int:
    from mpc4wis.can.sim_drives import SimulatedDrives

    check_port(args.port, "--port")
    if args.pose_port is not None:
        check_port(args.pose_port, "--pose-port")
    done = threading.Event()

    def stop(signum: int, frame: FrameType | None) -> None:
        done.set()

    # First of all, so that a signal while the bus opens still ends the process cleanly.
    previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        if args.parent_pid is not None:
            _follow_parent(args.parent_pid, done)
        robot, settings = load_robot_file(args.robot)
        world = _world(args, robot)
        bus = open_bus(args.interface, args.channel, args.port, args.multicast_interface)
        sim = SimulatedDrives(
            bus,
            robot,
            settings,
            physics=physics_from_args(args, robot, world),
            seed=args.seed,
            own_bus=True,
            watchdog_s=_sim_watchdog_s(args, settings),
        )
        poses_done = threading.Event()
        poses: threading.Thread | None = None
        try:
            sim.start()
            if args.pose_port is not None:
                poses = _publish_poses(world, args.pose_port, poses_done)
            print(_READY, flush=True)
            done.wait(timeout=args.duration_s)
        finally:
            poses_done.set()
            if poses is not None:
                poses.join(timeout=1.0)
            sim.close()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    if args.parent_pid is not None:
        _exit_child(sim, args.json, args.parent_pid, world)
    _print_sim_state(sim, args.json, world)
    return 0


def _exit_child(sim: Any, as_json: bool, parent_pid: int, world: Any = None) -> NoReturn:
    """End a drive simulator that ``robot`` started, its bus already closed.

    The final state goes to the parent if it still runs. Then the process ends without
    the interpreter's teardown of the ~1300 modules the simulation loaded (half a
    second): that would only delay the parent's exit, or an orphan's end.
    """
    if os.getppid() == parent_pid:
        with contextlib.suppress(BrokenPipeError):
            _print_sim_state(sim, as_json, world)
    with contextlib.suppress(OSError):
        sys.stderr.flush()
    os._exit(0)


def _print_sim_state(sim: Any, as_json: bool, world: Any = None) -> None:
    pose = [float(v) for v in sim.pose]
    state: dict[str, Any] = {
        "pose": pose,
        "axis_states": {str(k): v.name for k, v in sim.axis_states().items()},
        "axis_errors": {str(k): v for k, v in sim.axis_errors().items()},
        "counters": sim.counters.__dict__,
    }
    if world is not None:
        state["world"] = {"scenario": world.world.name, "seed": world.seed, **world.metrics()}
    if as_json:
        print(json.dumps(state), flush=True)
        return
    x, y, yaw = pose
    print(
        f"drives-sim: final pose x {x:.3f} m, y {y:.3f} m, yaw {math.degrees(yaw):.1f} deg;"
        f" counters {state['counters']}",
        flush=True,
    )
    if world is not None:
        w = state["world"]
        print(
            f"drives-sim: world {w['scenario']} seed {w['seed']}: {w['collisions']} collisions,"
            f" min clearance {w['min_clearance_m']:.3f} m, scrub {w['scrub_m']:.3f} m,"
            f" distance {w['distance_m']:.2f} m",
            flush=True,
        )


# -- the robot process's lifetime -------------------------------------------------------------
class _Terminated(BaseException):
    """A signal outside the loop's run: unwinds the command.

    A BaseException, like KeyboardInterrupt, so that no ``except Exception`` on the way
    swallows it.
    """

    def __init__(self, signum: int) -> None:
        self.signum = signum
        super().__init__(signal.Signals(signum).name)


class _Stoppable(Protocol):
    def request_stop(self, reason: str = ...) -> None: ...


class _Phase(enum.Enum):
    STARTING = "starting"  # a signal unwinds the start-up
    RUNNING = "running"  # a signal asks the loop for a controlled stop
    STOPPING = "stopping"  # a signal hurries the children; the shutdown goes on


class _Lifetime:
    """SIGINT / SIGTERM handling for the whole ``robot`` command, and its children.

    :meth:`CanLoop.run` installs its own handlers while it runs; these cover every moment
    before and after, and make sure that every child started through :meth:`spawn` has
    ended when the command leaves the ``with`` block.
    """

    def __init__(self) -> None:
        self.phase = _Phase.STARTING
        self.children: list[subprocess.Popen[str]] = []
        self.signals: list[str] = []
        self._loop: _Stoppable | None = None
        self._held = 0
        self._pending: int | None = None
        self._previous: dict[signal.Signals, Any] = {}

    def __enter__(self) -> _Lifetime:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._on_signal)
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.phase = _Phase.STOPPING
        try:
            for proc in self.children:
                _end_child(proc)
        finally:
            for sig, handler in self._previous.items():
                signal.signal(sig, handler)

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.signals.append(signal.Signals(signum).name)
        if self.phase is _Phase.RUNNING and self._loop is not None:
            self._loop.request_stop(signal.Signals(signum).name)
        elif self.phase is _Phase.STOPPING:
            for proc in self.children:
                _signal_group(proc, signal.SIGTERM)
        elif self._held:
            self._pending = signum
        else:
            raise _Terminated(signum)

    @contextlib.contextmanager
    def _hold(self) -> Iterator[None]:
        """Keep a signal until the block has ended (a child is started *and* recorded)."""
        self._held += 1
        try:
            yield
        finally:
            self._held -= 1
        if not self._held and self._pending is not None:
            signum, self._pending = self._pending, None
            raise _Terminated(signum)

    @contextlib.contextmanager
    def running(self, loop: _Stoppable | None) -> Iterator[None]:
        """Pass signals to ``loop`` (None: the loop is run_virtual's own) in the block."""
        self._loop = loop
        if loop is not None:
            self.phase = _Phase.RUNNING
        try:
            yield
        finally:
            self._loop = None
            self.phase = _Phase.STOPPING

    def spawn(self, cmd: Sequence[str]) -> subprocess.Popen[str]:
        """Start ``cmd`` in a session of its own that ends with this process."""
        prctl = _prctl()
        parent_pid = os.getpid()
        preexec = None if prctl is None else lambda: _set_death_signal(prctl, parent_pid)
        with self._hold():
            proc = subprocess.Popen(
                cmd,
                stdout=subprocess.PIPE,
                text=True,
                # Its own session: a terminal's Ctrl-C reaches only this process, which
                # then stops the child itself, after the loop has disarmed.
                start_new_session=True,
                # Before exec, so that the child dies with this process even while its
                # interpreter is still importing. Safe beside this process's threads: it
                # only calls prctl and getppid (libc looked up before the fork).
                preexec_fn=preexec,
            )
            self.children.append(proc)
        return proc


def _signal_group(proc: subprocess.Popen[str], sig: signal.Signals) -> None:
    """Send ``sig`` to the child's process group (the child and anything it started)."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)


def _end_child(proc: subprocess.Popen[str]) -> None:
    """Make sure ``proc`` has ended: SIGTERM, then SIGKILL after :data:`_CHILD_GRACE_S`."""
    if proc.poll() is None:
        _signal_group(proc, signal.SIGTERM)
        try:
            proc.wait(_CHILD_GRACE_S)
        except subprocess.TimeoutExpired:
            _signal_group(proc, signal.SIGKILL)
            proc.wait()
    if proc.stdout is not None:
        proc.stdout.close()


def _spawn_drives(args: argparse.Namespace, lifetime: _Lifetime) -> subprocess.Popen[str]:
    world = world_options(args)
    cmd = [
        sys.executable,
        "-m",
        "mpc4wis.cli",
        "drives-sim",
        "--interface",
        args.interface,
        "--port",
        str(args.port),
        "--multicast-interface",
        args.multicast_interface,
        "--seed",
        str(args.seed),
        "--plant",
        world["plant"],
        "--profile",
        world["profile"],
        "--parent-pid",
        str(os.getpid()),
        "--json",
    ]
    if args.channel is not None:
        cmd += ["--channel", args.channel]
    if args.robot is not None:
        cmd += ["--robot", str(args.robot)]
    if args.sim_watchdog_s is not None:
        cmd += ["--sim-watchdog-s", repr(args.sim_watchdog_s)]
    # The robot's options may name a world for the drives (and where its poses go).
    scenario, pose_port = getattr(args, "scenario", None), getattr(args, "pose_port", None)
    if scenario is not None:
        cmd += ["--scenario", str(scenario)]
    for key in ("map", "goals", "goal", "start"):
        value = getattr(args, key, None)
        if value is not None:
            cmd += [f"--{key}", str(value)]
    if pose_port is not None:
        cmd += ["--pose-port", str(pose_port)]
    proc = lifetime.spawn(cmd)
    print(f"{_CHILD_PID} {proc.pid}", file=sys.stderr, flush=True)
    assert proc.stdout is not None
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        if line.strip() == _READY:
            return proc
    _end_child(proc)
    raise BusFaultError(
        f"drives-sim: the simulated drives did not start on {args.interface} "
        f"(exit code {proc.returncode}); run `mpc4wis drives-sim --interface {args.interface}`"
        " by hand to see why"
    )


#: How long the loop waits for the drives' heartbeats to confirm a disarm [s].
_DISARM_WAIT_S = 1.0


def _stop_drives(proc: subprocess.Popen[str]) -> dict[str, Any] | None:
    _signal_group(proc, signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=10.0)
    except subprocess.TimeoutExpired:
        _end_child(proc)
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
    if args.udp_commands is not None or args.udp_host is not None:
        raise ConfigurationError(
            "--udp-commands / --udp-host: the UDP/JSON command socket is gone; live velocity "
            "commands come over ROS 2: `mpc4wis ros2 --mode filter` (TwistStamped on "
            "/cmd_vel_in; --no-filter passes them through, --unstamped takes Twist)"
        )
    if args.duration_s is not None:
        check_positive(args.duration_s, "--duration-s")
    check_output(args.log, _LOG_SUFFIXES, "--log")
    check_recording(args.record, "--record")
    check_mission_arguments(args)
    if args.interface == "virtual" and not args.simulate:
        raise ConfigurationError(
            "--interface virtual: nothing else is on an in-process virtual bus; add --simulate"
        )


# -- the robot command -------------------------------------------------------------------------
def _cmd_robot(args: argparse.Namespace) -> int:
    try:
        with _Lifetime() as lifetime:
            return _run_robot(args, lifetime)
    except _Terminated as exc:
        print(
            f"robot: {exc}: stopped outside the loop's run; the drives are not armed and "
            "no drive simulator is left running",
            file=sys.stderr,
        )
        return 128 + exc.signum


def _run_robot(args: argparse.Namespace, lifetime: _Lifetime) -> int:
    from mpc4wis.can.loop import run_virtual, velocity_stack
    from mpc4wis.flip_manager import FlipManager
    from mpc4wis.planning.params import load_params
    from mpc4wis.planning.registry import make_flip_manager

    _check_robot_arguments(args)
    robot, settings = load_robot_file(args.robot)
    loop_settings = loop_settings_from_args(args, "robot")
    if args.planner is not None:
        from mpc4wis.cli.robot_mission import run_goal_mission

        watchdog = _sim_watchdog_s(args, settings)
        return run_goal_mission(
            args, lifetime, robot, settings, loop_settings, _run_on_bus, watchdog
        )
    from mpc4wis.can.sources import ScriptedSource

    source = ScriptedSource.from_toml(args.commands, repeat=args.repeat)
    extra: dict[str, Any] = {}
    recorder = None
    try:
        params = load_params(args.config) if args.config is not None else None
        if params is None:
            fm = FlipManager(robot, args.policy or "sticky")
        else:
            fm = make_flip_manager(params, robot, args.policy)
        stack = velocity_stack(robot, source, settings, fm)
        if args.record is not None:
            from mpc4wis.can.recording import LoopRecorder

            recorder = LoopRecorder(args.record, robot, stack.flip_manager)
        if args.interface == "virtual":
            with lifetime.running(None):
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
                    physics=physics_from_args(args, robot),
                    drive_watchdog_s=_sim_watchdog_s(args, settings),
                )
            report = result.report
            extra["true_pose"] = [float(v) for v in result.true_pose]
        else:
            report = _run_on_bus(
                args, lifetime, robot, settings, loop_settings, stack, recorder, extra
            )
    finally:
        if recorder is not None:
            recorder.close()
            extra["recording"] = str(args.record)
    extra["robot"] = {"name": robot.name, "sha256": robot.digest}
    _print_report(args, robot, report, extra)
    return 1 if report.faults else 0


def _run_on_bus(
    args: argparse.Namespace,
    lifetime: _Lifetime,
    robot: Any,
    settings: Any,
    loop_settings: Any,
    stack: Any,
    recorder: Any,
    extra: dict[str, Any],
    loop_options: dict[str, Any] | None = None,
) -> Any:
    """Run the loop on a real bus, with the drive simulator in a child when asked.

    ``loop_settings`` are the loop's :class:`~mpc4wis.can.loop.LoopSettings`
    (:func:`~mpc4wis.cli.common.loop_settings_from_args`).
    ``loop_options`` are further keyword arguments of :class:`~mpc4wis.can.loop.CanLoop`
    (a goal mission's pose source, start pose and status line).
    """
    from mpc4wis.can.driver import DriveBus
    from mpc4wis.can.endpoints import EndpointTable
    from mpc4wis.can.loop import CanLoop

    proc = _spawn_drives(args, lifetime) if args.simulate else None
    try:
        bus = open_bus(args.interface, args.channel, args.port, args.multicast_interface)
        # Not started here: CanLoop.run starts the receive thread after asking for
        # SCHED_FIFO, so that the thread inherits the loop's priority.
        drives = DriveBus(bus, settings, frame_log=args.log, own_bus=True)
        try:
            # the simulated drives answer with their own endpoint ids
            endpoints = EndpointTable.simulated() if args.simulate else None
            loop = CanLoop(
                robot,
                drives,
                stack,
                loop_settings,
                cycle_hook=recorder,
                endpoints=endpoints,
                **(loop_options or {}),
            )
            with lifetime.running(loop):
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
            # A signal before the run leaves the axes as they were: ask for IDLE anyway.
            if not drives.tx_closed:
                drives.disarm()
            drives.close()
    finally:
        lifetime.phase = _Phase.STOPPING
        if proc is not None:
            sim_state = _stop_drives(proc)
            if sim_state is not None:
                extra["true_pose"] = sim_state["pose"]
                extra["sim"] = sim_state
    return report


def _print_report(
    args: argparse.Namespace, robot: Any, report: Any, extra: dict[str, Any]
) -> None:
    if args.json:
        print(json.dumps({**report.to_dict(), **extra}, indent=2))
        return
    print(f"robot {robot.name} ({robot.digest})")
    print(report.format_text())
    if "true_pose" in extra:
        x, y, yaw = extra["true_pose"]
        print(f"simulated true pose x {x:.3f} m, y {y:.3f} m, yaw {math.degrees(yaw):.1f} deg")
