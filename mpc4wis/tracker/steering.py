r"""The exact steering-rate check of the tracker's first step, and its correction (pure).

The QP limits each wheel's steering-angle change per step by rows linearised about a
previous horizon (:mod:`mpc4wis.tracker.problem`). Where a wheel is slow, a body-velocity
step of one accel step is comparable to its contact speed, the angle is far from linear
in ``v`` over the step, and the solution can turn the wheel by several steering steps at
once. :class:`SteerStep` checks the first step exactly after the solve and, only where it
fails, shortens it.

The check
    The steering angles are those the wheels are commanded (as
    :func:`mpc4wis.model.steer_for_branches` computes them): on each wheel's branch, the
    representative of ``atan2(u_y, u_x)`` (plus π on the reversed branch) inside its
    range, so that a turn the long way round the shaft counts as the long turn; a wheel
    with no limit turns the short way. A wheel whose contact speed at the start ``v_0``
    is below ``steer_singular_speed_m_s`` is not checked: its direction there is
    undefined, the linearised rows skip it too, and no step of it can be shortened to
    within the limit (a step from exactly zero speed turns it at once). A wheel that
    stops at the end (below :data:`~mpc4wis.model.SINGULAR_SPEED_M_S`) keeps its angle,
    as the model commands it.
The correction
    The step is moved along the segment ``v_0 + t·(v_1 - v_0)``. Along it each wheel's
    contact velocity is linear in ``t``, ``u(t) = u_0 + t·Δu``; in the frame of ``u_0``
    (along ``a = û_0·Δu``, across ``b = û_0 × Δu``) its angle from ``u_0`` is
    ``atan2(t·b, |u_0| + t·a)``, which reaches ``±L`` (``L = max_steer_rate·dt``) at

    .. math::  t_\pm = \pm\tan L\,|u_0| / (b \mp a \tan L),  \quad |u_0| + t_\pm a > 0.

    The smallest such crossing over the checked wheels in ``(0, 1]`` is the longest step
    that keeps every wheel within ``L`` all along the segment. The whole horizon is then
    moved the same way, ``w_k = v_0 + t·(v_k - v_0)``: every row of the tracker but the
    steering rows is convex (accel, velocity box, wheel polygon, the piece of the smooth
    set), and ``v_0`` and ``v_k`` satisfy them, so ``w_k`` does too. The tracker first
    re-solves once with the steering rows linearised about that shortened horizon, where
    they are accurate, and takes the shortened step only when that pass still turns a
    wheel too fast (:meth:`mpc4wis.tracker.search.Tracker.solve`).
"""

from __future__ import annotations

import math

import numpy as np

from mpc4wis.geometry import FloatArray
from mpc4wis.model import BRANCH_REVERSED, SINGULAR_SPEED_M_S, Robot
from mpc4wis.tracker import kernels
from mpc4wis.tracker.kernels import short_turns_within
from mpc4wis.tracker.settings import ProblemSettings

__all__ = ["STEER_CHECK_TOLERANCE", "SteerStep"]

#: Relative excess over ``max_steer_rate·dt`` that the check lets pass: solver accuracy
#: (a row met within its tolerance), not a breakdown of the linearisation.
STEER_CHECK_TOLERANCE = 0.01
_TWO_PI = 2.0 * math.pi


class SteerStep:
    """The exact steering-rate check of one step of a robot, and the longest step within it.

    Parameters
    ----------
    robot
        The drive.
    problem
        The problem settings (``dt_s`` and ``steer_singular_speed_m_s``).
    compiled
        Run the cheap test of :meth:`within` on its compiled twin
        (:func:`mpc4wis.tracker.kernels.short_turns_within`).
    """

    def __init__(self, robot: Robot, problem: ProblemSettings, compiled: bool = False) -> None:
        n = robot.n_wheels
        self.n_wheels = n
        # one product gives (u_x; u_y) of every wheel for several velocities
        self._m = np.ascontiguousarray(robot.contact_matrix.transpose(1, 0, 2).reshape(2 * n, 3))
        #: The largest steering change of one step in [rad].
        self.limit_rad = float(robot.max_steer_rate_rad_s * problem.dt_s)
        self._tan = math.tan(min(self.limit_rad, 0.5 * math.pi - 1e-9))
        self._start = problem.steer_singular_speed_m_s
        self._start2 = self._start**2
        self._end2 = SINGULAR_SPEED_M_S**2
        self._free = np.asarray(robot.unlimited, dtype=bool)
        lo, hi = np.array(robot.steer_min_rad), np.array(robot.steer_max_rad)
        self._lo = np.where(self._free, -np.inf, lo)
        self._hi = np.where(self._free, np.inf, hi)
        self._centre = 0.5 * (lo + hi)
        self._offsets: dict[tuple[int, ...], FloatArray] = {}
        # u_x + i·u_y of every wheel in one product: for the cheap test of within()
        self._mc = np.ascontiguousarray(
            robot.contact_matrix[:, 0] + 1j * robot.contact_matrix[:, 1]
        )
        passing = self.limit_rad * (1.0 + STEER_CHECK_TOLERANCE)
        self._tan_pass = math.tan(min(passing, 0.5 * math.pi - 1e-9))
        # A short turn of at most `passing` can only go round the shaft the long way when
        # the gap outside the range is narrower than it: then within() takes the exact path.
        gap = _TWO_PI - (hi - lo)
        self._short_way = bool(passing < 0.5 * math.pi and np.all(self._free | (gap > passing)))
        self._compiled = compiled
        self._mc_re = np.ascontiguousarray(robot.contact_matrix[:, 0])
        self._mc_im = np.ascontiguousarray(robot.contact_matrix[:, 1])

    def _offset(self, branches: tuple[int, ...]) -> FloatArray:
        """Return the (N,) angle a branch adds to the contact direction (π when reversed)."""
        out = self._offsets.get(branches)
        if out is None:
            out = np.where(np.asarray(branches) == BRANCH_REVERSED, math.pi, 0.0)
            self._offsets[branches] = out
        return out

    def compiled_arrays(self, branches: tuple[int, ...]) -> tuple[FloatArray | np.ndarray, ...]:
        """Return the arrays of the compiled check on ``branches``.

        For :func:`mpc4wis.tracker.fused.daqp_tick`: ``(m, offset, free, centre, lo,
        hi, mc_re, mc_im)``, the contact rows, the branch's angle per wheel, the wheels
        without a limit, the ranges and the complex contact rows of the short-turn test.
        """
        return (
            self._m,
            self._offset(branches),
            self._free,
            self._centre,
            self._lo,
            self._hi,
            self._mc_re,
            self._mc_im,
        )

    @property
    def compiled_scalars(self) -> tuple[float, float, float, float, float, float, float, bool]:
        """The check's scalars for :func:`mpc4wis.tracker.fused.daqp_tick`.

        ``(limit_rad, pass_ratio, tan_pass, start, tan, start2, end2, short_way)``.
        """
        return (
            self.limit_rad,
            1.0 + STEER_CHECK_TOLERANCE,
            self._tan_pass,
            self._start,
            self._tan,
            self._start2,
            self._end2,
            self._short_way,
        )

    def change(self, v0: FloatArray, v1: FloatArray, branches: tuple[int, ...]) -> FloatArray:
        """Return each wheel's steering change from ``v0`` to ``v1`` in [rad] (0: unchecked).

        ``v0`` and ``v1`` are (3,) body velocities; the angles are taken on ``branches``
        (module notes). Wheels below ``steer_singular_speed_m_s`` at ``v0`` give 0.
        """
        if self._compiled:
            changed: FloatArray = kernels.steer_change(
                self._m,
                v0,
                v1,
                self._offset(branches),
                self._free,
                self._centre,
                self._lo,
                self._hi,
                self._start2,
                self._end2,
            )
            return changed
        n = self.n_wheels
        u = self._m @ np.stack([v0, v1], axis=1)  # (2N, 2): rows u_x then u_y
        ux, uy = u[:n], u[n:]
        speed2 = ux * ux + uy * uy
        a = np.arctan2(uy, ux) + self._offset(branches)[:, None]
        # the representative nearest the centre of the range is the one inside it when
        # one is (ranges under 2π); a wheel with no limit is centred on its start angle
        centre = np.where(self._free, a[:, 0], self._centre)[:, None]
        steer = np.clip(
            a - _TWO_PI * np.round((a - centre) / _TWO_PI), self._lo[:, None], self._hi[:, None]
        )
        out: FloatArray = np.where(
            (speed2[:, 0] >= self._start2) & (speed2[:, 1] >= self._end2),
            steer[:, 1] - steer[:, 0],
            0.0,
        )
        return out

    def ratio(self, v0: FloatArray, v1: FloatArray, branches: tuple[int, ...]) -> float:
        """Return the largest steering change of the step over ``limit_rad`` (0: none)."""
        return float(np.max(np.abs(self.change(v0, v1, branches)))) / self.limit_rad

    def within(self, v0: FloatArray, v1: FloatArray, branches: tuple[int, ...]) -> bool:
        """Return True when no checked wheel turns by more than the limit (and tolerance).

        First a cheap sufficient test on the short turn, in complex numbers: with
        ``z = u_x + i·u_y``, ``z_1·conj(z_0)`` has the angle of the turn, which is within
        ``L'`` exactly when ``|Im| <= tan L'·Re`` (a wheel stopping at the end, ``z_1 =
        0``, passes). Only when it fails, or when a range is too wide for a short turn to
        be the shaft's turn, is :meth:`ratio` computed.
        """
        if self._short_way and self._compiled:
            if short_turns_within(self._mc_re, self._mc_im, v0, v1, self._tan_pass, self._start):
                return True
        elif self._short_way:
            z0 = self._mc @ v0
            w = (self._mc @ v1) * z0.conj()
            # (methods and operators, not np.any / np.abs: their wrappers cost more than
            # the arithmetic on four wheels)
            if not ((abs(w.imag) > self._tan_pass * w.real) & (abs(z0) >= self._start)).any():
                return True
        return self.ratio(v0, v1, branches) <= 1.0 + STEER_CHECK_TOLERANCE

    def longest_step(self, v0: FloatArray, v1: FloatArray) -> float:
        """Return the largest ``t`` in [0, 1] whose step ``v0 + t·(v1 - v0)`` keeps the limit.

        The first crossing of ``±limit_rad`` by any checked wheel along the segment (the
        closed form of the module notes); 1.0 when no wheel reaches it.
        """
        if self._compiled:
            return float(kernels.longest_step(self._m, v0, v1, self._tan, self._start2))
        n = self.n_wheels
        u = self._m @ np.stack([v0, v1 - v0], axis=1)
        ux, uy, dx, dy = u[:n, 0], u[n:, 0], u[:n, 1], u[n:, 1]
        speed = np.hypot(ux, uy)
        checked = speed * speed >= self._start2
        inv = 1.0 / np.where(checked, speed, 1.0)
        along = (ux * dx + uy * dy) * inv
        across = (ux * dy - uy * dx) * inv
        tp = self._tan * speed
        sign = np.array([[1.0], [-1.0]])
        denom = across[None, :] - sign * along[None, :] * self._tan  # (2, N)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # no crossing
            t = sign * tp[None, :] / denom
            ok = checked[None, :] & (denom != 0.0) & (t > 0.0) & (speed[None, :] + t * along > 0.0)
        return float(min(1.0, np.min(np.where(ok, t, np.inf), initial=np.inf)))
