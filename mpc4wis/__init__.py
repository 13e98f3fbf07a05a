"""mpc4wis: motion planning and control for 4WIS drives with limited steering range."""

from mpc4wis.errors import (
    BusFaultError,
    ConfigurationError,
    InfeasibleProblemError,
    Mpc4wisError,
    SolverError,
)
from mpc4wis.model import Robot, WheelCommand

__all__ = [
    "BusFaultError",
    "ConfigurationError",
    "InfeasibleProblemError",
    "Mpc4wisError",
    "Robot",
    "SolverError",
    "WheelCommand",
]
__version__ = "0.1.0"
