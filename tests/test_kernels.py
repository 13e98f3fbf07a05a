"""Checks of the tracker's compiled kernels against their numpy references.

Every kernel of :mod:`mpc4wis.tracker.kernels` is the twin of a numpy reference in the
package; these tests compare each pair on random inputs (hypothesis) and never a kernel
with itself:

- ``steer_block`` against :meth:`QpLayout.steer_rows` (through ``set_steer`` with
  ``compiled`` True and False), with zero velocities and wheels near the singular line;
- ``ldp_problem`` and ``ldp_solution`` against the dense least-distance problem formed
  from the QP, and the DAQP tracker on the least-distance problem against DAQP handed
  the QP as it is (``compiled=False``), on single ticks and on a closed loop;
- ``short_turns_within`` against the numpy branch of :meth:`SteerStep.within`;
- the small kernels of the tick (``max_violation``, ``rows_within``, ``horizon_cost``,
  ``piece_depths``, ``piece_bounds``, ``steps_within``, ``clipped_step``,
  ``cost_vector``, ``margin_targets``, ``piece_problem``, ``active_rows``) against the
  numpy branches of the methods that call them.

The comparisons run on the paper's robot and on robots that are not square and have
asymmetric limits (four wheels on an uneven rectangle, six wheels).
"""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mpc4wis.constraints import smooth_set
from mpc4wis.model import Robot
from mpc4wis.mpc import QpResult, SteerStep, TrackerSettings, make_tracker, max_piece_rows
from mpc4wis.tracker import kernels
from mpc4wis.tracker.backends.daqp import _LeastDistance
from mpc4wis.tracker.search import _Tick, _within

PAPER = Robot.paper()
#: Four wheels on an uneven rectangle, every limit different.
ASYMMETRIC = Robot.rectangular(
    0.3,
    0.22,
    0.25,
    0.18,
    steer_min_deg=[-100.0, -120.0, -140.0, -110.0],
    steer_max_deg=[150.0, 130.0, 120.0, 160.0],
    max_body_velocity=np.array([0.6, 0.4, 1.2]),
    max_body_accel=np.array([1.3, 0.7, 2.4]),
    name="asymmetric",
)
#: Six wheels, no two alike.
SIX = Robot(
    wheel_positions_m=np.array(
        [[0.35, 0.22], [0.0, 0.26], [-0.3, 0.2], [-0.32, -0.21], [0.02, -0.25], [0.33, -0.18]]
    ),
    steer_min_rad=np.radians([-120.0, -100.0, -140.0, -130.0, -95.0, -150.0]),
    steer_max_rad=np.radians([140.0, 110.0, 125.0, 100.0, 170.0, 120.0]),
    max_body_velocity=np.array([0.6, 0.4, 1.2]),
    max_body_accel=np.array([1.3, 0.7, 2.4]),
    name="six",
)
ROBOTS = {"paper": PAPER, "asymmetric": ASYMMETRIC, "six": SIX}
ALL_ROBOTS = pytest.mark.parametrize("name", list(ROBOTS))

HYP = settings(
    max_examples=80,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
HYP_SOLVE = settings(HYP, max_examples=50)

_TRACKERS: dict[tuple[str, bool], object] = {}


def trackers(name):
    """Return the DAQP trackers of a robot on the numpy references and on the kernels."""
    out = []
    for compiled in (False, True):
        key = (name, compiled)
        if key not in _TRACKERS:
            settings_ = TrackerSettings.of(compiled=compiled)
            _TRACKERS[key] = make_tracker("daqp", ROBOTS[name], settings_)
        out.append(_TRACKERS[key])
    return out


def layout_of(name):
    return trackers(name)[0].layout


def finite_floats(lo, hi):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def velocities(scale=1.0):
    vmax = np.array([0.6, 0.6, 1.2]) * scale
    return st.tuples(*[finite_floats(-1.0, 1.0)] * 3).map(lambda u: np.array(u) * vmax)


@st.composite
def steer_points(draw, robot):
    """A body velocity: random, zero, or with one wheel near (or on) its singular line."""
    kind = draw(st.sampled_from(["random", "zero", "singular"]))
    if kind == "zero":
        return np.zeros(3)
    if kind == "random":
        return draw(velocities())
    i = draw(st.integers(0, robot.n_wheels - 1))
    px, py = robot.wheel_positions_m[i]
    wz = draw(finite_floats(-1.2, 1.2))
    eps = draw(st.sampled_from([0.0, 1e-9, 0.019, 0.02, 0.021]) | finite_floats(0.0, 0.05))
    angle = draw(finite_floats(-math.pi, math.pi))
    # u_i = (vx - py·wz, vy + px·wz) = eps·(cos, sin)
    return np.array([py * wz + eps * math.cos(angle), -px * wz + eps * math.sin(angle), wz])


@st.composite
def steer_horizons(draw, robot, n_h):
    """A (N, 3) horizon whose points are drawn one by one from :func:`steer_points`."""
    if draw(st.booleans()):
        return np.array([draw(steer_points(robot)) for _ in range(n_h)])
    # a smooth horizon (small steps), near the linearisation it would be in a tick
    start = draw(steer_points(robot))
    step = draw(velocities(draw(st.sampled_from([1e-3, 1e-2, 0.05, 0.2]))))
    return start + np.arange(1, n_h + 1)[:, None] * step


@st.composite
def smooth_starts(draw, robot, branches):
    """A velocity inside a piece of the smooth set of ``branches`` (0 included)."""
    pieces = smooth_set(robot, branches)
    piece = pieces[draw(st.integers(0, len(pieces) - 1))]
    direction = draw(st.tuples(*[finite_floats(-1.0, 1.0)] * 3).map(np.array))
    v = piece.center + draw(finite_floats(0.0, 1.0)) * direction
    if not piece.contains(v):
        v = np.array(piece.center)
    scale = draw(st.sampled_from([0.0, 1e-3, 0.8]) | finite_floats(0.0, 0.8))
    v = v * (scale / max(float(np.max(np.abs(v) / robot.max_body_velocity)), 1e-12))
    return v


@st.composite
def references(draw, n_h):
    """A (N, 3) reference: held, ramped or zero."""
    r0 = draw(velocities(draw(st.sampled_from([0.0, 0.05, 0.5, 1.0]))))
    dr = draw(velocities(draw(st.sampled_from([0.0, 0.3]))))
    return r0 + np.linspace(0.0, 1.0, n_h)[:, None] * dr


def branch_vectors(robot):
    return st.tuples(*[st.sampled_from([1, -1])] * robot.n_wheels)


@st.composite
def tick_inputs(draw, name):
    """``(branches, v0, reference)`` of a tick of robot ``name``."""
    robot = ROBOTS[name]
    n_h = layout_of(name).problem.horizon
    branches = draw(branch_vectors(robot))
    return branches, draw(smooth_starts(robot, branches)), draw(references(n_h))


def make_tick(tracker, branches, v0, ref):
    """Return the tick state the tracker's search builds (on the numpy references)."""
    pieces = tracker.piece_set(branches)
    return _Tick(0.0, 0.0, tuple(branches), v0, ref, pieces, tracker.layout, tracker.search)


def assert_same_infinities(a, b):
    assert np.array_equal(np.isposinf(a), np.isposinf(b))
    assert np.array_equal(np.isneginf(a), np.isneginf(b))


def assert_close(a, b, rtol=1e-12, atol=1e-12):
    assert_same_infinities(a, b)
    fin = np.isfinite(a)
    np.testing.assert_allclose(a[fin], b[fin], rtol=rtol, atol=atol)


# ---------------------------------------------------------------------------------------
# steer_block
# ---------------------------------------------------------------------------------------
@ALL_ROBOTS
@HYP
@given(data=st.data())
def test_steer_block_matches_steer_rows(name, data):
    layout = layout_of(name)
    robot = ROBOTS[name]
    v0 = data.draw(steer_points(robot), label="v0")
    lin = data.draw(steer_horizons(robot, layout.problem.horizon), label="linearisation")
    out = []
    for compiled in (False, True):
        lo, hi = layout.base_bounds(v0)
        values = layout.base_data()
        layout.set_steer(values, lo, hi, v0, lin, compiled=compiled)
        out.append((values, lo, hi))
    (d_ref, lo_ref, hi_ref), (d_c, lo_c, hi_c) = out
    for ref, got in ((d_ref, d_c), (lo_ref, lo_c), (hi_ref, hi_c)):
        assert_close(got, ref)
    block = layout.blocks["steer"]
    rows = slice(block.start, block.stop)
    # the rows are the reference's, not just the arrays they start from
    values, s_lo, s_hi = layout.steer_rows(v0, lin)
    np.testing.assert_allclose(d_c[block.data_index], values, rtol=1e-12, atol=1e-12)
    assert_close(lo_c[rows], s_lo)
    assert_close(hi_c[rows], s_hi)


def test_steer_block_leaves_every_singular_row_open():
    layout = layout_of("paper")
    n_h = layout.problem.horizon
    lo, hi = layout.base_bounds(np.zeros(3))
    values = layout.base_data()
    layout.set_steer(values, lo, hi, np.zeros(3), np.zeros((n_h, 3)), compiled=True)
    block = layout.blocks["steer"]
    assert np.all(np.isneginf(lo[block.start : block.stop]))
    assert np.all(np.isposinf(hi[block.start : block.stop]))
    assert not np.any(values[block.data_index])


# ---------------------------------------------------------------------------------------
# ldp_problem, ldp_solution and the DAQP tracker on them
# ---------------------------------------------------------------------------------------
_LDP: dict[str, _LeastDistance] = {}


def least_distance(name):
    if name not in _LDP:
        _LDP[name] = _LeastDistance(layout_of(name))
    return _LDP[name]


def dense_factor(layout):
    """Return ``R^{-1}`` of ``H = R^T R`` (R upper triangular), formed independently."""
    h = layout.hessian.toarray()
    return np.linalg.inv(np.linalg.cholesky(h).T), h


@st.composite
def qp_inputs(draw, name):
    """``(q, lo, hi, data)`` of one piece's QP of a tick (the tracker's assembly)."""
    np_tracker = trackers(name)[0]
    layout = np_tracker.layout
    branches, v0, ref = draw(tick_inputs(name))
    pieces = np_tracker.piece_set(branches)
    piece = pieces.pieces[draw(st.integers(0, len(pieces) - 1))]
    lin = draw(steer_horizons(ROBOTS[name], layout.problem.horizon))
    q, _, lo, hi, data = layout.assemble(v0, ref, np.asarray(piece.A), lin)
    if draw(st.booleans()):  # as the lazy solve without the wheel-speed rows
        wheel = layout.blocks["wheel"]
        lo[wheel.start : wheel.stop], hi[wheel.start : wheel.stop] = -np.inf, np.inf
    return q, lo, hi, data


@ALL_ROBOTS
@HYP
@given(data=st.data())
def test_ldp_problem_is_the_dense_least_distance_problem(name, data):
    layout = layout_of(name)
    ldp = least_distance(name)
    q, lo, hi, values = data.draw(qp_inputs(name))
    # in the tracker's order: only the piece and steering rows are formed again
    ldp._ldp(values, q, lo, hi, ldp._changing, ldp._changing_rows)
    rinv, h = dense_factor(layout)
    a = layout.matrix(values).toarray()
    x_free = -np.linalg.solve(h, q)
    np.testing.assert_allclose(ldp._x_free, x_free, rtol=1e-9, atol=1e-12)
    shift = a @ x_free
    empty = ~a.any(axis=1)
    m_ref = a @ rinv
    m_ref[empty] = 0.0
    m_ref[empty, 0] = 1.0
    np.testing.assert_allclose(ldp._m, m_ref, rtol=1e-9, atol=1e-12)
    inf = kernels.DAQP_INF
    upper = np.where(empty, inf, np.minimum(hi - shift, inf))
    lower = np.where(empty, -inf, np.maximum(lo - shift, -inf))
    np.testing.assert_allclose(ldp._upper, upper, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ldp._lower, lower, rtol=1e-9, atol=1e-12)


@ALL_ROBOTS
@HYP
@given(data=st.data())
def test_ldp_solution_is_the_sparse_product(name, data):
    layout = layout_of(name)
    ldp = least_distance(name)
    q, lo, hi, values = data.draw(qp_inputs(name))
    ldp._ldp(values, q, lo, hi, ldp._changing, ldp._changing_rows)
    z = data.draw(st.tuples(*[finite_floats(-2.0, 2.0)] * layout.n_vars).map(np.array))
    x, ax = kernels.ldp_solution(
        z, ldp._x_free, ldp._rinv, values, ldp._row, ldp._col, layout.n_rows
    )
    rinv, _ = dense_factor(layout)
    np.testing.assert_allclose(x, rinv @ z + ldp._x_free, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ax, layout.matrix(values) @ x, rtol=1e-12, atol=1e-12)


def assert_same_solution(ref, got, atol=1e-7):
    assert got.fallback == ref.fallback
    assert got.status == ref.status
    assert got.piece_index == ref.piece_index
    assert got.steer_corrected == ref.steer_corrected
    np.testing.assert_allclose(got.command, ref.command, rtol=0.0, atol=atol)
    np.testing.assert_allclose(got.horizon, ref.horizon, rtol=0.0, atol=atol)
    assert got.cost == pytest.approx(ref.cost, rel=1e-7, abs=atol)
    assert got.steer_scale == pytest.approx(ref.steer_scale, rel=1e-7, abs=atol)


@ALL_ROBOTS
@HYP_SOLVE
@given(data=st.data())
def test_daqp_on_the_kernels_matches_daqp_on_the_qp(name, data):
    np_tracker, compiled = trackers(name)
    branches, v0, ref = data.draw(tick_inputs(name))
    lin = None
    if data.draw(st.booleans(), label="own linearisation"):
        n_h = np_tracker.problem.horizon
        lin = data.draw(steer_horizons(ROBOTS[name], n_h), label="linearisation")
    sols = [
        tr.solve(v0, ref, branches, lin, update_state=False) for tr in (np_tracker, compiled)
    ]
    assert_same_solution(*sols)


@ALL_ROBOTS
def test_closed_loop_on_the_kernels_matches_the_references(name):
    robot = ROBOTS[name]
    branches = (1,) * robot.n_wheels
    pair = [make_tracker("daqp", robot, TrackerSettings.of(compiled=c)) for c in (False, True)]
    n_h = pair[0].problem.horizon
    v = [np.zeros(3), np.zeros(3)]
    pieces = set()
    for tick in range(30):
        t = 0.05 * (tick + np.arange(1, n_h + 1))
        ref = np.stack(
            [0.35 * np.cos(1.5 * t), 0.25 * np.sin(1.5 * t), 0.5 * np.sin(0.8 * t)], axis=-1
        )
        sols = [tr.solve(vi, ref, branches) for tr, vi in zip(pair, v, strict=True)]
        assert_same_solution(*sols)
        assert sols[0].n_pieces_solved == sols[1].n_pieces_solved
        v = [s.command for s in sols]
        pieces.add(sols[0].piece_index)
    assert pair[0].fallbacks == pair[1].fallbacks == 0
    assert np.linalg.norm(v[0]) > 0.1  # the loop went somewhere


# ---------------------------------------------------------------------------------------
# short_turns_within
# ---------------------------------------------------------------------------------------
def cheap_test_only(steer):
    """``steer.within`` reduced to its cheap test: the exact ratio always fails."""
    steer.ratio = lambda *args: math.inf
    return steer


@ALL_ROBOTS
@HYP
@given(data=st.data())
def test_short_turns_within_matches_the_numpy_test(name, data):
    robot = ROBOTS[name]
    problem = layout_of(name).problem
    pair = [cheap_test_only(SteerStep(robot, problem, compiled=c)) for c in (False, True)]
    assert pair[0]._short_way  # else within() never runs the cheap test
    v0 = data.draw(steer_points(robot), label="v0")
    scale = data.draw(st.sampled_from([1e-3, 1e-2, 0.05, 1.0]), label="step scale")
    v1 = v0 + data.draw(velocities(scale), label="step")
    branches = data.draw(branch_vectors(robot))
    got = [s.within(v0, v1, branches) for s in pair]
    assert got[1] == got[0]
    direct = kernels.short_turns_within(
        pair[0]._mc_re, pair[0]._mc_im, v0, v1, pair[0]._tan_pass, pair[0]._start
    )
    assert direct == got[0]


def test_short_turns_within_sees_both_outcomes():
    steer = SteerStep(PAPER, layout_of("paper").problem, compiled=True)
    v0 = np.array([0.3, 0.0, 0.0])
    args = (steer._mc_re, steer._mc_im, v0)
    assert kernels.short_turns_within(*args, v0 + [0.0, 0.001, 0.0], steer._tan_pass, 0.02)
    assert not kernels.short_turns_within(*args, v0 + [0.0, 0.1, 0.0], steer._tan_pass, 0.02)


# ---------------------------------------------------------------------------------------
# The small kernels of the tick
# ---------------------------------------------------------------------------------------
def bound_arrays(m):
    """``(ax, lo, hi)`` of m rows with absent bounds, equal bounds and rows at a bound."""

    @st.composite
    def build(draw):
        lo = np.array(draw(st.lists(finite_floats(-1.0, 1.0), min_size=m, max_size=m)))
        width = np.array(draw(st.lists(finite_floats(0.0, 1.0), min_size=m, max_size=m)))
        hi = lo + width
        lo[np.array(draw(st.lists(st.booleans(), min_size=m, max_size=m)))] = -np.inf
        hi[np.array(draw(st.lists(st.booleans(), min_size=m, max_size=m)))] = np.inf
        ax = np.array(draw(st.lists(finite_floats(-1.5, 1.5), min_size=m, max_size=m)))
        on_lo = np.array(draw(st.lists(st.booleans(), min_size=m, max_size=m)))
        on_lo &= np.isfinite(lo)
        ax[on_lo] = lo[on_lo] + draw(st.sampled_from([0.0, 1e-9, -1e-9, 1e-4, -1e-4]))
        return ax, lo, hi

    return build()


@HYP
@given(arrays=bound_arrays(12), n=st.integers(1, 12))
def test_max_violation_matches_numpy(arrays, n):
    ax, lo, hi = arrays
    # the numpy branch of Tracker._accept
    want = max(float(np.max(lo[:n] - ax[:n])), float(np.max(ax[:n] - hi[:n])), 0.0)
    assert kernels.max_violation(ax, lo, hi, n) == want


@HYP
@given(
    arrays=bound_arrays(12),
    rows=st.tuples(st.integers(0, 12), st.integers(0, 12)).map(sorted),
    tol=st.sampled_from([-1e-4, -1e-9, 0.0, 1e-9, 1e-4]),
)
def test_rows_within_matches_numpy(arrays, rows, tol):
    ax, lo, hi = arrays
    start, stop = rows
    want = _within(ax, lo, hi, slice(start, stop), tol)
    assert kernels.rows_within(ax, lo, hi, start, stop, tol) == want
    np_tracker, compiled = trackers("paper")
    assert compiled._within(ax, lo, hi, slice(start, stop), tol) == want
    assert np_tracker._within(ax, lo, hi, slice(start, stop), tol) == want


@ALL_ROBOTS
@HYP
@given(data=st.data())
def test_horizon_cost_matches_layout_cost(name, data):
    np_tracker, compiled = trackers(name)
    layout = np_tracker.layout
    n_h = layout.problem.horizon
    v0 = data.draw(velocities())
    ref = data.draw(references(n_h))
    horizon = data.draw(steer_horizons(ROBOTS[name], n_h))
    want = layout.cost(v0, ref, horizon)
    got = kernels.horizon_cost(v0, ref, horizon, layout.step_weights, compiled._r_diag)
    assert got == pytest.approx(want, rel=1e-12, abs=1e-15)
    tick = make_tick(np_tracker, (1,) * ROBOTS[name].n_wheels, v0, ref)
    assert compiled._cost(tick, horizon) == pytest.approx(want, rel=1e-12, abs=1e-15)
    assert np_tracker._cost(tick, horizon) == want


@ALL_ROBOTS
@HYP
@given(data=st.data())
def test_piece_depths_match_piece_set_depth(name, data):
    robot = ROBOTS[name]
    pieces = trackers(name)[0].piece_set(data.draw(branch_vectors(robot)))
    v = data.draw(steer_points(robot))
    got = kernels.piece_depths(pieces.rows, pieces.real, v)
    assert_close(got, pieces.depth(v), rtol=1e-12, atol=1e-15)


@ALL_ROBOTS
@HYP
@given(data=st.data())
def test_piece_bounds_match_reference_terms(name, data):
    np_tracker = trackers(name)[0]
    branches, v0, ref = data.draw(tick_inputs(name))
    pieces = np_tracker.piece_set(branches)
    if data.draw(st.booleans(), label="tick margins"):
        margin = make_tick(np_tracker, branches, v0, ref).margins
    else:
        n_p, n_h = len(pieces), np_tracker.problem.horizon
        flat = st.lists(finite_floats(0.0, 0.05), min_size=n_p * n_h, max_size=n_p * n_h)
        margin = np.array(data.draw(flat)).reshape(n_p, n_h)
    depth_ref, bound_ref = pieces.reference_terms(ref, v0, margin)
    depth, bound = pieces.compiled_reference_terms(ref, v0, margin)
    assert_close(depth, depth_ref, rtol=1e-12, atol=1e-15)
    assert_close(bound, bound_ref, rtol=1e-12, atol=1e-15)


@ALL_ROBOTS
@HYP
@given(data=st.data())
def test_steps_within_matches_steer_within_step(name, data):
    robot = ROBOTS[name]
    np_tracker, compiled = trackers(name)
    layout = np_tracker.layout
    v0 = data.draw(steer_points(robot), label="v0")
    horizon = data.draw(steer_horizons(robot, layout.problem.horizon), label="horizon")
    want = layout.steer_within_step(v0, horizon)
    got = kernels.steps_within(
        v0, horizon, layout.mx, layout.my, layout.singular2, layout.steer_step_rad
    )
    assert got == want
    assert compiled._steps_within(v0, horizon) == want


@ALL_ROBOTS
@HYP
@given(v0=velocities(), v1=velocities(1.5))
def test_clipped_step_matches_numpy_clip(name, v0, v1):
    np_tracker, compiled = trackers(name)
    step, vmax = np_tracker._accel_step, ROBOTS[name].max_body_velocity
    want = np.clip(np.clip(v1, v0 - step, v0 + step), -vmax, vmax)
    assert np.array_equal(kernels.clipped_step(v0, v1, step, vmax), want)
    assert np.array_equal(compiled._clipped(v0, v1), np_tracker._clipped(v0, v1))


@ALL_ROBOTS
@HYP
@given(data=st.data())
def test_cost_vector_matches_layout(name, data):
    np_tracker, compiled = trackers(name)
    layout = np_tracker.layout
    v0 = data.draw(velocities())
    ref = data.draw(references(layout.problem.horizon))
    want, _ = layout.cost_vector(v0, ref)
    got = kernels.cost_vector(v0, ref, layout.step_weights, compiled._r_diag)
    np.testing.assert_allclose(got, want, rtol=1e-14, atol=0.0)


@ALL_ROBOTS
@HYP
@given(data=st.data())
def test_margin_targets_match_layout(name, data):
    layout = layout_of(name)
    ref = data.draw(references(layout.problem.horizon))
    p = layout.problem
    got = kernels.margin_targets(ref, p.margin_m_s, p.margin_ramp_m_s)
    np.testing.assert_allclose(got, layout.margin_targets(ref), rtol=1e-14, atol=0.0)


@ALL_ROBOTS
@HYP
@given(data=st.data())
def test_piece_problem_matches_numpy(name, data):
    np_tracker, compiled = trackers(name)
    branches, v0, ref = data.draw(tick_inputs(name))
    lin = data.draw(steer_horizons(ROBOTS[name], np_tracker.problem.horizon))
    tick = make_tick(np_tracker, branches, v0, ref)
    base_data, base_lo, _ = np_tracker._base_problem(v0, lin)
    kept = base_data.copy(), base_lo.copy()
    for p in range(len(tick.pieces)):
        d_ref, lo_ref = np_tracker._piece_problem(tick, p, base_data, base_lo)
        d_c, lo_c = compiled._piece_problem(tick, p, base_data, base_lo)
        assert np.array_equal(d_c, d_ref)
        assert np.array_equal(lo_c, lo_ref)
    assert np.array_equal(base_data, kept[0]) and np.array_equal(base_lo, kept[1])


@ALL_ROBOTS
@HYP
@given(data=st.data())
def test_active_rows_match_numpy(name, data):
    np_tracker, compiled = trackers(name)
    branches, v0, ref = data.draw(tick_inputs(name))
    tick = make_tick(np_tracker, branches, v0, ref)
    p = data.draw(st.integers(0, len(tick.pieces) - 1))
    base_data, base_lo, _ = np_tracker._base_problem(v0, np.tile(v0, (tick.ref.shape[0], 1)))
    _, lo = np_tracker._piece_problem(tick, p, base_data, base_lo)
    tol = np_tracker.search.active_tolerance_m_s
    slack = st.sampled_from([0.0, tol, tol * (1 + 1e-9), tol * (1 - 1e-9), -tol, 0.1])
    slacks = st.lists(slack, min_size=lo.size, max_size=lo.size)
    ax = np.where(np.isfinite(lo), lo, 0.0) + np.array(data.draw(slacks))
    want = np_tracker._active_piece_rows(tick, p, ax, lo)
    got = compiled._active_piece_rows(tick, p, ax, lo)
    assert got.dtype == want.dtype and np.array_equal(got, want)
    block = np_tracker.layout.blocks["piece"]
    direct = kernels.active_rows(
        ax, lo, block.start, tick.pieces.real[p], np_tracker.problem.horizon, tol
    )
    assert np.array_equal(direct, want)


def test_the_accept_check_agrees_on_a_violation():
    np_tracker, compiled = trackers("paper")
    v0, ref = np.zeros(3), np.zeros((np_tracker.problem.horizon, 3))
    tick = make_tick(np_tracker, (1, 1, 1, 1), v0, ref)
    data, lo, hi = np_tracker._base_problem(v0, np.zeros_like(ref))
    x = np.zeros(np_tracker.layout.n_vars)
    for excess in (0.0, 0.5 * np_tracker.search.feasibility_tolerance, 0.1):
        x[0] = np_tracker._accel_step[0] + excess  # the first accel row, exceeded
        raw = QpResult(x.copy(), "solved", True)
        got = [tr._accept(tick, raw, data, lo, hi) for tr in (np_tracker, compiled)]
        assert (got[0] is None) == (got[1] is None) == (excess > 0.01)
