"""``mpc4wis robot`` with the drives in a second process: the child never outlives it.

Each test starts ``robot --interface udp_multicast --simulate`` as a subprocess, watches
the bus (loopback only) to know what the robot is doing, signals it at one moment and
measures, with a pidfd taken before the signal, how long the drive simulator survives.
"""

from __future__ import annotations

import os
import queue
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
import pytest

from mpc4wis.can.bus import open_bus
from mpc4wis.can.protocol import Cmd
from mpc4wis.cli import robot as robot_cli
from mpc4wis.model import Robot

pytestmark = [
    pytest.mark.realtime,  # against the wall clock: run apart from parallel tests
    pytest.mark.skipif(
        not hasattr(os, "pidfd_open"), reason="needs pidfd_open (Linux >= 5.3) to time the child"
    ),
]

REPO = Path(__file__).resolve().parents[1]
#: How long the drive simulator may outlive a signalled or killed robot [s].
CHILD_EXIT_BOUND_S = 1.0
#: How long a step of the robot's start-up may take on a loaded machine [s].
STARTUP_S = 60.0


@dataclass
class RobotRun:
    """A ``robot`` subprocess, its stderr lines and the bus frames seen while it runs."""

    proc: subprocess.Popen[str]
    bus: can.BusABC
    stdout: Path
    lines: queue.Queue[str] = field(default_factory=queue.Queue)
    stderr: list[str] = field(default_factory=list)

    def line(self, prefix: str, timeout_s: float = STARTUP_S) -> str:
        """Return the first stderr line starting with ``prefix``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                text = self.lines.get(timeout=0.05)
            except queue.Empty:
                if self.proc.poll() is not None and self.lines.empty():
                    break
                continue
            if text.startswith(prefix):
                return text
        raise AssertionError(f"no {prefix!r} on stderr: {self.stderr}")

    def frame(self, match: Callable[[can.Message], bool], timeout_s: float = STARTUP_S) -> None:
        """Wait for a frame on the bus that ``match`` accepts."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.bus.recv(0.05)
            if msg is not None and match(msg):
                return
            assert self.proc.poll() is None, f"robot exited early: {self.stderr}"
        raise AssertionError("the frame did not come")


def _read_lines(stream: object, run: RobotRun) -> None:
    for text in stream:  # type: ignore[attr-defined]
        run.stderr.append(text)
        run.lines.put(text)


def _is_heartbeat(msg: can.Message) -> bool:
    return msg.arbitration_id & 0x1F == Cmd.HEARTBEAT


def _is_motion(msg: can.Message) -> bool:
    """A non-zero velocity command from the loop: it is running the mission."""
    if msg.arbitration_id & 0x1F != Cmd.SET_INPUT_VEL or len(msg.data) < 4:
        return False
    return abs(struct.unpack_from("<f", bytes(msg.data))[0]) > 1e-6


@pytest.fixture
def port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@pytest.fixture
def robot_run(tmp_path: Path, port: int) -> Iterator[RobotRun]:
    """Start the robot; afterwards kill whatever of it is left, even after a failure."""
    try:
        bus = open_bus("udp_multicast", None, port)
    except Exception as exc:
        pytest.skip(f"UDP multicast on the loopback interface is not available here: {exc}")
    robot_file = tmp_path / "robot.toml"
    # A generous feedback timeout: the machine may be loaded, the run must not stop early.
    robot_file.write_text(
        Robot.paper().to_toml()
        + "\n[can]\nfeedback_timeout_s = 0.25\nmax_feedback_latency_s = 0.1\n",
        encoding="utf-8",
    )
    commands = tmp_path / "commands.toml"
    commands.write_text("[[segments]]\nduration_s = 1.0\nvx = 0.2\n", encoding="utf-8")
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
    }
    cmd = [
        sys.executable,
        "-m",
        "mpc4wis.cli",
        "robot",
        "--interface",
        "udp_multicast",
        "--port",
        str(port),
        "--simulate",
        "--commands",
        str(commands),
        "--repeat",
        "--duration-s",
        "120",
        "--robot",
        str(robot_file),
    ]
    stdout = tmp_path / "stdout.txt"
    with stdout.open("w", encoding="utf-8") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.PIPE, text=True, env=env)
    run = RobotRun(proc, bus, stdout)
    reader = threading.Thread(target=_read_lines, args=(proc.stderr, run), daemon=True)
    reader.start()
    try:
        yield run
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        reader.join(timeout=5.0)
        assert proc.stderr is not None
        proc.stderr.close()
        bus.shutdown()


@dataclass
class Child:
    """The drive simulator, held by a pidfd: no confusion with a reused pid."""

    pid: int
    fd: int

    def exited_within(self, timeout_s: float) -> float | None:
        """Return the seconds until the process exits, or None if it still runs."""
        start = time.monotonic()
        readable, _, _ = select.select([self.fd], [], [], timeout_s)
        return time.monotonic() - start if readable else None


@pytest.fixture
def child_of() -> Iterator[Callable[[RobotRun], Child]]:
    """Find the drive simulator from the robot's stderr; kill it at the end if it is left."""
    children: list[Child] = []

    def find(run: RobotRun) -> Child:
        pid = int(run.line(robot_cli._CHILD_PID).split()[-1])
        child = Child(pid, os.pidfd_open(pid))
        children.append(child)
        with open(f"/proc/{pid}/stat", encoding="ascii") as f:
            stat = f.read().rsplit(")", 1)[1].split()
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            argv = f.read().split(b"\0")
        assert b"drives-sim" in argv and int(stat[1]) == run.proc.pid  # ppid
        assert int(stat[2]) == pid != os.getpgid(run.proc.pid)  # a process group of its own
        return child

    yield find
    for child in children:
        if child.exited_within(0) is None:
            signal.pidfd_send_signal(child.fd, signal.SIGKILL)
        os.close(child.fd)


def _signal_and_time(run: RobotRun, child: Child, sig: signal.Signals) -> float:
    run.proc.send_signal(sig)
    elapsed = child.exited_within(CHILD_EXIT_BOUND_S)
    assert elapsed is not None, f"drives-sim still runs {CHILD_EXIT_BOUND_S} s after {sig.name}"
    print(f"{sig.name}: drives-sim exited {elapsed * 1000:.0f} ms after the signal")
    return elapsed


def test_sigkill_while_the_child_starts(robot_run: RobotRun, child_of) -> None:
    child = child_of(robot_run)  # its interpreter is still importing
    _signal_and_time(robot_run, child, signal.SIGKILL)


def test_sigkill_while_preparing(robot_run: RobotRun, child_of) -> None:
    child = child_of(robot_run)
    robot_run.frame(_is_heartbeat)  # the drives run; the robot opens its bus, builds the loop
    _signal_and_time(robot_run, child, signal.SIGKILL)


def test_sigkill_mid_run(robot_run: RobotRun, child_of) -> None:
    child = child_of(robot_run)
    robot_run.frame(_is_motion)
    _signal_and_time(robot_run, child, signal.SIGKILL)


@pytest.mark.parametrize("moment", ["child starting", "drives ready"])
def test_early_sigterm_stops_the_child_and_exits(
    robot_run: RobotRun, child_of, moment: str
) -> None:
    child = child_of(robot_run)
    if moment == "drives ready":
        robot_run.frame(_is_heartbeat)
    _signal_and_time(robot_run, child, signal.SIGTERM)
    assert robot_run.proc.wait(timeout=10.0) == 128 + signal.SIGTERM
    robot_run.line("robot: SIGTERM: stopped outside the loop's run", timeout_s=5.0)


def test_sigterm_mid_run_is_a_controlled_stop(robot_run: RobotRun, child_of) -> None:
    child = child_of(robot_run)
    robot_run.frame(_is_motion)
    robot_run.proc.send_signal(signal.SIGTERM)
    # The loop stops the wheels, disarms and waits for the heartbeats, then the child goes.
    assert robot_run.proc.wait(timeout=30.0) in (0, 1)
    assert child.exited_within(0) is not None
    assert "SIGTERM: controlled stop" in robot_run.stdout.read_text(encoding="utf-8")


def test_the_child_polls_its_parent_pid() -> None:
    done = threading.Event()
    watcher = threading.Thread(target=robot_cli._watch_parent, args=(os.getppid(), done))
    watcher.start()
    try:
        assert not done.wait(3 * robot_cli._PARENT_POLL_S)  # the parent is there
    finally:
        done.set()
        watcher.join()
    done = threading.Event()
    gone = os.getppid() + 1  # not our parent: as if it had died and we were adopted
    start = time.monotonic()
    robot_cli._watch_parent(gone, done)
    assert done.is_set() and time.monotonic() - start < 2 * robot_cli._PARENT_POLL_S + 0.5


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_spawn_sets_the_death_signal_and_a_session_before_exec() -> None:
    probe = (
        "import ctypes, os\n"
        "v = ctypes.c_int()\n"
        "ctypes.CDLL(None).prctl(2, ctypes.byref(v), 0, 0, 0)  # PR_GET_PDEATHSIG\n"
        "print(v.value, os.getsid(0) == os.getpid(), flush=True)\n"
    )
    with robot_cli._Lifetime() as lifetime:
        proc = lifetime.spawn([sys.executable, "-c", probe])
        assert proc.stdout is not None
        answer = proc.stdout.readline().split()
        proc.wait(timeout=30.0)
    assert answer == [str(int(signal.SIGTERM)), "True"]
    assert proc.stdout.closed  # the lifetime closed what it started


@pytest.mark.parametrize("option", [("--udp-host", "0.0.0.0"), ("--udp-commands", "5600")])
def test_the_udp_command_socket_is_gone(tmp_path: Path, capsys, option: tuple[str, str]) -> None:
    from mpc4wis.cli import main

    commands = tmp_path / "c.toml"
    commands.write_text("[[segments]]\nduration_s = 0.1\n", encoding="utf-8")
    args = ["robot", "--interface", "virtual", "--simulate"]
    if option[0] == "--udp-host":
        args += ["--commands", str(commands)]
    assert main([*args, *option]) == 2
    err = capsys.readouterr().err
    assert "the UDP/JSON command socket is gone" in err and "mpc4wis ros2 --mode filter" in err


def test_drives_sim_in_a_scenario_world_publishes_fixes(port: int, capsys) -> None:
    import json

    from mpc4wis.cli import main
    from mpc4wis.io.pose_link import parse_fix
    from mpc4wis.sim.robot_world import SimWorld

    if not _multicast_available(port):
        pytest.skip("UDP multicast on the loopback interface is not available here")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(5.0)
        pose_port = int(rx.getsockname()[1])
        args = ["drives-sim", "--interface", "udp_multicast", "--port", str(port)]
        world = ["--scenario", "maze", "--seed", "3", "--pose-port", str(pose_port)]
        assert main([*args, *world, "--duration-s", "0.6", "--json"]) == 0
        fix = parse_fix(rx.recv(65536), 0.0)
    state = json.loads(capsys.readouterr().out.splitlines()[-1])
    start = SimWorld("maze", Robot.paper(), 3).world.start_pose
    # Idle drives: the robot stays at the simulator's start pose for that seed.
    assert abs(fix.pose[0] - start[0]) + abs(fix.pose[1] - start[1]) < 0.2
    assert fix.covariance.shape == (3, 3) and fix.covariance[0, 0] > 0.0
    metrics = state["world"]
    assert metrics["scenario"] == "maze" and metrics["seed"] == 3
    assert metrics["steps"] > 10 and metrics["collisions"] == 0
    assert 0.0 < metrics["min_clearance_m"] < 10.0
    assert metrics["true_pose"] == state["pose"]
    assert max(abs(a - b) for a, b in zip(metrics["true_pose"], start, strict=True)) < 0.01
    # A localisation needs a world.
    assert main([*args, "--pose-port", str(pose_port), "--duration-s", "0"]) == 2
    assert "--pose-port: the localisation needs a world" in capsys.readouterr().err


def _multicast_available(port: int) -> bool:
    try:
        bus = open_bus("udp_multicast", None, port)
    except Exception:
        return False
    bus.shutdown()
    return True


class _Recorder:
    """A lifetime whose children only say that they are ready."""

    def __init__(self) -> None:
        self.cmds: list[list[str]] = []

    def spawn(self, cmd: list[str]) -> subprocess.Popen[str]:
        self.cmds.append(list(cmd))
        script = f"print({robot_cli._READY!r}, flush=True)"
        return subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)


@pytest.mark.parametrize("world", [True, False])
def test_spawn_drives_passes_the_world_through(world: bool) -> None:
    import argparse

    args = argparse.Namespace(
        interface="udp_multicast",
        port=4000,
        multicast_interface="lo",
        seed=5,
        channel=None,
        robot=None,
        sim_watchdog_s=None,
    )
    if world:
        args.scenario, args.pose_port = "figure-8", 4100
        args.plant, args.profile = "mujoco", "physical"
    lifetime = _Recorder()
    proc = robot_cli._spawn_drives(args, lifetime)  # type: ignore[arg-type]
    proc.wait(timeout=30.0)
    assert proc.stdout is not None
    proc.stdout.close()
    (cmd,) = lifetime.cmds
    if world:
        assert cmd[-4:] == ["--scenario", "figure-8", "--pose-port", "4100"]
        assert cmd[cmd.index("--plant") + 1] == "mujoco"
        assert cmd[cmd.index("--profile") + 1] == "physical"
    else:
        assert "--scenario" not in cmd and "--pose-port" not in cmd
        # options a caller leaves out are the defaults
        assert cmd[cmd.index("--plant") + 1] == "kinematic"
