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
``--config`` that miss any target there; the verdicts (:func:`~mpc4wis.robustness.
robustness_report`) use the aug-DWA runs of ``docs/robustness/results.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from mpc4wis.experiments import RunSpec, run_one
from mpc4wis.model import Robot
from mpc4wis.planning.registry import planner_params
from mpc4wis.robustness import REFERENCE_CONFIGS, robustness_report

ROOT = Path(__file__).resolve().parent.parent
RECORDS = ROOT / "docs" / "robustness"


def _missed(path: Path, config: str) -> list[tuple[str, str]]:
    checks = json.loads(path.read_text())["checks"]
    return [
        (c["scenario"], c["robot"])
        for c in checks
        if c["config"] == config
        and not (
            c["all_reached"]
            and c["wheel_flips_ok"]
            and c["discontinuities_ok"]
            and c["time_ratio"] is not None
            and c["time_ratio"] <= 1.0
        )
    ]


def _value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _run(job: tuple[str, str, str, int, dict[str, Any]]) -> dict[str, Any]:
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
    return record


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
    jobs = [(c, r, args.config, s, overrides) for c, r in cases for s in range(args.seeds)]
    with ProcessPoolExecutor(args.jobs) as pool:
        records = list(pool.map(_run, jobs))
    chosen = set(cases)
    references = [
        r
        for r in json.loads((RECORDS / "results.json").read_text())["runs"]
        if r["config"] in REFERENCE_CONFIGS and (r["scenario"], r["robot"]) in chosen
    ]
    report = robustness_report(references + records, configs=(args.config,))
    for c in report.of(args.config):
        ratio = "-" if c.time_ratio is None else f"{c.time_ratio:.3f}"
        print(
            f"{c.scenario:22s} {c.robot:22s} time {c.travel_time_s} s ({ratio} of the best"
            f" aug-DWA)  flips {c.wheel_flips:4.1f} ({c.ref_wheel_flips})"
            f"  disc. {c.discontinuities:3.1f} ({c.ref_discontinuities})"
        )
    t = report.totals(args.config)
    travel = sum(c.travel_time_s or 0.0 for c in report.of(args.config))
    print(
        f"{t['cases']} cases, {args.config} {overrides or ''}: wheel flips <= 1/3 "
        f"{t['wheel_flips_ok']}, discontinuities <= 1/3 {t['discontinuities_ok']}, time <= "
        f"best {t['time_le_best']}, within +5 % {t['time_within_5pct']}; median times "
        f"summed {travel:.1f} s"
    )


if __name__ == "__main__":
    main()
