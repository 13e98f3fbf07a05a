"""The fault suite: every fault detected, every reaction within its documented bound."""

from __future__ import annotations

import pytest

from mpc4wis.can.config import CanSettings
from mpc4wis.can.faults import FAULTS, Fault, run_fault
from mpc4wis.errors import ConfigurationError
from mpc4wis.model import Robot

#: Against the wall clock (loops, threads, processes): run apart from parallel tests.
pytestmark = pytest.mark.realtime

#: Scheduling slack on a shared CI host [s] (the benchmark uses 20 ms).
SLACK_S = 0.06
#: Timeouts for a shared host: the simulated drives run on this process's threads, and a
#: loaded machine starves them for tens of ms (the benchmark runs the defaults).
SETTINGS = CanSettings.default(Robot.paper(), feedback_timeout_s=0.1, max_feedback_latency_s=0.06)


@pytest.mark.parametrize("fault", FAULTS, ids=[f.name for f in FAULTS])
def test_every_fault_is_caught_within_its_bound(fault: Fault) -> None:
    reaction = run_fault(fault, slack_s=SLACK_S, settings=SETTINGS)
    assert reaction.detected, reaction.reported
    assert reaction.within, (reaction.reaction_s, reaction.bound_s, reaction.reported)


@pytest.mark.parametrize(("rate_hz", "overload_s"), [(50.0, 0.0), (200.0, 0.0), (100.0, 0.025)])
@pytest.mark.parametrize("name", ["stop request", "axis error", "dropped frames"])
def test_bounds_hold_at_other_rates_and_under_overload(
    name: str, rate_hz: float, overload_s: float
) -> None:
    reaction = run_fault(
        name, rate_hz=rate_hz, overload_s=overload_s, slack_s=SLACK_S, settings=SETTINGS
    )
    assert reaction.detected, reaction.reported
    assert reaction.within, (reaction.reaction_s, reaction.bound_s, reaction.reported)
    if overload_s:
        assert reaction.gap_s >= overload_s  # the overload was real


def test_the_stop_is_timed_not_counted_under_overload() -> None:
    # 25 ms cycles: a stop counted in 10 ms cycles would take 2.5 times as long
    calm = run_fault("stop request", slack_s=SLACK_S, settings=SETTINGS)
    loaded = run_fault("stop request", overload_s=0.025, slack_s=SLACK_S, settings=SETTINGS)
    assert loaded.reaction_s <= calm.reaction_s + 3 * loaded.gap_s


def test_without_the_drives_watchdog_a_hung_host_drives_on() -> None:
    # the failure mode the watchdog check exists for: nothing stops the robot while hung
    reaction = run_fault("hung loop, watchdog off", slack_s=SLACK_S, settings=SETTINGS)
    assert "watchdog_unverified" in reaction.reported
    assert reaction.reaction_s > 0.6


def test_an_unknown_fault_name() -> None:
    with pytest.raises(ConfigurationError, match="dropped frames"):
        run_fault("gremlins")
