r"""A whole DAQP tick in one compiled call: the piece search with DAQP called from it.

The tick of :class:`~mpc4wis.tracker.search.Tracker` on the kernels of
:mod:`mpc4wis.tracker.kernels` is a dozen compiled calls joined by Python: the ordering
of the pieces, the base problem, per piece its least-distance problem, DAQP's C function
and the solution's checks, then the steering passes and the exact steering check. On a
four-wheel robot at N = 10 that glue costs several times DAQP's own time. :func:`daqp_tick`
runs the same steps, in the same order and with the same kernels, in one call: DAQP's
``daqp_quadprog`` is called at its C address (:func:`call_void3`) on the structures
:class:`~mpc4wis.tracker.backends.daqp_c.CDaqp` made once, so nothing returns to the
interpreter between the solves.

It is the twin of the search of :meth:`Tracker.solve` for a DAQP tracker on the kernels,
and the tests compare the two tick by tick. A time budget (``time_budget_s``) is kept on
``clock_gettime(CLOCK_MONOTONIC)`` (:func:`call_clock`), the clock of Python's
``time.monotonic`` and ``time.perf_counter`` on Linux, where ``clock_gettime`` exists.
What it leaves to the caller: the input checks, the piece set, the default
linearisation, the solution object and the counters.
"""

from __future__ import annotations

import ctypes
import functools
import math
import time
from typing import Any

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from mpc4wis.geometry import FloatArray
from mpc4wis.tracker.kernels import (
    TIE_ABS,
    TIE_REL,
    base_problem,
    clipped_step,
    cost_vector,
    csc_product,
    dominated,
    dual_bound,
    ldp_outcome,
    ldp_piece,
    longest_step,
    piece_problem,
    rows_within,
    short_turns_within,
    steer_change,
    steps_within,
    tick_terms,
)

__all__ = [
    "REASON_FAILED",
    "REASON_NOT_FINITE",
    "REASON_VIOLATION",
    "call_clock",
    "call_void3",
    "clock_gettime_address",
    "daqp_tick",
]

#: Why a piece gave nothing usable: DAQP's exit flag was not a solution (its flag kept).
REASON_FAILED = 0
#: DAQP's solution was not finite.
REASON_NOT_FINITE = 1
#: DAQP's solution broke a row beyond the feasibility tolerance (the violation kept).
REASON_VIOLATION = 2

#: DAQP's exit flags for an infeasible problem and for a solve stopped at its time limit.
DAQP_INFEASIBLE, DAQP_TIME_LIMIT = -1, -7

# fp: the float settings of a tick (indices)
FP_MARGIN, FP_RAMP, FP_PIECE_TOL, FP_GAP, FP_GAP_ABS, FP_FEASIBILITY, FP_ACTIVE = range(7)
FP_SINGULAR2, FP_STEER_STEP, FP_LIMIT, FP_PASS_RATIO, FP_TAN_PASS, FP_START = range(7, 13)
FP_TAN, FP_START2, FP_END2, FP_DEADLINE = range(13, 17)
N_FP = 17
# ip: the integer settings of a tick (indices)
IP_PRUNE_BOUND, IP_MAX_PIECES, IP_EARLY_EXIT, IP_PRUNE_DOMINATED, IP_PASSES = range(5)
IP_STEER_LIN, IP_STEER_CHECK, IP_CHECKED, IP_ACCEL_ROW0, IP_STEER_ROW0 = range(5, 10)
IP_PIECE_ROW0, IP_STEER_START, IP_STEER_STOP, IP_SHORT_WAY, IP_BUDGET = range(10, 15)
IP_DUAL_BOUND = 15
N_IP = 16
# info_i: the integer results of a tick (indices)
I_FOUND, I_PIECE, I_SOLVED, I_STEER_FREE, I_CORRECTED = 0, 1, 2, 3, 4
I_REASONS, I_FIRST_CODE, I_FIRST_FLAG, I_ALL_INFEASIBLE, I_TRUNCATED = 5, 6, 7, 8, 9
N_INFO_I = 10
# info_f: the float results of a tick (indices)
F_COST, F_SOLVER_S, F_SCALE, F_FIRST_VIOLATION = 0, 1, 2, 3
N_INFO_F = 4


def _call_void3(typingctx: Any, function: Any, a: Any, b: Any, c: Any) -> Any:
    # the function and its arguments as integer addresses: nothing of ctypes (whose
    # function objects numba converts on every call) reaches the compiled code
    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        voidptr = cgutils.voidptr_t
        fnty = ir.FunctionType(ir.VoidType(), [voidptr, voidptr, voidptr])
        target = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(target, [builder.inttoptr(arg, voidptr) for arg in args[1:]])
        return context.get_dummy_value()

    return types.void(types.uint64, types.uint64, types.uint64, types.uint64), codegen


def _call_clock(typingctx: Any, function: Any, clock: Any, timespec: Any) -> Any:
    # clock_gettime(clockid_t, struct timespec *), its int result unused (a valid clock)
    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        int32 = ir.IntType(32)
        fnty = ir.FunctionType(int32, [int32, cgutils.voidptr_t])
        target = builder.inttoptr(args[0], fnty.as_pointer())
        clock_id = builder.trunc(args[1], int32)  # (clockid_t is an int)
        builder.call(target, [clock_id, builder.inttoptr(args[2], cgutils.voidptr_t)])
        return context.get_dummy_value()

    return types.void(function, clock, timespec), codegen


@functools.cache
def clock_gettime_address() -> int | None:
    """Return the address of this process's ``clock_gettime`` (None where it has none)."""
    if not hasattr(time, "CLOCK_MONOTONIC"):
        return None
    try:
        function = ctypes.CDLL(None).clock_gettime
    except (OSError, AttributeError, TypeError):
        return None
    address: int | None = ctypes.cast(function, ctypes.c_void_p).value
    return address


#: ``call_clock(f, clock_id, timespec)`` in compiled code: ``clock_gettime`` at address
#: ``f`` into the ``timespec`` at that address (uint64). Typed Any: only compiled code calls it.
call_clock: Any = intrinsic(_call_clock)

#: ``call_void3(f, a, b, c)`` in compiled code: call ``void f(void *, void *, void *)``,
#: all four given as integer addresses (uint64). Typed Any: only compiled code calls it.
call_void3: Any = intrinsic(_call_void3)


@njit(cache=True, nogil=True)
def _left(solver: tuple[Any, ...], fp: FloatArray, ip: np.ndarray) -> float:  # pragma: no cover
    """Return the time left of the tick's budget in [s] (inf with no budget)."""
    if not ip[IP_BUDGET]:
        return math.inf
    clock, timespec = solver[6], solver[7]
    call_clock(clock[0], clock[1], clock[2])
    return fp[FP_DEADLINE] - (timespec[0] + timespec[1] * 1e-9)


@njit(cache=True, nogil=True)
def _piece(  # pragma: no cover - compiled
    p: int,
    q: FloatArray,
    b_data: FloatArray,
    b_lo: FloatArray,
    b_hi: FloatArray,
    v0: FloatArray,
    ref: FloatArray,
    pieces: tuple[Any, ...],
    margins: FloatArray,
    solver: tuple[Any, ...],
    ldp: tuple[Any, ...],
    fp: FloatArray,
    ip: np.ndarray,
    info_i: np.ndarray,
    info_f: FloatArray,
) -> tuple[int, int, float, FloatArray, FloatArray, float, bool, np.ndarray, FloatArray]:
    """Build, solve, count and check piece ``p``: the twin of ``DaqpTracker._piece_outcome``.

    Returns ``(code, flag, violation, x, lam, cost, steer_free, active, data)``, ``code``
    -1 for a usable solution, else the ``REASON_*`` of why not, ``data`` the values of A
    of the piece's QP; the solve is counted in ``info_i`` and ``info_f`` (:func:`_count`).
    """
    _, real, _, _, values, _, weights, r_diag, piece_index = pieces
    structs, res_f, res_i, slots, z, lam, _, _, set_f = solver
    entry_row, entry_col, rinv, changing, changing_rows, m_out, upper, lower, x_free = ldp
    data, lo = ldp_piece(
        b_data,
        b_lo,
        b_hi,
        piece_index,
        values[p],
        real[p],
        margins[p],
        ip[IP_PIECE_ROW0],
        q,
        entry_row,
        entry_col,
        rinv,
        changing,
        changing_rows,
        m_out,
        upper,
        lower,
        x_free,
    )
    # DAQP's time limit: what is left of the budget (at least 10 µs), none without one
    set_f[slots[3]] = max(_left(solver, fp, ip), 1e-5) if ip[IP_BUDGET] else 0.0
    call_void3(structs[3], structs[0], structs[1], structs[2])
    flag = res_i[slots[0]]
    _count(info_i, info_f, flag, res_f[slots[1]] + res_f[slots[2]])
    empty = np.zeros(0)
    if flag <= 0:
        none = np.zeros((0, 0), dtype=np.bool_)
        return REASON_FAILED, flag, 0.0, empty, empty, 0.0, False, none, data
    x, _, viol, cost, steer_free, active = ldp_outcome(
        z,
        lam,
        x_free,
        rinv,
        data,
        entry_row,
        entry_col,
        lo,
        b_hi,
        ip[IP_CHECKED],
        v0,
        ref,
        weights,
        r_diag,
        ip[IP_PIECE_ROW0],
        real[p],
        fp[FP_ACTIVE],
        ip[IP_STEER_START],
        ip[IP_STEER_STOP],
    )
    if not math.isfinite(viol):  # (the kernel's mark of a solution that is not finite)
        return REASON_NOT_FINITE, flag, 0.0, empty, empty, 0.0, False, active, data
    if viol > fp[FP_FEASIBILITY]:
        return REASON_VIOLATION, flag, viol, empty, empty, 0.0, False, active, data
    return -1, flag, viol, x, lam.copy(), cost, steer_free, active, data


@njit(cache=True, nogil=True)
def _base(  # pragma: no cover - compiled
    v0: FloatArray, lin: FloatArray, base: tuple[Any, ...], fp: FloatArray, ip: np.ndarray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Return the base problem about ``lin`` (``kernels.base_problem``)."""
    base_data, base_lo, base_hi, steer_index, mx, my, _, _ = base
    return base_problem(
        base_data,
        base_lo,
        base_hi,
        ip[IP_ACCEL_ROW0],
        v0,
        lin,
        steer_index,
        ip[IP_STEER_ROW0],
        mx,
        my,
        fp[FP_SINGULAR2],
        fp[FP_STEER_STEP],
    )


@njit(cache=True, nogil=True)
def _within(  # pragma: no cover - compiled
    v0: FloatArray, v1: FloatArray, steer: tuple[Any, ...], fp: FloatArray, ip: np.ndarray
) -> bool:
    """Return ``SteerStep.within`` of a step (the twin of its compiled branch)."""
    m2, offset, free, centre, s_lo, s_hi, mc_re, mc_im = steer
    if ip[IP_SHORT_WAY] and short_turns_within(
        mc_re, mc_im, v0, v1, fp[FP_TAN_PASS], fp[FP_START]
    ):
        return True
    change = steer_change(m2, v0, v1, offset, free, centre, s_lo, s_hi, fp[FP_START2], fp[FP_END2])
    worst = 0.0
    for i in range(change.shape[0]):
        worst = max(worst, abs(change[i]))
    return worst / fp[FP_LIMIT] <= fp[FP_PASS_RATIO]


@njit(cache=True, nogil=True)
def daqp_tick(  # pragma: no cover - compiled
    solver: tuple[Any, ...],
    v0: FloatArray,
    ref: FloatArray,
    lin: FloatArray,
    pieces: tuple[Any, ...],
    limits: tuple[Any, ...],
    base: tuple[Any, ...],
    ldp: tuple[Any, ...],
    steer: tuple[Any, ...],
    fp: FloatArray,
    ip: np.ndarray,
) -> tuple[np.ndarray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Run one tick's piece search, steering passes and steering check on DAQP.

    Parameters
    ----------
    solver
        ``(structs, res_f, res_i, slots, z, lam, clock, timespec, set_f)``: the
        addresses of DAQP's result, problem and settings structures and of its
        ``daqp_quadprog`` (uint64, called with :func:`call_void3`), float64 and int32
        views of the result, the indices of its exit flag, solve and set-up times in
        them and of the settings' time limit, the solution and multiplier buffers the
        result points to; ``clock_gettime``'s address, the clock's id and the address
        of ``timespec`` (int64 [s, ns]) that it writes; a float64 view of the settings.
        ``fp[FP_DEADLINE]`` is the budget's end on that clock when ``ip[IP_BUDGET]``.
    v0, ref, lin
        (3,) start, (N, 3) reference and (N, 3) linearisation of the tick.
    pieces
        ``(rows, real, inv_norm, reach, values, shared, weights, r_diag, piece_index)``
        of the branch vector's :class:`~mpc4wis.tracker.pieces.PieceSet` and the layout.
    limits
        ``(accel_step, vmax, clip_step, clip_vmax)``: the pieces' accel step and velocity
        box, and those the command is clipped to.
    base
        ``(base_data, base_lo, base_hi, steer_index, mx, my, indptr, indices)``: the
        base problem's constant arrays and A's CSC structure.
    ldp
        The least-distance buffers of ``kernels.ldp_problem`` (from ``entry_row`` on).
    steer
        ``(m, offset, free, centre, lo, hi, mc_re, mc_im)`` of the exact steering check
        on the tick's branch vector.
    fp, ip
        The float and integer settings (the ``FP_*`` and ``IP_*`` indices).

    Returns
    -------
    tuple
        ``(info_i, info_f, horizon, dual, command, depth0)``: the integer and float
        results (``I_*``, ``F_*``), the best horizon (N, 3), its multipliers, the
        command (its first step clipped) and the depth of ``v0`` in every piece.
    """
    rows, real, inv_norm, reach, _, shared, weights, r_diag, piece_index = pieces
    entry_row, entry_col, rinv = ldp[0], ldp[1], ldp[2]
    accel_step, vmax, clip_step, clip_vmax = limits
    n_h = ref.shape[0]
    info_i = np.zeros(N_INFO_I, dtype=np.int64)
    info_f = np.zeros(N_INFO_F)
    info_i[I_ALL_INFEASIBLE] = 1
    depth0, order, margins, bound = tick_terms(
        rows,
        real,
        inv_norm,
        reach,
        ref,
        v0,
        fp[FP_MARGIN],
        fp[FP_RAMP],
        accel_step,
        vmax,
        weights,
        fp[FP_PIECE_TOL],
    )
    q = cost_vector(v0, ref, weights, r_diag)
    b_data, b_lo, b_hi = _base(v0, lin, base, fp, ip)
    skip = np.zeros(real.shape[0], dtype=np.bool_)
    found = False
    best_cost, best_p, gap_floor = math.inf, -1, math.inf
    lower = -math.inf  # a bound of every piece's cost (SearchSettings.prune_dual_bound)
    pending = False  # a solved piece whose bound is not taken yet: its cost, lam and data
    pend_cost, pend_lam, pend_data = 0.0, np.zeros(0), np.zeros(0)
    best_x, best_lam = np.zeros(3 * n_h), np.zeros(0)
    best_free = False
    for j in range(order.shape[0]):
        p = order[j]
        if skip[p]:
            continue
        if pending:  # (only once another piece is a candidate)
            bound_all = dual_bound(
                pend_cost, pend_lam, pend_data, entry_row, entry_col, piece_index, rinv
            )
            lower, pending = max(lower, bound_all), False
        if ip[IP_PRUNE_BOUND] and found and max(bound[p], lower) >= gap_floor:
            break  # neither this piece nor a later one (higher bounds) can win
        if ip[IP_MAX_PIECES] and info_i[I_SOLVED] >= ip[IP_MAX_PIECES] and found:
            break
        if info_i[I_SOLVED] and ip[IP_BUDGET] and _left(solver, fp, ip) <= 0.0:
            info_i[I_TRUNCATED] = 1  # with nothing usable yet, the tick decelerates
            break
        code, flag, viol, x, lam, cost, free, active, data = _piece(
            p, q, b_data, b_lo, b_hi, v0, ref, pieces, margins, solver, ldp, fp, ip, info_i, info_f
        )
        if code >= 0:
            _note(info_i, info_f, code, flag, viol)
            continue
        if not found or cost < best_cost - (TIE_REL * abs(best_cost) + TIE_ABS):
            found, best_cost, best_p, best_x, best_lam, best_free = True, cost, p, x, lam, free
            gap_floor = cost * (1.0 - fp[FP_GAP]) - fp[FP_GAP_ABS]
        if ip[IP_EARLY_EXIT] and not active.any():
            break  # optimal without the smooth set, so for every piece
        if ip[IP_PRUNE_BOUND] and ip[IP_DUAL_BOUND]:
            pending, pend_cost, pend_lam, pend_data = True, cost, lam, data
        if ip[IP_PRUNE_DOMINATED]:
            skip |= dominated(shared[p], active, margins, p)
    command = np.zeros(3)
    scale = 1.0
    if found and ip[IP_STEER_LIN] and ip[IP_PASSES] > 1:
        best_cost, best_x, best_lam, best_free = _relinearise(
            best_p,
            best_cost,
            best_x,
            best_lam,
            best_free,
            q,
            v0,
            ref,
            pieces,
            margins,
            solver,
            base,
            ldp,
            fp,
            ip,
            info_i,
            info_f,
        )
    if found:
        command = clipped_step(v0, best_x[:3], clip_step, clip_vmax)
    if found and ip[IP_STEER_CHECK] and not _within(v0, command, steer, fp, ip):
        info_i[I_CORRECTED] = 1
        m2 = steer[0]
        t = longest_step(m2, v0, command, fp[FP_TAN], fp[FP_START2])
        checked = False
        if ip[IP_STEER_LIN] and ip[IP_BUDGET] and _left(solver, fp, ip) <= 0.0:
            info_i[I_TRUNCATED] = 1  # no steering pass: the step is shortened
        elif ip[IP_STEER_LIN]:
            lin2 = np.empty((n_h, 3))
            for k in range(n_h):
                for c in range(3):
                    lin2[k, c] = v0[c] + t * (best_x[3 * k + c] - v0[c])
            s_data, s_lo, s_hi = _base(v0, lin2, base, fp, ip)
            code, _, _, x, lam, cost, free, _, _ = _piece(
                best_p,
                q,
                s_data,
                s_lo,
                s_hi,
                v0,
                ref,
                pieces,
                margins,
                solver,
                ldp,
                fp,
                ip,
                info_i,
                info_f,
            )
            if code < 0:
                best_cost, best_x, best_lam, best_free = cost, x, lam, free
                command = clipped_step(v0, best_x[:3], clip_step, clip_vmax)
                if _within(v0, command, steer, fp, ip):
                    checked = True
                else:
                    t = longest_step(m2, v0, command, fp[FP_TAN], fp[FP_START2])
        if not checked:
            shortened = np.empty(3)
            for c in range(3):
                shortened[c] = v0[c] + t * (command[c] - v0[c])
            scale = t if _within(v0, shortened, steer, fp, ip) else 0.0
    info_i[I_FOUND] = found
    info_i[I_PIECE] = best_p
    info_i[I_STEER_FREE] = best_free
    info_f[F_COST] = best_cost
    info_f[F_SCALE] = scale
    return info_i, info_f, best_x.reshape((n_h, 3)), best_lam, command, depth0


@njit(cache=True, nogil=True)
def _count(  # pragma: no cover - compiled
    info_i: np.ndarray, info_f: FloatArray, flag: int, own: float
) -> None:
    """Count one solve: its number, the solver's time, a time limit hit."""
    info_i[I_SOLVED] += 1
    info_f[F_SOLVER_S] += own
    if flag == DAQP_TIME_LIMIT:
        info_i[I_TRUNCATED] = 1


@njit(cache=True, nogil=True)
def _note(  # pragma: no cover - compiled
    info_i: np.ndarray, info_f: FloatArray, code: int, flag: int, viol: float
) -> None:
    """Note why a piece of the search gave nothing usable (the first reason is kept)."""
    if info_i[I_REASONS] == 0:
        info_i[I_FIRST_CODE] = code
        info_i[I_FIRST_FLAG] = flag
        info_f[F_FIRST_VIOLATION] = viol
    info_i[I_REASONS] += 1
    if not (code == REASON_FAILED and flag == DAQP_INFEASIBLE):
        info_i[I_ALL_INFEASIBLE] = 0


@njit(cache=True, nogil=True)
def _relinearise(  # pragma: no cover - compiled
    p: int,
    cost: float,
    x: FloatArray,
    lam: FloatArray,
    free: bool,
    q: FloatArray,
    v0: FloatArray,
    ref: FloatArray,
    pieces: tuple[Any, ...],
    margins: FloatArray,
    solver: tuple[Any, ...],
    base: tuple[Any, ...],
    ldp: tuple[Any, ...],
    fp: FloatArray,
    ip: np.ndarray,
    info_i: np.ndarray,
    info_f: FloatArray,
) -> tuple[float, FloatArray, FloatArray, bool]:
    """Run more steering passes on the chosen piece (the twin of ``Tracker._relinearise``)."""
    _, real, _, _, values, _, _, _, piece_index = pieces
    _, _, _, _, mx, my, indptr, indices = base
    n_h = ref.shape[0]
    for _ in range(ip[IP_PASSES] - 1):
        horizon = x.reshape((n_h, 3))
        if free and steps_within(v0, horizon, mx, my, fp[FP_SINGULAR2], fp[FP_STEER_STEP]):
            break
        b_data, b_lo, b_hi = _base(v0, horizon, base, fp, ip)
        if free:
            data, lo = piece_problem(
                b_data, b_lo, piece_index, values[p], real[p], margins[p], ip[IP_PIECE_ROW0]
            )
            ax = csc_product(data, indptr, indices, x, b_lo.shape[0])
            if rows_within(ax, lo, b_hi, ip[IP_STEER_START], ip[IP_STEER_STOP], 1e-9):
                break
        if ip[IP_BUDGET] and _left(solver, fp, ip) <= 0.0:
            info_i[I_TRUNCATED] = 1
            break
        code, _, _, x1, lam1, cost1, free1, _, _ = _piece(
            p, q, b_data, b_lo, b_hi, v0, ref, pieces, margins, solver, ldp, fp, ip, info_i, info_f
        )
        if code >= 0:
            break  # the last good horizon stands
        moved = 0.0
        for i in range(x.shape[0]):
            moved = max(moved, abs(x1[i] - x[i]))
        cost, x, lam, free = cost1, x1, lam1, free1
        if moved < fp[FP_ACTIVE]:
            break
    return cost, x, lam, free
