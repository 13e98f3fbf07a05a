"""The tracker on CasADi: the QP through a ``conic`` plugin, or the exact NLP via ``nlpsol``."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from mpc4wis.errors import ConfigurationError, check_fields, check_integer
from mpc4wis.geometry import FloatArray
from mpc4wis.model import Robot
from mpc4wis.tracker.search import QpResult, Tracker
from mpc4wis.tracker.settings import TrackerSettings

__all__ = ["CASADI_CONIC_SOLVERS", "CasadiOptions", "CasadiTracker"]


#: CasADi ``conic`` plugins that :class:`CasadiTracker` accepts.
CASADI_CONIC_SOLVERS: tuple[str, ...] = ("qpoases", "daqp", "osqp", "proxqp", "highs", "qrqp")
#: The methods of :class:`CasadiTracker`.
CASADI_METHODS: tuple[str, ...] = ("conic", "nlp")


@dataclass(frozen=True)
class CasadiOptions:
    """CasADi's options for the tracker.

    Attributes
    ----------
    solver
        The ``conic`` plugin that solves the QP (one of :data:`CASADI_CONIC_SOLVERS`).
    method
        ``"conic"``: the QP of :mod:`mpc4wis.tracker.problem`, for parity with the other
        backends. ``"nlp"``: the same cost and linear rows, but the steering-rate limit
        exact (see :class:`CasadiTracker`).
    eps_abs, eps_rel
        Tolerances of the plugins that take them (OSQP, ProxQP) and of IPOPT.
    max_iter
        Iteration limit of the iterative plugins.
    polish, check_termination
        OSQP plugin options (see :class:`~mpc4wis.tracker.backends.osqp.OsqpOptions`).
    """

    solver: str = "daqp"
    method: str = "conic"
    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    max_iter: int = 1000
    polish: bool = False
    check_termination: int = 5

    def __post_init__(self) -> None:
        if self.solver not in CASADI_CONIC_SOLVERS:
            raise ConfigurationError(
                f"solver: unknown conic plugin {self.solver!r}; choose one of "
                f"{CASADI_CONIC_SOLVERS}"
            )
        if self.method not in CASADI_METHODS:
            raise ConfigurationError(
                f"method: unknown method {self.method!r}; choose one of {CASADI_METHODS}"
            )
        check_fields(self, positive=("eps_abs", "eps_rel"))
        check_integer(self.max_iter, "max_iter")
        check_integer(self.check_termination, "check_termination")


_CONIC_OPTIONS: dict[str, Any] = {
    "qpoases": lambda s: {"printLevel": "none", "sparse": True},
    "daqp": lambda s: {},
    "osqp": lambda s: {
        "osqp": {
            "verbose": False,
            "eps_abs": s.eps_abs,
            "eps_rel": s.eps_rel,
            "max_iter": s.max_iter,
            "polishing": s.polish,
            "check_termination": s.check_termination,
        },
        "warm_start_primal": True,
    },
    "proxqp": lambda s: {"proxqp": {"eps_abs": s.eps_abs, "max_iter": s.max_iter}},
    "highs": lambda s: {"highs": {"output_flag": False}},
    "qrqp": lambda s: {"print_iter": False, "print_header": False, "print_info": False},
}


class CasadiTracker(Tracker):
    """The tracker on CasADi: the same QP through ``conic``, or the exact NLP via ``nlpsol``.

    Parameters
    ----------
    robot, settings
        See :class:`~mpc4wis.tracker.search.Tracker`.
    options
        CasADi's options (None: the defaults); ``options.solver`` names the conic plugin.
        With ``options.method`` ``"conic"`` (default) the QP of
        :mod:`mpc4wis.tracker.problem` is solved, for parity with the other backends;
        ``"nlp"`` keeps the same cost and linear rows, but the steering-rate limit exact:
        ``|cross(u_{k-1}, u_k)| <= tan(ω_max·dt)·dot(u_{k-1}, u_k)`` per wheel, i.e. the
        wheel angle turns by at most ``ω_max·dt`` per step; a wheel at rest at either end
        (its singular line) is unconstrained. Solved by IPOPT, warm-started from the QP
        solution of the piece (slower: not for the 100 Hz loop).
    """

    backend: ClassVar[str] = "casadi"
    options_type: ClassVar[type] = CasadiOptions

    def __init__(
        self,
        robot: Robot,
        settings: TrackerSettings | None = None,
        options: CasadiOptions | None = None,
    ) -> None:
        super().__init__(robot, settings, options)
        import casadi

        self._ca = casadi
        o, layout = self.options, self.layout
        plugin = o.solver
        if not casadi.has_conic(plugin):
            raise ConfigurationError(
                f"solver: this CasADi build has no {plugin!r} conic plugin; choose "
                "another of " + ", ".join(p for p in _CONIC_OPTIONS if casadi.has_conic(p))
            )
        hess = layout.hessian
        self._h_sparsity = casadi.Sparsity(
            hess.shape[0], hess.shape[1], hess.indptr.tolist(), hess.indices.tolist()
        )
        self._h = casadi.DM(self._h_sparsity, hess.data)
        self._a_sparsity = casadi.Sparsity(
            layout.n_rows, layout.n_vars, layout.indptr.tolist(), layout.indices.tolist()
        )
        plugin_options = dict(_CONIC_OPTIONS[plugin](o))
        plugin_options["error_on_fail"] = False
        self._conic = casadi.conic(
            "mpc4wis_tracker",
            plugin,
            {"h": self._h_sparsity, "a": self._a_sparsity},
            plugin_options,
        )
        self._inf = np.full(layout.n_vars, np.inf)
        self._nlp: Any = None
        if o.method == "nlp":
            self._nlp = self._build_nlp()

    def _solve_qp(
        self,
        q: FloatArray,
        lo: FloatArray,
        hi: FloatArray,
        data: FloatArray,
        warm: tuple[FloatArray, FloatArray | None] | None,
        time_limit_s: float | None = None,
    ) -> QpResult:
        # CasADi's conic plugins take no per-call time limit: only the piece loop keeps
        # to the tracker's time budget.
        ca = self._ca
        args: dict[str, Any] = {
            "h": self._h,
            "g": q,
            "a": ca.DM(self._a_sparsity, data),
            "lba": lo,
            "uba": hi,
            "lbx": -self._inf,
            "ubx": self._inf,
        }
        if warm is not None:
            args["x0"] = warm[0]
        try:
            res = self._conic(**args)
        except RuntimeError as exc:  # a plugin that raises despite error_on_fail=False
            return QpResult(None, f"error: {exc}", False)
        stats = self._conic.stats()
        ok = bool(stats.get("success", False))
        status = str(stats.get("return_status", ""))
        own = float(stats.get("t_wall_solver", 0.0))
        x = np.asarray(res["x"], dtype=np.float64).reshape(-1)
        if not ok:
            lowered = status.lower()
            name = "infeasible" if "infeas" in lowered else f"failed ({status})"
            return QpResult(None, name, False, solver_time_s=own)
        if self._nlp is None:
            return QpResult(x, "solved", True, solver_time_s=own)
        return self._solve_nlp(q, lo, hi, data, x)

    # -- exact steering-rate NLP -----------------------------------------------------------
    def _build_nlp(self) -> Any:
        ca = self._ca
        s, layout, robot = self.problem, self.layout, self.robot
        n_h, n_w = s.horizon, robot.n_wheels
        x = ca.SX.sym("x", layout.n_vars)
        v0 = ca.SX.sym("v0", 3)
        g_lin = ca.SX.sym("q", layout.n_vars)
        a_data = ca.SX.sym("a", layout.nnz)
        a_mat = ca.SX(self._a_sparsity, a_data)
        h_np = layout.hessian.toarray()
        cost = 0.5 * ca.dot(x, ca.mtimes(ca.DM(h_np), x)) + ca.dot(g_lin, x)
        steer_start = layout.blocks["steer"].start if "steer" in layout.blocks else layout.n_rows
        rows = [ca.mtimes(a_mat, x)[:steer_start]]
        m = robot.contact_matrix
        tan_step = math.tan(min(robot.max_steer_rate_rad_s * s.dt_s, 0.5 * math.pi - 1e-6))
        prev = v0
        for k in range(n_h):
            vk = x[3 * k : 3 * k + 3]
            for i in range(n_w):
                mi = ca.DM(m[i])
                u_prev, u_now = ca.mtimes(mi, prev), ca.mtimes(mi, vk)
                cross = u_prev[0] * u_now[1] - u_prev[1] * u_now[0]
                dot = u_prev[0] * u_now[0] + u_prev[1] * u_now[1]
                rows.append(ca.vertcat(cross - tan_step * dot, -cross - tan_step * dot))
            prev = vk
        self._n_lin = steer_start
        self._checked_rows = steer_start
        self._n_exact = 2 * n_h * n_w
        nlp = {"x": x, "p": ca.vertcat(v0, g_lin, a_data), "f": cost, "g": ca.vertcat(*rows)}
        opts = {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
            "ipopt.tol": min(self.options.eps_abs, 1e-6),
            "ipopt.max_iter": 200,
            "error_on_fail": False,
        }
        return ca.nlpsol("mpc4wis_tracker_nlp", "ipopt", nlp, opts)

    def _solve_nlp(
        self, q: FloatArray, lo: FloatArray, hi: FloatArray, data: FloatArray, x0: FloatArray
    ) -> QpResult:
        # v_0 is recovered from the first accel rows' bounds (l = v_0 - a·dt).
        v0 = lo[:3] + self.robot.max_body_accel * self.problem.dt_s
        lbg = np.concatenate([lo[: self._n_lin], np.full(self._n_exact, -np.inf)])
        ubg = np.concatenate([hi[: self._n_lin], np.zeros(self._n_exact)])
        res = self._nlp(x0=x0, p=np.concatenate([v0, q, data]), lbg=lbg, ubg=ubg)
        stats = self._nlp.stats()
        if not stats.get("success", False):
            return QpResult(None, f"failed ({stats.get('return_status', '')})", False)
        return QpResult(np.asarray(res["x"], dtype=np.float64).reshape(-1), "solved", True)
