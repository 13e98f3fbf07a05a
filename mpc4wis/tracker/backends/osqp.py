"""The tracker on OSQP: one solver set up once, then ``update`` + warm start per QP."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from mpc4wis.errors import check_fields, check_flags, check_integer
from mpc4wis.geometry import FloatArray
from mpc4wis.model import BRANCH_FORWARD, Robot
from mpc4wis.tracker.search import QpResult, Tracker
from mpc4wis.tracker.settings import TrackerSettings

__all__ = ["OsqpOptions", "OsqpTracker"]


@dataclass(frozen=True)
class OsqpOptions:
    """OSQP's options for the tracker.

    Attributes
    ----------
    eps_abs, eps_rel
        Absolute and relative tolerances.
    max_iter
        Iteration limit (the last iterate is kept when it passes the tracker's feasibility
        check: a bounded solve time for the 100 Hz loop).
    polish
        Solution polishing (an active-set refinement to high accuracy; OSQP then prints a
        line to stdout when no constraint is active).
    check_termination
        Check the termination criteria every this many iterations (warm-started ticks
        often converge in fewer than OSQP's default 25).
    rho
        The ADMM step size at set-up (and for every cold solve).
    """

    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    max_iter: int = 1000
    polish: bool = False
    check_termination: int = 5
    rho: float = 1.0

    def __post_init__(self) -> None:
        check_fields(self, positive=("eps_abs", "eps_rel", "rho"))
        check_integer(self.max_iter, "max_iter")
        check_integer(self.check_termination, "check_termination")
        check_flags(self, ("polish",))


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
        See :class:`~mpc4wis.tracker.search.Tracker`.
    options
        OSQP's options (None: the defaults).
    """

    backend: ClassVar[str] = "osqp"
    options_type: ClassVar[type] = OsqpOptions

    def __init__(
        self,
        robot: Robot,
        settings: TrackerSettings | None = None,
        options: OsqpOptions | None = None,
    ) -> None:
        super().__init__(robot, settings, options)
        import osqp

        s, o, layout = self.problem, self.options, self.layout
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
        held = np.tile(rest, (s.horizon, 1))
        q, _, lo, hi, data = layout.assemble(rest, held, piece_a, held)
        setup: dict[str, Any] = {
            "rho": o.rho,
            "verbose": False,
            "eps_abs": o.eps_abs,
            "eps_rel": o.eps_rel,
            "max_iter": o.max_iter,
            "polishing": o.polish,
            "check_termination": o.check_termination,
            "warm_starting": True,
        }
        self._solver = osqp.OSQP()
        self._solver.setup(layout.hessian_upper, q, layout.matrix(data), lo, hi, **setup)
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
            self._solver.update_settings(rho=float(self.options.rho))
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
            return QpResult(
                np.array(solution.x), name, True, np.array(solution.y), _own_time(info)
            )
        name = "infeasible" if status in self._infeasible else str(info.status)
        return QpResult(None, name, False, solver_time_s=_own_time(info))


def _own_time(info: Any) -> float:
    """Return OSQP's own time of the last call in [s]: data update, solve and polish."""
    return float(
        getattr(info, "update_time", 0.0)
        + getattr(info, "solve_time", 0.0)
        + getattr(info, "polish_time", 0.0)
    )
