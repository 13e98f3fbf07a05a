"""``mpc4wis robot --planner NAME``: the navigation stack drives the robot to goals.

``mpc4wis robot --interface virtual --simulate --scenario maze --planner mpc-daqp --seed 0``
    runs the whole stack in one process against simulated drives in the scenario's world
    (its walls, the simulator's localisation as the pose source, seeded as ``simulate``);
``mpc4wis robot --interface udp_multicast --simulate --scenario maze --planner mpc-daqp``
    puts the simulated drives and their world in a second process; their localisation
    fixes come back over UDP on 127.0.0.1;
``mpc4wis robot --interface socketcan --channel can0 --planner mpc-daqp --map room.yaml``
``--goals goals.toml --start 0,0,0 [--pose-udp 5601]``
    drives the real robot, fusing its odometry with pose fixes from UDP (or dead reckoning
    from ``--start`` without ``--pose-udp``).

The planner runs beside the 100 Hz loop (``--executor process``, the default, or
``thread``), so the loop never waits for a plan. On exit the report carries the summary
fields of ``mpc4wis simulate --json`` (with simulated drives: also collisions, clearance
and scrub of the true trajectory), the cycle statistics, the planner's latency and the
stale plans.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mpc4wis.cli.common import check_port, params_from_args, world_options
from mpc4wis.errors import ConfigurationError, check_positive

__all__ = ["add_mission_arguments", "check_mission_arguments", "run_goal_mission"]

#: The executors a robot run may use (the loop must never wait for a plan).
ROBOT_EXECUTORS = ("process", "thread")
#: Options that describe a goal mission (only with ``--planner``).
_MISSION_OPTIONS = ("scenario", "map", "goals", "goal", "start", "pose_udp", "pose_host")


def add_mission_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the goal-mission options of ``robot`` (used with ``--planner``)."""
    group = parser.add_argument_group("goal missions (with --planner)")
    group.add_argument(
        "--scenario",
        default=None,
        metavar="NAME|PATH",
        help="the goals and map of a scenario (rectangle, figure-x, figure-8, maze, or a "
        ".toml file); with --simulate the drives run in its world, seeded by --seed",
    )
    group.add_argument(
        "--map",
        type=Path,
        default=None,
        metavar="MAP",
        help="a map: a ROS map_server .yaml (with its image) or a scenario .toml's [map]",
    )
    group.add_argument(
        "--goals",
        type=Path,
        default=None,
        metavar="GOALS.toml",
        help="the goals ([[goals]] as in a scenario file, an optional [start])",
    )
    group.add_argument(
        "--goal",
        default=None,
        metavar="X,Y[,YAW_DEG]",
        help="one goal in [m, m, deg] (free heading without YAW_DEG); alone: on an open floor",
    )
    group.add_argument(
        "--start",
        default=None,
        metavar="X,Y,YAW_DEG",
        help="the start pose (default: the scenario's or the goals file's)",
    )
    group.add_argument(
        "--plan-rate-hz",
        type=float,
        default=5.0,
        help="local-planner rate in Hz (default 5; 5-20)",
    )
    group.add_argument(
        "--executor",
        choices=ROBOT_EXECUTORS,
        default="process",
        help="where the planner runs beside the loop (default process: its own GIL)",
    )
    group.add_argument(
        "--time-limit-s",
        type=float,
        default=None,
        help="stop after this run time (default: the scenario's time limit)",
    )
    group.add_argument(
        "--pose-udp",
        type=int,
        default=None,
        metavar="PORT",
        help="fuse pose fixes received as JSON on UDP PORT (on --pose-host) with odometry",
    )
    group.add_argument(
        "--pose-host",
        default=None,
        metavar="ADDR",
        help="address the --pose-udp socket binds (default 127.0.0.1)",
    )
    group.add_argument(
        "--quiet", action="store_true", help="no status line once a second on stderr"
    )


def check_mission_arguments(args: argparse.Namespace) -> None:
    """Refuse mission options without ``--planner``, and a planner without goals."""
    if args.planner is None:
        given = [f"--{k.replace('_', '-')}" for k in _MISSION_OPTIONS if getattr(args, k)]
        if given:
            raise ConfigurationError(
                f"{', '.join(given)}: only for a goal mission; add --planner NAME"
            )
        return
    if args.scenario is None and args.map is None and args.goal is None:
        raise ConfigurationError(
            "--planner: give the goals: --scenario NAME|PATH, --map MAP with --goals or "
            "--goal, or --goal X,Y[,YAW_DEG] alone"
        )
    if args.repeat:
        raise ConfigurationError("--repeat: only for scripted --commands")
    check_positive(args.plan_rate_hz, "--plan-rate-hz")
    if args.time_limit_s is not None:
        check_positive(args.time_limit_s, "--time-limit-s")
    if args.pose_udp is not None:
        check_port(args.pose_udp, "--pose-udp", minimum=0)
        if args.simulate:
            raise ConfigurationError(
                "--pose-udp: with --simulate the simulated localisation is the pose source"
            )
    elif args.pose_host is not None:
        raise ConfigurationError("--pose-host: only with --pose-udp")


def _mission(args: argparse.Namespace) -> Any:
    """Return the mission as a :class:`~mpc4wis.sim.scenarios.Scenario`."""
    if args.map is None and args.goals is None and args.goal is None and args.start is None:
        from mpc4wis.sim.scenarios import load_scenario

        return load_scenario(args.scenario)
    from mpc4wis.sim.missions import load_mission

    return load_mission(
        scenario=args.scenario,
        map_path=args.map,
        goals_path=args.goals,
        goal=args.goal,
        start=args.start,
    )


def _status(args: argparse.Namespace) -> Callable[[str], None] | None:
    if args.quiet:
        return None

    def write(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    return write


def run_goal_mission(
    args: argparse.Namespace,
    lifetime: Any,
    robot: Any,
    settings: Any,
    loop_settings: Any,
    run_on_bus: Callable[..., Any],
    drive_watchdog_s: float | None,
) -> int:
    """Run ``robot --planner``; return the exit code (0: every goal reached, no fault).

    ``run_on_bus`` runs the loop on a real bus (``robot``'s own); ``drive_watchdog_s`` is
    the simulated drives' watchdog (None = off).
    """
    from mpc4wis.can.loop import goal_stack, run_virtual
    from mpc4wis.planning.registry import make_flip_manager

    params = params_from_args(args)
    mission = _mission(args)
    world = None
    if args.simulate:
        from mpc4wis.sim.robot_world import SimWorld, jittered_scenario

        if args.interface == "virtual":
            world = SimWorld(mission, robot, args.seed, **world_options(args))
            goals_map = world.world
        else:
            goals_map = jittered_scenario(mission, args.seed)
    else:
        goals_map = mission
    fm = make_flip_manager(params, robot, args.policy)
    stack = goal_stack(
        robot,
        params,
        goals_map.goals,
        goals_map.costmap,
        settings,
        flip_manager=fm,
        plan_rate_hz=args.plan_rate_hz,
        executor=args.executor,
    )
    duration = args.duration_s or args.time_limit_s or mission.time_limit_s
    extra: dict[str, Any] = {}
    recorder = None
    pose_source: Any = None
    try:
        if args.record is not None:
            from mpc4wis.can.recording import LoopRecorder

            recorder = LoopRecorder(args.record, robot, stack.flip_manager)
        if world is not None:
            with lifetime.running(None):
                result = run_virtual(
                    robot,
                    stack,
                    can_settings=settings,
                    cycle_hook=recorder,
                    duration_s=duration,
                    loop_settings=loop_settings,
                    frame_log=args.log,
                    seed=args.seed,
                    channel=args.channel,
                    physics=world.physics,
                    pose_source=world.pose_source(),
                    status=_status(args),
                    drive_watchdog_s=drive_watchdog_s,
                )
            report = result.report
            extra["world"] = world.metrics()
        else:
            pose_source, options = _pose_options(args, mission)
            args.duration_s = duration
            report = run_on_bus(
                args, lifetime, robot, settings, loop_settings, stack, recorder, extra, options
            )
            sim = extra.get("sim") or {}
            if "world" in sim:
                extra["world"] = sim["world"]
    finally:
        stack.close()
        if pose_source is not None:
            extra["pose_udp"] = pose_source.stats()
            pose_source.close()
        if recorder is not None:
            recorder.close()
            extra["recording"] = str(args.record)
    summary = _summary(args, params, mission, report, extra.get("world"))
    extra["robot"] = {"name": robot.name, "sha256": robot.digest}
    _print(args, robot, summary, report, extra)
    return 0 if summary["reached"] and not report.faults else 1


def _pose_options(args: argparse.Namespace, mission: Any) -> tuple[Any, dict[str, Any]]:
    """Return the UDP pose source (or None) and the loop's goal-mission options."""
    from mpc4wis.io.pose_link import UdpPoseSource

    options: dict[str, Any] = {"status": _status(args)}
    source = None
    if args.simulate:
        # the drives' world in the child sends its localisation to this socket
        source = UdpPoseSource(0)
        args.pose_port = source.address[1]
    elif args.pose_udp is not None:
        host = args.pose_host or "127.0.0.1"
        source = UdpPoseSource(args.pose_udp, host, allow_remote=args.pose_host is not None)
        host, port = source.address
        print(f"robot: taking pose fixes from udp://{host}:{port}", file=sys.stderr)
    if source is None:
        options["initial_pose"] = np.array(mission.start_pose, dtype=float)
        print(
            "robot: no pose source: dead reckoning from the start pose "
            f"{[round(float(v), 3) for v in mission.start_pose]}",
            file=sys.stderr,
        )
    else:
        options["pose_source"] = source
    return source, options


def _finite(value: Any) -> Any:
    return value if value is None or math.isfinite(value) else None


def _summary(
    args: argparse.Namespace,
    params: Any,
    mission: Any,
    report: Any,
    world: dict[str, Any] | None,
) -> dict[str, Any]:
    """Return the run's summary: the ``simulate --json`` fields first."""
    m = dict(report.mission)
    stats = report.stats
    out: dict[str, Any] = {
        "reached": bool(m.get("reached", False)),
        "collisions": None if world is None else int(world["collisions"]),
        "discontinuities": m.get("discontinuities"),
        "wheel_flips": m.get("wheel_flips"),
        "travel_time_s": m.get("travel_time_s"),
        "min_clearance_m": None if world is None else _finite(world["min_clearance_m"]),
        "scrub_m": None if world is None else float(world["scrub_m"]),
        "goals_reached": m.get("goals_reached"),
        "n_goals": m.get("n_goals"),
        "drive_reversals": m.get("drive_reversals"),
        "planner_failures": m.get("planner_failures"),
        "recoveries": len(m.get("recoveries", ())),
        "guard_stops": m.get("guard_stops"),
        "goal_failure": m.get("goal_failure"),
        "seed": int(args.seed),
        "scenario": mission.name,
        "planner": params.name,
        # the simulated drives' physics (what a real bus has is not ours to name)
        "plant": args.plant if args.simulate else None,
        "profile": args.profile if args.simulate else None,
        "executor": m.get("executor"),
        "plan_rate_hz": float(args.plan_rate_hz),
        "planner_latency_p50_s": m.get("planner_latency_p50_s"),
        "planner_latency_p99_s": m.get("planner_latency_p99_s"),
        "planner_time_p99_s": m.get("planner_time_p99_s"),
        "stale_plans": m.get("stale_plans"),
        "loop_work_p99_s": stats.work_p99_s,
        "loop_cpu_p99_s": stats.cpu_p99_s,
        "deadline_misses": stats.deadline_misses,
        "faults": [e.kind.value for e in report.faults],
    }
    return out


def _print(
    args: argparse.Namespace,
    robot: Any,
    summary: dict[str, Any],
    report: Any,
    extra: dict[str, Any],
) -> None:
    if args.json:
        print(json.dumps({**summary, **report.to_dict(), **extra}, indent=2, allow_nan=False))
        return
    print(f"robot {robot.name} ({robot.digest})")
    print(report.format_text())
    world = extra.get("world")
    if world is not None:
        x, y, yaw = world["true_pose"]
        clearance = world["min_clearance_m"]
        print(
            f"world: collisions {world['collisions']}, min clearance {clearance:.3f} m, scrub "
            f"{world['scrub_m']:.2f} m; true pose x {x:.3f} m, y {y:.3f} m, yaw "
            f"{math.degrees(yaw):.1f} deg"
        )
    print(
        f"summary: {'reached' if summary['reached'] else 'NOT reached'} "
        f"{summary['goals_reached']}/{summary['n_goals']} goals of {summary['scenario']} with "
        f"{summary['planner']} in {summary['travel_time_s']:.1f} s"
    )
