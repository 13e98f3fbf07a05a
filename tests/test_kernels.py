"""Checks of the tracker's compiled kernels against their numpy references.

Every kernel of :mod:`mpc4wis.tracker.kernels` is the twin of a numpy reference in the
package; these tests compare each pair on random inputs (hypothesis) and never a kernel
with itself:

- ``steer_block`` against :meth:`QpLayout.steer_rows` (through ``set_steer`` and the
  kernel writing the same block), with zero velocities and wheels near the singular line;
- ``ldp_problem`` and ``ldp_solution`` against the dense least-distance problem formed
  from the QP, and the DAQP tracker on the least-distance problem against DAQP handed
  the QP as it is (``compiled=False``), on single ticks and on a closed loop;
- ``short_turns_within`` against the numpy branch of :meth:`SteerStep.within`;
- ``dual_bound`` against :meth:`QpLayout.dual_bound` and its dense form;
- the small kernels of the tick (``max_violation``, ``rows_within``, ``horizon_cost``,
  ``piece_depths``, ``piece_bounds``, ``steps_within``, ``clipped_step``,
  ``cost_vector``, ``margin_targets``, ``piece_problem``, ``active_rows``,
  ``dominated``, ``tick_terms``, ``base_problem``) against the numpy branches of the
  methods that call them, and the fused ``ldp_piece`` and ``ldp_outcome`` against the
  references of the steps they fuse.

The comparisons run on the paper's robot and on robots that are not square and have
asymmetric limits (four wheels on an uneven rectangle, six wheels). Steering rows of a
wheel whose squared contact speed is within rounding of the singular threshold are left
out of the ``steer_block`` comparison: the two computations round the speed differently,
so such a row can be present in one and absent in the other (:func:`rows_off_threshold`).
"""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, note, settings
from hypothesis import strategies as st

from mpc4wis.constraints import smooth_set
from mpc4wis.model import Robot
from mpc4wis.mpc import QpResult, SteerStep, TrackerSettings, make_tracker
from mpc4wis.tracker import kernels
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
    max_examples=50,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
HYP_SOLVE = settings(HYP, max_examples=50)
DT = TrackerSettings().problem.dt_s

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
    """A (N, 3) horizon: points drawn one by one, a smooth one, or one turning the wheels.

    The turning horizon is a translation whose direction turns by close to the steering
    step each step (every wheel turns by that much when ``wz = 0``).
    """
    kind = draw(st.sampled_from(["points", "smooth", "turning"]))
    if kind == "points":
        return np.array([draw(steer_points(robot)) for _ in range(n_h)])
    if kind == "turning":
        step = robot.max_steer_rate_rad_s * DT
        factor = draw(st.sampled_from([0.99, 1.01, 1.03]) | finite_floats(0.5, 1.5))
        speed = draw(finite_floats(0.05, 0.5))
        start = draw(finite_floats(-math.pi, math.pi))
        angles = start + factor * step * np.arange(1, n_h + 1)
        wz = draw(st.sampled_from([0.0, 1e-3]))
        return np.stack([speed * np.cos(angles), speed * np.sin(angles), np.full(n_h, wz)], -1)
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
    """A few branch vectors of ``robot``: uniform and mixed (each one's pieces cost an LP)."""
    n = robot.n_wheels
    mixed = [tuple(1 if (i + j) % 3 else -1 for i in range(n)) for j in range(2)]
    return st.sampled_from([(1,) * n, (-1,) * n, *mixed])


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
def rows_off_threshold(layout, v0, lin):
    """Return masks of the steering rows and values whose ends are clear of the threshold.

    A wheel whose squared contact speed is within rounding of ``singular2`` at either end
    of a step may be on either side of it in the two computations (a matrix product and
    a loop sum round differently), and its row then present in one and absent in the
    other: those rows are left out of the comparison.
    """
    speed2 = layout._angle_steps(v0, lin)[2]  # (N+1, n_w), the reference's
    near = np.abs(speed2 - layout.singular2) <= 1e-9 * layout.singular2
    rows = ~(near[1:] | near[:-1]).reshape(-1)
    n_w = layout.mx.shape[0]
    values = np.concatenate([np.repeat(rows, 3), np.repeat(rows[n_w:], 3)])
    return rows, values


def clear_of_threshold(layout, *points):
    """Return True when no wheel's squared contact speed is within rounding of the threshold.

    At such a point the reference and the kernel may disagree on the side (see
    :func:`rows_off_threshold`); tests of a single answer skip it.
    """
    speed2 = (np.vstack(points) @ layout.mx.T) ** 2 + (np.vstack(points) @ layout.my.T) ** 2
    return bool(np.all(np.abs(speed2 - layout.singular2) > 1e-9 * layout.singular2))


def set_steer(layout, values, lo, hi, v0, lin, compiled):
    """Write the steering block as ``QpLayout.set_steer`` does, or through ``steer_block``."""
    if not compiled:
        layout.set_steer(values, lo, hi, v0, lin)
        return
    block = layout.blocks["steer"]
    rows = np.empty(block.data_index.size)
    s_lo, s_hi = lo[block.start : block.stop], hi[block.start : block.stop]
    singular = (layout.singular2, layout.steer_step_rad)
    kernels.steer_block(v0, lin, layout.mx, layout.my, *singular, rows, s_lo, s_hi)
    values[block.data_index] = rows


@ALL_ROBOTS
@HYP
@given(data=st.data())
def test_steer_block_matches_steer_rows(name, data):
    layout = layout_of(name)
    robot = ROBOTS[name]
    v0 = data.draw(steer_points(robot), label="v0")
    lin = data.draw(steer_horizons(robot, layout.problem.horizon), label="linearisation")
    note(f"v0 = {v0.tolist()!r}, lin = {lin.tolist()!r}")
    out = []
    for compiled in (False, True):
        lo, hi = layout.base_bounds(v0)
        values = layout.base_data()
        set_steer(layout, values, lo, hi, v0, lin, compiled)
        out.append((values, lo, hi))
    (d_ref, lo_ref, hi_ref), (d_c, lo_c, hi_c) = out
    block = layout.blocks["steer"]
    rows, entries = rows_off_threshold(layout, v0, lin)
    keep_rows = np.ones(layout.n_rows, dtype=bool)
    keep_rows[block.start : block.stop] = rows
    keep_data = np.ones(layout.nnz, dtype=bool)
    keep_data[block.data_index] = entries
    assert_close(d_c[keep_data], d_ref[keep_data])
    assert_close(lo_c[keep_rows], lo_ref[keep_rows])
    assert_close(hi_c[keep_rows], hi_ref[keep_rows])
    # the rows are the reference's, not just the arrays both paths start from
    values, s_lo, s_hi = layout.steer_rows(v0, lin)
    assert_close(d_c[block.data_index][entries], values[entries])
    assert_close(lo_c[block.start : block.stop][rows], s_lo[rows])
    assert_close(hi_c[block.start : block.stop][rows], s_hi[rows])


def test_steer_block_leaves_every_singular_row_open():
    layout = layout_of("paper")
    n_h = layout.problem.horizon
    lo, hi = layout.base_bounds(np.zeros(3))
    values = layout.base_data()
    set_steer(layout, values, lo, hi, np.zeros(3), np.zeros((n_h, 3)), compiled=True)
    block = layout.blocks["steer"]
    assert np.all(np.isneginf(lo[block.start : block.stop]))
    assert np.all(np.isposinf(hi[block.start : block.stop]))
    assert not np.any(values[block.data_index])


@pytest.mark.parametrize("compiled", [False, True])
@pytest.mark.parametrize("nudge", [-1e-15, 0.0, 1e-15])
def test_a_contact_velocity_reversed_over_a_step_gives_one_steering_row(compiled, nudge):
    # wheel 0's contact velocity reverses exactly between steps 1 and 2, so its angle
    # change is a half turn whose wrapped sign rounding alone decides; the row must not
    # follow it (the numpy and compiled ticks once chose opposite signs here)
    layout = layout_of("paper")
    n_h, block = layout.problem.horizon, layout.blocks["steer"]
    mx, my = layout.mx[0], layout.my[0]
    forward = np.linalg.lstsq(np.vstack([mx, my]), [0.2, 0.1], rcond=None)[0]
    lin = np.tile(-forward, (n_h, 1))
    lin[0] = forward
    lin[1, 2] += nudge  # rounding of either sign in the reversed step's angle
    rows = []
    for v0 in (np.zeros(3), forward):
        lo, hi = layout.base_bounds(v0)
        values = layout.base_data()
        set_steer(layout, values, lo, hi, v0, lin, compiled)
        rows.append((lo[block.start : block.stop], hi[block.start : block.stop]))
    half_turn = layout.mx.shape[0]  # the row of step 1 (lin[0] to lin[1]), wheel 0
    for lo, hi in rows:
        assert np.isfinite(lo[half_turn]) and np.isfinite(hi[half_turn])
        # the offset is +π: the row's value at the linearisation, 0, is above its midpoint
        assert (lo[half_turn] + hi[half_turn]) / 2.0 < 0.0
    assert not layout.steer_within_step(np.zeros(3), lin)  # a half turn is over a step


# ---------------------------------------------------------------------------------------
# ldp_problem, ldp_solution and the DAQP tracker on them
# ---------------------------------------------------------------------------------------
class LeastDistance:
    """The inputs of ``ldp_problem`` for a layout, built here from the layout alone.

    ``R^{-1}`` of ``H = R^T R``, the row and column of every entry of A's CSC data, the
    entries and rows that change between QPs (piece and steering blocks), and the
    buffers; :meth:`form` runs the kernel on them.
    """

    def __init__(self, layout):
        n, m = layout.n_vars, layout.n_rows
        self.h = layout.hessian.toarray()
        self.rinv = np.ascontiguousarray(np.linalg.inv(np.linalg.cholesky(self.h).T))
        self.col = np.repeat(np.arange(n, dtype=np.int64), np.diff(layout.indptr))
        self.row = layout.indices.astype(np.int64)
        blocks = [layout.blocks[b] for b in ("piece", "steer") if b in layout.blocks]
        self.changing = np.sort(np.concatenate([b.data_index for b in blocks])).astype(np.int64)
        self.changing_rows = np.concatenate(
            [np.arange(b.start, b.stop, dtype=np.int64) for b in blocks]
        )
        self.m, self.upper, self.lower = np.zeros((m, n)), np.zeros(m), np.zeros(m)
        self.x_free = np.zeros(n)
        lo, hi = layout.base_bounds(np.zeros(3))
        # the first call forms every row, later ones only the changing rows
        every, rows = np.arange(layout.nnz, dtype=np.int64), np.arange(m, dtype=np.int64)
        self.form(layout.base_data(), np.zeros(n), lo, hi, every, rows)

    def form(self, data, q, lo, hi, changing=None, changing_rows=None):
        kernels.ldp_problem(
            data,
            q,
            lo,
            hi,
            self.row,
            self.col,
            self.rinv,
            self.changing if changing is None else changing,
            self.changing_rows if changing_rows is None else changing_rows,
            self.m,
            self.upper,
            self.lower,
            self.x_free,
        )


_LDP: dict[str, LeastDistance] = {}


def least_distance(name):
    if name not in _LDP:
        _LDP[name] = LeastDistance(layout_of(name))
    return _LDP[name]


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
    ldp.form(values, q, lo, hi)  # as in a tick: only the piece and steering rows again
    a = layout.matrix(values).toarray()
    x_free = -np.linalg.solve(ldp.h, q)
    np.testing.assert_allclose(ldp.x_free, x_free, rtol=1e-9, atol=1e-12)
    shift = a @ x_free
    empty = ~a.any(axis=1)
    m_ref = a @ ldp.rinv
    m_ref[empty] = 0.0
    m_ref[empty, 0] = 1.0
    np.testing.assert_allclose(ldp.m, m_ref, rtol=1e-9, atol=1e-12)
    inf = kernels.DAQP_INF
    upper = np.where(empty, inf, np.minimum(hi - shift, inf))
    lower = np.where(empty, -inf, np.maximum(lo - shift, -inf))
    np.testing.assert_allclose(ldp.upper, upper, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ldp.lower, lower, rtol=1e-9, atol=1e-12)


@ALL_ROBOTS
@HYP
@given(data=st.data())
def test_ldp_solution_is_the_sparse_product(name, data):
    layout = layout_of(name)
    ldp = least_distance(name)
    q, lo, hi, values = data.draw(qp_inputs(name))
    ldp.form(values, q, lo, hi)
    seed = data.draw(st.integers(0, 2**32 - 1), label="seed of z")
    z = np.random.default_rng(seed).uniform(-2.0, 2.0, layout.n_vars)
    x, ax = kernels.ldp_solution(z, ldp.x_free, ldp.rinv, values, ldp.row, ldp.col, layout.n_rows)
    np.testing.assert_allclose(x, ldp.rinv @ z - np.linalg.solve(ldp.h, q), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ax, layout.matrix(values) @ x, rtol=1e-12, atol=1e-12)


@ALL_ROBOTS
@HYP
@given(data=st.data())
def test_dual_bound_matches_the_layouts_bound(name, data):
    layout = layout_of(name)
    ldp = least_distance(name)
    _, _, _, values = data.draw(qp_inputs(name))
    seed = data.draw(st.integers(0, 2**32 - 1), label="seed of the multipliers")
    rng = np.random.default_rng(seed)
    dual = rng.uniform(-2.0, 2.0, layout.n_rows) * (rng.random(layout.n_rows) < 0.2)
    cost = float(rng.uniform(0.0, 5.0))
    block = layout.blocks["piece"]
    got = kernels.dual_bound(cost, dual, values, ldp.row, ldp.col, block.data_index, ldp.rinv)
    assert got == pytest.approx(layout.dual_bound(cost, dual, values), rel=1e-12, abs=1e-12)
    # the dense form: J - lam_p^T A_p P^-1 A_p^T lam_p / 2
    a_p = layout.matrix(values).toarray()[block.start : block.stop]
    w = a_p.T @ dual[block.start : block.stop]
    dense = cost - 0.5 * w @ np.linalg.solve(ldp.h, w)
    assert got == pytest.approx(dense, rel=1e-9, abs=1e-12)


@ALL_ROBOTS
@HYP
@given(data=st.data())
def test_ldp_piece_is_piece_problem_then_the_least_distance_problem(name, data):
    np_tracker = trackers(name)[0]
    layout = np_tracker.layout
    branches, v0, ref = data.draw(tick_inputs(name))
    lin = data.draw(steer_horizons(ROBOTS[name], layout.problem.horizon))
    tick = make_tick(np_tracker, branches, v0, ref)
    p = data.draw(st.integers(0, len(tick.pieces) - 1), label="piece")
    base_data, base_lo, hi = np_tracker._base_problem(v0, lin)
    q, _ = layout.cost_vector(v0, ref)
    want_data, want_lo = np_tracker._piece_problem(tick, p, base_data, base_lo)
    expected = least_distance(name)
    expected.form(want_data, q, want_lo, hi)
    got = LeastDistance(layout)
    block = layout.blocks["piece"]
    data_, lo = kernels.ldp_piece(
        base_data,
        base_lo,
        hi,
        block.data_index,
        tick.pieces.values[p],
        tick.pieces.real[p],
        tick.margins[p],
        block.start,
        q,
        got.row,
        got.col,
        got.rinv,
        got.changing,
        got.changing_rows,
        got.m,
        got.upper,
        got.lower,
        got.x_free,
    )
    assert np.array_equal(data_, want_data) and np.array_equal(lo, want_lo)
    for field in ("m", "upper", "lower", "x_free"):
        np.testing.assert_array_equal(getattr(got, field), getattr(expected, field))


@ALL_ROBOTS
@HYP
@given(data=st.data())
def test_ldp_outcome_matches_the_references(name, data):
    np_tracker = trackers(name)[0]
    layout = np_tracker.layout
    branches, v0, ref = data.draw(tick_inputs(name))
    tick = make_tick(np_tracker, branches, v0, ref)
    p = data.draw(st.integers(0, len(tick.pieces) - 1), label="piece")
    base_data, base_lo, hi = np_tracker._base_problem(v0, np.tile(v0, (ref.shape[0], 1)))
    values, lo = np_tracker._piece_problem(tick, p, base_data, base_lo)
    q, _ = layout.cost_vector(v0, ref)
    ldp = least_distance(name)
    ldp.form(values, q, lo, hi)
    # z near 0 (the unconstrained optimum, often feasible) or far from it
    seed = data.draw(st.integers(0, 2**32 - 1), label="seed of z")
    z = np.random.default_rng(seed).normal(
        0.0, data.draw(st.sampled_from([0.0, 1e-3, 0.1])), ldp.h.shape[0]
    )
    if data.draw(st.booleans(), label="not finite"):
        z[0] = np.nan
    n_checked = layout.n_rows
    tol = np_tracker.search.active_tolerance_m_s
    piece, steer = layout.blocks["piece"], layout.blocks["steer"]
    # multipliers: zero on some piece rows (active there but not binding)
    lam = np.random.default_rng(seed + 1).uniform(-1.0, 1.0, layout.n_rows)
    lam[np.random.default_rng(seed + 2).random(layout.n_rows) < 0.3] = 0.0
    x, ax, viol, cost, steer_free, active = kernels.ldp_outcome(
        z,
        lam,
        ldp.x_free,
        ldp.rinv,
        values,
        ldp.row,
        ldp.col,
        lo,
        hi,
        n_checked,
        v0,
        ref,
        layout.step_weights,
        np_tracker._r_diag,
        piece.start,
        tick.pieces.real[p],
        tol,
        steer.start,
        steer.stop,
    )
    if not np.isfinite(z).all():  # a solver's breakdown: refused, whatever the rest
        assert not np.isfinite(x).all() and viol == np.inf
        return
    np.testing.assert_allclose(x, ldp.rinv @ z + ldp.x_free, rtol=1e-12, atol=1e-12)
    want_ax = layout.matrix(values) @ x
    np.testing.assert_allclose(ax, want_ax, rtol=1e-12, atol=1e-12)
    want_viol = max(float(np.max(lo - ax)), float(np.max(ax - hi)), 0.0)
    assert viol == want_viol
    horizon = x.reshape(-1, 3)
    assert cost == pytest.approx(layout.cost(v0, ref, horizon), rel=1e-12, abs=1e-15)
    assert steer_free == _within(ax, lo, hi, slice(steer.start, steer.stop), -tol)
    binding = lam[piece.start : piece.stop].reshape(active.shape) != 0.0
    want_active = np_tracker._active_piece_rows(tick, p, ax, lo) & binding
    assert np.array_equal(active, want_active)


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
        assume(clear_of_threshold(np_tracker.layout, v0, lin))
    sols = [tr.solve(v0, ref, branches, lin, update_state=False) for tr in (np_tracker, compiled)]
    assert_same_solution(*sols)


@ALL_ROBOTS
def test_closed_loop_on_the_kernels_matches_the_references(name):
    robot = ROBOTS[name]
    branches = (1,) * robot.n_wheels
    pair = [make_tracker("daqp", robot, TrackerSettings.of(compiled=c)) for c in (False, True)]
    n_h = pair[0].problem.horizon
    v = [np.zeros(3), np.zeros(3)]
    for tick in range(30):
        t = 0.05 * (tick + np.arange(1, n_h + 1))
        ref = np.stack(
            [0.35 * np.cos(1.5 * t), 0.25 * np.sin(1.5 * t), 0.5 * np.sin(0.8 * t)], axis=-1
        )
        sols = [tr.solve(vi, ref, branches) for tr, vi in zip(pair, v, strict=True)]
        assert_same_solution(*sols)
        v = [s.command for s in sols]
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
@settings(HYP, max_examples=200)
@given(data=st.data())
def test_short_turns_within_matches_the_numpy_test(name, data):
    robot = ROBOTS[name]
    problem = layout_of(name).problem
    pair = [cheap_test_only(SteerStep(robot, problem, compiled=c)) for c in (False, True)]
    assert pair[0]._short_way  # else within() never runs the cheap test
    v0 = data.draw(steer_points(robot), label="v0")
    assume(clear_of_threshold(layout_of(name), v0))
    # (small steps turn the slow wheels only, large ones every wheel)
    scale = data.draw(st.sampled_from([1e-3, 3e-3, 1e-2, 3e-2, 0.1, 1.0]), label="step scale")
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
    small, large = np.array([0.3, 0.001, 0.0]), np.array([0.3, 0.1, 0.0])
    assert kernels.short_turns_within(*args, small, steer._tan_pass, steer._start)
    assert not kernels.short_turns_within(*args, large, steer._tan_pass, steer._start)
    # below the start speed a wheel is not checked
    assert kernels.short_turns_within(*args, large, steer._tan_pass, 1.0)


# ---------------------------------------------------------------------------------------
# The small kernels of the tick
# ---------------------------------------------------------------------------------------
def bound_arrays(m):
    """``(ax, lo, hi)`` of m rows: absent bounds, and rows inside, near a bound or outside."""
    offsets = st.sampled_from([0.0, 1e-9, -1e-9, 1e-4, -1e-4, 1.5e-4, -1.5e-4])

    @st.composite
    def build(draw):
        lo, hi, ax = np.empty(m), np.empty(m), np.empty(m)
        for r in range(m):
            lo[r] = draw(finite_floats(-1.0, 1.0))
            hi[r] = lo[r] + draw(finite_floats(0.0, 1.0))
            kind = draw(st.sampled_from(["inside", "lo", "hi", "anywhere"]))
            if kind == "inside":
                ax[r] = lo[r] + draw(finite_floats(0.0, 1.0)) * (hi[r] - lo[r])
            elif kind == "anywhere":
                ax[r] = draw(finite_floats(-1.5, 1.5))
            else:
                ax[r] = (lo[r] if kind == "lo" else hi[r]) + draw(offsets)
            if draw(st.integers(0, 3)) == 0:
                lo[r] = -np.inf
            if draw(st.integers(0, 3)) == 0:
                hi[r] = np.inf
        return ax, lo, hi

    return build()


@settings(HYP, max_examples=200)
@given(arrays=bound_arrays(8), n=st.integers(1, 8))
def test_max_violation_matches_numpy(arrays, n):
    ax, lo, hi = arrays
    # the numpy branch of Tracker._accept
    want = max(float(np.max(lo[:n] - ax[:n])), float(np.max(ax[:n] - hi[:n])), 0.0)
    assert kernels.max_violation(ax, lo, hi, n) == want


@settings(HYP, max_examples=200)
@given(
    arrays=bound_arrays(8),
    rows=st.tuples(st.integers(0, 8), st.integers(0, 8)).map(sorted),
    tol=st.sampled_from([-1e-4, 1e-4, -1e-9, 0.0, 1e-9]) | st.sampled_from([-1e-4, 1e-4]),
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
    rows, real, inv_norm, _ = pieces.compiled_terms
    depth, bound = kernels.piece_bounds(
        rows, real, inv_norm, ref, v0, margin, *pieces.compiled_limits
    )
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
    assume(clear_of_threshold(layout, v0, horizon))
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
    block = np_tracker.layout.blocks["piece"]
    n = block.stop - block.start
    slack = st.sampled_from([0.0, tol, tol * (1 + 1e-9), tol * (1 - 1e-9), 1.5 * tol, -tol])
    ax = np.where(np.isfinite(lo), lo, 0.0)
    ax[block.start : block.stop] += data.draw(st.lists(slack, min_size=n, max_size=n))
    want = np_tracker._active_piece_rows(tick, p, ax, lo)
    got = compiled._active_piece_rows(tick, p, ax, lo)
    assert got.dtype == want.dtype and np.array_equal(got, want)
    direct = kernels.active_rows(
        ax, lo, block.start, tick.pieces.real[p], np_tracker.problem.horizon, tol
    )
    assert np.array_equal(direct, want)


@ALL_ROBOTS
@HYP
@given(data=st.data())
def test_dominated_matches_numpy(name, data):
    np_tracker = trackers(name)[0]
    branches, v0, ref = data.draw(tick_inputs(name))
    tick = make_tick(np_tracker, branches, v0, ref)
    pieces = tick.pieces
    p = data.draw(st.integers(0, len(pieces) - 1), label="piece")
    n_h, m_p = np_tracker.problem.horizon, pieces.real.shape[1]
    flags = data.draw(st.lists(st.booleans(), min_size=n_h * m_p, max_size=n_h * m_p))
    sparse = data.draw(st.integers(0, 3), label="rows kept")  # few active rows, often
    active = np.array(flags).reshape(n_h, m_p) & pieces.real[p]
    active[:, sparse:] &= data.draw(st.booleans(), label="all rows")
    if data.draw(st.booleans(), label="tick margins"):
        margins = tick.margins
    else:  # ties and small differences between the pieces' depths
        values = st.sampled_from([0.0, 0.005, 0.01, 0.01 + 1e-12])
        n = len(pieces) * n_h
        margins = np.array(data.draw(st.lists(values, min_size=n, max_size=n)))
        margins = margins.reshape(len(pieces), n_h)
    want = pieces.dominated(p, active, margins, compiled=False)
    got = pieces.dominated(p, active, margins, compiled=True)
    assert got.dtype == want.dtype and np.array_equal(got, want)
    assert got[p]  # a piece dominates itself


@ALL_ROBOTS
@HYP
@given(data=st.data())
def test_tick_terms_match_the_numpy_tick(name, data):
    np_tracker, compiled = trackers(name)
    branches, v0, ref = data.draw(tick_inputs(name))
    if data.draw(st.booleans(), label="v0 anywhere"):  # often outside the smooth set
        v0 = data.draw(velocities(data.draw(st.sampled_from([0.01, 0.1, 0.8]))))
    pieces = np_tracker.piece_set(branches)
    ticks = [
        _Tick(0.0, 0.0, tuple(branches), v0, ref, pieces, tr.layout, tr.search)
        for tr in (np_tracker, compiled)
    ]
    want, got = ticks
    assert_close(got.depth0, want.depth0, rtol=1e-12, atol=1e-15)
    assert_close(got.margins, want.margins, rtol=1e-12, atol=1e-15)
    assert_close(got.bound, want.bound, rtol=1e-12, atol=1e-15)
    # the same candidates, visited by the same bounds: two pieces whose bounds differ
    # only in the last bits (v0 ~ 1e-16 from a boundary) may come in either order
    assert np.array_equal(np.sort(got.order), np.sort(want.order))
    assert_close(want.bound[got.order], want.bound[want.order], rtol=1e-12, atol=1e-15)
    near_ties = np.any(np.diff(want.bound[want.order]) <= 1e-9)
    if not (near_ties and not np.array_equal(got.bound, want.bound)):
        assert np.array_equal(got.order, want.order)  # ties broken alike


@ALL_ROBOTS
@HYP
@given(data=st.data())
def test_base_problem_matches_numpy(name, data):
    np_tracker, compiled = trackers(name)
    layout = np_tracker.layout
    robot = ROBOTS[name]
    v0 = data.draw(steer_points(robot), label="v0")
    lin = data.draw(steer_horizons(robot, layout.problem.horizon), label="linearisation")
    note(f"v0 = {v0.tolist()!r}, lin = {lin.tolist()!r}")
    want = np_tracker._base_problem(v0, lin)
    got = compiled._base_problem(v0, lin)
    rows, entries = rows_off_threshold(layout, v0, lin)
    block = layout.blocks["steer"]
    keep_rows = np.ones(layout.n_rows, dtype=bool)
    keep_rows[block.start : block.stop] = rows
    keep_data = np.ones(layout.nnz, dtype=bool)
    keep_data[block.data_index] = entries
    assert_close(got[0][keep_data], want[0][keep_data])
    assert_close(got[1][keep_rows], want[1][keep_rows])
    assert_close(got[2][keep_rows], want[2][keep_rows])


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


# ---------------------------------------------------------------------------------------
# The exact steering check's change and longest step, and the sparse product
# ---------------------------------------------------------------------------------------
@ALL_ROBOTS
@HYP
@given(data=st.data())
def test_steer_change_and_longest_step_match_numpy(name, data):
    robot = ROBOTS[name]
    problem = layout_of(name).problem
    numpy_step, compiled_step = (SteerStep(robot, problem, compiled=c) for c in (False, True))
    v0 = data.draw(steer_points(robot), label="v0")
    assume(clear_of_threshold(layout_of(name), v0))
    scale = data.draw(st.sampled_from([1e-3, 1e-2, 0.1, 1.0]), label="step scale")
    v1 = v0 + data.draw(velocities(scale), label="step")
    assume(clear_of_threshold(layout_of(name), v1))
    branches = data.draw(branch_vectors(robot))
    assume(clear_of_wrap(numpy_step, v0, branches) and clear_of_wrap(numpy_step, v1, branches))
    want = numpy_step.change(v0, v1, branches)
    got = compiled_step.change(v0, v1, branches)
    # equal, or one whole turn apart where an angle sits on a range's wrap (rounding)
    diff = np.abs(got - want)
    assert np.all((diff <= 1e-9) | (np.abs(diff - 2 * math.pi) <= 1e-9)), (got, want)
    t_want = numpy_step.longest_step(v0, v1)
    t_got = compiled_step.longest_step(v0, v1)
    assert t_got == pytest.approx(t_want, rel=1e-9, abs=1e-12)
    assert 0.0 <= t_got <= 1.0


def clear_of_wrap(steer, v, branches):
    """Return True when no wheel's angle at ``v`` is within rounding of its range's wrap.

    The wrap is the angle opposite the range's centre, where ``-0.0`` and ``+0.0`` of a
    contact velocity (a product and a loop sum round differently) put the representative
    on the two ends of the range.
    """
    u = steer._m @ v
    n = steer.n_wheels
    angle = np.arctan2(u[n:], u[:n]) + steer._offset(tuple(branches))
    away = np.abs(np.remainder(angle - steer._centre, 2 * math.pi) - math.pi)
    return bool(np.all(steer._free | (away > 1e-9)))


def test_longest_step_shortens_a_fast_turn_to_the_limit():
    steer = SteerStep(PAPER, layout_of("paper").problem, compiled=True)
    v0, v1 = np.array([0.3, 0.0, 0.0]), np.array([0.0, 0.3, 0.0])  # a 90 deg turn
    t = steer.longest_step(v0, v1)
    assert 0.0 < t < 1.0
    assert steer.ratio(v0, v0 + t * (v1 - v0), (1,) * 4) == pytest.approx(1.0, rel=1e-6)
    assert steer.longest_step(v0, v0) == 1.0  # no turn, the whole step


@ALL_ROBOTS
@HYP
@given(data=st.data())
def test_csc_product_is_the_sparse_product(name, data):
    layout = layout_of(name)
    values = data.draw(qp_inputs(name))[3]
    seed = data.draw(st.integers(0, 2**32 - 1), label="seed of x")
    x = np.random.default_rng(seed).uniform(-2.0, 2.0, layout.n_vars)
    matrix = layout.matrix(values)
    got = kernels.csc_product(values, matrix.indptr, matrix.indices, x, layout.n_rows)
    np.testing.assert_allclose(got, matrix @ x, rtol=1e-12, atol=1e-12)


def test_the_second_steering_pass_from_rest_matches_the_reference():
    np_tracker, compiled = trackers("paper")
    v0, branches = np.zeros(3), (-1, -1, -1, -1)
    ref = np.tile([0.0, 0.0, 0.4125], (np_tracker.problem.horizon, 1))
    lin = np.array(  # the linearisation of the example hypothesis found
        [
            [0.469943, -0.17074418, 0.0],
            [0.49032909, -0.09786412, 0.0],
            [0.49948253, -0.02274215, 0.0],
            [0.49719363, 0.0529008, 0.0],
            [0.48351483, 0.12733189, 0.0],
            [0.45875949, 0.198846, 0.0],
            [0.42349471, 0.26580488, 0.0],
            [0.37852835, 0.3266746, 0.0],
            [0.32489051, 0.38006072, 0.0],
            [0.26380997, 0.42474028, 0.0],
        ]
    )
    assert clear_of_threshold(np_tracker.layout, v0, lin)
    sols = [tr.solve(v0, ref, branches, lin, update_state=False) for tr in (np_tracker, compiled)]
    assert_same_solution(*sols)
