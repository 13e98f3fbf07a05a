"""The MuJoCo plant against the kinematic plant on one scripted drive of the paper's robot.

The standard script of :func:`mpc4wis.sim.validation.validation_script` (forward,
sideways, diagonal, rotation, arc, straight, reversal through zero, stop, a 90° steering
step at rest) drives a :class:`~mpc4wis.sim.plant.Plant` and a
:class:`~mpc4wis.sim.mujoco_plant.MujocoPlant` with the same 100 Hz wheel commands:

``noiseless``
    both plants without noise, seed 0: per segment the position and yaw divergence at its
    end (accumulated), the segment's own relative pose error, both plants' scrub; the
    steering step's rise and settling times; the figure;
``noisy``
    both plants with their default noise, ``--seeds`` seeds: the medians of the same
    numbers;
``timing``
    the cost of one 10 ms control tick of each plant (default settings): the script's
    commands replayed into fresh plants, the two taking turns tick by tick, ``--rounds``
    rounds; the medians over the rounds of each round's p50 and p99 (wall and thread CPU);
``sensitivity``
    the noiseless comparison with one MuJoCo setting changed at a time (wheel width,
    drive gain, torsional friction, contact dimension, timestep): which part of the model makes
    the difference.

Writes the numbers as JSON, the noiseless comparison's figure and a markdown summary::

    python benchmarks/mujoco_validation.py
    python benchmarks/mujoco_validation.py --hold 3 --seeds 5 --rounds 5 \
        --json docs/mujoco_validation.json --plot docs/mujoco_validation.png \
        --markdown docs/mujoco_validation.md
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from datetime import date
from pathlib import Path
from typing import Any

import numpy as np

from mpc4wis.bench import machine_info
from mpc4wis.model import Robot
from mpc4wis.sim.mujoco_plant import MujocoPlant, MujocoPlantSettings
from mpc4wis.sim.plant import Plant, PlantSettings
from mpc4wis.sim.validation import (
    PlantComparison,
    ValidationScript,
    compare_plants,
    script_commands,
    validation_script,
)

ROOT = Path(__file__).resolve().parents[1]
SENSITIVITY: tuple[tuple[str, dict[str, Any]], ...] = (
    ("wheel_width_m=0.005", {"wheel_width_m": 0.005}),
    # Ten times the gain needs a tenth of the step (build_mjcf's stability bound).
    ("drive_kv_nms_rad=15, timestep_s=2e-4", {"drive_kv_nms_rad": 15.0, "timestep_s": 2e-4}),
    ("friction_torsion_m=0", {"friction_torsion_m": 0.0}),
    ("condim=3", {"condim": 3}),
    ("timestep_s=5e-4", {"timestep_s": 5e-4}),
)
#: The numbers of a segment summary whose median over seeds is reported.
SEGMENT_KEYS = (
    "divergence_m",
    "yaw_divergence_deg",
    "relative_error_m",
    "relative_yaw_error_deg",
    "scrub_kinematic_m",
    "scrub_mujoco_m",
)
STEP_KEYS = ("rise_time_s", "settling_time_s", "overshoot", "final_error_rad")


def _median(values: list[Any]) -> float | None:
    x = [v for v in values if v is not None]
    return float(np.median(x)) if len(x) == len(values) and x else None


def median_summary(comparisons: list[PlantComparison]) -> dict[str, Any]:
    """Return the median over seeds of every summary number (None if a seed has none)."""
    runs = [c.summary() for c in comparisons]
    out: dict[str, Any] = {"seeds": [r["seed"] for r in runs]}
    for key in ("max_divergence_m", "max_yaw_divergence_deg", "scrub_kinematic_m"):
        out[key] = _median([r[key] for r in runs])
    for key in ("scrub_mujoco_m", "scrub_ratio"):
        out[key] = _median([r[key] for r in runs])
    for plant in ("step_kinematic", "step_mujoco"):
        steps = [r[plant] for r in runs]
        out[plant] = (
            None
            if any(s is None for s in steps)
            else {k: _median([s[k] for s in steps]) for k in STEP_KEYS}
        )
    segments = []
    for j, seg in enumerate(runs[0]["segments"]):
        row = {"name": seg["name"], "start_s": seg["start_s"], "end_s": seg["end_s"]}
        row.update({k: _median([r["segments"][j][k] for r in runs]) for k in SEGMENT_KEYS})
        segments.append(row)
    out["segments"] = segments
    return out


def time_ticks(robot: Robot, script: ValidationScript, rounds: int) -> dict[str, Any]:
    """Return the per-tick cost of both plants (default settings), taking turns tick by tick."""
    commands = script_commands(robot, script)
    dt = commands.dt_s
    wall: dict[str, list[np.ndarray]] = {"kinematic": [], "mujoco": []}
    cpu: dict[str, list[np.ndarray]] = {"kinematic": [], "mujoco": []}
    for r in range(rounds):
        plants: dict[str, Plant | MujocoPlant] = {
            "kinematic": Plant(robot, PlantSettings(), seed=r),
            "mujoco": MujocoPlant(robot, MujocoPlantSettings(), seed=r),
        }
        samples = {k: np.empty((len(commands), 2)) for k in plants}
        for k in range(len(commands)):
            command = commands.command(k)
            for name, plant in plants.items():
                c0, t0 = time.thread_time(), time.perf_counter()
                plant.step(command, dt)
                samples[name][k] = (time.perf_counter() - t0, time.thread_time() - c0)
        for name, s in samples.items():
            wall[name].append(s[:, 0] * 1e3)
            cpu[name].append(s[:, 1] * 1e3)
    out: dict[str, Any] = {"ticks_per_round": len(commands), "rounds": rounds, "dt_s": dt}
    for name in wall:
        p50 = float(np.median([np.percentile(w, 50) for w in wall[name]]))
        out[name] = {
            "wall_p50_ms": round(p50, 4),
            "wall_p99_ms": round(float(np.median([np.percentile(w, 99) for w in wall[name]])), 4),
            "cpu_p50_ms": round(float(np.median([np.percentile(c, 50) for c in cpu[name]])), 4),
            "real_time_factor": round(dt * 1e3 / p50, 1),
        }
    return out


def _fmt(value: float | None, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def segment_table(summary: dict[str, Any]) -> list[str]:
    lines = [
        "| segment | t [s] | divergence at end [m] | yaw divergence at end [deg] | "
        "own error [m] | own yaw error [deg] | scrub kinematic [m] | scrub MuJoCo [m] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in summary["segments"]:
        lines.append(
            f"| {s['name']} | {s['start_s']:.1f}-{s['end_s']:.1f} | {_fmt(s['divergence_m'])} | "
            f"{_fmt(s['yaw_divergence_deg'], 2)} | {_fmt(s['relative_error_m'])} | "
            f"{_fmt(s['relative_yaw_error_deg'], 2)} | {_fmt(s['scrub_kinematic_m'], 4)} | "
            f"{_fmt(s['scrub_mujoco_m'], 4)} |"
        )
    ratio = summary["scrub_ratio"]
    lines.append(
        f"| **whole script** | | max {_fmt(summary['max_divergence_m'])} | "
        f"max {_fmt(summary['max_yaw_divergence_deg'], 2)} | | | "
        f"{_fmt(summary['scrub_kinematic_m'], 4)} | {_fmt(summary['scrub_mujoco_m'], 4)} "
        f"(× {_fmt(ratio, 1)}) |"
    )
    return lines


def step_table(noiseless: dict[str, Any], noisy: dict[str, Any]) -> list[str]:
    lines = [
        "| plant | rise 10-90 % [s] | settling 2 % [s] | overshoot [%] | final error [deg] |",
        "|---|---|---|---|---|",
    ]
    for label, summary in (("noiseless", noiseless), ("noisy, median", noisy)):
        for plant, name in (("step_kinematic", "kinematic"), ("step_mujoco", "MuJoCo")):
            m = summary[plant]
            if m is None:
                continue
            final = None if m["final_error_rad"] is None else math.degrees(m["final_error_rad"])
            overshoot = None if m["overshoot"] is None else 100.0 * m["overshoot"]
            lines.append(
                f"| {name} ({label}) | {_fmt(m['rise_time_s'])} | "
                f"{_fmt(m['settling_time_s'])} | {_fmt(overshoot, 2)} | {_fmt(final, 3)} |"
            )
    return lines


def markdown(report: dict[str, Any]) -> str:
    machine = report["machine"]
    timing = report["timing"]
    seeds = report["noisy"]["seeds"]
    lines = [
        "# The MuJoCo plant against the kinematic plant",
        "",
        "Generated by (from the repository's root):",
        "",
        "```sh",
        report["command"],
        "```",
        "",
        f"{report['date']}, {machine['processor']} ({machine['cpus']} cpus), robot "
        f"`{report['robot']}`, {report['duration_s']:.0f} s of script at "
        f"{1.0 / report['dt_s']:.0f} Hz. Both plants get the same wheel commands (eq. (5) of "
        "the script's body velocity); the divergence is MuJoCo minus kinematic, accumulated "
        "from t = 0; the *own* error is the segment's relative pose error (each plant's "
        "motion over the segment in its own start frame), free of what earlier segments "
        "left. Scrub: the kinematic plant's rigid-fit residual, MuJoCo's contact-point "
        "slip, each integrated and summed over the wheels.",
        "",
        "## Noiseless (seed 0)",
        "",
        *segment_table(report["noiseless"]),
        "",
        f"## Default noise, median of {len(seeds)} seeds ({seeds[0]}-{seeds[-1]})",
        "",
        *segment_table(report["noisy"]),
        "",
        "## Steering step of 90° at rest (slowest wheel)",
        "",
        *step_table(report["noiseless"], report["noisy"]),
        "",
        f"## Cost of one 10 ms control tick (default settings, {timing['rounds']} rounds of "
        f"{timing['ticks_per_round']} ticks)",
        "",
        "| plant | wall p50 [ms] | wall p99 [ms] | CPU p50 [ms] | real time × |",
        "|---|---|---|---|---|",
    ]
    for name, label in (("kinematic", "kinematic"), ("mujoco", "MuJoCo")):
        t = timing[name]
        lines.append(
            f"| {label} | {t['wall_p50_ms']:.3f} | {t['wall_p99_ms']:.3f} | "
            f"{t['cpu_p50_ms']:.3f} | {t['real_time_factor']:.0f} |"
        )
    if report["sensitivity"]:
        lines += [
            "",
            "## Sensitivity: one MuJoCo setting changed (noiseless)",
            "",
            "| MuJoCo setting | forward: own error [m] | rotation: own yaw error [deg] | "
            "arc: own yaw error [deg] | max divergence [m] | scrub MuJoCo [m] |",
            "|---|---|---|---|---|---|",
        ]
        for row in report["sensitivity"]:
            lines.append(
                f"| {row['variant']} | {_fmt(row['forward_error_m'], 4)} | "
                f"{_fmt(row['rotation_yaw_error_deg'], 2)} | "
                f"{_fmt(row['arc_yaw_error_deg'], 2)} | {_fmt(row['max_divergence_m'])} | "
                f"{_fmt(row['scrub_mujoco_m'], 4)} |"
            )
    return "\n".join(lines) + "\n"


def _own(summary: dict[str, Any], name: str, key: str) -> float | None:
    return next((s[key] for s in summary["segments"] if s["name"] == name), None)


def _print_table(title: str, summary: dict[str, Any]) -> None:
    print(f"\n{title}")
    print(
        f"{'segment':<11} {'t [s]':>11} {'div [m]':>8} {'yaw [deg]':>9} {'own [m]':>8} "
        f"{'own yaw':>8} {'scrub kin':>9} {'scrub mj':>9}"
    )
    for s in summary["segments"]:
        print(
            f"{s['name']:<11} {s['start_s']:>5.1f}-{s['end_s']:<5.1f} {s['divergence_m']:>8.4f} "
            f"{s['yaw_divergence_deg']:>9.2f} {s['relative_error_m']:>8.4f} "
            f"{s['relative_yaw_error_deg']:>8.2f} {s['scrub_kinematic_m']:>9.4f} "
            f"{s['scrub_mujoco_m']:>9.4f}"
        )
    print(
        f"max divergence {summary['max_divergence_m']:.4f} m, "
        f"{summary['max_yaw_divergence_deg']:.2f} deg; scrub {summary['scrub_kinematic_m']:.4f} "
        f"/ {summary['scrub_mujoco_m']:.4f} m (x {_fmt(summary['scrub_ratio'], 1)})"
    )
    for plant in ("step_kinematic", "step_mujoco"):
        m = summary[plant]
        if m is not None:
            print(
                f"{plant}: rise {_fmt(m['rise_time_s'])} s, settling "
                f"{_fmt(m['settling_time_s'])} s, overshoot {100 * (m['overshoot'] or 0):.2f} %"
            )


def main(argv: list[str] | None = None) -> int:
    """Run the comparisons; print the tables; write JSON, the figure and the markdown."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--hold", type=float, default=3.0, help="motion segment length [s]")
    parser.add_argument("--seeds", type=int, default=5, help="seeds of the noisy runs")
    parser.add_argument("--rounds", type=int, default=5, help="rounds of the tick timing")
    parser.add_argument("--no-sensitivity", action="store_true")
    parser.add_argument("--json", type=Path, default=ROOT / "docs/mujoco_validation.json")
    parser.add_argument("--plot", type=Path, default=ROOT / "docs/mujoco_validation.png")
    parser.add_argument("--markdown", type=Path, default=ROOT / "docs/mujoco_validation.md")
    args = parser.parse_args(argv)
    robot = Robot.paper()
    script = validation_script(hold_s=args.hold)
    t_start = time.perf_counter()

    noiseless = compare_plants(
        robot, script, PlantSettings.noiseless(), MujocoPlantSettings.noiseless(), seed=0
    )
    noisy = [compare_plants(robot, script, seed=s) for s in range(args.seeds)]
    timing = time_ticks(robot, script, args.rounds)
    sensitivity = []
    if not args.no_sensitivity:
        for label, change in (("defaults", {}), *SENSITIVITY):
            c = compare_plants(
                robot,
                script,
                PlantSettings.noiseless(),
                MujocoPlantSettings.noiseless(**change),
                seed=0,
            )
            s = c.summary()
            sensitivity.append(
                {
                    "variant": label,
                    "change": change,
                    "forward_error_m": _own(s, "forward", "relative_error_m"),
                    "rotation_yaw_error_deg": _own(s, "rotation", "relative_yaw_error_deg"),
                    "arc_yaw_error_deg": _own(s, "arc", "relative_yaw_error_deg"),
                    "max_divergence_m": s["max_divergence_m"],
                    "scrub_mujoco_m": s["scrub_mujoco_m"],
                }
            )
    elapsed = time.perf_counter() - t_start

    words = [f"--hold {args.hold:g}", f"--seeds {args.seeds}", f"--rounds {args.rounds}"]
    if args.no_sensitivity:
        words.append("--no-sensitivity")
    for option in ("json", "plot", "markdown"):
        path = getattr(args, option)
        if path != parser.get_default(option):
            words.append(f"--{option} {path}")
    command = "python benchmarks/mujoco_validation.py " + " ".join(words)
    report: dict[str, Any] = {
        "command": command,
        "date": date.today().isoformat(),
        "machine": machine_info(),
        "robot": robot.name,
        "duration_s": script.duration_s,
        "dt_s": script.dt_s,
        "script": [
            {
                "name": s.name,
                "duration_s": s.duration_s,
                "velocity": list(s.velocity),
                "steer_step_rad": s.steer_step_rad,
                "realign": s.realign,
            }
            for s in script.segments
        ],
        "noiseless": noiseless.summary(),
        "noisy": median_summary(noisy),
        "noisy_per_seed": [c.summary() for c in noisy],
        "timing": timing,
        "sensitivity": sensitivity,
        "run_time_s": round(elapsed, 1),
    }
    for c in [report["noisy"], *report["noisy_per_seed"]]:
        c.pop("settings", None)

    print(f"machine: {report['machine']['processor']}, {report['machine']['cpus']} cpus")
    _print_table("noiseless (seed 0)", report["noiseless"])
    _print_table(f"default noise, median of {args.seeds} seeds", report["noisy"])
    print(f"\nper 10 ms tick ({args.rounds} rounds of {timing['ticks_per_round']} ticks):")
    for name in ("kinematic", "mujoco"):
        t = timing[name]
        print(
            f"  {name:<9} wall p50 {t['wall_p50_ms']:.3f} ms, p99 {t['wall_p99_ms']:.3f} ms, "
            f"cpu p50 {t['cpu_p50_ms']:.3f} ms, {t['real_time_factor']:.0f}x real time"
        )
    for row in sensitivity:
        print(
            f"  sensitivity {row['variant']:<38} forward {_fmt(row['forward_error_m'], 4)} m, "
            f"rotation {_fmt(row['rotation_yaw_error_deg'], 2)}"
            f" deg, arc {_fmt(row['arc_yaw_error_deg'], 2)} deg, max divergence "
            f"{row['max_divergence_m']:.3f} m, scrub {row['scrub_mujoco_m']:.4f} m"
        )
    print(f"run time {elapsed:.1f} s")

    for path in (args.json, args.plot, args.markdown):
        path.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=1, allow_nan=False) + "\n")
    noiseless.plot().savefig(args.plot, dpi=100)
    args.markdown.write_text(markdown(report))
    print(f"wrote {args.json}, {args.plot}, {args.markdown}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
