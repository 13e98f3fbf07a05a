"""A steering-limit velocity filter: any body-velocity command in, a smooth one out.

Downstream of a controller that knows nothing of steering limits (a teleop pad, Nav2's
DWB, MPPI or Regulated Pure Pursuit, a script), :class:`VelocityFilter` turns each
command into one the wheels can follow without a discontinuity, or into a deliberate
stop-and-flip: the analogue of a velocity smoother for limited steering. Pure maths (no
I/O): the ROS 2 bridge, the CAN loop and the simulator all use it through
:class:`~mpc4wis.stack.NavigationStack` (``velocity_filter=``).

Per call, with the present command ``v0`` and branch vector ``b``:

1. **Pass.** An input inside the smooth set of ``b`` and within the velocity limits,
   in one convex piece of that set with ``v0`` (so the accelerated ramp from ``v0`` to it
   stays inside too), comes out unchanged.
2. **Track.** Otherwise the MPC tracker follows the input, held over a short horizon,
   inside the smooth set of ``b`` (hard half-space rows): the command is the first step
   of its plan. It slides along the set's boundary instead of crossing it.
3. **Flip.** When staying costs more than a stop, a wheel reposition and the tracking
   on another branch vector, for longer than the advisor's hold time
   (:class:`~mpc4wis.tracker.advisor.FlipAdvisor`), the filter answers that branch
   vector with a velocity inside its smooth set; the flip manager stops, repositions
   the wheels and resumes. The request is repeated until the wheels have switched.
   A slide that leaves the input's direction of travel by more than
   ``max_deviation_deg`` for ``deviation_hold_s`` flips too, whatever the costs: the
   controller upstream checked its own command against the map, not the slide (at
   0.5 m/s a 20° slide drifts 0.03 m sideways in 0.2 s).

Every answer lies in the smooth set of the branch vector it names (checked exactly; a
tracker solution outside by more than its feasibility tolerance is replaced by the safe
deceleration).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from mpc4wis.constraints import check_branches, in_smooth_set, smooth_set
from mpc4wis.errors import ConfigurationError, check_fields, check_flags
from mpc4wis.geometry import FloatArray
from mpc4wis.model import Robot
from mpc4wis.tracker.advisor import FlipAdvisor, FlipAdvisorSettings, best_branches
from mpc4wis.tracker.backends import backend_class, make_tracker
from mpc4wis.tracker.problem import check_velocity
from mpc4wis.tracker.search import Tracker, fallback_horizon
from mpc4wis.tracker.settings import TrackerSettings

__all__ = ["FilteredCommand", "VelocityFilter", "VelocityFilterSettings"]

#: How far outside a piece [m/s] a command may lie and still count as inside it (rounding).
_INSIDE_TOL = 1e-9


@dataclass(frozen=True)
class VelocityFilterSettings:
    """Settings of :class:`VelocityFilter`.

    Parameters
    ----------
    backend
        Tracker backend (``"daqp"``, ``"osqp"`` or ``"casadi"``).
    tracker
        The tracker's problem and search; the default horizon is 10 steps of 0.05 s.
    solver
        The backend's solver options (None: its defaults).
    flip
        When a flip is worth its stop (see :class:`~mpc4wis.tracker.advisor.FlipAdvisor`).
    flips
        Let the filter ask for flips (False: always stay on the present branches and
        slide along the set's boundary).
    request_timeout_s
        A flip request is repeated for at most this long [s] while the wheels switch.
    max_deviation_deg
        The largest angle [deg] between the input's direction of travel and the answer's
        that the filter keeps up for longer than ``deviation_hold_s`` (inputs slower
        than ``deviation_speed_m_s`` aside); beyond it, it flips. None: no bound.
    deviation_hold_s
        How long [s] a larger deviation may last before the flip.
    deviation_speed_m_s
        Inputs slower than this [m/s] have no direction of travel to keep.
    """

    backend: str = "daqp"
    tracker: TrackerSettings = field(default_factory=TrackerSettings)
    solver: Any = None
    flip: FlipAdvisorSettings = field(default_factory=FlipAdvisorSettings)
    flips: bool = True
    request_timeout_s: float = 3.0
    max_deviation_deg: float | None = 20.0
    deviation_hold_s: float = 0.2
    deviation_speed_m_s: float = 0.05

    def __post_init__(self) -> None:
        backend_class(self.backend)  # an unknown name fails here with the known ones
        if not isinstance(self.tracker, TrackerSettings):
            raise ConfigurationError(
                f"tracker: expected TrackerSettings, got {type(self.tracker).__name__}"
            )
        if not isinstance(self.flip, FlipAdvisorSettings):
            raise ConfigurationError(
                f"flip: expected FlipAdvisorSettings, got {type(self.flip).__name__}"
            )
        check_flags(self, ("flips",))
        check_fields(self, positive=("request_timeout_s", "deviation_speed_m_s"))
        check_fields(self, non_negative=("deviation_hold_s",))
        check_fields(self, positive=("max_deviation_deg",), optional=True)


@dataclass(frozen=True)
class FilteredCommand:
    """The filter's answer to one command.

    Attributes
    ----------
    velocity
        (3,) body velocity ``(vx, vy, wz)`` in [m/s, m/s, rad/s], inside the smooth set
        of ``branches``; read-only.
    branches
        The branch vector ``velocity`` belongs to.
    flip
        True when ``branches`` differ from the present ones: stop, reposition, resume.
    passed
        True when the input came out unchanged.
    status
        ``"passed"``, the tracker's status, ``"flip-request"`` or ``"stop"`` (a NaN input).
    solve_time_s
        Wall time of the call in [s].
    """

    velocity: FloatArray
    branches: tuple[int, ...]
    flip: bool
    passed: bool
    status: str
    solve_time_s: float


class VelocityFilter:
    """Keep body-velocity commands inside the smooth set, or flip on purpose.

    Parameters
    ----------
    robot
        The drive.
    settings
        The filter's settings (None: the defaults).

    Attributes
    ----------
    passed, tracked, flips, stops
        Calls whose input passed unchanged, was tracked inside the set, made a new flip
        request, was not a finite velocity (answered with the safe deceleration).
    """

    def __init__(self, robot: Robot, settings: VelocityFilterSettings | None = None) -> None:
        self.robot = robot
        self.settings = VelocityFilterSettings() if settings is None else settings
        if not isinstance(self.settings, VelocityFilterSettings):
            raise ConfigurationError(
                f"settings: expected VelocityFilterSettings, got {type(settings).__name__}"
            )
        s = self.settings
        self.tracker: Tracker = make_tracker(s.backend, robot, s.tracker, s.solver)
        self.advisor = FlipAdvisor(make_tracker(s.backend, robot, s.tracker, s.solver), s.flip)
        self._v_max = np.asarray(robot.max_body_velocity, dtype=np.float64)
        self._prepared = False
        self.reset()

    def reset(self) -> None:
        """Forget the tracker's warm starts, a pending flip request and the counters."""
        self.tracker.reset()
        self.advisor.reset()
        self._request: tuple[tuple[int, ...], float] | None = None
        self._last_t_s: float | None = None
        self._deviating_since: float | None = None
        self.passed = 0
        self.tracked = 0
        self.flips = 0
        self.stops = 0

    def prepare(self) -> int:
        """Build the tracker pieces of every branch vector now (before a real-time loop).

        Returns the number of branch vectors prepared (2^N, or 0 for more than 8 wheels,
        whose pieces are then found on first use).
        """
        if self._prepared or self.robot.n_wheels > 8:
            return 0
        count = self.tracker.prepare()
        if self.settings.flips:
            self.advisor.tracker.prepare()
        self._prepared = True
        return count

    # -- the filter ---------------------------------------------------------------------
    def filter(
        self, t_s: float, v_in: ArrayLike, v0: ArrayLike, branches: ArrayLike
    ) -> FilteredCommand:
        """Return the command to send for the input ``v_in``.

        Parameters
        ----------
        t_s
            Present time in [s] (non-decreasing).
        v_in
            (3,) the upstream controller's body velocity; NaN or infinite means stop.
        v0
            (3,) the present command (the flip manager's commanded velocity).
        branches
            (N,) the present branch vector, +1 forward / -1 reversed per wheel.

        Returns
        -------
        FilteredCommand
        """
        start = time.perf_counter()
        present = check_branches(self.robot, branches)
        v0_ = check_velocity(v0, "v0")
        raw = np.asarray(v_in, dtype=np.float64)
        if raw.shape != (3,):
            raise ConfigurationError(f"v_in: expected (vx, vy, wz), got shape {raw.shape}")
        step = self._shift(t_s)
        self._expire_request(t_s, present)
        if not np.all(np.isfinite(raw)):
            self._deviating_since = None
            self.stops += 1
            v = self._rest_step(v0_, present)
            return self._answer(v, present, present, False, "stop", start)
        if self._request is not None:
            return self._flip(t_s, self._request[0], raw, present, start)
        if self._passes(raw, v0_, present):
            self.passed += 1
            return self._answer(raw, present, present, True, "passed", start)
        sol = self.tracker.solve(v0_, raw, present, shift_steps=step)
        if self.settings.flips:
            advice = self.advisor.advise(t_s, sol, raw, present, v0_)
            if advice.request is not None:
                wanted = tuple(int(b) for b in advice.request)
                self._request = (wanted, t_s)
                self.flips += 1
                return self._flip(t_s, wanted, raw, present, start)
        v = sol.command
        if self.settings.flips and self._deviates_too_long(t_s, raw, v):
            f = self.settings.flip
            found = best_branches(
                self.advisor.tracker, raw, present, f.candidates, f.mixed_penalty
            )
            if found is not None and found.branches != present:
                self._request = (found.branches, t_s)
                self._deviating_since = None
                self.flips += 1
                return self._flip(t_s, found.branches, raw, present, start)
        self.tracked += 1
        if not self._inside(v, present):
            v = self._rest_step(v0_, present)
        return self._answer(v, present, present, False, sol.status, start)

    def _deviates_too_long(self, t_s: float, v_in: FloatArray, v: FloatArray) -> bool:
        """Return True once the answer has left the input's direction for the hold time."""
        limit = self.settings.max_deviation_deg
        speed_in = math.hypot(float(v_in[0]), float(v_in[1]))
        if limit is None or speed_in < self.settings.deviation_speed_m_s:
            self._deviating_since = None
            return False
        speed = math.hypot(float(v[0]), float(v[1]))
        cos = float(v_in[0] * v[0] + v_in[1] * v[1]) / max(speed_in * speed, 1e-12)
        deviating = speed < 1e-6 or cos < math.cos(math.radians(limit))
        if not deviating:
            self._deviating_since = None
            return False
        if self._deviating_since is None:
            self._deviating_since = t_s
        return t_s - self._deviating_since >= self.settings.deviation_hold_s - 1e-12

    def _shift(self, t_s: float) -> int:
        """Return the horizon steps since the previous call (at least 1)."""
        if not math.isfinite(t_s):
            raise ConfigurationError(f"t_s: must be finite, got {t_s!r}")
        dt = self.settings.tracker.problem.dt_s
        last, self._last_t_s = self._last_t_s, t_s
        if last is None:
            return 1
        return max(1, round((t_s - last) / dt))

    def _expire_request(self, t_s: float, present: tuple[int, ...]) -> None:
        """Forget a flip request once the wheels have switched or it timed out."""
        if self._request is None:
            return
        wanted, since = self._request
        if wanted == present or t_s - since > self.settings.request_timeout_s:
            self._request = None

    def _passes(self, v: FloatArray, v0: FloatArray, present: tuple[int, ...]) -> bool:
        """Return True when ``v`` may be sent unchanged (see the module notes)."""
        if np.any(np.abs(v) > self._v_max + _INSIDE_TOL):
            return False
        for piece in smooth_set(self.robot, present):
            if piece.contains(v, -_INSIDE_TOL) and piece.contains(v0, -_INSIDE_TOL):
                return True
        return False

    def _inside(self, v: FloatArray, branches: tuple[int, ...]) -> bool:
        """Return True when ``v`` lies in the smooth set of ``branches`` (rounding allowed)."""
        return bool(in_smooth_set(self.robot, v, branches, margin=-_INSIDE_TOL))

    def _rest_step(self, v0: FloatArray, present: tuple[int, ...]) -> FloatArray:
        """Return the first step of the safe deceleration (inside the set when ``v0`` is)."""
        p = self.settings.tracker.problem
        v = fallback_horizon(self.robot, v0, p.horizon, p.dt_s)[0]
        return v if self._inside(v, present) else np.zeros(3)

    def _flip(
        self,
        t_s: float,
        wanted: tuple[int, ...],
        reference: FloatArray,
        present: tuple[int, ...],
        start: float,
    ) -> FilteredCommand:
        """Ask for ``wanted`` with a velocity those branches realise (the input if they do)."""
        if self._inside(reference, wanted) and np.all(
            np.abs(reference) <= self._v_max + _INSIDE_TOL
        ):
            v = reference
        else:
            pricing = self.advisor.tracker
            sol = pricing.solve(
                np.zeros(3), reference, wanted, linearisation=None, update_state=False
            )
            v = sol.horizon[-1]
            if not self._inside(v, wanted):
                v = np.zeros(3)
        return self._answer(v, wanted, present, False, "flip-request", start)

    def _answer(
        self,
        v: FloatArray,
        branches: tuple[int, ...],
        present: tuple[int, ...],
        passed: bool,
        status: str,
        start: float,
    ) -> FilteredCommand:
        out = np.array(v, dtype=np.float64)
        out.flags.writeable = False
        return FilteredCommand(
            velocity=out,
            branches=branches,
            flip=branches != present,
            passed=passed,
            status=status,
            solve_time_s=time.perf_counter() - start,
        )

    def stats(self) -> dict[str, int]:
        """Return the counters."""
        return {
            "passed": self.passed,
            "tracked": self.tracked,
            "flips": self.flips,
            "stops": self.stops,
        }
