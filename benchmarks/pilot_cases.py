"""Re-run chosen cases of the robustness sweep with planner settings changed.

A pilot of a planner change: the (course, robot) cases of ``docs/robustness`` that a
tracker missed a target on, or any named ones, run again over three seeds with the
present code and ``--set`` overrides of :class:`~mpc4wis.planning.mpc_planner.
MpcPlannerSettings`, each case judged against the records' best aug-DWA as
``mpc4wis experiment`` judges it (:mod:`mpc4wis.robustness`). It prints a line a case and
the counts of cases that meet each target; the records are not changed. Run::

    PYTHONPATH=. .venv/bin/python benchmarks/pilot_cases.py --config mpc-daqp \\
        --missed RECORDS.json [--case COURSE/ROBOT ...] [--set NAME=VALUE ...] [--jobs 2]

``--missed`` takes a ``robustness.json`` (e.g. an older one: ``git show
<rev>:docs/robustness/robustness.json > before.json``) and picks the cases of
``--config`` that miss any target there; the verdicts use the best aug-DWA of
``docs/robustness/robustness.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from mpc4wis.experiments import RunSpec, run_one
from mpc4wis.model import Robot
from mpc4wis.planning.registry import planner_params
from mpc4wis.robustness import at_most_a_third

ROOT = Path(__file__).resolve().parent.parent
RECORDS = ROOT / "docs" / "robustness"


def _missed(path: Path, config: str) -> list[tuple[str, str]]:
    checks = json.loads(path.read_text())["checks"]
    return [
        (c["scenario"], c["robot"])
        for c in checks
        if c["config"] == config
        and not (c["wheel_flips_ok"] and c["discontinuities_ok"] and c["time_ratio"] <= 1.0)
    ]


def _value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _run(job: tuple[str, str, str, int, dict[str, Any]]) -> tuple[tuple[str, str], dict]:
    course, robot, config, seed, overrides = job
    params = planner_params(config)
    params = dataclasses.replace(params, planner=dataclasses.replace(params.planner, **overrides))
    spec = RunSpec(
        scenario=str(RECORDS / "generated" / "courses" / f"{course}.toml"),
        config=config,
        seed=seed,
        robot=Robot.from_toml(RECORDS / "generated" / "robots" / f"{robot}.toml"),
        params=params,
    )
    record, _ = run_one(spec)
    return (course, robot), record


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="mpc-daqp")
    ap.add_argument("--missed", type=Path, help="pick the cases missed in this robustness.json")
    ap.add_argument("--case", action="append", default=[], help="COURSE/ROBOT (repeatable)")
    ap.add_argument("--set", action="append", default=[], help="NAME=VALUE planner setting")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    cases = _missed(args.missed, args.config) if args.missed else []
    cases += [tuple(c.split("/", 1)) for c in args.case if tuple(c.split("/", 1)) not in cases]
    if not cases:
        ap.error("no cases: give --missed and/or --case")
    overrides = {k: _value(v) for k, v in (s.split("=", 1) for s in args.set)}
    refs = {
        (c["scenario"], c["robot"]): c
        for c in json.loads((RECORDS / "robustness.json").read_text())["checks"]
        if c["config"] == args.config
    }
    jobs = [(c, r, args.config, s, overrides) for c, r in cases for s in range(args.seeds)]
    runs: dict[tuple[str, str], list[dict]] = {}
    with ProcessPoolExecutor(args.jobs) as pool:
        for key, record in pool.map(_run, jobs):
            runs.setdefault(key, []).append(record)
    totals = {"flips": 0, "disc": 0, "time_le": 0, "within_5pct": 0}
    travel = 0.0
    for key in cases:
        recs, ref = runs[key], refs[key]
        flips = statistics.median(r["wheel_flips"] for r in recs)
        disc = statistics.median(r["discontinuities"] for r in recs)
        time_s = statistics.median(r["travel_time_s"] for r in recs)
        ratio = time_s / ref["ref_travel_time_s"]
        totals["flips"] += at_most_a_third(flips, ref["ref_wheel_flips"])
        totals["disc"] += at_most_a_third(disc, ref["ref_discontinuities"])
        totals["time_le"] += ratio <= 1.0
        totals["within_5pct"] += ratio <= 1.05
        travel += time_s
        print(
            f"{key[0]:22s} {key[1]:22s} time {time_s:5.1f} s ({ratio:.3f} of the best aug-DWA)"
            f"  flips {flips:4.1f} ({ref['ref_wheel_flips']:.1f})"
            f"  disc. {disc:3.1f} ({ref['ref_discontinuities']:.1f})"
        )
    print(
        f"{len(cases)} cases, {args.config} {overrides or ''}: wheel flips <= 1/3 "
        f"{totals['flips']}, discontinuities <= 1/3 {totals['disc']}, time <= best "
        f"{totals['time_le']}, within +5 % {totals['within_5pct']}; median times summed "
        f"{travel:.1f} s"
    )


if __name__ == "__main__":
    main()
