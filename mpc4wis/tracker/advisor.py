"""The flip advisor: when a flip (stop, re-orient the wheels, resume) is worth its time.

A flip is the one way out of a smooth set. :func:`best_branches` prices the other branch
vectors by the tracker's cost of the reference from rest; :class:`FlipAdvisor` asks for a
flip only when staying has cost more than flipping (the alternative's cost plus the stop
and reposition time, weighted) for longer than a hold time, and not again within a
refractory time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc4wis.constraints import in_smooth_set
from mpc4wis.errors import ConfigurationError, check_fields
from mpc4wis.geometry import FloatArray
from mpc4wis.model import (
    Robot,
    branches_from_wheel_state,
    contact_velocities,
    count_flips,
    inverse_kinematics,
)
from mpc4wis.tracker.problem import check_horizon
from mpc4wis.tracker.search import Tracker, TrackerSolution

__all__ = [
    "BranchCandidate",
    "FlipAdvice",
    "FlipAdvisor",
    "FlipAdvisorSettings",
    "best_branches",
    "candidate_branches",
    "request_command",
]


@dataclass(frozen=True)
class BranchCandidate:
    """A branch vector priced by the tracker.

    Attributes
    ----------
    branches
        The branch vector (+1 forward / -1 reversed per wheel).
    cost
        Tracking cost J of the reference from rest on these branches (a flip means a stop).
    solution
        The tracker's solution of that evaluation.
    """

    branches: tuple[int, ...]
    cost: float
    solution: TrackerSolution


def candidate_branches(
    robot: Robot,
    reference: ArrayLike,
    present: ArrayLike,
    mode: str = "ik",
    min_speed_m_s: float = 1e-3,
) -> list[tuple[int, ...]]:
    """Return the branch vectors worth pricing, without the present one.

    Parameters
    ----------
    robot
        The drive.
    reference
        (N, 3) reference velocities.
    present
        The present branch vector.
    mode
        ``"ik"``: the all-forward and all-reversed vectors and those of the basic inverse
        kinematics (eq. 5) of the reference samples (a wheel at rest keeps its present
        branch). ``"all"``: all 2^N.
    min_speed_m_s
        Reference samples slower than this (at every wheel) give no candidate.
    """
    present_t = tuple(int(b) for b in np.asarray(present).reshape(-1))
    if len(present_t) != robot.n_wheels:
        raise ConfigurationError(
            f"present: expected {robot.n_wheels} branches, got {len(present_t)}"
        )
    if mode == "all":
        n = robot.n_wheels
        if n > 12:
            raise ConfigurationError(
                f"mode: 'all' would price 2^{n} branch vectors; use mode='ik' for {n} wheels"
            )
        grid = 1 - 2 * ((np.arange(2**n)[:, None] >> np.arange(n)) & 1)
        return [tuple(int(b) for b in row) for row in grid if tuple(row) != present_t]
    if mode != "ik":
        raise ConfigurationError(f"mode: unknown candidate mode {mode!r}; choose 'ik' or 'all'")
    ref = np.asarray(reference, dtype=np.float64).reshape(-1, 3)
    cmd = inverse_kinematics(robot, ref, "basic")
    rim = np.abs(cmd.speed_rad_s) * robot.wheel_radius_m
    seen: dict[tuple[int, ...], None] = {}
    if np.any(rim >= min_speed_m_s):
        # the uniform vectors too: their sets are the largest for translation
        for uniform in ((1,) * robot.n_wheels, (-1,) * robot.n_wheels):
            if uniform != present_t:
                seen.setdefault(uniform)
    for k in range(ref.shape[0]):
        speed = np.where(rim[k] >= min_speed_m_s, cmd.speed_rad_s[k], 0.0)
        if not np.any(speed):
            continue
        br = tuple(int(b) for b in branches_from_wheel_state(speed, previous=present_t))
        if br != present_t:
            seen.setdefault(br)
    return list(seen)


def best_branches(
    tracker: Tracker,
    reference: ArrayLike,
    present: ArrayLike,
    mode: str = "ik",
    mixed_penalty: float = 0.0,
    extra_cost: Callable[[tuple[int, ...], TrackerSolution], float] | None = None,
) -> BranchCandidate | None:
    """Return the best alternative branch vector for tracking ``reference``, or None.

    Each candidate (:func:`candidate_branches`) is priced by the tracker from zero velocity
    (a flip means a stop) without touching the tracker's state; the lowest cost wins.

    Parameters
    ----------
    tracker
        The tracker used for pricing (its settings set horizon and weights).
    reference
        (N, 3) or (3,) reference.
    present
        The present branch vector (never returned).
    mode
        Candidate generation, see :func:`candidate_branches`.
    mixed_penalty
        Rank a mixed vector (wheels on different branches) as if it cost this fraction
        more: its smooth set suits the turn of the horizon but is small for the
        translation that follows (the returned cost is the true one).
    extra_cost
        ``extra_cost(branches, solution)`` is added to a candidate's rank (e.g. the price of
        the wheels it flips); the returned cost is the tracker's alone.
    """
    robot = tracker.robot
    ref = check_horizon(reference, tracker.problem.horizon, "reference")
    best: BranchCandidate | None = None
    best_rank = math.inf
    zero = np.zeros(3)
    for br in candidate_branches(robot, ref, present, mode):
        sol = tracker.solve(zero, ref, br, linearisation=ref, update_state=False)
        if sol.fallback:
            continue
        rank = sol.cost * (1.0 + (mixed_penalty if len(set(br)) > 1 else 0.0))
        if extra_cost is not None:
            rank += extra_cost(br, sol)
        if rank < best_rank:
            best, best_rank = BranchCandidate(br, sol.cost, sol), rank
    return best


def request_command(
    robot: Robot, reference: ArrayLike, wanted: tuple[int, ...], solution: TrackerSolution
) -> FloatArray:
    """Return the command that asks the motion controller for the branches ``wanted``.

    A command on the far side of the present set: the reference's first sample if
    ``wanted`` realises it, else the end of the plan priced on ``wanted`` (inside its set).
    """
    first = np.asarray(reference, dtype=np.float64).reshape(-1, 3)[0]
    if in_smooth_set(robot, first, wanted):
        return first.copy()
    return np.array(solution.horizon[-1], dtype=np.float64)


@dataclass(frozen=True)
class FlipAdvisorSettings:
    """When a flip is worth it.

    Attributes
    ----------
    stop_time_s
        Time to come to rest before a flip in [s].
    reposition_time_s
        Time the wheels need to turn round in [s] (π / ``max_steer_rate_rad_s`` is the
        worst case).
    weight
        Weight of the lost time (1 = at face value).
    amortisation_time_s
        Time over which a flip's lost time is spread in [s]: a flip pays when staying's
        extra cost per horizon, kept up for this long, outweighs standing still for
        ``stop_time_s + reposition_time_s``.
    hold_time_s
        Staying must cost more than flipping for this long before a flip is requested
        (no thrashing on a transient).
    refractory_time_s
        No new request while moving within this time after a request (no thrashing back).
    min_gain, min_gain_abs
        Staying must cost more than ``flip_cost·(1 + min_gain) + min_gain_abs``: a flip for
        a negligible gain only adds wheel flips.
    mixed_penalty
        Alternatives with wheels on different branches rank this fraction worse (see
        :func:`best_branches`).
    wheel_flip_time_s
        Time [s] charged per wheel a switch re-orients (a flip, counted as the motion
        controller counts it; a wheel whose drive only reverses is free): on top of the
        stop and the reposition, so that a switch that turns few wheels is preferred and
        a switch at rest for a small gain is not made (at rest a flip costs no stop, but
        each flip still turns a wheel round under the robot).
    rest_speed_m_s
        At rest (every wheel's contact speed of the present velocity below this [m/s],
        as the motion controller's ``moving_speed_m_s``) a flip needs no stop: its
        penalty is the reposition time alone and no hold time applies.
    candidates
        Candidate generation of :func:`best_branches` (``"ik"`` or ``"all"``).
    """

    stop_time_s: float = 0.5
    reposition_time_s: float = 1.0
    weight: float = 1.0
    amortisation_time_s: float = 5.0
    hold_time_s: float = 0.6
    refractory_time_s: float = 3.0
    min_gain: float = 0.1
    mixed_penalty: float = 0.3
    min_gain_abs: float = 0.02
    wheel_flip_time_s: float = 1.0
    rest_speed_m_s: float = 0.05
    candidates: str = "ik"

    def __post_init__(self) -> None:
        check_fields(
            self,
            non_negative=(
                "stop_time_s",
                "reposition_time_s",
                "weight",
                "hold_time_s",
                "rest_speed_m_s",
                "min_gain",
                "min_gain_abs",
                "mixed_penalty",
                "wheel_flip_time_s",
            ),
        )
        if not (math.isfinite(self.amortisation_time_s) and self.amortisation_time_s > 0):
            raise ConfigurationError(
                "amortisation_time_s: must be a positive finite time, got "
                f"{self.amortisation_time_s!r}"
            )
        if not (math.isfinite(self.refractory_time_s) and self.refractory_time_s >= 0):
            raise ConfigurationError(
                f"refractory_time_s: must be a finite number >= 0, got {self.refractory_time_s!r}"
            )
        if self.candidates not in ("ik", "all"):
            raise ConfigurationError(
                f"candidates: unknown mode {self.candidates!r}; choose 'ik' or 'all'"
            )


@dataclass(frozen=True)
class FlipAdvice:
    """The advisor's verdict for one planning cycle.

    Attributes
    ----------
    request
        The branch vector to switch to, or None to stay.
    stay_cost
        Cost of staying (the tracker's cost on the present branches).
    flip_cost
        Cost of the best alternative including the flip penalty (inf when none).
    alternative
        The best alternative, or None.
    losing_since_s
        Since when staying has cost more than flipping, or None.
    """

    request: NDArray[np.int8] | None
    stay_cost: float
    flip_cost: float
    alternative: BranchCandidate | None = field(default=None, repr=False)
    losing_since_s: float | None = None


class FlipAdvisor:
    """Decides when the tracker should ask the motion controller for a flip.

    Parameters
    ----------
    tracker
        A tracker used to price alternatives (its state is not touched).
    settings
        The decision settings.

    Notes
    -----
    Call :meth:`advise` once per planning cycle with the tracker's solution on the present
    branches. All costs are over one horizon ``T_h``. Staying costs ``J_stay``; the best
    alternative B costs ``J_B`` from rest (a flip means a stop). Kept up for
    ``amortisation_time_s`` (``T_a``), staying loses ``(J_stay - J_B)·T_a/T_h``; the flip
    loses the stop and reposition time ``T_f``, i.e. standing still while the reference
    moves: ``J_still·T_f/T_h`` with ``J_still = Σ_k r_k^T Q_k r_k``. So a flip to B is
    requested when

    ``J_stay > J_B + penalty``,  ``penalty = weight · J_still · T_f / T_a``

    has held continuously for ``hold_time_s`` (no thrashing on a transient, no clinging to
    a branch that makes the robot crawl), and never within ``refractory_time_s`` of the
    previous request. At rest a flip costs no stop: ``T_f`` is the reposition time alone
    and the request comes at once.
    """

    def __init__(self, tracker: Tracker, settings: FlipAdvisorSettings | None = None) -> None:
        self.tracker = tracker
        self.settings = settings if settings is not None else FlipAdvisorSettings()
        self.requests = 0
        self._losing_since: float | None = None
        self._last_request_t: float | None = None

    def reset(self) -> None:
        """Forget the timers and the request count."""
        self.requests = 0
        self._losing_since = None
        self._last_request_t = None

    def penalty(self, reference: ArrayLike, at_rest: bool = False, flips: int = 0) -> float:
        """Return the cost of the time a switch loses, for this reference.

        ``flips``: the wheels it re-orients, each charged ``wheel_flip_time_s``.
        """
        s = self.settings
        ref = check_horizon(reference, self.tracker.problem.horizon, "reference")
        still = float(np.sum(self.tracker.layout.step_weights * ref * ref))
        lost_s = s.reposition_time_s + (0.0 if at_rest else s.stop_time_s)
        lost_s += flips * s.wheel_flip_time_s
        return s.weight * still * lost_s / s.amortisation_time_s

    def flips(
        self,
        reference: ArrayLike,
        branches: ArrayLike,
        wanted: tuple[int, ...],
        solution: TrackerSolution,
        steer_rad: ArrayLike | None,
    ) -> int:
        """Return how many wheels a switch to ``wanted`` re-orients.

        Counted on the command that asks for it (:func:`request_command`) from the present
        angles ``steer_rad``; without them nothing is known of the swings and 0 is returned
        (a switch is priced by its stop and reposition alone).
        """
        if steer_rad is None:
            return 0
        v = request_command(self.tracker.robot, reference, wanted, solution)
        return count_flips(self.tracker.robot, v, branches, wanted, steer_rad)

    def at_rest(self, v0: ArrayLike | None) -> bool:
        """Return True when every wheel's contact speed of ``v0`` is below the rest speed."""
        if v0 is None:
            return False
        u = contact_velocities(self.tracker.robot, np.asarray(v0, dtype=np.float64))
        return bool(np.max(np.hypot(u[..., 0], u[..., 1])) < self.settings.rest_speed_m_s)

    def advise(
        self,
        t_s: float,
        stay: TrackerSolution,
        reference: ArrayLike,
        branches: ArrayLike,
        v0: ArrayLike | None = None,
        steer_rad: ArrayLike | None = None,
    ) -> FlipAdvice:
        """Return whether to flip now.

        Parameters
        ----------
        t_s
            Present time in [s].
        stay
            The tracker's solution on the present branches for this cycle.
        reference
            The reference it tracked.
        branches
            The present branch vector.
        v0
            The present velocity (for the rest test); None counts as moving.
        steer_rad
            The present steering angles [rad], to count the wheels a switch flips (see
            :meth:`flips`); None: no wheel is charged ``wheel_flip_time_s``.
        """
        s = self.settings
        rest = self.at_rest(v0)
        in_refractory = (
            not rest
            and self._last_request_t is not None
            and t_s - self._last_request_t < s.refractory_time_s
        )
        if in_refractory:
            self._losing_since = None
            return FlipAdvice(None, stay.cost, math.inf)
        penalty = self.penalty(reference, rest)
        if not stay.cost > penalty * (1.0 + s.min_gain) + s.min_gain_abs:
            # no alternative can pay (its cost from rest is >= 0): skip the pricing
            self._losing_since = None
            return FlipAdvice(None, stay.cost, math.inf)
        counted: dict[tuple[int, ...], float] = {}

        def price(wanted: tuple[int, ...], sol: TrackerSolution) -> float:
            # the extra lost time of the wheels it flips (the winner's is not counted twice)
            if wanted not in counted:
                n = self.flips(reference, branches, wanted, sol, steer_rad)
                counted[wanted] = self.penalty(reference, rest, n) - penalty
            return counted[wanted]

        alternative = best_branches(
            self.tracker, reference, branches, s.candidates, s.mixed_penalty, price
        )
        if alternative is None:
            self._losing_since = None
            return FlipAdvice(None, stay.cost, math.inf)
        flip_cost = alternative.cost + penalty + price(alternative.branches, alternative.solution)
        if not stay.cost > flip_cost * (1.0 + s.min_gain) + s.min_gain_abs:
            self._losing_since = None
            return FlipAdvice(None, stay.cost, flip_cost, alternative)
        if self._losing_since is None:
            self._losing_since = t_s
        since = self._losing_since
        if rest or t_s - since >= s.hold_time_s - 1e-12:
            self.requests += 1
            self._last_request_t = t_s
            self._losing_since = None
            request = np.array(alternative.branches, dtype=np.int8)
            return FlipAdvice(request, stay.cost, flip_cost, alternative, since)
        return FlipAdvice(None, stay.cost, flip_cost, alternative, since)
