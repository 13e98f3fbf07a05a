"""The tracker on DAQP, a dual active-set solver for small dense QPs.

The tracker QP is small (3N variables, a few hundred rows) and its optimum has many active
rows when the robot starts from rest (the accel ramp, the piece boundary). ADMM (OSQP)
then needs hundreds of iterations from a cold start, where an active-set method needs a
few dozen cheap ones: this backend is for loops where cold ticks (starts, flips, pricing
alternative branch vectors) must fit the control period too. It solves the same QP as the
other backends (:mod:`mpc4wis.tracker.problem`): the velocity rows go in as simple bounds,
rows without a finite bound (padding of the piece block, steering rows on the singular
line) are dropped, and every solve starts cold.

Uses the ``daqp`` package (a dependency of mpc4wis).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from mpc4wis.errors import ConfigurationError, check_integer
from mpc4wis.geometry import FloatArray
from mpc4wis.model import Robot
from mpc4wis.tracker.search import QpResult, Tracker
from mpc4wis.tracker.settings import TrackerSettings

__all__ = ["DaqpOptions", "DaqpTracker"]


#: DAQP's infinity: bounds beyond it are absent.
_DAQP_INF = 1e30
#: DAQP's exit flag for a solve stopped at its time limit.
_TIME_LIMIT = -7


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

    def _solve_qp(
        self,
        q: FloatArray,
        lo: FloatArray,
        hi: FloatArray,
        data: FloatArray,
        warm: tuple[FloatArray, FloatArray | None] | None,
        time_limit_s: float | None = None,
    ) -> QpResult:
        self._a_matrix.data[:] = data
        a_full = self._a_matrix.toarray()
        rows = self._general[np.isfinite(lo[self._general]) | np.isfinite(hi[self._general])]
        # simple bounds first, then the general rows (DAQP's convention)
        index = np.concatenate([self._vel, rows])
        upper = np.minimum(hi[index], _DAQP_INF)
        lower = np.maximum(lo[index], -_DAQP_INF)
        a = np.ascontiguousarray(a_full[rows])
        sense = np.zeros(index.size, dtype=np.intc)
        # No warm start: measured on the timing cases, DAQP started from the previous
        # dual's active set took more iterations than from an empty one (the cold start
        # of a dual active-set method is the unconstrained optimum, already close here).
        del warm
        try:
            x, _, flag, info = self._solve(
                self._h,
                q,
                a,
                upper,
                lower,
                sense,
                time_limit=0.0 if time_limit_s is None else time_limit_s,
                **self._settings,
            )
        except (ValueError, RuntimeError) as exc:
            return QpResult(None, f"error: {exc}", False)
        if flag <= 0:
            # a dual method's iterate is not primal feasible before the end: nothing to keep
            names = {-1: "infeasible", _TIME_LIMIT: "time_limit"}
            return QpResult(None, names.get(flag, f"failed (exitflag {flag})"), False)
        full = np.zeros(self.layout.n_rows)
        full[index] = np.asarray(info["lam"], dtype=np.float64)
        return QpResult(np.asarray(x, dtype=np.float64), "solved", True, full)
