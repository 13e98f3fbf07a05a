"""Robustness sweeps: generated courses × generated robots, and the report on them.

:func:`generate_cases` writes seeded courses and robots
(:mod:`mpc4wis.sim.generator`) into ``<out>/generated/`` so that any run can be replayed
with ``mpc4wis simulate --scenario <course.toml> --robot <robot.toml> --seed S``.
:func:`run_generated_sweep` runs the sweep over them (every course with every robot) and
writes ``results.json`` and ``table.md`` as :func:`mpc4wis.experiments.run_sweep` does, plus
``robustness.md`` / ``robustness.json`` (:func:`robustness_report`) and the figures of the
worst cases (``worst/*.png``, re-run from their seeds).

A *case* is one course driven by one robot. For each tracker configuration and case the
report checks the targets against the best of the reference configurations (aug-DWA-1..4
by default):

- every goal reached in every run, and no contact;
- median discontinuities and median wheel flips at most a third of the best reference's
  (0 where that is below 3);
- median travel time at most the best reference's (on at least 95 % of the cases), and
  never more than 5 % above it.

It also compares the heading behaviour on courses whose goals hold one heading: the total
``|Δyaw|`` driven per metre travelled (``yaw_per_m``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mpc4wis.errors import ConfigurationError

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from mpc4wis.experiments import SweepResult
    from mpc4wis.model import Robot
    from mpc4wis.planning.registry import PlannerParams

__all__ = [
    "REFERENCE_CONFIGS",
    "TRACKER_CONFIGS",
    "CaseCheck",
    "RobustnessReport",
    "at_most_a_third",
    "generate_cases",
    "merge_sweeps",
    "robustness_report",
    "run_generated_sweep",
]

#: The configurations whose best result each case is compared with.
REFERENCE_CONFIGS: tuple[str, ...] = ("aug-DWA-1", "aug-DWA-2", "aug-DWA-3", "aug-DWA-4")
#: The configurations the targets apply to.
TRACKER_CONFIGS: tuple[str, ...] = ("mpc-osqp", "mpc-daqp")


def at_most_a_third(mine: float, ref: float) -> bool:
    """Return True when ``mine`` is at most a third of ``ref``, and 0 where ``ref`` is below 3.

    The targets' rule for stops and wheel flips against the best reference: below three
    a third is less than one, so only none counts.
    """
    return mine == 0 if ref < 3 else mine <= ref / 3.0


def generate_cases(
    out_dir: str | Path,
    n_courses: int,
    seed: int = 0,
    families: Sequence[str] | None = None,
    n_robots: int = 4,
    robots: Sequence[Robot] = (),
) -> tuple[list[str], list[Robot]]:
    """Write ``n_courses`` courses and the robots to ``<out_dir>/generated``.

    Parameters
    ----------
    out_dir
        The sweep's output directory.
    n_courses
        How many courses (the families take turns).
    seed
        Seed of the courses and of the generated robots.
    families
        Course families (None = all of :data:`mpc4wis.sim.generator.FAMILIES`).
    n_robots
        How many robots to generate when ``robots`` is empty (the kinds take turns).
    robots
        Robots to use instead of generated ones.

    Returns
    -------
    tuple
        The course files (paths as strings) and the robots.
    """
    from mpc4wis.sim.generator import FAMILIES, generate_courses, generate_robots, write_generated

    courses = generate_courses(n_courses, seed, tuple(families or FAMILIES))
    chosen = list(robots) if robots else generate_robots(n_robots, seed)
    written = write_generated(Path(out_dir) / "generated", courses, chosen)
    return [str(p) for p in written["courses"]], chosen


@dataclass(frozen=True)
class CaseCheck:
    """The targets of one tracker configuration on one case (course × robot).

    Attributes
    ----------
    scenario, robot, config
        The case and the configuration.
    held_heading
        True when every goal of the course holds one heading.
    runs, reached
        Runs, and runs that reached every goal.
    contacts
        Collisions summed over the runs.
    discontinuities, wheel_flips, travel_time_s, yaw_per_m
        Medians over the runs (travel time: over the runs that reached every goal).
    best_reference
        The reference configuration with the lowest median travel time (None if none
        reached every goal in any run).
    ref_discontinuities, ref_wheel_flips, ref_travel_time_s, ref_yaw_per_m
        The best medians among the references (each metric's own best).
    """

    scenario: str
    robot: str
    config: str
    held_heading: bool
    runs: int
    reached: int
    contacts: int
    discontinuities: float
    wheel_flips: float
    travel_time_s: float | None
    yaw_per_m: float | None
    best_reference: str | None
    ref_discontinuities: float | None
    ref_wheel_flips: float | None
    ref_travel_time_s: float | None
    ref_yaw_per_m: float | None

    @property
    def all_reached(self) -> bool:
        """Every run reached every goal."""
        return self.reached == self.runs

    @property
    def time_ratio(self) -> float | None:
        """Median travel time over the best reference's (None when either is missing)."""
        if self.travel_time_s is None or self.ref_travel_time_s is None:
            return None
        return self.travel_time_s / self.ref_travel_time_s

    def _third(self, mine: float, ref: float | None) -> bool:
        return ref is None or at_most_a_third(mine, ref)

    @property
    def discontinuities_ok(self) -> bool:
        """At most a third of the best reference's median (0 where that is below 3)."""
        return self._third(self.discontinuities, self.ref_discontinuities)

    @property
    def wheel_flips_ok(self) -> bool:
        """As :attr:`discontinuities_ok`, for wheel flips."""
        return self._third(self.wheel_flips, self.ref_wheel_flips)

    def as_dict(self) -> dict[str, Any]:
        """Return the check as a JSON-friendly dict (with the derived verdicts)."""
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        out.update(
            all_reached=self.all_reached,
            time_ratio=self.time_ratio,
            discontinuities_ok=self.discontinuities_ok,
            wheel_flips_ok=self.wheel_flips_ok,
        )
        return out


@dataclass
class RobustnessReport:
    """The targets over every case, per tracker configuration.

    Attributes
    ----------
    checks
        One :class:`CaseCheck` per case and tracker configuration.
    configs
        The tracker configurations checked.
    """

    checks: list[CaseCheck]
    configs: tuple[str, ...]
    _totals: dict[str, dict[str, Any]] = field(default_factory=dict, repr=False)

    def of(self, config: str) -> list[CaseCheck]:
        """Return the checks of one configuration."""
        return [c for c in self.checks if c.config == config]

    def totals(self, config: str) -> dict[str, Any]:
        """Return the aggregate verdicts of one configuration (see the module notes)."""
        checks = self.of(config)
        ratios = [c.time_ratio for c in checks if c.time_ratio is not None]
        held = [c for c in checks if c.held_heading and c.yaw_per_m is not None]
        return {
            "cases": len(checks),
            "runs": sum(c.runs for c in checks),
            "runs_reached": sum(c.reached for c in checks),
            "cases_all_reached": sum(c.all_reached for c in checks),
            "contacts": sum(c.contacts for c in checks),
            "discontinuities_ok": sum(c.discontinuities_ok for c in checks),
            "wheel_flips_ok": sum(c.wheel_flips_ok for c in checks),
            "time_compared": len(ratios),
            "time_le_best": sum(r <= 1.0 + 1e-9 for r in ratios),
            "time_within_5pct": sum(r <= 1.05 + 1e-9 for r in ratios),
            "time_ratio_median": float(np.median(ratios)) if ratios else None,
            "time_ratio_max": max(ratios) if ratios else None,
            "held_cases": len(held),
            "yaw_per_m_median": _median([c.yaw_per_m for c in held]),
            "ref_yaw_per_m_median": _median([c.ref_yaw_per_m for c in held]),
        }

    def passed(self, config: str) -> dict[str, bool]:
        """Return each target's verdict for one configuration."""
        t = self.totals(config)
        compared = max(t["time_compared"], 1)
        return {
            "every goal reached": t["runs_reached"] == t["runs"],
            "0 contacts": t["contacts"] == 0,
            "discontinuities <= 1/3": t["discontinuities_ok"] == t["cases"],
            "wheel flips <= 1/3": t["wheel_flips_ok"] == t["cases"],
            "time <= best on >= 95 %": t["time_le_best"] >= 0.95 * compared,
            "time never > +5 %": t["time_within_5pct"] == t["time_compared"],
        }

    def worst(self, config: str, k: int = 5) -> list[CaseCheck]:
        """Return the ``k`` worst cases of a configuration (failures first, then time)."""

        def badness(c: CaseCheck) -> tuple[float, ...]:
            return (
                float(c.runs - c.reached),
                float(c.contacts),
                float(not c.discontinuities_ok) + float(not c.wheel_flips_ok),
                c.time_ratio or 0.0,
            )

        return sorted(self.of(config), key=badness, reverse=True)[:k]

    def to_markdown(self) -> str:
        """Return the report as Markdown (totals, verdicts and the worst cases)."""
        lines = ["# Robustness on generated courses and robots", ""]
        for config in self.configs:
            t = self.totals(config)
            if not t["cases"]:
                continue
            lines += [f"## {config}", ""]
            lines.append(
                f"- cases (course × robot): {t['cases']}, runs: {t['runs']}, runs reaching "
                f"every goal: {t['runs_reached']} ({t['cases_all_reached']} cases in every run)"
            )
            lines.append(f"- contacts: {t['contacts']}")
            lines.append(
                f"- median discontinuities ≤ ⅓ of the best aug-DWA's: "
                f"{t['discontinuities_ok']}/{t['cases']} cases; wheel flips: "
                f"{t['wheel_flips_ok']}/{t['cases']}"
            )
            lines.append(
                f"- median travel time ≤ the best aug-DWA's: {t['time_le_best']}/"
                f"{t['time_compared']} cases; within +5 %: {t['time_within_5pct']}/"
                f"{t['time_compared']}; ratio median {_fmt(t['time_ratio_median'], 3)}, "
                f"max {_fmt(t['time_ratio_max'], 3)}"
            )
            lines.append(
                f"- held-heading cases ({t['held_cases']}): |Δyaw| per metre, median "
                f"{_fmt(t['yaw_per_m_median'], 2)} rad/m against the best aug-DWA's "
                f"{_fmt(t['ref_yaw_per_m_median'], 2)}"
            )
            verdicts = self.passed(config)
            lines.append(
                "- targets: " + ", ".join(f"{k} {'✓' if v else '✗'}" for k, v in verdicts.items())
            )
            lines += ["", "Worst cases:", ""]
            lines.append(
                "| course | robot | reached | contacts | disc. (best aug-DWA) | flips | "
                "time s (best aug-DWA) | ratio |"
            )
            lines.append("|---|---|---|---|---|---|---|---|")
            for c in self.worst(config):
                lines.append(
                    f"| {c.scenario} | {c.robot} | {c.reached}/{c.runs} | {c.contacts} | "
                    f"{_fmt(c.discontinuities)} ({_fmt(c.ref_discontinuities)}) | "
                    f"{_fmt(c.wheel_flips)} ({_fmt(c.ref_wheel_flips)}) | "
                    f"{_fmt(c.travel_time_s)} ({_fmt(c.ref_travel_time_s)} "
                    f"{c.best_reference or '-'}) | {_fmt(c.time_ratio, 3)} |"
                )
            lines.append("")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """Return the report as JSON-friendly data."""
        return {
            "configs": list(self.configs),
            "totals": {c: self.totals(c) for c in self.configs},
            "passed": {c: self.passed(c) for c in self.configs},
            "checks": [c.as_dict() for c in self.checks],
        }

    def plot(self, ax: Any = None) -> Figure:
        """Draw each case's travel-time ratio against the best aug-DWA's, per tracker."""
        import matplotlib.pyplot as plt

        if ax is None:
            fig, ax = plt.subplots(figsize=(8.0, 4.0))
        else:
            fig = ax.figure
        for i, config in enumerate(self.configs):
            ratios = sorted(c.time_ratio for c in self.of(config) if c.time_ratio is not None)
            ax.plot(np.arange(len(ratios)), ratios, marker=".", lw=1, label=config, zorder=3 - i)
        ax.axhline(1.0, color="k", lw=0.8)
        ax.axhline(1.05, color="k", lw=0.8, ls="--")
        ax.set_xlabel("case (sorted)")
        ax.set_ylabel("median travel time / best aug-DWA's")
        ax.legend()
        ax.grid(alpha=0.3)
        return fig


def _median(values: Sequence[float | None]) -> float | None:
    x = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.median(x)) if x else None


def _fmt(value: float | None, digits: int = 1) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def robustness_report(
    records: Sequence[dict[str, Any]],
    configs: Sequence[str] = TRACKER_CONFIGS,
    references: Sequence[str] = REFERENCE_CONFIGS,
    held: dict[str, bool] | None = None,
) -> RobustnessReport:
    """Check the robustness targets on a sweep's records (see the module notes).

    Parameters
    ----------
    records
        The records of a sweep (``results.json``'s ``runs``).
    configs
        The configurations to check.
    references
        The configurations to compare with (their best per case and metric).
    held
        ``{scenario: True}`` for the courses whose goals hold one heading (None: read
        from each record's ``scenario_file``).
    """
    by_case: dict[tuple[str, str], dict[str, list[dict[str, Any]]]] = {}
    for rec in records:
        key = (rec["scenario"], str(rec.get("robot")))
        by_case.setdefault(key, {}).setdefault(rec["config"], []).append(rec)
    held = dict(held or {})
    checks = []
    for (scenario, robot), by_config in by_case.items():
        if scenario not in held:
            held[scenario] = _holds_heading(by_config)
        refs = [_medians(by_config[r]) for r in references if r in by_config]
        best = _best(refs, [r for r in references if r in by_config])
        for config in configs:
            if config not in by_config:
                continue
            m = _medians(by_config[config])
            checks.append(
                CaseCheck(
                    scenario=scenario,
                    robot=robot,
                    config=config,
                    held_heading=held[scenario],
                    runs=m["runs"],
                    reached=m["reached"],
                    contacts=m["contacts"],
                    discontinuities=m["discontinuities"],
                    wheel_flips=m["wheel_flips"],
                    travel_time_s=m["travel_time_s"],
                    yaw_per_m=m["yaw_per_m"],
                    **best,
                )
            )
    return RobustnessReport(
        checks, tuple(c for c in configs if any(k.config == c for k in checks))
    )


def _medians(recs: list[dict[str, Any]]) -> dict[str, Any]:
    finished = [r for r in recs if r["status"] != "failed"]
    ok = [r for r in recs if r["status"] == "ok"]
    disc = _median([r["discontinuities"] for r in finished])
    flips = _median([r["wheel_flips"] for r in finished])
    return {
        "runs": len(recs),
        "reached": len(ok),
        "contacts": int(sum(r.get("collisions") or 0 for r in finished)),
        "discontinuities": math.inf if disc is None else disc,
        "wheel_flips": math.inf if flips is None else flips,
        "travel_time_s": _median([r["travel_time_s"] for r in ok]),
        "yaw_per_m": _median([r.get("yaw_per_m") for r in finished]),
    }


def _best(refs: list[dict[str, Any]], names: list[str]) -> dict[str, Any]:
    """Each metric's best median among the references."""
    times = [
        (m["travel_time_s"], n) for m, n in zip(refs, names, strict=True) if m["travel_time_s"]
    ]
    return {
        "best_reference": min(times)[1] if times else None,
        "ref_discontinuities": min((m["discontinuities"] for m in refs), default=None),
        "ref_wheel_flips": min((m["wheel_flips"] for m in refs), default=None),
        "ref_travel_time_s": min(times)[0] if times else None,
        "ref_yaw_per_m": _median([m["yaw_per_m"] for m in refs]) if refs else None,
    }


def _holds_heading(by_config: dict[str, list[dict[str, Any]]]) -> bool:
    """Return True when the course file's goals all ask for one heading."""
    from mpc4wis.sim.scenarios import load_scenario

    for recs in by_config.values():
        for rec in recs:
            path = rec.get("scenario_file")
            if path:
                try:
                    goals = load_scenario(path).goals
                except ConfigurationError:
                    return False
                yaws = {None if g.yaw_rad is None else round(g.yaw_rad, 6) for g in goals}
                return len(yaws) == 1 and None not in yaws
    return False


def run_generated_sweep(
    out_dir: str | Path,
    n_courses: int,
    configs: str | Sequence[str],
    *,
    seed: int = 0,
    families: Sequence[str] | None = None,
    n_robots: int = 4,
    robots: Sequence[Robot] = (),
    runs: int = 3,
    jobs: int = 1,
    executor: str = "process",
    scheduler: str | None = None,
    time_limit_s: float | None = None,
    progress: bool = False,
    worst_figures: int = 4,
    first_seed: int = 0,
    params: Sequence[PlannerParams] = (),
    plant: str = "kinematic",
    profile: str = "simulation",
) -> tuple[SweepResult, RobustnessReport]:
    """Generate courses and robots, run the sweep and write the robustness report.

    Parameters
    ----------
    out_dir
        Where the generated files, results, report and figures go.
    n_courses, seed, families, n_robots, robots
        See :func:`generate_cases`.
    configs
        Configurations as for :func:`mpc4wis.experiments.run_sweep`.
    runs, jobs, executor, scheduler, time_limit_s, progress
        As for :func:`mpc4wis.experiments.run_sweep`.
    worst_figures
        Re-run the first seed of this many worst cases per tracker (beside the best
        aug-DWA) and draw them into ``worst/``.
    first_seed
        The first run seed.
    params
        Parameters of configurations, as for :func:`mpc4wis.experiments.run_sweep`.
    plant, profile
        The physics and the world's profile, as for :func:`mpc4wis.experiments.run_sweep`.
    """
    from mpc4wis.experiments import run_sweep

    out = Path(out_dir)
    paths, chosen = generate_cases(out, n_courses, seed, families, n_robots, robots)
    sweep = run_sweep(
        paths,
        configs,
        runs=runs,
        jobs=jobs,
        executor=executor,
        scheduler=scheduler,
        out_dir=out,
        seed=first_seed,
        time_limit_s=time_limit_s,
        figures=False,
        progress=progress,
        robot=chosen,
        params=params,
        plant=plant,
        profile=profile,
    )
    report = _write_report(out, sweep.records)
    if report.checks:
        by_label = {p.run_label: p for p in params}
        _figures(out, report, sweep.records, chosen, worst_figures, first_seed, by_label)
    return sweep, report


def merge_sweeps(
    dirs: Sequence[str | Path], out_dir: str | Path, worst_figures: int = 4
) -> tuple[list[dict[str, Any]], RobustnessReport]:
    """Merge generated sweeps run in parts (e.g. by configuration, or on two machines).

    Every run is seeded on its own, so the records of the parts equal those of one sweep
    (but for the wall times). The parts must share their generated files; those are
    copied to ``<out_dir>/generated`` and the merged ``results.json``, ``table.md``, the
    report and the figures are written as :func:`run_generated_sweep` writes them.

    A configuration that a later part ran replaces that configuration's runs in the
    parts before it: a sweep rerun for one planner after a change merges into the
    finished sweep (``meta.replaced`` names what was replaced; ``meta.wall_time_s`` is
    the time all parts took, replaced runs included).

    Raises
    ------
    ConfigurationError
        A part without ``results.json``, parts with different generated files, or a run
        (course, robot, configuration, seed) twice in one part.
    """
    import shutil

    from mpc4wis.experiments import format_table, summarise
    from mpc4wis.model import Robot

    if not dirs:
        raise ConfigurationError("merge: give the directories of the parts")
    parts = [Path(d) for d in dirs]
    payloads = []
    for part in parts:
        path = part / "results.json"
        if not path.is_file():
            raise ConfigurationError(f"merge: no results.json in {str(part)!r}")
        payloads.append(_read_part(path))
    files = [_generated_files(part) for part in parts]
    if any(f != files[0] for f in files[1:]):
        raise ConfigurationError(
            "merge: the parts were run on different generated courses or robots; merge "
            "only parts of one --generate N --generate-seed S"
        )
    # each configuration from the last part that ran it
    owner = {c: i for i, p in enumerate(payloads) for c in p["meta"]["configs"]}
    records = [
        r for i, p in enumerate(payloads) for r in p["runs"] if owner.get(r["config"], i) == i
    ]
    keys = [(r["scenario"], r["robot"], r["config"], r["seed"]) for r in records]
    if len(set(keys)) != len(keys):
        raise ConfigurationError("merge: a run appears twice in one part")
    records.sort(key=lambda r: (r["scenario"], r["robot"], r["config"], r["seed"]))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if (out / "generated").resolve() != (parts[0] / "generated").resolve():
        shutil.copytree(parts[0] / "generated", out / "generated", dirs_exist_ok=True)
    for rec in records:  # the merged files live beside the merged results
        if rec.get("scenario_file"):
            rec["scenario_file"] = str(
                out / "generated" / "courses" / Path(rec["scenario_file"]).name
            )
    courses = out / "generated" / "courses"
    meta = {
        **payloads[0]["meta"],
        # the merged files, not the parts' (the parts may live elsewhere or be gone)
        "scenarios": [str(courses / Path(s).name) for s in payloads[0]["meta"]["scenarios"]],
        "configs": list(dict.fromkeys(c for p in payloads for c in p["meta"]["configs"])),
        "wall_time_s": sum(p["meta"]["wall_time_s"] for p in payloads),
        **_provenance(parts, payloads, owner),
    }
    (out / "results.json").write_text(
        json.dumps({"meta": meta, "runs": records}, indent=1, allow_nan=False) + "\n"
    )
    (out / "table.md").write_text(
        format_table(summarise(records), "Discontinuity count and travel time")
    )
    report = _write_report(out, records)
    robots = [Robot.from_toml(p) for p in sorted((out / "generated" / "robots").glob("*.toml"))]
    seed = min((r["seed"] for r in records), default=0)
    if report.checks:
        _figures(out, report, records, robots, worst_figures, seed, {})
    return records, report


def _provenance(
    parts: Sequence[Path], payloads: Sequence[dict[str, Any]], owner: dict[str, int]
) -> dict[str, list[dict[str, Any]]]:
    """Return ``merged_from`` (who ran the kept configurations) and ``replaced``.

    A part that was itself merged contributes its own parts' entries.
    """
    kept: list[dict[str, Any]] = []
    replaced: list[dict[str, Any]] = []
    for i, (part, payload) in enumerate(zip(parts, payloads, strict=True)):
        meta = payload["meta"]
        entries = meta.get("merged_from") or [
            {"part": part.name, "configs": meta["configs"], "created": meta["created"]}
        ]
        for entry in entries:
            mine = [c for c in entry["configs"] if owner.get(c) == i]
            gone = [c for c in entry["configs"] if owner.get(c) != i]
            if mine:
                kept.append({**entry, "configs": mine})
            if gone:
                replaced.append({**entry, "configs": gone})
        replaced.extend(meta.get("replaced") or [])
    out: dict[str, list[dict[str, Any]]] = {"merged_from": kept}
    if replaced:
        out["replaced"] = replaced
    return out


#: The keys of a part's results.json that a merge reads, and of each of its runs.
_PART_META = ("scenarios", "configs", "wall_time_s", "created")
_PART_RUN = ("scenario", "robot", "config", "seed")


def _read_part(path: Path) -> dict[str, Any]:
    """Return a part's ``results.json``, checked for what a merge reads.

    Raises
    ------
    ConfigurationError
        When the file is not UTF-8 JSON written by ``mpc4wis experiment``.
    """
    try:
        payload = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigurationError(
            f"merge: {path}: not a results.json of mpc4wis experiment ({exc}); give the "
            "output directory of a generated sweep"
        ) from exc
    meta = payload.get("meta") if isinstance(payload, dict) else None
    runs = payload.get("runs") if isinstance(payload, dict) else None
    problem = None
    if not isinstance(meta, dict) or any(key not in meta for key in _PART_META):
        problem = f"'meta' with {', '.join(_PART_META)}"
    elif not (
        isinstance(meta["scenarios"], list)
        and isinstance(meta["configs"], list)
        and isinstance(meta["wall_time_s"], int | float)
    ):
        problem = "lists meta.scenarios and meta.configs and a number meta.wall_time_s"
    elif not isinstance(runs, list) or not all(
        isinstance(r, dict) and all(key in r for key in _PART_RUN) for r in runs
    ):
        problem = f"'runs', each with {', '.join(_PART_RUN)}"
    if problem is not None:
        raise ConfigurationError(
            f"merge: {path}: expected {problem}; give the output directory of a generated "
            "sweep (written by mpc4wis experiment --generate)"
        )
    return payload


def _generated_files(part: Path) -> dict[str, bytes]:
    """Return ``{relative path: content}`` of a part's generated files (bytes: any file)."""
    root = part / "generated"
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*.toml"))}


def _write_report(out: Path, records: Sequence[dict[str, Any]]) -> RobustnessReport:
    """Check the records and write ``robustness.md`` and ``robustness.json`` into ``out``."""
    from mpc4wis.experiments import _jsonable

    report = robustness_report(records)
    (out / "robustness.md").write_text(report.to_markdown())
    (out / "robustness.json").write_text(
        json.dumps(_jsonable(report.to_dict()), indent=1, allow_nan=False) + "\n"
    )
    return report


def _figures(
    out: Path,
    report: RobustnessReport,
    records: Sequence[dict[str, Any]],
    robots: Sequence[Robot],
    k: int,
    seed: int,
    params: dict[str, PlannerParams],
) -> None:
    """Draw the time-ratio figure and re-run the worst cases into ``worst/*.png``."""
    import matplotlib.pyplot as plt

    from mpc4wis.io.plotting import save_scenario_figure
    from mpc4wis.sim.runner import run_closed_loop

    fig = report.plot()
    fig.tight_layout()
    fig.savefig(out / "time_ratio.png", dpi=110)
    plt.close(fig)
    files = {r["scenario"]: r["scenario_file"] for r in records if r.get("scenario_file")}
    by_name = {r.name: r for r in robots}
    # the report's figures only: a case no longer among the worst (a merged rerun) has none
    for old in (out / "worst").glob("*.png"):
        old.unlink()
    for config in report.configs:
        for case in report.worst(config, k):
            robot = by_name.get(case.robot)
            if robot is None or case.scenario not in files:
                continue
            names = [config] + ([case.best_reference] if case.best_reference else [])
            results = [
                run_closed_loop(files[case.scenario], params.get(n, n), seed=seed, robot=robot)
                for n in names
            ]
            title = f"{case.scenario} @ {case.robot}"
            save_scenario_figure(
                results, out / "worst" / f"{config}-{case.scenario}-{case.robot}.png", title
            )
