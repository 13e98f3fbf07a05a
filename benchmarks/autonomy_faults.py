"""Faults during an autonomous mission: one fresh run per fault, the loop's reaction timed.

The navigation stack drives a scenario's goals (``--planner``, ``--executor``) on simulated
drives in the scenario's simulated world, its localisation the pose source. ``--at-s``
seconds into the mission one fault is injected: lost feedback of a drive axis, a silent
steering node, an axis error, a planner that raises, a planner that stops answering (a
stale plan), a pose jump of 1 m, SIGTERM (``CanLoop.request_stop``, what the loop's signal
handler calls). For each the table gives the loop's event and reaction, the detection
delay, the time from the injection until every axis is idle (the simulated drives' own
record), the bound it must meet (detection bound + stop bound + 20 ms slack) and whether
the host sent nothing after its disarm. Not part of CI::

    python benchmarks/autonomy_faults.py --scenario rectangle --at-s 3
    python benchmarks/autonomy_faults.py            # maze, mpc-daqp, process, at 5 s

JSON goes to ``benchmarks/results/autonomy_faults.json`` (``--json``).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np

from mpc4wis.can.bus import open_virtual
from mpc4wis.can.config import CanSettings
from mpc4wis.can.driver import DriveBus
from mpc4wis.can.loop import (
    CanLoop,
    CycleInfo,
    FaultKind,
    LoopPhase,
    LoopReport,
    LoopSettings,
    goal_stack,
)
from mpc4wis.can.protocol import HOST_TO_DRIVE, AxisError, AxisState, Cmd, Codec
from mpc4wis.can.sim_drives import SimulatedDrives
from mpc4wis.executors import PlanningExecutor
from mpc4wis.model import Robot
from mpc4wis.navigator import NavigatorSummary, Plan, PlanRequest
from mpc4wis.pose import PoseFix, PoseSource
from mpc4wis.sim.robot_world import SimWorld
from mpc4wis.stack import NavigationStack

RESULTS = Path(__file__).resolve().parent / "results" / "autonomy_faults.json"
#: Added to every bound for thread scheduling and the virtual bus [s] (as fault_reactions).
SLACK_S = 0.02
#: The pose jump [m] in x.
JUMP_M = 1.0
_channels = itertools.count()
_CODEC = Codec()


# -- injections ------------------------------------------------------------------------------
class FaultyExecutor:
    """Delegates to the stack's executor; once ``mode`` is set, ``"error"`` turns the next
    plan that arrives into one that carries an exception, ``"silent"`` drops every plan."""

    def __init__(self, inner: PlanningExecutor) -> None:
        self.inner = inner
        self.name = inner.name
        self.mode: str | None = None

    def start(self, warm_up: PlanRequest | None = None) -> None:
        self.inner.start(warm_up)

    def reset(self) -> None:
        self.inner.reset()

    def submit(self, request: PlanRequest) -> None:
        self.inner.submit(request)

    def poll(self) -> Plan | None:
        plan = self.inner.poll()
        if plan is None or self.mode is None:
            return plan
        if self.mode == "silent":
            return None
        return Plan(
            plan.t_s,
            np.full(3, np.nan),
            None,
            -1,
            planner_time_s=plan.planner_time_s,
            error="RuntimeError: injected planner exception",
        )

    def summary(self) -> NavigatorSummary:
        return self.inner.summary()

    def close(self) -> None:
        self.inner.close()


class JumpingSource:
    """The world's pose source; once ``jumping`` is set its fixes are shifted ``JUMP_M``."""

    def __init__(self, inner: PoseSource) -> None:
        self.inner = inner
        self.jumping = False

    def poll(self, now_s: float) -> list[PoseFix]:
        fixes = self.inner.poll(now_s)
        if not self.jumping:
            return fixes
        shift = np.array([JUMP_M, 0.0, 0.0])
        return [PoseFix(f.stamp_s, f.pose + shift, f.covariance) for f in fixes]

    def close(self) -> None:
        self.inner.close()


@dataclass
class Run:
    """What an injection and a bound may use."""

    sim: SimulatedDrives
    loop: CanLoop
    settings: CanSettings
    robot: Robot
    stack: NavigationStack
    executor: FaultyExecutor
    source: JumpingSource
    world: SimWorld


def _gap(report: LoopReport, s: CanSettings) -> float:
    return max(report.stats.period_max_s, s.period_s)


def _plan_bound(run: Run, report: LoopReport) -> float:
    # the next plan after the injection: a planning period plus its latency
    lat = max(run.stack.plan_latencies_s, default=0.0)
    return 1.0 / run.stack.settings.plan_rate_hz + lat + _gap(report, run.settings)


def _stale_bound(run: Run, report: LoopReport) -> float:
    # the timeout counts from the request of the last plan (before the injection)
    return run.stack.settings.plan_timeout_s + _gap(report, run.settings)


def _pose_bound(run: Run, report: LoopReport) -> float:
    w = run.world
    return 1.0 / w.pose_rate_hz + w.pose_latency_s + _gap(report, run.settings)


@dataclass(frozen=True)
class Fault:
    """One fault: its name, the event the loop must report, how to inject it, its
    detection bound ``detect(run, report)`` [s] and one line for the table."""

    name: str
    kind: FaultKind
    inject: Callable[[Run], object]
    detect: Callable[[Run, LoopReport], float]
    what: str


def _set_mode(run: Run, mode: str) -> None:
    run.executor.mode = mode


def _jump(run: Run) -> None:
    run.source.jumping = True


FAULTS: tuple[Fault, ...] = (
    Fault(
        "dropped feedback",
        FaultKind.STALE_FEEDBACK,
        lambda r: r.sim.set_drop_probability(1.0, nodes=[r.settings.drive_axes[1].node_id]),
        lambda r, rep: r.settings.feedback_timeout_s + _gap(rep, r.settings),
        "every frame of one drive axis lost",
    ),
    Fault(
        "silent node",
        FaultKind.STALE_FEEDBACK,
        lambda r: r.sim.set_silent(r.settings.steer_axes[3].node_id),
        lambda r, rep: r.settings.feedback_timeout_s + _gap(rep, r.settings),
        "one steering axis stops transmitting",
    ),
    Fault(
        "axis error",
        FaultKind.AXIS_ERROR,
        lambda r: r.sim.inject_axis_error(r.settings.drive_axes[2].node_id, AxisError.DRV_FAULT),
        lambda r, rep: _gap(rep, r.settings),
        "a drive latches DRV_FAULT",
    ),
    Fault(
        "planner exception",
        FaultKind.PLANNER_FAULT,
        lambda r: _set_mode(r, "error"),
        _plan_bound,
        "the next plan carries an exception",
    ),
    Fault(
        "stale plan",
        FaultKind.STALE_PLAN,
        lambda r: _set_mode(r, "silent"),
        _stale_bound,
        "the planner stops answering",
    ),
    Fault(
        "pose jump",
        FaultKind.POSE_JUMP,
        _jump,
        _pose_bound,
        f"every pose fix {JUMP_M:g} m off in x",
    ),
    Fault(
        "SIGTERM",
        FaultKind.SIGNAL,
        lambda r: r.loop.request_stop("SIGTERM"),
        lambda r, rep: _gap(rep, r.settings),
        "CanLoop.request_stop, as the signal handler",
    ),
)


# -- one run ----------------------------------------------------------------------------------
class _Sniffer:
    """A third node on the bus: the host's frames with their arrival times."""

    def __init__(self, channel: str) -> None:
        self.bus = open_virtual(channel)
        self.frames: list[tuple[float, can.Message]] = []
        self.notifier = can.Notifier(self.bus, [self._on], timeout=0.05)

    def _on(self, msg: can.Message) -> None:
        self.frames.append((time.perf_counter(), msg))

    def host_frames(self) -> list[Any]:
        out = []
        for _, msg in list(self.frames):
            if msg.is_error_frame:
                continue
            try:
                frame = _CODEC.decode(msg)
            except Exception:
                continue
            if frame.cmd in HOST_TO_DRIVE:
                out.append(frame)
        return out

    def close(self) -> None:
        self.notifier.stop()
        self.bus.shutdown()


def _quiet_after_disarm(frames: list[Any], report: LoopReport) -> bool:
    """True when nothing but IDLE requests (and an escalation's Estop) follows the disarm."""
    if report.counters.blocked_after_disarm or report.final_phase is not LoopPhase.DISARMED:
        return False

    def idle(f: Any) -> bool:
        return bool(
            f.cmd is Cmd.SET_AXIS_STATE and f.signals["Axis_Requested_State"] == AxisState.IDLE
        )

    first = next((i for i, f in enumerate(frames) if idle(f)), None)
    if first is None:
        return False
    return all(idle(f) or f.cmd is Cmd.ESTOP for f in frames[first:])


def _all_idle_at(sim: SimulatedDrives, s: CanSettings, since: float) -> float:
    """When the last axis went idle (or latched an error) after ``since`` (inf: never)."""
    latest = -math.inf
    for node in s.node_ids:
        times = [
            t
            for t, what in sim.axis_events(node)
            if t >= since and (what == "idle" or what.startswith("error"))
        ]
        if not times:
            if sim.axis_states()[node] is not AxisState.IDLE:
                return math.inf
            continue
        latest = max(latest, times[0])
    return latest


def run_one(
    fault: Fault,
    *,
    scenario: str,
    planner: str,
    executor: str,
    at_s: float,
    seed: int,
    robot: Robot,
    settings: CanSettings,
) -> dict[str, Any]:
    """Drive the mission, inject ``fault`` ``at_s`` into it, return the row of the table."""
    world = SimWorld(scenario, robot, seed)
    stack = goal_stack(
        robot, planner, world.world.goals, world.world.costmap, settings, executor=executor
    )
    assert stack.executor is not None
    faulty = FaultyExecutor(stack.executor)
    stack.executor = faulty
    source = JumpingSource(world.pose_source())
    channel = f"autonomy-faults-{os.getpid()}-{next(_channels)}"
    sim = SimulatedDrives(
        open_virtual(channel),
        robot,
        settings,
        world.physics,
        seed=seed,
        own_bus=True,
        watchdog_s=settings.drive_watchdog_s,
    )
    sniffer = _Sniffer(channel)
    host = open_virtual(channel)
    drives = DriveBus(host, settings, own_bus=True)
    state: dict[str, float] = {}
    holder: list[Run] = []

    def hook(info: CycleInfo) -> None:
        if info.phase is not LoopPhase.RUNNING:
            return
        if "first" not in state:
            state["first"] = info.t_s
        elif "t" not in state and info.t_s - state["first"] >= at_s:
            state["t"] = time.perf_counter()
            state["loop_t"] = info.t_s
            fault.inject(holder[0])

    loop = CanLoop(
        robot,
        drives,
        stack,
        LoopSettings(install_signal_handlers=False),
        cycle_hook=hook,
        endpoints=sim.endpoints,
        pose_source=source,
    )
    run = Run(sim, loop, settings, robot, stack, faulty, source, world)
    holder.append(run)
    try:
        sim.start()
        drives.start()
        report = loop.run(at_s + 30.0)
        time.sleep(0.1)
        frames = sniffer.host_frames()
        t_inject = state.get("t", math.inf)
        idle_at = _all_idle_at(sim, settings, t_inject) if "t" in state else math.nan
    finally:
        drives.close()
        sim.close()
        sniffer.close()
    injected = "t" in state
    gap = _gap(report, settings)
    event = next(
        (
            e
            for e in report.events
            if injected and e.kind is fault.kind and e.t_s >= state["loop_t"] - 1e-9
        ),
        None,
    )
    speed = report.stop_speed_rad_s if report.stop_speed_rad_s is not None else 0.0
    reaction = event.reaction if event is not None else "-"
    stop = 2.0 * gap if reaction == "stop_all" else settings.stop_time_bound_s(robot, speed, gap)
    detect_bound = fault.detect(run, report)
    bound = detect_bound + stop + SLACK_S
    detection = (event.t_s - state["loop_t"]) if event is not None else math.nan
    reaction_s = idle_at - t_inject if injected else math.nan
    quiet = _quiet_after_disarm(frames, report)
    return {
        "fault": fault.name,
        "what": fault.what,
        "injected": injected,
        "expected": fault.kind.value,
        "events": [e.kind.value for e in report.events],
        "event": None if event is None else event.kind.value,
        "reaction": reaction,
        "detail": None if event is None else event.detail,
        "detection_s": detection,
        "detection_bound_s": detect_bound,
        "idle_s": reaction_s,
        "bound_s": bound,
        "gap_s": gap,
        "stop_speed_rad_s": report.stop_speed_rad_s,
        "quiet_after_disarm": quiet,
        "blocked_after_disarm": report.counters.blocked_after_disarm,
        "within": bool(
            injected and event is not None and reaction_s <= bound and detection <= detect_bound
        ),
        "mission": {
            k: report.mission.get(k)
            for k in ("goals_reached", "n_goals", "stale_plans", "planner_latency_p99_s")
        },
    }


def _ms(value: float | None) -> str:
    if value is None or value != value:
        return "-"
    return "never" if value == math.inf else f"{value * 1e3:.0f}"


def main(argv: list[str] | None = None) -> int:
    """Run every fault once; exit 1 when one was missed or missed its bound."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="maze", help="scenario name or file (maze)")
    parser.add_argument("--planner", default="mpc-daqp", help="registry planner (mpc-daqp)")
    parser.add_argument(
        "--executor", default="process", choices=("thread", "process"), help="(process)"
    )
    parser.add_argument(
        "--at-s", type=float, default=5.0, help="inject this long into the mission [s] (5)"
    )
    parser.add_argument("--seed", type=int, default=0, help="world seed (0)")
    parser.add_argument(
        "--faults", nargs="+", default=None, help="run only these (names of the table)"
    )
    parser.add_argument("--json", type=Path, default=RESULTS, help=f"(default {RESULTS})")
    args = parser.parse_args(argv)
    if not args.at_s > 0:
        parser.error("--at-s: must be positive")
    faults = FAULTS
    if args.faults:
        named = {f.name: f for f in FAULTS}
        unknown = [n for n in args.faults if n not in named]
        if unknown:
            parser.error(f"--faults: unknown {unknown}; known {list(named)}")
        faults = tuple(named[n] for n in args.faults)
    robot = Robot.paper()
    settings = CanSettings.default(robot)
    rows = []
    for i, fault in enumerate(faults, 1):
        print(
            f"[{i}/{len(faults)}] {fault.name}: {args.scenario}, {args.planner} "
            f"({args.executor}), injected at {args.at_s:g} s ...",
            file=sys.stderr,
            flush=True,
        )
        t0 = time.perf_counter()
        row = run_one(
            fault,
            scenario=args.scenario,
            planner=args.planner,
            executor=args.executor,
            at_s=args.at_s,
            seed=args.seed,
            robot=robot,
            settings=settings,
        )
        row["wall_s"] = time.perf_counter() - t0
        rows.append(row)
        print(
            f"    {row['event'] or 'NOT DETECTED'} -> {row['reaction']}, detected "
            f"{_ms(row['detection_s'])} ms, idle {_ms(row['idle_s'])} ms (bound "
            f"{_ms(row['bound_s'])} ms), {row['wall_s']:.1f} s; events {row['events']}",
            file=sys.stderr,
            flush=True,
        )
    print(
        "| fault | event | reaction | detection ms (bound) | all idle ms | bound ms "
        "| nothing after disarm | ok |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['fault']} | {r['event'] or '–'} | {r['reaction']} | "
            f"{_ms(r['detection_s'])} ({_ms(r['detection_bound_s'])}) | {_ms(r['idle_s'])} | "
            f"{_ms(r['bound_s'])} | {'yes' if r['quiet_after_disarm'] else 'NO'} | "
            f"{'✓' if r['within'] else '✗'} |"
        )
    for r in rows:
        if not r["injected"]:
            before = ", ".join(r["events"])
            print(f"not injected: {r['fault']}: the loop stopped before ({before})")
    bad = [r for r in rows if not (r["within"] and r["quiet_after_disarm"])]
    print(f"\n{len(rows) - len(bad)} of {len(rows)} faults caught within their bound")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    machine = {"platform": platform.platform(), "processor": platform.processor()}
    options = {
        "scenario": args.scenario,
        "planner": args.planner,
        "executor": args.executor,
        "at_s": args.at_s,
        "seed": args.seed,
        "slack_s": SLACK_S,
    }
    args.json.write_text(
        json.dumps({"machine": machine, "options": options, "runs": rows}, indent=2)
    )
    print(f"wrote {args.json}", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
