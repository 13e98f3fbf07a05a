"""The exception hierarchy: every error mpc4wis raises derives from :class:`Mpc4wisError`."""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable

import numpy as np

__all__ = [
    "BusFaultError",
    "ConfigurationError",
    "InfeasibleProblemError",
    "Mpc4wisError",
    "SolverError",
    "check_fields",
    "check_finite",
    "check_flags",
    "check_integer",
    "check_non_negative",
    "check_positive",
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


def _number(value: object) -> float | None:
    """Return ``value`` as a finite float, or None when it is not a finite real number.

    Python and numpy reals count; booleans (``numpy.bool_`` included) do not.
    """
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        return None
    out = float(value)
    return out if math.isfinite(out) else None


def check_finite(value: object, name: str) -> float:
    """Return ``value`` as a float, or raise :class:`ConfigurationError` naming ``name``.

    ``value`` must be a finite real number (not a boolean: ``True`` is no coordinate).
    """
    out = _number(value)
    if out is None:
        raise ConfigurationError(f"{name}: must be a finite number, got {value!r}")
    return out


def check_positive(value: object, name: str) -> float:
    """Return ``value`` as a float, or raise :class:`ConfigurationError` naming ``name``.

    ``value`` must be a finite real number above zero.
    """
    out = _number(value)
    if out is None or out <= 0.0:
        raise ConfigurationError(f"{name}: must be a positive finite number, got {value!r}")
    return out


def check_non_negative(value: object, name: str) -> float:
    """Return ``value`` as a float, or raise :class:`ConfigurationError` naming ``name``.

    ``value`` must be a finite real number at or above zero.
    """
    out = _number(value)
    if out is None or out < 0.0:
        raise ConfigurationError(f"{name}: must be a finite number >= 0, got {value!r}")
    return out


def check_integer(value: object, name: str, minimum: int = 1, note: str = "") -> int:
    """Return ``value``, or raise :class:`ConfigurationError` naming ``name``.

    ``value`` must be an ``int`` (not a bool) of at least ``minimum``; ``note`` follows the
    bound in the message (e.g. ``" (0 = no cap)"``).
    """
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigurationError(f"{name}: must be an integer >= {minimum}{note}, got {value!r}")
    return value


def check_flags(obj: object, names: Iterable[str], prefix: str = "") -> None:
    """Raise :class:`ConfigurationError` unless each named attribute is True or False."""
    for key in names:
        value = getattr(obj, key)
        if not isinstance(value, bool):
            raise ConfigurationError(f"{prefix}{key}: expected True or False, got {value!r}")


def check_fields(
    obj: object,
    positive: Iterable[str] = (),
    non_negative: Iterable[str] = (),
    *,
    optional: bool = False,
    prefix: str = "",
) -> None:
    """Check attributes of a settings object with :func:`check_positive` / ``_non_negative``.

    Parameters
    ----------
    obj
        The object (typically a frozen settings dataclass in its ``__post_init__``).
    positive, non_negative
        Attribute names that must be positive, or at least zero.
    optional
        Skip attributes that are None (an optional setting left unset).
    prefix
        Put before each name in a message (e.g. ``"[can]."`` for a TOML table).
    """
    for names, check in ((positive, check_positive), (non_negative, check_non_negative)):
        for key in names:
            value = getattr(obj, key)
            if optional and value is None:
                continue
            check(value, prefix + key)
