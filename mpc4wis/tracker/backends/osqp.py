"""The tracker on OSQP: one solver set up once, then ``update`` + warm start per QP."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from mpc4wis.model import BRANCH_FORWARD, Robot
from mpc4wis.tracker.problem import TrackerSettings
from mpc4wis.tracker.search import QpResult, Tracker

__all__ = ["OsqpTracker"]

FloatArray = NDArray[np.float64]

#: OSQP's default time limit (none, in effect) in [s].
_NO_TIME_LIMIT = 1e10


class OsqpTracker(Tracker):
    """The tracker on OSQP: one solver set up once, then ``update`` + warm start per QP.

    Every piece shares one sparsity pattern (pieces are padded to the same row count), so
    one OSQP instance serves all pieces and all branch vectors; per QP only ``q``, ``l``,
    ``u`` and ``Ax`` are updated and the solver is warm-started from that piece's previous
    solution (primal and dual).

    Parameters
    ----------
    robot, settings
        See :class:`Tracker`.
    **osqp_settings
        Extra OSQP settings (e.g. ``scaling=0``, ``rho=0.1``); they override the defaults
        derived from ``settings``.
    """

    backend: ClassVar[str] = "osqp"

    def __init__(
        self, robot: Robot, settings: TrackerSettings | None = None, **osqp_settings: Any
    ) -> None:
        super().__init__(robot, settings)
        import osqp

        s, layout = self.settings, self.layout
        self._solved = osqp.SolverStatus.OSQP_SOLVED
        self._inaccurate = osqp.SolverStatus.OSQP_SOLVED_INACCURATE
        # The last iterate at the iteration limit is kept when it passes the tracker's
        # feasibility check (it is then near-optimal; the check rejects it otherwise).
        self._max_iter = osqp.SolverStatus.OSQP_MAX_ITER_REACHED
        self._time_limit = osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED
        self._time_limited = False
        self._infeasible = (
            osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE,
            osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE,
        )
        # Set up with representative values (a real piece and non-singular steering rows)
        # so that OSQP's scaling suits the updated data.
        rest = np.array(robot.max_body_velocity) * np.array([0.5, 0.2, 0.2])
        forward = tuple([BRANCH_FORWARD] * robot.n_wheels)
        first = self.piece_set(forward)
        piece_a = first.pieces[0].A if len(first) else np.zeros((0, 3))
        q, _ = layout.cost_vector(rest, np.tile(rest, (s.horizon, 1)))
        lo, hi = layout.base_bounds(rest)
        data = layout.base_data()
        layout.set_piece(data, lo, piece_a, rest, np.tile(rest, (s.horizon, 1)))
        if s.steer_rate_linearisation:
            layout.set_steer(data, lo, hi, rest, np.tile(rest, (s.horizon, 1)))
        options: dict[str, Any] = {
            "rho": 1.0,
            "verbose": False,
            "eps_abs": s.eps_abs,
            "eps_rel": s.eps_rel,
            "max_iter": s.max_iter,
            "polishing": s.polish,
            "check_termination": s.check_termination,
            "warm_starting": True,
        }
        options.update(osqp_settings)
        self._rho0 = float(options["rho"])
        self._solver = osqp.OSQP()
        self._solver.setup(layout.hessian_upper, q, layout.matrix(data), lo, hi, **options)
        # The pybind solver object under osqp.OSQP (osqp >= 1.0): the public wrapper adds
        # ~60 µs of Python per call (derivative caches, info namespaces). Without it (a
        # future wrapper), the public update / warm_start / solve are used.
        self._ext = getattr(self._solver, "_solver", None)
        if not all(
            hasattr(self._ext, name)
            for name in ("update_data_vec", "update_data_mat", "warm_start", "solve", "info")
        ):
            self._ext = None
        self._infinity = float(self._solver.constant("OSQP_INFTY"))
        self._zeros_x = np.zeros(layout.n_vars)
        self._zeros_y = np.zeros(layout.n_rows)
        self._last_data: FloatArray | None = data

    def _solve_qp(
        self,
        q: FloatArray,
        lo: FloatArray,
        hi: FloatArray,
        data: FloatArray,
        warm: tuple[FloatArray, FloatArray | None] | None,
        update_state: bool,
        time_limit_s: float | None = None,
    ) -> QpResult:
        x0, y0 = (self._zeros_x, self._zeros_y) if warm is None else warm
        if y0 is None:
            y0 = self._zeros_y
        changed = self._last_data is None or not np.array_equal(data, self._last_data)
        self._last_data = data
        ext = self._ext
        if warm is None:
            # a cold solve starts from the set-up rho, not one adapted to another problem
            self._solver.update_settings(rho=self._rho0)
        if time_limit_s is not None or self._time_limited:
            # OSQP counts the data update and the solve against its time limit
            self._solver.update_settings(time_limit=time_limit_s or _NO_TIME_LIMIT)
            self._time_limited = time_limit_s is not None
        if ext is not None:
            big = self._infinity
            ext.update_data_vec(q, np.maximum(lo, -big), np.minimum(hi, big))
            if changed:
                ext.update_data_mat(None, None, data, None)
            ext.warm_start(x0, y0)
            ext.solve()
            info, solution = ext.info, ext.solution
        else:
            if changed:
                self._solver.update(q=q, l=lo, u=hi, Ax=data)
            else:
                self._solver.update(q=q, l=lo, u=hi)
            self._solver.warm_start(x=x0, y=y0)
            res = self._solver.solve(raise_error=False)
            info, solution = res.info, res
        status = info.status_val
        if status in (self._solved, self._inaccurate, self._max_iter, self._time_limit):
            name = {
                self._solved: "solved",
                self._inaccurate: "solved_inaccurate",
                self._time_limit: "time_limit",
            }.get(status, "max_iter")
            return QpResult(np.array(solution.x), name, True, np.array(solution.y))
        name = "infeasible" if status in self._infeasible else str(info.status)
        return QpResult(None, name, False)
