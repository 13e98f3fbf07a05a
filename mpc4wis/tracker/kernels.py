r"""Compiled kernels of the tracker's tick (numba), each the twin of a numpy reference.

A tracker tick is a few hundred small numpy calls; on four wheels and a horizon of ten
each costs more in dispatch than in arithmetic. The kernels here do the per-tick work
of the hot path in one compiled call each, writing into buffers their caller owns:

:func:`steer_block`
    the linearised steering-rate rows (values and bounds), the twin of
    :meth:`mpc4wis.tracker.problem.QpLayout.steer_rows`;
:func:`ldp_problem` and :func:`ldp_solution`
    the tracker QP as the least-distance problem that DAQP solves internally (see
    below), the twin of handing the QP to DAQP as it is;
:func:`short_turns_within`
    the cheap sufficient test of :meth:`mpc4wis.tracker.steering.SteerStep.within`.

The numpy versions stay the reference: the tests compare every kernel with its twin on
random inputs, and ``TrackerSettings.of(compiled=False)`` (``SearchSettings.compiled``)
runs the tracker on the references. The two agree to rounding; a wheel whose contact
speed is within rounding of ``steer_singular_speed_m_s`` can have its steering row on
one side and not on the other (a product and a loop sum round differently), and a
contact direction exactly opposite a range's centre (a zero component whose sign the two
round differently) is taken to either end of the range.

The least-distance problem
    DAQP solves ``min 1/2 x^T H x + f^T x, l <= A x <= u`` by factoring ``H = R^T R``
    and solving for ``z = R x + R^{-T} f``: ``min 1/2 |z|^2, l - A x_u <= M z <= u - A
    x_u`` with ``M = A R^{-1}`` and ``x_u = -H^{-1} f``. Its set-up forms ``M`` densely
    for every row (``n^2/2`` products per row), most of its time on the tracker's QPs.
    ``H`` is the same in every tick, and each row of ``A`` has three or six entries, so
    :func:`ldp_problem` forms ``M`` from the sparse rows and a ``R^{-1}`` computed once
    (six rows of ``R^{-1}`` per row instead of a dense product) and hands DAQP the
    least-distance problem itself (``H = I``, for which DAQP skips the factorisation and
    the product). The iterations are those DAQP would make on the QP; the solution
    agrees to rounding (``x = R^{-1} z + x_u``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mpc4wis.geometry import FloatArray

__all__ = [
    "DAQP_INF",
    "HALF_TURN_TOL_RAD",
    "TIE_ABS",
    "TIE_REL",
    "active_rows",
    "base_problem",
    "clipped_step",
    "cost_vector",
    "csc_product",
    "dominated",
    "dual_bound",
    "horizon_cost",
    "ldp_outcome",
    "ldp_piece",
    "ldp_problem",
    "ldp_solution",
    "longest_step",
    "margin_targets",
    "max_violation",
    "piece_bounds",
    "piece_depths",
    "piece_problem",
    "rows_within",
    "short_turns_within",
    "steer_block",
    "steer_change",
    "steps_within",
    "tick_terms",
]

#: DAQP's infinity: a bound at or beyond it is absent.
DAQP_INF = 1e30
#: Cost difference below which two pieces of a tick tie: relative and absolute part (a tie,
#: closer than solver accuracy at tight tolerances, keeps the piece tried first).
TIE_REL, TIE_ABS = 1e-6, 1e-5
_TWO_PI = 2.0 * math.pi
#: A step's wheel-angle change this close to a half turn [rad] counts as +π: a contact
#: velocity that reverses over a step wraps to ±π by rounding alone, and the steering
#: row's bounds follow that sign, so both twins must pick the same one.
HALF_TURN_TOL_RAD = 1e-9


@njit(cache=True, nogil=True)
def _wrap(angle: float) -> float:  # pragma: no cover - compiled
    # as mpc4wis.geometry.wrap_angles: pi - ((pi - a) mod 2 pi), Python's modulo
    return math.pi - ((math.pi - angle) % _TWO_PI)


@njit(cache=True, nogil=True)
def _step_angle(angle: float) -> float:  # pragma: no cover - compiled
    # as QpLayout._angle_steps: wrapped, a half turn within HALF_TURN_TOL_RAD always +pi
    out = _wrap(angle)
    return math.pi if abs(out) > math.pi - HALF_TURN_TOL_RAD else out


@njit(cache=True, nogil=True)
def steer_block(  # pragma: no cover - compiled
    v0: FloatArray,
    lin: FloatArray,
    mx: FloatArray,
    my: FloatArray,
    singular2: float,
    steer_step: float,
    values: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
) -> None:
    """Write the steering block's values and bounds into ``values``, ``lo``, ``hi``.

    Parameters
    ----------
    v0
        (3,) present velocity.
    lin
        (N, 3) linearisation horizon.
    mx, my
        (n_w, 3) rows giving each wheel's contact velocity ``u_x = mx·v``, ``u_y = my·v``.
    singular2
        Squared contact speed below which a wheel has no steering row in [(m/s)^2].
    steer_step
        Largest steering change of one step in [rad].
    values
        (3·N·n_w + 3·(N-1)·n_w,) out: the rows at ``v_k``, then those at ``v_{k-1}``.
    lo, hi
        (N·n_w,) out: the rows' bounds (``∓inf`` where a row is inactive).
    """
    n_h, n_w = lin.shape[0], mx.shape[0]
    ux = np.empty((n_h + 1, n_w))
    uy = np.empty((n_h + 1, n_w))
    for k in range(n_h + 1):
        p0, p1, p2 = (
            (v0[0], v0[1], v0[2]) if k == 0 else (lin[k - 1, 0], lin[k - 1, 1], lin[k - 1, 2])
        )
        for i in range(n_w):
            ux[k, i] = p0 * mx[i, 0] + p1 * mx[i, 1] + p2 * mx[i, 2]
            uy[k, i] = p0 * my[i, 0] + p1 * my[i, 1] + p2 * my[i, 2]
    grad = np.zeros((n_h + 1, n_w, 3))
    ok = np.empty((n_h + 1, n_w), dtype=np.bool_)
    theta = np.empty((n_h + 1, n_w))
    g0 = np.empty((n_h + 1, n_w))
    norm2 = np.empty((n_h + 1, n_w))
    for k in range(n_h + 1):
        for i in range(n_w):
            x, y = ux[k, i], uy[k, i]
            s2 = x * x + y * y
            ok[k, i] = s2 > singular2
            inv2 = 1.0 / s2 if ok[k, i] else 0.0
            theta[k, i] = math.atan2(y, x)
            for j in range(3):
                grad[k, i, j] = (x * my[i, j] - y * mx[i, j]) * inv2
            g = grad[k, i]
            g0[k, i] = g[0] * v0[0] + g[1] * v0[1] + g[2] * v0[2]
            norm2[k, i] = g[0] * g[0] + g[1] * g[1] + g[2] * g[2]
    now = 3 * n_h * n_w
    for k in range(n_h):
        for i in range(n_w):
            r = k * n_w + i
            active = ok[k + 1, i] and ok[k, i]
            offset = _step_angle(theta[k + 1, i] - theta[k, i]) if active else 0.0
            hold = offset + g0[k + 1, i]
            scale2 = norm2[k + 1, i]
            if k > 0:
                hold -= g0[k, i]
                scale2 = max(scale2, norm2[k, i])
            limit = max(steer_step, abs(hold) + 0.1 * steer_step)
            inv = 1.0 / math.sqrt(scale2) if active else 0.0
            for j in range(3):
                values[3 * r + j] = grad[k + 1, i, j] * inv
                if k > 0:
                    values[now + 3 * (r - n_w) + j] = -grad[k, i, j] * inv
            lo[r] = (-limit - offset) * inv if active else -np.inf
            hi[r] = (limit - offset) * inv if active else np.inf


@njit(cache=True, nogil=True)
def ldp_problem(  # pragma: no cover - compiled
    data: FloatArray,
    q: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    entry_row: np.ndarray,
    entry_col: np.ndarray,
    rinv: FloatArray,
    changing: np.ndarray,
    changing_rows: np.ndarray,
    m_out: FloatArray,
    upper: FloatArray,
    lower: FloatArray,
    x_free: FloatArray,
) -> None:
    """Write the least-distance problem of a QP into ``m_out``, ``upper``, ``lower``.

    Parameters
    ----------
    data
        (nnz,) the values of A, in the order of ``entry_row`` / ``entry_col``.
    q
        (n,) linear cost term.
    lo, hi
        (m,) bounds of the rows (``±inf`` where absent).
    entry_row, entry_col
        (nnz,) row and column of every entry of ``data``.
    rinv
        (n, n) upper-triangular ``R^{-1}`` of ``H = R^T R``.
    changing, changing_rows
        The entries of ``data`` that change between QPs and their rows: only these rows
        of ``m_out`` are formed; the others hold ``A R^{-1}`` from an earlier call
        (formed once, with every row in ``changing_rows``).
    m_out
        (m, n) in/out: ``M = A R^{-1}``; a changing row with no entry becomes the unit
        row ``e_0`` with both bounds at :data:`DAQP_INF` (never active), so that DAQP's
        row normalisation never divides by zero.
    upper, lower
        (m,) out: the bounds less ``A x_u``, clipped to ``±DAQP_INF``.
    x_free
        (n,) out: the unconstrained optimum ``x_u = -H^{-1} q``.
    """
    n, m = rinv.shape[0], lo.shape[0]
    w = np.empty(n)
    for i in range(n):  # w = R^{-T} q (R^{-1} upper triangular)
        s = 0.0
        for j in range(i + 1):
            s += rinv[j, i] * q[j]
        w[i] = s
    for i in range(n):  # x_u = -R^{-1} w
        s = 0.0
        for j in range(i, n):
            s += rinv[i, j] * w[j]
        x_free[i] = -s
    shift = np.zeros(m)
    for e in range(data.shape[0]):
        shift[entry_row[e]] += data[e] * x_free[entry_col[e]]
    empty = np.zeros(m, dtype=np.bool_)
    for r in changing_rows:
        m_out[r, :] = 0.0
        empty[r] = True
    for e in changing:
        a = data[e]
        if a != 0.0:
            r, c = entry_row[e], entry_col[e]
            empty[r] = False
            for j in range(c, n):
                m_out[r, j] += a * rinv[c, j]
    for r in range(m):
        if empty[r]:
            m_out[r, 0] = 1.0
            upper[r], lower[r] = DAQP_INF, -DAQP_INF
        else:
            upper[r] = min(hi[r] - shift[r], DAQP_INF)
            lower[r] = max(lo[r] - shift[r], -DAQP_INF)


@njit(cache=True, nogil=True)
def ldp_solution(  # pragma: no cover - compiled
    z: FloatArray,
    x_free: FloatArray,
    rinv: FloatArray,
    data: FloatArray,
    entry_row: np.ndarray,
    entry_col: np.ndarray,
    m: int,
) -> tuple[FloatArray, FloatArray]:
    """Return ``x = R^{-1} z + x_u`` and ``A x`` (m,) from the least-distance solution."""
    n = z.shape[0]
    x = np.empty(n)
    for i in range(n):
        s = x_free[i]
        for j in range(i, n):
            s += rinv[i, j] * z[j]
        x[i] = s
    ax = np.zeros(m)
    for e in range(data.shape[0]):
        ax[entry_row[e]] += data[e] * x[entry_col[e]]
    return x, ax


@njit(cache=True, nogil=True)
def short_turns_within(  # pragma: no cover - compiled
    mc_re: FloatArray,
    mc_im: FloatArray,
    v0: FloatArray,
    v1: FloatArray,
    tan_pass: float,
    start: float,
) -> bool:
    """Return True when every wheel's short turn from ``v0`` to ``v1`` is within the limit.

    The test of :meth:`~mpc4wis.tracker.steering.SteerStep.within`: with ``z = u_x +
    i·u_y`` (rows ``mc_re + i·mc_im``), ``w = z_1·conj(z_0)`` fails where ``|Im w| >
    tan_pass·Re w`` and ``|z_0| >= start``.
    """
    for i in range(mc_re.shape[0]):
        x0 = mc_re[i, 0] * v0[0] + mc_re[i, 1] * v0[1] + mc_re[i, 2] * v0[2]
        y0 = mc_im[i, 0] * v0[0] + mc_im[i, 1] * v0[1] + mc_im[i, 2] * v0[2]
        x1 = mc_re[i, 0] * v1[0] + mc_re[i, 1] * v1[1] + mc_re[i, 2] * v1[2]
        y1 = mc_im[i, 0] * v1[0] + mc_im[i, 1] * v1[1] + mc_im[i, 2] * v1[2]
        re = x1 * x0 + y1 * y0
        im = y1 * x0 - x1 * y0
        if abs(im) > tan_pass * re and math.hypot(x0, y0) >= start:
            return False
    return True


@njit(cache=True, nogil=True)
def max_violation(  # pragma: no cover - compiled
    ax: FloatArray, lo: FloatArray, hi: FloatArray, n: int
) -> float:
    """Return the largest violation of ``lo <= ax <= hi`` over the first ``n`` rows (>= 0)."""
    worst = 0.0
    for r in range(n):
        worst = max(worst, lo[r] - ax[r], ax[r] - hi[r])
    return worst


@njit(cache=True, nogil=True)
def rows_within(  # pragma: no cover - compiled
    ax: FloatArray, lo: FloatArray, hi: FloatArray, start: int, stop: int, tol: float
) -> bool:
    """Return True when ``lo - tol <= ax <= hi + tol`` on rows ``[start, stop)``."""
    for r in range(start, stop):  # noqa: SIM110 (a loop compiles; a generator does not)
        if ax[r] < lo[r] - tol or ax[r] > hi[r] + tol:
            return False
    return True


@njit(cache=True, nogil=True)
def horizon_cost(  # pragma: no cover - compiled
    v0: FloatArray,
    ref: FloatArray,
    horizon: FloatArray,
    weights: FloatArray,
    r_diag: FloatArray,
) -> float:
    """Return the tracking cost J of a horizon (N, 3), as ``QpLayout.cost``."""
    track = 0.0
    smooth = 0.0
    for k in range(horizon.shape[0]):
        for j in range(3):
            e = horizon[k, j] - ref[k, j]
            track += weights[k, j] * e * e
            d = horizon[k, j] - (v0[j] if k == 0 else horizon[k - 1, j])
            smooth += r_diag[j] * d * d
    return track + smooth


@njit(cache=True, nogil=True)
def dual_bound(  # pragma: no cover - compiled
    cost: float,
    lam: FloatArray,
    data: FloatArray,
    entry_row: np.ndarray,
    entry_col: np.ndarray,
    piece_index: np.ndarray,
    rinv: FloatArray,
) -> float:
    """Return a lower bound of every piece's cost from one piece's optimum.

    The twin of :meth:`~mpc4wis.tracker.problem.QpLayout.dual_bound`: ``cost - |R^{-T}
    A_p^T lam_p|^2 / 2`` over the piece block's entries ``piece_index`` of A (values
    ``data``, rows ``entry_row``, columns ``entry_col``), ``rinv`` the upper triangular
    ``R^{-1}`` of ``P = R^T R``.
    """
    n = rinv.shape[0]
    w = np.zeros(n)
    for e in piece_index:
        w[entry_col[e]] += data[e] * lam[entry_row[e]]
    total = 0.0
    for j in range(n):
        v = 0.0
        for i in range(j + 1):  # (R^{-1} is upper triangular)
            v += rinv[i, j] * w[i]
        total += v * v
    return cost - 0.5 * total


@njit(cache=True, nogil=True)
def piece_depths(  # pragma: no cover - compiled
    rows: FloatArray, real: np.ndarray, v: FloatArray
) -> FloatArray:
    """Return (P,) ``min_rows a·v`` of every piece (rows (P, m_p, 3); inf with no row)."""
    n_p, m_p = real.shape
    out = np.full(n_p, np.inf)
    for p in range(n_p):
        for i in range(m_p):
            if real[p, i]:
                a = rows[p, i]
                out[p] = min(out[p], a[0] * v[0] + a[1] * v[1] + a[2] * v[2])
    return out


@njit(cache=True, nogil=True)
def piece_bounds(  # pragma: no cover - compiled
    rows: FloatArray,
    real: np.ndarray,
    inv_norm: FloatArray,
    ref: FloatArray,
    v0: FloatArray,
    margin: FloatArray,
    accel_step: FloatArray,
    vmax: FloatArray,
    weights: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Return the reference's depth in each piece (P,) and a cost lower bound (P,).

    The twin of :meth:`mpc4wis.tracker.pieces.PieceSet.reference_terms` (its notes).
    """
    n_p, m_p = real.shape
    n_h = ref.shape[0]
    box = np.empty(n_h)
    for k in range(n_h):
        s = 0.0
        for j in range(3):
            reach = (k + 1.0) * accel_step[j]
            upper = min(v0[j] + reach, vmax[j])
            lower = min(max(v0[j] - reach, -vmax[j]), upper)
            d = min(max(ref[k, j], lower), upper) - ref[k, j]
            s += weights[k, j] * d * d
        box[k] = s
    depth = np.full(n_p, np.inf)
    bound = np.zeros(n_p)
    for p in range(n_p):
        total = 0.0
        for k in range(n_h):
            half = 0.0
            for i in range(m_p):
                if not real[p, i]:
                    continue
                a = rows[p, i]
                proj = a[0] * ref[k, 0] + a[1] * ref[k, 1] + a[2] * ref[k, 2]
                depth[p] = min(depth[p], proj)
                out = min(proj - margin[p, k], 0.0)
                half = max(half, out * out * inv_norm[p, i, k])
            total += max(half, box[k])
        bound[p] = total * (1.0 - 1e-9)
    return depth, bound


@njit(cache=True, nogil=True)
def steps_within(  # pragma: no cover - compiled
    v0: FloatArray,
    horizon: FloatArray,
    mx: FloatArray,
    my: FloatArray,
    singular2: float,
    steer_step: float,
) -> bool:
    """Return True when no wheel turns by more than ``steer_step`` per step of a horizon.

    The twin of :meth:`mpc4wis.tracker.problem.QpLayout.steer_within_step`.
    """
    n_h, n_w = horizon.shape[0], mx.shape[0]
    for i in range(n_w):
        px = mx[i, 0] * v0[0] + mx[i, 1] * v0[1] + mx[i, 2] * v0[2]
        py = my[i, 0] * v0[0] + my[i, 1] * v0[1] + my[i, 2] * v0[2]
        for k in range(n_h):
            v = horizon[k]
            x = mx[i, 0] * v[0] + mx[i, 1] * v[1] + mx[i, 2] * v[2]
            y = my[i, 0] * v[0] + my[i, 1] * v[1] + my[i, 2] * v[2]
            active = px * px + py * py > singular2 and x * x + y * y > singular2
            if active and abs(_wrap(math.atan2(y, x) - math.atan2(py, px))) > steer_step:
                return False
            px, py = x, y
    return True


@njit(cache=True, nogil=True)
def clipped_step(  # pragma: no cover - compiled
    v0: FloatArray, v1: FloatArray, step: FloatArray, vmax: FloatArray
) -> FloatArray:
    """Return ``v1`` clipped to one accel step from ``v0`` and to the velocity box."""
    out = np.empty(3)
    for j in range(3):
        c = min(max(v1[j], v0[j] - step[j]), v0[j] + step[j])
        out[j] = min(max(c, -vmax[j]), vmax[j])
    return out


@njit(cache=True, nogil=True)
def cost_vector(  # pragma: no cover - compiled
    v0: FloatArray, ref: FloatArray, weights: FloatArray, r_diag: FloatArray
) -> FloatArray:
    """Return the linear cost term ``q`` (3N,), as ``QpLayout.cost_vector``."""
    n_h = ref.shape[0]
    q = np.empty(3 * n_h)
    for k in range(n_h):
        for j in range(3):
            q[3 * k + j] = -2.0 * (weights[k, j] * ref[k, j])
    for j in range(3):
        q[j] -= 2.0 * r_diag[j] * v0[j]
    return q


@njit(cache=True, nogil=True)
def margin_targets(  # pragma: no cover - compiled
    ref: FloatArray, margin: float, ramp: float
) -> FloatArray:
    """Return the (N,) depth asked of each step, as ``QpLayout.margin_targets``."""
    n_h = ref.shape[0]
    out = np.empty(n_h)
    for k in range(n_h):
        speed = math.sqrt(ref[k, 0] ** 2 + ref[k, 1] ** 2 + ref[k, 2] ** 2)
        out[k] = margin * min(1.0, speed / ramp)
    return out


@njit(cache=True, nogil=True)
def piece_problem(  # pragma: no cover - compiled
    base_data: FloatArray,
    base_lo: FloatArray,
    data_index: np.ndarray,
    values: FloatArray,
    real: np.ndarray,
    margins: FloatArray,
    row0: int,
) -> tuple[FloatArray, FloatArray]:
    """Return fresh A values and lower bounds with a piece's rows and margins set.

    ``values`` (nnz of the piece block,) go to ``data_index``; the block's lower bounds
    from row ``row0`` on are ``margins[k]`` on the piece's real rows and ``-inf`` on its
    padding, step by step.
    """
    data = base_data.copy()
    for e in range(data_index.shape[0]):
        data[data_index[e]] = values[e]
    lo = base_lo.copy()
    m_p = real.shape[0]
    for k in range(margins.shape[0]):
        for i in range(m_p):
            lo[row0 + k * m_p + i] = margins[k] if real[i] else -np.inf
    return data, lo


@njit(cache=True, nogil=True)
def active_rows(  # pragma: no cover - compiled
    ax: FloatArray, lo: FloatArray, row0: int, real: np.ndarray, n_h: int, tol: float
) -> np.ndarray:
    """Return (N, m_p) True where a real row of a piece block is active (slack <= tol)."""
    m_p = real.shape[0]
    out = np.zeros((n_h, m_p), dtype=np.bool_)
    for k in range(n_h):
        for i in range(m_p):
            r = row0 + k * m_p + i
            out[k, i] = real[i] and ax[r] - lo[r] <= tol
    return out


@njit(cache=True, nogil=True)
def dominated(  # pragma: no cover - compiled
    shared: np.ndarray, active: np.ndarray, margins: FloatArray, p: int
) -> np.ndarray:
    """Return (P,) True for the pieces piece ``p``'s solution dominates.

    The twin of :meth:`mpc4wis.tracker.pieces.PieceSet.dominated`: ``shared`` (m_p, P)
    says which pieces have each row of piece ``p``, ``active`` (N, m_p) which rows are
    active at which steps, ``margins`` (P, N) the depth each piece asks.
    """
    n_h, m_p = active.shape
    n_p = margins.shape[0]
    rows = np.zeros(m_p, dtype=np.bool_)
    steps = np.zeros(n_h, dtype=np.bool_)
    for k in range(n_h):
        for i in range(m_p):
            if active[k, i]:
                rows[i] = True
                steps[k] = True
    out = np.ones(n_p, dtype=np.bool_)
    for q in range(n_p):
        for i in range(m_p):
            if rows[i] and not shared[i, q]:
                out[q] = False
                break
        if out[q]:
            for k in range(n_h):
                if steps[k] and margins[q, k] < margins[p, k]:
                    out[q] = False
                    break
    return out


@njit(cache=True, nogil=True)
def ldp_piece(  # pragma: no cover - compiled
    base_data: FloatArray,
    base_lo: FloatArray,
    hi: FloatArray,
    data_index: np.ndarray,
    values: FloatArray,
    real: np.ndarray,
    margins: FloatArray,
    row0: int,
    q: FloatArray,
    entry_row: np.ndarray,
    entry_col: np.ndarray,
    rinv: FloatArray,
    changing: np.ndarray,
    changing_rows: np.ndarray,
    m_out: FloatArray,
    upper: FloatArray,
    lower: FloatArray,
    x_free: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Return a piece's A values and lower bounds, its least-distance problem in the buffers.

    :func:`piece_problem` then :func:`ldp_problem` in one call.
    """
    data, lo = piece_problem(base_data, base_lo, data_index, values, real, margins, row0)
    ldp_problem(
        data,
        q,
        lo,
        hi,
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
    return data, lo


@njit(cache=True, nogil=True)
def ldp_outcome(  # pragma: no cover - compiled
    z: FloatArray,
    lam: FloatArray,
    x_free: FloatArray,
    rinv: FloatArray,
    data: FloatArray,
    entry_row: np.ndarray,
    entry_col: np.ndarray,
    lo: FloatArray,
    hi: FloatArray,
    n_checked: int,
    v0: FloatArray,
    ref: FloatArray,
    weights: FloatArray,
    r_diag: FloatArray,
    piece_row0: int,
    real: np.ndarray,
    active_tol: float,
    steer_start: int,
    steer_stop: int,
) -> tuple[FloatArray, FloatArray, float, float, bool, np.ndarray]:
    """Return what the tracker needs of a least-distance solution ``z``, in one call.

    ``(x, A x, violation, cost, steer_free, active)``: the QP's solution
    (:func:`ldp_solution`), its largest violation over the first ``n_checked`` rows
    (infinite when ``x`` is not finite), its cost J (:func:`horizon_cost`), whether no
    steering row is active (:func:`rows_within` with ``-active_tol``) and the (N, m_p)
    rows of the piece block that bind: active (:func:`active_rows`) with a nonzero
    multiplier in ``lam`` (an active row whose multiplier is zero, e.g. ``a·v_k >= 0``
    at a ``v_k = 0`` that the accel rows impose, does not shape the solution).
    """
    x, ax = ldp_solution(z, x_free, rinv, data, entry_row, entry_col, lo.shape[0])
    n_h = ref.shape[0]
    finite = True
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            finite = False
    viol = max_violation(ax, lo, hi, n_checked) if finite else np.inf
    cost = horizon_cost(v0, ref, x.reshape((n_h, 3)), weights, r_diag)
    steer_free = rows_within(ax, lo, hi, steer_start, steer_stop, -active_tol)
    active = active_rows(ax, lo, piece_row0, real, n_h, active_tol)
    m_p = real.shape[0]
    for k in range(n_h):
        for i in range(m_p):
            if active[k, i] and lam[piece_row0 + k * m_p + i] == 0.0:
                active[k, i] = False
    return x, ax, viol, cost, steer_free, active


@njit(cache=True, nogil=True)
def tick_terms(  # pragma: no cover - compiled
    rows: FloatArray,
    real: np.ndarray,
    inv_norm: FloatArray,
    reach: FloatArray,
    ref: FloatArray,
    v0: FloatArray,
    margin_m_s: float,
    ramp_m_s: float,
    accel_step: FloatArray,
    vmax: FloatArray,
    weights: FloatArray,
    tolerance: float,
) -> tuple[FloatArray, np.ndarray, FloatArray, FloatArray]:
    """Return what a tick knows of the pieces before it solves, in one call.

    ``(depth0, order, margins, bound)``: the depth of ``v0`` in every piece
    (:func:`piece_depths`); the candidates in the order to solve them (those containing
    ``v0`` within ``tolerance``, else those it can enter in one step by ``reach``
    (P, m_p); sorted by the cost bound, ties by the reference's depth, deeper first, as a
    stable sort); the (P, N) depth each piece's rows ask (the margin targets of
    :func:`margin_targets` capped by ``v0``'s depth); and the cost lower bound of
    :func:`piece_bounds` (zeros when there is at most one candidate: nothing to rank).
    The twin of the numpy steps of the search's tick set-up.
    """
    n_p, m_p = real.shape
    n_h = ref.shape[0]
    depth0 = piece_depths(rows, real, v0)
    inside = depth0 >= -tolerance
    if not inside.any():
        for p in range(n_p):
            extra = 0.0
            for i in range(m_p):
                extra = max(extra, reach[p, i])
            inside[p] = depth0[p] + extra >= 0.0
    candidates = np.flatnonzero(inside)
    target = margin_targets(ref, margin_m_s, ramp_m_s)
    margins = np.empty((n_p, n_h))
    for p in range(n_p):
        cap = max(depth0[p], 0.0)
        for k in range(n_h):
            margins[p, k] = min(target[k], cap)
    if candidates.shape[0] <= 1:
        return depth0, candidates, margins, np.zeros(n_p)
    ref_depth, bound = piece_bounds(
        rows, real, inv_norm, ref, v0, margins, accel_step, vmax, weights
    )
    order = candidates.copy()
    for a in range(1, order.shape[0]):  # stable insertion sort by (bound, -ref_depth)
        c = order[a]
        b = a - 1
        while b >= 0 and (
            bound[order[b]] > bound[c]
            or (bound[order[b]] == bound[c] and -ref_depth[order[b]] > -ref_depth[c])
        ):
            order[b + 1] = order[b]
            b -= 1
        order[b + 1] = c
    return depth0, order, margins, bound


@njit(cache=True, nogil=True)
def base_problem(  # pragma: no cover - compiled
    base_data: FloatArray,
    base_lo: FloatArray,
    base_hi: FloatArray,
    accel_row0: int,
    v0: FloatArray,
    lin: FloatArray,
    steer_index: np.ndarray,
    steer_row0: int,
    mx: FloatArray,
    my: FloatArray,
    singular2: float,
    steer_step: float,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Return A's values and ``l, u`` of every block but the piece, for ``v0``, in one call.

    The constant blocks, the first accel rows moved by ``v0`` (``QpLayout.base_bounds``)
    and, when ``steer_index`` is not empty, the steering block linearised about ``lin``
    (:func:`steer_block`, written at ``steer_index`` and rows from ``steer_row0``).
    """
    data = base_data.copy()
    lo = base_lo.copy()
    hi = base_hi.copy()
    for j in range(3):
        lo[accel_row0 + j] += v0[j]
        hi[accel_row0 + j] += v0[j]
    if steer_index.shape[0] > 0:
        n_rows = lin.shape[0] * mx.shape[0]
        values = np.empty(steer_index.shape[0])
        s_lo = lo[steer_row0 : steer_row0 + n_rows]
        s_hi = hi[steer_row0 : steer_row0 + n_rows]
        steer_block(v0, lin, mx, my, singular2, steer_step, values, s_lo, s_hi)
        for e in range(steer_index.shape[0]):
            data[steer_index[e]] = values[e]
    return data, lo, hi


@njit(cache=True, nogil=True)
def steer_change(  # pragma: no cover - compiled
    m: FloatArray,
    v0: FloatArray,
    v1: FloatArray,
    offset: FloatArray,
    free: np.ndarray,
    centre: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    start2: float,
    end2: float,
) -> FloatArray:
    """Return each wheel's steering change from ``v0`` to ``v1`` in [rad] (0: unchecked).

    The twin of :meth:`mpc4wis.tracker.steering.SteerStep.change`: ``m`` (2N, 3) gives
    the contact velocities (rows ``u_x`` then ``u_y``), ``offset`` the branch's angle,
    ``free`` the wheels with no limit, ``centre``, ``lo``, ``hi`` the ranges.
    """
    n = offset.shape[0]
    out = np.zeros(n)
    for i in range(n):
        mx, my = m[i], m[n + i]
        x0 = mx[0] * v0[0] + mx[1] * v0[1] + mx[2] * v0[2]
        y0 = my[0] * v0[0] + my[1] * v0[1] + my[2] * v0[2]
        x1 = mx[0] * v1[0] + mx[1] * v1[1] + mx[2] * v1[2]
        y1 = my[0] * v1[0] + my[1] * v1[1] + my[2] * v1[2]
        if not (x0 * x0 + y0 * y0 >= start2 and x1 * x1 + y1 * y1 >= end2):
            continue
        a0 = math.atan2(y0, x0) + offset[i]
        a1 = math.atan2(y1, x1) + offset[i]
        c = a0 if free[i] else centre[i]
        s0 = min(max(a0 - _TWO_PI * np.rint((a0 - c) / _TWO_PI), lo[i]), hi[i])
        s1 = min(max(a1 - _TWO_PI * np.rint((a1 - c) / _TWO_PI), lo[i]), hi[i])
        out[i] = s1 - s0
    return out


@njit(cache=True, nogil=True)
def longest_step(  # pragma: no cover - compiled
    m: FloatArray, v0: FloatArray, v1: FloatArray, tan_limit: float, start2: float
) -> float:
    """Return the largest ``t`` in [0, 1] whose step ``v0 + t·(v1 - v0)`` keeps the limit.

    The twin of :meth:`mpc4wis.tracker.steering.SteerStep.longest_step` (its notes).
    """
    n = m.shape[0] // 2
    best = 1.0
    for i in range(n):
        mx, my = m[i], m[n + i]
        ux = mx[0] * v0[0] + mx[1] * v0[1] + mx[2] * v0[2]
        uy = my[0] * v0[0] + my[1] * v0[1] + my[2] * v0[2]
        d0, d1, d2 = v1[0] - v0[0], v1[1] - v0[1], v1[2] - v0[2]
        dx = mx[0] * d0 + mx[1] * d1 + mx[2] * d2
        dy = my[0] * d0 + my[1] * d1 + my[2] * d2
        speed = np.hypot(ux, uy)
        if not speed * speed >= start2:
            continue
        inv = 1.0 / speed
        along = (ux * dx + uy * dy) * inv
        across = (ux * dy - uy * dx) * inv
        tp = tan_limit * speed
        for sign in (1.0, -1.0):
            denom = across - sign * along * tan_limit
            if denom == 0.0:
                continue
            t = sign * tp / denom
            if t > 0.0 and speed + t * along > 0.0:
                best = min(best, t)
    return best


@njit(cache=True, nogil=True)
def csc_product(  # pragma: no cover - compiled
    data: FloatArray, indptr: np.ndarray, indices: np.ndarray, x: FloatArray, m: int
) -> FloatArray:
    """Return ``A x`` (m,) for A in CSC form (``data``, ``indptr``, ``indices``)."""
    out = np.zeros(m)
    for c in range(x.shape[0]):
        xc = x[c]
        for e in range(indptr[c], indptr[c + 1]):
            out[indices[e]] += data[e] * xc
    return out
