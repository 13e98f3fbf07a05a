"""The exception hierarchy: every error mpc4wis raises derives from :class:`Mpc4wisError`."""

from __future__ import annotations

__all__ = [
    "BusFaultError",
    "ConfigurationError",
    "InfeasibleProblemError",
    "Mpc4wisError",
    "SolverError",
]


class Mpc4wisError(Exception):
    """Base class of every exception raised by mpc4wis."""


class ConfigurationError(Mpc4wisError, ValueError):
    """Bad configuration or input; the message names the field and the fix."""


class InfeasibleProblemError(Mpc4wisError):
    """An optimisation or planning problem has no feasible point."""


class SolverError(Mpc4wisError):
    """A numerical solver failed or returned an unusable result."""


class BusFaultError(Mpc4wisError):
    """A CAN bus or drive fault (stale feedback, axis error, bus error)."""
