"""The simulator's localisation as a :class:`mpc4wis.pose.PoseSource`: delayed noisy fixes.

:class:`SimulatedPoseSource` samples the true pose on a fixed schedule, passes it through
a :class:`mpc4wis.sim.world.Localiser` (bias and jitter), stamps it with the time it was
taken and hands it over ``latency_s`` later, as a localiser on the robot would.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from mpc4wis.errors import ConfigurationError, check_finite, check_non_negative, check_positive
from mpc4wis.geometry import FloatArray
from mpc4wis.pose import PoseFix
from mpc4wis.sim.world import Localiser

__all__ = ["SimulatedPoseSource"]

#: Slack on the schedule [s]: a poll this early for a sample (or release) time counts.
_EPS_S = 1e-9


class SimulatedPoseSource:
    """Fixes of the true pose at ``rate_hz``, with localisation noise, ``latency_s`` late.

    Sample times are ``start_s + k / rate_hz``. The first poll at or after a sample time
    takes the present true pose once, observes it through the localiser and stamps the fix
    with the poll's time (when that pose was true: a late poll stamps late, never early);
    the fix is returned by the first poll at or after ``stamp + latency_s``. A poll that
    comes late for several sample times samples once and skips the others (counted in
    :attr:`skipped`), like a schedule.

    Parameters
    ----------
    true_pose
        Returns the present true pose ``(x, y, yaw)``.
    localiser
        The noise: its :class:`~mpc4wis.sim.world.LocalisationNoise` also gives each fix's
        covariance, the white variance plus the stationary variance of the bias.
    rate_hz
        Fixes per second, > 0.
    latency_s
        Delay from a fix's stamp to its release in [s], >= 0.
    start_s
        The first sample time in [s]; the time of the first poll when None.
    """

    def __init__(
        self,
        true_pose: Callable[[], ArrayLike],
        localiser: Localiser,
        *,
        rate_hz: float = 10.0,
        latency_s: float = 0.05,
        start_s: float | None = None,
    ) -> None:
        if not callable(true_pose):
            raise ConfigurationError("true_pose: expected a function returning (x, y, yaw)")
        if not isinstance(localiser, Localiser):
            raise ConfigurationError(
                f"localiser: expected a Localiser, got {type(localiser).__name__}"
            )
        self._true_pose = true_pose
        self.localiser = localiser
        self.rate_hz = check_positive(rate_hz, "rate_hz")
        self.latency_s = check_non_negative(latency_s, "latency_s")
        self._start_s = None if start_s is None else check_finite(start_s, "start_s")
        noise = localiser.noise
        variance = noise.white_std**2 + noise.bias_std**2
        self._covariance: FloatArray = np.diag(variance)
        self._next = 0  # index of the next sample time
        # fixes wait here for their release: at most latency · rate + 1 of them
        self._pending: deque[PoseFix] = deque()
        self._last_poll_s = -math.inf
        self._closed = False
        self.produced = 0
        self.released = 0
        self.skipped = 0

    @property
    def covariance(self) -> FloatArray:
        """(3, 3) the covariance every fix carries [m², m², rad²] (a copy)."""
        return self._covariance.copy()

    @property
    def start_s(self) -> float | None:
        """The first sample time in [s] (None until the first poll when not given)."""
        return self._start_s

    def sample_time(self, k: int) -> float:
        """Return sample time ``k`` in [s] (after the start is known)."""
        if self._start_s is None:
            raise ConfigurationError("start_s: not known before the first poll")
        return self._start_s + k / self.rate_hz

    def poll(self, now_s: float) -> list[PoseFix]:
        """Sample when a sample time has come; return the fixes due by ``now_s``, oldest first.

        ``now_s`` [s] must not go backwards. A closed source returns nothing.
        """
        now = check_finite(now_s, "now_s")
        if now < self._last_poll_s:
            raise ConfigurationError(
                f"now_s: must not go backwards (last poll {self._last_poll_s}, got {now})"
            )
        self._last_poll_s = now
        if self._closed:
            return []
        if self._start_s is None:
            self._start_s = now
        due = math.floor((now - self._start_s) * self.rate_hz + _EPS_S * self.rate_hz)
        if due >= self._next:
            self.skipped += due - self._next
            # the pose sampled now is true now: a late poll stamps it late, not early
            stamp = now
            observed = self.localiser.observe(self._true_pose(), stamp)
            self._pending.append(PoseFix(stamp, observed, self._covariance))
            self.produced += 1
            self._next = due + 1
        out: list[PoseFix] = []
        while self._pending and now + _EPS_S >= self._pending[0].stamp_s + self.latency_s:
            out.append(self._pending.popleft())
        self.released += len(out)
        return out

    def stats(self) -> dict[str, int]:
        """Return the counters: fixes produced, released, waiting, sample times skipped."""
        return {
            "produced": self.produced,
            "released": self.released,
            "pending": len(self._pending),
            "skipped": self.skipped,
        }

    def close(self) -> None:
        """Stop: drop the fixes still waiting; later polls return nothing."""
        self._closed = True
        self._pending.clear()

    def __enter__(self) -> SimulatedPoseSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
