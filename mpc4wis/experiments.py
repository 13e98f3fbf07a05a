"""Sweeps over scenarios × configurations × seeds, and the paper's Table II layout.

:func:`run_sweep` runs every (scenario, configuration, seed) in closed loop
(:func:`mpc4wis.sim.runner.run_closed_loop`) in worker processes, or on a Dask cluster,
and writes into ``out_dir``:

- ``results.json``: ``{"meta": {...}, "runs": [record, ...]}``; ``meta`` says what ran
  where (scenarios, configurations, seeds, time limit, executor, jobs, wall time, the
  machine, the robots and the parameters of configured runs); one record per run with
  ``scenario, config, seed, robot, robot_sha256, scenario_file, policy, status, error,
  reached, goals_reached, n_goals, discontinuities, wheel_flips, travel_time_s,
  collisions, min_clearance_m, scrub_m, recoveries, guard_stops, goal_failure``, the
  planner timings (``planner_calls, planner_time_mean_s / median_s / p99_s / max_s``),
  ``wall_time_s``, ``real_time_factor`` and the discontinuity ``events``. ``status`` is
  ``"ok"`` (every goal reached), ``"timeout"`` (the scenario's time limit ran out),
  ``"goal-failed"`` (the progress monitor gave a goal up; ``goal_failure`` says why) or
  ``"failed"`` (the run raised; ``error`` says what). No run is ever dropped; a run is
  filed under its scenario's name even when it fails before it starts.
- ``table.md``: Table II, the mean, median and standard deviation (sample, ddof = 1) of
  the discontinuity count and the travel time per scenario and configuration. The
  discontinuity statistics cover every run that finished (ok or timeout), the travel
  time only the runs that reached every goal. The winner of each metric in each scenario
  is in bold, chosen like the paper: lowest median, then lowest mean, then lowest
  standard deviation. Then the medians beside the paper's (:func:`format_comparison`)
  and the paper's trends checked on them (:func:`format_trends`).
- ``<scenario>.png``: one trajectory figure per scenario like the paper's Fig. 5, one
  panel per configuration (the first seed), × at each discontinuity event.
- ``traces.npz``: those first-seed runs as compact traces (pose, wheel angles,
  velocities at 10 Hz; :func:`mpc4wis.sim.traces.load_traces`), so that notebooks draw
  them without running again.

Configurations are names of the planner registry (:mod:`mpc4wis.planning.registry`);
``"paper"`` selects the six of Table I and ``"all"`` every registered planner.
"""

from __future__ import annotations

import json
import math
import os
import time
import traceback
from collections.abc import Iterable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mpc4wis.errors import ConfigurationError, check_integer
from mpc4wis.paper import SIM_TABLE_II, paper_row

if TYPE_CHECKING:
    from mpc4wis.model import Robot
    from mpc4wis.planning.registry import PlannerParams
    from mpc4wis.sim.result import RunResult

__all__ = [
    "EXECUTORS",
    "RECORD_FIELDS",
    "RunSpec",
    "SweepResult",
    "format_comparison",
    "format_table",
    "format_trends",
    "paper_trends",
    "resolve_configs",
    "resolve_scenarios",
    "run_one",
    "run_sweep",
    "summarise",
    "sweep_table",
    "winner",
]

EXECUTORS: tuple[str, ...] = ("process", "dask")

#: The fields of every record in ``results.json``, in this order (then ``events``).
RECORD_FIELDS: tuple[str, ...] = (
    "scenario",
    "config",
    "seed",
    "robot",
    "robot_sha256",
    "scenario_file",
    "plant",
    "profile",
    "policy",
    "status",
    "error",
    "reached",
    "goals_reached",
    "n_goals",
    "discontinuities",
    "wheel_flips",
    "travel_time_s",
    "collisions",
    "min_clearance_m",
    "scrub_m",
    "recoveries",
    "guard_stops",
    "goal_failure",
    "yaw_per_m",
    "planner_calls",
    "planner_time_mean_s",
    "planner_time_median_s",
    "planner_time_p99_s",
    "planner_time_max_s",
    "wall_time_s",
    "real_time_factor",
)

_METRICS = {"discontinuities": "Discontinuity count", "travel_time_s": "Travel time (s)"}


# ---------------------------------------------------------------------------------------
# Names
# ---------------------------------------------------------------------------------------
def _split(spec: str | Sequence[str]) -> list[str]:
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    out = [s.strip() for s in items if s.strip()]
    if not out:
        raise ConfigurationError(f"expected one or more comma-separated names, got {spec!r}")
    return out


def resolve_scenarios(spec: str | Sequence[str]) -> tuple[str, ...]:
    """Return scenario names from ``"all"`` or a comma-separated list (names or .toml paths).

    Unknown names raise :class:`~mpc4wis.errors.ConfigurationError` listing the known ones.
    """
    from mpc4wis.sim.scenarios import SCENARIO_NAMES

    names: list[str] = []
    for item in _split(spec):
        if item == "all":
            names.extend(SCENARIO_NAMES)
        elif item in SCENARIO_NAMES or item.endswith(".toml"):
            if item.endswith(".toml") and not Path(item).is_file():
                raise ConfigurationError(f"scenarios: no scenario file {item!r}")
            names.append(item)
        else:
            raise ConfigurationError(
                f"scenarios: unknown scenario {item!r}; choose from all, "
                f"{', '.join(SCENARIO_NAMES)} or give a .toml file"
            )
    return tuple(dict.fromkeys(names))


def resolve_configs(spec: str | Sequence[str], extra: Sequence[str] = ()) -> tuple[str, ...]:
    """Return configuration names from ``"paper"``, ``"all"`` or a comma-separated list.

    ``"paper"`` is the six of Table I, ``"all"`` every name of the planner registry (the
    paper's first); any other item must be a registry name or one of ``extra`` (the
    labels of parameter files).
    """
    from mpc4wis.planning.dwa.presets import PAPER_CONFIGS
    from mpc4wis.planning.registry import planner_names

    registered = (*planner_names(), *extra)
    names: list[str] = []
    for item in _split(spec):
        if item == "paper":
            names.extend(PAPER_CONFIGS)
        elif item == "all":
            names.extend(PAPER_CONFIGS)
            names.extend(registered)
        elif item in registered:
            names.append(item)
        else:
            raise ConfigurationError(
                f"configs: unknown configuration {item!r}; choose from paper, all, "
                f"{', '.join(registered)}"
            )
    return tuple(dict.fromkeys(names))


# ---------------------------------------------------------------------------------------
# One run
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run of a sweep.

    Attributes
    ----------
    scenario
        Scenario name or .toml path.
    config
        Configuration name: a registry name, or the label of ``params``.
    seed
        Seed of the run.
    time_limit_s
        Override of the scenario's time limit in [s], or None.
    keep_result
        Return the full :class:`~mpc4wis.sim.result.RunResult` too (for the figures).
    robot
        The drive; None = ``Robot.paper()``.
    params
        The configuration's parameters; None = the registry's for ``config``.
    plant, profile
        The physics (``kinematic``, ``mujoco``) and the world's profile (``simulation``,
        ``physical``).
    """

    scenario: str
    config: str
    seed: int
    time_limit_s: float | None = None
    keep_result: bool = False
    robot: Robot | None = None
    params: PlannerParams | None = None
    plant: str = "kinematic"
    profile: str = "simulation"


def scenario_label(scenario: str) -> str:
    """Return the name a scenario's runs are filed under (a file's ``name``, else its stem).

    A run that fails before it starts is filed under the same name as the finished runs
    of that scenario, so that one scenario never splits in two in the tables.
    """
    if not scenario.endswith(".toml"):
        return scenario
    from mpc4wis.sim.scenarios import load_scenario

    try:
        return load_scenario(scenario).name
    except Exception:  # an unreadable file: its runs fail, and are filed under its stem
        return Path(scenario).stem


def _empty_record(spec: RunSpec) -> dict[str, Any]:
    from mpc4wis.model import Robot

    robot = spec.robot or Robot.paper()
    record: dict[str, Any] = dict.fromkeys(RECORD_FIELDS)
    record.update(
        scenario=scenario_label(spec.scenario),
        config=spec.config,
        seed=spec.seed,
        robot=robot.name,
        robot_sha256=robot.digest,
        scenario_file=spec.scenario if spec.scenario.endswith(".toml") else None,
        plant=spec.plant,
        profile=spec.profile,
    )
    record["events"] = []
    return record


def _execute(spec: RunSpec) -> RunResult:
    """Build the stack of ``spec.config`` and run it."""
    from mpc4wis.sim.runner import run_closed_loop

    return run_closed_loop(
        spec.scenario,
        spec.config if spec.params is None else spec.params,
        seed=spec.seed,
        robot=spec.robot,
        time_limit_s=spec.time_limit_s,
        plant=spec.plant,
        profile=spec.profile,
    )


def run_one(spec: RunSpec) -> tuple[dict[str, Any], RunResult | None]:
    """Run one spec and return its record (never raises) and, on request, the result.

    A run that raises is recorded with ``status="failed"`` and the error; one that runs
    out of time with ``status="timeout"``.
    """
    record = _empty_record(spec)
    t0 = time.perf_counter()
    try:
        result = _execute(spec)
    except Exception as exc:  # a failed run is recorded, never dropped
        record["status"] = "failed"
        record["error"] = f"{type(exc).__name__}: {exc}"
        record["traceback"] = traceback.format_exc(limit=8)
        record["wall_time_s"] = time.perf_counter() - t0
        return record, None
    summary = result.summary(timings=True)
    for key in RECORD_FIELDS:
        if key in summary and key not in ("robot", "robot_sha256"):
            record[key] = summary[key]
    record["policy"] = result.policy
    record["status"] = (
        "ok" if result.reached else "goal-failed" if result.goal_failure else "timeout"
    )
    record["events"] = result.events_as_dicts()
    return record, (result if spec.keep_result else None)


# ---------------------------------------------------------------------------------------
# Executors
# ---------------------------------------------------------------------------------------
Outcome = tuple[int, dict[str, Any], "RunResult | None"]


def _run_indexed(item: tuple[int, RunSpec]) -> Outcome:
    index, spec = item
    record, result = run_one(spec)
    return index, record, result


def _failed(index: int, spec: RunSpec, error: str) -> Outcome:
    record = _empty_record(spec)
    record["status"] = "failed"
    record["error"] = error
    return index, record, None


def _inline(specs: Sequence[RunSpec]) -> Iterator[Outcome]:
    for item in enumerate(specs):
        yield _run_indexed(item)


def _die_with_parent(parent: int) -> None:
    """Exit a worker when the sweep's process ``parent`` is gone (no orphan keeps running).

    The sweep passes its pid: a worker that asked for its parent itself would, if the
    sweep died while the worker was still importing, take the reaper for its parent and
    never exit.
    """
    import threading

    if os.getppid() != parent:
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _processes(specs: Sequence[RunSpec], jobs: int) -> Iterator[Outcome]:
    import multiprocessing

    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(
        max_workers=jobs,
        mp_context=context,
        initializer=_die_with_parent,
        initargs=(os.getpid(),),
    ) as pool:
        futures: dict[Future[Outcome], int] = {
            pool.submit(_run_indexed, item): item[0] for item in enumerate(specs)
        }
        for future in as_completed(futures):
            index = futures[future]
            try:
                yield future.result()
            except BrokenProcessPool as exc:
                yield _failed(index, specs[index], f"worker process died: {exc}")
            except Exception as exc:  # pickling or pool errors
                yield _failed(index, specs[index], f"{type(exc).__name__}: {exc}")


def _dask(specs: Sequence[RunSpec], jobs: int, scheduler: str | None) -> Iterator[Outcome]:
    import importlib

    try:
        distributed: Any = importlib.import_module("distributed")
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise ConfigurationError(
            "executor: 'dask' needs dask.distributed; pip install 'mpc4wis[dask]'"
        ) from exc
    cluster: Any = None
    if scheduler is None:
        cluster = distributed.LocalCluster(
            n_workers=jobs, threads_per_worker=1, processes=True, dashboard_address=None
        )
        client = distributed.Client(cluster)
    else:
        client = distributed.Client(scheduler)
    try:
        futures = client.map(_run_indexed, list(enumerate(specs)), pure=False)
        index_of = {f.key: i for i, f in enumerate(futures)}
        for future in distributed.as_completed(futures):
            index = index_of[future.key]
            try:
                yield future.result()
            except Exception as exc:  # a worker died or the task could not run
                yield _failed(index, specs[index], f"{type(exc).__name__}: {exc}")
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# ---------------------------------------------------------------------------------------
# Statistics and the table
# ---------------------------------------------------------------------------------------
def _stats(values: Sequence[float]) -> dict[str, float | None]:
    x = np.asarray([v for v in values if v is not None], dtype=np.float64)
    if x.size == 0:
        return {"n": 0, "mean": None, "median": None, "std": None}
    return {
        "n": int(x.size),
        "mean": float(np.mean(x)),
        "median": float(np.median(x)),
        "std": float(np.std(x, ddof=1)) if x.size > 1 else None,
    }


def summarise(records: Iterable[dict[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    """Return ``{scenario: {config: statistics}}`` of a sweep's records.

    When the records come from more than one robot, a scenario's key is
    ``"<scenario> @ <robot>"`` (:func:`case_label`), one entry per scenario and robot.
    Each entry has ``runs``, ``ok``, ``timeout``, ``failed``, ``discontinuities`` and
    ``travel_time_s`` (each ``{n, mean, median, std}``), ``collisions`` (sum) and
    ``min_clearance_m`` (minimum).
    """
    records = list(records)
    robots = {rec.get("robot_sha256") for rec in records}
    groups: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for rec in records:
        key = case_label(rec) if len(robots) > 1 else rec["scenario"]
        groups.setdefault(key, {}).setdefault(rec["config"], []).append(rec)
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for scenario, configs in groups.items():
        out[scenario] = {}
        for config, recs in configs.items():
            finished = [r for r in recs if r["status"] in ("ok", "timeout", "goal-failed")]
            ok = [r for r in recs if r["status"] == "ok"]
            clearances = [
                r["min_clearance_m"] for r in finished if r["min_clearance_m"] is not None
            ]
            out[scenario][config] = {
                "runs": len(recs),
                "ok": len(ok),
                "timeout": sum(r["status"] == "timeout" for r in recs),
                "goal_failed": sum(r["status"] == "goal-failed" for r in recs),
                "recoveries": int(sum(r.get("recoveries") or 0 for r in finished)),
                "failed": sum(r["status"] == "failed" for r in recs),
                "discontinuities": _stats([r["discontinuities"] for r in finished]),
                "travel_time_s": _stats([r["travel_time_s"] for r in ok]),
                "collisions": int(sum(r["collisions"] or 0 for r in finished)),
                "min_clearance_m": min(clearances) if clearances else None,
            }
    return out


def case_label(record: dict[str, Any]) -> str:
    """Return ``"<scenario> @ <robot>"``: the case of a record in a sweep over robots."""
    return f"{record['scenario']} @ {record.get('robot')}"


def winner(stats_by_config: dict[str, dict[str, Any]], metric: str) -> str | None:
    """Return the configuration that wins ``metric`` by the paper's rule, or None.

    Lowest median first, then lowest mean, then lowest standard deviation (a missing
    standard deviation, from a single run, counts as worst); configurations without data
    cannot win.
    """
    best: tuple[float, float, float] | None = None
    name = None
    for config, stats in stats_by_config.items():
        s = stats[metric]
        if s["n"] == 0:
            continue
        key = (s["median"], s["mean"], math.inf if s["std"] is None else s["std"])
        if best is None or key < best:
            best, name = key, config
    return name


def _fmt(value: float | None, digits: int = 1) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def format_table(summary: dict[str, dict[str, dict[str, Any]]], title: str = "") -> str:
    """Return Table II as Markdown: mean / median / std of count and time, winners bold."""
    lines = []
    if title:
        lines += [f"## {title}", ""]
    lines += [
        "| Scenario | Config | Disc. mean | Disc. median | Disc. std | Time mean (s) "
        "| Time median (s) | Time std (s) | Reached | Failed |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for scenario, configs in summary.items():
        winners = {metric: winner(configs, metric) for metric in _METRICS}
        for i, (config, stats) in enumerate(configs.items()):
            cells = [scenario if i == 0 else "", config]
            for metric in _METRICS:
                s = stats[metric]
                bold = winners[metric] == config
                for key in ("mean", "median", "std"):
                    text = _fmt(s[key])
                    cells.append(f"**{text}**" if bold and text != "–" else text)
            cells.append(f"{stats['ok']}/{stats['runs']}")
            cells.append(str(stats["failed"]))
            lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(
        "Discontinuity statistics over runs that finished (reached or timed out), travel "
        "time over runs that reached every goal; std with ddof = 1; bold: lowest median, "
        "then mean, then std."
    )
    return "\n".join(lines) + "\n"


#: The paper's tables a sweep's medians stand beside, by :func:`mpc4wis.paper.paper_row`'s key.
_PAPER_TABLES = {"sim": "Table II (Gazebo)", "robot": "Table III (its physical robot)"}


def format_comparison(summary: dict[str, dict[str, dict[str, Any]]], table: str = "sim") -> str:
    """Return the medians beside the paper's as Markdown, one row per configuration.

    Each cell is ``count / time [s]`` of our medians, then the paper's in parentheses
    where the paper has that scenario and configuration: its Gazebo runs
    (:data:`mpc4wis.paper.SIM_TABLE_II`, ``table="sim"``) or its physical robot
    (:data:`mpc4wis.paper.ROBOT_TABLE_III`, ``table="robot"``). Empty when the summary
    has no scenario of the paper.
    """
    scenarios = [s for s in summary if s in SIM_TABLE_II]
    if not scenarios:
        return ""
    configs = list(dict.fromkeys(c for s in scenarios for c in summary[s]))
    lines = [
        "| config | " + " | ".join(scenarios) + " |",
        "|---|" + "---:|" * len(scenarios),
    ]
    for config in configs:
        cells = [config]
        for scenario in scenarios:
            stats = summary[scenario].get(config)
            if stats is None:
                cells.append("")
                continue
            text = (
                f"{_fmt(stats['discontinuities']['median'])} / "
                f"{_fmt(stats['travel_time_s']['median'])}"
            )
            paper = paper_row(scenario, config, table)
            if paper is not None:
                text += f" ({_fmt(paper[1])} / {_fmt(paper[4])})"
            cells.append(text)
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(
        "Median discontinuity count / median travel time [s] per scenario, the paper's "
        f"{_PAPER_TABLES[table]} in parentheses."
    )
    return "\n".join(lines) + "\n"


_AUGMENTED = ("aug-DWA-1", "aug-DWA-2", "aug-DWA-3", "aug-DWA-4")


def paper_trends(summary: dict[str, dict[str, dict[str, Any]]]) -> list[dict[str, Any]]:
    """Check the trends of the paper's Table II on the medians of a sweep's summary.

    Per scenario: baseline-1 has more discontinuities than baseline-2; every aug-DWA
    configuration has fewer than baseline-2 and a travel time no longer than
    baseline-2's. A check whose configurations are missing from the sweep is left out.

    Returns
    -------
    list of dict
        ``{"scenario", "trend", "left", "right", "values", "ok"}`` per check, where
        ``values`` are the two medians compared.
    """
    out: list[dict[str, Any]] = []

    def check(scenario: str, trend: str, left: str, right: str, metric: str) -> None:
        stats = summary[scenario]
        if left not in stats or right not in stats:
            return
        a, b = stats[left][metric]["median"], stats[right][metric]["median"]
        if a is None or b is None:
            ok = False
        elif trend == ">":
            ok = a > b
        elif trend == "<":
            ok = a < b
        else:
            ok = a <= b
        name = "discontinuities" if metric == "discontinuities" else "travel time"
        out.append(
            {
                "scenario": scenario,
                "trend": f"{left} {trend} {right} ({name})",
                "left": left,
                "right": right,
                "values": (a, b),
                "ok": bool(ok),
            }
        )

    for scenario in summary:
        check(scenario, ">", "baseline-1", "baseline-2", "discontinuities")
        for aug in _AUGMENTED:
            check(scenario, "<", aug, "baseline-2", "discontinuities")
        for aug in _AUGMENTED:
            check(scenario, "<=", aug, "baseline-2", "travel_time_s")
    return out


def format_trends(trends: Sequence[dict[str, Any]]) -> str:
    """Return the checks of :func:`paper_trends` as a Markdown list, one line per scenario.

    (a) baseline-1 > baseline-2, (b) aug-DWA-1..4 < baseline-2 (discontinuities),
    (c) aug-DWA-1..4 <= baseline-2 (travel time); each with its medians.
    """
    groups: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for t in trends:
        key = "a" if t["left"] == "baseline-1" else ("c" if "time" in t["trend"] else "b")
        groups.setdefault(t["scenario"], {}).setdefault(key, []).append(t)
    lines = []
    labels = {"a": "baseline-1 > baseline-2", "b": "aug < baseline-2", "c": "aug time <= b-2"}
    for scenario, checks in groups.items():
        parts = []
        for key in ("a", "b", "c"):
            items = checks.get(key, [])
            if not items:
                continue
            left = "/".join(_fmt(t["values"][0]) for t in items)
            verdict = "holds" if all(t["ok"] for t in items) else "FAILS"
            parts.append(f"{labels[key]}: {left} vs {_fmt(items[0]['values'][1])} {verdict}")
        lines.append(f"- {scenario}: " + "; ".join(parts))
    return "\n".join(lines) + ("\n" if lines else "")


# ---------------------------------------------------------------------------------------
# The sweep
# ---------------------------------------------------------------------------------------
@dataclass
class SweepResult:
    """What :func:`run_sweep` produced.

    Attributes
    ----------
    records
        One record per run, ordered by scenario, configuration and seed.
    summary
        :func:`summarise` of the records.
    table
        The Markdown table.
    figures
        Paths of the figures written.
    results
        The kept :class:`~mpc4wis.sim.result.RunResult` (first seed of each scenario and
        configuration) by ``(scenario, config)``.
    """

    records: list[dict[str, Any]]
    summary: dict[str, dict[str, dict[str, Any]]]
    table: str
    figures: list[Path] = field(default_factory=list)
    results: dict[tuple[str, str], RunResult] = field(default_factory=dict)


def run_sweep(
    scenarios: str | Sequence[str],
    configs: str | Sequence[str],
    runs: int = 10,
    jobs: int = 1,
    executor: str = "process",
    scheduler: str | None = None,
    out_dir: str | Path | None = None,
    *,
    seed: int = 0,
    time_limit_s: float | None = None,
    figures: bool = True,
    progress: bool = False,
    robot: Robot | Sequence[Robot] | None = None,
    params: Sequence[PlannerParams] = (),
    plant: str = "kinematic",
    profile: str = "simulation",
) -> SweepResult:
    """Run every scenario × configuration × seed and write the results.

    Parameters
    ----------
    scenarios
        ``"all"``, names or .toml paths (comma-separated string or a sequence).
    configs
        ``"paper"``, ``"all"`` or configuration names.
    runs
        Runs (seeds ``seed, seed + 1, ...``) per scenario and configuration; every
        configuration sees the same seeds, so the comparison is paired.
    jobs
        Worker processes (1 = run in this process, no pool).
    executor
        ``"process"`` (a process pool) or ``"dask"`` (dask.distributed).
    scheduler
        Dask scheduler address; None = a ``LocalCluster`` of ``jobs`` workers.
    out_dir
        Where to write ``results.json``, ``table.md`` and the figures (None = nowhere).
    seed
        First seed.
    time_limit_s
        Override every scenario's time limit in [s].
    figures
        Write one trajectory figure per scenario (needs ``out_dir``).
    progress
        Show a tqdm progress bar over the runs.
    robot
        The drive, or several (every scenario runs with each; records and tables then
        name the robot); None = the paper robot.
    params
        Parameters of configurations (e.g. from parameter files): each runs under its
        label (else its registry name) with these parameters, and is added to
        ``configs`` when it is not there.
    plant
        The physics of every run: ``"kinematic"`` or ``"mujoco"``.
    profile
        The world's profile of every run: ``"simulation"`` or ``"physical"``.
    """
    from mpc4wis.sim.plants import check_plant
    from mpc4wis.sim.profiles import get_profile

    check_plant(plant)
    profile = get_profile(profile).name
    if plant == "mujoco":
        from mpc4wis.sim.mujoco_plant import require_mujoco

        require_mujoco()  # one clear error before the runs, not one failed record per run
    scenario_names = resolve_scenarios(scenarios)
    by_label = {p.run_label: p for p in params}
    if len(by_label) != len(params):
        raise ConfigurationError("params: two parameter sets run under one name; give labels")
    config_names = tuple(dict.fromkeys([*resolve_configs(configs, tuple(by_label)), *by_label]))
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise ConfigurationError(f"runs: expected an integer >= 1, got {runs!r}")
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ConfigurationError(f"jobs: expected an integer >= 1, got {jobs!r}")
    if executor not in EXECUTORS:
        raise ConfigurationError(f"executor: expected one of {EXECUTORS}, got {executor!r}")
    if scheduler is not None and executor != "dask":
        raise ConfigurationError("scheduler: only used with executor='dask'; drop it or add that")
    check_integer(seed, "seed", minimum=0)
    _check_scenario_files(scenario_names)
    out = None if out_dir is None else Path(out_dir)
    keep = figures and out is not None
    robots = _robots(robot)
    specs = [
        RunSpec(
            s,
            c,
            seed + k,
            time_limit_s,
            keep_result=keep and k == 0 and j == 0,
            robot=r,
            params=by_label.get(c),
            plant=plant,
            profile=profile,
        )
        for s in scenario_names
        for j, r in enumerate(robots)
        for c in config_names
        for k in range(runs)
    ]
    t0 = time.perf_counter()
    outcomes = _dispatch(specs, jobs, executor, scheduler)
    records: list[dict[str, Any] | None] = [None] * len(specs)
    kept: dict[tuple[str, str], RunResult] = {}
    bar = _bar(len(specs), progress)
    try:
        for index, record, result in outcomes:
            records[index] = record
            if result is not None:
                kept[(record["scenario"], record["config"])] = result
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(f"{record['scenario']}/{record['config']} {record['status']}")
    finally:
        if bar is not None:
            bar.close()
    done = [
        r if r is not None else _failed(i, specs[i], "no result returned")[1]
        for i, r in enumerate(records)
    ]
    summary = summarise(done)
    table = sweep_table(summary, plant, profile)
    sweep = SweepResult(records=done, summary=summary, table=table, results=kept)
    if out is not None:
        _write(out, sweep, specs, jobs, executor, time.perf_counter() - t0, figures)
    return sweep


def sweep_table(
    summary: dict[str, dict[str, dict[str, Any]]],
    plant: str = "kinematic",
    profile: str = "simulation",
) -> str:
    """Return a sweep's ``table.md``: the statistics, the paper's medians beside, the trends.

    Under the ``physical`` profile the paper's Table III (its physical robot) stands
    beside the medians, else its Table II (Gazebo).
    """
    title = "Discontinuity count and travel time"
    if (plant, profile) != ("kinematic", "simulation"):
        title += f" ({plant} plant, {profile} profile)"
    table = format_table(summary, title)
    paper = "robot" if profile == "physical" else "sim"
    comparison = format_comparison(summary, paper)
    if comparison:
        table += f"\n## Medians beside the paper's {_PAPER_TABLES[paper]}\n\n" + comparison
    trends = paper_trends(summary)
    if trends:
        number = _PAPER_TABLES[paper].split()[1]
        table += f"\nTrends of the paper's Table {number} (medians):\n\n" + format_trends(trends)
    return table


def _check_scenario_files(names: Sequence[str]) -> None:
    """Read every scenario file before the runs: a mistake is one error, not N failed runs."""
    from mpc4wis.sim.scenarios import SCENARIO_NAMES, load_scenario

    for name in names:
        if name not in SCENARIO_NAMES:
            load_scenario(name)  # cached by text: the runs in this process reuse it


def _robots(robot: Robot | Sequence[Robot] | None) -> list[Robot]:
    """Return the robots of a sweep (checked: robots, distinct names)."""
    from mpc4wis.model import Robot

    robots = (
        [Robot.paper()] if robot is None else [robot] if isinstance(robot, Robot) else list(robot)
    )
    if not robots or not all(isinstance(r, Robot) for r in robots):
        raise ConfigurationError(f"robot: expected a Robot or a sequence of them, got {robot!r}")
    names = [r.name for r in robots]
    if len(set(names)) != len(names):
        raise ConfigurationError(f"robot: two robots share a name ({names}); name each one")
    return robots


def _dispatch(
    specs: Sequence[RunSpec], jobs: int, executor: str, scheduler: str | None
) -> Iterator[Outcome]:
    if executor == "dask":
        return _dask(specs, jobs, scheduler)
    if jobs == 1:
        return _inline(specs)
    return _processes(specs, jobs)


def _bar(total: int, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="run", desc="sweep")


def _write(
    out: Path,
    sweep: SweepResult,
    specs: Sequence[RunSpec],
    jobs: int,
    executor: str,
    wall_s: float,
    figures: bool,
) -> None:
    from mpc4wis.bench import machine_info
    from mpc4wis.planning.params import params_to_mapping

    out.mkdir(parents=True, exist_ok=True)
    meta = {
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "scenarios": list(dict.fromkeys(s.scenario for s in specs)),
        "configs": list(dict.fromkeys(s.config for s in specs)),
        "seeds": sorted({s.seed for s in specs}),
        "time_limit_s": specs[0].time_limit_s if specs else None,
        "plant": specs[0].plant if specs else None,
        "profile": specs[0].profile if specs else None,
        "executor": executor,
        "jobs": jobs,
        "wall_time_s": wall_s,
        "machine": machine_info(),
        "robots": [_robot_meta(r) for r in dict.fromkeys(s.robot for s in specs)],
        "params": {s.config: params_to_mapping(s.params) for s in specs if s.params is not None},
    }
    payload = {"meta": meta, "runs": [_jsonable(r) for r in sweep.records]}
    (out / "results.json").write_text(json.dumps(payload, indent=1, allow_nan=False) + "\n")
    (out / "table.md").write_text(sweep.table)
    if figures:
        sweep.figures = _figures(out, sweep)


def _robot_meta(robot: Robot | None) -> dict[str, Any]:
    """Return the robot's name, a digest of its geometry and limits, and its file."""
    from mpc4wis.model import Robot

    robot = robot or Robot.paper()
    return {"name": robot.name, "sha256": robot.digest, "toml": robot.to_toml()}


def _jsonable(record: dict[str, Any]) -> dict[str, Any]:
    def fix(value: Any) -> Any:
        if isinstance(value, float) and not math.isfinite(value):
            return None
        if isinstance(value, np.generic):
            return fix(value.item())
        if isinstance(value, dict):
            return {k: fix(v) for k, v in value.items()}
        if isinstance(value, list | tuple):
            return [fix(v) for v in value]
        return value

    out: dict[str, Any] = fix(record)
    return out


def _figures(out: Path, sweep: SweepResult) -> list[Path]:
    """Write one trajectory figure per scenario and the kept runs' ``traces.npz``."""
    from mpc4wis.io.plotting import save_scenario_figure
    from mpc4wis.sim.traces import save_traces

    paths = []
    order = list(dict.fromkeys((r["scenario"], r["config"]) for r in sweep.records))
    keys = [key for key in order if key in sweep.results]
    if keys:
        save_traces(out / "traces.npz", [sweep.results[key].trace() for key in keys])
    by_scenario: dict[str, list[RunResult]] = {}
    for key in keys:
        by_scenario.setdefault(key[0], []).append(sweep.results[key])
    for scenario, results in by_scenario.items():
        stem = Path(scenario).stem if scenario.endswith(".toml") else scenario
        path = out / f"{stem}.png"
        save_scenario_figure(results, path, title=stem)
        paths.append(path)
    return paths
