"""The steering-limit filter behind a controller that knows nothing of steering limits.

For each scenario, seed and filter setting, two processes talk ROS 2 over loopback DDS:

- ``mpc4wis ros2 --mode filter --interface virtual --simulate --scenario S --seed K``:
  the CAN loop with simulated drives in the scenario's world, taking ``/cmd_vel_in``;
  ``--no-filter`` sends the commands to the flip manager as they are;
- this script's ``--node``: our ``follow`` planner as a separate DDS node (standing in for
  a Nav2 controller): it reads ``/odom`` and ``/tf`` (``map → odom`` from the fused
  localisation), plans to the scenario's goals at 5 Hz (jittered with the seed, as the
  world's) and publishes ``TwistStamped`` on ``/cmd_vel_in`` at 20 Hz.

A table of discontinuities, wheel flips, travel time (the node's, first command to the
last goal), collisions and the command latency, with and without the filter::

    python benchmarks/ros2_filter.py --scenarios rectangle,figure-x,figure-8,maze --seeds 0

Runs are real time (the four scenarios twice: about 8 minutes).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
HOST_ROBOT = REPO / "examples" / "robot_sim_host.toml"
SCENARIOS = ("rectangle", "figure-x", "figure-8", "maze")


# -- the node ------------------------------------------------------------------------------
def run_node(scenario: str, seed: int, limit_s: float) -> dict[str, Any]:
    """Drive the scenario's goals with ``follow`` over ROS 2; return what happened."""
    from _ros2_node import OdomTfTracker

    from mpc4wis.model import Robot
    from mpc4wis.navigator import Navigator, PlanRequest
    from mpc4wis.planning.registry import make_planner
    from mpc4wis.ros2 import convert
    from mpc4wis.ros2 import messages as m
    from mpc4wis.ros2.participant import Ros2Participant, use_loopback_if_unset
    from mpc4wis.sim.robot_world import jittered_scenario

    use_loopback_if_unset()
    robot = Robot.from_toml(HOST_ROBOT)
    mission = jittered_scenario(scenario, seed)
    nav = Navigator(robot, make_planner("follow", robot), mission.goals, mission.costmap)
    with Ros2Participant() as node:
        pub = node.publisher("/cmd_vel_in", m.TwistStamped)
        tracker = OdomTfTracker(node)
        velocity, t0, next_plan, plan = np.zeros(3), None, 0.0, None
        deadline = time.monotonic() + limit_s + 30.0
        while time.monotonic() < deadline:
            tracker.poll()
            now = time.monotonic()
            pose = tracker.pose
            if pose is not None:
                t0 = now if t0 is None else t0
                if now >= next_plan:
                    ones = np.ones(robot.n_wheels, dtype=np.int8)
                    plan = nav.plan(PlanRequest(now - t0, pose, tracker.twist, ones))
                    velocity = np.nan_to_num(plan.velocity) if not plan.finished else np.zeros(3)
                    next_plan = now + 0.2
                    if plan.finished or now - t0 > limit_s:
                        break
                vx, vy, wz = (float(c) for c in velocity)
                pub.write(convert.twist_stamped(time.time(), vx, vy, wz))
            time.sleep(0.05)
        for _ in range(5):  # rest, so that the loop stops on its own commands
            pub.write(convert.twist_stamped(time.time(), 0.0, 0.0, 0.0))
            time.sleep(0.05)
    finished = bool(plan is not None and plan.finished and plan.goal_failure is None)
    return {
        "reached": finished,
        "goals_reached": int(nav.goal_index),
        "n_goals": len(mission.goals),
        "travel_time_s": None if not finished else float(nav.stats.finished_at_s or 0.0),
        "goal_failure": None if plan is None else plan.goal_failure,
    }


# -- the filter's own tick -------------------------------------------------------------------
def tick_times(n: int, seed: int = 0) -> dict[str, float]:
    """Return p50/p99 of ``VelocityFilter.filter`` [ms] over ``n`` random inputs at 20 Hz."""
    from mpc4wis.model import Robot
    from mpc4wis.velocity_filter import VelocityFilter

    robot = Robot.from_toml(HOST_ROBOT)
    vf = VelocityFilter(robot)
    vf.prepare()
    rng = np.random.default_rng(seed)
    limits = np.asarray(robot.max_body_velocity)
    inputs = rng.uniform(-1.2, 1.2, (n, 3)) * limits
    branches, v0, times = (1,) * robot.n_wheels, np.zeros(3), []
    for k in range(n):
        v_in = inputs[k] if k % 10 == 0 else inputs[k - k % 10]  # each input held 0.5 s
        out = vf.filter(0.05 * k, v_in, v0, branches)
        times.append(out.solve_time_s)
        branches, v0 = (out.branches, np.zeros(3)) if out.flip else (branches, out.velocity)
    t = 1e3 * np.asarray(times)
    return {
        "calls": n,
        "p50_ms": float(np.quantile(t, 0.5)),
        "p99_ms": float(np.quantile(t, 0.99)),
        "max_ms": float(t.max()),
        **vf.stats(),
    }


# -- the orchestration ---------------------------------------------------------------------
def one_run(scenario: str, seed: int, filtered: bool, domain: int, limit_s: float) -> dict:  # type: ignore[type-arg]
    """Run the loop and the node once; return the row."""
    from mpc4wis.ros2.participant import loopback_config

    env = {**os.environ, "CYCLONEDDS_URI": loopback_config(), "ROS_DOMAIN_ID": str(domain)}
    loop_cmd = [
        sys.executable, "-m", "mpc4wis.cli", "ros2", "--mode", "filter", "--interface",
        "virtual", "--simulate", "--scenario", scenario, "--seed", str(seed), "--robot",
        str(HOST_ROBOT), "--duration-s", str(limit_s + 20.0), "--json",
    ]  # fmt: skip
    if not filtered:
        loop_cmd.append("--no-filter")
    loop = subprocess.Popen(
        loop_cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    node_cmd = [
        sys.executable, __file__, "--node", "--scenario", scenario, "--seed", str(seed),
        "--limit-s", str(limit_s),
    ]  # fmt: skip
    node = subprocess.run(node_cmd, env=env, capture_output=True, text=True, timeout=limit_s + 90)
    loop.send_signal(signal.SIGINT)
    out, err = loop.communicate(timeout=60)
    if node.returncode != 0:
        raise RuntimeError(f"node failed: {node.stderr[-2000:]}")
    try:
        report = json.loads(out)
    except json.JSONDecodeError as exc:
        raise RuntimeError(f"loop printed no report: {err[-2000:]}") from exc
    seen = json.loads(node.stdout.strip().splitlines()[-1])
    world = report.get("world", {})
    return {
        "scenario": scenario,
        "seed": seed,
        "filter": filtered,
        **seen,
        "discontinuities": report["discontinuities"],
        "wheel_flips": report["wheel_flips"],
        "collisions": world.get("collisions"),
        "min_clearance_m": world.get("min_clearance_m"),
        "latency_p50_ms": 1e3 * report["latency"].get("p50_s", float("nan")),
        "latency_p99_ms": 1e3 * report["latency"].get("p99_s", float("nan")),
        "filter_counts": report.get("filter"),
    }


def table(rows: list[dict]) -> str:  # type: ignore[type-arg]
    """Return the medians per scenario and filter setting as a markdown table."""
    head = ("scenario", "filter", "reached", "discontinuities", "wheel flips", "travel time s",
            "collisions", "latency p50/p99 ms")  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    keys = sorted(
        {(r["scenario"], r["filter"]) for r in rows},
        key=lambda k: (SCENARIOS.index(k[0]) if k[0] in SCENARIOS else 99, not k[1]),
    )
    for scenario, filtered in keys:
        group = [r for r in rows if r["scenario"] == scenario and r["filter"] == filtered]
        reached = sum(r["reached"] for r in group)
        times = [r["travel_time_s"] for r in group if r["travel_time_s"] is not None]

        def med(key: str, group: list[dict] = group) -> float:  # type: ignore[type-arg]
            return float(statistics.median(r[key] for r in group))

        lines.append(
            f"| {scenario} | {'on' if filtered else 'off'} | {reached}/{len(group)} | "
            f"{med('discontinuities'):g} | {med('wheel_flips'):g} | "
            f"{statistics.median(times) if times else float('nan'):.1f} | {med('collisions'):g} | "
            f"{med('latency_p50_ms'):.1f} / {med('latency_p99_ms'):.1f} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--node", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--scenario", default="rectangle", help=argparse.SUPPRESS)
    parser.add_argument("--scenarios", default=",".join(SCENARIOS))
    parser.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--limit-s", type=float, default=120.0, help="time limit of a run [s]")
    parser.add_argument("--json", type=Path, default=None, help="write the rows here")
    parser.add_argument("--tick", type=int, default=0, metavar="N", help="time N filter calls")
    args = parser.parse_args()
    if args.node:
        print(json.dumps(run_node(args.scenario, args.seed, args.limit_s)))
        return
    if args.tick:
        print(json.dumps(tick_times(args.tick), indent=2))
        return
    rows = []
    domain = 60 + os.getpid() % 100
    for scenario in args.scenarios.split(","):
        for seed in (int(s) for s in args.seeds.split(",")):
            for filtered in (True, False):
                start = time.monotonic()
                row = one_run(scenario, seed, filtered, domain, args.limit_s)
                rows.append(row)
                print(
                    f"{scenario} seed {seed} filter {'on ' if filtered else 'off'}: "
                    f"reached {row['reached']}, discontinuities {row['discontinuities']}, "
                    f"flips {row['wheel_flips']}, time {row['travel_time_s']}, "
                    f"collisions {row['collisions']} ({time.monotonic() - start:.0f} s)",
                    flush=True,
                )
    print(table(rows))
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    if args.json is not None:
        args.json.write_text(json.dumps({"rows": rows, "machine": platform.platform()}, indent=2))


if __name__ == "__main__":
    main()
