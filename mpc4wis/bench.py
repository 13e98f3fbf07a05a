"""Solver timing: the cases of ``mpc4wis bench`` and ``make bench``.

Each case times one tracker tick (every piece the tick solves, the steering passes and the
bookkeeping) over a sequence of ticks in closed loop, the velocity following the command,
so that warm starts work as they do in a run:

``track``
    the reference follows a smooth curve inside the smooth set (the common case: one
    piece, early exit).
``boundary``
    the reference sweeps through directions outside the smooth set, so the tracker rides
    the boundary and must compare several pieces every tick (the hard case).
``rest``
    every tick starts from rest with a random reference: rest lies in every piece, so all
    pieces are candidates and the default pruning (contained pieces, cost lower bounds,
    early exit) decides how many are solved; warm starts are of little use.
``all``
    as ``rest`` but with every piece of the smooth set solved (no pruning, no early exit):
    the literal "all pieces" worst case.
``closed-loop``
    the tracker's own calls in a closed-loop run of ``mpc-<backend>`` on the figure-8
    scenario (:data:`REPLAY_SCENARIO`, seed 0, planner at 5 Hz, so four 50 ms steps pass
    between ticks), recorded once and replayed in order into a fresh tracker: the ticks
    the robot really asks for, with the references, branch vectors, shifts and stops of
    a run. Recording runs the scenario once per backend and horizon (seconds).

plus ``dwa-cycle``, one cycle of the paper's DWA planner (aug-DWA-4). Figures are p50 /
p99 / max in ms against the 10 ms control period and the project's targets
(:data:`BENCH_CASES`, ``mpc4wis bench --list``). DAQP is the real-time backend: its
closed-loop replay must reach p50 0.15 ms and p99 0.5 ms at N = 10, p99 1 ms at N = 20,
and a tick at most twice the solver's own time at p50 (the tracker's work around the
solver no larger than the solver's); its synthetic cases p99 1 ms. OSQP (the design
card's backend and the parity reference) and CasADi must fit the 10 ms control period
and 8 ms p99; the DWA cycle 10 ms median. The ``all`` cases (every piece, no pruning:
not a configuration anyone runs) have no target.

Beside every tick's wall time each case reports the solver's own time (as the solver
clocks itself, summed over the tick's QPs) and the thread's CPU time, so that the
tracker's own work and preemption on a shared host are visible as such.

The host may be shared: every case runs in ``rounds`` rounds, the cases taking turns, and
p50 / p99 are the medians over the rounds (``p99_range`` gives the lowest and highest
round), ``max`` the largest tick of all. ``budget_ms`` sets the tracker's time budget
(:attr:`~mpc4wis.tracker.settings.SearchSettings.time_budget_s`); ``truncated`` counts the
ticks it cut short.
"""

from __future__ import annotations

import functools
import itertools
import math
import os
import platform
import time
import types
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mpc4wis.errors import ConfigurationError
from mpc4wis.geometry import FloatArray

__all__ = [
    "BENCH_CASES",
    "CONTROL_PERIOD_MS",
    "REPLAY_SCENARIO",
    "BenchCase",
    "RecordedRun",
    "Target",
    "cpu_name",
    "dwa_bench_context",
    "machine_info",
    "make_ticker",
    "missed_targets",
    "record_tracker_calls",
    "run_case",
    "run_cases",
    "watched_mpc_planner",
]


#: The control period the tracker must fit in [ms].
CONTROL_PERIOD_MS = 10.0


@dataclass(frozen=True)
class Target:
    """One target of a timing case.

    Attributes
    ----------
    stat
        ``"p50"`` or ``"p99"`` (of the tick's wall time, ``limit`` in [ms]) or
        ``"solver_ratio"`` (tick p50 over the solver's own p50, ``limit`` a factor).
    limit
        The largest value that meets the target.
    """

    stat: str
    limit: float

    def __post_init__(self) -> None:
        if self.stat not in ("p50", "p99", "solver_ratio"):
            raise ConfigurationError(
                f"stat: expected 'p50', 'p99' or 'solver_ratio', got {self.stat!r}"
            )

    def describe(self) -> str:
        """Return the target as text (``p99 <= 0.5 ms``, ``tick <= 2x solver at p50``)."""
        if self.stat == "solver_ratio":
            return f"tick <= {self.limit:g}x solver at p50"
        return f"{self.stat} <= {self.limit:g} ms"


@dataclass(frozen=True)
class BenchCase:
    """One timing case.

    Attributes
    ----------
    name
        Case name (``<backend>-<kind>-N<horizon>`` or ``dwa-cycle``).
    backend
        ``"osqp"``, ``"casadi"``, ``"daqp"`` or ``"dwa"``.
    kind
        ``"track"``, ``"boundary"``, ``"rest"``, ``"all"``, ``"closed-loop"`` or ``"cycle"``.
    horizon
        Horizon N of the tracker (0 for the DWA).
    targets
        The project's targets for the case (none: informational).
    """

    name: str
    backend: str
    kind: str
    horizon: int
    targets: tuple[Target, ...] = ()

    @property
    def target_ms(self) -> float | None:
        """The first target in [ms] (None when the case has none)."""
        timed = [t for t in self.targets if t.stat != "solver_ratio"]
        return timed[0].limit if timed else None

    @property
    def target_stat(self) -> str | None:
        """The statistic of :attr:`target_ms` (``"p50"`` or ``"p99"``; None without one)."""
        timed = [t for t in self.targets if t.stat != "solver_ratio"]
        return timed[0].stat if timed else None


def _targets(backend: str, kind: str, n: int) -> tuple[Target, ...]:
    """Return the project's targets of a tracker case (module notes)."""
    if kind == "all":
        return ()
    if backend == "daqp" and kind == "closed-loop":
        timed = (Target("p50", 0.15), Target("p99", 0.5)) if n == 10 else (Target("p99", 1.0),)
        return (*timed, Target("solver_ratio", 2.0))
    limit = {"osqp": CONTROL_PERIOD_MS, "casadi": 8.0, "daqp": 1.0}[backend]
    return (Target("p99", limit),)


def _cases() -> tuple[BenchCase, ...]:
    out = []
    for backend in ("osqp", "casadi", "daqp"):
        for kind in ("track", "boundary", "rest", "all", "closed-loop"):
            for n in (10, 20):
                targets = _targets(backend, kind, n)
                out.append(BenchCase(f"{backend}-{kind}-N{n}", backend, kind, n, targets))
    out.append(BenchCase("dwa-cycle", "dwa", "cycle", 0, (Target("p50", CONTROL_PERIOD_MS),)))
    return tuple(out)


#: Every case, by name.
BENCH_CASES: dict[str, BenchCase] = {c.name: c for c in _cases()}


def _reference(kind: str, k: int, horizon: int, dt_s: float) -> FloatArray:
    """Return the reference horizon of tick k of a sequence."""
    t = k * dt_s + dt_s * np.arange(1, horizon + 1)
    if kind == "track":
        ang = 0.7 * np.sin(0.25 * t)
        speed = 0.35 + 0.05 * np.sin(0.4 * t)
        wz = 0.4 * np.sin(0.3 * t)
    else:  # boundary: directions from 100 deg to 200 deg and back, outside the 130 deg set
        ang = math.radians(150.0) + math.radians(50.0) * np.sin(0.2 * t)
        speed = np.full_like(t, 0.35)
        wz = 0.2 * np.sin(0.5 * t)
    return np.stack([speed * np.cos(ang), speed * np.sin(ang), wz], axis=-1)


def make_ticker(
    case: BenchCase, seed: int = 0, budget_ms: float | None = None
) -> Callable[[], dict[str, Any]]:
    """Return a callable that runs the next tick of the case and reports on it.

    The report holds the tick's time in [s] (``seconds``: the tracker's ``solve`` call
    or the planner's ``plan`` call only, not the making of the test reference), the
    pieces solved, whether the tick fell back or was cut short, and (a tracker's) the
    solution's ``cost``. ``budget_ms`` is the
    tracker's time budget per tick in [ms] (None: no budget).
    """
    from mpc4wis.model import Robot

    robot = Robot.paper()
    if case.backend == "dwa":
        return _dwa_ticker(robot)
    from mpc4wis.mpc import TrackerSettings, make_tracker

    budget = None if budget_ms is None else budget_ms * 1e-3
    settings = TrackerSettings.of(horizon=case.horizon, time_budget_s=budget)
    if case.kind == "closed-loop":
        return _replay_ticker(case, robot, settings)
    if case.kind == "all":
        settings = settings.replace(
            early_exit=False,
            prune_contained=False,
            prune_bound=False,
            prune_dominated=False,
        )
    tracker = make_tracker(case.backend, robot, settings)
    branches = (1,) * robot.n_wheels
    rng = np.random.default_rng(seed)
    k = 0
    v = np.zeros(3)

    def tick() -> dict[str, Any]:
        nonlocal k, v
        if case.kind in ("rest", "all"):
            v = np.zeros(3)
            ref = rng.uniform(-1.0, 1.0, 3) * robot.max_body_velocity
        else:
            ref = _reference(case.kind, k, settings.problem.horizon, settings.problem.dt_s)
        sol, report = _timed_solve(tracker, v0=v, reference=ref, branches=branches)
        if case.kind not in ("rest", "all"):
            v = sol.command
        k += 1
        return report

    return tick


def _timed_solve(tracker: Any, **call: Any) -> tuple[Any, dict[str, Any]]:
    """Run ``tracker.solve(**call)``; return the solution and the tick's report.

    Only the call is timed (not the making of the test reference): its wall time, the
    thread's CPU time and the solver's own time.
    """
    c0 = time.thread_time()
    t0 = time.perf_counter()
    sol = tracker.solve(**call)
    elapsed = time.perf_counter() - t0
    cpu = time.thread_time() - c0
    report = {
        "seconds": elapsed,
        "cpu_seconds": cpu,
        "solver_seconds": sol.solver_time_s,
        "pieces": sol.n_pieces_solved,
        "fallback": sol.fallback,
        "truncated": sol.truncated,
        "cost": sol.cost,
    }
    return sol, report


#: Scenario whose tracker calls the ``closed-loop`` cases replay.
REPLAY_SCENARIO = "figure-8"


@dataclass(frozen=True)
class RecordedRun:
    """The tracker's calls in one closed-loop run, in order, and what the run got back.

    Attributes
    ----------
    calls
        One entry per event: a read-only mapping of the keyword arguments of
        :meth:`~mpc4wis.mpc.Tracker.solve` (``v0``, ``reference``, ``branches``,
        ``linearisation``, ``update_state``, ``shift_steps``; arrays read-only), so that
        ``tracker.solve(**call)`` repeats it, or None where the planner reset the tracker
        (after a flip).
    costs
        The cost of each call's solution in the run (None at the resets): a faithful
        replay into a fresh tracker returns the same.
    """

    calls: tuple[Mapping[str, Any] | None, ...]
    costs: tuple[float | None, ...]

    @property
    def n_solves(self) -> int:
        """Number of solve calls (resets not counted)."""
        return sum(c is not None for c in self.calls)


def _frozen(arr: Any) -> FloatArray | None:
    if arr is None:
        return None
    out = np.array(arr, dtype=np.float64)
    out.setflags(write=False)
    return out


@functools.lru_cache(maxsize=16)
def record_tracker_calls(
    backend: str, horizon: int, scenario: str = REPLAY_SCENARIO, seed: int = 0
) -> RecordedRun:
    """Return the calls of the tracker of ``mpc-<backend>`` in one closed-loop run.

    Only the tracking tracker is recorded (its ``solve`` calls and the planner's resets
    of it), not the one that prices branch vectors. Cached per arguments; the result is
    read-only.
    """
    from mpc4wis.mpc import TrackerSettings
    from mpc4wis.planning.mpc_planner import MpcPlannerSettings
    from mpc4wis.sim.runner import run_closed_loop

    calls: list[Mapping[str, Any] | None] = []
    costs: list[float | None] = []

    def recorded(call: Mapping[str, Any], sol: Any) -> None:
        calls.append(types.MappingProxyType(call))
        costs.append(float(sol.cost))

    def reset() -> None:
        calls.append(None)
        costs.append(None)

    settings = MpcPlannerSettings(tracker=TrackerSettings.of(horizon=horizon))
    planner = watched_mpc_planner(recorded, reset, freeze=True, backend=backend, settings=settings)
    run_closed_loop(scenario, planner, seed=seed)
    if not any(c is not None for c in calls):
        raise ConfigurationError(f"{scenario}: the run made no tracker call to replay")
    return RecordedRun(tuple(calls), tuple(costs))


def watched_mpc_planner(
    on_solve: Callable[[Mapping[str, Any], Any], None],
    on_reset: Callable[[], None] | None = None,
    *args: Any,
    freeze: bool = False,
    **kwargs: Any,
) -> Any:
    """Return an MPC planner whose tracking tracker reports every call it answers.

    Parameters
    ----------
    on_solve
        Called after each :meth:`~mpc4wis.mpc.Tracker.solve` of the tracking tracker (not
        the one that prices branch vectors) with the call's keyword arguments (``v0``,
        ``reference``, ``branches`` as a tuple, ``linearisation``, ``update_state``,
        ``shift_steps``) and the solution.
    on_reset
        Called where the planner resets its tracker (after a flip).
    *args, **kwargs
        The arguments of :class:`~mpc4wis.planning.mpc_planner.MpcPlanner`.
    freeze
        Hand the tracker and ``on_solve`` read-only copies of the arrays (a recording
        that must not change under a later call).
    """
    from mpc4wis.planning.mpc_planner import MpcPlanner

    class _Watched(MpcPlanner):
        def reset(self, robot: Any) -> None:
            super().reset(robot)
            tracker = self.tracker
            assert tracker is not None
            if getattr(tracker, "_watched", False):
                return  # already wrapped (a reset with the same robot keeps the tracker)
            solve, reset = tracker.solve, tracker.reset
            keep = _frozen if freeze else (lambda a: a)

            def watched_solve(
                v0: Any,
                reference: Any,
                branches: Any,
                linearisation: Any = None,
                *,
                update_state: bool = True,
                shift_steps: int = 1,
            ) -> Any:
                call: dict[str, Any] = {
                    "v0": keep(v0),
                    "reference": keep(reference),
                    "branches": tuple(int(b) for b in np.asarray(branches).ravel()),
                    "linearisation": keep(linearisation),
                    "update_state": update_state,
                    "shift_steps": shift_steps,
                }
                sol = solve(**call)
                on_solve(call, sol)
                return sol

            def watched_reset() -> None:
                if on_reset is not None:
                    on_reset()
                reset()

            tracker.solve = watched_solve  # type: ignore[method-assign]
            tracker.reset = watched_reset  # type: ignore[method-assign]
            tracker._watched = True  # type: ignore[attr-defined]

    return _Watched(*args, **kwargs)


def _replay_ticker(case: BenchCase, robot: Any, settings: Any) -> Callable[[], dict[str, Any]]:
    """Return a ticker that replays a closed-loop run's tracker calls (restarting at the end)."""
    from mpc4wis.mpc import make_tracker

    # a None marks a reset: where the planner reset its tracker, and after the last call
    # (the replay then starts again, as a new run)
    events = itertools.cycle((*record_tracker_calls(case.backend, case.horizon).calls, None))
    tracker = make_tracker(case.backend, robot, settings)
    tracker.prepare()  # as the planner does

    def tick() -> dict[str, Any]:
        call = next(events)
        while call is None:
            tracker.reset()
            call = next(events)
        return _timed_solve(tracker, **call)[1]

    return tick


def dwa_bench_context(robot: Any) -> Any:
    """Return the planner context of the ``dwa-cycle`` case: a corridor with an obstacle."""
    from mpc4wis.planning.costmap import Costmap, OccupancyGrid
    from mpc4wis.planning.interfaces import Goal, PlannerContext

    grid = OccupancyGrid.empty((-2.0, -3.0, 8.0, 3.0), 0.05, border_m=0.1)
    grid = grid.with_walls([(1.0, 1.0, 6.0, 1.0)], thickness_m=0.2)
    grid = grid.with_circles([(2.0, -0.9, 0.3)])
    x = np.arange(0.0, 6.0, 0.05)
    return PlannerContext(
        t_s=0.0,
        pose=np.array([0.0, 0.0, 0.1]),
        velocity=np.array([0.3, 0.05, 0.2]),
        last_command=np.array([0.3, 0.05, 0.2]),
        path=np.stack([x, 0.2 * np.sin(x)], axis=-1),
        goal=Goal(6.0, 0.0, yaw_rad=0.0),
        costmap=Costmap(grid),
        robot=robot,
        branches=np.ones(robot.n_wheels, dtype=np.int8),
    )


def _dwa_ticker(robot: Any) -> Callable[[], dict[str, Any]]:
    from mpc4wis.planning.registry import make_planner

    context = dwa_bench_context(robot)
    planner = make_planner("aug-DWA-4", robot)

    def tick() -> dict[str, Any]:
        c0 = time.thread_time()
        t0 = time.perf_counter()
        out = planner.plan(context)
        elapsed = time.perf_counter() - t0
        return {
            "seconds": elapsed,
            "cpu_seconds": time.thread_time() - c0,
            "solver_seconds": 0.0,
            "pieces": 0,
            "fallback": out.info.get("status") != "ok",
            "truncated": False,
        }

    return tick


def _time_ticks(tick: Callable[[], dict[str, Any]], ticks: int) -> dict[str, Any]:
    """Run ``ticks`` ticks; return their times in [ms] and what they reported."""
    times, cpu, solver, pieces = (np.empty(ticks) for _ in range(4))
    fallbacks = truncated = 0
    for i in range(ticks):
        info = tick()
        times[i] = info["seconds"]
        cpu[i] = info["cpu_seconds"]
        solver[i] = info["solver_seconds"]
        pieces[i] = info["pieces"]
        fallbacks += int(info["fallback"])
        truncated += int(info["truncated"])
    return {
        "ms": times * 1e3,
        "cpu_ms": cpu * 1e3,
        "solver_ms": solver * 1e3,
        "pieces": pieces,
        "fallbacks": fallbacks,
        "truncated": truncated,
    }


def _summary(
    case: BenchCase, rounds: list[dict[str, Any]], budget_ms: float | None
) -> dict[str, Any]:
    def median_of(key: str, q: float) -> float:
        return float(np.median([np.percentile(r[key], q) for r in rounds]))

    p99 = [float(np.percentile(r["ms"], 99)) for r in rounds]
    stats = {
        "p50_ms": median_of("ms", 50),
        "p99_ms": median_of("ms", 99),
        "max_ms": float(max(np.max(r["ms"]) for r in rounds)),
        "cpu_p50_ms": median_of("cpu_ms", 50),
        "cpu_p99_ms": median_of("cpu_ms", 99),
        "solver_p50_ms": median_of("solver_ms", 50),
        "solver_p99_ms": median_of("solver_ms", 99),
    }
    solver_p50 = stats["solver_p50_ms"]
    ratio = stats["p50_ms"] / solver_p50 if solver_p50 > 0 else math.inf
    measured = {"p50": stats["p50_ms"], "p99": stats["p99_ms"], "solver_ratio": ratio}
    checks = [
        {
            "stat": t.stat,
            "limit": t.limit,
            "measured": round(measured[t.stat], 4),
            "met": bool(measured[t.stat] <= t.limit),
            "target": t.describe(),
        }
        for t in case.targets
    ]
    pieces = np.concatenate([r["pieces"] for r in rounds])
    return {
        "case": case.name,
        "backend": case.backend,
        "kind": case.kind,
        "horizon": case.horizon,
        "ticks": int(sum(r["ms"].size for r in rounds)),
        "rounds": len(rounds),
        **{k: round(v, 4) for k, v in stats.items()},
        "p99_range_ms": [round(min(p99), 4), round(max(p99), 4)],
        "pieces_mean": round(float(np.mean(pieces)), 3),
        "pieces_max": int(np.max(pieces)),
        "fallbacks": int(sum(r["fallbacks"] for r in rounds)),
        "truncated": int(sum(r["truncated"] for r in rounds)),
        "budget_ms": budget_ms if case.backend != "dwa" else None,
        "solver_ratio_p50": round(ratio, 3) if math.isfinite(ratio) else None,
        "target_ms": case.target_ms,
        "target_stat": case.target_stat,
        "targets": checks,
        "meets_target": all(c["met"] for c in checks),
        "fits_control_period": bool(stats["p99_ms"] <= CONTROL_PERIOD_MS),
    }


def run_case(
    case: BenchCase,
    ticks: int = 300,
    warmup: int = 20,
    rounds: int = 1,
    budget_ms: float | None = None,
) -> dict[str, Any]:
    """Time ``rounds`` rounds of ``ticks`` ticks of a case after ``warmup`` untimed ones."""
    return run_cases([case.name], ticks, rounds, budget_ms, warmup)[0]


def run_cases(
    names: Sequence[str] | None = None,
    ticks: int = 300,
    rounds: int = 1,
    budget_ms: float | None = None,
    warmup: int = 20,
    progress: bool = False,
) -> list[dict[str, Any]]:
    """Run the named cases (all by default), taking turns per round; one result per case.

    Parameters
    ----------
    names
        Case names (see :data:`BENCH_CASES`); None runs them all.
    ticks
        Timed ticks per case and round.
    rounds
        Rounds; the cases take turns so that a busy spell of a shared host spreads over
        all of them, and each figure is the median over the rounds.
    budget_ms
        The trackers' time budget per tick in [ms] (None: none).
    warmup
        Untimed ticks per case before the first round (warm starts and caches).
    progress
        Show a progress bar (tqdm) on stderr.
    """
    chosen = list(BENCH_CASES) if not names else list(names)
    unknown = [n for n in chosen if n not in BENCH_CASES]
    if unknown:
        raise ConfigurationError(
            f"--cases: unknown case(s) {unknown}; choose from {', '.join(BENCH_CASES)}"
        )
    if rounds < 1 or ticks < 1:
        raise ConfigurationError(f"rounds and ticks: must be >= 1, got {rounds} and {ticks}")
    cases = [BENCH_CASES[n] for n in chosen]
    tickers = {c.name: make_ticker(c, budget_ms=budget_ms) for c in cases}
    for tick in tickers.values():
        for _ in range(warmup):
            tick()
    results: dict[str, list[dict[str, Any]]] = {c.name: [] for c in cases}
    from tqdm import tqdm

    with tqdm(total=rounds * len(cases), disable=not progress, unit="case", leave=False) as bar:
        for _ in range(rounds):
            for c in cases:
                results[c.name].append(_time_ticks(tickers[c.name], ticks))
                bar.update()
    return [_summary(c, results[c.name], budget_ms) for c in cases]


def machine_info() -> dict[str, Any]:
    """Return a description of this machine and the solver versions."""
    info: dict[str, Any] = {
        "platform": platform.platform(),
        "processor": cpu_name(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }
    for module in ("osqp", "casadi", "scipy"):
        try:
            info[module] = __import__(module).__version__
        except (ImportError, AttributeError):
            info[module] = None
    return info


def cpu_name() -> str:
    """Return the processor's model name (from /proc/cpuinfo where there is one)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def missed_targets(results: Sequence[Mapping[str, Any]]) -> list[str]:
    """Return one line per missed target of :func:`run_cases` records (empty: all met)."""
    return [
        f"{r['case']}: {c['target']} missed (measured {c['measured']:g})"
        for r in results
        for c in r.get("targets", ())
        if not c["met"]
    ]
