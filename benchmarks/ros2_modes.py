"""``mpc4wis ros2`` in navigator and controller modes: every goal of a scenario over ROS 2.

A second process plays the ROS 2 side: it reads ``/odom`` and ``/tf`` (the fused pose in
``map``) and, one goal after the other (the scenario's goals, jittered with the seed as the
world's), publishes a ``/goal_pose`` (navigator mode) or a ``/plan`` from our global
planner standing in for Nav2's planner server (controller mode). A goal is done when the
loop's ``/diagnostics`` says so (its ``goals_reached``, as an action's result would); the
loop ends itself after the last (``--max-goals``)::

    python benchmarks/ros2_modes.py --scenario maze --planner mpc-daqp

Real time: the maze takes a few minutes per mode (each goal is a stop).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
HOST_ROBOT = REPO / "examples" / "robot_sim_host.toml"


def headings(goals: Any, start: np.ndarray) -> list[float]:
    """Return each goal's heading: its own, or the direction from the previous one."""
    out, prev = [], start[:2]
    for g in goals:
        xy = np.array([g.x_m, g.y_m])
        d = xy - prev
        travel = (
            math.atan2(d[1], d[0]) if float(np.hypot(*d)) > 1e-6 else (out[-1] if out else 0.0)
        )
        out.append(float(g.yaw_rad) if g.yaw_rad is not None else travel)
        prev = xy
    return out


def run_node(mode: str, scenario: str, seed: int, limit_s: float) -> dict[str, Any]:
    """Send the goals one by one; return the times at which the node saw each done."""
    from _ros2_node import OdomTfTracker

    from mpc4wis.planning.global_planner import GlobalPlanner
    from mpc4wis.ros2 import convert
    from mpc4wis.ros2 import messages as m
    from mpc4wis.ros2.participant import Ros2Participant, use_loopback_if_unset
    from mpc4wis.sim.robot_world import jittered_scenario

    use_loopback_if_unset()
    mission = jittered_scenario(scenario, seed)
    goals = mission.goals
    yaws = headings(goals, np.asarray(mission.start_pose))
    planner = GlobalPlanner(mission.costmap)
    done_at: list[float] = []
    with Ros2Participant() as node:
        pub: Any = (
            node.publisher("/goal_pose", m.PoseStamped)
            if mode == "navigator"
            else node.publisher("/plan", m.Path)
        )
        tracker = OdomTfTracker(node)
        diag_sub = node.subscriber("/diagnostics", m.DiagnosticArray)
        reached = 0
        i, sent, t0 = 0, False, time.monotonic()
        while i < len(goals) and time.monotonic() - t0 < limit_s:
            tracker.poll()
            for msg in diag_sub.take():
                for status in msg.status:
                    for kv in status.values:
                        if kv.key == "goals_reached":
                            reached = max(reached, int(kv.value))
            pose = tracker.pose
            if pose is None:
                time.sleep(0.05)
                continue
            goal = goals[i]
            if not sent and pub.matched_subscribers() > 0:
                now = time.time()
                if mode == "navigator":
                    pub.write(convert.pose_stamped(now, goal.x_m, goal.y_m, yaws[i]))
                else:
                    xy = planner.plan(pose[:2], [goal.x_m, goal.y_m])
                    d = np.diff(xy, axis=0)
                    travel = np.append(np.arctan2(d[:, 1], d[:, 0]), yaws[i])
                    travel[-1] = yaws[i]
                    pub.write(convert.path_msg(now, np.column_stack([xy, travel])))
                sent = True
            if sent and reached > i:  # the loop reached it
                done_at.append(time.monotonic() - t0)
                i, sent = i + 1, False
            time.sleep(0.05)
    return {"goals_done": i, "n_goals": len(goals), "done_at_s": done_at}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--node", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--mode", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--modes", default="navigator,controller")
    parser.add_argument("--scenario", default="maze")
    parser.add_argument("--planner", default="mpc-daqp")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--limit-s", type=float, default=600.0)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    if args.node:
        print(json.dumps(run_node(args.mode, args.scenario, args.seed, args.limit_s)))
        return
    from mpc4wis.ros2.participant import loopback_config
    from mpc4wis.sim.robot_world import jittered_scenario

    n_goals = len(jittered_scenario(args.scenario, args.seed).goals)
    rows = []
    for k, mode in enumerate(args.modes.split(",")):
        env = {
            **os.environ,
            "CYCLONEDDS_URI": loopback_config(),
            "ROS_DOMAIN_ID": str(40 + (os.getpid() + k) % 100),
        }
        loop_cmd = [
            sys.executable, "-m", "mpc4wis.cli", "ros2", "--mode", mode, "--planner",
            args.planner, "--scenario", args.scenario, "--seed", str(args.seed),
            "--interface", "virtual", "--simulate", "--robot", str(HOST_ROBOT),
            "--max-goals", str(n_goals), "--duration-s", str(args.limit_s), "--json",
        ]  # fmt: skip
        start = time.monotonic()
        pipes: dict[str, Any] = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE}
        loop = subprocess.Popen(loop_cmd, env=env, text=True, **pipes)
        node_cmd = [
            sys.executable, __file__, "--node", "--mode", mode, "--scenario", args.scenario,
            "--seed", str(args.seed), "--limit-s", str(args.limit_s),
        ]  # fmt: skip
        node = subprocess.Popen(node_cmd, env=env, text=True, **pipes)
        out, err = loop.communicate(timeout=args.limit_s + 120)
        node_out, _ = node.communicate(timeout=60)
        if not out.strip():
            raise RuntimeError(f"{mode}: the loop printed no report: {err[-2000:]}")
        report = json.loads(out)
        seen = json.loads(node_out.strip().splitlines()[-1]) if node_out.strip() else {}
        world = report.get("world", {})
        row = {
            "mode": mode,
            "planner": args.planner,
            "scenario": args.scenario,
            "goals_reached": report.get("goals_reached"),
            "n_goals": n_goals,
            "node_goals_done": seen.get("goals_done"),
            "collisions": world.get("collisions"),
            "min_clearance_m": world.get("min_clearance_m"),
            "discontinuities": report.get("discontinuities"),
            "wheel_flips": report.get("wheel_flips"),
            "time_s": seen.get("done_at_s", [None])[-1] if seen.get("done_at_s") else None,
            "faults": [e["kind"] for e in report.get("events", []) if e["reaction"] != "none"],
            "deadline_misses": report["stats"]["deadline_misses"],
            "wall_s": time.monotonic() - start,
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
