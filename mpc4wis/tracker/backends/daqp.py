"""The tracker on DAQP, a dual active-set solver for small dense QPs.

The tracker QP is small (3N variables, a few hundred rows) and its optimum has many active
rows when the robot starts from rest (the accel ramp, the piece boundary). ADMM (OSQP)
then needs hundreds of iterations from a cold start, where an active-set method needs a
few dozen cheap ones: this backend is for loops where cold ticks (starts, flips, pricing
alternative branch vectors) must fit the control period too. It solves the same QP as the
other backends (:mod:`mpc4wis.tracker.problem`): the velocity rows go in as simple bounds,
rows without a finite bound (padding of the piece block, steering rows on the singular
line) are dropped, and every solve starts cold.

With ``SearchSettings.compiled`` (the default) the QP goes to DAQP as the least-distance
problem DAQP would form from it, built by a compiled kernel from the sparse rows and a
factor of the Hessian computed once (:mod:`mpc4wis.tracker.kernels`): DAQP's own set-up
then skips the factorisation and the dense product that are most of its time on these
QPs, the iterations are the same and the solution agrees to rounding. Without it the QP
is handed over as it is (the reference).

Uses the ``daqp`` package (a dependency of mpc4wis).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from mpc4wis.errors import ConfigurationError, check_integer
from mpc4wis.geometry import FloatArray
from mpc4wis.model import Robot
from mpc4wis.tracker import fused
from mpc4wis.tracker.backends.daqp_c import CDaqp, c_daqp_available
from mpc4wis.tracker.kernels import (
    DAQP_INF,
    dual_bound,
    ldp_outcome,
    ldp_piece,
    ldp_problem,
    ldp_solution,
)
from mpc4wis.tracker.pieces import PieceSet
from mpc4wis.tracker.problem import IntArray, QpLayout
from mpc4wis.tracker.search import (
    PieceOutcome,
    QpResult,
    Tracker,
    _Best,
    _Tick,
    fallback_reason,
    violation_reason,
)
from mpc4wis.tracker.settings import SearchSettings, TrackerSettings

__all__ = ["DaqpOptions", "DaqpTracker"]


@dataclass(frozen=True)
class DaqpOptions:
    """DAQP's options for the tracker.

    Attributes
    ----------
    max_iter
        Iteration limit of the active-set method (DAQP's ``iter_limit``).
    """

    max_iter: int = 1000

    def __post_init__(self) -> None:
        check_integer(self.max_iter, "max_iter")


class DaqpTracker(Tracker):
    """The tracker on DAQP (dense dual active-set).

    Parameters
    ----------
    robot, settings
        See :class:`~mpc4wis.tracker.search.Tracker`.
    options
        DAQP's options (None: the defaults).

    Raises
    ------
    ConfigurationError
        When the ``daqp`` package is not installed.
    """

    backend: ClassVar[str] = "daqp"
    options_type: ClassVar[type] = DaqpOptions
    exact_duals: ClassVar[bool] = True
    exact_solutions: ClassVar[bool] = True

    def __init__(
        self,
        robot: Robot,
        settings: TrackerSettings | None = None,
        options: DaqpOptions | None = None,
    ) -> None:
        super().__init__(robot, settings, options)
        try:
            import daqp
        except ImportError as exc:  # a dependency, but a broken install says so clearly
            raise ConfigurationError(
                'backend "daqp": the daqp package is not installed; pip install "daqp>=0.11"'
            ) from exc
        self._solve = daqp.solve
        layout = self.layout
        self._h = np.ascontiguousarray(layout.hessian.toarray())
        vel = layout.blocks["velocity"]
        # the velocity rows are the identity in layout order: simple bounds on x
        self._vel = np.arange(vel.start, vel.stop)
        self._general = np.setdiff1d(np.arange(layout.n_rows), self._vel)
        self._settings = {"iter_limit": self.options.max_iter}
        if self.search.compiled:
            self._ldp = _LeastDistance(layout, self.options.max_iter)
            # every row stays in the least-distance problem (one without a finite bound
            # is never active), so a solve without the wheel rows costs the same
            self._lazy_rows_pay = False
        self._fused: _FusedSearch | None = None
        if self.search.compiled and self._ldp.c is not None and _FusedSearch.can_run(self.search):
            self._fused = _FusedSearch(self, self._ldp)

    def _fused_search(
        self,
        start: float,
        key: tuple[int, ...],
        v0: FloatArray,
        ref: FloatArray,
        lin: FloatArray,
        pieces: PieceSet,
    ) -> tuple[_Tick, _Best | None, float, bool, FloatArray | None] | None:
        """Run the whole search in one compiled call (:mod:`mpc4wis.tracker.fused`).

        Where DAQP's C function is available and the kernels are on (and, with a time
        budget, ``clock_gettime``); None (the search of the base class) otherwise, or
        with no piece.
        """
        if self._fused is None or pieces.real.size == 0:
            return None
        return self._fused.run(start, key, v0, ref, lin, pieces)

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
        """Build, solve and check a piece in three calls (compiled, DAQP's C, compiled).

        The same steps as the base class (piece rows, least-distance problem, solve,
        recovery, feasibility check, cost, active rows), with DAQP called on the
        buffers of :class:`_LeastDistance` (through its C function where this install has
        it); without ``compiled``, the base class's steps. DAQP's multipliers are exact
        (zero off its active set), so a piece row counts as active only where its
        multiplier is nonzero: the early exit and the pruning of dominated pieces rest on
        the rows that bind (an optimum whose piece rows all have zero multipliers is
        optimal without them), and from a stop every row ``a·v_k >= 0`` is met with
        equality at the ``v_k = 0`` the accel rows impose, binding or not.
        """
        if not self.search.compiled:
            return super()._piece_outcome(tick, p, q, base_data, base_lo, hi, warm, running)
        ldp, left = self._ldp, self._time_left(tick)
        data, lo = ldp.piece(tick, p, q, base_data, base_lo, hi)
        found = ldp.solve_formed(
            self._solve, 0.0 if left is None else max(left, 1e-5), self._settings
        )
        if isinstance(found, QpResult):
            self._accept(tick, found, data, lo, hi)  # counts the failed solve, notes why
            return None
        z, lam, own = found
        x, ax, viol, cost, steer_free, active = ldp.outcome(
            z, lam, data, lo, hi, tick, p, self._checked_rows, self._r_diag, self.search
        )
        raw = QpResult(x, "solved", True, lam, own, ax)
        self._count_solve(tick, raw)
        if not math.isfinite(viol):  # (the kernel's mark of a solution that is not finite)
            tick.reasons.append(raw.status)
            return None
        if self._refused(tick, raw, viol):
            return None
        return PieceOutcome(raw, x, ax, lo, float(cost), bool(steer_free), active, data)

    def _dual_bound(self, found: PieceOutcome) -> float:
        """Return the base class's bound, by the compiled kernel on the least-distance buffers."""
        if not self.search.compiled:
            return super()._dual_bound(found)
        assert found.raw.dual is not None
        return self._ldp.dual_bound(found.cost, found.raw.dual, found.data)

    def _solve_qp(
        self,
        q: FloatArray,
        lo: FloatArray,
        hi: FloatArray,
        data: FloatArray,
        warm: tuple[FloatArray, FloatArray | None] | None,
        time_limit_s: float | None = None,
    ) -> QpResult:
        # No warm start: measured on the timing cases, DAQP started from the previous
        # dual's active set took more iterations than from an empty one (the cold start
        # of a dual active-set method is the unconstrained optimum, already close here).
        del warm
        limit = 0.0 if time_limit_s is None else time_limit_s
        if self.search.compiled:
            return self._ldp.solve(self._solve, q, lo, hi, data, limit, self._settings)
        return self._solve_as_qp(q, lo, hi, data, limit)

    def _solve_as_qp(
        self, q: FloatArray, lo: FloatArray, hi: FloatArray, data: FloatArray, limit: float
    ) -> QpResult:
        """Hand DAQP the QP as it is: velocity rows as simple bounds, absent rows dropped."""
        self._a_matrix.data[:] = data
        a_full = self._a_matrix.toarray()
        rows = self._general[np.isfinite(lo[self._general]) | np.isfinite(hi[self._general])]
        # simple bounds first, then the general rows (DAQP's convention)
        index = np.concatenate([self._vel, rows])
        upper = np.minimum(hi[index], DAQP_INF)
        lower = np.maximum(lo[index], -DAQP_INF)
        a = np.ascontiguousarray(a_full[rows])
        sense = np.zeros(index.size, dtype=np.intc)
        try:
            x, _, flag, info = self._solve(
                self._h, q, a, upper, lower, sense, time_limit=limit, **self._settings
            )
        except (ValueError, RuntimeError) as exc:
            return QpResult(None, f"error: {exc}", False)
        own = _own_time(info)
        if flag <= 0:
            return _failed(flag, own)
        full = np.zeros(self.layout.n_rows)
        full[index] = np.asarray(info["lam"], dtype=np.float64)
        return QpResult(np.asarray(x, dtype=np.float64), "solved", True, full, own)


class _LeastDistance:
    """The layout's QPs as DAQP's least-distance problem (module notes), with its buffers.

    ``H = R^T R`` is factored once; every row of the layout goes to DAQP as a general
    row in layout order (rows with no finite bound become inactive unit rows), so that
    the multipliers come back in layout order.
    """

    def __init__(self, layout: QpLayout, iter_limit: int) -> None:
        n, m = layout.n_vars, layout.n_rows
        self._rinv = np.array(layout.hessian_factor_inv)  # (writable: numba's array type)
        indptr = layout.indptr
        self._col = np.repeat(np.arange(n, dtype=np.int64), np.diff(indptr))
        self._row = layout.indices.astype(np.int64)
        self._m = np.zeros((m, n))
        self._upper, self._lower = np.zeros(m), np.zeros(m)
        self._x_free = np.zeros(n)
        self._eye, self._zero = np.eye(n), np.zeros(n)
        self._sense = np.zeros(m, dtype=np.intc)
        self._n_rows = m
        # only the piece and steering rows change between QPs: the other rows of M are
        # formed once here (every row "changing" the first time)
        blocks = [layout.blocks[b] for b in ("piece", "steer") if b in layout.blocks]
        self._changing = np.sort(np.concatenate([b.data_index for b in blocks])).astype(np.int64)
        self._changing_rows = np.concatenate(
            [np.arange(b.start, b.stop, dtype=np.int64) for b in blocks]
        )
        lo, hi = layout.base_bounds(np.zeros(3))
        every, rows = np.arange(layout.nnz, dtype=np.int64), np.arange(m, dtype=np.int64)
        self._ldp(layout.base_data(), self._zero, lo, hi, every, rows)
        self._piece_block, self._steer_block = layout.blocks["piece"], layout.blocks.get("steer")
        self._weights = layout.step_weights
        #: DAQP's C function on these buffers when this daqp install allows it (else None).
        self.c = (
            CDaqp(self._m, self._upper, self._lower, iter_limit) if c_daqp_available() else None
        )

    def dual_bound(self, cost: float, dual: FloatArray, data: FloatArray) -> float:
        """Return :func:`~mpc4wis.tracker.kernels.dual_bound` of a piece's optimum."""
        bound: float = dual_bound(
            cost, dual, data, self._row, self._col, self._piece_block.data_index, self._rinv
        )
        return bound

    @property
    def kernel_buffers(self) -> tuple[Any, ...]:
        """The arguments of :func:`~mpc4wis.tracker.kernels.ldp_problem` from ``entry_row`` on."""
        return (
            self._row,
            self._col,
            self._rinv,
            self._changing,
            self._changing_rows,
            self._m,
            self._upper,
            self._lower,
            self._x_free,
        )

    def piece(
        self,
        tick: _Tick,
        p: int,
        q: FloatArray,
        base_data: FloatArray,
        base_lo: FloatArray,
        hi: FloatArray,
    ) -> tuple[FloatArray, FloatArray]:
        """Write piece ``p``'s least-distance problem into the buffers; return its ``data, lo``."""
        block = self._piece_block
        data, lo = ldp_piece(
            base_data,
            base_lo,
            hi,
            block.data_index,
            tick.pieces.values[p],
            tick.pieces.real[p],
            tick.margins[p],
            block.start,
            q,
            *self.kernel_buffers,
        )
        return data, lo

    def _ldp(
        self,
        data: FloatArray,
        q: FloatArray,
        lo: FloatArray,
        hi: FloatArray,
        changing: IntArray,
        changing_rows: IntArray,
    ) -> None:
        """Form the least-distance problem of a QP in the buffers (the changing rows)."""
        ldp_problem(
            data,
            q,
            lo,
            hi,
            self._row,
            self._col,
            self._rinv,
            changing,
            changing_rows,
            self._m,
            self._upper,
            self._lower,
            self._x_free,
        )

    def solve(
        self,
        solver: Any,
        q: FloatArray,
        lo: FloatArray,
        hi: FloatArray,
        data: FloatArray,
        limit: float,
        settings: dict[str, Any],
    ) -> QpResult:
        """Solve one QP (its least-distance problem); ``limit`` in [s] (0: none)."""
        self._ldp(data, q, lo, hi, self._changing, self._changing_rows)
        found = self.solve_formed(solver, limit, settings)
        if isinstance(found, QpResult):
            return found
        z, lam, own = found
        x, ax = ldp_solution(z, self._x_free, self._rinv, data, self._row, self._col, self._n_rows)
        return QpResult(x, "solved", True, lam, own, ax)

    def solve_formed(
        self, solver: Any, limit: float, settings: dict[str, Any]
    ) -> QpResult | tuple[FloatArray, FloatArray, float]:
        """Solve the problem in the buffers: ``(z, lam, own time)``, or the failure.

        Through DAQP's C function where this install has it, else ``solver``
        (``daqp.solve``); ``limit`` in [s] (0: none).
        """
        if self.c is None:
            return self._solve_wrapped(solver, limit, settings)
        flag, own = self.c.solve(limit)
        if flag <= 0:
            return _failed(flag, own)
        return self.c.x, self.c.lam.copy(), own

    def outcome(
        self,
        z: FloatArray,
        lam: FloatArray,
        data: FloatArray,
        lo: FloatArray,
        hi: FloatArray,
        tick: _Tick,
        p: int,
        n_checked: int,
        r_diag: FloatArray,
        search: SearchSettings,
    ) -> tuple[FloatArray, FloatArray, float, float, bool, NDArray[np.bool_]]:
        """Return :func:`~mpc4wis.tracker.kernels.ldp_outcome` of piece ``p``'s solution ``z``."""
        steer = self._steer_block
        out: tuple[FloatArray, FloatArray, float, float, bool, NDArray[np.bool_]] = ldp_outcome(
            z,
            lam,
            self._x_free,
            self._rinv,
            data,
            self._row,
            self._col,
            lo,
            hi,
            n_checked,
            tick.v0,
            tick.ref,
            self._weights,
            r_diag,
            self._piece_block.start,
            tick.pieces.real[p],
            search.active_tolerance_m_s,
            0 if steer is None else steer.start,
            0 if steer is None else steer.stop,
        )
        return out

    def _solve_wrapped(
        self, solver: Any, limit: float, settings: dict[str, Any]
    ) -> QpResult | tuple[FloatArray, FloatArray, float]:
        """Solve the buffers' problem through ``daqp.solve`` (see :meth:`solve_formed`)."""
        try:
            z, _, flag, info = solver(
                self._eye,
                self._zero,
                self._m,
                self._upper,
                self._lower,
                self._sense,
                time_limit=limit,
                **settings,
            )
        except (ValueError, RuntimeError) as exc:
            return QpResult(None, f"error: {exc}", False)
        own = _own_time(info)
        if flag <= 0:
            return _failed(flag, own)
        return np.asarray(z, dtype=np.float64), np.asarray(info["lam"], dtype=np.float64), own


def _own_time(info: dict[str, Any]) -> float:
    """Return DAQP's own time of one call (set-up and solve) in [s]."""
    return float(info.get("setup_time", 0.0)) + float(info.get("solve_time", 0.0))


def _failed(flag: int, own: float) -> QpResult:
    # a dual method's iterate is not primal feasible before the end: nothing to keep
    names = {fused.DAQP_INFEASIBLE: "infeasible", fused.DAQP_TIME_LIMIT: "time_limit"}
    return QpResult(None, names.get(flag, f"failed (exitflag {flag})"), False, solver_time_s=own)


class _FusedSearch:
    """The constant arguments of :func:`~mpc4wis.tracker.fused.daqp_tick` for a tracker.

    Made once; the arrays of each branch vector's pieces and steering check are kept per
    branch vector (as long as the tracker keeps its piece set).
    """

    def __init__(self, tracker: DaqpTracker, ldp: _LeastDistance) -> None:
        assert ldp.c is not None
        s, p, layout = tracker.search, tracker.problem, tracker.layout
        structs, res_f, res_i, slots, x, lam, set_f = ldp.c.compiled_call()
        # the clock of the budget: clock_gettime(CLOCK_MONOTONIC) into _timespec
        self._budget = s.time_budget_s
        self._timespec = np.zeros(2, dtype=np.int64)
        clock = np.zeros(3, dtype=np.uint64)
        if self._budget is not None:
            address = fused.clock_gettime_address()
            assert address is not None  # (the tracker asks can_run first)
            clock[:] = (address, time.CLOCK_MONOTONIC, self._timespec.ctypes.data)
        self._solver = (structs, res_f, res_i, slots, x, lam, clock, self._timespec, set_f)
        self._ldp = ldp.kernel_buffers
        base_data, base_lo, accel_row0 = tracker._base_args
        steer_index, steer_row0 = tracker._steer_args
        mx, my, singular2, steer_step = tracker._steer_geometry
        a = tracker._a_matrix
        self._base = (
            base_data,
            base_lo,
            tracker._base_hi,
            steer_index,
            mx,
            my,
            a.indptr,
            a.indices,
        )
        self._steer = tracker._steer
        limit, ratio, tan_pass, start, tan, start2, end2, short_way = self._steer.compiled_scalars
        fp = np.zeros(fused.N_FP)
        fp[fused.FP_MARGIN], fp[fused.FP_RAMP] = p.margin_m_s, p.margin_ramp_m_s
        fp[fused.FP_PIECE_TOL] = s.piece_tolerance_m_s
        fp[fused.FP_GAP], fp[fused.FP_GAP_ABS] = s.piece_gap, s.piece_gap_abs
        fp[fused.FP_FEASIBILITY], fp[fused.FP_ACTIVE] = (
            s.feasibility_tolerance,
            s.active_tolerance_m_s,
        )
        fp[fused.FP_SINGULAR2], fp[fused.FP_STEER_STEP] = singular2, steer_step
        fp[fused.FP_LIMIT], fp[fused.FP_PASS_RATIO], fp[fused.FP_TAN_PASS] = limit, ratio, tan_pass
        fp[fused.FP_START], fp[fused.FP_TAN] = start, tan
        fp[fused.FP_START2], fp[fused.FP_END2] = start2, end2
        steer = layout.blocks.get("steer")
        ip = np.zeros(fused.N_IP, dtype=np.int64)
        ip[fused.IP_PRUNE_BOUND], ip[fused.IP_MAX_PIECES] = s.prune_bound, s.max_pieces
        ip[fused.IP_EARLY_EXIT], ip[fused.IP_PRUNE_DOMINATED] = s.early_exit, s.prune_dominated
        ip[fused.IP_PASSES] = s.steer_passes
        ip[fused.IP_STEER_LIN] = p.steer_rate_linearisation
        ip[fused.IP_STEER_CHECK] = s.steer_rate_check
        ip[fused.IP_CHECKED] = tracker._checked_rows
        ip[fused.IP_ACCEL_ROW0], ip[fused.IP_STEER_ROW0] = accel_row0, steer_row0
        ip[fused.IP_PIECE_ROW0] = layout.blocks["piece"].start
        ip[fused.IP_STEER_START] = 0 if steer is None else steer.start
        ip[fused.IP_STEER_STOP] = 0 if steer is None else steer.stop
        ip[fused.IP_SHORT_WAY] = short_way
        ip[fused.IP_BUDGET] = self._budget is not None
        ip[fused.IP_DUAL_BOUND] = s.prune_dual_bound
        self._fp, self._ip = fp, ip
        self._clip = (tracker._accel_step, tracker.robot.max_body_velocity)
        self._piece_index = layout.blocks["piece"].data_index
        self._r_diag = tracker._r_diag
        self._per_key: dict[tuple[int, ...], tuple[Any, ...]] = {}

    @staticmethod
    def can_run(search: SearchSettings) -> bool:
        """Return True when this process can run the fused tick with these settings.

        A time budget needs ``clock_gettime`` (every Linux and macOS; not Windows).
        """
        return search.time_budget_s is None or fused.clock_gettime_address() is not None

    def _arrays(self, key: tuple[int, ...], pieces: PieceSet) -> tuple[Any, ...]:
        """Return the ``pieces``, ``limits`` and ``steer`` arguments of a branch vector."""
        kept = self._per_key.get(key)
        if kept is not None and kept[0] is pieces:
            return kept[1:]
        rows, real, inv_norm, reach = pieces.compiled_terms
        accel_step, vmax, weights = pieces.compiled_limits
        piece_args = (
            rows,
            real,
            inv_norm,
            reach,
            pieces.values,
            pieces.shared,
            weights,
            self._r_diag,
            self._piece_index,
        )
        limits = (accel_step, vmax, *self._clip)
        steer = self._steer.compiled_arrays(key)
        if len(self._per_key) > 64:
            self._per_key.clear()
        self._per_key[key] = (pieces, piece_args, limits, steer)
        return piece_args, limits, steer

    def run(
        self,
        start: float,
        key: tuple[int, ...],
        v0: FloatArray,
        ref: FloatArray,
        lin: FloatArray,
        pieces: PieceSet,
    ) -> tuple[_Tick, _Best | None, float, bool, FloatArray | None]:
        """Run one tick's search; return it as :meth:`Tracker._search` does, with its tick."""
        piece_args, limits, steer = self._arrays(key, pieces)
        if self._budget is not None:  # (the budget starts once the pieces exist)
            self._fp[fused.FP_DEADLINE] = time.clock_gettime(time.CLOCK_MONOTONIC) + self._budget
        info_i, info_f, horizon, dual, command, depth0 = fused.daqp_tick(
            self._solver,
            v0,
            ref,
            lin,
            piece_args,
            limits,
            self._base,
            self._ldp,
            steer,
            self._fp,
            self._ip,
        )
        # (two lists of Python numbers: one conversion each, not one per field)
        ints, floats = info_i.tolist(), info_f.tolist()
        found = bool(ints[fused.I_FOUND])
        counts = (ints[fused.I_SOLVED], floats[fused.F_SOLVER_S], bool(ints[fused.I_TRUNCATED]))
        reason = None if found else self._reason(info_i, info_f)
        tick = _Tick.of_fused(start, key, v0, ref, pieces, depth0, counts, reason)
        if not found:
            return tick, None, 1.0, False, None
        free = bool(ints[fused.I_STEER_FREE])
        best = _Best(floats[fused.F_COST], ints[fused.I_PIECE], horizon, "solved", dual, free)
        corrected = bool(ints[fused.I_CORRECTED])
        return tick, best, floats[fused.F_SCALE], corrected, command

    @staticmethod
    def _reason(info_i: NDArray[np.int64], info_f: FloatArray) -> str:
        """Return why the tick fell back, as :func:`fallback_reason` says it of the reasons."""
        if info_i[fused.I_REASONS] == 0 or info_i[fused.I_ALL_INFEASIBLE]:
            return fallback_reason(["infeasible"] * int(info_i[fused.I_REASONS]))
        code, flag = int(info_i[fused.I_FIRST_CODE]), int(info_i[fused.I_FIRST_FLAG])
        if code == fused.REASON_FAILED:
            first = _failed(flag, 0.0).status
        elif code == fused.REASON_NOT_FINITE:
            first = "solved"
        else:
            first = violation_reason("solved", float(info_f[fused.F_FIRST_VIOLATION]))
        return "failed: " + first
