"""The convex pieces of a smooth set that the tracker solves, stacked for speed.

A branch vector's smooth set is a union of convex cones (:func:`mpc4wis.constraints.
smooth_set`); :class:`PieceSet` keeps the pieces worth solving (a piece contained in
another is dropped), stacks their rows and gives the per-tick quantities the search needs:
each piece's depth of a velocity, a lower bound of its tracking cost, which pieces a solved
piece dominates and which can be entered in one step.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import nnls

from mpc4wis.constraints import HalfSpaces, smooth_set
from mpc4wis.geometry import FloatArray
from mpc4wis.model import Robot
from mpc4wis.tracker.kernels import dominated as kernels_dominated
from mpc4wis.tracker.problem import QpLayout

__all__ = ["PieceSet", "max_piece_rows"]


def max_piece_rows(robot: Robot) -> int:
    """Return the largest row count a smooth-set piece of ``robot`` can have.

    A wheel with a range of at least 2π adds no row, one narrower than π adds two (both
    limits), any other one row (one of its two half-planes).
    """
    narrow = robot.steer_range_rad < math.pi - 1e-12
    return int(np.sum(np.where(robot.unlimited, 0, np.where(narrow, 2, 1))))


def _contains_cone(outer: HalfSpaces, inner: HalfSpaces) -> bool:
    """Return True when the cone ``inner`` lies in ``outer`` (Farkas: rows in the hull)."""
    if outer.A.shape[0] == 0:
        return True
    if inner.A.shape[0] == 0:
        return False
    for row in outer.A:
        _, residual = nnls(inner.A.T, row)
        if residual > 1e-9:
            return False
    return True


class PieceSet:
    """The pieces of one branch vector's smooth set worth solving, stacked for speed.

    Parameters
    ----------
    robot, branches
        The drive and its branch vector.
    layout
        The QP layout (its ``piece_rows`` bounds every piece's row count).
    prune_contained
        Drop pieces contained in another piece (the bigger one always does at least as
        well). Equal pieces keep the first.

    Attributes
    ----------
    pieces
        The kept pieces.
    indices
        Their indices in ``smooth_set(robot, branches)``.
    rows
        (P, m_p, 3) their rows, zero-padded.
    real
        (P, m_p) True on real rows.
    """

    def __init__(
        self,
        robot: Robot,
        branches: tuple[int, ...],
        layout: QpLayout,
        prune_contained: bool = True,
    ) -> None:
        every = smooth_set(robot, branches)
        keep = list(range(len(every)))
        if prune_contained:
            keep = []
            for i, piece in enumerate(every):
                dominated = False
                for j, other in enumerate(every):
                    if i == j or not _contains_cone(other, piece):
                        continue
                    # equal cones: keep the lower index only
                    if _contains_cone(piece, other) and j > i:
                        continue
                    dominated = True
                    break
                if not dominated:
                    keep.append(i)
        self.branches = branches
        self.all_pieces = every
        self.pieces = [every[i] for i in keep]
        self.indices = np.array(keep, dtype=np.int64)
        n_p, m_p = len(keep), layout.piece_rows
        self.rows = np.zeros((n_p, m_p, 3))
        self.real = np.zeros((n_p, m_p), dtype=bool)
        for p, piece in enumerate(self.pieces):
            self.rows[p, : piece.A.shape[0]] = piece.A
            self.real[p, : piece.A.shape[0]] = True
        self.values = np.zeros((n_p, layout.problem.horizon * m_p * 3))
        for p, piece in enumerate(self.pieces):
            self.values[p] = layout.piece_values(piece.A)
        self._flat = self.rows.reshape(n_p * m_p, 3)
        self._pad = np.where(self.real, 0.0, np.inf)  # (P, m_p)
        # 1 / (a^T Q_k^{-1} a) per row and step, for the lower bounds (0 on padding rows)
        norm = np.einsum("pmj,kj->pmk", self.rows**2, 1.0 / layout.step_weights)
        self._inv_norm = np.where(self.real[..., None], 1.0 / np.maximum(norm, 1e-300), 0.0)
        self._reach = np.where(
            self.real, np.abs(self.rows) @ (robot.max_body_accel * layout.problem.dt_s), 0.0
        )
        # _shared[p, i, q]: row i of piece p is also a row of piece q (the same half-space)
        same = np.all(
            np.abs(self.rows[:, :, None, None, :] - self.rows[None, None, :, :, :]) <= 1e-12,
            axis=-1,
        )
        same &= self.real[:, :, None, None] & self.real[None, None, :, :]
        self._shared = np.any(same, axis=3)
        self._steps = np.arange(1, layout.problem.horizon + 1, dtype=np.float64)
        self._accel_step = robot.max_body_accel * layout.problem.dt_s
        self._accel_steps = np.array(np.broadcast_to(self._accel_step, (3,)), dtype=np.float64)
        self._vmax = robot.max_body_velocity
        self._weights = layout.step_weights

    def __len__(self) -> int:
        return len(self.pieces)

    def depth(self, v: FloatArray) -> FloatArray:
        """Return (P,) ``min_rows A v`` of every kept piece for one velocity (3,)."""
        n_p, m_p = self.real.shape
        if m_p == 0:
            return np.full(n_p, np.inf)
        out: FloatArray = np.min((self._flat @ v).reshape(n_p, m_p) + self._pad, axis=1)
        return out

    def reference_terms(
        self, ref: FloatArray, v0: FloatArray, margin: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Return the reference's depth in each piece (P,) and a cost lower bound (P,).

        Parameters
        ----------
        ref
            (N, 3) reference horizon.
        v0
            (3,) start velocity.
        margin
            (P, N) depth each piece's rows ask of ``v_k``.

        Notes
        -----
        The depth is ``min_k min_rows A r_k``. The bound sums two lower bounds of the
        tracking cost of each step k, whichever is larger (the smoothness term is
        non-negative): every row's half-space ``a·v >= margin_k`` contains the piece, so
        the cost is at least the weighted squared distance of ``r_k`` to it,
        ``(a·r_k - margin_k)^2 / (a^T Q_k^{-1} a)`` when ``a·r_k < margin_k``; and the
        accel and velocity limits keep ``v_k`` in the box ``[v_0 - k·a·dt, v_0 + k·a·dt]
        ∩ [-v_max, v_max]``, so it is at least the distance of ``r_k`` to that box (the
        time needed to reach the reference, which dominates from rest). The exact
        distance to the box cut by each half-space is tighter still, but measured on the
        timing cases it saved 0.14 solves per cold tick for more time than those solves
        took.
        """
        n_p, m_p = self.real.shape
        if m_p == 0 or n_p == 0:
            return np.full(n_p, np.inf), np.zeros(n_p)
        proj = (self._flat @ ref.T).reshape(n_p, m_p, -1)  # (P, m_p, N)
        depth = np.min(np.min(proj, axis=2) + self._pad, axis=1)
        outside = np.minimum(proj - margin[:, None, :], 0.0)
        half = np.max(outside * outside * self._inv_norm, axis=1)  # (P, N)
        reach = self._steps[:, None] * self._accel_step  # (N, 3)
        upper = np.minimum(v0 + reach, self._vmax)
        lower = np.minimum(np.maximum(v0 - reach, -self._vmax), upper)
        box = np.sum(self._weights * (np.clip(ref, lower, upper) - ref) ** 2, axis=-1)
        bound = np.sum(np.maximum(half, box[None, :]), axis=1)
        return depth, bound * (1.0 - 1e-9)

    @property
    def compiled_terms(self) -> tuple[FloatArray, NDArray[np.bool_], FloatArray, FloatArray]:
        """The pieces' arrays :func:`mpc4wis.tracker.kernels.tick_terms` takes first.

        ``(rows, real, inv_norm, reach)``: (P, m_p, 3) rows, (P, m_p) real rows, (P, m_p,
        N) inverse weighted row norms, (P, m_p) the most one accel step raises a row.
        """
        return self.rows, self.real, self._inv_norm, self._reach

    @property
    def shared(self) -> NDArray[np.bool_]:
        """(P, m_p, P): row i of piece p is also a row of piece q (the same half-space)."""
        return self._shared

    @property
    def compiled_limits(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(accel_step, vmax, weights)`` of :func:`~mpc4wis.tracker.kernels.tick_terms`."""
        return self._accel_steps, self._vmax, self._weights

    def dominated(
        self, p: int, active: NDArray[np.bool_], margins: FloatArray, compiled: bool = False
    ) -> NDArray[np.bool_]:
        """Return (P,) True for the pieces that cannot cost less than piece ``p``'s optimum.

        Parameters
        ----------
        p
            The solved piece.
        active
            (N, m_p) True where a row of piece ``p`` is active at its solution (step k,
            row i; False on padding rows).
        margins
            (P, N) depth each piece's rows ask of ``v_k``.

        Notes
        -----
        Piece ``p``'s optimum is also optimal with only its active rows (its other
        multipliers are zero), a relaxation of every piece ``q`` that has each active
        row and asks at least the same depth at the active steps: no such ``q`` costs
        less. With no active row every piece is dominated (the early exit). ``compiled``
        computes it with :func:`mpc4wis.tracker.kernels.dominated`.
        """
        if compiled:
            found: NDArray[np.bool_] = kernels_dominated(self._shared[p], active, margins, p)
            return found
        rows = np.any(active, axis=0)
        steps = np.any(active, axis=1)
        has_rows = np.all(self._shared[p][rows], axis=0)
        deeper = np.all(margins[:, steps] >= margins[p, steps][None, :], axis=1)
        out: NDArray[np.bool_] = has_rows & deeper
        return out

    def reachable(self, depth0: FloatArray) -> FloatArray:
        """Return an upper bound of each piece's depth after one step from ``v_0`` (P,).

        Per row, one step of the accel limits raises ``a·v`` by at most ``|a|·a_max·dt``;
        a piece whose value is negative cannot be entered in one step.
        """
        out: FloatArray = depth0 + np.max(self._reach, axis=1, initial=0.0)
        return out
