"""The MPC velocity tracker: one problem, three solver backends, and the flip decision.

Where the paper penalises crossings of the discontinuity planes inside a sampling planner,
the tracker keeps the velocity inside the smooth set of the present branch vector *by
construction*: the smooth set is a union of convex cones (:func:`mpc4wis.constraints.
smooth_set`), and one convex QP per cone keeps every planned velocity inside it
(:mod:`mpc4wis.tracker.problem`). The tracker solves the pieces worth solving and keeps
the best (:class:`~mpc4wis.tracker.search.Tracker`) on OSQP, CasADi or DAQP
(:data:`BACKENDS`); a failed tick decelerates safely. A flip (stop, re-orient wheels,
resume) is the one way out of a smooth set: :class:`FlipAdvisor` prices it
(:mod:`mpc4wis.tracker.advisor`).

Usage::

    from mpc4wis.mpc import make_tracker, TrackerSettings
    tracker = make_tracker("osqp", robot, TrackerSettings.of(horizon=10, dt_s=0.05))
    sol = tracker.solve(v0, reference, branches)     # reference: (N, 3) or (3,)
    sol.command, sol.horizon, sol.piece_index, sol.status, sol.cost, sol.solve_time_s
"""

from __future__ import annotations

from mpc4wis.tracker.advisor import (
    BranchCandidate,
    FlipAdvice,
    FlipAdvisor,
    FlipAdvisorSettings,
    best_branches,
    candidate_branches,
)
from mpc4wis.tracker.backends import (
    BACKENDS,
    CASADI_CONIC_SOLVERS,
    BackendOptions,
    CasadiOptions,
    CasadiTracker,
    DaqpOptions,
    DaqpTracker,
    OsqpOptions,
    OsqpTracker,
    backend_class,
    make_tracker,
)
from mpc4wis.tracker.pieces import PieceSet, max_piece_rows
from mpc4wis.tracker.problem import QpLayout, QpProblem, build_qp, qp_layout
from mpc4wis.tracker.search import QpResult, Tracker, TrackerSolution, fallback_horizon
from mpc4wis.tracker.settings import ProblemSettings, SearchSettings, TrackerSettings
from mpc4wis.tracker.steering import SteerStep

__all__ = [
    "BACKENDS",
    "CASADI_CONIC_SOLVERS",
    "BackendOptions",
    "BranchCandidate",
    "CasadiOptions",
    "CasadiTracker",
    "DaqpOptions",
    "DaqpTracker",
    "FlipAdvice",
    "FlipAdvisor",
    "FlipAdvisorSettings",
    "OsqpOptions",
    "OsqpTracker",
    "PieceSet",
    "ProblemSettings",
    "QpLayout",
    "QpProblem",
    "QpResult",
    "SearchSettings",
    "SteerStep",
    "Tracker",
    "TrackerSettings",
    "TrackerSolution",
    "backend_class",
    "best_branches",
    "build_qp",
    "candidate_branches",
    "fallback_horizon",
    "make_tracker",
    "max_piece_rows",
    "qp_layout",
]
