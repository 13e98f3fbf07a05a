"""The tracker's search: one tick of the branch and bound over the pieces of a smooth set.

:class:`Tracker` does everything that does not depend on the solver: it picks the convex
pieces of the smooth set worth solving (:class:`~mpc4wis.tracker.pieces.PieceSet`), builds
the per-tick vectors of the QP (:mod:`mpc4wis.tracker.problem`), keeps the best piece,
checks every solution, keeps to the time budget, and falls back to a safe deceleration
when no piece yields a usable one. A backend (:mod:`mpc4wis.tracker.backends`) only solves
one QP of the fixed layout and returns a :class:`QpResult`.
"""

from __future__ import annotations

import itertools
import math
import time
from abc import ABC, abstractmethod
from collections import OrderedDict
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc4wis.constraints import HalfSpaces, check_branches
from mpc4wis.errors import ConfigurationError
from mpc4wis.geometry import FloatArray
from mpc4wis.model import BRANCH_FORWARD, BRANCH_REVERSED, Robot
from mpc4wis.tracker import kernels
from mpc4wis.tracker.kernels import TIE_ABS, TIE_REL
from mpc4wis.tracker.pieces import PieceSet, max_piece_rows
from mpc4wis.tracker.problem import QpLayout, check_horizon, check_velocity, qp_layout
from mpc4wis.tracker.settings import SearchSettings, TrackerSettings
from mpc4wis.tracker.steering import SteerStep

__all__ = [
    "INSIDE_M_S",
    "PieceOutcome",
    "QpResult",
    "Tracker",
    "TrackerSolution",
    "fallback_horizon",
]

#: How deep inside its piece a solution of an inexact backend is moved, in [m/s] along
#: the piece's unit rows (``Tracker.exact_solutions``): a float's rounding above 0.
INSIDE_M_S = 1e-9

_WarmKey = tuple[tuple[int, ...], int]


@dataclass(frozen=True)
class TrackerSolution:
    """The result of one tracker tick.

    Attributes
    ----------
    command
        (3,) body velocity to command now (``v_1``), within the accel and velocity limits.
    horizon
        (N, 3) planned velocities ``v_1..v_N``.
    piece_index
        Index of the piece used in ``smooth_set(robot, branches)``, or -1 when none (a
        fallback from a velocity outside the smooth set).
    status
        ``"solved"``, ``"solved_inaccurate"``, ``"max_iter"`` or ``"time_limit"`` (OSQP: the
        last iterate at the iteration or time limit passed the feasibility check) or, for a
        fallback, ``"fallback: <reason>"``.
    cost
        Full tracking cost J of ``horizon`` (tracking + smoothness + terminal).
    solve_time_s
        Wall time of the whole tick in [s].
    n_pieces_solved
        Number of QPs solved in this tick.
    fallback
        True when no solve succeeded and ``horizon`` is the safe deceleration.
    branches
        The branch vector whose smooth set was used.
    truncated
        True when ``time_budget_s`` cut the tick short: pieces or steering passes were
        left unsolved, or a solve stopped at the time limit with a feasible iterate.
    steer_corrected
        True when the exact steering check of the first step failed and corrected the
        tick (``steer_rate_check``): by a steering pass about the shortened step, or by
        the shortened step itself.
    steer_scale
        The fraction of the solved first step that ``command`` takes: 1.0, or less when
        the step was shortened to keep the steering rate; the horizon is then moved
        toward ``v_0`` by the same fraction.
    solver_time_s
        The solver's own time in this tick in [s], summed over its QPs, as the solver
        reports it (its set-up and solve; 0 for a solver that reports none): what is
        left of ``solve_time_s`` is the tracker's own work.
    """

    command: FloatArray
    horizon: FloatArray
    piece_index: int
    status: str
    cost: float
    solve_time_s: float
    n_pieces_solved: int
    fallback: bool
    branches: tuple[int, ...]
    truncated: bool = False
    steer_corrected: bool = False
    steer_scale: float = 1.0
    solver_time_s: float = 0.0


@dataclass(frozen=True)
class QpResult:
    """What a backend returns for one QP.

    Attributes
    ----------
    x
        The primal solution (3N,), or None when the solve gave nothing usable.
    status
        The backend's status name (``"solved"``, ``"max_iter"``, ``"infeasible"``, ...).
    ok
        True when ``x`` may be used (the tracker still checks its feasibility).
    dual
        The multipliers of the rows (m,), for warm starts, or None.
    solver_time_s
        The solver's own time for this QP in [s] (0 when it reports none).
    ax
        ``A x`` (m,) when the backend has it at hand (saves the tracker the product).
    """

    x: FloatArray | None
    status: str
    ok: bool
    dual: FloatArray | None = None
    solver_time_s: float = 0.0
    ax: FloatArray | None = None


@dataclass(frozen=True)
class _Best:
    """The best piece solution of a tick so far."""

    cost: float
    piece: int  # index into the PieceSet
    horizon: FloatArray
    status: str
    dual: FloatArray | None
    steer_free: bool  # no steering row active at the solution


@dataclass(frozen=True)
class PieceOutcome:
    """A usable solution of one piece's QP and what the search needs of it.

    What :meth:`Tracker._piece_outcome` returns; a backend that builds, solves and checks
    a piece in one go returns the same.
    """

    raw: QpResult
    x: FloatArray
    ax: FloatArray
    lo: FloatArray  # the lower bounds of the piece's QP
    cost: float
    steer_free: bool  # no steering row active at the solution
    active: NDArray[np.bool_]  # (N, m_p) active rows of the piece
    data: FloatArray  # the values of A of the piece's QP


class _Tick:
    """What one tick knows before it solves: start, candidates in order, bounds, counters."""

    def __init__(
        self,
        start: float,
        budget_start: float,
        key: tuple[int, ...],
        v0: FloatArray,
        ref: FloatArray,
        pieces: PieceSet,
        layout: QpLayout,
        search: SearchSettings,
    ) -> None:
        s = search
        self.start, self.budget_start = start, budget_start
        self.key, self.v0, self.ref, self.pieces = key, v0, ref, pieces
        if s.compiled and pieces.real.size > 0:
            p = layout.problem
            self.depth0, self.order, self.margins, self.bound = kernels.tick_terms(
                *pieces.compiled_terms,
                ref,
                v0,
                p.margin_m_s,
                p.margin_ramp_m_s,
                *pieces.compiled_limits,
                s.piece_tolerance_m_s,
            )
        else:
            self._numpy_terms(v0, ref, pieces, layout, s)
        self.solved = 0
        self.solver_time_s = 0.0
        self.truncated = False
        self.reasons: list[str] = []
        self.reason: str | None = None  # a fused search's fallback reason, made by it

    @classmethod
    def of_fused(
        cls,
        start: float,
        key: tuple[int, ...],
        v0: FloatArray,
        ref: FloatArray,
        pieces: PieceSet,
        depth0: FloatArray,
        counts: tuple[int, float, bool],
        reason: str | None,
    ) -> _Tick:
        """Return the tick a fused search ran (:meth:`Tracker._fused_search`).

        What :meth:`Tracker._solution` reads of it: ``depth0`` (P,) the depth of ``v0``
        in each piece, ``counts`` the solves, the solver's time in [s] and whether a
        solve hit a time limit, ``reason`` why no piece gave anything usable (None when
        one did).
        """
        tick = cls.__new__(cls)
        tick.start = tick.budget_start = start
        tick.key, tick.v0, tick.ref, tick.pieces, tick.depth0 = key, v0, ref, pieces, depth0
        tick.solved, tick.solver_time_s, tick.truncated = counts
        tick.reasons, tick.reason = [], reason
        return tick

    def _numpy_terms(
        self,
        v0: FloatArray,
        ref: FloatArray,
        pieces: PieceSet,
        layout: QpLayout,
        s: SearchSettings,
    ) -> None:
        """Set ``depth0``, ``order``, ``margins`` and ``bound`` with numpy (the reference)."""
        self.depth0 = pieces.depth(v0)
        candidates = np.flatnonzero(self.depth0 >= -s.piece_tolerance_m_s)
        if candidates.size == 0:
            # v_0 is outside the smooth set: try the pieces it could enter in one step.
            candidates = np.flatnonzero(pieces.reachable(self.depth0) >= 0.0)
        # the depth asked of each piece's rows: never more than v_0 has (module notes)
        target = layout.margin_targets(ref)
        self.margins = np.minimum(target[None, :], np.maximum(self.depth0, 0.0)[:, None])
        if candidates.size <= 1:
            # nothing to rank or prune (pruning compares a second piece with the first):
            # 0 is a valid lower bound, and the bounds cost a third of a one-piece tick
            self.bound = np.zeros(len(pieces))
            self.order = candidates
        else:
            ref_depth, self.bound = pieces.reference_terms(ref, v0, self.margins)
            self.order = candidates[np.lexsort((-ref_depth[candidates], self.bound[candidates]))]


def fallback_horizon(robot: Robot, v0: FloatArray, horizon: int, dt_s: float) -> FloatArray:
    """Return a safe deceleration: ``v_0`` shrunk along its ray within the accel limits.

    Scaling keeps the direction, so the velocity stays in every convex cone (piece of the
    smooth set) that contains ``v_0``; each step changes every axis by at most
    ``max_body_accel·dt_s``, and the horizon reaches 0 when that is possible within it.
    """
    step = robot.max_body_accel * dt_s
    mag = np.abs(v0)
    moving = mag > 1e-12
    per_axis = np.where(moving, step / np.where(moving, mag, 1.0), np.inf)
    c = float(np.min(per_axis))
    k = np.arange(1, horizon + 1, dtype=np.float64)
    scale = np.clip(1.0 - c * k, 0.0, 1.0) if math.isfinite(c) else np.zeros(horizon)
    out: FloatArray = scale[:, None] * v0[None, :]
    return out


class Tracker(ABC):
    """The MPC velocity tracker: one problem, several solver backends.

    Parameters
    ----------
    robot
        The drive.
    settings
        The problem and the search (None: the defaults).
    options
        The backend's solver options, an instance of its :attr:`options_type` (None: the
        defaults).

    Attributes
    ----------
    fallbacks
        Number of ticks that ended in the safe deceleration.
    truncations
        Number of ticks cut short by ``time_budget_s``.
    steer_corrections
        Number of ticks whose first step the exact steering check corrected (re-solved
        or shortened, :attr:`TrackerSolution.steer_corrected`).
    ticks
        Number of :meth:`solve` calls that updated the state.
    pieces_solved
        Total number of QPs solved.
    last
        The last solution (None before the first tick).
    """

    #: Registry name of the backend.
    backend: ClassVar[str] = "abstract"
    #: The backend's options class (a frozen dataclass; its defaults are the defaults).
    options_type: ClassVar[type] = type(None)
    #: Whether the backend's multipliers are exact (zero off the active set): then a piece
    #: row counts as active only where its multiplier is nonzero, so that the early exit
    #: and the pruning of dominated pieces rest on the rows that bind (an optimum whose
    #: piece rows all have zero multipliers is optimal without them). From a stop every
    #: row ``a·v_k >= 0`` is met with equality at the ``v_k = 0`` the accel rows impose.
    exact_duals: ClassVar[bool] = False
    #: Whether the backend's solutions meet the piece rows exactly (an active-set
    #: solver's). Otherwise a solution accepted within ``feasibility_tolerance`` can lie a
    #: hair outside its piece: a wheel then points just past its steering limit and the
    #: motion controller switches its branch. So the solution's velocities are moved into
    #: the piece (:meth:`~mpc4wis.constraints.HalfSpaces.moved_inside`, :data:`INSIDE_M_S`).
    exact_solutions: ClassVar[bool] = False
    #: Whether leaving the wheel-speed rows out of a cold solve (``lazy_wheel_rows``) can
    #: make it cheaper on this backend; an instance may set it False.
    _lazy_rows_pay: bool = True

    def __init__(
        self, robot: Robot, settings: TrackerSettings | None = None, options: Any = None
    ) -> None:
        if options is None:
            options = self.options_type()
        elif not isinstance(options, self.options_type):
            raise ConfigurationError(
                f"options: the {self.backend} backend takes {self.options_type.__name__}, "
                f"got {type(options).__name__}"
            )
        #: The backend's solver options.
        self.options = options
        self.robot = robot
        self.settings = settings if settings is not None else TrackerSettings()
        if not isinstance(self.settings, TrackerSettings):
            raise ConfigurationError(
                f"settings: expected TrackerSettings, got {type(self.settings)!r}"
            )
        self.problem = self.settings.problem
        self.search = self.settings.search
        self.layout = qp_layout(robot, self.problem, max_piece_rows(robot))
        self._piece_sets: OrderedDict[tuple[int, ...], PieceSet] = OrderedDict()
        # per piece: its last solution, dual and the tick that produced it (unshifted)
        self._warm: dict[_WarmKey, tuple[FloatArray, FloatArray | None, int]] = {}
        # the last tick's chosen solution and dual (unshifted), and its branch vector
        self._last_raw: tuple[FloatArray, FloatArray | None, tuple[int, ...]] | None = None
        # per piece: its last solution and dual from an evaluation (update_state=False),
        # kept apart so that pricing alternatives never disturbs the tracking state
        self._eval_warm: dict[_WarmKey, tuple[FloatArray, FloatArray | None]] = {}
        self._last_v0 = np.zeros(3)  # the start of the last tick
        self._piece_rows = slice(
            self.layout.blocks["piece"].start, self.layout.blocks["piece"].stop
        )
        self._a_matrix = self.layout.matrix(np.zeros(self.layout.nnz))
        #: Rows of A whose violation is checked (a backend with exact rows narrows it).
        self._checked_rows = self.layout.n_rows
        self._steer = SteerStep(robot, self.problem, self.search.compiled)
        self._compiled = self.search.compiled
        self._shift_index: dict[int, NDArray[np.int64]] = {}
        # the constant arguments of kernels.base_problem
        layout = self.layout
        base_lo, base_hi = layout.base_bounds(np.zeros(3))
        self._base_args = (layout.base_data(), base_lo, layout.blocks["accel"].start)
        self._base_hi = base_hi
        steer = layout.blocks.get("steer")
        if steer is None or not self.problem.steer_rate_linearisation:
            index, row0 = np.zeros(0, dtype=np.int64), 0
        else:
            index, row0 = steer.data_index.astype(np.int64), steer.start
        self._steer_args = (index, row0)
        self._steer_geometry = (layout.mx, layout.my, layout.singular2, layout.steer_step_rad)
        self._accel_step = robot.max_body_accel * self.problem.dt_s
        #: (3,) per axis: how far the start may be from the last plan's and still be on it
        self._plan_tolerance = tuple((0.1 * self._accel_step).tolist())
        self._r_diag = np.asarray(self.problem.smoothness_weight, dtype=np.float64)
        self.fallbacks = 0
        self.truncations = 0
        self.steer_corrections = 0
        self.ticks = 0
        self.pieces_solved = 0
        self.last: TrackerSolution | None = None

    # -- state ----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget warm starts, the previous horizon and the counters."""
        self._warm.clear()
        self._eval_warm.clear()
        self._last_raw = None
        self.fallbacks = 0
        self.truncations = 0
        self.steer_corrections = 0
        self.ticks = 0
        self.pieces_solved = 0
        self.last = None

    def prepare(self, branch_vectors: Iterable[ArrayLike] | None = None) -> int:
        """Build the pieces of branch vectors up front; return how many are ready.

        A branch vector's pieces are found once, by a linear program per candidate cone
        (tens of ms); :meth:`solve` does it on first use. A real-time loop calls this
        before it starts so that no tick pays for it (the first pricing of an alternative
        branch vector would). ``None`` prepares every vector: 2^N, at most 256 for the
        eight wheels a robot may have. With ``compiled`` it also runs two evaluation
        ticks, so that the kernels are compiled (or loaded from numba's cache) here and
        not in the first tick of a loop; the tracking state is left as it was.
        """
        if branch_vectors is None:
            n_w = self.robot.n_wheels
            branch_vectors = itertools.product((BRANCH_FORWARD, BRANCH_REVERSED), repeat=n_w)
        count = 0
        first: tuple[int, ...] | None = None
        for branches in branch_vectors:
            pieces = self.piece_set(branches)
            first = pieces.branches if first is None else first
            count += 1
        if self._compiled and first is not None:
            self._warm_up(first)
        return count

    def _warm_up(self, branches: tuple[int, ...]) -> None:
        """Run a tick from rest and one on the move as evaluations; forget what they left."""
        kept = dict(self._eval_warm)
        vmax = np.asarray(self.robot.max_body_velocity, dtype=np.float64)
        ref = np.tile(0.5 * vmax * np.array([1.0, 0.3, 0.2]), (self.problem.horizon, 1))
        moving = self.solve(np.zeros(3), ref, branches, update_state=False).command
        self.solve(moving, ref[::-1] * -0.5, branches, update_state=False)
        self._eval_warm = kept

    def piece_set(self, branches: ArrayLike) -> PieceSet:
        """Return the (cached) :class:`PieceSet` of a branch vector."""
        return self._piece_set(_branch_key(self.robot, branches))

    def _piece_set(self, key: tuple[int, ...]) -> PieceSet:
        found = self._piece_sets.get(key)
        if found is None:
            found = PieceSet(self.robot, key, self.layout, self.search.prune_contained)
            self._piece_sets[key] = found
            if len(self._piece_sets) > 64:
                self._piece_sets.popitem(last=False)
        else:
            self._piece_sets.move_to_end(key)
        return found

    def _warm_start(
        self,
        wkey: _WarmKey,
        donor: tuple[FloatArray, FloatArray | None] | None,
        evaluation: bool = False,
    ) -> tuple[FloatArray, FloatArray | None] | None:
        """Return the primal and dual warm start of a piece.

        ADMM gains little from a primal guess alone; the dual carries the active set. In
        order of preference: the piece's own solution of the previous tick; a solution of
        another piece in this tick (``donor``); the previous tick's chosen solution; the
        piece's own older solution. Duals taken from another piece keep every row but the
        piece rows (those belong to their piece). Solutions are not moved on by the
        elapsed steps: measured on the timing cases, that converged slower (OSQP
        iterations per tick 73 against 21 when riding the boundary, 29 against 15 when
        tracking), as the references change little from one tick to the next. An
        evaluation (``evaluation``: pricing a branch vector from rest) first tries the
        piece's own last evaluation.
        """
        if evaluation:
            found = self._eval_warm.get(wkey)
            if found is not None:
                return found
        own = self._warm.get(wkey)
        if own is not None and own[2] == self.ticks - 1:
            return own[0], own[1]
        if donor is not None:
            return donor[0], self._without_piece_duals(donor[1])
        last = self._last_raw
        if last is not None:
            return last[0], self._without_piece_duals(last[1])
        return None if own is None else (own[0], own[1])

    def _without_piece_duals(self, y: FloatArray | None) -> FloatArray | None:
        if y is None:
            return None
        out = y.copy()
        out[self._piece_rows] = 0.0
        return out

    def default_linearisation(
        self, v0: FloatArray, branches: tuple[int, ...], shift_steps: int = 1
    ) -> FloatArray:
        """Return the previous horizon moved ``shift_steps`` on, or ``v_0`` held.

        The previous horizon is used only while it still describes the motion: when the
        start ``v_0`` is not (within a tenth of an accel step per axis) the velocity that
        horizon planned for now, e.g. after a stop or a new start, the steering rows are
        linearised about ``v_0`` held instead.
        """
        return self._moved_plan(v0, self.on_plan(v0, branches, shift_steps), shift_steps)

    def _moved_plan(self, v0: FloatArray, planned: bool, shift_steps: int) -> FloatArray:
        """Return the last horizon moved ``shift_steps`` on when ``planned``, else v0 held."""
        n_h = self.problem.horizon
        last = self.last
        if last is None or not planned:
            return np.tile(v0, (n_h, 1))
        index = self._shift_index.get(shift_steps)
        if index is None:
            index = self._shift_index[shift_steps] = np.minimum(
                np.arange(n_h) + shift_steps, n_h - 1
            )
        out: FloatArray = last.horizon[index]
        return out

    def on_plan(self, v0: FloatArray, branches: tuple[int, ...], shift_steps: int = 1) -> bool:
        """Return True when ``v0`` is what the last tick planned for now (same branches).

        Within a tenth of an accel step per axis of the last plan's velocity for this
        instant (its start for ``shift_steps == 0``). False after a stop, a jump of the
        start or a change of branch vector: the tick then starts cold.
        """
        last = self.last
        if last is None or last.fallback or last.branches != branches:
            return False
        n_h = self.problem.horizon
        now = self._last_v0 if shift_steps == 0 else last.horizon[min(shift_steps, n_h) - 1]
        d0, d1, d2 = (now - v0).tolist()  # (three floats: cheaper than numpy's reductions)
        t0, t1, t2 = self._plan_tolerance
        return abs(d0) <= t0 and abs(d1) <= t1 and abs(d2) <= t2

    # -- the tick -------------------------------------------------------------------------
    def solve(
        self,
        v0: ArrayLike,
        reference: ArrayLike,
        branches: ArrayLike,
        linearisation: ArrayLike | None = None,
        *,
        update_state: bool = True,
        shift_steps: int = 1,
    ) -> TrackerSolution:
        """Track ``reference`` from ``v0`` inside the smooth set of ``branches``.

        Parameters
        ----------
        v0
            (3,) present body velocity (the last command or the odometry).
        reference
            (N, 3) reference velocities ``r_1..r_N``, or a (3,) velocity held constant.
        branches
            (N_wheels,) present branch vector, +1 forward / -1 reversed.
        linearisation
            (N, 3) linearisation horizon of the steering-rate rows; by default the
            previous solution moved on by ``shift_steps``.
        update_state
            False evaluates without touching the counters, the tracking warm starts or
            :attr:`last` (used to price alternative branch vectors); its solutions are
            kept only as warm starts of later evaluations.
        shift_steps
            Horizon steps of ``dt_s`` since the previous tick (a tracker called every
            0.2 s with ``dt_s = 0.05`` passes 4): the default
            linearisation moves on by this many steps.

        Returns
        -------
        TrackerSolution
            Never NaN; a failed or infeasible tick returns the safe deceleration
            (:func:`fallback_horizon`) with ``fallback=True``.

        Notes
        -----
        Pieces worth solving are those that contain ``v0`` (within
        ``piece_tolerance_m_s``; when none does, those it can enter in one step). They are
        solved in the order of a lower bound of their cost; the loop ends at the first
        piece whose bound is no better than the best cost found, within ``piece_gap``
        (``prune_bound``), or at the first solution with no active piece row
        (``early_exit``: it is then optimal for the whole smooth set), or when
        ``time_budget_s`` is spent. Every accepted solution is checked against the rows
        (``feasibility_tolerance``); the command is clipped to the accel and velocity
        limits exactly.

        Raises
        ------
        ConfigurationError
            When an input has the wrong shape or is not finite.
        """
        start = time.perf_counter()
        prob, s, layout = self.problem, self.search, self.layout
        key = _branch_key(self.robot, branches)
        v0_ = check_velocity(v0, "v0")
        ref = check_horizon(reference, prob.horizon, "reference")
        if not (isinstance(shift_steps, int) and shift_steps >= 0):
            raise ConfigurationError(f"shift_steps: must be an integer >= 0, got {shift_steps!r}")
        planned = self.on_plan(v0_, key, shift_steps)
        lin = (
            self._moved_plan(v0_, planned, shift_steps)
            if linearisation is None
            else check_horizon(linearisation, prob.horizon, "linearisation")
        )
        running = update_state and planned
        # The budget starts once the pieces exist (the tick's _Tick): building a branch
        # vector's pieces is a one-off set-up that prepare() moves out of the loop.
        pieces = self._piece_set(key)
        fused = self._fused_search(start, key, v0_, ref, lin, pieces)
        if fused is None:
            tick = _Tick(start, time.perf_counter(), key, v0_, ref, pieces, layout, s)
            best, scale, corrected, command = self._search(tick, lin, update_state, running)
        else:
            tick, best, scale, corrected, command = fused
        solution = self._solution(tick, best, scale, corrected, command)
        if update_state:
            # (the tracker never writes into a solution's arrays; callers get copies)
            self._last_raw = None if best is None else (best.horizon.reshape(-1), best.dual, key)
            self._last_v0 = v0_
            self.ticks += 1
            self.pieces_solved += tick.solved
            self.fallbacks += int(solution.fallback)
            self.truncations += int(tick.truncated)
            self.steer_corrections += int(solution.steer_corrected)
            self.last = solution
        return solution

    # -- the parts of a tick ---------------------------------------------------------------
    def _fused_search(
        self,
        start: float,
        key: tuple[int, ...],
        v0: FloatArray,
        ref: FloatArray,
        lin: FloatArray,
        pieces: PieceSet,
    ) -> tuple[_Tick, _Best | None, float, bool, FloatArray | None] | None:
        """Run the whole search in one compiled call where a backend can; None: it cannot.

        Returns what :meth:`_search` returns, with the tick it made. The base class has
        no such call; the DAQP backend has (:mod:`mpc4wis.tracker.fused`).
        """
        del start, key, v0, ref, lin, pieces
        return None

    def _search(
        self, tick: _Tick, lin: FloatArray, update_state: bool, running: bool
    ) -> tuple[_Best | None, float, bool, FloatArray | None]:
        """Search the pieces, refine the best and check its first step's steering.

        Returns the best solution (None: nothing usable), the fraction of its first step
        to take, whether the steering check corrected it, and its first step clipped
        (None: not computed). ``lin`` (N, 3) is the linearisation of the steering rows;
        the tracking warm starts are stored when ``update_state``; ``running`` is whether
        the tick is on the last plan.
        """
        prob, s, layout = self.problem, self.search, self.layout
        key, v0_, ref, pieces = tick.key, tick.v0, tick.ref, tick.pieces
        if self._compiled:
            q = kernels.cost_vector(v0_, ref, layout.step_weights, self._r_diag)
        else:
            q, _ = layout.cost_vector(v0_, ref)
        base_data, base_lo, base_hi = self._base_problem(v0_, lin)

        best: _Best | None = None
        gap_floor = math.inf
        lower = -math.inf  # a bound of every piece's cost (SearchSettings.prune_dual_bound)
        dual_bounds = s.prune_bound and s.prune_dual_bound and self.exact_duals
        pending: PieceOutcome | None = None  # a solved piece whose bound is not taken yet
        skip = np.zeros(len(pieces), dtype=bool)  # pieces a solved piece dominates
        for p in tick.order.tolist():
            if skip[p]:
                continue
            if pending is not None:  # (only once another piece is a candidate)
                lower, pending = max(lower, self._dual_bound(pending)), None
            if s.prune_bound and best is not None and max(tick.bound[p], lower) >= gap_floor:
                break  # neither this piece nor a later one (higher bounds) can win
            if s.max_pieces and tick.solved >= s.max_pieces and best is not None:
                break
            left = self._time_left(tick)
            if tick.solved and left is not None and left <= 0.0:
                tick.truncated = True  # with nothing usable yet, the tick decelerates
                break
            wkey = (key, int(tick.pieces.indices[p]))
            donor = None if best is None else (best.horizon.reshape(-1), best.dual)
            warm = self._warm_start(wkey, donor, evaluation=not update_state)
            found = self._piece_outcome(
                tick, p, q, base_data, base_lo, base_hi, warm, running and self._is_running(wkey)
            )
            if found is None:
                continue
            raw, cost, active = found.raw, found.cost, found.active
            if update_state:
                self._warm[wkey] = (found.x, raw.dual, self.ticks)
            else:
                self._eval_warm[wkey] = (found.x, raw.dual)
            # a tie (closer than solver accuracy at tight tolerances) keeps the piece tried
            # first, so that backends solved that accurately choose alike
            if best is None or cost < best.cost - (TIE_REL * abs(best.cost) + TIE_ABS):
                horizon = found.x.reshape(prob.horizon, 3)
                best = _Best(cost, p, horizon, raw.status, raw.dual, found.steer_free)
                gap_floor = cost * (1.0 - s.piece_gap) - s.piece_gap_abs
            if s.early_exit and not active.any():
                break  # optimal without the smooth set, so for every piece
            if dual_bounds and raw.status == "solved":  # (multipliers of an optimum only)
                pending = found
            if s.prune_dominated and raw.status == "solved":
                # only a converged optimum: an iterate cut off at max_iter or the time
                # limit may have the wrong active set
                skip |= pieces.dominated(p, active, tick.margins, self._compiled)
        if best is not None and prob.steer_rate_linearisation and s.steer_passes > 1:
            first = best
            best = self._relinearise(tick, best, q)
            if update_state and best is not first:  # (unchanged: its warm start is stored)
                wkey = (key, int(tick.pieces.indices[best.piece]))
                self._warm[wkey] = (best.horizon.reshape(-1).copy(), best.dual, self.ticks)
        scale, corrected, command = 1.0, False, None
        if best is not None and s.steer_rate_check:
            best, scale, corrected, command = self._steer_checked(tick, best, q)
            if corrected and update_state:
                wkey = (key, int(tick.pieces.indices[best.piece]))
                self._warm[wkey] = (best.horizon.reshape(-1).copy(), best.dual, self.ticks)
        return best, scale, corrected, command

    def _piece_outcome(
        self,
        tick: _Tick,
        p: int,
        q: FloatArray,
        base_data: FloatArray,
        base_lo: FloatArray,
        hi: FloatArray,
        warm: tuple[FloatArray, FloatArray | None] | None,
        running: bool,
    ) -> PieceOutcome | None:
        """Build, solve and check piece ``p``'s QP on a base problem; None if not usable.

        The base problem (A's values and the bounds of every block but the piece) is that
        of :meth:`_base_problem`; ``warm`` and ``running`` as for :meth:`_solve_piece`. A
        backend may do it all at once, as long as it counts the solve (:meth:`_accept`).
        """
        data, lo = self._piece_problem(tick, p, base_data, base_lo)
        raw, accepted = self._solve_piece(tick, q, data, lo, hi, warm, running)
        if accepted is None:
            return None
        x, ax = accepted
        cost = self._cost(tick, x.reshape(self.problem.horizon, 3))
        steer_free = self._steer_free(ax, lo, hi)
        active = self._active_piece_rows(tick, p, ax, lo)
        if self.exact_duals and raw.dual is not None:
            # with exact multipliers only the rows that bind count (see exact_duals)
            block = self.layout.blocks["piece"]
            active &= (raw.dual[block.start : block.stop] != 0.0).reshape(active.shape)
        return PieceOutcome(raw, x, ax, lo, cost, steer_free, active, data)

    def _dual_bound(self, found: PieceOutcome) -> float:
        """Return the bound of every piece's cost that a solved piece's multipliers give.

        :meth:`~mpc4wis.tracker.problem.QpLayout.dual_bound`; only called for a backend
        with ``exact_duals`` and a converged solve.
        """
        assert found.raw.dual is not None
        return self.layout.dual_bound(found.cost, found.raw.dual, found.data)

    def _solve_piece(
        self,
        tick: _Tick,
        q: FloatArray,
        data: FloatArray,
        lo: FloatArray,
        hi: FloatArray,
        warm: tuple[FloatArray, FloatArray | None] | None,
        running: bool,
    ) -> tuple[QpResult, tuple[FloatArray, FloatArray] | None]:
        """Solve one piece's QP; return the solver's answer and ``(x, A x)`` if usable.

        With ``lazy_wheel_rows``, a piece that is not ``running`` (the tick is not on the
        last plan, or the piece has no solution of its own from the previous tick) is
        solved first without the wheel-speed rows: the velocity box implies them for most
        velocities, and their near-parallel pairs slow a cold ADMM down. Only a solution
        that exceeds one of them by more than ``active_tolerance_m_s`` is solved again
        with them, warm-started. A relaxed optimum that satisfies the rows is the optimum
        with them, so this is exact. A running piece keeps the rows (measured: its warm
        start then converges in fewer iterations with them than without).
        """
        s = self.search
        block = self.layout.blocks["wheel"]
        lazy = (
            s.lazy_wheel_rows and self._lazy_rows_pay and not running and block.stop > block.start
        )
        wheel = slice(block.start, block.stop)
        if lazy:
            lo_r, hi_r = lo.copy(), hi.copy()
            lo_r[wheel], hi_r[wheel] = -np.inf, np.inf
            raw = self._solve_qp(q, lo_r, hi_r, data, warm, _limit(self._time_left(tick)))
            accepted = self._accept(tick, raw, data, lo_r, hi_r)
            if accepted is None:
                return raw, None
            x, ax = accepted
            if self._within(ax, lo, hi, wheel, s.active_tolerance_m_s):
                return raw, accepted
            left = self._time_left(tick)
            if left is not None and left <= 0.0:
                tick.truncated = True
                tick.reasons.append("time budget spent before the wheel-speed rows")
                return raw, None
            warm = (x, raw.dual)
        raw = self._solve_qp(q, lo, hi, data, warm, _limit(self._time_left(tick)))
        return raw, self._accept(tick, raw, data, lo, hi)

    def _is_running(self, wkey: _WarmKey) -> bool:
        """Return True when the piece has its own solution of the previous tick."""
        own = self._warm.get(wkey)
        return own is not None and own[2] == self.ticks - 1

    def _base_problem(
        self, v0: FloatArray, linearisation: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return A's values and ``l, u`` of every block but the piece, for ``v_0``."""
        layout = self.layout
        if self._compiled:
            data, lo, acc = self._base_args
            index, row0 = self._steer_args
            mx, my, singular2, step = self._steer_geometry
            out: tuple[FloatArray, FloatArray, FloatArray] = kernels.base_problem(
                data,
                lo,
                self._base_hi,
                acc,
                v0,
                linearisation,
                index,
                row0,
                mx,
                my,
                singular2,
                step,
            )
            return out
        lo, hi = layout.base_bounds(v0)
        data = layout.base_data()
        if self.problem.steer_rate_linearisation:
            layout.set_steer(data, lo, hi, v0, linearisation)
        return data, lo, hi

    def _piece_problem(
        self, tick: _Tick, p: int, base_data: FloatArray, base_lo: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Return fresh A values and lower bounds with piece ``p``'s rows and margins."""
        block = self.layout.blocks["piece"]
        if self._compiled:
            data, lo = kernels.piece_problem(
                base_data,
                base_lo,
                block.data_index,
                tick.pieces.values[p],
                tick.pieces.real[p],
                tick.margins[p],
                block.start,
            )
            return data, lo
        data = base_data.copy()
        data[block.data_index] = tick.pieces.values[p]
        lo = base_lo.copy()
        piece_lo = np.where(tick.pieces.real[p][None, :], tick.margins[p][:, None], -np.inf)
        lo[block.start : block.stop] = piece_lo.reshape(-1)
        return data, lo

    def _accept(
        self, tick: _Tick, raw: QpResult, data: FloatArray, lo: FloatArray, hi: FloatArray
    ) -> tuple[FloatArray, FloatArray] | None:
        """Count a solve; return its ``(x, A x)`` if usable, else note why and return None."""
        self._count_solve(tick, raw)
        x = raw.x
        if x is None or not raw.ok or not np.isfinite(x).all():
            tick.reasons.append(raw.status)
            return None
        ax = raw.ax
        if ax is None:
            ax = self._product(data, x)
        n = self._checked_rows
        if self._compiled:
            viol = float(kernels.max_violation(ax, lo, hi, n))
        else:
            viol = max(float(np.max(lo[:n] - ax[:n])), float(np.max(ax[:n] - hi[:n])), 0.0)
        return None if self._refused(tick, raw, viol) else (x, ax)

    def _refused(self, tick: _Tick, raw: QpResult, viol: float) -> bool:
        """Return True, noting why, when a solution breaks a row beyond the tolerance."""
        if viol > self.search.feasibility_tolerance:
            tick.reasons.append(violation_reason(raw.status, viol))
            return True
        return False

    @staticmethod
    def _count_solve(tick: _Tick, raw: QpResult) -> None:
        """Count one solve of the tick: its number, the solver's time, a time limit hit."""
        tick.solved += 1
        tick.solver_time_s += raw.solver_time_s
        tick.truncated |= raw.status == "time_limit"

    def _steer_free(self, ax: FloatArray, lo: FloatArray, hi: FloatArray) -> bool:
        """Return True when no steering row is active at ``ax`` (or there are none)."""
        block = self.layout.blocks.get("steer")
        if block is None:
            return True
        rows = slice(block.start, block.stop)
        return self._within(ax, lo, hi, rows, -self.search.active_tolerance_m_s)

    def _active_piece_rows(
        self, tick: _Tick, p: int, ax: FloatArray, lo: FloatArray
    ) -> NDArray[np.bool_]:
        """Return (N, m_p) True where a real row of piece ``p`` is active at ``ax``."""
        block = self.layout.blocks["piece"]
        if self._compiled:
            tol = self.search.active_tolerance_m_s
            active: NDArray[np.bool_] = kernels.active_rows(
                ax, lo, block.start, tick.pieces.real[p], self.problem.horizon, tol
            )
            return active
        slack = (ax[block.start : block.stop] - lo[block.start : block.stop]).reshape(
            self.problem.horizon, -1
        )
        out: NDArray[np.bool_] = (slack <= self.search.active_tolerance_m_s) & tick.pieces.real[p]
        return out

    def _solution(
        self,
        tick: _Tick,
        best: _Best | None,
        scale: float = 1.0,
        corrected: bool = False,
        command: FloatArray | None = None,
    ) -> TrackerSolution:
        """Return the tick's solution: the best horizon, or the safe deceleration.

        ``scale`` < 1 moves the best horizon toward ``v_0`` by that fraction (the step
        shortened by the steering check, :meth:`_steer_checked`); ``command`` is the best
        horizon's first step clipped, when the check computed it already.
        """
        p, s, pieces = self.problem, self.search, tick.pieces
        if best is None:
            reason = tick.reason if tick.reason is not None else fallback_reason(tick.reasons)
            horizon = fallback_horizon(self.robot, tick.v0, p.horizon, p.dt_s)
            inside = np.flatnonzero(tick.depth0 >= -s.piece_tolerance_m_s)
            piece_index = (
                int(pieces.indices[inside[np.argmax(tick.depth0[inside])]]) if inside.size else -1
            )
            command, status = horizon[0].copy(), f"fallback: {reason}"
            cost = self._cost(tick, horizon)
        else:
            if command is None:
                command = self._clipped(tick.v0, best.horizon[0])
            horizon, piece_index = best.horizon.copy(), int(pieces.indices[best.piece])
            status, cost = best.status, best.cost
            if scale < 1.0:
                command = tick.v0 + scale * (command - tick.v0)
                horizon = tick.v0 + scale * (horizon - tick.v0)
                cost = self._cost(tick, horizon)
            if not self.exact_solutions:
                horizon, command, moved = self._inside(tick, best.piece, horizon, command)
                if moved:  # (the cost is the horizon's; a moved command leaves it)
                    cost = self._cost(tick, horizon)
        return TrackerSolution(
            command=command,
            horizon=horizon,
            piece_index=piece_index,
            status=status,
            cost=cost,
            solve_time_s=time.perf_counter() - tick.start,
            n_pieces_solved=tick.solved,
            fallback=best is None,
            branches=tick.key,
            truncated=tick.truncated,
            steer_corrected=corrected,
            steer_scale=scale,
            solver_time_s=tick.solver_time_s,
        )

    def _inside(
        self, tick: _Tick, p: int, horizon: FloatArray, command: FloatArray
    ) -> tuple[FloatArray, FloatArray, bool]:
        """Return the horizon and command moved into piece ``p``, and whether the horizon moved.

        See :attr:`exact_solutions`. Only velocities within ``feasibility_tolerance``
        outside the piece are moved (farther out is a step shortened toward a ``v_0``
        outside it, left as it is); the command as :meth:`_command_inside` moves it, or
        as it was where that finds no move.
        """
        piece = tick.pieces.pieces[p]
        tol = self.search.feasibility_tolerance
        # only what the solver's tolerance put outside: a step shortened toward a v_0
        # outside the piece stays where the shortening put it
        depth = piece.margin_of(horizon)
        near = (depth < 0.0) & (depth >= -tol)
        inside, moved = horizon, bool(near.any())
        if moved:
            inside = horizon.copy()
            inside[near] = piece.moved_inside(horizon[near], INSIDE_M_S)
        if not -tol <= piece.margin_of(command) < 0.0:
            return inside, command, moved
        candidate = self._command_inside(tick, piece, command)
        return inside, command if candidate is None else candidate, moved

    def _command_inside(
        self, tick: _Tick, piece: HalfSpaces, command: FloatArray
    ) -> FloatArray | None:
        """Return ``command`` moved into ``piece`` within its accel step and speed box.

        Along the piece's centre, less the axes on which the command is at its accel step
        or speed limit in the centre's direction (so that the clip keeps the move), then
        clipped; a few rounds. None when that does not end inside, when the move is
        longer than twice the move along the centre alone (a box corner can make the
        free axes' way round long), or when the moved step fails the exact steering
        check (``steer_rate_check``).
        """
        step, vmax = self._accel_step, self.robot.max_body_velocity
        centre = np.asarray(piece.center, dtype=np.float64)
        # the centre's move has length max(short) / (a·centre) <= max(short) / depth
        reach = 2.0 * float(np.max(INSIDE_M_S - piece.A @ command)) / piece.depth
        candidate = command
        for _ in range(3):
            delta = candidate - tick.v0
            at_limit = (
                (centre > 0.0) & ((delta >= step - 1e-12) | (candidate >= vmax - 1e-12))
            ) | ((centre < 0.0) & ((delta <= -step + 1e-12) | (candidate <= -vmax + 1e-12)))
            direction = np.where(at_limit, 0.0, centre)
            short = INSIDE_M_S - piece.A @ candidate
            along = piece.A @ direction
            need = short > 0.0
            if not np.all(along[need] > 0.0):
                return None  # (no move along the free axes reaches inside)
            t = float(np.max(short[need] / along[need]))
            candidate = self._clipped(tick.v0, candidate + t * direction)
            if float(np.linalg.norm(candidate - command)) > reach:
                return None
            if piece.margin_of(candidate) >= 0.0:
                checked = self.search.steer_rate_check
                if checked and not self._steer.within(tick.v0, candidate, tick.key):
                    return None
                return candidate
        return None

    def _clipped(self, v0: FloatArray, v1: FloatArray) -> FloatArray:
        """Return ``v1`` clipped to one accel step from ``v0`` and to the velocity box."""
        step, vmax = self._accel_step, self.robot.max_body_velocity
        if self._compiled:
            out: FloatArray = kernels.clipped_step(v0, v1, step, vmax)
            return out
        out = np.clip(np.clip(v1, v0 - step, v0 + step), -vmax, vmax)
        return out

    def _cost(self, tick: _Tick, horizon: FloatArray) -> float:
        """Return the full cost J of a horizon (N, 3) from the tick's start and reference."""
        if self._compiled:
            weights = self.layout.step_weights
            return float(kernels.horizon_cost(tick.v0, tick.ref, horizon, weights, self._r_diag))
        return self.layout.cost(tick.v0, tick.ref, horizon)

    def _within(
        self, ax: FloatArray, lo: FloatArray, hi: FloatArray, rows: slice, tol: float
    ) -> bool:
        """Return True when ``lo - tol <= ax <= hi + tol`` on ``rows`` (see :func:`_within`)."""
        if self._compiled:
            return bool(kernels.rows_within(ax, lo, hi, rows.start, rows.stop, tol))
        return _within(ax, lo, hi, rows, tol)

    def _product(self, data: FloatArray, x: FloatArray) -> FloatArray:
        """Return ``A x`` for A with the layout's structure and values ``data``."""
        if self._compiled:
            a = self._a_matrix
            out: FloatArray = kernels.csc_product(data, a.indptr, a.indices, x, a.shape[0])
            return out
        self._a_matrix.data[:] = data
        product: FloatArray = self._a_matrix @ x
        return product

    def _steps_within(self, v0: FloatArray, horizon: FloatArray) -> bool:
        """Return True when no wheel turns by more than one steering step per step."""
        if self._compiled:
            return bool(kernels.steps_within(v0, horizon, *self._steer_geometry))
        return self.layout.steer_within_step(v0, horizon)

    def _steer_checked(
        self, tick: _Tick, best: _Best, q: FloatArray
    ) -> tuple[_Best, float, bool, FloatArray]:
        """Check the first step's steering change exactly; correct it where it fails.

        Returns the best solution, the fraction of its first step to take, whether the
        check failed, and that solution's first step clipped to the limits. The check
        (:meth:`SteerStep.within`) costs a few numpy calls and passes in most ticks.
        Where it fails, the linearised rows broke down over the
        step: the step is shortened to the longest that keeps the rate
        (:meth:`SteerStep.longest_step`), and one more steering pass linearises the rows
        about that shortened horizon and re-solves the chosen piece, so that the steps
        after the first are planned about a point where the linearisation holds, not just
        moved toward ``v_0``. Should that pass fail, or its first step still turn too
        fast, the step is shortened once more, now exactly: a convex combination of
        ``v_0`` and a solution, so inside the same piece of the smooth set and within the
        accel, velocity and wheel-speed limits. Should even that fail (a contact velocity
        through zero, where the closed form finds no crossing) the tick holds ``v_0``,
        which turns no wheel.
        """
        v0, key, steer = tick.v0, tick.key, self._steer
        command = self._clipped(v0, best.horizon[0])
        if steer.within(v0, command, key):
            return best, 1.0, False, command
        t = steer.longest_step(v0, command)
        if self.problem.steer_rate_linearisation:
            again = self._steer_pass(tick, best, q, v0 + t * (best.horizon - v0))
            if again is not None:
                best = again
                command = self._clipped(v0, best.horizon[0])
                if steer.within(v0, command, key):
                    return best, 1.0, True, command
                t = steer.longest_step(v0, command)
        if not steer.within(v0, v0 + t * (command - v0), key):
            t = 0.0
        return best, t, True, command

    def _steer_pass(
        self, tick: _Tick, best: _Best, q: FloatArray, linearisation: FloatArray
    ) -> _Best | None:
        """Re-solve the chosen piece with the steering rows linearised about a horizon.

        Warm-started from ``best``; None when the time budget is spent or the solve gives
        nothing usable (the caller keeps ``best``).
        """
        left = self._time_left(tick)
        if left is not None and left <= 0.0:
            tick.truncated = True
            return None
        base_data, base_lo, hi = self._base_problem(tick.v0, linearisation)
        warm = (best.horizon.reshape(-1), best.dual)
        found = self._piece_outcome(tick, best.piece, q, base_data, base_lo, hi, warm, True)
        if found is None:
            tick.reasons.pop()  # best stands
            return None
        horizon = found.x.reshape(self.problem.horizon, 3)
        return _Best(
            found.cost, best.piece, horizon, found.raw.status, found.raw.dual, found.steer_free
        )

    def _relinearise(self, tick: _Tick, best: _Best, q: FloatArray) -> _Best:
        """Re-solve the chosen piece with the steering rows linearised about its solution.

        Sequential QP on the chosen piece (``steer_passes - 1`` more passes): each pass
        linearises the steering-rate rows about the last pass's horizon, which tightens
        them where the first linearisation was poor. A pass that fails keeps the last good
        horizon. Each pass is warm-started from the last one, primal and dual.

        A pass is skipped, exactly, when no steering row of the last pass was active at its
        solution (``steer_free``) and the solution satisfies the new rows: it is then
        optimal without steering rows, so also with the new ones. This spares the solve in
        most ticks (and always from rest, where every row is on the singular line).
        """
        p, s, layout = self.problem, self.search, self.layout
        steer = slice(layout.blocks["steer"].start, layout.blocks["steer"].stop)
        for _ in range(s.steer_passes - 1):
            if best.steer_free and self._steps_within(tick.v0, best.horizon):
                break  # the skip below, found without building the rows
            base_data, base_lo, hi = self._base_problem(tick.v0, best.horizon)
            data, lo = self._piece_problem(tick, best.piece, base_data, base_lo)
            x0 = best.horizon.reshape(-1)
            if best.steer_free and self._within(self._product(data, x0), lo, hi, steer, 1e-9):
                break
            left = self._time_left(tick)
            if left is not None and left <= 0.0:
                tick.truncated = True
                break
            warm = (x0, best.dual)
            found = self._piece_outcome(tick, best.piece, q, base_data, base_lo, hi, warm, True)
            if found is None:
                tick.reasons.pop()  # the last good horizon stands
                break
            moved = float(np.max(np.abs(found.x - x0)))
            horizon = found.x.reshape(p.horizon, 3)
            best = _Best(
                found.cost, best.piece, horizon, found.raw.status, found.raw.dual, found.steer_free
            )
            if moved < s.active_tolerance_m_s:
                break
        return best

    def _time_left(self, tick: _Tick) -> float | None:
        """Return the time left of ``time_budget_s`` in [s] (None: no budget)."""
        budget = self.search.time_budget_s
        return None if budget is None else budget - (time.perf_counter() - tick.budget_start)

    @abstractmethod
    def _solve_qp(
        self,
        q: FloatArray,
        lo: FloatArray,
        hi: FloatArray,
        data: FloatArray,
        warm: tuple[FloatArray, FloatArray | None] | None,
        time_limit_s: float | None = None,
    ) -> QpResult:
        """Solve the layout's QP with these vectors and A values; never raise on failure.

        ``time_limit_s`` asks the solver to stop within that time in [s] (None: no limit);
        a solver that stops there returns its iterate with status ``"time_limit"`` (the
        tracker's feasibility check decides whether it is used). Solvers without such a
        limit ignore it.
        """


def violation_reason(status: str, violation: float) -> str:
    """Return why a solution of ``status`` was refused: it broke a row by ``violation``."""
    return f"{status} (violation {violation:.2g})"


def fallback_reason(reasons: list[str]) -> str:
    """Return why a tick fell back, from why each piece tried gave nothing usable."""
    if reasons and all("infeasible" in r for r in reasons):
        return "infeasible"
    return "no piece reachable" if not reasons else "failed: " + reasons[0]


def _limit(left: float | None) -> float | None:
    """Return the solver time limit for ``left`` seconds of budget (a floor of 10 µs)."""
    return None if left is None else max(left, 1e-5)


def _within(ax: FloatArray, lo: FloatArray, hi: FloatArray, rows: slice, tol: float) -> bool:
    """Return True when ``lo - tol <= ax <= hi + tol`` on ``rows``.

    A negative ``tol`` asks for that much slack on both sides: no row active.
    """
    return bool(np.all(ax[rows] >= lo[rows] - tol) and np.all(ax[rows] <= hi[rows] + tol))


_BRANCH_VALUES = frozenset((BRANCH_FORWARD, BRANCH_REVERSED))


def _branch_key(robot: Robot, branches: ArrayLike) -> tuple[int, ...]:
    # every tick passes its branch vector: a valid tuple of ints is the key as it is
    if isinstance(branches, tuple) and len(branches) == robot.n_wheels:
        if all(type(b) is int for b in branches) and _BRANCH_VALUES.issuperset(branches):
            return branches
        if _BRANCH_VALUES.issuperset(branches):
            return tuple(int(b) for b in branches)
    return check_branches(robot, branches)
