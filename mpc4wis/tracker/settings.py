"""Settings of the tracker, in two parts: the problem it solves and how it searches.

:class:`ProblemSettings` defines the QP of one piece (horizon, weights, margins, which
rows); :class:`SearchSettings` how a tick searches the pieces (pruning, steering passes,
tolerances, the time budget). The solver options belong to each backend
(:mod:`mpc4wis.tracker.backends`). :class:`TrackerSettings` holds the two parts, and
:meth:`TrackerSettings.of` / :meth:`TrackerSettings.replace` take the fields of either by
name::

    TrackerSettings.of(horizon=20, time_budget_s=1e-3)
    settings.replace(steer_passes=1)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mpc4wis.errors import ConfigurationError, check_fields, check_flags, check_integer

__all__ = ["ProblemSettings", "SearchSettings", "TrackerSettings"]


def _positive_triple(value: tuple[float, float, float], name: str, strict: bool) -> None:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ConfigurationError(
            f"{name}: expected three finite numbers (vx, vy, wz), got {value}"
        )
    if np.any(arr < 0) or (strict and np.any(arr <= 0)):
        kind = "positive" if strict else "non-negative"
        raise ConfigurationError(f"{name}: every weight must be {kind}, got {list(value)}")


@dataclass(frozen=True)
class ProblemSettings:
    """The tracker QP of one piece (see :mod:`mpc4wis.tracker.problem`).

    Attributes
    ----------
    horizon
        Number of steps N of the horizon.
    dt_s
        Step length of the horizon in [s].
    tracking_weight
        Diagonal of Q per axis (vx, vy, wz) in [1/(m/s)², 1/(m/s)², 1/(rad/s)²].
    smoothness_weight
        Diagonal of R on ``Δv`` per step.
    terminal_weight
        Diagonal of the extra terminal weight Q_f on the last step.
    margin_m_s
        Depth ``A v_k >= margin`` asked of each unit row of the smooth-set piece (capped by
        the depth of ``v_0``, see :mod:`mpc4wis.tracker.problem`).
    margin_ramp_m_s
        Below this reference speed the margin fades linearly to 0 (a stop is allowed).
    wheel_polygon_sides
        Sides of the polygon inscribed in the wheel-speed disc (even, >= 4), or 0 for no
        wheel-speed rows.
    steer_rate_linearisation
        Add the linearised steering-rate rows.
    steer_singular_speed_m_s
        Contact speed below which a wheel's steering row is skipped (singular line).
    """

    horizon: int = 10
    dt_s: float = 0.05
    tracking_weight: tuple[float, float, float] = (1.0, 1.0, 0.1)
    smoothness_weight: tuple[float, float, float] = (0.2, 0.2, 0.02)
    terminal_weight: tuple[float, float, float] = (1.0, 1.0, 0.1)
    margin_m_s: float = 0.01
    margin_ramp_m_s: float = 0.05
    wheel_polygon_sides: int = 8
    steer_rate_linearisation: bool = True
    steer_singular_speed_m_s: float = 0.02

    def __post_init__(self) -> None:
        check_integer(self.horizon, "horizon")
        check_fields(self, positive=("dt_s", "margin_ramp_m_s", "steer_singular_speed_m_s"))
        check_fields(self, non_negative=("margin_m_s",))
        _positive_triple(self.tracking_weight, "tracking_weight", strict=True)
        _positive_triple(self.smoothness_weight, "smoothness_weight", strict=False)
        _positive_triple(self.terminal_weight, "terminal_weight", strict=False)
        sides = self.wheel_polygon_sides
        if not (isinstance(sides, int) and (sides == 0 or (sides >= 4 and sides % 2 == 0))):
            raise ConfigurationError(
                f"wheel_polygon_sides: must be 0 (off) or an even number >= 4, got {sides!r}"
            )
        check_flags(self, ("steer_rate_linearisation",))

    @property
    def horizon_s(self) -> float:
        """Length of the horizon in [s]."""
        return self.horizon * self.dt_s


@dataclass(frozen=True)
class SearchSettings:
    """How one tick searches the pieces of the smooth set (see :mod:`mpc4wis.tracker.search`).

    Attributes
    ----------
    lazy_wheel_rows
        Solve a piece without a warm start of its own first without the wheel-speed rows,
        and add them only when its solution breaks one (exact: a relaxed optimum that
        satisfies them is the optimum with them). The velocity box implies the rows for
        most velocities, and their near-parallel pairs slow a cold ADMM down (measured
        from rest: OSQP p99 630 iterations per QP with the rows, 175 without).
    steer_passes
        QP solves per tick for the steering rows: 1 linearises about the previous
        solution only (a real-time iteration); each further pass re-linearises about the
        last pass's horizon and re-solves the chosen piece (sequential QP).
    steer_rate_check
        Check the first step's steering change exactly after the solve and, where a
        wheel turns by more than ``max_steer_rate·dt`` (the linearised rows break down at
        slow wheels), re-solve once about the step shortened to the longest that keeps
        the rate, or take that shortened step (:mod:`mpc4wis.tracker.steering`).
    piece_tolerance_m_s
        A piece counts as containing ``v_0`` when ``A v_0 >= -piece_tolerance_m_s``.
    early_exit
        Stop solving pieces as soon as one solution has no active piece row: it is then
        the optimum of the problem without the smooth-set constraint, so no other piece
        can do better.
    max_pieces
        Solve at most this many pieces per tick (0: no cap). Pieces are tried in the order
        of a lower bound of their cost, which ranks the best piece first in most ticks; a
        cap bounds the time of ticks whose reference lies outside the smooth set, at the
        price of sometimes missing the best piece.
    prune_contained
        Drop pieces that are contained in another piece (found once per branch vector).
    prune_bound
        Skip a piece whose cost lower bound (see
        :meth:`~mpc4wis.tracker.pieces.PieceSet.reference_terms`) is no better than the
        best piece solved so far, within the gap below (pieces are tried in the order of
        their bounds, so the tick then ends).
    prune_dual_bound
        With ``prune_bound``, and a backend whose multipliers are exact (DAQP), each
        solved piece's multipliers also bound the cost of every piece from below (see
        :meth:`~mpc4wis.tracker.problem.QpLayout.dual_bound`), and the tick ends once that
        bound reaches the gap below. Pieces often share an optimum that their piece rows
        barely shape; without it each of them is solved to confirm the tie.
    prune_dominated
        Skip the pieces a solved piece dominates: those that have every piece row
        active at its solution, with margins at least as deep. Its solution is then
        optimal with only those active rows, a relaxation of each such piece, which
        therefore cannot cost less (exact; ``early_exit`` is the case of no active row).
        Overlapping pieces share faces, and an optimum on a shared face would otherwise
        be confirmed by solving every piece that has it. Only a converged solve prunes
        (not an iterate cut off at an iteration or time limit).
    piece_gap, piece_gap_abs
        Relative and absolute optimality gap of that pruning, as in branch and bound: a
        piece is skipped when its bound is at least ``best·(1 - piece_gap) -
        piece_gap_abs``, so the chosen piece costs at most that much more than the best
        one. Pieces overlap, and several often share the optimum; without a gap each of
        them would be solved to confirm a tie. 0 and 0 make the choice exact.
    active_tolerance_m_s
        A piece row counts as inactive when ``A v_k - margin_k`` exceeds this.
    feasibility_tolerance
        Largest constraint violation accepted from a solver before the solve counts as
        failed (in the units of each row, all near unit scale).
    time_budget_s
        Wall-time budget of one tick in [s], or None (no budget). With a budget, no
        further piece or steering pass is started once it is spent (the best solution so
        far is kept; with none, the tick decelerates safely), and backends that take a
        time limit (OSQP, DAQP) get the time left as their limit (an iterate stopped
        there is used when it passes the feasibility check). A tick can overrun the
        budget by one solver call's fixed cost (a few tenths of a ms here); CasADi takes
        no per-call limit, so its ticks can overrun by a whole solve. The one-off
        construction of a branch vector's pieces on its first use is not counted
        (:meth:`~mpc4wis.tracker.search.Tracker.prepare` does it up front). The budget
        bounds the tick time in a real-time loop, at the price of results that depend on
        the machine's speed: leave it None in simulations that must be reproducible.
    compiled
        Run the tick's hot path on the compiled kernels of
        :mod:`mpc4wis.tracker.kernels` (numba); False runs their numpy references
        (slower; the results agree to rounding).
    """

    lazy_wheel_rows: bool = True
    steer_passes: int = 2
    steer_rate_check: bool = True
    piece_tolerance_m_s: float = 1e-4
    early_exit: bool = True
    max_pieces: int = 0
    prune_contained: bool = True
    prune_bound: bool = True
    prune_dual_bound: bool = True
    prune_dominated: bool = True
    piece_gap: float = 0.02
    piece_gap_abs: float = 1e-3
    active_tolerance_m_s: float = 1e-4
    feasibility_tolerance: float = 1e-3
    time_budget_s: float | None = None
    compiled: bool = True

    def __post_init__(self) -> None:
        check_fields(
            self,
            non_negative=(
                "piece_gap",
                "piece_gap_abs",
                "piece_tolerance_m_s",
                "active_tolerance_m_s",
                "feasibility_tolerance",
            ),
        )
        check_fields(self, positive=("time_budget_s",), optional=True)
        if self.piece_gap >= 1.0:
            raise ConfigurationError(f"piece_gap: must be below 1, got {self.piece_gap!r}")
        check_integer(self.max_pieces, "max_pieces", 0, " (0 = no cap)")
        check_integer(self.steer_passes, "steer_passes")
        check_flags(
            self,
            (
                "lazy_wheel_rows",
                "steer_rate_check",
                "early_exit",
                "prune_contained",
                "prune_bound",
                "prune_dual_bound",
                "prune_dominated",
                "compiled",
            ),
        )


_PARTS = {"problem": ProblemSettings, "search": SearchSettings}


@dataclass(frozen=True)
class TrackerSettings:
    """Settings of the MPC velocity tracker: the problem and the search.

    Attributes
    ----------
    problem
        The QP of one piece.
    search
        How a tick searches the pieces.
    """

    problem: ProblemSettings = field(default_factory=ProblemSettings)
    search: SearchSettings = field(default_factory=SearchSettings)

    def __post_init__(self) -> None:
        for name, cls in _PARTS.items():
            if not isinstance(getattr(self, name), cls):
                raise ConfigurationError(
                    f"{name}: expected {cls.__name__}, got {type(getattr(self, name))!r}"
                )

    @classmethod
    def of(cls, **values: Any) -> TrackerSettings:
        """Return the defaults with ``values`` set, each field found in its part by name."""
        return cls().replace(**values)

    def replace(self, **changes: Any) -> TrackerSettings:
        """Return a copy with ``changes`` applied to the part that has each field."""
        parts: dict[str, dict[str, Any]] = {name: {} for name in _PARTS}
        names = {f.name: part for part, c in _PARTS.items() for f in dataclasses.fields(c)}
        for key, value in changes.items():
            part = names.get(key)
            if part is None:
                raise ConfigurationError(
                    f"{key}: not a tracker setting; the problem has "
                    f"{[f.name for f in dataclasses.fields(ProblemSettings)]}, the search "
                    f"{[f.name for f in dataclasses.fields(SearchSettings)]} (solver options "
                    "belong to the backend's options)"
                )
            parts[part][key] = value
        return TrackerSettings(
            problem=dataclasses.replace(self.problem, **parts["problem"]),
            search=dataclasses.replace(self.search, **parts["search"]),
        )
