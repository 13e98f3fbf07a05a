"""The simulated pose source: schedule, latency, stamps, noise and determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mpc4wis.errors import ConfigurationError
from mpc4wis.geometry import wrap_angle
from mpc4wis.pose import PoseFix, PoseSource
from mpc4wis.sim.localisation import SimulatedPoseSource
from mpc4wis.sim.world import LocalisationNoise, Localiser


class Clock:
    """A simulated world: the true pose is a function of the present time."""

    def __init__(self) -> None:
        self.t = 0.0

    def pose(self) -> np.ndarray:
        return self.at(self.t)

    @staticmethod
    def at(t: float) -> np.ndarray:
        return np.array([0.5 * t, -0.2 * t, wrap_angle(3.0 + 0.4 * t)])


def run(
    source: SimulatedPoseSource, clock: Clock, end_s: float, dt: float = 0.01
) -> list[tuple[float, PoseFix]]:
    """Poll every ``dt`` up to ``end_s``; return (release time, fix) pairs."""
    out = []
    for k in range(round(end_s / dt) + 1):
        clock.t = k * dt
        out.extend((clock.t, fix) for fix in source.poll(clock.t))
    return out


def make(seed: int = 1, noise: LocalisationNoise | None = None, **kwargs: float) -> tuple:
    clock = Clock()
    localiser = Localiser(noise or LocalisationNoise(), np.random.default_rng(seed))
    return SimulatedPoseSource(clock.pose, localiser, **kwargs), clock  # type: ignore[arg-type]


def test_rate_latency_and_stamps() -> None:
    source, clock = make(rate_hz=10.0, latency_s=0.05)
    assert isinstance(source, PoseSource)
    got = run(source, clock, 2.0)
    stamps = [fix.stamp_s for _, fix in got]
    # samples at 0.0, 0.1, ..., 2.0; the one at 2.0 is not due before 2.05
    np.testing.assert_allclose(stamps, np.arange(20) / 10.0, atol=1e-12)
    for released, fix in got:
        assert fix.stamp_s + 0.05 - 1e-9 <= released < fix.stamp_s + 0.05 + 0.01
    assert source.stats() == {"produced": 21, "released": 20, "pending": 1, "skipped": 0}


def test_zero_latency_releases_at_the_sample() -> None:
    source, clock = make(rate_hz=20.0, latency_s=0.0)
    got = run(source, clock, 1.0)
    assert len(got) == 21
    for released, fix in got:
        assert released == pytest.approx(fix.stamp_s, abs=1e-12)


def test_without_noise_the_fixes_are_the_truth() -> None:
    source, clock = make(noise=LocalisationNoise.none(), rate_hz=7.0, latency_s=0.12)
    got = run(source, clock, 3.0, dt=1 / 70)
    assert len(got) == 21  # stamps k/7 up to 3.0 - 0.12
    for _, fix in got:
        np.testing.assert_allclose(fix.pose, Clock.at(fix.stamp_s), atol=1e-12)
        np.testing.assert_array_equal(fix.covariance, np.zeros((3, 3)))


def test_the_covariance_is_white_plus_bias_variance() -> None:
    noise = LocalisationNoise(xy_std_m=0.03, yaw_std_rad=0.01, bias_xy_std_m=0.04)
    source, _ = make(noise=noise)
    expected = np.diag([0.03**2 + 0.04**2, 0.03**2 + 0.04**2, 0.01**2 + 0.01**2])
    np.testing.assert_allclose(source.covariance, expected)


def test_a_seeded_rng_makes_the_fixes_repeat() -> None:
    runs = [run(*make(seed=seed), 2.0) for seed in (5, 5, 6)]
    first, again, other = ([fix.pose for _, fix in r] for r in runs)
    np.testing.assert_array_equal(first, again)
    assert not np.allclose(first, other)
    truth = [Clock.at(fix.stamp_s) for _, fix in runs[0]]
    assert 0.0 < np.abs(np.array(first) - truth).max() < 0.2


def test_a_late_poll_samples_once_and_skips_the_missed_times() -> None:
    source, clock = make(rate_hz=10.0, latency_s=0.0)
    assert len(source.poll(0.0)) == 1
    clock.t = 0.35
    got = source.poll(0.35)
    # the pose taken at 0.35 s was true then: stamped with the poll, not the sample time
    assert [fix.stamp_s for fix in got] == [pytest.approx(0.35)]
    assert source.skipped == 2
    assert source.poll(0.36) == []
    assert len(source.poll(0.4)) == 1


def test_a_given_start_waits_for_it() -> None:
    source, clock = make(rate_hz=10.0, latency_s=0.05, start_s=1.0)
    got = run(source, clock, 1.2)
    assert [fix.stamp_s for _, fix in got] == [pytest.approx(1.0), pytest.approx(1.1)]
    assert source.start_s == 1.0


def test_close_drops_the_waiting_fixes() -> None:
    with make(latency_s=0.5)[0] as source:
        source.poll(0.0)
        assert source.stats()["pending"] == 1
    assert source.poll(1.0) == []
    assert source.stats()["pending"] == 0


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"rate_hz": math.inf}, "rate_hz"),
        ({"latency_s": -0.1}, "latency_s"),
        ({"start_s": math.nan}, "start_s"),
    ],
)
def test_settings_name_the_bad_field(kwargs: dict[str, float], field: str) -> None:
    with pytest.raises(ConfigurationError, match=field):
        make(**kwargs)


def test_bad_arguments_are_refused() -> None:
    localiser = LocalisationNoise().localiser(np.random.default_rng(0))
    with pytest.raises(ConfigurationError, match="true_pose"):
        SimulatedPoseSource(None, localiser)  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="localiser"):
        SimulatedPoseSource(Clock().pose, LocalisationNoise())  # type: ignore[arg-type]
    source, _ = make()
    source.poll(1.0)
    with pytest.raises(ConfigurationError, match="now_s"):
        source.poll(0.5)
    with pytest.raises(ConfigurationError, match="now_s"):
        source.poll(math.nan)
