"""``mpc4wis ros2``: the CAN loop as a ROS 2 node, over DDS, with no ROS install.

``mpc4wis ros2 --mode filter --interface virtual --simulate``
    a steering-limit velocity filter downstream of any ROS 2 controller: commands on
    ``/cmd_vel_in`` (TwistStamped) come out inside the wheels' smooth set, or as a
    deliberate stop-and-flip, and drive the (simulated) robot; ``--no-filter`` sends them
    as they are (the comparison).
``mpc4wis ros2 --mode navigator --planner mpc-daqp --scenario maze --simulate``
    takes goals from ``/goal_pose`` and plans on the scenario's map (or ``/map``).
``mpc4wis ros2 --mode controller --planner mpc-daqp --scenario maze --simulate``
    follows the paths of ``/plan`` from any global planner with the chosen local planner.

Every mode publishes ``/odom``, ``/tf``, ``/tf_static``, ``/joint_states``, ``/cmd_vel``,
``/diagnostics`` and ``/discontinuity_events``; without ``--simulate`` the pose comes
from ``/amcl_pose`` (and ``/initialpose``). The DDS domain is ``ROS_DOMAIN_ID``; without
``CYCLONEDDS_URI`` the participant stays on the loopback interface (nothing leaves this
machine): export a Cyclone configuration for the robot's network, the same one as the
ROS 2 nodes it talks to.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from mpc4wis.cli.common import physics_from_args, world_options
from mpc4wis.errors import ConfigurationError

__all__ = ["register"]

MODES = ("filter", "controller", "navigator")


def register(subparsers: Any) -> None:
    """Add the ``ros2`` subcommand."""
    from mpc4wis.can.bus import INTERFACES
    from mpc4wis.cli.common import add_loop_arguments
    from mpc4wis.cli.robot import _add_bus_arguments, _add_watchdog_argument

    p = subparsers.add_parser(
        "ros2",
        help="run the CAN loop as a ROS 2 node over DDS (filter, controller, navigator)",
        description="Run the real-time CAN loop as a ROS 2 node: a steering-limit velocity "
        "filter for any controller, a local controller for /plan, or a navigator for "
        "/goal_pose. Publishes /odom, /tf, /tf_static, /joint_states, /cmd_vel, "
        "/diagnostics and /discontinuity_events.",
    )
    p.add_argument("--mode", choices=MODES, required=True, help="what the node does")
    _add_bus_arguments(p, INTERFACES)
    p.add_argument(
        "--simulate",
        action="store_true",
        help="simulate the drives (and with --scenario their world and localisation)",
    )
    p.add_argument(
        "--planner",
        default="mpc-daqp",
        metavar="NAME",
        help="the local planner of controller and navigator modes (default mpc-daqp)",
    )
    p.add_argument("--config", type=Path, default=None, metavar="PARAMS.toml")
    p.add_argument(
        "--scenario",
        default=None,
        metavar="NAME|PATH",
        help="the map, world and start pose: with --simulate the drives run in its world "
        "(walls, localisation, metrics); controller and navigator plan on its map (without "
        "it they wait for /map)",
    )
    p.add_argument(
        "--map-wait-s",
        type=float,
        default=10.0,
        help="controller / navigator without --scenario: how long to wait for /map [s]",
    )
    p.add_argument(
        "--start",
        default=None,
        metavar="X,Y,YAW_DEG",
        help="the start pose when no localisation gives one (simulated drives without "
        "--scenario; default the origin)",
    )
    p.add_argument(
        "--no-filter",
        action="store_true",
        help="filter mode: pass /cmd_vel_in to the flip manager unfiltered (for comparison)",
    )
    p.add_argument("--cmd-vel-in", default="/cmd_vel_in", metavar="TOPIC")
    p.add_argument(
        "--unstamped",
        action="store_true",
        help="velocity commands are geometry_msgs/Twist (default TwistStamped)",
    )
    p.add_argument(
        "--filter-rate-hz",
        type=float,
        default=20.0,
        help="filter mode: rate of the filter's tracker in [Hz] (default 20)",
    )
    p.add_argument(
        "--max-goals",
        type=int,
        default=None,
        metavar="N",
        help="controller / navigator: end the run once N goals are reached (default: run on)",
    )
    p.add_argument("--duration-s", type=float, default=None, help="end the run after this long")
    p.add_argument(
        "--executor",
        choices=("process", "thread"),
        default="process",
        help="where the planner or the filter runs beside the loop (default process)",
    )
    p.add_argument("--plan-rate-hz", type=float, default=5.0)
    p.add_argument("--policy", default=None, help="the flip manager's policy")
    add_loop_arguments(p)
    p.add_argument("--log", type=Path, default=None, help="log every CAN frame (python-can)")
    p.add_argument(
        "--record",
        type=Path,
        default=None,
        metavar="RUN.mcap",
        help="record the run in the ROS 2 MCAP profile (RUN without a suffix: a rosbag2 "
        "bag directory)",
    )
    _add_watchdog_argument(p, "the simulated drives' (with --simulate)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=_cmd_ros2)


def _check(args: argparse.Namespace) -> None:
    from mpc4wis.cli.common import check_recording

    check_recording(args.record, "--record")
    if args.scenario is not None and args.start is not None:
        raise ConfigurationError("--start: the scenario has its start pose")
    if args.mode == "filter":
        if args.max_goals is not None:
            raise ConfigurationError("--max-goals: only for controller, navigator")
        if args.scenario is not None and not args.simulate:
            raise ConfigurationError(
                "--scenario: in filter mode only the simulated drives' world (--simulate)"
            )
        if not (math.isfinite(args.filter_rate_hz) and 0 < args.filter_rate_hz <= 100):
            raise ConfigurationError("--filter-rate-hz: a rate in (0, 100] Hz")
    elif args.no_filter:
        raise ConfigurationError("--no-filter: only in filter mode")
    if args.max_goals is not None and args.max_goals < 1:
        raise ConfigurationError("--max-goals: at least 1")
    if not (math.isfinite(args.map_wait_s) and args.map_wait_s > 0):
        raise ConfigurationError("--map-wait-s: a positive number of seconds")


def _cmd_ros2(args: argparse.Namespace) -> int:
    from mpc4wis.cli.robot import _Lifetime, _Terminated

    _check(args)
    try:
        with _Lifetime() as lifetime:
            return _run(args, lifetime)
    except _Terminated as exc:
        print(f"ros2: {exc}: stopped before the loop ran", file=sys.stderr)
        return 128 + exc.signum


def _run(args: argparse.Namespace, lifetime: Any) -> int:
    from mpc4wis.can.config import load_robot_file
    from mpc4wis.ros2.participant import Ros2Participant, use_loopback_if_unset

    if use_loopback_if_unset():
        print(
            "ros2: CYCLONEDDS_URI is not set: DDS on the loopback interface only",
            file=sys.stderr,
        )
    robot, settings = load_robot_file(args.robot)
    with Ros2Participant() as participant:
        node = _Node(args, participant, robot, settings)
        try:
            report, extra = node.run(lifetime)
        finally:
            node.close()
    _print(args, robot, report, extra)
    short = args.max_goals is not None and extra.get("goals_reached", 0) < args.max_goals
    return 1 if report.faults or short else 0


class _Node:
    """The parts of one ``ros2`` run: stack, sources, publisher, world."""

    def __init__(self, args: argparse.Namespace, participant: Any, robot: Any, can: Any):
        from mpc4wis.can.odometry import WheelOdometry
        from mpc4wis.ros2.bridge import BridgeSettings, LoopPublisher, WallClock

        self.args, self.participant, self.robot, self.can = args, participant, robot, can
        self.wall = WallClock()
        self.bridge = BridgeSettings(cmd_vel_in=args.cmd_vel_in, stamped=not args.unstamped)
        self.cmd: Any = None
        self.latency = _Latency()
        self.goals: Any = None
        self.world: Any = None
        self.mission: Any = None
        self.stack = self._stack()
        # the topics and the recording read one integration of the joints and odometry
        wheels = WheelOdometry(robot)
        self.recorder: Any = None
        if args.record is not None:
            from mpc4wis.can.recording import LoopRecorder

            self.recorder = LoopRecorder(
                args.record, robot, self.stack.flip_manager, wheels=wheels
            )
        self.publisher = LoopPublisher(
            participant,
            robot,
            settings=self.bridge,
            wall=self.wall,
            extra_diagnostics=self._diagnostics,
            wheels=wheels,
        )

    def _stack(self) -> Any:
        from mpc4wis.can.loop import goal_stack, velocity_stack
        from mpc4wis.cli.common import params_from_args
        from mpc4wis.flip_manager import FlipManager
        from mpc4wis.planning.registry import make_flip_manager
        from mpc4wis.ros2.bridge import CmdVelSource

        args, robot = self.args, self.robot
        self._world()
        if args.mode == "filter":
            from mpc4wis.velocity_filter import VelocityFilter

            self.cmd = CmdVelSource(self.participant, self.bridge, wall=self.wall)
            fm = FlipManager(robot, args.policy or "sticky")
            vf = None if args.no_filter else VelocityFilter(robot)
            rate = None if args.no_filter else args.filter_rate_hz
            return velocity_stack(
                robot,
                self.cmd,
                self.can,
                fm,
                velocity_filter=vf,
                velocity_rate_hz=rate,
                executor=args.executor,
            )
        params = params_from_args(args)
        if self.mission is not None:
            costmap = self.mission.costmap
        else:
            from mpc4wis.ros2.missions import wait_for_map

            print(f"ros2: waiting up to {args.map_wait_s:g} s for /map", file=sys.stderr)
            costmap = wait_for_map(self.participant, args.map_wait_s)
        stack = goal_stack(
            robot,
            params,
            (),
            costmap,
            self.can,
            flip_manager=make_flip_manager(params, robot, args.policy),
            plan_rate_hz=args.plan_rate_hz,
            executor=args.executor,
            hold=True,
            max_goals=args.max_goals,
        )
        from mpc4wis.ros2.missions import GoalTopics

        self.goals = GoalTopics(self.participant, stack, args.mode, self.wall)
        return stack

    def _world(self) -> None:
        """Load the scenario and, for simulated drives on ``virtual``, its world."""
        args = self.args
        if args.scenario is None:
            return
        from mpc4wis.sim.scenarios import load_scenario

        self.mission = load_scenario(args.scenario)
        if args.simulate and args.interface == "virtual":
            from mpc4wis.sim.robot_world import SimWorld

            self.world = SimWorld(self.mission, self.robot, args.seed, **world_options(args))

    def _diagnostics(self) -> dict[str, Any]:
        out: dict[str, Any] = {"mode": self.args.mode}
        if self.stack.velocity_filter is not None:
            out.update({f"filter_{k}": v for k, v in self.stack.filter_statuses.items()})
        if self.cmd is not None:
            out.update({f"cmd_{k}": v for k, v in self.cmd.stats().items()})
        return out

    def hook(self, info: Any) -> None:
        """Take new goals, then publish (the loop's cycle hook)."""
        if self.goals is not None:
            self.goals.poll()
        if self.cmd is not None:
            self.latency.cycle(time.perf_counter(), self.stack, self.cmd)
        self.publisher(info)
        if self.recorder is not None:
            self.recorder(info)

    def run(self, lifetime: Any) -> tuple[Any, dict[str, Any]]:
        """Run the loop; return its report and the run's extra fields."""
        from mpc4wis.can.loop import run_virtual
        from mpc4wis.cli.common import loop_settings_from_args
        from mpc4wis.cli.robot import _run_on_bus, _sim_watchdog_s

        args = self.args
        extra: dict[str, Any] = {"mode": args.mode}
        loop_settings = loop_settings_from_args(args, "ros2")
        pose_source, options = self._pose()
        watchdog = _sim_watchdog_s(args, self.can)
        if args.interface == "virtual":
            if not args.simulate:
                raise ConfigurationError("--interface virtual: needs --simulate (no drives)")
            with lifetime.running(None):
                result = run_virtual(
                    self.robot,
                    self.stack,
                    can_settings=self.can,
                    cycle_hook=self.hook,
                    duration_s=args.duration_s,
                    loop_settings=loop_settings,
                    frame_log=args.log,
                    seed=args.seed,
                    channel=args.channel,
                    physics=physics_from_args(self.args, self.robot, self.world),
                    drive_watchdog_s=watchdog,
                    **options,
                )
            report = result.report
            if self.world is not None:
                extra["world"] = self.world.metrics()
        else:
            bus_args = argparse.Namespace(**{**vars(args), "record": None})
            report = _run_on_bus(
                bus_args,
                lifetime,
                self.robot,
                self.can,
                loop_settings,
                self.stack,
                self.hook,
                extra,
                options,
            )
        if pose_source is not None:
            extra["pose_topics"] = {"received": pose_source.received}
        extra["published"] = dict(self.publisher.counts)
        extra["publish_errors"] = self.publisher.errors
        if self.publisher.last_error is not None:
            extra["last_publish_error"] = self.publisher.last_error
        if self.cmd is not None:
            extra["cmd_vel_in"] = self.cmd.stats()
            extra["latency"] = self.latency.summary()
        if self.stack.velocity_filter is not None:
            extra["filter"] = {
                k: self.stack.filter_statuses.get(k, 0)
                for k in ("passed", "tracked", "flip_requests", "stops")
            }
            extra["stale_plans"] = self.stack.stale_plans
        if self.goals is not None:
            extra["goals"] = self.goals.stats()
            extra["goals_reached"] = self.stack.goal_index
        extra["discontinuities"] = self.stack.flip_manager.discontinuities
        extra["wheel_flips"] = self.stack.flip_manager.wheel_flips
        return report, extra

    def _pose(self) -> tuple[Any, dict[str, Any]]:
        """Return the ROS 2 pose source (or None) and the loop's pose options."""
        from mpc4wis.ros2.bridge import Ros2PoseSource

        if self.world is not None:
            return None, {"pose_source": self.world.pose_source()}
        if self.args.simulate:  # simulated drives without a world: dead reckoning
            return None, {"initial_pose": self._start_pose()}
        source = Ros2PoseSource(
            self.participant, (self.bridge.pose, self.bridge.initial_pose), self.wall
        )
        return source, {"pose_source": source}

    def _start_pose(self) -> Any:
        """Return the start pose of dead reckoning (the scenario's, --start or the origin)."""
        if self.mission is not None:
            return np.asarray(self.mission.start_pose, dtype=float)
        if self.args.start is None:
            return np.zeros(3)
        from mpc4wis.sim.missions import parse_pose

        x, y, yaw = parse_pose(self.args.start, "--start")
        return np.array([x, y, 0.0 if yaw is None else yaw])

    def close(self) -> None:
        """Stop the planner and the subscriptions, finish the recording."""
        self.stack.close()
        if self.recorder is not None:
            self.recorder.close()
        if self.cmd is not None:
            self.cmd.close()


class _Latency:
    """Time from a command's stamp to the cycle that sends what was made of it [s].

    Unfiltered (or filtered in the cycle) the cycle that asks the source sends it; with the
    filter beside the loop, the cycle that takes the filter's answer to a request made
    after the command arrived (its request time is the answer's arrival less its
    latency). Each command counts once, at the first cycle that sends it.
    """

    def __init__(self) -> None:
        self.samples_s: deque[float] = deque(maxlen=100_000)
        self._plans = 0
        self._asked = -math.inf  # the newest query counted
        self._counted: float | None = None

    def cycle(self, now: float, stack: Any, source: Any) -> None:
        queries = source.queries
        if stack.executor is None:  # the command goes out in the cycle that asked for it
            for asked, arrival in reversed(queries):
                if asked <= self._asked:
                    break
                self._count(arrival, now)
            self._asked = queries[-1][0] if queries else self._asked
            return
        latencies = stack.plan_latencies_s
        for latency in latencies[self._plans :]:
            asked = now - latency + 1e-4
            for when, arrival in reversed(queries):  # the newest query at the request
                if when <= asked:
                    self._count(arrival, now)
                    break
        self._plans = len(latencies)

    def _count(self, arrival: float | None, now: float) -> None:
        if arrival is None or arrival == self._counted:
            return
        self._counted = arrival
        self.samples_s.append(now - arrival)

    def summary(self) -> dict[str, Any]:
        if not self.samples_s:
            return {"samples": 0}
        d = np.asarray(self.samples_s)
        return {
            "samples": int(d.size),
            "p50_s": float(np.quantile(d, 0.5)),
            "p99_s": float(np.quantile(d, 0.99)),
        }


def _print(args: argparse.Namespace, robot: Any, report: Any, extra: dict[str, Any]) -> None:
    if args.json:
        print(json.dumps({**report.to_dict(), **extra}, indent=2, default=str))
        return
    print(f"ros2 {args.mode}: robot {robot.name} ({robot.digest})")
    print(report.format_text())
    print(
        f"discontinuities {extra['discontinuities']}, wheel flips {extra['wheel_flips']}; "
        f"published {extra['published']}"
    )
    if "latency" in extra and extra["latency"].get("samples"):
        lat = extra["latency"]
        print(
            f"command latency /cmd_vel_in -> CAN: p50 {1e3 * lat['p50_s']:.2f} ms, "
            f"p99 {1e3 * lat['p99_s']:.2f} ms over {lat['samples']} commands"
        )
