"""Autonomous runs on the CAN loop against `simulate`, and the loop's timing with a planner.

Each run is a fresh ``mpc4wis robot --interface virtual --simulate ... --json`` process
(the simulated drives and their world in the same process, the planner beside the loop),
so every number below comes from the command a user types.

``--compare``: for every scenario, planner and seed, the robot run and
``mpc4wis simulate`` with the same seed; a table of medians (reached, collisions,
discontinuities, wheel flips, travel time) and the targets: every goal, no collision,
median discontinuities and wheel flips equal, median travel time within 5 %.

``--timing``: one scenario with the planner in a thread and in a process, at 5 and 20 Hz
local planning; deadline misses, loop work and CPU p99 against the 20 % budget,
lateness, planner latency.

    python benchmarks/robot_autonomy.py --compare --planners mpc-daqp,aug-DWA-2 --seeds 0,1,2
    python benchmarks/robot_autonomy.py --timing --scenario maze --planner mpc-daqp

Runs are real time: the comparison of four scenarios, two planners and three seeds takes
about 25 minutes, the timing of the maze about 8.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

SCENARIOS = ("rectangle", "figure-x", "figure-8", "maze")
#: ``--robot FILE`` of every robot run (set from the command line).
ROBOT: list[str] = []
#: Where the JSON goes without --json (the Makefile's OUT).
OUT = Path("out")


def _cli(args: list[str]) -> dict[str, Any]:
    """Run ``mpc4wis ARGS --json`` in a fresh process and return its JSON."""
    cmd = [sys.executable, "-m", "mpc4wis.cli", *args, "--json"]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode not in (0, 1):
        raise SystemExit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    try:
        out: dict[str, Any] = json.loads(done.stdout)
    except json.JSONDecodeError:  # (exit 1 with no report: an exception, not a failed run)
        raise SystemExit(
            f"{' '.join(cmd)} printed no JSON ({done.returncode}):\n{done.stderr[-2000:]}"
        ) from None
    return out


def robot_run(
    scenario: str, planner: str, seed: int, interface: str = "virtual", **options: Any
) -> dict[str, Any]:
    """Return the JSON of one autonomous run on simulated drives.

    On ``virtual`` the drives share the loop's process; on ``udp_multicast`` they run in
    a second process (as real drives are not in the loop's interpreter).
    """
    args = ["robot", "--interface", interface, "--simulate", "--quiet", *ROBOT]
    args += ["--scenario", scenario, "--planner", planner, "--seed", str(seed)]
    for key, value in options.items():
        args += [f"--{key.replace('_', '-')}", str(value)]
    return _cli(args)


def simulate_run(scenario: str, planner: str, seed: int) -> dict[str, Any]:
    """Return the JSON of ``mpc4wis simulate`` with the same seed."""
    return _cli(["simulate", "--scenario", scenario, "--planner", planner, "--seed", str(seed)])


def _median(rows: list[dict[str, Any]], key: str) -> float:
    return float(statistics.median(float(r[key]) for r in rows))


def compare(
    scenarios: list[str], planners: list[str], seeds: list[int], interface: str = "virtual"
) -> dict[str, Any]:
    """Run every case on the loop and in the simulator; return the rows and the verdicts."""
    rows: list[dict[str, Any]] = []
    runs: list[dict[str, Any]] = []
    total = len(scenarios) * len(planners) * len(seeds)
    k = 0
    for scenario in scenarios:
        for planner in planners:
            robot, sim = [], []
            for seed in seeds:
                k += 1
                t0 = time.monotonic()
                robot.append(robot_run(scenario, planner, seed, interface))
                sim.append(simulate_run(scenario, planner, seed))
                faults = "; ".join(
                    f"{e['kind']}: {e['detail']}"
                    for e in robot[-1]["events"]
                    if e["kind"] in {f for f in robot[-1]["faults"]}
                )
                print(
                    f"[{k}/{total}] {scenario} {planner} seed {seed}: robot "
                    f"{robot[-1]['travel_time_s']:.1f} s, simulate {sim[-1]['travel_time_s']:.1f}"
                    f" s ({time.monotonic() - t0:.0f} s){' FAULTS ' + faults if faults else ''}",
                    file=sys.stderr,
                    flush=True,
                )
            rows.append(_row(scenario, planner, seeds, robot, sim))
            runs.extend(
                {"scenario": scenario, "planner": planner, "seed": seed, "robot": r, "sim": m}
                for seed, r, m in zip(seeds, robot, sim, strict=True)
            )
    return {"interface": interface, "rows": rows, "runs": runs, "machine": _machine()}


def _row(
    scenario: str,
    planner: str,
    seeds: list[int],
    robot: list[dict[str, Any]],
    sim: list[dict[str, Any]],
) -> dict[str, Any]:
    med = {
        side: {
            key: _median(runs, key) for key in ("discontinuities", "wheel_flips", "travel_time_s")
        }
        for side, runs in (("robot", robot), ("simulate", sim))
    }
    r, s = med["robot"], med["simulate"]
    return {
        "scenario": scenario,
        "planner": planner,
        "seeds": seeds,
        "robot": med["robot"],
        "simulate": med["simulate"],
        "robot_reached": sum(bool(x["reached"]) for x in robot),
        "robot_faults": sorted({f for x in robot for f in x["faults"]}),
        "robot_collisions": sum(int(x["collisions"] or 0) for x in robot),
        "robot_stale_plans": sum(int(x["stale_plans"] or 0) for x in robot),
        "robot_deadline_misses": sum(int(x["deadline_misses"]) for x in robot),
        "robot_planner_latency_p99_s": max(float(x["planner_latency_p99_s"]) for x in robot),
        "time_ratio": r["travel_time_s"] / s["travel_time_s"],
        "ok": (
            all(x["reached"] for x in robot)
            and all(int(x["collisions"] or 0) == 0 for x in robot)
            and r["discontinuities"] == s["discontinuities"]
            and r["wheel_flips"] == s["wheel_flips"]
            and abs(r["travel_time_s"] / s["travel_time_s"] - 1.0) <= 0.05
        ),
    }


def timing(
    scenario: str, planner: str, seed: int, interface: str, executors: list[str]
) -> dict[str, Any]:
    """Run the scenario with the planner in a thread and in a process, at 5 and 20 Hz."""
    rows = []
    for executor in executors:
        for rate in (5.0, 20.0):
            t0 = time.monotonic()
            out = robot_run(
                scenario, planner, seed, interface, executor=executor, plan_rate_hz=rate
            )
            stats = out["stats"]
            rows.append(
                {
                    "executor": executor,
                    "plan_rate_hz": rate,
                    "reached": out["reached"],
                    "faults": out["faults"],
                    "travel_time_s": out["travel_time_s"],
                    "cycles": stats["cycles"],
                    "deadline_misses": stats["deadline_misses"],
                    "work_p50_s": stats["work_p50_s"],
                    "work_p99_s": stats["work_p99_s"],
                    "cpu_p99_s": stats["cpu_p99_s"],
                    "lateness_p99_s": stats["lateness_p99_s"],
                    "lateness_max_s": stats["lateness_max_s"],
                    "planner_latency_p50_s": out["planner_latency_p50_s"],
                    "planner_latency_p99_s": out["planner_latency_p99_s"],
                    "stale_plans": out["stale_plans"],
                    "period_s": stats["nominal_period_s"],
                }
            )
            print(
                f"{executor} {rate:g} Hz: work p99 {stats['work_p99_s'] * 1e3:.2f} ms, misses "
                f"{stats['deadline_misses']} ({time.monotonic() - t0:.0f} s)",
                file=sys.stderr,
                flush=True,
            )
    return {
        "scenario": scenario,
        "planner": planner,
        "interface": interface,
        "rows": rows,
        "machine": _machine(),
    }


def _machine() -> dict[str, Any]:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import os

    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version()}


def print_compare(result: dict[str, Any]) -> None:
    """Print the comparison as a markdown table."""
    print(
        "| scenario | planner | reached | collisions | disc. robot / sim | flips robot / sim "
        "| time robot / sim [s] | ratio | stale plans | ok |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in result["rows"]:
        rb, sm, n = r["robot"], r["simulate"], len(r["seeds"])
        print(
            f"| {r['scenario']} | {r['planner']} | {r['robot_reached']}/{n} | "
            f"{r['robot_collisions']} | {rb['discontinuities']:g} / {sm['discontinuities']:g} | "
            f"{rb['wheel_flips']:g} / {sm['wheel_flips']:g} | {rb['travel_time_s']:.1f} / "
            f"{sm['travel_time_s']:.1f} | {r['time_ratio']:.3f} | {r['robot_stale_plans']} | "
            f"{'yes' if r['ok'] else 'NO'} |"
        )


def _ms(value: float | None) -> str:
    return "-" if value is None else f"{value * 1e3:.1f}"


def print_timing(result: dict[str, Any]) -> None:
    """Print the timing as a markdown table."""
    print(
        "| planner in | local planning | deadline misses | work p50 / p99 [ms] | p99 of period "
        "| cpu p99 [ms] | lateness p99 / max [ms] | planner latency p50 / p99 [ms] | stale "
        "| reached, faults |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in result["rows"]:
        ms = 1e3
        print(
            f"| {r['executor']} | {r['plan_rate_hz']:g} Hz | {r['deadline_misses']} | "
            f"{r['work_p50_s'] * ms:.2f} / {r['work_p99_s'] * ms:.2f} | "
            f"{100 * r['work_p99_s'] / r['period_s']:.1f} % | {r['cpu_p99_s'] * ms:.2f} | "
            f"{r['lateness_p99_s'] * ms:.2f} / {r['lateness_max_s'] * ms:.2f} | "
            f"{_ms(r['planner_latency_p50_s'])} / {_ms(r['planner_latency_p99_s'])} | "
            f"{r['stale_plans']} | {'yes' if r['reached'] else 'no'}, "
            f"{', '.join(r['faults']) or 'none'} |"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--compare", action="store_true", help="robot runs against simulate")
    mode.add_argument("--timing", action="store_true", help="the loop's timing with a planner")
    parser.add_argument("--scenarios", default="all", help="comma list or 'all' (--compare)")
    parser.add_argument("--planners", default="mpc-daqp,aug-DWA-2", help="comma list")
    parser.add_argument("--seeds", default="0,1,2", help="comma list of seeds")
    parser.add_argument("--scenario", default="maze", help="the scenario of --timing")
    parser.add_argument("--planner", default="mpc-daqp", help="the planner of --timing")
    parser.add_argument(
        "--interface",
        choices=("virtual", "udp_multicast"),
        default="virtual",
        help="the drives in the loop's process (virtual) or in a second one",
    )
    parser.add_argument("--executors", default="thread,process", help="--timing: comma list")
    parser.add_argument("--robot", type=Path, default=None, help="robot TOML of the runs")
    parser.add_argument("--json", type=Path, default=None, help="write the result here")
    args = parser.parse_args(argv)
    if args.robot is not None:
        ROBOT[:] = ["--robot", str(args.robot)]
    if args.compare:
        scenarios = list(SCENARIOS) if args.scenarios == "all" else args.scenarios.split(",")
        seeds = [int(s) for s in args.seeds.split(",")]
        result = compare(scenarios, args.planners.split(","), seeds, args.interface)
        print_compare(result)
        name = f"robot_compare_{args.interface}.json"
        ok = all(r["ok"] for r in result["rows"])
    else:
        seed = int(args.seeds.split(",")[0])
        result = timing(
            args.scenario, args.planner, seed, args.interface, args.executors.split(",")
        )
        print_timing(result)
        name = f"robot_timing_{args.interface}.json"
        ok = all(r["deadline_misses"] == 0 for r in result["rows"])
    print(f"machine: {result['machine']}")
    path = args.json or OUT / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
