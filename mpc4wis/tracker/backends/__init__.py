"""Solver backends of the tracker, registered by name behind one interface.

Each backend subclasses :class:`~mpc4wis.tracker.search.Tracker` and implements its one
method, ``_solve_qp`` (solve the layout's QP with the tick's vectors, return a
:class:`~mpc4wis.tracker.search.QpResult`). A backend's solver package is imported when
the backend is constructed, so importing this module needs none of them.
"""

from __future__ import annotations

from typing import Any

from mpc4wis.errors import ConfigurationError
from mpc4wis.model import Robot
from mpc4wis.tracker.backends.casadi import CASADI_CONIC_SOLVERS, CasadiOptions, CasadiTracker
from mpc4wis.tracker.backends.daqp import DaqpOptions, DaqpTracker
from mpc4wis.tracker.backends.osqp import OsqpOptions, OsqpTracker
from mpc4wis.tracker.search import Tracker
from mpc4wis.tracker.settings import TrackerSettings

__all__ = [
    "BACKENDS",
    "CASADI_CONIC_SOLVERS",
    "BackendOptions",
    "CasadiOptions",
    "CasadiTracker",
    "DaqpOptions",
    "DaqpTracker",
    "OsqpOptions",
    "OsqpTracker",
    "backend_class",
    "make_tracker",
]

#: The options of any backend.
BackendOptions = OsqpOptions | DaqpOptions | CasadiOptions

#: Tracker backends by name.
BACKENDS: dict[str, type[Tracker]] = {
    "osqp": OsqpTracker,
    "casadi": CasadiTracker,
    "daqp": DaqpTracker,
}


def backend_class(backend: str) -> type[Tracker]:
    """Return the tracker class of a backend name; unknown names list the known ones."""
    cls = BACKENDS.get(backend)
    if cls is None:
        raise ConfigurationError(
            f"backend: unknown tracker backend {backend!r}; choose one of {sorted(BACKENDS)}"
        )
    return cls


def make_tracker(
    backend: str,
    robot: Robot,
    settings: TrackerSettings | None = None,
    options: Any = None,
) -> Tracker:
    """Return a tracker of the named backend (``"osqp"``, ``"casadi"`` or ``"daqp"``).

    Parameters
    ----------
    backend
        A key of :data:`BACKENDS`.
    robot
        The drive.
    settings
        The problem and the search (None: the defaults).
    options
        The backend's options (:class:`OsqpOptions`, :class:`DaqpOptions` or
        :class:`CasadiOptions`; None: its defaults).
    """
    return backend_class(backend)(robot, settings, options)
