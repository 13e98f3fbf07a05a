r"""The exact steering-rate rows of the tracker's nonlinear problem (pure: numpy or CasADi).

The QP of :mod:`mpc4wis.tracker.problem` limits each wheel's steering change per step by
rows linearised about a previous horizon. The exact limit needs no linearisation: with the
contact velocities ``u = M_i v_{k-1}`` and ``w = M_i v_k`` of wheel ``i`` over step ``k``,
the angle turned is ``atan2(u × w, u · w)``, and ``|angle| <= L`` (``L = ω_max·dt``, below
π/2) holds exactly when

.. math::  |u \times w| \le \tan L \; (u \cdot w),

two rows per wheel and step, each a quadratic form in ``(v_{k-1}, v_k)``. They are
homogeneous: a wheel that stops at either end (``u = 0`` or ``w = 0``) meets them with
equality, as the model then keeps its angle; any other step must turn by at most ``L``
the short way. The rows are written with ``+, -, *`` only, so the same functions evaluate
numpy arrays and build CasADi expressions.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mpc4wis.geometry import FloatArray
from mpc4wis.model import Robot

__all__ = ["exact_rows", "exact_steer_rows", "step_angles", "tan_step"]


def tan_step(robot: Robot, dt_s: float) -> float:
    """Return ``tan(max_steer_rate·dt)`` (capped just below π/2), the rows' slope."""
    return math.tan(min(robot.max_steer_rate_rad_s * dt_s, 0.5 * math.pi - 1e-6))


def exact_steer_rows(ux: Any, uy: Any, wx: Any, wy: Any, slope: float) -> tuple[Any, Any]:
    """Return the two exact rows ``(c - t·d, -c - t·d)`` of one wheel over one step.

    ``c = u × w`` and ``d = u · w`` of the contact velocities ``u`` (before) and ``w``
    (after) in [m/s]; ``slope`` is :func:`tan_step`. Both rows are ``<= 0`` exactly when
    the wheel turns by at most the step's limit (or stops at either end). Works on
    numbers, numpy arrays and CasADi symbols alike.
    """
    cross = ux * wy - uy * wx
    dot = ux * wx + uy * wy
    return cross - slope * dot, -cross - slope * dot


def exact_rows(robot: Robot, dt_s: float, v0: FloatArray, horizon: FloatArray) -> FloatArray:
    """Return the exact rows along ``v_0, v_1..v_N`` as an (N, n_wheels, 2) array in [m²/s²].

    ``v0`` is (3,), ``horizon`` (N, 3) body velocities; every value is ``<= 0`` exactly
    when no wheel turns by more than ``max_steer_rate·dt_s`` in any step (module notes).
    """
    points = np.vstack([np.asarray(v0, dtype=np.float64)[None, :], horizon])
    u = np.einsum("nij,kj->kni", robot.contact_matrix, points)  # (N+1, n_w, 2)
    before, after = u[:-1], u[1:]
    rows = exact_steer_rows(
        before[..., 0], before[..., 1], after[..., 0], after[..., 1], tan_step(robot, dt_s)
    )
    return np.stack(rows, axis=-1)


def step_angles(robot: Robot, v0: FloatArray, horizon: FloatArray) -> FloatArray:
    """Return each wheel's short-way turn per step, (N, n_wheels) in [rad] (0: stopped).

    The angle ``atan2(u × w, u · w)`` between the contact velocities at both ends of each
    step of ``v_0, v_1..v_N``; 0 where the wheel stops at either end.
    """
    points = np.vstack([np.asarray(v0, dtype=np.float64)[None, :], horizon])
    u = np.einsum("nij,kj->kni", robot.contact_matrix, points)
    before, after = u[:-1], u[1:]
    cross = before[..., 0] * after[..., 1] - before[..., 1] * after[..., 0]
    dot = before[..., 0] * after[..., 0] + before[..., 1] * after[..., 1]
    out: FloatArray = np.arctan2(cross, dot)
    return out
