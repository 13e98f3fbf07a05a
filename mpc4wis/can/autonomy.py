"""What the CAN loop adds for a goal mission: the fused pose, the operator's line, the report.

* :class:`LoopSensing` is the stack's :class:`~mpc4wis.stack.Sensing` on the robot: wheel
  odometry (the least-squares forward kinematics of the measured wheels, its residual
  widening the odometry's uncertainty) fused by :class:`~mpc4wis.pose.OdometryFusion` with
  an external :class:`~mpc4wis.pose.PoseSource` (the simulator's localisation, a UDP
  stream, ROS 2's ``/amcl_pose``) at that source's own rate and latency. Without a source
  it is dead reckoning from the start pose.
* :class:`StatusLine` writes one line a second for the operator.
* :func:`mission_summary` is the run's summary with the fields of ``mpc4wis simulate
  --json`` that the loop itself knows.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from mpc4wis.errors import BusFaultError, ConfigurationError
from mpc4wis.geometry import FloatArray
from mpc4wis.pose import FixOutcome, FixResult, FusionSettings, OdometryFusion, PoseSource
from mpc4wis.stack import NavigationStack

__all__ = ["LoopSensing", "StatusLine", "mission_summary"]

#: How often the loop polls the pose source while it waits for a first fix [s].
_FIRST_FIX_POLL_S = 0.01


class LoopSensing:
    """The robot's pose estimate and odometry, as the stack's ``Sensing`` (set every cycle).

    Parameters
    ----------
    source
        The external pose source, or None (dead reckoning).
    fusion
        The fusion's settings (None: defaults; used only with a source).
    initial_pose
        The start pose ``(x, y, yaw)`` in [m, m, rad] without a source (default the origin);
        with one, the first fix is the start.
    """

    def __init__(
        self,
        source: PoseSource | None = None,
        fusion: FusionSettings | None = None,
        initial_pose: ArrayLike | None = None,
    ) -> None:
        self.source = source
        # without a source the fusion only dead-reckons (its float step is ~10x numpy's)
        self.fusion = OdometryFusion(fusion)
        start = np.zeros(3) if initial_pose is None else np.asarray(initial_pose, dtype=float)
        if start.shape != (3,) or not np.all(np.isfinite(start)):
            raise ConfigurationError(
                f"initial_pose: expected a finite (x, y, yaw), got {np.asarray(initial_pose)!r}"
            )
        self.pose_now = start.copy()
        self.velocity_now = np.zeros(3)
        self.jumps: list[FixResult] = []

    def begin(
        self,
        clock: Callable[[], float],
        sleep: Callable[[float], None],
        wait_s: float,
    ) -> None:
        """Take the start pose: the first fix of the source (waiting up to ``wait_s``).

        Raises
        ------
        BusFaultError
            No fix arrived in time (the robot does not arm without knowing where it is).
        """
        if self.source is None:
            self.fusion.reset(self.pose_now, clock())
            return
        deadline = clock() + wait_s
        while True:
            now = clock()
            fixes = self.source.poll(now)
            if fixes:
                self.fusion.reseed(fixes[-1])
                self.fusion.predict(now, np.zeros(3))
                self.pose_now = self.fusion.pose
                return
            if now >= deadline:
                raise BusFaultError(
                    f"refusing to arm: no pose from the pose source within {wait_s:g} s; "
                    "check that the localisation runs (or drive without a pose source)"
                )
            sleep(_FIRST_FIX_POLL_S)

    def update(
        self, now_s: float, velocity: FloatArray, residual_m_s: float, dt_s: float
    ) -> FixResult | None:
        """Integrate one cycle's odometry and take the fixes that arrived.

        Returns the first rejected jump of the cycle (the loop stops the robot), or None.
        """
        self.velocity_now = velocity
        if not self.fusion.initialised:  # begin() was not called: start where we are
            self.fusion.reset(self.pose_now, now_s - dt_s)
        self.fusion.predict(now_s, velocity, residual_m_s)
        if self.source is None:
            self.pose_now = self.fusion.pose
            return None
        jump: FixResult | None = None
        for fix in self.source.poll(now_s):
            result = self.fusion.correct(fix)
            if result.outcome is FixOutcome.JUMP and jump is None:
                jump = result
                self.jumps.append(result)
        self.pose_now = self.fusion.pose
        return jump

    def pose(self, t_s: float) -> FloatArray:
        """Return the fused pose estimate (copied)."""
        return self.pose_now.copy()

    def velocity(self, t_s: float) -> FloatArray:
        """Return the measured body velocity (copied)."""
        return self.velocity_now.copy()

    def counts(self) -> dict[str, Any]:
        """Return the fusion's fix counters (empty without a source)."""
        return {} if self.source is None else dict(self.fusion.counts)


def _pct(values: Sequence[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if len(values) else None


class StatusLine:
    """One line a second for the operator: goal, distance to go, loop and planner p99.

    Parameters
    ----------
    write
        Where a line goes (e.g. ``print`` to stderr).
    period_s
        Time between two lines in [s].
    """

    def __init__(self, write: Callable[[str], None], period_s: float = 1.0) -> None:
        self.write = write
        self.period_s = period_s
        self._next_s: float | None = None
        self._works_seen = 0
        self._latencies_seen = 0

    def maybe(
        self,
        t_s: float,
        stack: NavigationStack,
        pose: FloatArray,
        works_s: Sequence[float],
        faults: int,
    ) -> None:
        """Write a line when one is due at loop time ``t_s`` [s]."""
        if self._next_s is None:
            self._next_s = t_s + self.period_s
            return
        if t_s < self._next_s:
            return
        # past t_s, however late this call: one line, never two in a row after a stall
        self._next_s += self.period_s * (math.floor((t_s - self._next_s) / self.period_s) + 1)
        recent = works_s[self._works_seen :]
        self._works_seen = len(works_s)
        lat = stack.plan_latencies_s[self._latencies_seen :]
        self._latencies_seen = len(stack.plan_latencies_s)
        parts = [f"t {t_s:6.1f} s"]
        goal = stack.goal
        if stack.goals:
            where = f"goal {min(stack.goal_index + 1, len(stack.goals))}/{len(stack.goals)}"
            if goal is not None:
                where += f" {math.hypot(goal.x_m - pose[0], goal.y_m - pose[1]):.2f} m to go"
            parts.append(where)
        loop_p99 = _pct(recent, 99)
        parts.append("loop p99 " + ("-" if loop_p99 is None else f"{loop_p99 * 1e3:.2f} ms"))
        if stack.goals:
            plan_p99 = _pct(lat, 99)
            parts.append(
                "planner p99 " + ("-" if plan_p99 is None else f"{plan_p99 * 1e3:.1f} ms")
            )
            parts.append(f"stale plans {stack.stale_plans}")
        parts.append(f"faults {faults}")
        self.write("robot: " + " | ".join(parts))


def mission_summary(stack: NavigationStack, run_time_s: float) -> dict[str, Any]:
    """Return the mission's summary (the ``simulate --json`` fields the loop knows).

    ``collisions``, ``min_clearance_m`` and ``scrub_m`` need the true world: with
    simulated drives the world adds them.
    """
    fm = stack.flip_manager
    summary = stack.summary()
    stats = summary.stats
    n_goals = len(stack.goals)
    reached = bool(n_goals) and stack.goal_index >= n_goals and stats.goal_failure is None
    lat = stack.plan_latencies_s
    own = stats.planner_times_s
    travel = stats.finished_at_s if stats.finished_at_s is not None else run_time_s
    return {
        "reached": reached,
        "goals_reached": int(stack.goal_index),
        "n_goals": n_goals,
        "discontinuities": int(fm.discontinuities),
        "wheel_flips": int(fm.wheel_flips),
        "drive_reversals": int(fm.drive_reversals),
        "travel_time_s": float(travel),
        "goal_failure": stats.goal_failure,
        "executor": None if stack.executor is None else stack.executor.name,
        "planner_latency_p50_s": _pct(lat, 50),
        "planner_latency_p99_s": _pct(lat, 99),
        "planner_time_p50_s": _pct(own, 50),
        "planner_time_p99_s": _pct(own, 99),
        "plans": len(lat) if lat else len(own),
        "stale_plans": int(stack.stale_plans),
        "stale_time_s": float(stack.stale_time_s),
        "planner_failures": int(stats.planner_failures),
        "recoveries": list(summary.recoveries),
        "guard_stops": int(summary.guard_stops),
        "planner_fault": stack.fault,
    }
