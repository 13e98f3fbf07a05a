"""Solver backends of the tracker, registered by name behind one interface.

Each backend subclasses :class:`~mpc4wis.tracker.search.Tracker` and implements its one
method, ``_solve_qp`` (solve the layout's QP with the tick's vectors, return a
:class:`~mpc4wis.tracker.search.QpResult`). A backend's solver package is imported when
the backend is constructed, so importing this module needs none of them.
"""

from __future__ import annotations

from mpc4wis.errors import ConfigurationError
from mpc4wis.model import Robot
from mpc4wis.tracker.backends.casadi import CasadiTracker
from mpc4wis.tracker.backends.daqp import DaqpTracker
from mpc4wis.tracker.backends.osqp import OsqpTracker
from mpc4wis.tracker.problem import TrackerSettings
from mpc4wis.tracker.search import Tracker

__all__ = ["BACKENDS", "CasadiTracker", "DaqpTracker", "OsqpTracker", "make_tracker"]

#: Tracker backends by name.
BACKENDS: dict[str, type[Tracker]] = {
    "osqp": OsqpTracker,
    "casadi": CasadiTracker,
    "daqp": DaqpTracker,
}


def make_tracker(backend: str, robot: Robot, settings: TrackerSettings | None = None) -> Tracker:
    """Return a tracker of the named backend (``"osqp"``, ``"casadi"`` or ``"daqp"``)."""
    cls = BACKENDS.get(backend)
    if cls is None:
        raise ConfigurationError(
            f"backend: unknown tracker backend {backend!r}; choose one of {sorted(BACKENDS)}"
        )
    return cls(robot, settings)
