"""The fault suite: inject a fault into a running loop and time the reaction on the bus.

Each :class:`Fault` injects one failure into :class:`~mpc4wis.can.sim_drives.SimulatedDrives`
(or into the loop) while the robot drives at 0.3 m/s, and states the documented bound of
the reaction: the time from the injection until **every axis is idle** (the simulated
drives' own record of their state, so a silent node counts too). :func:`run_fault` runs
one fault at a given loop rate, optionally with every cycle after the injection
overloaded (busy for ``overload_s``), and returns a :class:`FaultReaction`;
``benchmarks/fault_reactions.py`` runs the whole table and the tests assert the bounds.

The bounds are built from the settings and the largest gap between two cycles that the
run measured (``gap``): detection (e.g. ``feedback_timeout_s + gap``), then the stop
(:meth:`~mpc4wis.can.config.CanSettings.stop_time_bound_s` for a controlled stop, two gaps
for a stop-all), then ``slack_s`` for thread scheduling and the virtual bus.
"""

from __future__ import annotations

import itertools
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from mpc4wis.can.bus import open_virtual
from mpc4wis.can.config import CanSettings
from mpc4wis.can.driver import DriveBus
from mpc4wis.can.loop import (
    LATE_PROBES_TO_FAULT,
    CanLoop,
    CycleInfo,
    FaultKind,
    LoopPhase,
    LoopReport,
    LoopSettings,
    velocity_stack,
)
from mpc4wis.can.protocol import AxisError, AxisState, Cmd
from mpc4wis.can.sim_drives import SimulatedDrives
from mpc4wis.can.sources import ScriptedSource, Segment
from mpc4wis.errors import ConfigurationError
from mpc4wis.geometry import FloatArray
from mpc4wis.model import Robot

__all__ = ["FAULTS", "Fault", "FaultReaction", "run_fault"]

_channels = itertools.count()
#: Drive forward long enough for any fault to hit while moving.
_MISSION = (Segment(3.0, 0.3, 0.0, 0.0),)
#: Cycles of steady driving before the injection.
_INJECT_AFTER_CYCLES = 60


class _Source:
    """The mission's velocity source; ``broken`` makes it raise (a controller fault)."""

    def __init__(self) -> None:
        self.script = ScriptedSource(_MISSION)
        self.broken = False

    def __call__(self, t_s: float, pose: FloatArray, velocity: FloatArray) -> ArrayLike | None:
        if self.broken:
            raise RuntimeError("injected controller fault")
        return self.script(t_s, pose, velocity)


@dataclass(frozen=True)
class Context:
    """What an injection and a bound may use."""

    sim: SimulatedDrives
    loop: CanLoop
    settings: CanSettings
    robot: Robot
    source: _Source


@dataclass(frozen=True)
class Fault:
    """One fault of the suite.

    Attributes
    ----------
    name
        Short name (the table's row).
    kind
        The safety event the loop must report (None: the drives react on their own).
    inject
        ``inject(context)`` starts the fault.
    bound
        ``bound(context, gap_s, speed_rad_s)`` is the documented reaction bound [s] from
        the injection to all axes idle.
    what
        One line for the table.
    drive_watchdog
        Run with the drives' watchdog configured (False: off, as ODrive ships).
    """

    name: str
    kind: FaultKind | None
    inject: Callable[[Context], object]
    bound: Callable[[Context, float, float], float]
    what: str
    drive_watchdog: bool = True


def _stop(c: Context, gap: float, speed: float) -> float:
    return c.settings.stop_time_bound_s(c.robot, speed, gap)


def _stop_all(c: Context, gap: float, speed: float) -> float:
    return 2.0 * gap


def _hang(c: Context) -> None:
    time.sleep(0.6)  # the loop's thread hangs: nothing is sent


def _raise(c: Context) -> None:
    c.source.broken = True


#: In the escalation fault the second fault follows the stop request after this long [s].
_SECOND_FAULT_AFTER_S = 0.05


def _escalate(c: Context) -> None:
    # a controlled stop, and a new fault (lost frames) while it ramps
    c.loop.request_stop("fault suite")
    node = c.settings.drive_axes[1].node_id
    timer = threading.Timer(
        _SECOND_FAULT_AFTER_S, lambda: c.sim.set_drop_probability(1.0, nodes=[node])
    )
    timer.daemon = True
    timer.start()


FAULTS: tuple[Fault, ...] = (
    Fault(
        "dropped frames",
        FaultKind.STALE_FEEDBACK,
        lambda c: c.sim.set_drop_probability(1.0, nodes=[c.settings.drive_axes[1].node_id]),
        lambda c, g, v: c.settings.feedback_timeout_s + g + _stop(c, g, v),
        "every frame of one drive axis lost",
    ),
    Fault(
        "silent node",
        FaultKind.STALE_FEEDBACK,
        lambda c: c.sim.set_silent(c.settings.steer_axes[3].node_id),
        lambda c, g, v: c.settings.feedback_timeout_s + g + _stop(c, g, v),
        "one steering axis stops transmitting",
    ),
    Fault(
        "missing heartbeat",
        FaultKind.MISSING_HEARTBEAT,
        lambda c: c.sim.set_drop_probability(
            1.0, nodes=[c.settings.steer_axes[1].node_id], cmds=[Cmd.HEARTBEAT]
        ),
        lambda c, g, v: c.settings.heartbeat_timeout_s + g + _stop(c, g, v),
        "one axis's heartbeats lost",
    ),
    Fault(
        "late feedback",
        FaultKind.LATE_FEEDBACK,
        # between the latency bound and the stale-feedback timeout: arrives, but late
        lambda c: c.sim.set_delay(
            0.5 * (c.settings.max_feedback_latency_s + c.settings.feedback_timeout_s)
        ),
        lambda c, g, v: (
            (LATE_PROBES_TO_FAULT + 1) * c.settings.latency_probe_period_s
            + c.settings.feedback_timeout_s
            + g
            + _stop(c, g, v)
        ),
        "every frame of every axis delayed (regular, but late)",
    ),
    Fault(
        "implausible encoder",
        FaultKind.IMPLAUSIBLE_FEEDBACK,
        lambda c: c.sim.set_encoder_velocity(c.settings.drive_axes[0].node_id, 1e6),
        lambda c, g, v: c.settings.encoder_period_s + g + _stop(c, g, v),
        "a drive reports 1e6 rev/s",
    ),
    Fault(
        "axis error",
        FaultKind.AXIS_ERROR,
        lambda c: c.sim.inject_axis_error(c.settings.drive_axes[2].node_id, AxisError.DRV_FAULT),
        lambda c, g, v: g + _stop_all(c, g, v),
        "a drive latches DRV_FAULT",
    ),
    Fault(
        "bus errors",
        FaultKind.BUS_ERROR,
        lambda c: c.sim.emit_error_frames(c.settings.max_error_frames + 1),
        lambda c, g, v: g + _stop_all(c, g, v),
        "error frames on the bus",
    ),
    Fault(
        "controller fault",
        FaultKind.CONTROLLER_FAULT,
        _raise,
        lambda c, g, v: g + _stop_all(c, g, v),
        "the stack raises",
    ),
    Fault(
        "stop request",
        FaultKind.SIGNAL,
        lambda c: c.loop.request_stop("fault suite"),
        lambda c, g, v: g + _stop(c, g, v),
        "SIGINT / SIGTERM",
    ),
    Fault(
        "fault during a stop",
        FaultKind.ESCALATED,
        _escalate,
        lambda c, g, v: (
            _SECOND_FAULT_AFTER_S + c.settings.feedback_timeout_s + g + _stop_all(c, g, v)
        ),
        "a stop request, then lost frames while it ramps: stop-all",
    ),
    Fault(
        "hung loop",
        None,
        _hang,
        lambda c, g, v: c.settings.drive_watchdog_s + 2.0 * c.settings.encoder_period_s,
        "the host hangs 0.6 s: the drives' watchdogs disarm them",
    ),
    Fault(
        "hung loop, watchdog off",
        None,
        _hang,
        lambda c, g, v: float("inf"),
        "as above with the watchdogs off (ODrive's default): the robot drives on, then coasts",
        drive_watchdog=False,
    ),
)


@dataclass(frozen=True)
class FaultReaction:
    """The outcome of one :func:`run_fault`.

    Attributes
    ----------
    fault, rate_hz, overload_s
        What ran.
    reported
        The safety event kinds of the run, in order.
    detected
        The expected event was reported (True for the faults the drives handle).
    reaction_s
        Time from the injection until every axis was idle [s] (inf: not within the run).
    bound_s
        The documented bound [s].
    gap_s
        The largest gap between two cycles [s].
    injected
        The fault was injected (False: the loop had stopped before, for the reason in
        ``reported``, e.g. stale feedback on a host too loaded for its timeouts).
    report
        The loop's report.
    """

    fault: str
    rate_hz: float
    overload_s: float
    reported: tuple[str, ...]
    detected: bool
    reaction_s: float
    bound_s: float
    gap_s: float
    injected: bool = True
    report: LoopReport | None = field(default=None, compare=False, repr=False)

    @property
    def within(self) -> bool:
        """True when the fault was detected and the reaction kept its bound."""
        return self.injected and self.detected and self.reaction_s <= self.bound_s


def run_fault(
    fault: Fault | str,
    *,
    rate_hz: float = 100.0,
    overload_s: float = 0.0,
    settings: CanSettings | None = None,
    robot: Robot | None = None,
    slack_s: float = 0.02,
) -> FaultReaction:
    """Run the loop on a virtual bus against simulated drives, inject ``fault``, time it.

    Parameters
    ----------
    fault
        A :class:`Fault` or the name of one of :data:`FAULTS`.
    rate_hz
        The loop's rate [Hz] (``[can].control_rate_hz``).
    overload_s
        Every cycle after the injection is busy this long [s] (0: no overload).
    settings
        The CAN settings (default: the robot's defaults at ``rate_hz``).
    robot
        The drive (default: the paper robot).
    slack_s
        Added to the bound for thread scheduling and the virtual bus [s].
    """
    if isinstance(fault, str):
        named = {f.name: f for f in FAULTS}
        if fault not in named:
            raise ConfigurationError(f"fault: {fault!r} is not one of {sorted(named)}")
        fault = named[fault]
    robot = Robot.paper() if robot is None else robot
    base = CanSettings.default(robot) if settings is None else settings
    can_settings = replace(base, control_rate_hz=float(rate_hz))
    channel = f"faults-{os.getpid()}-{next(_channels)}"
    host_bus = open_virtual(channel)
    sim_bus = open_virtual(channel)
    sim = SimulatedDrives(
        sim_bus,
        robot,
        can_settings,
        own_bus=True,
        watchdog_s=can_settings.drive_watchdog_s if fault.drive_watchdog else None,
    )
    drives = DriveBus(host_bus, can_settings, own_bus=True)
    source = _Source()
    stack = velocity_stack(robot, source, can_settings)
    state: dict[str, Any] = {}

    def hook(info: CycleInfo) -> None:
        if info.phase is LoopPhase.RUNNING and "first" not in state:
            state["first"] = info.cycle
        if "t" not in state and "first" in state:
            if info.cycle >= state["first"] + _INJECT_AFTER_CYCLES:
                state["t"] = time.perf_counter()
                fault.inject(context)
        elif "t" in state and overload_s > 0.0:
            end = time.perf_counter() + overload_s
            while time.perf_counter() < end:  # busy, as a slow planner would be
                pass

    loop = CanLoop(
        robot,
        drives,
        stack,
        LoopSettings(install_signal_handlers=False, allow_no_watchdog=not fault.drive_watchdog),
        cycle_hook=hook,
        endpoints=sim.endpoints,
    )
    context = Context(sim, loop, can_settings, robot, source)
    try:
        sim.start()
        drives.start()
        report = loop.run(6.0)
        time.sleep(0.05)
        idle_at = _all_idle_at(sim, can_settings, state.get("t", np.inf))
    finally:
        drives.close()
        sim.close()
    t_inject = state.get("t", np.inf)
    injected = "t" in state
    kinds = tuple(e.kind.value for e in report.events)
    detected = fault.kind is None or fault.kind.value in kinds
    gap = max(report.stats.period_max_s, can_settings.period_s)
    speed = report.stop_speed_rad_s or robot.max_wheel_speed_rad_s
    return FaultReaction(
        fault=fault.name,
        rate_hz=float(rate_hz),
        overload_s=float(overload_s),
        reported=kinds,
        detected=detected,
        reaction_s=idle_at - t_inject if injected else float("nan"),
        bound_s=fault.bound(context, gap, speed) + slack_s,
        gap_s=gap,
        injected=injected,
        report=report,
    )


def _all_idle_at(sim: SimulatedDrives, settings: CanSettings, t_inject: float) -> float:
    """Return when the last axis became idle after ``t_inject`` (inf: one never did)."""
    latest = -np.inf
    for node in settings.node_ids:
        went_idle = [
            t
            for t, what in sim.axis_events(node)
            if t >= t_inject and (what == "idle" or what.startswith("error"))
        ]
        if not went_idle:
            if sim.axis_states()[node] is not AxisState.IDLE:
                return float("inf")
            continue  # idle before the injection
        latest = max(latest, went_idle[0])
    return float(latest)
