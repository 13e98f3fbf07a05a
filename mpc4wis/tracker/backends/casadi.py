"""The tracker on CasADi: the QP through a ``conic`` plugin, or the exact NLP via ``nlpsol``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from mpc4wis.errors import ConfigurationError, check_fields, check_flags, check_integer
from mpc4wis.geometry import FloatArray
from mpc4wis.model import Robot
from mpc4wis.tracker import exact
from mpc4wis.tracker.backends.casadi_nlp import NLP_SOLVERS, exact_nlp_solver, structure
from mpc4wis.tracker.search import QpResult, Tracker
from mpc4wis.tracker.settings import TrackerSettings

__all__ = ["CASADI_CONIC_SOLVERS", "CASADI_METHODS", "CasadiOptions", "CasadiTracker"]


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
        exact (see :class:`CasadiTracker`); the registry's ``mpc-casadi`` runs it.
    eps_abs, eps_rel
        Tolerances of the plugins that take them (OSQP, ProxQP).
    max_iter
        Iteration limit of the iterative plugins.
    polish, check_termination
        OSQP plugin options (see :class:`~mpc4wis.tracker.backends.osqp.OsqpOptions`).
    nlp_solver
        ``method="nlp"``: the ``nlpsol`` plugin, ``"ipopt"`` (interior point, exact
        Hessian; the default) or ``"sqpmethod"`` (SQP with a limited-memory Hessian, its
        QPs solved by ``qp_solver``). Measured in closed loop (``benchmarks/casadi_exact.py``,
        README: four scenarios × two seeds): IPOPT solved all 263 NLPs; sqpmethod was not
        reliably faster (p99 37-63 ms against IPOPT's 62-104 ms over two runs) and failed
        on 37 of 371 (a too-small search direction or the iteration limit: the exact rows
        are indefinite quadratic forms), where the linearised QP's solution then stood.
    qp_solver
        ``nlp_solver="sqpmethod"``: the ``conic`` plugin of its QPs (one of
        :data:`CASADI_CONIC_SOLVERS`).
    codegen
        ``method="nlp"``: generate the NLP's functions as C, compile them once with the
        system C compiler and load the cached library
        (:mod:`mpc4wis.tracker.backends.casadi_nlp`); False evaluates them uncompiled.
    nlp_tol
        Tolerance of the NLP solver (IPOPT's ``tol``, SQP's primal and dual tolerances).
    nlp_max_iter
        Iteration limit of the NLP solver.
    """

    solver: str = "daqp"
    method: str = "conic"
    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    max_iter: int = 1000
    polish: bool = False
    check_termination: int = 5
    nlp_solver: str = "ipopt"
    qp_solver: str = "daqp"
    codegen: bool = True
    nlp_tol: float = 1e-6
    nlp_max_iter: int = 200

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
        if self.nlp_solver not in NLP_SOLVERS:
            raise ConfigurationError(
                f"nlp_solver: unknown nlpsol plugin {self.nlp_solver!r}; choose one of "
                f"{NLP_SOLVERS}"
            )
        if self.qp_solver not in CASADI_CONIC_SOLVERS:
            raise ConfigurationError(
                f"qp_solver: unknown conic plugin {self.qp_solver!r} for sqpmethod's QPs; "
                f"choose one of {CASADI_CONIC_SOLVERS}"
            )
        check_fields(self, positive=("eps_abs", "eps_rel", "nlp_tol"))
        check_integer(self.max_iter, "max_iter")
        check_integer(self.check_termination, "check_termination")
        check_integer(self.nlp_max_iter, "nlp_max_iter")
        check_flags(self, ("polish", "codegen"))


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
        ``"nlp"`` keeps the same cost and linear rows, but the steering-rate limit exact
        (:mod:`mpc4wis.tracker.exact`): ``|u_{k-1} × u_k| <= tan(ω_max·dt)·(u_{k-1} · u_k)``
        per wheel and step, i.e. each wheel turns by at most ``ω_max·dt`` per step; a
        wheel that stops at either end meets it. Each piece is solved by the conic QP
        (the linearised problem) and then, unless that QP's solution is already the NLP's
        optimum (no linearised steering row active and the exact rows met), by ``nlpsol``
        warm-started from that solution; with ``codegen`` the NLP's functions are compiled
        C, built on the first construction and loaded from the cache afterwards
        (:mod:`mpc4wis.tracker.backends.casadi_nlp`). The tracker's second steering pass
        is skipped (the exact rows need no re-linearisation). Should the NLP solver fail
        on a piece, the QP's solution stands for it (the exact check of the first step
        then still applies).

    Raises
    ------
    ConfigurationError
        When the conic plugin is missing from this CasADi build, or with ``codegen``, when
        no C compiler is found (``codegen=False`` evaluates the NLP uncompiled).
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
        #: NLP solves that failed on a piece, the QP's solution then standing for it
        #: (counted over the tracker's life: :meth:`reset` keeps it).
        self.nlp_failures = 0
        #: NLPs solved, and pieces whose QP solution was already the NLP's optimum (no
        #: NLP solved: :meth:`_qp_is_exact`), over the tracker's life.
        self.nlp_solves = 0
        self.nlp_skipped = 0
        if o.method == "nlp":
            if o.nlp_solver == "sqpmethod" and not casadi.has_conic(o.qp_solver):
                raise ConfigurationError(
                    f"qp_solver: this CasADi build has no {o.qp_solver!r} conic plugin; "
                    "choose another of "
                    + ", ".join(p for p in _CONIC_OPTIONS if casadi.has_conic(p))
                )
            shape = structure(robot, layout)
            self._n_lin, self._n_exact = shape.n_linear, shape.n_exact
            self._checked_rows = shape.n_linear  # the steering block is not solved for
            self._nlp = exact_nlp_solver(robot, layout, o)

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
    @property
    def method(self) -> str:
        """``"conic"`` or ``"nlp"`` (:attr:`CasadiOptions.method`)."""
        return str(self.options.method)

    def _relinearise(self, tick: Any, best: Any, q: FloatArray) -> Any:
        # The exact rows do not depend on a linearisation: a second pass would only solve
        # the same NLP from a different QP start.
        if self._nlp is not None:
            return best
        return super()._relinearise(tick, best, q)

    def _solve_nlp(
        self, q: FloatArray, lo: FloatArray, hi: FloatArray, data: FloatArray, x0: FloatArray
    ) -> QpResult:
        # v_0 is recovered from the first accel rows' bounds (l = v_0 - a·dt).
        v0 = lo[:3] + self.robot.max_body_accel * self.problem.dt_s
        if self._qp_is_exact(x0, lo, hi, data, v0):
            self.nlp_skipped += 1
            return QpResult(x0, "solved", True)
        self.nlp_solves += 1
        lbg = np.concatenate([lo[: self._n_lin], np.full(self._n_exact, -np.inf)])
        ubg = np.concatenate([hi[: self._n_lin], np.zeros(self._n_exact)])
        try:
            res = self._nlp(x0=x0, p=np.concatenate([v0, q, data]), lbg=lbg, ubg=ubg)
        except RuntimeError as exc:
            self.nlp_failures += 1
            return QpResult(x0, f"solved (nlp error: {exc})", True)
        stats = self._nlp.stats()
        if not stats.get("success", False):
            self.nlp_failures += 1
            return QpResult(x0, f"solved (nlp {stats.get('return_status', 'failed')})", True)
        return QpResult(np.asarray(res["x"], dtype=np.float64).reshape(-1), "solved", True)

    def _qp_is_exact(
        self, x: FloatArray, lo: FloatArray, hi: FloatArray, data: FloatArray, v0: FloatArray
    ) -> bool:
        """Return True when the QP's solution ``x`` is already the NLP's optimum.

        So it is, exactly, when no linearised steering row is active at ``x`` and ``x``
        meets the exact rows: the QP is convex, so ``x`` is then also the optimum of the
        QP without its steering rows, a relaxation of the NLP (same cost, same linear
        rows, no steering limit) whose optimum the NLP admits.
        """
        block = self.layout.blocks.get("steer")
        if block is not None and block.stop > block.start:
            rows = slice(block.start, block.stop)
            self._a_matrix.data[:] = data
            ax = self._a_matrix @ x
            tol = self.search.active_tolerance_m_s
            if not (np.all(ax[rows] > lo[rows] + tol) and np.all(ax[rows] < hi[rows] - tol)):
                return False
        horizon = x.reshape(self.problem.horizon, 3)
        return bool(np.max(exact.exact_rows(self.robot, self.problem.dt_s, v0, horizon)) <= 0.0)
