r"""The velocity-tracking problem of the MPC tracker as a sparse QP (pure: no solver imports).

Over a horizon of N steps of ``dt_s`` the decision variables are the body velocities
``x = [v_1; ...; v_N]`` (3N) from the present ``v_0``. The cost is

.. math::

    J = \sum_k (v_k - r_k)^T Q (v_k - r_k) + (v_N - r_N)^T Q_f (v_N - r_N)
        + \sum_k (v_k - v_{k-1})^T R (v_k - v_{k-1}),

written in the OSQP form ``1/2 x^T P x + q^T x + constant`` subject to ``l <= A x <= u``
with the row blocks (in this order, see :class:`QpLayout`):

``accel``
    ``|v_k - v_{k-1}| <= max_body_accel·dt`` per axis (``v_0`` moves into the bounds).
``velocity``
    ``|v_k| <= max_body_velocity`` per axis.
``wheel``
    each wheel's contact velocity ``u_i = M_i v_k`` inside a regular polygon with
    ``wheel_polygon_sides`` sides inscribed in the disc of radius
    ``max_wheel_speed_rad_s·wheel_radius_m``; opposite sides share one two-sided row, and
    rows that the velocity box already implies are dropped once at set-up.
``piece``
    the convex piece ``A v_k >= margin_k`` of the smooth set (unit rows from
    :func:`mpc4wis.constraints.smooth_set`), padded with empty rows to the same count for
    every piece so that one sparsity pattern serves all pieces.
``steer``
    the steering-rate limit linearised about a linearisation horizon ``v̄`` (the previous
    solution): with ``θ_i(v) = atan2(u_i)`` and ``∇θ_i = (u_x ∇u_y - u_y ∇u_x)/|u|^2``,
    ``|Δθ̄ + ∇θ_i(v̄_k)·(v_k - v̄_k) - ∇θ_i(v̄_{k-1})·(v_{k-1} - v̄_{k-1})| <= ω_max·dt``
    where ``Δθ̄`` is the wrapped angle change of the linearisation point. Rows whose wheel
    is near its singular line (``|u| < steer_singular_speed_m_s`` at either end: the
    direction is undefined there and the gradient unbounded) are left empty with infinite
    bounds. Each row is divided by its gradient norm so that all rows are of unit scale.

Two relaxations keep the problem feasible whenever the start velocity is: the margin never
asks for more depth than ``v_0`` has in the piece (and fades to 0 as the reference speed
goes to 0, so that the robot can stop), and a linearised steering row never excludes the
hold trajectory ``v_k = v_0`` (its bound is widened to that trajectory's value). A hold
trajectory is then feasible for every piece that contains ``v_0`` within the limits.

Everything per tick is numpy on fixed index sets: :class:`QpLayout` maps the blocks onto
the CSC data of ``A`` once, so a solver can be set up once and then only updated with
``(q, l, u, Ax)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from mpc4wis.constraints import HalfSpaces
from mpc4wis.errors import ConfigurationError
from mpc4wis.geometry import FloatArray, wrap_angles
from mpc4wis.model import Robot
from mpc4wis.tracker.kernels import HALF_TURN_TOL_RAD
from mpc4wis.tracker.settings import ProblemSettings

__all__ = ["QpLayout", "QpProblem", "build_qp", "qp_layout"]

IntArray = NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class QpProblem:
    """A QP ``min 1/2 x^T P x + q^T x + constant  s.t.  l <= A x <= u`` over ``x = [v_1..v_N]``.

    Attributes
    ----------
    P
        (3N, 3N) symmetric positive semi-definite CSC matrix (full, both triangles).
    q
        (3N,) linear term.
    A
        (m, 3N) CSC constraint matrix with the fixed sparsity pattern of its layout
        (explicit zeros are kept).
    l, u
        (m,) bounds; ``±inf`` for absent bounds.
    constant
        Constant term of the cost, so that the objective equals the full tracking cost J.
    """

    P: sp.csc_matrix
    q: FloatArray
    A: sp.csc_matrix
    l: FloatArray  # noqa: E741 (the OSQP name)
    u: FloatArray
    constant: float

    def objective(self, x: ArrayLike) -> float:
        """Return the full cost ``1/2 x^T P x + q^T x + constant`` at ``x``."""
        x = np.asarray(x, dtype=np.float64)
        return float(0.5 * x @ (self.P @ x) + self.q @ x + self.constant)

    def violation(self, x: ArrayLike) -> float:
        """Return the largest violation of ``l <= A x <= u`` at ``x`` (0 when feasible)."""
        ax = self.A @ np.asarray(x, dtype=np.float64)
        return float(max(np.max(self.l - ax, initial=0.0), np.max(ax - self.u, initial=0.0)))


@dataclass(frozen=True)
class _Block:
    """Rows ``[start, stop)`` of A and the positions of their values in the CSC data."""

    start: int
    stop: int
    data_index: IntArray


class QpLayout:
    """The fixed structure of the tracker QP for one robot, problem and piece row count.

    Parameters
    ----------
    robot
        The drive.
    problem
        The problem settings (horizon, weights, margins, rows).
    piece_rows
        Rows reserved per step for the smooth-set piece (the largest piece's row count).

    Notes
    -----
    The layout is immutable and cached by :func:`qp_layout`. Its methods return fresh
    arrays and never modify their arguments.
    """

    def __init__(self, robot: Robot, problem: ProblemSettings, piece_rows: int) -> None:
        if not isinstance(problem, ProblemSettings):
            raise ConfigurationError(
                f"problem: expected ProblemSettings (a TrackerSettings' .problem), got "
                f"{type(problem).__name__}"
            )
        if piece_rows < 0:
            raise ConfigurationError(f"piece_rows: must be >= 0, got {piece_rows}")
        self.robot = robot
        self.problem = problem
        self.piece_rows = int(piece_rows)
        n_h, n_w = problem.horizon, robot.n_wheels
        self.n_vars = 3 * n_h
        self._accel_step = robot.max_body_accel * problem.dt_s
        self._q_diag = np.asarray(problem.tracking_weight, dtype=np.float64)
        self._r_diag = np.asarray(problem.smoothness_weight, dtype=np.float64)
        self._qf_diag = np.asarray(problem.terminal_weight, dtype=np.float64)
        contact = robot.contact_matrix
        self._mx = np.ascontiguousarray(contact[:, 0, :])
        self._my = np.ascontiguousarray(contact[:, 1, :])
        self._mx.setflags(write=False)
        self._my.setflags(write=False)
        self._singular2 = problem.steer_singular_speed_m_s**2
        self._steer_step = robot.max_steer_rate_rad_s * problem.dt_s
        self._wheel_rows = self._wheel_polygon_rows()  # (W, 3) per step, two-sided
        self._wheel_bound = self._wheel_bound_value()
        rows: list[IntArray] = []
        cols: list[IntArray] = []
        vals: list[FloatArray] = []
        blocks: dict[str, tuple[int, int, int, int]] = {}  # name -> rows, triplets
        row0, trip0 = 0, 0

        def add(name: str, r: IntArray, c: IntArray, v: FloatArray, n_rows: int) -> None:
            nonlocal row0, trip0
            rows.append(r + row0)
            cols.append(c)
            vals.append(v)
            blocks[name] = (row0, row0 + n_rows, trip0, trip0 + r.size)
            row0 += n_rows
            trip0 += r.size

        k = np.arange(n_h)
        axis = np.arange(3)
        # accel: row 3k+j has +1 at v_k and -1 at v_{k-1} (k >= 1 in 0-based step index).
        r_a = (3 * k[:, None] + axis).reshape(-1)
        r_prev = (3 * k[1:, None] + axis).reshape(-1)
        add(
            "accel",
            np.concatenate([r_a, r_prev]),
            np.concatenate([r_a, r_prev - 3]),
            np.concatenate([np.ones(r_a.size), -np.ones(r_prev.size)]),
            3 * n_h,
        )
        add("velocity", r_a.copy(), r_a.copy(), np.ones(r_a.size), 3 * n_h)
        n_wr = self._wheel_rows.shape[0]
        rw = np.repeat(np.arange(n_h * n_wr), 3)
        cw = (3 * np.repeat(k, n_wr * 3) + np.tile(axis, n_h * n_wr)).astype(np.int64)
        add("wheel", rw, cw, np.tile(self._wheel_rows.reshape(-1), n_h), n_h * n_wr)
        m_p = self.piece_rows
        rp = np.repeat(np.arange(n_h * m_p), 3)
        cp = (3 * np.repeat(k, m_p * 3) + np.tile(axis, n_h * m_p)).astype(np.int64)
        add("piece", rp, cp, np.zeros(rp.size), n_h * m_p)
        if problem.steer_rate_linearisation:
            # row k*n_w+i: 3 entries at v_k, then 3 at v_{k-1} for k >= 1.
            r_now = np.repeat(np.arange(n_h * n_w), 3)
            c_now = (3 * np.repeat(k, n_w * 3) + np.tile(axis, n_h * n_w)).astype(np.int64)
            r_before = np.repeat(np.arange(n_w, n_h * n_w), 3)
            c_before = (3 * np.repeat(k[1:] - 1, n_w * 3) + np.tile(axis, (n_h - 1) * n_w)).astype(
                np.int64
            )
            add(
                "steer",
                np.concatenate([r_now, r_before]),
                np.concatenate([c_now, c_before]),
                np.zeros(r_now.size + r_before.size),
                n_h * n_w,
            )
        self.n_rows = row0
        all_rows = np.concatenate(rows).astype(np.int64)
        all_cols = np.concatenate(cols).astype(np.int64)
        self._base_values = np.concatenate(vals)
        # CSC order: by column, then by row. No triplet repeats by construction.
        order = np.lexsort((all_rows, all_cols))
        self._order = order
        self._indices = all_rows[order].astype(np.int32)
        counts = np.bincount(all_cols, minlength=self.n_vars)
        self._indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
        position = np.empty_like(order)
        position[order] = np.arange(order.size)
        self.blocks = {
            name: _Block(r_start, r_stop, position[t_start:t_stop])
            for name, (r_start, r_stop, t_start, t_stop) in blocks.items()
        }
        self._base_data = self._base_values[order]
        self._base_data.setflags(write=False)
        self._base_l, self._base_u = self._constant_bounds()

    # -- structure ------------------------------------------------------------------------
    def base_data(self) -> FloatArray:
        """Return a fresh copy of A's data with the constant blocks set (others zero)."""
        return self._base_data.copy()

    @property
    def nnz(self) -> int:
        """Number of stored entries of A."""
        return int(self._indices.size)

    @property
    def indices(self) -> NDArray[np.int32]:
        """CSC row indices of A (a copy)."""
        return self._indices.copy()

    @property
    def indptr(self) -> NDArray[np.int32]:
        """CSC column pointers of A (a copy)."""
        return self._indptr.copy()

    def matrix(self, data: FloatArray) -> sp.csc_matrix:
        """Return A as a CSC matrix with the given data (explicit zeros kept)."""
        return sp.csc_matrix(
            (np.array(data, dtype=np.float64), self._indices.copy(), self._indptr.copy()),
            shape=(self.n_rows, self.n_vars),
        )

    @cached_property
    def hessian(self) -> sp.csc_matrix:
        """P (3N, 3N), full symmetric CSC: constant across ticks."""
        n_h = self.problem.horizon
        q = np.tile(self._q_diag, n_h)
        q[-3:] += self._qf_diag
        r = np.tile(self._r_diag, n_h)
        # D^T R D for D x = [v_1; v_2 - v_1; ...]: diagonal 2R (last R), off-diagonal -R.
        r_next = np.concatenate([r[3:], np.zeros(3)])
        diag = 2.0 * (q + r + r_next)
        off = -2.0 * r[3:]
        p = sp.diags([diag, off, off], [0, 3, -3], shape=(self.n_vars, self.n_vars), format="csc")
        p.sort_indices()
        return p

    @cached_property
    def hessian_factor_inv(self) -> FloatArray:
        """``R^{-1}`` (3N, 3N, upper triangular) of ``P = R^T R``: constant across ticks."""
        upper_r = np.linalg.cholesky(self.hessian.toarray()).T
        out = np.ascontiguousarray(np.triu(np.linalg.inv(upper_r)))
        out.setflags(write=False)
        return out

    @cached_property
    def hessian_upper(self) -> sp.csc_matrix:
        """The upper triangle of P, as OSQP expects it."""
        out = sp.triu(self.hessian, format="csc")
        out.sort_indices()
        return out

    # -- constant parts -------------------------------------------------------------------
    def _wheel_polygon_rows(self) -> FloatArray:
        """Two-sided polygon rows (n_w·S/2 kept, 3) in v for one step."""
        sides = self.problem.wheel_polygon_sides
        if sides == 0:
            return np.zeros((0, 3))
        phi = np.arange(sides // 2) * (2.0 * math.pi / sides)
        normals = np.stack([np.cos(phi), np.sin(phi)], axis=-1)  # (S/2, 2)
        rows = np.einsum("sj,njk->nsk", normals, self.robot.contact_matrix).reshape(-1, 3)
        # Drop rows the velocity box already implies: max over the box = |row|·vmax.
        reach = np.abs(rows) @ self.robot.max_body_velocity
        keep = reach > self._wheel_bound_value() * (1.0 - 1e-12)
        return rows[keep]

    def _wheel_bound_value(self) -> float:
        sides = self.problem.wheel_polygon_sides
        radius = self.robot.max_wheel_speed_rad_s * self.robot.wheel_radius_m
        return radius * math.cos(math.pi / sides) if sides else math.inf

    def _constant_bounds(self) -> tuple[FloatArray, FloatArray]:
        n_h = self.problem.horizon
        lo = np.full(self.n_rows, -np.inf)
        hi = np.full(self.n_rows, np.inf)
        acc = self.blocks["accel"]
        step = np.tile(self._accel_step, n_h)
        lo[acc.start : acc.stop], hi[acc.start : acc.stop] = -step, step
        vel = self.blocks["velocity"]
        vmax = np.tile(self.robot.max_body_velocity, n_h)
        lo[vel.start : vel.stop], hi[vel.start : vel.stop] = -vmax, vmax
        wh = self.blocks["wheel"]
        lo[wh.start : wh.stop], hi[wh.start : wh.stop] = -self._wheel_bound, self._wheel_bound
        lo.setflags(write=False)
        hi.setflags(write=False)
        return lo, hi

    @property
    def mx(self) -> FloatArray:
        """(n_w, 3) read-only rows of the wheels' contact velocities: ``u_x = mx·v``."""
        return self._mx

    @property
    def my(self) -> FloatArray:
        """(n_w, 3) read-only rows of the wheels' contact velocities: ``u_y = my·v``."""
        return self._my

    @property
    def singular2(self) -> float:
        """Squared contact speed below which a wheel has no steering row in [(m/s)^2]."""
        return float(self._singular2)

    @property
    def steer_step_rad(self) -> float:
        """Largest steering change of one step in [rad] (``max_steer_rate·dt``)."""
        return float(self._steer_step)

    @property
    def wheel_rows(self) -> FloatArray:
        """(W, 3) two-sided wheel-speed rows per step, bounded by :attr:`wheel_bound_m_s`."""
        return self._wheel_rows.copy()

    @property
    def wheel_bound_m_s(self) -> float:
        """Bound of each wheel-speed row: the inscribed polygon's apothem in [m/s]."""
        return self._wheel_bound

    @cached_property
    def step_weights(self) -> FloatArray:
        """(N, 3) tracking weight of each step (Q, and Q + Q_f on the last)."""
        out = np.tile(self._q_diag, (self.problem.horizon, 1))
        out[-1] += self._qf_diag
        out.setflags(write=False)
        return out

    # -- per-tick parts -------------------------------------------------------------------
    def cost_vector(self, v0: FloatArray, reference: FloatArray) -> tuple[FloatArray, float]:
        """Return ``q`` and the constant of the cost for ``v_0`` and ``r`` (N, 3)."""
        weights = self.step_weights
        q = -2.0 * (weights * reference)
        q[0] -= 2.0 * self._r_diag * v0
        constant = float(np.sum(weights * reference * reference) + self._r_diag @ (v0 * v0))
        return q.reshape(-1), constant

    def cost(self, v0: FloatArray, reference: FloatArray, horizon: FloatArray) -> float:
        """Return the full cost J of a horizon (N, 3) (used for fallbacks and checks)."""
        err = horizon - reference
        dv = horizon.copy()
        dv[0] -= v0
        dv[1:] -= horizon[:-1]
        return float(np.sum(self.step_weights * err * err) + np.sum(self._r_diag * dv * dv))

    def dual_bound(self, cost: float, dual: FloatArray, data: FloatArray) -> float:
        """Return a lower bound of the cost of every piece from one piece's optimum.

        ``cost`` is the piece's optimal J, ``dual`` its multipliers (all rows, exact: zero
        off the active set) and ``data`` its A values. With the piece rows' multipliers
        ``lam`` held fixed, the QP's Lagrangian is strongly convex (Hessian P) and is
        minimised over the other rows at the piece's solution, so every ``x`` that meets
        the other rows costs at least ``J - lam^T A_p P^{-1} A_p^T lam / 2``: a bound of
        every piece of the tick (they differ only in their piece rows) and of the problem
        without the smooth set. It is tight when the piece rows barely bind, which is
        when overlapping pieces share an optimum.
        """
        block = self.blocks["piece"]
        a_p = self.matrix(data)[block.start : block.stop]
        w = a_p.T @ np.asarray(dual[block.start : block.stop], dtype=np.float64)
        v = self.hessian_factor_inv.T @ w
        return float(cost - 0.5 * (v @ v))

    def base_bounds(self, v0: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Return ``l, u`` with the accel, velocity and wheel rows set for ``v_0``."""
        lo, hi = self._base_l.copy(), self._base_u.copy()
        acc = self.blocks["accel"].start
        lo[acc : acc + 3] += v0
        hi[acc : acc + 3] += v0
        return lo, hi

    def piece_values(self, piece_a: FloatArray) -> FloatArray:
        """Return the values of the piece block for the piece rows (m, 3) (padded)."""
        m = piece_a.shape[0]
        if m > self.piece_rows:
            raise ConfigurationError(
                f"piece: {m} rows exceed the {self.piece_rows} reserved by the layout; build "
                "the layout with piece_rows >= the largest piece"
            )
        padded = np.zeros((self.piece_rows, 3))
        padded[:m] = piece_a
        return np.tile(padded.reshape(-1), self.problem.horizon)

    def margin_targets(self, reference: FloatArray) -> FloatArray:
        """Return the (N,) depth the piece rows ask of ``v_k`` before any cap.

        ``margin_m_s``, ramped in with the reference's speed up to ``margin_ramp_m_s``;
        :meth:`piece_margins` then caps it at the depth ``v_0`` has.
        """
        s = self.problem
        speed = np.linalg.norm(reference, axis=-1)
        out: FloatArray = s.margin_m_s * np.minimum(1.0, speed / s.margin_ramp_m_s)
        return out

    def piece_margins(
        self, piece_a: FloatArray, v0: FloatArray, reference: FloatArray
    ) -> FloatArray:
        """Return the (N, m_p) lower bounds of the piece rows (``-inf`` on padding rows)."""
        m = piece_a.shape[0]
        depth0 = float(np.min(piece_a @ v0)) if m else math.inf
        margin = np.minimum(self.margin_targets(reference), max(depth0, 0.0))
        out = np.full((self.problem.horizon, self.piece_rows), -np.inf)
        out[:, :m] = margin[:, None]
        return out

    def steer_rows(
        self, v0: FloatArray, linearisation: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return the steering block's values and its bounds ``(values, lo, hi)``.

        Parameters
        ----------
        v0
            (3,) present velocity (the start of the linearisation, ``v̄_0 = v_0``).
        linearisation
            (N, 3) linearisation horizon ``v̄_1..v̄_N``.
        """
        mx, my = self._mx, self._my
        ux, uy, speed2, ok, dtheta, active = self._angle_steps(v0, linearisation)
        inv2 = np.where(ok, 1.0 / np.where(ok, speed2, 1.0), 0.0)
        grad = (ux[..., None] * my - uy[..., None] * mx) * inv2[..., None]  # (N+1, n_w, 3)
        g_now, g_before = grad[1:], grad[:-1]
        # θ is homogeneous of degree 0, so ∇θ(v̄)·v̄ = 0 and the constant part of a row,
        # Δθ̄ - ∇θ_k·v̄_k + ∇θ_{k-1}·v̄_{k-1}, is just the wrapped angle change Δθ̄.
        offset = np.where(active, dtheta, 0.0)
        # value of the row at the hold trajectory v_k = v_0 (keeps that trajectory feasible)
        g0 = grad @ v0  # (N+1, n_w)
        hold = offset + g0[1:]
        hold[1:] -= g0[1:-1]
        # (plus a tenth of a step, so that the hold is strictly inside: a thin feasible
        # set slows ADMM down and can make OSQP call the problem infeasible)
        limit = np.maximum(self._steer_step, np.abs(hold) + 0.1 * self._steer_step)
        norm2 = np.einsum("kni,kni->kn", grad, grad)  # (N+1, n_w)
        scale2 = norm2[1:].copy()
        np.maximum(scale2[1:], norm2[1:-1], out=scale2[1:])
        inv = np.where(active, 1.0 / np.sqrt(np.where(active, scale2, 1.0)), 0.0)
        values = np.concatenate(
            [(g_now * inv[..., None]).reshape(-1), (-g_before[1:] * inv[1:, :, None]).reshape(-1)]
        )
        lo = np.where(active, (-limit - offset) * inv, -np.inf).reshape(-1)
        hi = np.where(active, (limit - offset) * inv, np.inf).reshape(-1)
        return values, lo, hi

    def steer_within_step(self, v0: FloatArray, horizon: FloatArray) -> bool:
        """Return True when no wheel turns by more than one steering step per step.

        Along ``v_0, v_1..v_N`` (``horizon`` (N, 3)), pairs with a wheel on its singular
        line at either end excepted (their rows are dropped). The steering rows
        linearised about ``horizon`` then hold at ``horizon`` itself: there each row's
        value is the wrapped angle change (θ is homogeneous of degree 0, so
        ``∇θ(v̄)·v̄ = 0``), and its bounds allow at least one step either way.
        """
        dtheta, active = self._angle_steps(v0, horizon)[4:]
        return bool(np.all((np.abs(dtheta) <= self._steer_step) | ~active))

    def _angle_steps(
        self, v0: FloatArray, horizon: FloatArray
    ) -> tuple[
        FloatArray, FloatArray, FloatArray, NDArray[np.bool_], FloatArray, NDArray[np.bool_]
    ]:
        """Return the wheels' contact velocities and angle changes along ``v_0, v_1..v_N``.

        ``(ux, uy, speed2, ok)`` are (N+1, n_w): the contact velocity, its squared speed
        and whether it is off the singular line; ``dtheta`` (N, n_w) is the wrapped angle
        change of each step and ``active`` (N, n_w) whether both its ends are off the
        singular line (only those steps have a steering row).
        """
        mx, my = self._mx, self._my  # (n_w, 3): u_x = mx·v, u_y = my·v
        points = np.empty((horizon.shape[0] + 1, 3))
        points[0] = v0
        points[1:] = horizon
        ux, uy = points @ mx.T, points @ my.T
        speed2 = ux * ux + uy * uy
        ok = speed2 > self._singular2
        theta = np.arctan2(uy, ux)
        dtheta = wrap_angles(theta[1:] - theta[:-1])
        # a reversed contact velocity wraps to ±π by rounding alone; the row's bounds
        # follow the sign, so a half turn is always +π (as the compiled twin has it)
        dtheta[np.abs(dtheta) > np.pi - HALF_TURN_TOL_RAD] = np.pi
        return ux, uy, speed2, ok, dtheta, ok[1:] & ok[:-1]

    def assemble(
        self,
        v0: FloatArray,
        reference: FloatArray,
        piece_a: FloatArray,
        linearisation: FloatArray,
    ) -> tuple[FloatArray, float, FloatArray, FloatArray, FloatArray]:
        """Return ``(q, constant, l, u, Ax)`` of the QP for one tick and one piece."""
        q, constant = self.cost_vector(v0, reference)
        lo, hi = self.base_bounds(v0)
        data = self.base_data()
        self.set_piece(data, lo, piece_a, v0, reference)
        if self.problem.steer_rate_linearisation:
            self.set_steer(data, lo, hi, v0, linearisation)
        return q, constant, lo, hi, data

    def set_piece(
        self,
        data: FloatArray,
        lo: FloatArray,
        piece_a: FloatArray,
        v0: FloatArray,
        reference: FloatArray,
    ) -> None:
        """Write the piece block into ``data`` and ``lo`` in place (arrays owned by the caller)."""
        block = self.blocks["piece"]
        data[block.data_index] = self.piece_values(piece_a)
        lo[block.start : block.stop] = self.piece_margins(piece_a, v0, reference).reshape(-1)

    def set_steer(
        self,
        data: FloatArray,
        lo: FloatArray,
        hi: FloatArray,
        v0: FloatArray,
        linearisation: FloatArray,
    ) -> None:
        """Write the steering block into ``data``, ``lo`` and ``hi`` in place."""
        block = self.blocks["steer"]
        values, s_lo, s_hi = self.steer_rows(v0, linearisation)
        data[block.data_index] = values
        lo[block.start : block.stop] = s_lo
        hi[block.start : block.stop] = s_hi


_LAYOUTS: dict[tuple[Robot, ProblemSettings, int], QpLayout] = {}


def qp_layout(robot: Robot, problem: ProblemSettings, piece_rows: int) -> QpLayout:
    """Return the (cached) :class:`QpLayout` of a robot, problem and piece row count."""
    key = (robot, problem, int(piece_rows))
    layout = _LAYOUTS.get(key)
    if layout is None:
        if len(_LAYOUTS) > 64:
            _LAYOUTS.clear()
        layout = _LAYOUTS[key] = QpLayout(robot, problem, piece_rows)
    return layout


def check_velocity(v: ArrayLike, name: str) -> FloatArray:
    """Return ``v`` as a finite (3,) float array, or raise :class:`ConfigurationError`."""
    arr = np.array(v, dtype=np.float64)
    if arr.shape == (3,) and math.isfinite(arr[0] + arr[1] + arr[2]):
        return arr  # the common case, without numpy's reductions
    if arr.shape != (3,) or not np.isfinite(arr).all():
        raise ConfigurationError(f"{name}: expected a finite (3,) body velocity, got {arr!r}")
    return arr


def check_horizon(values: ArrayLike, horizon: int, name: str) -> FloatArray:
    """Return a finite (N, 3) copy of ``values``; a (3,) velocity is repeated N times."""
    arr = np.array(values, dtype=np.float64)
    if arr.shape == (3,):
        arr = np.tile(arr, (horizon, 1))
    if arr.shape != (horizon, 3) or not np.isfinite(arr).all():
        raise ConfigurationError(
            f"{name}: expected finite values of shape ({horizon}, 3) or (3,), got shape "
            f"{arr.shape}"
        )
    return arr


def build_qp(
    robot: Robot,
    problem: ProblemSettings,
    v0: ArrayLike,
    reference: ArrayLike,
    piece: HalfSpaces,
    linearisation: ArrayLike | None = None,
) -> QpProblem:
    """Return the tracker QP of one tick for one convex piece of the smooth set.

    Parameters
    ----------
    robot
        The drive.
    problem
        Horizon, weights, margins and which rows to add.
    v0
        (3,) present body velocity.
    reference
        (N, 3) reference velocities ``r_1..r_N`` (a (3,) velocity is held constant).
    piece
        The convex piece ``A v >= 0`` of the smooth set to stay in.
    linearisation
        (N, 3) linearisation horizon of the steering-rate rows (typically the previous
        solution shifted by one step); None linearises about ``v_0`` at every step.

    Returns
    -------
    QpProblem
        Matrices and vectors in OSQP form; the layout is that of
        ``qp_layout(robot, problem, piece.A.shape[0])``.
    """
    layout = qp_layout(robot, problem, piece.A.shape[0])
    v0_ = check_velocity(v0, "v0")
    ref = check_horizon(reference, problem.horizon, "reference")
    lin = (
        np.tile(v0_, (problem.horizon, 1))
        if linearisation is None
        else check_horizon(linearisation, problem.horizon, "linearisation")
    )
    q, constant, lo, hi, data = layout.assemble(v0_, ref, np.asarray(piece.A), lin)
    return QpProblem(
        P=layout.hessian.copy(), q=q, A=layout.matrix(data), l=lo, u=hi, constant=constant
    )
