"""The 100 Hz real-time loop: feedback -> odometry -> navigation stack -> drive commands.

:class:`CanLoop` runs on absolute deadlines (``next_deadline += period`` on
:func:`time.perf_counter`; it sleeps until ``spin_s`` before the deadline and busy-waits the
rest). Every cycle it reads the newest feedback from the :class:`~mpc4wis.can.driver.DriveBus`,
checks it, integrates the odometry (the least-squares fit of :class:`mpc4wis.model.BodyVelocityFit`
of the measured wheel state), steps the :class:`~mpc4wis.stack.NavigationStack` (the same
stack the simulator runs: its planners or a velocity source, and the flip manager) with
that state and sends the wheel command it returns.

Safety reactions and their bounds (``P`` = the control period, 10 ms by default; the
timeouts are fields of :class:`~mpc4wis.can.config.CanSettings`; the tests assert every
bound):

* **stale feedback** (an axis' newest encoder estimate is older than
  ``feedback_timeout_s``, default 30 ms = 3 encoder periods) -> controlled stop, then
  disarm. Detected in the first cycle after the age passes the timeout, i.e. at an age of
  at most ``feedback_timeout_s`` + one cycle gap (40 ms while the loop keeps time);
  disarmed at most :meth:`CanSettings.stop_cycles_bound` cycles later (32 cycles from
  0.3 m/s on the paper robot).
* **missing heartbeat** (none for ``heartbeat_timeout_s``, default 350 ms) -> controlled
  stop, then disarm: detected at an age of at most ``heartbeat_timeout_s`` + one cycle gap;
  the same stop bound.
* **axis error** (``Axis_Error`` != 0 in a heartbeat, or an axis that left closed loop) ->
  stop all: zero drive set-points in the first cycle that sees the heartbeat (at most one
  cycle gap after it arrives), disarm in the next cycle (<= 2 P). The simulated drives send
  that heartbeat at once; real ones at their heartbeat rate (add up to 100 ms).
* **bus error** (``max_error_frames`` error frames within ``error_window_s``, or
  ``max_send_failures`` consecutive failed sends) -> stop all, as for an axis error.
* **controller fault** (the stack raises or returns a NaN / wrongly shaped command)
  -> stop all.
* **SIGINT / SIGTERM** (or :meth:`CanLoop.request_stop`) -> controlled stop starting in the
  next cycle (<= P), then disarm; a second one disarms at once.
* **arm timeout** (not every axis in closed loop with fresh feedback ``arm_timeout_s``
  after arming) -> disarm.

* **late feedback** (a latency probe's round trip above ``max_feedback_latency_s``, or
  three probes in a row unanswered) -> controlled stop, then disarm: feedback that arrives
  regularly but late. Detected within one probe period plus the round trip.
* **implausible feedback** (a wheel speed above twice the robot's limit, a steering angle
  far outside its range, or a jump between two cycles that the robot's rate and
  acceleration limits cannot explain) -> controlled stop, then disarm.

Every bound is a time on the loop's monotonic clock, whatever the rate: a controlled stop
holds the steering angles of the last command and scales every drive set-point down by one
common factor (the instantaneous centre of rotation stays put, so the wheels do not scrub)
at ``CanSettings.stop_decel_rad_s2`` for the fastest wheel, as a function of the time since
the stop began; the loop disarms in the cycle after the set-points reach zero, and at the
latest ``stop_timeout_s`` after the stop began (:meth:`CanSettings.stop_time_bound_s`).

**Escalation.** A new fault during a controlled stop turns it into a stop-all (zero
set-points, disarm in the next cycle); after the disarm every axis must report IDLE within
``disarm_confirm_s``, and the axes that do not are sent ``Estop``.

**Drives' watchdogs.** Before arming, the loop reads every axis's
``axis0.config.enable_watchdog`` and ``watchdog_timeout`` through ``RxSdo`` (the endpoint
ids of the drives' firmware: ``[can] endpoints_file``) and refuses to arm when one is off,
longer than ``drive_watchdog_s`` or does not answer, unless
``LoopSettings.allow_no_watchdog`` (then the report says so). Every axis receives a frame
in every cycle (set-points, or a probe while arming), which feeds its watchdog.

After :meth:`DriveBus.disarm` nothing is sent but the escalation's ``Estop``. Unknown and
malformed frames are counted by the driver and ignored.

Run ``python -m mpc4wis.can.loop --bench 60`` to run the loop for 60 s against the
simulated drives and print its cycle statistics.
"""

from __future__ import annotations

import argparse
import enum
import functools
import gc
import json
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mpc4wis.can.autonomy import LoopSensing, StatusLine, mission_summary
from mpc4wis.can.bus import open_virtual
from mpc4wis.can.config import CanSettings, load_robot_file
from mpc4wis.can.driver import BusCounters, DriveBus, FeedbackSnapshot
from mpc4wis.can.endpoints import (
    WATCHDOG_ENABLE,
    WATCHDOG_TIMEOUT,
    EndpointTable,
    watchdog_problem,
)
from mpc4wis.can.protocol import AxisState
from mpc4wis.can.sources import ScriptedSource, Segment
from mpc4wis.errors import BusFaultError, ConfigurationError
from mpc4wis.flip_manager import FlipManager
from mpc4wis.geometry import FloatArray
from mpc4wis.model import BodyVelocityFit, Robot, WheelCommand
from mpc4wis.navigator import PlanRequest
from mpc4wis.pose import FusionSettings, PoseSource
from mpc4wis.stack import NavigationStack, StackSettings, VelocitySource
from mpc4wis.velocity_filter import VelocityFilter

__all__ = [
    "CanLoop",
    "CycleInfo",
    "CycleStats",
    "FaultKind",
    "LoopPhase",
    "LoopReport",
    "LoopSensing",
    "LoopSettings",
    "SafetyEvent",
    "VirtualRun",
    "goal_stack",
    "main",
    "run_virtual",
    "set_realtime_priority",
]

Clock = Callable[[], float]

#: The body velocity while arming (the wheels hold still).
_AT_REST = np.zeros(3)
_AT_REST.setflags(write=False)
#: Consecutive late answers (round trip above ``max_feedback_latency_s``) that make a late-
#: feedback fault: one late answer can be a scheduling hiccup, two in a row are a delay.
LATE_PROBES_TO_FAULT = 2
#: Consecutive unanswered latency probes that make a late-feedback fault.
MISSED_PROBES_TO_FAULT = 3
#: How far [rad] a steering angle may lie outside its range (or jump beyond what the rate
#: limit allows) before the feedback counts as implausible.
PLAUSIBLE_STEER_SLACK_RAD = 0.35

#: The waits of the reads before arming, one per try [s].
_READ_TIMEOUTS_S = (0.25, 0.5, 1.0)


class LoopPhase(enum.Enum):
    """Phase of the loop's state machine."""

    ARMING = "arming"
    RUNNING = "running"
    STOPPING = "stopping"
    STOP_ALL = "stop_all"
    DISARMED = "disarmed"


class FaultKind(enum.Enum):
    """Why the loop stopped (or what it noticed)."""

    STALE_FEEDBACK = "stale_feedback"
    MISSING_HEARTBEAT = "missing_heartbeat"
    AXIS_ERROR = "axis_error"
    BUS_ERROR = "bus_error"
    SEND_FAILURE = "send_failure"
    SIGNAL = "signal"
    ARM_TIMEOUT = "arm_timeout"
    CONTROLLER_FAULT = "controller_fault"
    STOP_TIMEOUT = "stop_timeout"
    LATE_FEEDBACK = "late_feedback"
    IMPLAUSIBLE_FEEDBACK = "implausible_feedback"
    ESCALATED = "escalated"
    ESTOP = "estop"
    WATCHDOG_UNVERIFIED = "watchdog_unverified"
    PLANNER_FAULT = "planner_fault"
    STALE_PLAN = "stale_plan"
    POSE_JUMP = "pose_jump"
    GOAL_UNREACHABLE = "goal_unreachable"
    MISSION_FINISHED = "mission_finished"
    DURATION_ELAPSED = "duration_elapsed"
    DISARMED = "disarmed"


#: The reaction of every kind: "controlled_stop", "stop_all", "disarm" or "none".
REACTIONS: dict[FaultKind, str] = {
    FaultKind.STALE_FEEDBACK: "controlled_stop",
    FaultKind.MISSING_HEARTBEAT: "controlled_stop",
    FaultKind.AXIS_ERROR: "stop_all",
    FaultKind.BUS_ERROR: "stop_all",
    FaultKind.SEND_FAILURE: "stop_all",
    FaultKind.SIGNAL: "controlled_stop",
    FaultKind.ARM_TIMEOUT: "disarm",
    FaultKind.CONTROLLER_FAULT: "stop_all",
    FaultKind.STOP_TIMEOUT: "disarm",
    FaultKind.LATE_FEEDBACK: "controlled_stop",
    FaultKind.IMPLAUSIBLE_FEEDBACK: "controlled_stop",
    FaultKind.ESCALATED: "stop_all",
    FaultKind.ESTOP: "estop",
    FaultKind.WATCHDOG_UNVERIFIED: "none",
    FaultKind.PLANNER_FAULT: "controlled_stop",
    FaultKind.STALE_PLAN: "controlled_stop",
    FaultKind.POSE_JUMP: "controlled_stop",
    FaultKind.GOAL_UNREACHABLE: "controlled_stop",
    FaultKind.MISSION_FINISHED: "controlled_stop",
    FaultKind.DURATION_ELAPSED: "controlled_stop",
    FaultKind.DISARMED: "none",
}
_FAULTS = frozenset(
    {
        FaultKind.STALE_FEEDBACK,
        FaultKind.MISSING_HEARTBEAT,
        FaultKind.AXIS_ERROR,
        FaultKind.BUS_ERROR,
        FaultKind.SEND_FAILURE,
        FaultKind.ARM_TIMEOUT,
        FaultKind.CONTROLLER_FAULT,
        FaultKind.STOP_TIMEOUT,
        FaultKind.LATE_FEEDBACK,
        FaultKind.IMPLAUSIBLE_FEEDBACK,
        FaultKind.ESTOP,
        FaultKind.PLANNER_FAULT,
        FaultKind.STALE_PLAN,
        FaultKind.POSE_JUMP,
        FaultKind.GOAL_UNREACHABLE,
    }
)


@dataclass(frozen=True)
class SafetyEvent:
    """One safety-relevant event.

    Attributes
    ----------
    t_s
        Loop time (since :meth:`CanLoop.run` started) in [s].
    cycle
        Index of the cycle that saw it.
    kind
        What happened.
    reaction
        ``REACTIONS[kind]``.
    nodes
        Node ids concerned (empty when none in particular).
    detail
        Human-readable detail.
    age_s
        For stale feedback / missing heartbeat: the largest age at detection in [s].
    """

    t_s: float
    cycle: int
    kind: FaultKind
    reaction: str
    nodes: tuple[int, ...] = ()
    detail: str = ""
    age_s: float | None = None

    @property
    def is_fault(self) -> bool:
        """True for faults (not for a normal end of the run)."""
        return self.kind in _FAULTS

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-friendly dict."""
        out = asdict(self)
        out["kind"] = self.kind.value
        out["nodes"] = list(self.nodes)
        return out


@dataclass(frozen=True)
class LoopSettings:
    """Timing options of the loop.

    Parameters
    ----------
    spin_s
        Busy-wait this long before each deadline instead of sleeping, in [s] (<= 0.3 ms).
    realtime_priority
        SCHED_FIFO priority 1..99 to request for the loop thread, or None for normal
        scheduling. Threads inherit the policy when they are created: a
        :class:`~mpc4wis.can.driver.DriveBus` that :meth:`CanLoop.run` starts itself gets
        its receive thread at the same priority (no priority inversion on the GIL).
    install_signal_handlers
        Catch SIGINT / SIGTERM in :meth:`CanLoop.run` (only possible in the main thread).
    record_trace
        Keep per-cycle time, pose, measured and commanded velocity in the report.
    clear_errors_on_arm
        Send ``Clear_Errors`` before arming.
    freeze_gc
        Collect garbage once and :func:`gc.freeze` everything allocated so far before
        arming (unfrozen afterwards): a full collection then scans only the loop's own new
        objects instead of the whole interpreter (otherwise tens of ms with numpy, scipy and
        cantools loaded, long enough to make feedback look stale).
    allow_no_watchdog
        Arm even when the drives' watchdogs cannot be verified (off, too long, no answer,
        or no endpoint ids): a hung host then lets the robot drive on. The report carries
        a ``watchdog_unverified`` event.
    """

    spin_s: float = 0.0003
    realtime_priority: int | None = None
    install_signal_handlers: bool = True
    record_trace: bool = False
    clear_errors_on_arm: bool = False
    freeze_gc: bool = True
    allow_no_watchdog: bool = False

    def __post_init__(self) -> None:
        if not 0.0 <= self.spin_s <= 0.001:
            raise ConfigurationError(f"spin_s: must lie in [0, 0.001] s, got {self.spin_s!r}")
        if self.realtime_priority is not None and not 1 <= self.realtime_priority <= 99:
            raise ConfigurationError(
                f"realtime_priority: SCHED_FIFO priorities are 1..99, got {self.realtime_priority}"
            )


@dataclass(frozen=True)
class CycleStats:
    """Cycle-time statistics of one run (times in [s]).

    Attributes
    ----------
    cycles
        Cycles run.
    period_p50_s, period_p99_s, period_max_s
        Time between the starts of consecutive cycles.
    work_p50_s, work_p99_s, work_max_s
        Wall time of the loop's work per cycle (from wake-up to the last frame sent),
        including any wait for the GIL or the CPU.
    cpu_p50_s, cpu_p99_s, cpu_max_s
        CPU time the loop thread itself spent per cycle (:func:`time.thread_time`): the
        loop's own work without the waits that other threads and processes cause.
    lateness_p50_s, lateness_p99_s, lateness_max_s
        Wake-up time after the cycle's deadline.
    deadline_misses
        Cycles whose work ended after the next cycle's deadline.
    skipped_cycles
        Whole periods skipped after an overrun (the loop keeps its phase).
    nominal_period_s
        The control period.
    """

    cycles: int
    period_p50_s: float
    period_p99_s: float
    period_max_s: float
    work_p50_s: float
    work_p99_s: float
    work_max_s: float
    cpu_p50_s: float
    cpu_p99_s: float
    cpu_max_s: float
    lateness_p50_s: float
    lateness_p99_s: float
    lateness_max_s: float
    deadline_misses: int
    skipped_cycles: int
    nominal_period_s: float

    @classmethod
    def from_samples(
        cls,
        periods: Sequence[float],
        works: Sequence[float],
        lateness: Sequence[float],
        misses: int,
        skipped: int,
        nominal_period_s: float,
        cpu: Sequence[float] = (),
    ) -> CycleStats:
        """Summarise the raw per-cycle samples."""

        def pct(values: Sequence[float], q: float) -> float:
            return float(np.percentile(values, q)) if len(values) else math.nan

        def top(values: Sequence[float]) -> float:
            return float(np.max(values)) if len(values) else math.nan

        return cls(
            cycles=len(works),
            period_p50_s=pct(periods, 50),
            period_p99_s=pct(periods, 99),
            period_max_s=top(periods),
            work_p50_s=pct(works, 50),
            work_p99_s=pct(works, 99),
            work_max_s=top(works),
            cpu_p50_s=pct(cpu, 50),
            cpu_p99_s=pct(cpu, 99),
            cpu_max_s=top(cpu),
            lateness_p50_s=pct(lateness, 50),
            lateness_p99_s=pct(lateness, 99),
            lateness_max_s=top(lateness),
            deadline_misses=misses,
            skipped_cycles=skipped,
            nominal_period_s=nominal_period_s,
        )

    def format_text(self) -> str:
        """Return a short human-readable summary."""
        ms = 1e3
        return (
            f"cycles {self.cycles}, period p50 {self.period_p50_s * ms:.3f} ms p99 "
            f"{self.period_p99_s * ms:.3f} ms max {self.period_max_s * ms:.3f} ms; work p50 "
            f"{self.work_p50_s * ms:.3f} ms p99 {self.work_p99_s * ms:.3f} ms "
            f"({100 * self.work_p99_s / self.nominal_period_s:.1f}% of the period); cpu p50 "
            f"{self.cpu_p50_s * ms:.3f} ms p99 {self.cpu_p99_s * ms:.3f} ms "
            f"({100 * self.cpu_p99_s / self.nominal_period_s:.1f}%); lateness "
            f"p99 {self.lateness_p99_s * ms:.3f} ms; deadline misses {self.deadline_misses}, "
            f"skipped {self.skipped_cycles}"
        )


@dataclass(frozen=True)
class LoopReport:
    """What a run of :class:`CanLoop` did.

    Attributes
    ----------
    stats
        Cycle-time statistics.
    events
        Safety events in order.
    counters
        Frame counters of the drive bus at the end.
    pose
        Final odometry pose ``(x, y, yaw)``.
    run_time_s
        Time from the start of the run to the disarm in [s].
    arm_cycles
        Cycles spent arming.
    stop_cycle
        Cycle in which the (controlled or fast) stop started, or None.
    disarm_cycle
        Cycle in which the drives were disarmed, or None (never armed).
    disarm_t_s
        Loop time of the disarm in [s].
    final_phase
        Phase at the end (always ``disarmed`` after a normal run).
    started_at_s
        Clock value at the start of the run (loop time 0) in [s].
    stop_speed_rad_s
        Fastest drive set-point when the stop began in [rad/s], or None.
    controller
        Diagnostics read from the controller (discontinuities, wheel flips, when present).
    realtime
        The outcome of the SCHED_FIFO request.
    trace
        Per-cycle arrays when ``LoopSettings.record_trace`` is set: ``t_s``, ``pose``,
        ``v_meas``, ``v_cmd``, ``phase``.
    mission
        A goal mission's summary (:func:`mpc4wis.can.autonomy.mission_summary`: goals
        reached, discontinuities, wheel flips, travel time, planner latency, stale plans)
        and the pose fusion's counters; empty for a velocity mission.
    """

    stats: CycleStats
    events: tuple[SafetyEvent, ...]
    counters: BusCounters
    pose: FloatArray
    run_time_s: float
    arm_cycles: int
    stop_cycle: int | None
    disarm_cycle: int | None
    disarm_t_s: float | None
    final_phase: LoopPhase
    started_at_s: float = 0.0
    stop_speed_rad_s: float | None = None
    controller: dict[str, Any] = field(default_factory=dict)
    realtime: str = ""
    trace: dict[str, NDArray[Any]] | None = None
    mission: dict[str, Any] = field(default_factory=dict)

    @property
    def faults(self) -> tuple[SafetyEvent, ...]:
        """Only the events that are faults."""
        return tuple(e for e in self.events if e.is_fault)

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-friendly dict (without the trace)."""
        return {
            "stats": asdict(self.stats),
            "events": [e.to_dict() for e in self.events],
            "counters": asdict(self.counters),
            "pose": [float(x) for x in self.pose],
            "run_time_s": self.run_time_s,
            "arm_cycles": self.arm_cycles,
            "stop_cycle": self.stop_cycle,
            "disarm_cycle": self.disarm_cycle,
            "disarm_t_s": self.disarm_t_s,
            "final_phase": self.final_phase.value,
            "started_at_s": self.started_at_s,
            "stop_speed_rad_s": self.stop_speed_rad_s,
            "controller": self.controller,
            "realtime": self.realtime,
            "mission": self.mission,
        }

    def format_text(self) -> str:
        """Return the summary printed by the CLI."""
        lines = [self.stats.format_text()]
        x, y, yaw = (float(v) for v in self.pose)
        lines.append(f"odometry pose x {x:.3f} m, y {y:.3f} m, yaw {math.degrees(yaw):.1f} deg")
        c = self.counters
        lines.append(
            f"frames tx {c.tx}, rx {c.rx}, unknown {c.unknown}, malformed {c.malformed}, "
            f"error frames {c.error_frames}, send failures {c.tx_failures}, blocked after "
            f"disarm {c.blocked_after_disarm}"
        )
        if self.controller:
            lines.append(
                "controller " + ", ".join(f"{k} {v}" for k, v in sorted(self.controller.items()))
            )
        if self.realtime:
            lines.append(self.realtime)
        if self.mission:
            lines.append(_format_mission(self.mission))
        lines.append(f"safety events ({len(self.events)}):")
        for e in self.events:
            nodes = f" nodes {list(e.nodes)}" if e.nodes else ""
            lines.append(
                f"  t {e.t_s:7.3f} s cycle {e.cycle:5d} {e.kind.value} -> {e.reaction}{nodes}"
                f"{': ' + e.detail if e.detail else ''}"
            )
        return "\n".join(lines)


@dataclass(frozen=True)
class CycleInfo:
    """What a cycle hook sees at the end of each cycle.

    Attributes
    ----------
    cycle
        The cycle's number.
    t_s
        The loop time in [s] since the loop start.
    phase
        The loop's phase after the cycle.
    snapshot
        The drives' feedback the cycle used.
    pose
        (3,) the fused pose estimate ``(x, y, yaw)`` [m, m, rad] (a copy).
    pose_covariance
        (3, 3) its covariance [m², m², rad²] (the fusion's; None: not known).
    loop
        The loop that ran the cycle (its events, cycle works and fusion), or None.
    """

    cycle: int
    t_s: float
    phase: LoopPhase
    snapshot: FeedbackSnapshot
    pose: FloatArray
    pose_covariance: FloatArray | None = None
    loop: CanLoop | None = None


def set_realtime_priority(priority: int) -> str:
    """Ask for SCHED_FIFO at ``priority`` for the calling thread; return what happened."""
    if not hasattr(os, "sched_setscheduler"):
        return "SCHED_FIFO: not available on this platform; running with normal priority"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return (
            f"SCHED_FIFO priority {priority}: not permitted (needs CAP_SYS_NICE or an rtprio "
            "limit, e.g. '@realtime - rtprio 99' in /etc/security/limits.conf); running with "
            "normal priority"
        )
    except OSError as exc:
        return f"SCHED_FIFO priority {priority}: refused ({exc}); running with normal priority"
    return f"SCHED_FIFO priority {priority}: granted"


#: Default rate [Hz] of a filtered velocity mission (ROS 2 controllers publish at 20 Hz).
FILTER_RATE_HZ = 20.0


def velocity_stack(
    robot: Robot,
    source: VelocitySource,
    can_settings: CanSettings,
    flip_manager: FlipManager | None = None,
    *,
    velocity_filter: VelocityFilter | None = None,
    velocity_rate_hz: float | None = None,
    executor: str = "process",
) -> NavigationStack:
    """Return a stack that follows ``source`` (a velocity mission).

    ``source`` is asked at ``velocity_rate_hz`` (None: every cycle, or 20 Hz through a
    ``velocity_filter``). The filter runs where ``executor`` says: ``"process"`` (the
    default) or ``"thread"`` beside the loop, ``"inline"`` in the loop's cycle (its
    tracker takes milliseconds: the cycle would be late).
    """
    fm = FlipManager(robot) if flip_manager is None else flip_manager
    if velocity_rate_hz is None and velocity_filter is not None:
        velocity_rate_hz = FILTER_RATE_HZ
    settings = StackSettings(
        control_rate_hz=can_settings.control_rate_hz,
        velocity_rate_hz=velocity_rate_hz,
        executor=executor if velocity_filter is not None else "inline",
    )
    return NavigationStack(
        robot, fm, velocity_source=source, velocity_filter=velocity_filter, settings=settings
    )


def goal_stack(
    robot: Robot,
    planner: Any,
    goals: Sequence[Any],
    costmap: Any,
    can_settings: CanSettings,
    *,
    flip_manager: FlipManager | None = None,
    plan_rate_hz: float = 5.0,
    executor: str = "process",
    progress: Any = None,
    hold: bool = False,
    max_goals: int | None = None,
) -> NavigationStack:
    """Return a stack that drives to ``goals`` on ``costmap`` at the loop's rate.

    ``planner`` is a registry name or :class:`~mpc4wis.planning.registry.PlannerParams`;
    ``executor`` is where it plans (``"thread"`` or ``"process"``: the loop never waits
    for a plan; ``"inline"`` plans in the loop's cycle, as the simulator does). ``hold``
    waits at rest for new goals (:meth:`NavigationStack.update_mission`), ending after
    ``max_goals`` when given (see :class:`~mpc4wis.stack.StackSettings`).
    """
    from mpc4wis.planning.registry import make_flip_manager, planner_params

    params = planner_params(planner) if isinstance(planner, str) else planner
    fm = make_flip_manager(params, robot) if flip_manager is None else flip_manager
    settings = StackSettings(
        control_rate_hz=can_settings.control_rate_hz,
        plan_rate_hz=plan_rate_hz,
        executor=executor,
        progress=params.progress if progress is None else progress,
        hold=hold,
        max_goals=max_goals,
    )
    return NavigationStack(robot, fm, params, goals=goals, costmap=costmap, settings=settings)


class CanLoop:
    """The real-time loop over a :class:`DriveBus`.

    Parameters
    ----------
    robot
        The drive.
    drives
        The drive bus (started by :meth:`run` if it is not yet).
    stack
        The navigation stack: planners or a velocity source, and the flip manager (see
        :func:`velocity_stack`); its control rate must be the bus's.
    settings
        Timing options.
    cycle_hook
        Optional callable run at the end of every cycle with a :class:`CycleInfo` (tests use
        it to inject faults at a known cycle).
    clock, sleep
        Monotonic clock and sleep function (``time.perf_counter`` / ``time.sleep``).
    endpoints
        The endpoint ids of the drives' firmware (default: ``[can] endpoints_file``, else
        none: the watchdogs cannot be verified and there is no latency probe).
    pose_source
        An external pose source fused with the wheel odometry (None: dead reckoning from
        ``initial_pose``); the loop arms only after its first fix (``pose_wait_s``).
    fusion
        Settings of the fusion of odometry and pose fixes.
    initial_pose
        The start pose without a pose source (default the origin).
    status
        Called with a status line once a second while the stack runs (None: silent).
    pose_wait_s
        How long to wait for the first pose fix before refusing to arm in [s].
    """

    def __init__(
        self,
        robot: Robot,
        drives: DriveBus,
        stack: NavigationStack,
        settings: LoopSettings = LoopSettings(),
        *,
        cycle_hook: Callable[[CycleInfo], None] | None = None,
        clock: Clock = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
        endpoints: EndpointTable | None = None,
        pose_source: PoseSource | None = None,
        fusion: FusionSettings | None = None,
        initial_pose: Any = None,
        status: Callable[[str], None] | None = None,
        pose_wait_s: float = 5.0,
    ) -> None:
        if drives.settings.n_wheels != robot.n_wheels:
            raise ConfigurationError(
                f"drives: {drives.settings.n_wheels} wheels configured on the bus, the robot "
                f"has {robot.n_wheels}"
            )
        if not isinstance(stack, NavigationStack) or stack.robot != robot:
            raise ConfigurationError("stack: expected the NavigationStack of this robot")
        if abs(stack.settings.control_rate_hz - drives.settings.control_rate_hz) > 1e-9:
            raise ConfigurationError(
                f"stack: its control rate {stack.settings.control_rate_hz} Hz differs from "
                f"[can].control_rate_hz {drives.settings.control_rate_hz} Hz"
            )
        drives.settings.check_robot(robot)
        if endpoints is None and drives.settings.endpoints_file is not None:
            endpoints = EndpointTable.from_json(drives.settings.endpoints_file)
        self.endpoints = endpoints
        self.robot = robot
        self._fit = BodyVelocityFit(robot)
        self.drives = drives
        self.can = drives.settings
        self.stack = stack
        self.settings = settings
        self.cycle_hook = cycle_hook
        self.pose_source = pose_source
        self.fusion = fusion
        self.initial_pose = initial_pose
        self.status = status
        self.pose_wait_s = pose_wait_s
        self._clock = clock
        self._sleep = sleep
        self.period_s = self.can.period_s
        self.phase = LoopPhase.ARMING
        #: While running: the safety events so far, each cycle's work in [s] and the pose
        #: estimate with its fusion (what a cycle hook may publish).
        self.events: list[SafetyEvent] = []
        self.works_s: list[float] = []
        self.sensing: LoopSensing | None = None
        self._signals = 0
        self._stop_request: str | None = None
        self._lock = threading.Lock()

    # -- external requests -------------------------------------------------------------------
    def request_stop(self, reason: str = "requested") -> None:
        """Ask for a controlled stop and disarm (thread-safe; what SIGINT does)."""
        with self._lock:
            self._signals += 1
            self._stop_request = reason

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.request_stop(signal.Signals(signum).name)

    # -- run -----------------------------------------------------------------------------------
    def run(self, duration_s: float | None = None) -> LoopReport:
        """Arm, run until the mission is over, ``duration_s`` elapses or a fault; disarm.

        Parameters
        ----------
        duration_s
            Longest run time after arming in [s] (None = until the mission is over: every
            goal reached, or the velocity source finished).

        Returns
        -------
        LoopReport
            Statistics, safety events and counters.
        """
        if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
            raise ConfigurationError(f"duration_s: must be positive, got {duration_s!r}")
        previous: dict[signal.Signals, Any] = {}
        if self.settings.install_signal_handlers and (
            threading.current_thread() is threading.main_thread()
        ):
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous[sig] = signal.signal(sig, self._on_signal)
        realtime = ""
        restore_sched: tuple[int, Any] | None = None
        if self.settings.realtime_priority is not None:
            if hasattr(os, "sched_getscheduler"):
                restore_sched = (os.sched_getscheduler(0), os.sched_getparam(0))
            realtime = set_realtime_priority(self.settings.realtime_priority)
        if self.settings.freeze_gc:
            gc.collect()
            gc.freeze()
        try:
            return self._run(duration_s, realtime)
        finally:
            if not self.drives.tx_closed:
                self.drives.disarm()
            if self.settings.freeze_gc:
                gc.unfreeze()
            if restore_sched is not None and realtime.endswith("granted"):
                os.sched_setscheduler(0, *restore_sched)
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    def _run(self, duration_s: float | None, realtime: str) -> LoopReport:
        self.drives.start()
        n = self.robot.n_wheels
        period = self.period_s
        clock = self._clock
        events: list[SafetyEvent] = []
        reported: set[FaultKind] = set()
        periods: list[float] = []
        works: list[float] = []
        self.events, self.works_s = events, works  # live: cycle hooks read them
        cpu: list[float] = []
        lateness: list[float] = []
        misses = skipped = 0
        trace: dict[str, list[Any]] | None = (
            {"t_s": [], "pose": [], "v_meas": [], "v_cmd": [], "phase": []}
            if self.settings.record_trace
            else None
        )

        sensing = LoopSensing(self.pose_source, self.fusion, self.initial_pose)
        self.sensing = sensing
        status = None if self.status is None else StatusLine(self.status)
        problems = self._verify_watchdogs()
        if problems and not self.settings.allow_no_watchdog:
            raise BusFaultError(
                "refusing to arm: the drives' watchdogs are not verified ("
                + "; ".join(problems)
                + "). Enable axis0.config.enable_watchdog with axis0.config.watchdog_timeout "
                f"<= [can].drive_watchdog_s = {self.can.drive_watchdog_s:g} s on every axis "
                "(and give [can].endpoints_file), or accept the risk with --allow-no-watchdog"
            )
        probe_id = (
            self.endpoints[WATCHDOG_TIMEOUT].id
            if self.endpoints is not None and WATCHDOG_TIMEOUT in self.endpoints
            else None
        )
        self._prepare(sensing)
        t0 = clock()
        if problems:
            events.append(
                SafetyEvent(
                    0.0,
                    0,
                    FaultKind.WATCHDOG_UNVERIFIED,
                    REACTIONS[FaultKind.WATCHDOG_UNVERIFIED],
                    detail="armed without verified drive watchdogs: " + "; ".join(problems),
                )
            )
        self.drives.arm(clear_errors=self.settings.clear_errors_on_arm)
        self.phase = LoopPhase.ARMING
        arm_cycles = 0
        run_start: float | None = None
        pose = np.zeros(3)
        v_meas = np.zeros(3)
        last_cmd = WheelCommand(np.zeros(n), np.zeros(n))
        stop_cycle: int | None = None
        stop_t0 = 0.0
        stop_ramp_s = 0.0
        stop_zero_sent = False
        stop_speed = np.zeros(n)
        stop_steer = np.zeros(n)
        stop_all_sent = False
        stop_speed_max: float | None = None
        disarm_cycle: int | None = None
        disarm_t: float | None = None
        decel = self.can.stop_decel_rad_s2(self.robot)
        next_probe = t0
        previous_fb: tuple[float, FloatArray, FloatArray] | None = None
        prev_now: float | None = None
        cycle = 0
        next_deadline = t0
        handled_signals = 0

        def event(
            kind: FaultKind,
            now: float,
            nodes: Sequence[int] = (),
            detail: str = "",
            age_s: float | None = None,
        ) -> None:
            reported.add(kind)
            events.append(
                SafetyEvent(
                    now - t0,
                    cycle,
                    kind,
                    REACTIONS[kind],
                    tuple(int(x) for x in nodes),
                    detail,
                    age_s,
                )
            )

        def begin_stop(now: float) -> None:
            nonlocal stop_cycle, stop_t0, stop_ramp_s, stop_zero_sent
            nonlocal stop_speed, stop_steer, stop_speed_max
            self.phase = LoopPhase.STOPPING
            stop_cycle = cycle if stop_cycle is None else stop_cycle
            stop_t0 = now
            stop_zero_sent = False
            stop_speed = np.array(last_cmd.speed_rad_s, dtype=np.float64)
            stop_steer = np.array(last_cmd.steer_rad, dtype=np.float64)
            fastest = float(np.max(np.abs(stop_speed))) if n else 0.0
            stop_speed_max = fastest
            stop_ramp_s = fastest / decel

        def begin_stop_all() -> None:
            nonlocal stop_cycle, stop_all_sent, stop_steer, stop_speed_max
            if self.phase is not LoopPhase.STOPPING:
                stop_steer = np.array(last_cmd.steer_rad, dtype=np.float64)
                stop_speed_max = float(np.max(np.abs(last_cmd.speed_rad_s))) if n else 0.0
            self.phase = LoopPhase.STOP_ALL
            stop_cycle = cycle if stop_cycle is None else stop_cycle
            stop_all_sent = False

        def disarm(now: float) -> None:
            nonlocal disarm_cycle, disarm_t
            self.drives.disarm()
            self.phase = LoopPhase.DISARMED
            disarm_cycle = cycle
            disarm_t = now - t0
            events.append(SafetyEvent(now - t0, cycle, FaultKind.DISARMED, "none"))

        while self.phase is not LoopPhase.DISARMED:
            self._sleep_until(next_deadline)
            now = clock()
            cpu_start = time.thread_time()
            lateness.append(now - next_deadline)
            if prev_now is not None:
                periods.append(now - prev_now)
            dt = period if prev_now is None else now - prev_now
            prev_now = now
            snap = self.drives.snapshot(now)

            # -- signals ----------------------------------------------------------------
            with self._lock:
                signals, reason = self._signals, self._stop_request
            if signals > handled_signals:
                first = handled_signals == 0
                handled_signals = signals
                if first and self.phase is LoopPhase.RUNNING:
                    event(FaultKind.SIGNAL, now, detail=f"{reason}: controlled stop")
                    begin_stop(now)
                elif first and self.phase is not LoopPhase.ARMING:
                    event(FaultKind.SIGNAL, now, detail=f"{reason}: already stopping")
                else:
                    event(FaultKind.SIGNAL, now, detail=f"{reason}: disarm now")
                    disarm(now)

            # -- safety checks ------------------------------------------------------------
            if self.phase in (LoopPhase.RUNNING, LoopPhase.STOPPING):
                known = len(events)
                fast, slow = self._check(snap, now, event, reported, previous_fb)
                if fast:
                    begin_stop_all()
                elif slow and self.phase is LoopPhase.RUNNING:
                    begin_stop(now)
                elif len(events) > known and self.phase is LoopPhase.STOPPING:
                    # a new fault while stopping: stop all now rather than ramp on
                    event(FaultKind.ESCALATED, now, detail="a new fault during a controlled stop")
                    begin_stop_all()
            fresh_all = bool(np.all(snap.feedback_age_s <= self.can.feedback_timeout_s))
            if fresh_all:
                previous_fb = (now, snap.steer_rad, snap.speed_rad_s)
            if (
                probe_id is not None
                and self.phase in (LoopPhase.RUNNING, LoopPhase.STOPPING)
                and now >= next_probe
            ):
                self.drives.probe_latency(probe_id, self.can.max_feedback_latency_s)
                next_probe = now + self.can.latency_probe_period_s

            # -- phases ----------------------------------------------------------------------
            if self.phase is LoopPhase.ARMING:
                arm_cycles += 1
                ready = self._ready(snap)
                if ready:
                    self.phase = LoopPhase.RUNNING
                    run_start = now
                    self.stack.reset(np.array(snap.steer_rad))
                    last_cmd = WheelCommand(np.array(snap.steer_rad), np.zeros(n))
                elif now - t0 > self.can.arm_timeout_s:
                    missing = self._not_ready_nodes(snap)
                    event(
                        FaultKind.ARM_TIMEOUT,
                        now,
                        missing,
                        f"not in closed loop with fresh feedback after {self.can.arm_timeout_s} s",
                    )
                    disarm(now)
                elif fresh_all:
                    self.drives.send_command(WheelCommand(snap.steer_rad, np.zeros(n)))
                elif probe_id is not None:
                    # no set-point to hold yet: a read feeds every axis's watchdog
                    self.drives.probe_latency(probe_id, self.can.max_feedback_latency_s)

            if self.phase in (LoopPhase.RUNNING, LoopPhase.STOPPING, LoopPhase.STOP_ALL):
                v_meas, residual = self._fit(snap.steer_rad, snap.speed_rad_s)
                jump = sensing.update(now, v_meas, float(np.max(residual)), dt)
                pose = sensing.pose_now
                if jump is not None and FaultKind.POSE_JUMP not in reported:
                    event(
                        FaultKind.POSE_JUMP,
                        now,
                        detail=f"a pose fix {jump.distance_m:.2f} m / "
                        f"{math.degrees(abs(float(jump.innovation[2]))):.1f} deg from the "
                        "estimate",
                    )
                    if self.phase is LoopPhase.RUNNING:
                        begin_stop(now)
                    elif self.phase is LoopPhase.STOPPING:
                        event(FaultKind.ESCALATED, now, detail="a pose jump during a stop")
                        begin_stop_all()
            elif self.phase is LoopPhase.ARMING:
                sensing.update(now, _AT_REST, 0.0, dt)  # at rest: keep the clock, take fixes

            v_cmd = np.zeros(3)
            if self.phase is LoopPhase.RUNNING and run_start is not None:
                t_run = now - run_start
                if duration_s is not None and t_run >= duration_s:
                    event(FaultKind.DURATION_ELAPSED, now, detail=f"{duration_s} s")
                    begin_stop(now)
                else:
                    try:
                        cmd = self.stack.step(t_run, snap.steer_rad, snap.speed_rad_s, sensing)
                        if cmd is not None:
                            steer = np.asarray(cmd[0], dtype=np.float64)
                            speed = np.asarray(cmd[1], dtype=np.float64)
                            if (
                                steer.shape != (n,)
                                or speed.shape != (n,)
                                or not (np.all(np.isfinite(steer)) and np.all(np.isfinite(speed)))
                            ):
                                raise ValueError(f"bad command {cmd!r}")
                    except Exception as exc:
                        event(
                            FaultKind.CONTROLLER_FAULT, now, detail=f"{type(exc).__name__}: {exc}"
                        )
                        begin_stop_all()
                    else:
                        fault = self.stack.fault
                        if cmd is None:
                            failure = self.stack.stats.goal_failure
                            if failure is not None:
                                event(FaultKind.GOAL_UNREACHABLE, now, detail=failure)
                            else:
                                event(FaultKind.MISSION_FINISHED, now)
                            begin_stop(now)
                        elif fault is not None:
                            kind = (
                                FaultKind.STALE_PLAN
                                if fault.startswith("stale plan")
                                else FaultKind.PLANNER_FAULT
                            )
                            event(kind, now, detail=fault)
                            begin_stop(now)
                        else:
                            v_cmd = np.array(self.stack.velocity_planned, dtype=np.float64)
                            last_cmd = WheelCommand(steer, speed)
                            self.drives.send_command(last_cmd)

            if self.phase is LoopPhase.STOPPING:
                # the ramp is a function of time since the stop began, whatever the rate
                # (the set-point holds for the coming period: hence + period)
                elapsed = now - stop_t0 + period
                if stop_zero_sent:
                    disarm(now)
                elif now - stop_t0 >= self.can.stop_timeout_s - 1e-9:
                    event(FaultKind.STOP_TIMEOUT, now, detail=f"{self.can.stop_timeout_s} s")
                    disarm(now)
                else:
                    scale = max(0.0, 1.0 - elapsed / stop_ramp_s) if stop_ramp_s > 0 else 0.0
                    last_cmd = WheelCommand(stop_steer, stop_speed * scale)
                    self.drives.send_command(last_cmd)
                    stop_zero_sent = scale == 0.0
            elif self.phase is LoopPhase.STOP_ALL:
                if stop_all_sent:
                    disarm(now)
                else:
                    last_cmd = WheelCommand(stop_steer, np.zeros(n))
                    self.drives.send_command(last_cmd)
                    stop_all_sent = True

            if trace is not None:
                trace["t_s"].append(now - t0)
                trace["pose"].append(pose.copy())
                trace["v_meas"].append(np.array(v_meas))
                trace["v_cmd"].append(v_cmd)
                trace["phase"].append(self.phase.value)
            if self.cycle_hook is not None:
                cov = sensing.fusion.covariance
                info = CycleInfo(cycle, now - t0, self.phase, snap, pose.copy(), cov, self)
                self.cycle_hook(info)
            if status is not None and self.phase is LoopPhase.RUNNING:
                status.maybe(now - t0, self.stack, pose, works, sum(e.is_fault for e in events))

            end = clock()
            works.append(end - now)
            cpu.append(time.thread_time() - cpu_start)
            cycle += 1
            next_deadline += period
            if end > next_deadline:
                misses += 1
                while end > next_deadline + period:
                    next_deadline += period
                    skipped += 1

        self._confirm_disarm(clock, t0, cycle, events)
        self.stack.close()  # after the disarm: nothing more to plan
        mission: dict[str, Any] = {}
        if self.stack.goals:
            run_s = (now - run_start) if run_start is not None else 0.0
            mission = mission_summary(self.stack, run_s)
            if self.pose_source is not None:
                mission["pose_fixes"] = sensing.counts()
        stats = CycleStats.from_samples(periods, works, lateness, misses, skipped, period, cpu)
        return LoopReport(
            stats=stats,
            events=tuple(events),
            counters=self.drives.counters,
            pose=pose,
            run_time_s=(disarm_t if disarm_t is not None else clock() - t0),
            arm_cycles=arm_cycles,
            stop_cycle=stop_cycle,
            disarm_cycle=disarm_cycle,
            disarm_t_s=disarm_t,
            final_phase=self.phase,
            started_at_s=t0,
            stop_speed_rad_s=stop_speed_max,
            controller=_controller_info(self.stack.flip_manager),
            realtime=realtime,
            trace=None if trace is None else {k: np.array(v) for k, v in trace.items()},
            mission=mission,
        )

    def _prepare(self, sensing: LoopSensing) -> None:
        """Before the drives arm: start the planner (built, prepared, warm), take the pose."""
        sensing.begin(self._clock, self._sleep, self.pose_wait_s)
        warm = PlanRequest(0.0, sensing.pose(0.0), np.zeros(3), self.stack.flip_manager.branches)
        self.stack.prepare(warm if self.stack.goals else None)

    # -- helpers ---------------------------------------------------------------------------
    def _verify_watchdogs(self) -> list[str]:
        """Read every axis's watchdog; return the problems ("node 4: watchdog off", ...)."""
        if self.endpoints is None:
            return ["no endpoint ids of the drives' firmware ([can].endpoints_file)"]
        enable, timeout = self.endpoints[WATCHDOG_ENABLE], self.endpoints[WATCHDOG_TIMEOUT]
        raw = self._read(
            [(axis.node_id, ep.id) for axis in self.can.axes for ep in (enable, timeout)]
        )
        found: dict[str, list[int]] = {}
        for axis in self.can.axes:
            raw_on, raw_t = raw[(axis.node_id, enable.id)], raw[(axis.node_id, timeout.id)]
            problem = watchdog_problem(
                None if raw_on is None else enable.from_raw(raw_on),
                None if raw_t is None else timeout.from_raw(raw_t),
                self.can.drive_watchdog_s,
            )
            if problem:
                found.setdefault(problem, []).append(axis.node_id)
        # one line per problem, with the nodes that have it
        return [
            f"node{'s' if len(nodes) > 1 else ''} {', '.join(map(str, nodes))}: {problem}"
            for problem, nodes in found.items()
        ]

    def _read(self, keys: list[tuple[int, int]]) -> dict[tuple[int, int], int | None]:
        """Read endpoints before arming, all at once, asking up to three times (lost frames).

        Each try waits longer (0.25, 0.5, 1 s): answers return at once, a busy drive (or
        host) gets 1.75 s in all, and silent drives are found in that time, not in one
        wait per read.
        """
        raw: dict[tuple[int, int], int | None] = dict.fromkeys(keys)
        for timeout_s in _READ_TIMEOUTS_S:
            missing = [key for key, value in raw.items() if value is None]
            if not missing:
                break
            raw.update(self.drives.read_endpoints(missing, timeout_s=timeout_s))
        return raw

    def _confirm_disarm(
        self, clock: Clock, t0: float, cycle: int, events: list[SafetyEvent]
    ) -> None:
        """Wait for every axis to report IDLE; send ``Estop`` to those that do not."""
        if self.drives.wait_disarmed(self.can.disarm_confirm_s, poll_s=0.002):
            return
        idle = self.drives.snapshot().axis_state == AxisState.IDLE
        if bool(np.all(idle)):  # confirmed just after the wait
            return
        ids = self.can.node_ids
        nodes = [ids[i] for i in np.flatnonzero(~idle)]
        self.drives.estop(nodes, after_disarm=True)
        events.append(
            SafetyEvent(
                clock() - t0,
                cycle,
                FaultKind.ESTOP,
                REACTIONS[FaultKind.ESTOP],
                tuple(nodes),
                f"not IDLE {self.can.disarm_confirm_s:g} s after the disarm: Estop sent",
            )
        )

    def _sleep_until(self, deadline: float) -> None:
        remaining = deadline - self._clock()
        if remaining > self.settings.spin_s:
            self._sleep(remaining - self.settings.spin_s)
        while self._clock() < deadline:
            pass

    def _ready(self, snap: FeedbackSnapshot) -> bool:
        return bool(
            np.all(snap.axis_state == AxisState.CLOSED_LOOP_CONTROL)
            and np.all(snap.axis_error == 0)
            and np.all(snap.feedback_age_s <= self.can.feedback_timeout_s)
        )

    def _not_ready_nodes(self, snap: FeedbackSnapshot) -> list[int]:
        bad = (
            (snap.axis_state != AxisState.CLOSED_LOOP_CONTROL)
            | (snap.axis_error != 0)
            | ~(snap.feedback_age_s <= self.can.feedback_timeout_s)
        )
        ids = self.can.node_ids
        return [ids[i] for i in np.flatnonzero(bad)]

    def _check(
        self,
        snap: FeedbackSnapshot,
        now: float,
        event: Callable[..., None],
        reported: set[FaultKind],
        previous: tuple[float, FloatArray, FloatArray] | None = None,
    ) -> tuple[bool, bool]:
        """Return (stop all, controlled stop) after recording new faults."""
        errors = self.drives.error_frames_within(self.can.error_window_s, now)
        if (
            errors < self.can.max_error_frames
            and self.drives.consecutive_send_failures < self.can.max_send_failures
            and self._nominal(snap, previous)
        ):
            return False, False  # the common case, in a few numpy calls
        ids = self._node_ids
        fast = slow = False
        bad_state = (snap.axis_error != 0) | (snap.axis_state != AxisState.CLOSED_LOOP_CONTROL)
        if np.any(bad_state):
            fast = True
            if FaultKind.AXIS_ERROR not in reported:
                idx = np.flatnonzero(bad_state)
                detail = ", ".join(
                    f"node {ids[i]} error {int(snap.axis_error[i]):#x} state "
                    f"{int(snap.axis_state[i])}"
                    for i in idx
                )
                event(FaultKind.AXIS_ERROR, now, [ids[i] for i in idx], detail)
        if errors >= self.can.max_error_frames:
            fast = True
            if FaultKind.BUS_ERROR not in reported:
                event(
                    FaultKind.BUS_ERROR,
                    now,
                    detail=f"{errors} error frames within {self.can.error_window_s} s",
                )
        if self.drives.consecutive_send_failures >= self.can.max_send_failures:
            fast = True
            if FaultKind.SEND_FAILURE not in reported:
                event(
                    FaultKind.SEND_FAILURE,
                    now,
                    detail=f"{self.drives.consecutive_send_failures} consecutive failed sends",
                )
        fresh = snap.feedback_age_s <= self.can.feedback_timeout_s
        if not fresh.all():
            slow = True
            if FaultKind.STALE_FEEDBACK not in reported:
                idx = np.flatnonzero(~fresh)
                age = float(np.max(snap.feedback_age_s[idx]))
                event(
                    FaultKind.STALE_FEEDBACK,
                    now,
                    [ids[i] for i in idx],
                    f"encoder estimate {age * 1e3:.1f} ms old",
                    age,
                )
        missing = ~(snap.heartbeat_age_s <= self.can.heartbeat_timeout_s)
        if np.any(missing):
            slow = True
            if FaultKind.MISSING_HEARTBEAT not in reported:
                idx = np.flatnonzero(missing)
                age = float(np.max(snap.heartbeat_age_s[idx]))
                event(
                    FaultKind.MISSING_HEARTBEAT,
                    now,
                    [ids[i] for i in idx],
                    f"heartbeat {age * 1e3:.1f} ms old",
                    age,
                )
        late = self._late_nodes(snap, fresh)
        if late:
            slow = True
            if FaultKind.LATE_FEEDBACK not in reported:
                detail = ", ".join(late.values())
                event(FaultKind.LATE_FEEDBACK, now, list(late), detail)
        odd = self._implausible(snap, now, previous, fresh)
        if odd:
            slow = True
            if FaultKind.IMPLAUSIBLE_FEEDBACK not in reported:
                event(FaultKind.IMPLAUSIBLE_FEEDBACK, now, detail=odd)
        return fast, slow

    @functools.cached_property
    def _node_ids(self) -> tuple[int, ...]:
        """Node id of every axis (``CanSettings.node_ids`` builds a new tuple per call)."""
        return self.can.node_ids

    @functools.cached_property
    def _bounds(self) -> _NominalBounds:
        """The static bounds of :meth:`_nominal` and the steering ranges of the checks."""
        robot, n, m = self.robot, self.robot.n_wheels, 2 * self.robot.n_wheels
        limited = ~robot.unlimited
        steer_low = robot.steer_min_rad - PLAUSIBLE_STEER_SLACK_RAD
        steer_high = robot.steer_max_rad + PLAUSIBLE_STEER_SLACK_RAD
        speed = 2.0 * robot.max_wheel_speed_rad_s + 1.0
        # the shortest gap between two cycles allows the smallest jump (dt >= one period)
        jump = 3.0 * robot.max_steer_rate_rad_s * self.period_s + PLAUSIBLE_STEER_SLACK_RAD
        inf, largest = math.inf, sys.float_info.max  # finite: an infinite angle is odd

        def rows(*parts: tuple[int, float | FloatArray]) -> FloatArray:
            return np.concatenate([np.broadcast_to(value, (k,)) for k, value in parts])

        low = rows(
            (m, -inf),  # feedback ages
            (m, -inf),  # heartbeat ages
            (m, 0.0),  # axis errors
            (m, float(AxisState.CLOSED_LOOP_CONTROL)),  # axis states
            (m, -inf),  # unanswered probes
            (m, -inf),  # late probes
            (n, -speed),  # wheel speeds
            (n, np.where(limited, steer_low, -largest)),  # steering angles
        )
        high = rows(
            (m, self.can.feedback_timeout_s),
            (m, self.can.heartbeat_timeout_s),
            (m, 0.0),
            (m, float(AxisState.CLOSED_LOOP_CONTROL)),
            (m, MISSED_PROBES_TO_FAULT - 1.0),
            (m, LATE_PROBES_TO_FAULT - 1.0),
            (n, speed),
            (n, np.where(limited, steer_high, largest)),
        )
        change = rows((n, jump), (n, robot.max_wheel_speed_rad_s))
        zeros = np.zeros(m, dtype=np.int64)
        return _NominalBounds(low, high, change, zeros, limited, steer_low, steer_high)

    def _nominal(
        self, snap: FeedbackSnapshot, previous: tuple[float, FloatArray, FloatArray] | None
    ) -> bool:
        """Return True when the feedback passes every check of :meth:`_check` by a margin.

        Every checked quantity in one vector against static bounds, each as tight as or
        tighter than its check's (NaN and infinities fail, the change bounds are those of
        the shortest cycle): True means no check can fail, False only that
        :meth:`_check` must look.
        """
        b = self._bounds
        probes: tuple[NDArray[Any], NDArray[Any]] = (b.zeros, b.zeros)
        misses, late = snap.probe_misses, snap.late_probes
        if snap.latency_s is not None and misses is not None and late is not None:
            probes = (misses, late)
        q = np.concatenate(
            (
                snap.feedback_age_s,
                snap.heartbeat_age_s,
                snap.axis_error,
                snap.axis_state,
                *probes,
                snap.speed_rad_s,
                snap.steer_rad,
            ),
            dtype=np.float64,
        )
        if not ((q >= b.low) & (q <= b.high)).all():
            return False
        if previous is None:
            return True
        # the angles and speeds are finite here: their changes raise no invalid-value warning
        change = np.concatenate((snap.steer_rad - previous[1], snap.speed_rad_s - previous[2]))
        return bool((np.abs(change) <= b.change).all())

    def _late_nodes(
        self, snap: FeedbackSnapshot, fresh: NDArray[np.bool_] | None = None
    ) -> dict[int, str]:
        """Return the nodes whose latency probes show late feedback, with the reason.

        ``fresh`` is ``feedback_age_s <= feedback_timeout_s`` when the caller has it.
        """
        if snap.latency_s is None or snap.probe_misses is None or snap.late_probes is None:
            return {}
        ids, out = self._node_ids, {}
        for i in np.flatnonzero(snap.late_probes >= LATE_PROBES_TO_FAULT):
            out[ids[i]] = f"node {ids[i]} round trip {snap.latency_s[i] * 1e3:.1f} ms"
        # an axis whose encoder frames stopped is stale already: its unanswered probes
        # are the same fault, not a new one
        if fresh is None:
            fresh = snap.feedback_age_s <= self.can.feedback_timeout_s
        for i in np.flatnonzero((snap.probe_misses >= MISSED_PROBES_TO_FAULT) & fresh):
            out.setdefault(ids[i], f"node {ids[i]} {int(snap.probe_misses[i])} probes unanswered")
        return out

    def _implausible(
        self,
        snap: FeedbackSnapshot,
        now: float,
        previous: tuple[float, FloatArray, FloatArray] | None,
        fresh: NDArray[np.bool_] | None = None,
    ) -> str:
        """Return what is implausible in the newest feedback ("" when nothing is).

        ``fresh`` is ``feedback_age_s <= feedback_timeout_s`` when the caller has it.
        """
        robot, n, b = self.robot, self.robot.n_wheels, self._bounds
        if fresh is None:
            fresh = snap.feedback_age_s <= self.can.feedback_timeout_s
        steer, speed = snap.steer_rad, snap.speed_rad_s
        w_max = robot.max_wheel_speed_rad_s
        fresh_steer, fresh_speed = fresh[:n], fresh[n:]
        too_fast = fresh_speed & (np.abs(speed) > 2.0 * w_max + 1.0)
        if np.any(too_fast):
            i = int(np.flatnonzero(too_fast)[0])
            return (
                f"wheel {i} speed {speed[i]:.4g} rad/s, twice the limit {w_max:.3g} is the bound"
            )
        outside = (b.limited & fresh_steer) & ((steer < b.steer_low) | (steer > b.steer_high))
        if np.any(outside):
            i = int(np.flatnonzero(outside)[0])
            return f"wheel {i} steering {math.degrees(steer[i]):.1f} deg, far outside its range"
        if previous is None:
            return ""
        t_prev, steer_prev, speed_prev = previous
        dt = max(now - t_prev, self.period_s)
        jump = np.abs(steer - steer_prev) > 3.0 * robot.max_steer_rate_rad_s * dt + (
            PLAUSIBLE_STEER_SLACK_RAD
        )
        jumped = jump & fresh_steer
        if np.any(jumped):
            i = int(np.flatnonzero(jumped)[0])
            return f"wheel {i} steering jumped {math.degrees(steer[i] - steer_prev[i]):.1f} deg"
        leapt = (np.abs(speed - speed_prev) > w_max) & fresh_speed
        if np.any(leapt):
            i = int(np.flatnonzero(leapt)[0])
            return f"wheel {i} speed jumped {speed[i] - speed_prev[i]:.4g} rad/s in one cycle"
        return ""


@dataclass(frozen=True)
class _NominalBounds:
    """Precomputed arrays of :meth:`CanLoop._nominal` and :meth:`CanLoop._implausible`."""

    low: FloatArray
    high: FloatArray
    change: FloatArray  # the largest steering and speed changes from the previous feedback
    zeros: NDArray[np.int64]  # stands in for the probe counters of a snapshot without them
    limited: NDArray[np.bool_]  # wheels with a steering range under 2π
    steer_low: FloatArray  # steering range minus the slack
    steer_high: FloatArray


def _format_mission(m: dict[str, Any]) -> str:
    """Return the mission lines of the report."""

    def ms(key: str) -> str:
        value = m.get(key)
        return "-" if value is None else f"{value * 1e3:.1f} ms"

    line = (
        f"mission: goals {m.get('goals_reached')}/{m.get('n_goals')}"
        f"{' reached' if m.get('reached') else ' NOT reached'}, travel "
        f"{m.get('travel_time_s', math.nan):.1f} s, discontinuities {m.get('discontinuities')}, "
        f"wheel flips {m.get('wheel_flips')}"
    )
    if m.get("goal_failure"):
        line += f", failure: {m['goal_failure']}"
    line += (
        f"\nplanner ({m.get('executor')}): {m.get('plans')} plans, latency p50 "
        f"{ms('planner_latency_p50_s')} p99 {ms('planner_latency_p99_s')}, own time p99 "
        f"{ms('planner_time_p99_s')}, stale plans {m.get('stale_plans')}"
    )
    if "pose_fixes" in m:
        line += "\npose fixes " + ", ".join(f"{k} {v}" for k, v in m["pose_fixes"].items())
    return line


def _controller_info(fm: FlipManager) -> dict[str, Any]:
    """Return the flip manager's counts and state, for the loop's report."""
    return {
        "discontinuities": int(fm.discontinuities),
        "wheel_flips": int(fm.wheel_flips),
        "state": fm.state.name,
    }


# -- one-process simulation ---------------------------------------------------------------------
@dataclass(frozen=True)
class VirtualRun:
    """The outcome of :func:`run_virtual`.

    Attributes
    ----------
    report
        The loop's report.
    true_pose
        The plant's final world pose.
    sim_counters
        The simulated drives' frame counters.
    sim_axis_states
        Final state of every simulated axis.
    """

    report: LoopReport
    true_pose: FloatArray
    sim_counters: Any
    sim_axis_states: dict[int, AxisState]


#: The benchmark's command pattern: forward, sideways left, then back-left (a flip across
#: the δmax half-planes of the paper robot), a turn on the spot and a rest.
BENCH_SEGMENTS = (
    Segment(1.5, 0.3, 0.0, 0.0),
    Segment(1.5, 0.0, 0.3, 0.0),
    Segment(1.5, -0.25, 0.15, 0.0),
    Segment(1.0, 0.0, 0.0, 0.5),
    Segment(0.5, 0.0, 0.0, 0.0),
)


def run_virtual(
    robot: Robot,
    mission: VelocitySource | NavigationStack,
    *,
    can_settings: CanSettings | None = None,
    flip_manager: FlipManager | None = None,
    duration_s: float | None = None,
    loop_settings: LoopSettings = LoopSettings(),
    frame_log: str | Path | None = None,
    seed: int = 0,
    plant_settings: Any = None,
    channel: str | None = None,
    physics: Any = None,
    cycle_hook: Callable[[CycleInfo], None] | None = None,
    drive_watchdog_s: float | str | None = "configured",
    pose_source: PoseSource | None = None,
    initial_pose: Any = None,
    status: Callable[[str], None] | None = None,
) -> VirtualRun:
    """Run the loop against simulated drives on a python-can virtual bus in this process.

    ``mission`` is the navigation stack to run, or a velocity source (then the stack
    follows it with ``flip_manager``, by default a sticky :class:`FlipManager`). The drives
    are set up as on a prepared robot, their watchdogs at ``[can].drive_watchdog_s``
    (``drive_watchdog_s``: another timeout [s], or None = off as ODrive ships them; the loop
    then refuses to arm unless ``loop_settings.allow_no_watchdog``).
    ``physics`` is the drives' plant (e.g. ``SimWorld.physics``), ``pose_source``,
    ``initial_pose`` and ``status`` go to :class:`CanLoop`.
    """
    from mpc4wis.can.sim_drives import SimulatedDrives

    settings = CanSettings.default(robot) if can_settings is None else can_settings
    stack = (
        mission
        if isinstance(mission, NavigationStack)
        else velocity_stack(robot, mission, settings, flip_manager)
    )
    channel = channel or f"mpc4wis-{os.getpid()}-{time.monotonic_ns()}"
    host_bus = open_virtual(channel)
    sim_bus = open_virtual(channel)
    sim = SimulatedDrives(
        sim_bus,
        robot,
        settings,
        physics,
        seed=seed,
        plant_settings=plant_settings,
        own_bus=True,
        watchdog_s=(
            settings.drive_watchdog_s
            if drive_watchdog_s == "configured"
            else (None if drive_watchdog_s is None else float(drive_watchdog_s))
        ),
    )
    drives = DriveBus(host_bus, settings, frame_log=frame_log, own_bus=True)
    try:
        sim.start()
        drives.start()
        loop = CanLoop(
            robot,
            drives,
            stack,
            loop_settings,
            cycle_hook=cycle_hook,
            endpoints=sim.endpoints,
            pose_source=pose_source,
            initial_pose=initial_pose,
            status=status,
        )
        report = loop.run(duration_s)
        time.sleep(2 * settings.encoder_period_s)
        return VirtualRun(report, sim.pose, sim.counters, sim.axis_states())
    finally:
        drives.close()
        sim.close()


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m mpc4wis.can.loop --bench 60``: time the loop against simulated drives."""
    parser = argparse.ArgumentParser(
        prog="python -m mpc4wis.can.loop",
        description="Run the CAN loop against simulated drives on a virtual bus and print "
        "its cycle statistics.",
    )
    parser.add_argument(
        "--bench",
        type=float,
        default=10.0,
        metavar="SECONDS",
        help="run time in seconds (default 10)",
    )
    parser.add_argument("--robot", type=Path, default=None, help="robot TOML (default: paper)")
    parser.add_argument(
        "--rt-priority", type=int, default=None, help="request SCHED_FIFO at this priority"
    )
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    args = parser.parse_args(argv)
    robot, settings = load_robot_file(args.robot)
    result = run_virtual(
        robot,
        ScriptedSource(BENCH_SEGMENTS, repeat=True),
        can_settings=settings,
        duration_s=args.bench,
        loop_settings=LoopSettings(realtime_priority=args.rt_priority),
    )
    if args.json:
        print(json.dumps(result.report.to_dict(), indent=2))
    else:
        print(result.report.format_text())
    return 0 if not result.report.faults else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
