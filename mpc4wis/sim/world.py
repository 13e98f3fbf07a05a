"""Localisation noise of the simulated world: what AMCL would report of the true pose."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from mpc4wis.errors import ConfigurationError, check_non_negative, check_positive
from mpc4wis.geometry import FloatArray, wrap_angle

__all__ = ["LocalisationNoise", "Localiser"]


@dataclass(frozen=True)
class LocalisationNoise:
    """Pose-estimate errors like those of AMCL on the real robot.

    The estimate is the true pose plus a slowly varying bias (a first-order Gauss-Markov
    process, used by :class:`Localiser`) plus white Gaussian jitter.

    Parameters
    ----------
    xy_std_m
        Standard deviation of the white position jitter per axis in [m].
    yaw_std_rad
        Standard deviation of the white heading jitter in [rad].
    bias_xy_std_m
        Stationary standard deviation of the slowly varying position bias in [m].
    bias_yaw_std_rad
        Stationary standard deviation of the heading bias in [rad].
    bias_time_constant_s
        Correlation time of the bias in [s].
    """

    xy_std_m: float = 0.01
    yaw_std_rad: float = 0.005
    bias_xy_std_m: float = 0.02
    bias_yaw_std_rad: float = 0.01
    bias_time_constant_s: float = 5.0

    def __post_init__(self) -> None:
        for key in ("xy_std_m", "yaw_std_rad", "bias_xy_std_m", "bias_yaw_std_rad"):
            check_non_negative(getattr(self, key), key)
        check_positive(self.bias_time_constant_s, "bias_time_constant_s")

    @classmethod
    def none(cls) -> LocalisationNoise:
        """Return a noise model that reports the true pose."""
        return cls(0.0, 0.0, 0.0, 0.0)

    @property
    def white_std(self) -> FloatArray:
        """(3,) standard deviations of the white jitter (x, y, yaw)."""
        return np.array([self.xy_std_m, self.xy_std_m, self.yaw_std_rad])

    @property
    def bias_std(self) -> FloatArray:
        """(3,) stationary standard deviations of the bias (x, y, yaw)."""
        return np.array([self.bias_xy_std_m, self.bias_xy_std_m, self.bias_yaw_std_rad])

    def observe(self, true_pose: ArrayLike, rng: np.random.Generator) -> FloatArray:
        """Return one noisy estimate (3,) of ``true_pose`` (white jitter only, no bias).

        For the slowly varying bias as well, use :meth:`localiser`.
        """
        pose = np.asarray(true_pose, dtype=np.float64)
        if pose.shape != (3,):
            raise ConfigurationError(f"true_pose: expected (x, y, yaw), got shape {pose.shape}")
        out = pose + rng.standard_normal(3) * self.white_std
        out[2] = wrap_angle(out[2])
        return out

    def localiser(self, rng: np.random.Generator) -> Localiser:
        """Return a stateful estimator with the slowly varying bias, drawing from ``rng``."""
        return Localiser(self, rng)


class Localiser:
    """A stateful pose estimator: true pose + Gauss-Markov bias + white jitter.

    Parameters
    ----------
    noise
        The noise settings.
    rng
        The random generator (seeded by the caller).
    """

    def __init__(self, noise: LocalisationNoise, rng: np.random.Generator) -> None:
        self.noise = noise
        self._rng = rng
        self._bias = rng.standard_normal(3) * noise.bias_std
        self._t_s: float | None = None

    @property
    def bias(self) -> FloatArray:
        """(3,) the present bias (x, y, yaw) in [m, m, rad]."""
        return self._bias.copy()

    def observe(self, true_pose: ArrayLike, t_s: float) -> FloatArray:
        """Return the estimate (3,) of ``true_pose`` at time ``t_s`` [s] (non-decreasing)."""
        if self._t_s is not None and t_s > self._t_s:
            dt = t_s - self._t_s
            a = math.exp(-dt / self.noise.bias_time_constant_s)
            self._bias = a * self._bias + math.sqrt(
                1.0 - a * a
            ) * self.noise.bias_std * self._rng.standard_normal(3)
        self._t_s = t_s if self._t_s is None else max(self._t_s, t_s)
        pose = np.asarray(true_pose, dtype=np.float64)
        if pose.shape != (3,):
            raise ConfigurationError(f"true_pose: expected (x, y, yaw), got shape {pose.shape}")
        out = pose + self._bias + self._rng.standard_normal(3) * self.noise.white_std
        out[2] = wrap_angle(out[2])
        return out
