"""The fused DAQP tick against the search it replaces (the tracker's own loop on the kernels).

:func:`mpc4wis.tracker.fused.daqp_tick` runs the piece search, the steering passes and
the steering check in one compiled call; the same tracker with the fused call switched
off runs them in Python on the same kernels. Both call the same kernels and DAQP in the
same order, so their ticks are equal exactly: same piece, status, cost, horizon, command,
counters and fallback reason.
"""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from test_kernels import HYP_SOLVE, ROBOTS, steer_horizons, tick_inputs

from mpc4wis.model import Robot
from mpc4wis.mpc import TrackerSettings, make_tracker
from mpc4wis.tracker import fused
from mpc4wis.tracker.backends.daqp_c import c_daqp_available

pytestmark = pytest.mark.skipif(
    not c_daqp_available(), reason="DAQP's C function is not available in this install"
)

_PAIRS: dict[tuple[str, TrackerSettings], tuple] = {}


def pair(name, settings=None):
    """Return a DAQP tracker on the fused tick and one on the search's loop."""
    settings = TrackerSettings() if settings is None else settings
    key = (name, settings)
    if key not in _PAIRS:
        on = make_tracker("daqp", ROBOTS[name], settings)
        off = make_tracker("daqp", ROBOTS[name], settings)
        off._fused = None  # the search of the base class, on the same kernels
        _PAIRS[key] = (on, off)
    return _PAIRS[key]


def assert_equal_ticks(got, ref):
    for field in ("status", "piece_index", "fallback", "n_pieces_solved", "truncated"):
        assert getattr(got, field) == getattr(ref, field), field
    for field in ("steer_corrected", "steer_scale", "cost", "branches"):
        assert getattr(got, field) == getattr(ref, field), field
    np.testing.assert_array_equal(got.command, ref.command)
    np.testing.assert_array_equal(got.horizon, ref.horizon)
    assert got.solver_time_s > 0.0 or got.n_pieces_solved == 0


@pytest.mark.parametrize("name", list(ROBOTS))
@HYP_SOLVE
@given(data=st.data())
def test_a_fused_tick_is_the_searchs_tick(name, data):
    on, off = pair(name)
    branches, v0, ref = data.draw(tick_inputs(name))
    lin = None
    if data.draw(st.booleans(), label="own linearisation"):
        lin = data.draw(steer_horizons(ROBOTS[name], on.problem.horizon), label="lin")
    sols = [tr.solve(v0, ref, branches, lin, update_state=False) for tr in (on, off)]
    assert_equal_ticks(*sols)


@pytest.mark.parametrize(
    "settings",
    [
        TrackerSettings.of(steer_passes=1),
        TrackerSettings.of(steer_passes=3, early_exit=False, prune_dominated=False),
        TrackerSettings.of(max_pieces=1, prune_bound=False),
        TrackerSettings.of(steer_rate_check=False),
        TrackerSettings.of(horizon=20),
    ],
    ids=["one-pass", "three-passes-no-pruning", "one-piece", "no-steer-check", "N20"],
)
def test_a_closed_loop_on_the_fused_tick_is_the_searchs(settings):
    # a drive from rest into a turn, a reversal and a stop, each tick from the last command
    on, off = pair("asymmetric", settings)
    n_h = on.problem.horizon
    refs = [[0.4, 0.1, 0.0], [0.2, 0.3, 0.8], [-0.3, 0.0, -0.5], [0.0, 0.0, 0.0]]
    for tracker in (on, off):
        tracker.reset()
    v = {id(on): np.zeros(3), id(off): np.zeros(3)}
    ticks = 0
    for r in refs:
        for _ in range(12):
            sols = []
            for tracker in (on, off):
                sol = tracker.solve(v[id(tracker)], np.tile(r, (n_h, 1)), (1, 1, 1, 1))
                v[id(tracker)] = sol.command
                sols.append(sol)
            assert_equal_ticks(*sols)
            ticks += 1
    assert on.pieces_solved == off.pieces_solved > ticks
    assert on.steer_corrections == off.steer_corrections
    assert on.fallbacks == off.fallbacks


def test_an_infeasible_start_falls_back_with_the_searchs_reason():
    # far outside the velocity box: no piece can be entered within one accel step
    on, off = pair("paper")
    v0 = np.array([3.0, -2.5, 4.0])
    sols = [tr.solve(v0, np.zeros(3), (1, 1, 1, 1), update_state=False) for tr in (on, off)]
    assert sols[0].fallback
    assert sols[0].status.startswith("fallback: ")
    assert_equal_ticks(*sols)


def test_the_fused_tick_is_used_only_where_it_is_the_twin():
    assert pair("paper")[0]._fused is not None
    budgeted = make_tracker("daqp", Robot.paper(), TrackerSettings.of(time_budget_s=1e-3))
    assert (budgeted._fused is not None) == (fused.clock_gettime_address() is not None)
    reference = make_tracker("daqp", Robot.paper(), TrackerSettings.of(compiled=False))
    assert reference._fused is None


@pytest.mark.skipif(fused.clock_gettime_address() is None, reason="no clock_gettime here")
@pytest.mark.parametrize("name", ["paper", "six"])
@HYP_SOLVE
@given(data=st.data())
def test_a_budget_that_is_never_spent_changes_no_fused_tick(name, data):
    on = pair(name, TrackerSettings.of(time_budget_s=10.0))[0]
    off = pair(name)[1]
    branches, v0, ref = data.draw(tick_inputs(name))
    sols = [tr.solve(v0, ref, branches, update_state=False) for tr in (on, off)]
    assert_equal_ticks(*sols)


@pytest.mark.skipif(fused.clock_gettime_address() is None, reason="no clock_gettime here")
def test_a_spent_budget_stops_the_fused_search_after_its_first_solve():
    # from rest every piece is a candidate and, without pruning, every one is solved; a
    # budget spent at once allows the first solve only (its DAQP limit is 10 µs: it may
    # finish or be cut), as the search does
    exhaustive = {"early_exit": False, "prune_bound": False, "prune_dominated": False}
    budgeted = TrackerSettings.of(time_budget_s=1e-12, **exhaustive)
    on = make_tracker("daqp", Robot.paper(), budgeted)
    off = make_tracker("daqp", Robot.paper(), budgeted)
    off._fused = None
    ref = np.tile([0.3, -0.4, 0.9], (on.problem.horizon, 1))
    for tracker in (on, off):
        sol = tracker.solve(np.zeros(3), ref, (1, -1, 1, -1), update_state=False)
        assert sol.n_pieces_solved == 1
        assert sol.truncated or sol.status == "solved"
        assert np.all(np.isfinite(sol.command))
    unbudgeted = pair("paper", TrackerSettings.of(**exhaustive))[0]
    sol = unbudgeted.solve(np.zeros(3), ref, (1, -1, 1, -1), update_state=False)
    assert sol.n_pieces_solved > 1  # (so the budget is what stopped the search)


def test_the_reasons_the_kernel_notes_are_the_searchs_words():
    info_i = np.zeros(fused.N_INFO_I, dtype=np.int64)
    info_f = np.zeros(fused.N_INFO_F)
    info_i[fused.I_ALL_INFEASIBLE] = 1
    fused._note(info_i, info_f, fused.REASON_FAILED, fused.DAQP_INFEASIBLE, 0.0)
    fused._note(info_i, info_f, fused.REASON_FAILED, fused.DAQP_INFEASIBLE, 0.0)
    reason = pair("paper")[0]._fused._reason
    assert reason(info_i, info_f) == "infeasible"
    fused._note(info_i, info_f, fused.REASON_VIOLATION, 1, 0.0123)
    assert info_i[fused.I_REASONS] == 3 and not info_i[fused.I_ALL_INFEASIBLE]
    assert reason(info_i, info_f) == "failed: infeasible"
    first = np.zeros(fused.N_INFO_I, dtype=np.int64)
    first[fused.I_ALL_INFEASIBLE] = 1
    fused._note(first, info_f, fused.REASON_VIOLATION, 1, 0.0123)
    assert reason(first, info_f) == "failed: solved (violation 0.012)"
    none = np.zeros(fused.N_INFO_I, dtype=np.int64)
    none[fused.I_ALL_INFEASIBLE] = 1
    assert reason(none, info_f) == "no piece reachable"
