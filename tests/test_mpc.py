import itertools
import math

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from mpc4wis.constraints import in_smooth_set, smooth_set
from mpc4wis.errors import ConfigurationError
from mpc4wis.model import Robot, contact_velocities, steer_for_branches
from mpc4wis.mpc import (
    BACKENDS,
    CasadiOptions,
    CasadiTracker,
    DaqpOptions,
    FlipAdvisor,
    FlipAdvisorSettings,
    OsqpOptions,
    OsqpTracker,
    PieceSet,
    QpResult,
    SteerStep,
    Tracker,
    TrackerSettings,
    best_branches,
    build_qp,
    candidate_branches,
    fallback_horizon,
    make_tracker,
    max_piece_rows,
    qp_layout,
)
from mpc4wis.tracker.search import _Tick

PAPER = Robot.paper()
SETTINGS = TrackerSettings()
PROBLEM = SETTINGS.problem
FORWARD = (1, 1, 1, 1)
BACKWARD = (-1, -1, -1, -1)
VMAX = PAPER.max_body_velocity
STEP = PAPER.max_body_accel * PROBLEM.dt_s
HYP = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])

branch_vectors = st.tuples(*[st.sampled_from([1, -1])] * 4)
unit3 = st.tuples(*[st.floats(-1.0, 1.0)] * 3).map(np.array)


@pytest.fixture(scope="module")
def tracker() -> OsqpTracker:
    return OsqpTracker(PAPER, SETTINGS)


def velocity_in_set(branches, direction, scale):
    """A velocity inside the smooth set of ``branches`` near a piece centre."""
    pieces = smooth_set(PAPER, branches)
    piece = pieces[int(abs(hash(tuple(direction))) % len(pieces))]
    v = (piece.center + 0.5 * direction) * np.array([0.5, 0.5, 1.0]) * scale
    return v, piece


#: ADMM's constraint violation is a few times its tolerance (the command itself is exact).
TOL = 5 * OsqpOptions().eps_abs


def assert_within_limits(v0, horizon, tol=TOL):
    prev = np.vstack([v0, horizon[:-1]])
    assert np.all(np.abs(horizon - prev) <= STEP + tol)
    assert np.all(np.abs(horizon) <= VMAX + tol)
    rim = np.linalg.norm(contact_velocities(PAPER, horizon), axis=-1)
    assert np.all(rim <= PAPER.max_wheel_speed_rad_s * PAPER.wheel_radius_m + tol)


# ---------------------------------------------------------------------------------------
# Settings and problem structure
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("horizon", 0),
        ("dt_s", 0.0),
        ("dt_s", math.nan),
        ("tracking_weight", (1.0, 0.0, 1.0)),
        ("smoothness_weight", (1.0, -1.0, 1.0)),
        ("wheel_polygon_sides", 5),
        ("wheel_polygon_sides", 2),
        ("margin_m_s", -0.1),
        ("steer_passes", 0),
        ("max_pieces", -1),
        ("time_budget_s", 0.0),
        ("time_budget_s", math.inf),
        ("piece_gap", 1.0),
        ("piece_gap", -0.1),
    ],
)
def test_settings_reject_bad_values(field, value):
    with pytest.raises(ConfigurationError, match=field):
        TrackerSettings.of(**{field: value})


@pytest.mark.parametrize(
    ("options", "field", "value"),
    [
        (OsqpOptions, "max_iter", 0),
        (OsqpOptions, "eps_abs", 0.0),
        (OsqpOptions, "check_termination", 0),
        (DaqpOptions, "max_iter", 0),
        (CasadiOptions, "solver", "cplex-not-here"),
        (CasadiOptions, "method", "sqp-magic"),
    ],
)
def test_backend_options_reject_bad_values(options, field, value):
    with pytest.raises(ConfigurationError, match=field):
        options(**{field: value})


def test_settings_name_the_parts_of_an_unknown_field():
    with pytest.raises(ConfigurationError, match=r"eps_abs: not a tracker setting.*backend"):
        TrackerSettings.of(eps_abs=1e-3)
    with pytest.raises(ConfigurationError, match="options: the osqp backend takes OsqpOptions"):
        make_tracker("osqp", PAPER, options=DaqpOptions())
    s = TrackerSettings.of(horizon=7, steer_passes=1)
    assert (s.problem.horizon, s.search.steer_passes) == (7, 1)
    assert s.replace(horizon=8).search == s.search


def test_unknown_backend_is_refused():
    with pytest.raises(ConfigurationError, match="backend"):
        make_tracker("gurobi", PAPER)
    assert set(BACKENDS) == {"osqp", "casadi", "daqp"}


def test_max_piece_rows_counts_limited_wheels():
    assert max_piece_rows(PAPER) == 4
    narrow = Robot.rectangular(steer_min_deg=-80, steer_max_deg=80, allow_narrow_range=True)
    assert max_piece_rows(narrow) == 8
    free = Robot.rectangular(
        steer_min_deg=[-130, -180, -130, -130], steer_max_deg=[130, 180, 130, 130]
    )
    assert max_piece_rows(free) == 3


@HYP
@given(branch_vectors, unit3, unit3, st.floats(0.1, 1.0))
def test_sparsity_pattern_is_fixed(branches, a, b, scale):
    pieces = smooth_set(PAPER, branches)
    v0, _ = velocity_in_set(branches, a, scale)
    ref = np.tile(b * VMAX, (PROBLEM.horizon, 1))
    first = build_qp(PAPER, PROBLEM, v0, ref, pieces[0], None)
    second = build_qp(PAPER, PROBLEM, 0.5 * v0, -ref, pieces[-1], ref)
    for qp in (first, second):
        assert qp.A.shape == (qp_layout(PAPER, PROBLEM, 4).n_rows, 3 * PROBLEM.horizon)
        assert np.all(qp.l <= qp.u)
    assert np.array_equal(first.A.indices, second.A.indices)
    assert np.array_equal(first.A.indptr, second.A.indptr)
    assert np.array_equal(first.P.toarray(), second.P.toarray())


def test_hessian_is_symmetric_positive_definite():
    p = build_qp(PAPER, PROBLEM, np.zeros(3), np.zeros(3), smooth_set(PAPER, FORWARD)[0]).P
    dense = p.toarray()
    assert np.allclose(dense, dense.T)
    assert np.min(np.linalg.eigvalsh(dense)) > 0
    assert sp.issparse(p)


@HYP
@given(unit3, st.lists(unit3, min_size=10, max_size=10), st.lists(unit3, min_size=10, max_size=10))
def test_objective_is_the_tracking_cost(v0, ref, x):
    v0 = v0 * VMAX
    ref, x = np.array(ref) * VMAX, np.array(x) * VMAX
    qp = build_qp(PAPER, PROBLEM, v0, ref, smooth_set(PAPER, FORWARD)[0])
    q = np.array(PROBLEM.tracking_weight)
    r = np.array(PROBLEM.smoothness_weight)
    qf = np.array(PROBLEM.terminal_weight)
    dv = np.diff(np.vstack([v0, x]), axis=0)
    expected = np.sum(q * (x - ref) ** 2) + np.sum(qf * (x[-1] - ref[-1]) ** 2) + np.sum(r * dv**2)
    assert qp.objective(x.reshape(-1)) == pytest.approx(expected, rel=1e-9, abs=1e-12)


def _theta(v):
    u = contact_velocities(PAPER, v)
    return np.arctan2(u[..., 1], u[..., 0])


def _angle_gradient(v, eps=1e-6):
    """(n_w, 3) central finite differences of the wheel angles at v."""
    out = np.zeros((PAPER.n_wheels, 3))
    for j in range(3):
        d = np.zeros(3)
        d[j] = eps
        out[:, j] = np.angle(np.exp(1j * (_theta(v + d) - _theta(v - d)))) / (2 * eps)
    return out


@HYP
@given(st.lists(unit3, min_size=11, max_size=11))
def test_steering_rows_linearise_the_wheel_angle(points):
    points = np.array(points) * VMAX
    assume(np.all(np.linalg.norm(contact_velocities(PAPER, points), axis=-1) > 0.1))
    v0, lin = points[0], points[1:]
    layout = qp_layout(PAPER, PROBLEM, 4)
    values, lo, hi = layout.steer_rows(v0, lin)
    block = layout.blocks["steer"]
    data = np.zeros(layout.nnz)
    data[block.data_index] = values
    a = layout.matrix(data)[block.start : block.stop].toarray()
    limit = PAPER.max_steer_rate_rad_s * PROBLEM.dt_s
    theta = _theta(points)
    n_w = PAPER.n_wheels
    for k in range(PROBLEM.horizon):
        g_now = _angle_gradient(points[k + 1])
        g_before = _angle_gradient(points[k])
        change = np.angle(np.exp(1j * (theta[k + 1] - theta[k])))
        for i in range(n_w):
            if abs(change[i]) > math.pi - 1e-6:
                continue  # a half turn: +π and -π are the same change
            row = a[k * n_w + i]
            a_now = row[3 * k : 3 * k + 3]
            inv = float(a_now @ g_now[i]) / float(g_now[i] @ g_now[i])
            assert inv > 0
            assert np.allclose(a_now, inv * g_now[i], atol=1e-6 * max(1.0, inv))
            if k > 0:
                assert np.allclose(
                    row[3 * k - 3 : 3 * k], -inv * g_before[i], atol=1e-6 * max(1, inv)
                )
            others = np.delete(row, np.r_[max(0, 3 * k - 3) : 3 * k + 3])
            assert np.all(others == 0)
            # bounds: -limit' <= Δθ̄ + (linear change) <= limit', limit' >= limit
            j = k * n_w + i
            assert 0.5 * (lo[j] + hi[j]) == pytest.approx(-inv * change[i], abs=1e-9)
            assert 0.5 * (hi[j] - lo[j]) >= inv * limit - 1e-9


@HYP
@given(unit3, unit3, st.floats(0.0, 0.5), st.floats(0.0, 0.3))
def test_a_horizon_within_one_steering_step_satisfies_its_own_rows(a, b, speed, turn):
    # a slow turn of the velocity direction: within a step or beyond it, as drawn
    layout = qp_layout(PAPER, PROBLEM, 4)
    v0 = a * VMAX * speed
    t = np.arange(1, PROBLEM.horizon + 1)[:, None]
    horizon = v0 + turn * t * (b * VMAX - v0) / PROBLEM.horizon
    values, lo, hi = layout.steer_rows(v0, horizon)
    block = layout.blocks["steer"]
    data = np.zeros(layout.nnz)
    data[block.data_index] = values
    rows = layout.matrix(data)[block.start : block.stop] @ horizon.reshape(-1)
    holds = bool(np.all((rows >= lo - 1e-9) & (rows <= hi + 1e-9)))
    if layout.steer_within_step(v0, horizon):
        assert holds  # a sufficient test: True only when the rows hold
    theta = np.arctan2(
        *np.moveaxis(contact_velocities(PAPER, np.vstack([v0, horizon])), -1, 0)[::-1]
    )
    change = np.abs(np.angle(np.exp(1j * np.diff(theta, axis=0))))
    moving = np.linalg.norm(contact_velocities(PAPER, np.vstack([v0, horizon])), axis=-1) > 0.02
    fast = change > PAPER.max_steer_rate_rad_s * PROBLEM.dt_s
    if np.any(fast & moving[1:] & moving[:-1]):
        assert not layout.steer_within_step(v0, horizon)


def test_a_fast_turn_is_not_within_one_steering_step():
    layout = qp_layout(PAPER, PROBLEM, 4)
    v0 = np.array([0.3, 0.0, 0.0])
    horizon = np.tile([0.0, 0.3, 0.0], (PROBLEM.horizon, 1))  # a quarter turn in one step
    assert not layout.steer_within_step(v0, horizon)
    assert layout.steer_within_step(v0, np.tile(v0, (PROBLEM.horizon, 1)))


def test_steering_step_check_wraps_angles_and_skips_wheels_at_rest():
    layout = qp_layout(PAPER, PROBLEM, 4)
    n_h = PROBLEM.horizon
    # backwards, drifting from just left to just right: the angles cross ±π by a hair
    v0 = np.array([-0.3, 0.001, 0.0])
    assert layout.steer_within_step(v0, np.tile([-0.3, -0.001, 0.0], (n_h, 1)))
    # from rest every wheel is on its singular line: the first change is free
    assert layout.steer_within_step(np.zeros(3), np.tile([0.0, 0.3, 0.0], (n_h, 1)))
    assert not layout.steer_within_step(
        np.array([0.3, 0.0, 0.0]), np.tile([0.0, 0.3, 0.0], (n_h, 1))
    )


def test_singular_wheels_have_no_steering_row():
    layout = qp_layout(PAPER, PROBLEM, 4)
    # rotation about wheel 0's axis: wheel 0 is on its singular line
    px, py = PAPER.wheel_positions_m[0]
    v_sing = 0.5 * np.array([py, -px, 1.0])
    values, lo, hi = layout.steer_rows(v_sing, np.tile(v_sing, (PROBLEM.horizon, 1)))
    lo = lo.reshape(PROBLEM.horizon, 4)
    hi = hi.reshape(PROBLEM.horizon, 4)
    assert np.all(np.isneginf(lo[:, 0])) and np.all(np.isposinf(hi[:, 0]))
    assert np.all(np.isfinite(lo[:, 1:]))
    assert np.all(np.isfinite(values))


# ---------------------------------------------------------------------------------------
# Pieces
# ---------------------------------------------------------------------------------------
@HYP
@given(branch_vectors, st.lists(unit3, min_size=20, max_size=20))
def test_pruned_pieces_cover_the_smooth_set(branches, vs):
    pieces = PieceSet(PAPER, branches, qp_layout(PAPER, PROBLEM, 4), prune_contained=True)
    v = np.array(vs)
    inside = in_smooth_set(PAPER, v, branches)
    covered = np.any([p.contains(v) for p in pieces.pieces], axis=0)
    assert np.array_equal(inside, covered)
    assert len(pieces) <= len(smooth_set(PAPER, branches))


def start_and_reference(branches, a, b, scale, drift):
    """A start in the smooth set and within the box, and a drifting reference horizon."""
    v0, _ = velocity_in_set(branches, a, scale)
    assume(np.all(np.abs(v0) <= VMAX))
    return v0, b * VMAX + drift * np.linspace(0, 0.3, PROBLEM.horizon)[:, None]


def exact_piece_optima(branches, v0, ref):
    """Solve every piece that contains ``v0`` exactly (DAQP).

    Returns the piece set, the (P, N) margins, and per solved piece its optimal cost and
    the (N, m_p) mask of its active rows.
    """
    exact = CasadiTracker(PAPER, options=CasadiOptions(solver="daqp"))
    ps = exact.piece_set(branches)
    margins = np.stack([exact.layout.piece_margins(p.A, v0, ref)[:, 0] for p in ps.pieces])
    out = {}
    for p, piece in enumerate(ps.pieces):
        if not piece.contains(v0, margin=-1e-9):
            continue
        qp = build_qp(PAPER, exact.problem, v0, ref, piece, None)
        raw = exact._solve_qp(qp.q, qp.l, qp.u, qp.A.data, None)
        assert raw.ok
        m = piece.A.shape[0]
        block = qp_layout(PAPER, exact.problem, m).blocks["piece"]
        slack = (qp.A @ raw.x - qp.l)[block.start : block.stop].reshape(PROBLEM.horizon, m)
        active = np.zeros((PROBLEM.horizon, ps.real.shape[1]), dtype=bool)
        active[:, :m] = slack <= 1e-7
        out[p] = (qp.objective(raw.x), active)
    return ps, margins, out


@HYP
@given(branch_vectors, unit3, unit3, st.floats(0.0, 1.0), st.floats(-1.0, 1.0))
def test_lower_bound_never_exceeds_a_piece_cost(branches, a, b, scale, drift):
    v0, ref = start_and_reference(branches, a, b, scale, drift)
    ps, margins, optima = exact_piece_optima(branches, v0, ref)
    _, bound = ps.reference_terms(ref, v0, margins)
    for p, (cost, _) in optima.items():
        assert bound[p] <= cost + 1e-6


@HYP
@given(branch_vectors, unit3, unit3, st.floats(0.0, 1.0), st.floats(-1.0, 1.0))
def test_a_dominated_piece_never_costs_less(branches, a, b, scale, drift):
    v0, ref = start_and_reference(branches, a, 1.5 * b, scale, drift)  # also outside the set
    ps, margins, optima = exact_piece_optima(branches, v0, ref)
    costs = {p: cost for p, (cost, _) in optima.items()}
    actives = {p: active for p, (_, active) in optima.items()}
    for p, active in actives.items():
        dominated = ps.dominated(p, active, margins)
        assert dominated[p]  # a piece dominates itself
        for q in np.flatnonzero(dominated):
            if q in costs:
                assert costs[q] >= costs[p] - 1e-6 * max(1.0, abs(costs[p]))


def every_piece_and_the_relaxation(tracker, branches, v0, ref):
    """Solve every piece of a tick on one base problem, and that problem without pieces.

    Returns the usable :class:`PieceOutcome` of each piece and the optimal cost of the
    relaxation (the piece rows dropped).
    """
    layout = tracker.layout
    pieces = tracker.piece_set(branches)
    tick = _Tick(0.0, 0.0, tuple(branches), v0, ref, pieces, layout, tracker.search)
    lin = np.tile(v0, (layout.problem.horizon, 1))
    q, _ = layout.cost_vector(v0, ref)
    base_data, base_lo, hi = tracker._base_problem(v0, lin)
    found = [
        tracker._piece_outcome(tick, p, q, base_data, base_lo, hi, None, False)
        for p in range(len(pieces))
    ]
    data, lo = tracker._piece_problem(tick, 0, base_data, base_lo)
    block = layout.blocks["piece"]
    lo[block.start : block.stop] = -np.inf
    raw = tracker._solve_qp(q, lo, hi, data, None)
    assert raw.ok
    relaxed = layout.cost(v0, ref, raw.x.reshape(layout.problem.horizon, 3))
    return [f for f in found if f is not None], relaxed


@pytest.mark.parametrize("compiled", [True, False])
@HYP
@given(branch_vectors, unit3, unit3, st.floats(0.0, 1.0), st.floats(-1.0, 1.0))
def test_dual_bound_never_exceeds_any_cost(compiled, branches, a, b, scale, drift):
    v0, ref = start_and_reference(branches, a, 1.5 * b, scale, drift)  # also outside the set
    tracker = make_tracker("daqp", PAPER, TrackerSettings.of(compiled=compiled))
    outcomes, relaxed = every_piece_and_the_relaxation(tracker, branches, v0, ref)
    assume(outcomes)
    costs = [f.cost for f in outcomes]
    for f in outcomes:
        bound = tracker._dual_bound(f)
        reference = tracker.layout.dual_bound(f.cost, f.raw.dual, f.data)
        assert bound == pytest.approx(reference, rel=1e-9, abs=1e-12)
        tol = 1e-7 * max(1.0, abs(relaxed))
        assert bound <= relaxed + tol  # a bound of every point that meets the other rows
        assert bound <= min(costs) + tol
        assert bound <= f.cost + 1e-12
        block = tracker.layout.blocks["piece"]
        if not np.any(f.raw.dual[block.start : block.stop]):
            assert bound == f.cost  # no piece row binds: the piece's cost itself


def test_dual_bound_is_tight_where_the_pieces_share_an_optimum():
    # a tick from rest whose optimum the piece rows barely shape: eleven pieces solved to
    # confirm a tie without the bound, three with it, the same cost
    v0, ref = np.array([-0.005, 0.044, -0.092]), np.tile([0.091, 0.178, 0.629], (20, 1))
    settings = TrackerSettings.of(horizon=20, prune_dominated=False)
    args = (v0, ref, FORWARD)
    with_it = make_tracker("daqp", PAPER, settings).solve(*args, update_state=False)
    without = make_tracker("daqp", PAPER, settings.replace(prune_dual_bound=False)).solve(
        *args, update_state=False
    )
    assert with_it.n_pieces_solved < without.n_pieces_solved
    gap = settings.search.piece_gap * abs(without.cost) + settings.search.piece_gap_abs
    assert without.cost - 1e-12 <= with_it.cost <= without.cost + gap


@pytest.mark.parametrize("ref", [[0.137, -0.23, -0.918], [-0.075, 0.12, 0.99]])
def test_dominance_spares_solves_from_rest(ref):
    # a turn on the spot: the optimum lies on a face that several pieces share
    exact = TrackerSettings.of(piece_gap=0.0, piece_gap_abs=0.0, steer_passes=1)
    args = (np.zeros(3), np.array(ref), FORWARD)
    with_it = make_tracker("daqp", PAPER, exact).solve(*args, update_state=False)
    without = make_tracker("daqp", PAPER, exact.replace(prune_dominated=False)).solve(
        *args, update_state=False
    )
    assert with_it.n_pieces_solved < without.n_pieces_solved
    assert with_it.cost == pytest.approx(without.cost, rel=1e-9)
    assert np.allclose(with_it.horizon, without.horizon, atol=1e-9)


def test_dominance_needs_the_active_rows_and_margins_as_deep():
    ps = PieceSet(PAPER, FORWARD, qp_layout(PAPER, PROBLEM, 4))
    n_h = PROBLEM.horizon
    margins = np.full((len(ps), n_h), 0.01)
    none = np.zeros((n_h, ps.real.shape[1]), dtype=bool)
    assert np.all(ps.dominated(0, none, margins))  # no active row: the early exit
    # row 0 of piece 0 active at step 3: exactly the pieces with that half-space
    row = ps.pieces[0].A[0]
    has_row = np.array([np.any(np.all(np.isclose(q.A, row), axis=1)) for q in ps.pieces])
    assert 1 < has_row.sum() < len(ps)
    active = none.copy()
    active[3, 0] = True
    assert np.array_equal(ps.dominated(0, active, margins), has_row)
    # ... and only if they ask at least the same depth at that step
    q = int(np.flatnonzero(has_row)[1])
    shallower, deeper = margins.copy(), margins.copy()
    shallower[q, 3], deeper[q, 3] = 0.005, 0.02
    assert not ps.dominated(0, active, shallower)[q]
    assert ps.dominated(0, active, deeper)[q]
    shallower[q, 3], shallower[q, 4] = 0.01, 0.0  # a step with no active row does not count
    assert ps.dominated(0, active, shallower)[q]


@HYP
@given(branch_vectors, unit3, unit3, st.floats(0.0, 1.0), st.floats(-1.0, 1.0))
def test_dominance_pruning_keeps_the_optimum(branches, a, b, scale, drift):
    v0, ref = start_and_reference(branches, a, 1.5 * b, scale, drift)  # also outside the set
    exact = TrackerSettings.of(piece_gap=0.0, piece_gap_abs=0.0, steer_passes=1)
    precise = OsqpOptions(eps_abs=1e-9, eps_rel=1e-9, max_iter=100_000)
    for backend, o in (("daqp", None), ("osqp", precise)):
        with_it = make_tracker(backend, PAPER, exact, o).solve(
            v0, ref, branches, update_state=False
        )
        without = make_tracker(backend, PAPER, exact.replace(prune_dominated=False), o).solve(
            v0, ref, branches, update_state=False
        )
        assert with_it.fallback == without.fallback
        assert with_it.cost == pytest.approx(without.cost, rel=1e-6, abs=1e-8), backend
        assert with_it.n_pieces_solved <= without.n_pieces_solved


# ---------------------------------------------------------------------------------------
# The tracker
# ---------------------------------------------------------------------------------------
@HYP
@given(branch_vectors, unit3, unit3, st.floats(0.0, 1.0), st.floats(-1.0, 1.0))
def test_every_planned_velocity_is_in_the_piece_and_within_limits(
    tracker, branches, a, b, scale, drift
):
    v0, _ = velocity_in_set(branches, a, scale)
    assume(np.all(np.abs(v0) <= VMAX))
    assume(in_smooth_set(PAPER, v0, branches))
    ref = b * VMAX + drift * np.linspace(0, 0.3, PROBLEM.horizon)[:, None]
    tracker.reset()  # each example cold, so that a failing one replays alone
    sol = tracker.solve(v0, ref, branches, update_state=False)
    assert not sol.fallback, sol.status
    piece = smooth_set(PAPER, branches)[sol.piece_index]
    assert piece.contains(sol.horizon, margin=-TOL).all()
    assert_within_limits(v0, sol.horizon)
    assert np.all(np.abs(sol.command - v0) <= STEP + 1e-12)
    assert np.all(np.abs(sol.command) <= VMAX + 1e-12)
    assert in_smooth_set(PAPER, sol.command, branches, margin=-TOL)
    assert sol.cost == pytest.approx(
        qp_layout(PAPER, PROBLEM, 4).cost(v0, np.broadcast_to(ref, (10, 3)), sol.horizon)
    )


@HYP
@given(
    branch_vectors,
    st.integers(0, 15),
    st.floats(0.2, 0.8),
    st.floats(-0.8, 0.8),
    st.tuples(*[st.floats(-0.3, 0.3)] * 3),
)
def test_a_reachable_reference_inside_the_set_is_returned_unchanged(
    branches, which, speed0, accel, bend
):
    settings_ = TrackerSettings.of(smoothness_weight=(0.0, 0.0, 0.0))
    options_ = OsqpOptions(eps_abs=1e-7, eps_rel=1e-7)
    pieces = smooth_set(PAPER, branches)
    piece = pieces[which % len(pieces)]
    c = piece.center * np.array([0.5, 0.5, 1.0])
    k = np.arange(PROBLEM.horizon + 1)[:, None]
    traj = c * (speed0 + accel * 0.05 * k) + 0.02 * k * np.array(bend) * np.array([1, 1, 2])
    v0, ref = traj[0], traj[1:]
    # dynamically reachable: accel, velocity and wheel limits, steering rate, margin
    assume(np.all(np.abs(np.diff(traj, axis=0)) <= 0.95 * STEP))
    assume(np.all(np.abs(traj) <= 0.95 * VMAX))
    rim = np.linalg.norm(contact_velocities(PAPER, traj), axis=-1)
    assume(np.all(rim <= 0.85 * PAPER.max_wheel_speed_rad_s * PAPER.wheel_radius_m))
    assume(np.all(rim > 0.03))
    theta = np.unwrap(np.arctan2(*contact_velocities(PAPER, traj)[..., ::-1].T), axis=1)
    assume(np.all(np.abs(np.diff(theta, axis=1)) <= 0.9 * PAPER.max_steer_rate_rad_s * 0.05))
    assume(piece.contains(traj, margin=settings_.problem.margin_m_s + 1e-3).all())
    sol = OsqpTracker(PAPER, settings_, options_).solve(v0, ref, branches, linearisation=ref)
    assert not sol.fallback
    assert np.allclose(sol.horizon, ref, atol=2e-4)
    assert sol.cost == pytest.approx(0.0, abs=1e-6)


def test_forward_tracking_converges_to_the_reference(tracker):
    tracker.reset()
    v = np.zeros(3)
    ref = np.array([0.4, 0.1, 0.2])
    for _ in range(40):
        v = tracker.solve(v, ref, FORWARD).command
    assert np.allclose(v, ref, atol=1e-3)
    assert tracker.fallbacks == 0 and tracker.ticks == 40


def test_a_reference_outside_the_set_rides_its_boundary(tracker):
    tracker.reset()
    v = np.array([0.3, 0.0, 0.0])
    ref = np.array([-0.3, 0.0, 0.0])  # pure reverse is outside the all-forward set
    assert not in_smooth_set(PAPER, ref, FORWARD)
    for _ in range(30):
        sol = tracker.solve(v, ref, FORWARD)
        assert not sol.fallback
        assert in_smooth_set(PAPER, sol.horizon, FORWARD, margin=-TOL).all()
        v = sol.command
    assert sol.cost > 0.1  # it cannot follow


@pytest.mark.parametrize(
    "v0",
    [
        [-0.45, 0.0, 0.0],  # outside the all-forward smooth set
        [0.3, 0.0, 0.0],  # fine, but see the accel below
    ],
)
def test_infeasible_setups_fall_back_safely(v0):
    robot = Robot.rectangular(max_body_accel=np.array([1e-4, 1e-4, 1e-4]))
    tr = OsqpTracker(robot, SETTINGS)
    v0 = np.array(v0)
    if v0[0] > 0:  # a start above the velocity limit that the tiny accel cannot fix
        v0 = np.array([0.6, 0.0, 0.0])
    sol = tr.solve(v0, np.zeros(3), FORWARD)
    assert sol.fallback and sol.status.startswith("fallback")
    assert tr.fallbacks == 1
    assert np.all(np.isfinite(sol.horizon)) and np.isfinite(sol.cost)
    step = robot.max_body_accel * PROBLEM.dt_s
    assert np.all(np.abs(sol.command - v0) <= step + 1e-15)
    assert np.linalg.norm(sol.command) < np.linalg.norm(v0)


class _FailingTracker(Tracker):
    """A backend whose solver always fails (to exercise the fallback path)."""

    backend = "failing"

    def _solve_qp(self, q, lo, hi, data, warm, time_limit_s=None):
        return QpResult(None, "failed (test double)", False)


def test_a_failing_solver_yields_the_deceleration():
    tr = _FailingTracker(PAPER, SETTINGS)
    v0 = np.array([0.3, 0.1, 0.2])
    sol = tr.solve(v0, np.array([0.4, 0.0, 0.0]), FORWARD)
    assert sol.fallback and "failed" in sol.status
    assert np.allclose(sol.horizon, fallback_horizon(PAPER, v0, PROBLEM.horizon, 0.05))
    assert smooth_set(PAPER, FORWARD)[sol.piece_index].contains(sol.horizon).all()
    assert tr.fallbacks == 1 and sol.n_pieces_solved >= 1


@HYP
@given(unit3, st.floats(0.0, 1.0))
def test_fallback_horizon_decelerates_along_the_ray(direction, scale):
    v0 = direction * VMAX * scale
    h = fallback_horizon(PAPER, v0, 10, 0.05)
    steps = np.abs(np.diff(np.vstack([v0, h]), axis=0))
    assert np.all(steps <= STEP + 1e-12)
    for piece in smooth_set(PAPER, FORWARD):
        if piece.contains(v0):
            assert piece.contains(h, margin=-1e-12).all()
    norms = np.linalg.norm(h, axis=1)
    assert np.all(np.diff(norms) <= 1e-15)


@HYP
@given(unit3, unit3, branch_vectors, st.floats(0.0, 1.5))
def test_never_nan_from_anywhere(tracker, a, b, branches, scale):
    v0 = a * VMAX * scale
    sol = tracker.solve(v0, b * VMAX, branches, update_state=False)
    assert np.all(np.isfinite(sol.command)) and np.all(np.isfinite(sol.horizon))
    assert np.all(np.abs(sol.command - v0) <= STEP + 1e-12)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"v0": [np.nan, 0, 0]}, "v0"),
        ({"v0": [0, 0]}, "v0"),
        ({"reference": np.zeros((3, 3))}, "reference"),
        ({"reference": [np.inf, 0, 0]}, "reference"),
        ({"branches": (1, 1, 0, 1)}, "branches"),
        ({"branches": (1, 1, 1)}, "branches"),
        ({"linearisation": np.zeros((2, 3))}, "linearisation"),
    ],
)
def test_bad_inputs_raise(tracker, kwargs, field):
    args = {"v0": np.zeros(3), "reference": np.zeros(3), "branches": FORWARD}
    args.update(kwargs)
    with pytest.raises(ConfigurationError, match=field):
        tracker.solve(**args)


def test_inputs_are_not_mutated(tracker):
    v0 = np.array([0.2, 0.0, 0.1])
    ref = np.tile([0.3, 0.1, 0.0], (10, 1))
    v0c, refc = v0.copy(), ref.copy()
    tracker.solve(v0, ref, np.array(FORWARD))
    assert np.array_equal(v0, v0c) and np.array_equal(ref, refc)


def test_the_cap_on_pieces_is_honoured():
    tr = OsqpTracker(PAPER, TrackerSettings.of(max_pieces=1))
    sol = tr.solve(np.zeros(3), np.array([-0.3, 0.3, 0.0]), FORWARD)
    assert sol.n_pieces_solved <= 1 + (tr.search.steer_passes - 1)
    assert not sol.fallback


@pytest.mark.parametrize(
    "robot",
    [
        Robot.rectangular(steer_min_deg=-100, steer_max_deg=150),
        Robot.rectangular(
            steer_min_deg=[-130, -180, -130, -130], steer_max_deg=[130, 180, 130, 130]
        ),
        Robot(
            wheel_positions_m=np.array([[0.3, 0.0], [-0.2, 0.25], [-0.2, -0.25]]),
            steer_min_rad=np.radians([-120, -120, -120]),
            steer_max_rad=np.radians([120, 120, 120]),
        ),
    ],
    ids=["asymmetric", "one-free-wheel", "three-wheels"],
)
def test_other_robots(robot):
    tr = OsqpTracker(robot, SETTINGS)
    branches = (1,) * robot.n_wheels
    v = np.zeros(3)
    for _ in range(15):
        sol = tr.solve(v, np.array([0.3, -0.2, 0.4]), branches)
        assert not sol.fallback
        assert in_smooth_set(robot, sol.horizon, branches, margin=-TOL).all()
        v = sol.command


# ---------------------------------------------------------------------------------------
# Flip decisions
# ---------------------------------------------------------------------------------------
def test_candidate_branches():
    back = np.tile([-0.3, 0.0, 0.0], (10, 1))
    assert candidate_branches(PAPER, back, FORWARD) == [BACKWARD]
    # a forward reference needs nothing else, but the uniform vectors are always priced
    assert candidate_branches(PAPER, -back, FORWARD) == [BACKWARD]
    assert candidate_branches(PAPER, -back, BACKWARD) == [FORWARD]
    # a turn on the spot: the basic IK of a pure rotation mixes the branches
    spin = candidate_branches(PAPER, np.tile([0.0, 0.0, 0.8], (10, 1)), FORWARD)
    assert BACKWARD in spin and any(len(set(b)) == 2 for b in spin)
    assert candidate_branches(PAPER, np.zeros((10, 3)), FORWARD) == []
    everything = candidate_branches(PAPER, back, FORWARD, mode="all")
    assert len(everything) == 15 and FORWARD not in everything
    with pytest.raises(ConfigurationError, match="mode"):
        candidate_branches(PAPER, back, FORWARD, mode="some")


def test_best_branches_prices_the_reverse_set():
    # a fresh tracker: the shared one's warm start (left by the hypothesis tests) moves
    # the first command by up to ~1e-4
    tracker = OsqpTracker(PAPER, SETTINGS)
    back = np.array([-0.3, 0.0, 0.0])
    best = best_branches(tracker, back, FORWARD)
    assert best is not None and best.branches == BACKWARD
    assert best.solution.horizon[0] == pytest.approx([-STEP[0], 0, 0], abs=1e-4)
    stay = tracker.solve(np.zeros(3), back, FORWARD, update_state=False)
    assert best.cost < stay.cost
    ahead = best_branches(tracker, -back, FORWARD)  # forward: staying is better
    assert ahead is not None
    assert ahead.cost > tracker.solve(np.zeros(3), -back, FORWARD, update_state=False).cost
    exact = CasadiTracker(PAPER, SETTINGS)
    some, everything = (best_branches(exact, back, FORWARD, mode=m) for m in ("ik", "all"))
    assert some is not None and everything is not None
    assert everything.cost <= some.cost + 1e-9


def run_advisor(advisor, tracker, ref, branches, n, dt=0.2, v0=None):
    """Plan at 1/dt Hz in closed loop (the velocity follows the plan); return the requests."""
    tracker.reset()
    v = np.zeros(3) if v0 is None else np.array(v0, dtype=float)
    steps = round(dt / tracker.problem.dt_s)
    requests = []
    for i in range(n):
        stay = tracker.solve(v, ref, branches)
        advice = advisor.advise(i * dt, stay, ref, branches)
        if advice.request is not None:
            requests.append((round(i * dt, 9), tuple(int(b) for b in advice.request)))
        v = stay.horizon[steps - 1]
    return requests


def test_flip_advisor_waits_for_the_hold_time_and_then_rests(tracker):
    advisor = FlipAdvisor(tracker, FlipAdvisorSettings(hold_time_s=0.6, refractory_time_s=2.0))
    back = np.tile([-0.3, 0.0, 0.0], (10, 1))
    requests = run_advisor(advisor, tracker, back, FORWARD, n=20)
    times = [t for t, _ in requests]
    assert requests and requests[0][1] == BACKWARD
    assert times[0] == pytest.approx(0.6)  # losing from t = 0, hold 0.6 s
    assert len(requests) >= 2  # still losing after the refractory time
    assert all(b - a >= 2.0 - 1e-9 for a, b in itertools.pairwise(times))
    assert advisor.requests == len(requests)


def test_flip_advisor_stays_when_staying_is_fine(tracker):
    advisor = FlipAdvisor(tracker)
    fwd = np.tile([0.3, 0.1, 0.0], (10, 1))
    assert run_advisor(advisor, tracker, fwd, FORWARD, n=20) == []


def test_flip_advisor_ignores_short_losses(tracker):
    advisor = FlipAdvisor(tracker, FlipAdvisorSettings(hold_time_s=1.0))
    back = np.tile([-0.3, 0.0, 0.0], (10, 1))
    fwd = -back
    out = []
    for i in range(30):
        ref = back if (i // 3) % 2 == 0 else fwd  # 0.6 s bursts
        stay = tracker.solve(np.zeros(3), ref, FORWARD, update_state=False)
        out.append(advisor.advise(0.2 * i, stay, ref, FORWARD).request)
    assert all(r is None for r in out)


def test_flip_penalty_makes_small_gains_not_worth_it(tracker):
    # A heavy weight on lost time: even the reverse reference is not worth a flip.
    advisor = FlipAdvisor(tracker, FlipAdvisorSettings(weight=50.0, hold_time_s=0.0))
    back = np.tile([-0.3, 0.0, 0.0], (10, 1))
    assert run_advisor(advisor, tracker, back, FORWARD, n=5) == []
    # The penalty is the cost of standing still for the flip, spread over T_a.
    s = advisor.settings
    still = float(np.sum(tracker.layout.step_weights * back**2))
    expected = 50.0 * still * (s.stop_time_s + s.reposition_time_s) / s.amortisation_time_s
    assert advisor.penalty(back) == pytest.approx(expected)


def test_the_wheels_a_switch_flips_are_priced(tracker):
    # At rest, backwards on forward branches: the reversed branches realise it. From wheels
    # at 0 they only reverse their drives; from wheels at 120 deg every wheel turns round.
    s = FlipAdvisorSettings(wheel_flip_time_s=30.0)
    advisor = FlipAdvisor(tracker, s)
    back = np.tile([-0.3, 0.0, 0.0], (10, 1))
    rest, ahead, across = np.zeros(3), np.zeros(4), np.full(4, math.radians(120.0))
    stay = tracker.solve(rest, back, FORWARD, update_state=False)
    reverse = advisor.advise(0.0, stay, back, FORWARD, rest, steer_rad=ahead)
    assert reverse.request is not None and tuple(reverse.request) == BACKWARD
    assert advisor.flips(back, FORWARD, BACKWARD, reverse.alternative.solution, ahead) == 0
    advisor.reset()
    turn = advisor.advise(0.0, stay, back, FORWARD, rest, steer_rad=across)
    assert turn.request is None and turn.flip_cost > reverse.flip_cost
    assert advisor.flips(back, FORWARD, BACKWARD, reverse.alternative.solution, across) == 4
    # without the angles nothing is known of the swings: no wheel is charged
    assert advisor.flips(back, FORWARD, BACKWARD, reverse.alternative.solution, None) == 0
    still = float(np.sum(tracker.layout.step_weights * back**2))
    lost = s.reposition_time_s + 4 * s.wheel_flip_time_s
    assert advisor.penalty(back, True, 4) == pytest.approx(still * lost / s.amortisation_time_s)


def test_a_crawling_branch_is_left_but_a_fast_boundary_ride_is_kept(tracker):
    advisor = FlipAdvisor(tracker, FlipAdvisorSettings(hold_time_s=1.0))
    v0 = np.array([0.3, 0.0, 0.0])
    # 140 deg: just outside the forward set (limit 130): riding its boundary is good enough
    ride = np.tile(0.35 * np.array([math.cos(2.44), math.sin(2.44), 0.0]), (10, 1))
    assert not in_smooth_set(PAPER, ride[0], FORWARD)
    assert run_advisor(advisor, tracker, ride, FORWARD, n=20, v0=v0) == []
    # 180 deg: the forward set only lets the robot crawl sideways: flip after the hold
    advisor.reset()
    back = np.tile([-0.35, 0.0, 0.0], (10, 1))
    requests = run_advisor(advisor, tracker, back, FORWARD, n=20, v0=v0)
    assert requests and requests[0][1] == BACKWARD and requests[0][0] >= 1.0


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("stop_time_s", -1.0),
        ("weight", math.nan),
        ("refractory_time_s", -1),
        ("amortisation_time_s", 0.0),
        ("candidates", "x"),
        ("wheel_flip_time_s", -0.5),
    ],
)
def test_flip_advisor_settings_are_checked(field, value):
    with pytest.raises(ConfigurationError, match=field):
        FlipAdvisorSettings(**{field: value})


def test_prepare_builds_every_branch_vector_once():
    tracker = make_tracker("osqp", PAPER)
    before = len(tracker._piece_sets)
    assert tracker.prepare() == 2**PAPER.n_wheels
    assert before < len(tracker._piece_sets) == 2**PAPER.n_wheels
    built = dict(tracker._piece_sets)
    assert tracker.prepare([(1, 1, 1, 1)]) == 1
    assert all(tracker.piece_set(key) is ps for key, ps in built.items())  # not rebuilt


def test_prepare_takes_a_list_of_branch_vectors():
    tracker = make_tracker("osqp", PAPER)
    assert tracker.prepare([(1, 1, 1, 1), (-1, -1, -1, -1)]) == 2


def test_default_linearisation_follows_the_plan_only_while_it_holds():
    tracker = make_tracker("osqp", PAPER)
    br = (1, 1, 1, 1)
    v0 = np.array([0.2, 0.05, 0.1])
    sol = tracker.solve(v0, np.array([0.3, 0.05, 0.2]), br)
    held = np.tile(np.zeros(3), (PROBLEM.horizon, 1))
    # on plan: the next start is the planned velocity, the horizon moves on by a step
    moved = tracker.default_linearisation(sol.horizon[0], br, 1)
    assert np.array_equal(moved[:-1], sol.horizon[1:]) and np.array_equal(
        moved[-1], sol.horizon[-1]
    )
    # a re-solve at the same instant and start keeps the plan as it is
    assert np.array_equal(tracker.default_linearisation(v0, br, 0), sol.horizon)
    # off plan (the robot stopped): linearise about the start held
    assert np.array_equal(tracker.default_linearisation(np.zeros(3), br, 1), held)
    assert np.array_equal(tracker.default_linearisation(np.zeros(3), br, 0), held)
    # another branch vector never reuses the plan
    other = tracker.default_linearisation(sol.horizon[0], (1, 1, 1, -1), 1)
    assert np.array_equal(other, np.tile(sol.horizon[0], (PROBLEM.horizon, 1)))


# -- the exact steering check of the first step -------------------------------------------
STEER = SteerStep(PAPER, PROBLEM)
LIMIT = PAPER.max_steer_rate_rad_s * PROBLEM.dt_s


def _moving_start(v0):
    return (
        np.linalg.norm(contact_velocities(PAPER, v0), axis=-1) >= PROBLEM.steer_singular_speed_m_s
    )


def test_steer_change_is_the_model_command_on_the_branches():
    rng = np.random.default_rng(3)
    for _ in range(300):
        br = tuple(int(b) for b in rng.choice((1, -1), 4))
        v0 = rng.uniform(-1, 1, 3) * VMAX * rng.uniform(0.05, 1.0)
        v1 = v0 + rng.uniform(-1, 1, 3) * STEP
        start, _ = steer_for_branches(PAPER, v0, br)
        end, _ = steer_for_branches(PAPER, v1, br, start.steer_rad)
        expected = np.where(_moving_start(v0), end.steer_rad - start.steer_rad, 0.0)
        assert np.allclose(STEER.change(v0, v1, br), expected, atol=1e-12)
        assert STEER.ratio(v0, v1, br) == pytest.approx(np.max(np.abs(expected)) / LIMIT)


def test_steer_check_skips_slow_starts_and_holds_wheels_that_stop():
    slow = np.array([0.01, 0.0, 0.0])  # every wheel below steer_singular_speed_m_s
    assert STEER.ratio(slow, np.array([0.0, 0.05, 0.0]), FORWARD) == 0.0
    v0 = np.array([0.1, 0.0, 0.0])
    # a wheel that stops keeps its angle (as the model commands it): no turn at all
    assert STEER.ratio(v0, np.zeros(3), FORWARD) == 0.0
    assert STEER.within(v0, np.zeros(3), FORWARD)
    # a quarter turn of a moving wheel is counted, on either branch (each realises it)
    side = np.array([0.0, 0.1, 0.0])
    for br, v1 in ((FORWARD, [0.1, 0.0, 0.0]), (BACKWARD, [-0.1, 0.0, 0.0])):
        assert STEER.ratio(side, np.array(v1), br) == pytest.approx(0.5 * math.pi / LIMIT)
        assert not STEER.within(side, np.array(v1), br)


def test_steer_check_counts_the_long_way_round_the_shaft():
    # ±178°: the gap outside the range is narrower than a steering step, so a short
    # turn of 6° across it is a shaft turn of 354°
    robot = Robot.rectangular(steer_min_deg=-178.0, steer_max_deg=178.0)
    check = SteerStep(robot, PROBLEM)
    heading = np.radians([177.0, -177.0])
    v0, v1 = (0.2 * np.array([math.cos(a), math.sin(a), 0.0]) for a in heading)
    assert np.allclose(np.abs(check.change(v0, v1, FORWARD)), np.radians(354.0))
    assert not check.within(v0, v1, FORWARD)
    # on the reversed branch the same velocities point at ∓3°: a short turn
    assert np.allclose(np.abs(check.change(v0, v1, BACKWARD)), np.radians(6.0))
    assert check.within(v0, v1, BACKWARD)


def _deviation_along(v0, v1, t, samples=200):
    """Largest unwrapped angle change of moving wheels along v0 -> v0 + t (v1 - v0)."""
    s = np.linspace(0.0, t, samples)[:, None]
    u = contact_velocities(PAPER, v0 + s * (v1 - v0))
    theta = np.unwrap(np.arctan2(u[..., 1], u[..., 0]), axis=0)
    return float(np.max(np.abs(theta - theta[0])[:, _moving_start(v0)], initial=0.0))


def test_longest_step_is_the_first_crossing_of_the_limit():
    rng = np.random.default_rng(4)
    shortened = 0
    for _ in range(300):
        v0 = rng.uniform(-1, 1, 3) * VMAX * rng.uniform(0.05, 0.4)
        v1 = v0 + rng.uniform(-1, 1, 3) * STEP
        if not in_smooth_set(PAPER, np.array([v0, v1]), FORWARD).all():
            continue  # the steering angles on the branch: both ends realisable
        t = STEER.longest_step(v0, v1)
        assert 0.0 < t <= 1.0
        assert _deviation_along(v0, v1, t) <= LIMIT * (1.0 + 1e-6)
        if t < 1.0:
            shortened += 1
            assert _deviation_along(v0, v1, t * 1.01) > LIMIT  # and no longer step holds
            assert STEER.ratio(v0, v0 + t * (v1 - v0), FORWARD) <= 1.0 + 1e-9
    assert shortened > 20  # slow wheels: the draw exercises the correction


def test_steer_within_fast_test_agrees_with_the_exact_ratio():
    rng = np.random.default_rng(5)
    seen = 0
    for _ in range(2000):
        br = tuple(int(b) for b in rng.choice((1, -1), 4))
        v0 = rng.uniform(-1, 1, 3) * VMAX * rng.uniform(0.05, 1.0)
        v1 = v0 + rng.uniform(-1, 1, 3) * STEP * rng.uniform(0.0, 1.0)
        if not (in_smooth_set(PAPER, v0, br) and in_smooth_set(PAPER, v1, br)):
            continue
        seen += 1
        assert STEER.within(v0, v1, br) == (STEER.ratio(v0, v1, br) <= 1.01)
    assert seen > 200
