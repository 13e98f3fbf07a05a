"""mpc4wis: motion planning and control for 4WIS drives with limited steering range.

The names a user needs first::

    from mpc4wis import Robot, make_planner, run_closed_loop, NavigationStack

:class:`Robot` (geometry and limits), :func:`make_planner` (any planner of the registry by
name), :func:`run_closed_loop` (one simulated run), :class:`NavigationStack` (the stack the
simulator and the robot loop both run) and the exceptions, all derived from
:class:`Mpc4wisError`. The stack, the planners and the simulator load on first use, so
``import mpc4wis`` stays light.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from mpc4wis.errors import (
    BusFaultError,
    ConfigurationError,
    InfeasibleProblemError,
    Mpc4wisError,
    SolverError,
)
from mpc4wis.model import Robot, WheelCommand

if TYPE_CHECKING:
    from mpc4wis.planning.registry import make_planner
    from mpc4wis.sim.runner import run_closed_loop
    from mpc4wis.stack import NavigationStack

__all__ = [
    "BusFaultError",
    "ConfigurationError",
    "InfeasibleProblemError",
    "Mpc4wisError",
    "NavigationStack",
    "Robot",
    "SolverError",
    "WheelCommand",
    "make_planner",
    "run_closed_loop",
]
__version__ = "0.1.0"

#: Names loaded on first use, and their modules.
_LAZY = {
    "NavigationStack": "mpc4wis.stack",
    "make_planner": "mpc4wis.planning.registry",
    "run_closed_loop": "mpc4wis.sim.runner",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'mpc4wis' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
