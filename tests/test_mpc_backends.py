import casadi
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from mpc4wis.constraints import in_smooth_set, smooth_set
from mpc4wis.errors import ConfigurationError
from mpc4wis.model import Robot, contact_velocities, steer_for_branches
from mpc4wis.mpc import (
    CASADI_CONIC_SOLVERS,
    CasadiOptions,
    CasadiTracker,
    DaqpOptions,
    OsqpOptions,
    OsqpTracker,
    Tracker,
    TrackerSettings,
    build_qp,
    make_tracker,
)

PAPER = Robot.paper()
VMAX = PAPER.max_body_velocity
#: For parity: no optimality gap, tight tolerances and polishing (the defaults trade
#: accuracy for time).
PRECISE = TrackerSettings.of(piece_gap=0.0, piece_gap_abs=0.0)
PRECISE_OPTIONS = {
    "osqp": OsqpOptions(eps_abs=1e-7, eps_rel=1e-7, polish=True, max_iter=100000),
    "daqp": DaqpOptions(max_iter=100000),
    "casadi": CasadiOptions(eps_abs=1e-7, eps_rel=1e-7, polish=True, max_iter=100000),
}


def precise(backend, settings=PRECISE):
    """A tracker of ``backend`` at tight tolerances."""
    return make_tracker(backend, PAPER, settings, PRECISE_OPTIONS[backend])


HYP = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
branch_vectors = st.tuples(*[st.sampled_from([1, -1])] * 4)
unit3 = st.tuples(*[st.floats(-1.0, 1.0)] * 3).map(np.array)


@pytest.fixture(scope="module")
def osqp_tracker() -> OsqpTracker:
    return precise("osqp")


@pytest.fixture(scope="module", params=["casadi", "daqp"])
def other_tracker(request) -> Tracker:
    """The backends checked against OSQP: CasADi (daqp plugin) and DAQP directly."""
    return precise(request.param)


@pytest.fixture(scope="module")
def osqp_tick() -> OsqpTracker:
    return precise("osqp", PRECISE.replace(steer_passes=1))


@pytest.fixture(scope="module", params=["casadi", "daqp"])
def other_tick(request) -> Tracker:
    return precise(request.param, PRECISE.replace(steer_passes=1))


def start_and_reference(branches, a, b, scale, drift):
    v0 = a * VMAX * scale
    assume(in_smooth_set(PAPER, v0, branches))
    # a start the wheels can drive (at the box's corner a rim is too fast: the first
    # step cannot slow it enough, and every backend rightly finds the QP infeasible)
    rim = np.linalg.norm(contact_velocities(PAPER, v0), axis=-1)
    assume(np.all(rim <= PAPER.max_wheel_speed_rad_s * PAPER.wheel_radius_m))
    ref = b * VMAX + drift * np.linspace(0.0, 0.3, PRECISE.problem.horizon)[:, None]
    return v0, ref


@HYP
@given(branch_vectors, unit3, unit3, st.floats(0.0, 1.0), st.floats(-1.0, 1.0))
def test_backends_agree_on_one_qp(osqp_tracker, other_tracker, branches, a, b, scale, drift):
    v0, ref = start_and_reference(branches, a, b, scale, drift)
    piece = next(p for p in smooth_set(PAPER, branches) if p.contains(v0))
    qp = build_qp(PAPER, PRECISE.problem, v0, ref, piece, ref)
    x_o = osqp_tracker._solve_qp(qp.q, qp.l, qp.u, qp.A.data, None)
    x_c = other_tracker._solve_qp(qp.q, qp.l, qp.u, qp.A.data, None)
    assert x_o.ok and x_c.ok, (x_o.status, x_c.status)
    f_o, f_c = qp.objective(x_o.x), qp.objective(x_c.x)
    assert abs(f_o - f_c) <= 1e-4 * max(abs(f_c), 1e-3)
    assert np.max(np.abs(x_o.x[:3] - x_c.x[:3])) <= 1e-3
    assert qp.violation(x_o.x) <= 1e-5 and qp.violation(x_c.x) <= 1e-6


@HYP
@given(branch_vectors, unit3, unit3, st.floats(0.0, 1.0), st.floats(-1.0, 1.0))
def test_backends_agree_on_a_tick(osqp_tick, other_tick, branches, a, b, scale, drift):
    # One steering pass: a second one is a different QP for each backend (linearised about
    # its own first solution), which would compare two problems, not two solvers.
    v0, ref = start_and_reference(branches, a, b, scale, drift)
    lin = np.tile(v0, (PRECISE.problem.horizon, 1))
    for tracker in (osqp_tick, other_tick):
        tracker.reset()  # no warm start carried over from another example
    so = osqp_tick.solve(v0, ref, branches, lin, update_state=False)
    sc = other_tick.solve(v0, ref, branches, lin, update_state=False)
    assert not so.fallback and not sc.fallback
    assert abs(so.cost - sc.cost) <= 1e-4 * max(abs(sc.cost), 1e-3)
    if so.piece_index == sc.piece_index:  # equal-cost pieces may hold different optima
        assert np.max(np.abs(so.command - sc.command)) <= 1e-3


def test_the_tick_solves_exactly_the_built_qp():
    """What a backend is handed equals build_qp for the piece it solves."""
    seen = []

    class Spy(OsqpTracker):
        def _solve_qp(self, q, lo, hi, data, warm, time_limit_s=None):
            seen.append((q.copy(), lo.copy(), hi.copy(), data.copy()))
            return super()._solve_qp(q, lo, hi, data, warm, time_limit_s)

    v0 = np.array([0.2, 0.05, 0.1])
    ref = np.tile([0.3, 0.2, 0.4], (10, 1))
    lin = np.tile([0.25, 0.1, 0.2], (10, 1))
    for lazy in (False, True):
        seen.clear()
        tr = Spy(PAPER, TrackerSettings.of(steer_passes=1, lazy_wheel_rows=lazy))
        sol = tr.solve(v0, ref, (1, 1, 1, 1), lin)
        piece = smooth_set(PAPER, (1, 1, 1, 1))[sol.piece_index]
        qp = build_qp(PAPER, tr.problem, v0, ref, piece, lin)
        if lazy:  # a cold tick: the first solve leaves the wheel-speed rows out
            wheel = slice(tr.layout.blocks["wheel"].start, tr.layout.blocks["wheel"].stop)
            qp.l[wheel], qp.u[wheel] = -np.inf, np.inf
        assert any(
            np.allclose(q, qp.q)
            and np.allclose(lo, qp.l)
            and np.allclose(hi, qp.u)
            and np.allclose(d, qp.A.data)
            for q, lo, hi, d in seen
        )


def test_osqp_is_set_up_once_and_only_updated():
    tr = OsqpTracker(PAPER)
    solver = tr._solver
    v = np.zeros(3)
    for k in range(20):
        ref = np.array([0.3 * np.cos(0.1 * k), 0.3 * np.sin(0.1 * k), 0.2])
        v = tr.solve(v, ref, (1, 1, 1, 1)).command
    assert tr._solver is solver
    assert tr.ticks == 20 and tr.fallbacks == 0
    # warm starts make later ticks cheap: the last solve needed few iterations
    assert solver._solver.info.iter <= 200


def _plugin_settings(name):
    return CasadiOptions(solver=name, eps_abs=1e-8, eps_rel=1e-8, max_iter=20000)


@pytest.mark.parametrize("plugin", [p for p in CASADI_CONIC_SOLVERS if p != "qrqp"])
def test_each_conic_plugin_matches_osqp(plugin):
    if not casadi.has_conic(plugin):
        pytest.skip(f"this CasADi build has no {plugin}")
    osqp_tracker = precise("osqp", PRECISE.replace(steer_passes=1))
    tr = CasadiTracker(PAPER, TrackerSettings.of(steer_passes=1), _plugin_settings(plugin))
    v0 = np.array([0.25, 0.0, 0.1])
    ref = np.tile([-0.1, 0.35, 0.5], (10, 1))
    lin = np.tile(v0, (10, 1))
    expected = osqp_tracker.solve(v0, ref, (1, 1, 1, 1), lin, update_state=False)
    got = tr.solve(v0, ref, (1, 1, 1, 1), lin, update_state=False)
    assert not got.fallback, got.status
    assert got.cost == pytest.approx(expected.cost, rel=1e-4)
    assert np.allclose(got.command, expected.command, atol=1e-3)


def test_unknown_or_missing_plugin_is_refused():
    with pytest.raises(ConfigurationError, match="solver"):
        CasadiOptions(solver="nope")
    with pytest.raises(ConfigurationError, match="method"):
        CasadiOptions(method="sqp-magic")


def test_casadi_infeasible_start_falls_back():
    robot = Robot.rectangular(max_body_accel=np.array([1e-4, 1e-4, 1e-4]))
    tr = CasadiTracker(robot)
    sol = tr.solve(np.array([-0.45, 0.0, 0.0]), np.zeros(3), (1, 1, 1, 1))
    assert sol.fallback and tr.fallbacks == 1
    assert np.all(np.isfinite(sol.command))


def _exact_steps(v0, horizon, robot=PAPER):
    u = contact_velocities(robot, np.vstack([v0, horizon]))
    theta = np.arctan2(u[..., 1], u[..., 0])
    return np.abs(np.angle(np.exp(1j * np.diff(theta, axis=0))))


def test_nlp_keeps_the_exact_steering_rate():
    tr = CasadiTracker(PAPER, options=CasadiOptions(method="nlp", codegen=False))
    v0 = np.array([0.3, 0.0, 0.0])
    ref = np.tile([0.0, 0.3, 0.8], (10, 1))  # wheels must turn by up to 140 deg
    sol = tr.solve(v0, ref, (1, 1, 1, 1))
    assert not sol.fallback, sol.status
    limit = PAPER.max_steer_rate_rad_s * tr.problem.dt_s
    assert np.max(_exact_steps(v0, sol.horizon)) <= limit + 1e-5
    piece = smooth_set(PAPER, (1, 1, 1, 1))[sol.piece_index]
    assert piece.contains(sol.horizon, margin=-1e-5).all()
    # the QP relaxes what the NLP enforces: its optimum cannot be worse
    qp = CasadiTracker(PAPER).solve(v0, ref, (1, 1, 1, 1), update_state=False)
    assert qp.cost <= sol.cost + 1e-6


def test_second_steering_pass_tightens_the_linearisation():
    v0 = np.array([0.3, 0.0, 0.0])
    ref = np.tile([0.05, 0.3, 0.3], (10, 1))
    worst = []
    for passes in (1, 3):
        tr = CasadiTracker(PAPER, TrackerSettings.of(steer_passes=passes))
        sol = tr.solve(v0, ref, (1, 1, 1, 1))
        worst.append(float(np.max(_exact_steps(v0, sol.horizon[:1]))))
    assert worst[1] <= worst[0] + 1e-9
    assert worst[1] <= PAPER.max_steer_rate_rad_s * 0.05 * 1.05


def test_hessian_passed_to_osqp_is_the_upper_triangle():
    tr = OsqpTracker(PAPER)
    upper = tr.layout.hessian_upper
    assert sp.tril(upper, -1).nnz == 0
    assert np.allclose((upper + sp.triu(upper, 1).T).toarray(), tr.layout.hessian.toarray())


def test_osqp_public_api_path_gives_the_same_tick():
    fast, public = OsqpTracker(PAPER, PRECISE), OsqpTracker(PAPER, PRECISE)
    public._ext = None  # as with an osqp wrapper without the pybind object
    v0 = np.array([0.2, 0.1, 0.0])
    ref = np.tile([0.1, 0.35, 0.6], (10, 1))
    a = fast.solve(v0, ref, (1, 1, 1, 1))
    b = public.solve(v0, ref, (1, 1, 1, 1))
    assert a.piece_index == b.piece_index
    assert a.cost == pytest.approx(b.cost, rel=1e-6)
    assert np.allclose(a.horizon, b.horizon, atol=1e-6)


def _bench_parser():
    import argparse

    from mpc4wis.cli import bench as bench_cli

    parser = argparse.ArgumentParser(prog="mpc4wis")
    bench_cli.register(parser.add_subparsers(dest="command"))
    return parser


def test_bench_command_prints_json(capsys):
    import json

    cases = ["osqp-track-N10", "casadi-rest-N10", "daqp-rest-N10"]
    args = _bench_parser().parse_args(
        ["bench", "--json", "--ticks", "3", "--rounds", "2", "--cases", *cases]
    )
    assert args.func(args) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["control_period_ms"] == 10.0 and report["machine"]["cpus"] >= 1
    assert report["rounds"] == 2 and report["budget_ms"] is None
    by_name = {c["case"]: c for c in report["cases"]}
    assert set(by_name) == set(cases)
    for c in by_name.values():
        assert 0 < c["p50_ms"] <= c["max_ms"] and c["p99_ms"] <= c["max_ms"]
        lo, hi = c["p99_range_ms"]
        assert lo <= c["p99_ms"] <= hi <= c["max_ms"]
        assert c["fallbacks"] == 0 and c["ticks"] == 6 and c["truncated"] == 0


@pytest.mark.parametrize("backend", ["osqp", "daqp"])
def test_closed_loop_case_replays_the_run_it_recorded(backend):
    from mpc4wis.bench import BENCH_CASES, make_ticker, record_tracker_calls

    run = record_tracker_calls(backend, 10)
    assert run.n_solves > 100 and any(c and c["shift_steps"] == 4 for c in run.calls)
    assert None in run.calls  # the planner reset its tracker after a flip
    with pytest.raises(TypeError):
        run.calls[0]["v0"] = None  # the cached record is read-only
    tick = make_ticker(BENCH_CASES[f"{backend}-closed-loop-N10"])
    reports = [tick() for _ in range(run.n_solves + 3)]  # wraps round: a new run
    assert all(r["seconds"] > 0.0 and not r["fallback"] for r in reports)
    # a faithful replay: every tick returns what the run got, also after its reset (the
    # second time round the solver keeps its adapted state, as a second run would)
    recorded = [c for c in run.costs if c is not None]
    assert [r["cost"] for r in reports[: run.n_solves]] == recorded


def test_bench_budget_is_passed_to_the_trackers(capsys):
    import json

    flags = ["--json", "--ticks", "5", "--rounds", "1", "--budget-ms", "1e-6"]
    args = _bench_parser().parse_args(["bench", *flags, "--cases", "osqp-rest-N10"])
    assert args.func(args) == 0
    (case,) = json.loads(capsys.readouterr().out)["cases"]
    assert case["budget_ms"] == 1e-6 and case["truncated"] > 0


@pytest.mark.parametrize(
    ("flag", "value"), [("--rounds", "0"), ("--ticks", "0"), ("--budget-ms", "-1")]
)
def test_bench_command_checks_its_numbers(flag, value):
    args = _bench_parser().parse_args(["bench", flag, value, "--cases", "osqp-track-N10"])
    with pytest.raises(ConfigurationError, match=flag):
        args.func(args)


def test_bench_command_rejects_unknown_cases():
    args = _bench_parser().parse_args(["bench", "--cases", "osqp-fast"])
    with pytest.raises(ConfigurationError, match="--cases"):
        args.func(args)


# ---------------------------------------------------------------------------------------
# Time budget, DAQP, steering passes
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("backend", ["osqp", "daqp", "casadi"])
def test_a_spent_time_budget_keeps_the_tick_safe(backend):
    free = make_tracker(backend, PAPER, TrackerSettings())
    spent = make_tracker(backend, PAPER, TrackerSettings.of(time_budget_s=1e-9))
    step = PAPER.max_body_accel * spent.problem.dt_s
    rng = np.random.default_rng(3)
    more = 0
    for _ in range(40):
        v0 = rng.uniform(-0.6, 0.6, 3) * VMAX
        if not in_smooth_set(PAPER, v0, (1, 1, 1, 1)):
            v0 = np.zeros(3)
        ref = rng.uniform(-1.0, 1.0, 3) * VMAX
        a = free.solve(v0, ref, (1, 1, 1, 1), update_state=False)
        b = spent.solve(v0, ref, (1, 1, 1, 1), update_state=False)
        # one QP at most; cut short whenever the free tick needed more (or the one solve
        # stopped at the limit), and otherwise the free tick's result
        assert b.n_pieces_solved <= 1
        if a.n_pieces_solved > 1:
            assert b.truncated
            more += 1
        elif not b.truncated:
            assert not b.fallback and b.piece_index == a.piece_index
            assert abs(b.cost - a.cost) <= 1e-3 * max(abs(a.cost), 1e-2)
        assert np.all(np.isfinite(b.horizon))
        assert np.all(np.abs(b.command - v0) <= step + 1e-9)
        assert np.all(np.abs(b.command) <= VMAX + 1e-9)
    assert more > 0  # the sequence did exercise the budget


@pytest.mark.parametrize("backend", ["osqp", "daqp"])
def test_an_ample_time_budget_changes_nothing(backend):
    free = make_tracker(backend, PAPER, TrackerSettings())
    budget = make_tracker(backend, PAPER, TrackerSettings.of(time_budget_s=10.0))
    rng = np.random.default_rng(4)
    v = np.zeros(3)
    for _ in range(15):
        ref = rng.uniform(-1.0, 1.0, 3) * VMAX
        a, b = free.solve(v, ref, (1, 1, 1, 1)), budget.solve(v, ref, (1, 1, 1, 1))
        assert not b.truncated
        assert np.array_equal(a.horizon, b.horizon)
        v = a.command
    assert budget.truncations == 0


def test_osqp_stops_at_its_time_limit():
    tracker = OsqpTracker(PAPER, options=OsqpOptions(eps_abs=1e-12, eps_rel=1e-12, max_iter=10**6))
    qp = build_qp(PAPER, tracker.problem, np.zeros(3), VMAX, smooth_set(PAPER, (1,) * 4)[0])
    raw = tracker._solve_qp(qp.q, qp.l, qp.u, qp.A.data, None, time_limit_s=1e-5)
    assert raw.status == "time_limit"
    again = tracker._solve_qp(qp.q, qp.l, qp.u, qp.A.data, None)
    assert again.status != "time_limit"  # the limit is lifted for the next solve


def test_daqp_reports_a_missing_package(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_daqp(name, *args, **kwargs):
        if name == "daqp":
            raise ImportError("no daqp here")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_daqp)
    with pytest.raises(ConfigurationError, match="pip install"):
        make_tracker("daqp", PAPER)


@HYP
@given(branch_vectors, unit3, unit3, st.floats(0.0, 1.0), st.floats(-1.0, 1.0))
def test_a_skipped_steering_pass_leaves_an_optimum_of_the_new_rows(branches, a, b, scale, drift):
    v0, ref = start_and_reference(branches, a, b, scale, drift)
    one = PRECISE.replace(steer_passes=1, prune_bound=False, early_exit=False, max_pieces=1)
    two = one.replace(steer_passes=2)
    first = precise("osqp", one).solve(v0, ref, branches, update_state=False)
    second = precise("osqp", two).solve(v0, ref, branches, update_state=False)
    assume(not first.fallback and first.piece_index == second.piece_index)
    assume(second.n_pieces_solved == 1)  # the second pass was skipped
    assert np.array_equal(first.horizon, second.horizon)
    # solving the skipped pass (rows linearised about the first solution) does no better
    piece = smooth_set(PAPER, branches)[first.piece_index]
    qp = build_qp(PAPER, two.problem, v0, ref, piece, first.horizon)
    exact = precise("daqp", two)._solve_qp(qp.q, qp.l, qp.u, qp.A.data, None)
    assert exact.ok
    assert qp.violation(first.horizon.reshape(-1)) <= 1e-6
    assert qp.objective(exact.x) >= qp.objective(first.horizon.reshape(-1)) - 1e-6


@HYP
@given(branch_vectors, unit3, unit3, st.floats(0.0, 1.0), st.floats(-1.0, 1.0))
def test_lazy_wheel_rows_change_nothing(branches, a, b, scale, drift):
    v0, ref = start_and_reference(branches, a, b, scale, drift)
    ref = 1.4 * ref  # also references the wheel-speed rows cut off
    one = PRECISE.replace(steer_passes=1)
    lazy = precise("daqp", one).solve(v0, ref, branches, update_state=False)
    full = precise("daqp", one.replace(lazy_wheel_rows=False)).solve(
        v0, ref, branches, update_state=False
    )
    assert lazy.fallback == full.fallback
    assert abs(lazy.cost - full.cost) <= 1e-6 * max(abs(full.cost), 1.0)
    layout = precise("daqp", one).layout
    assert np.all(np.abs(lazy.horizon @ layout.wheel_rows.T) <= layout.wheel_bound_m_s + 1e-4)


def test_lazy_wheel_rows_resolve_when_a_row_is_broken():
    # a fast diagonal with yaw from rest: the box allows it, the wheel-speed disc does not
    tracker = make_tracker("osqp", PAPER, TrackerSettings.of(steer_passes=1))
    layout = tracker.layout
    ref = np.array([0.5, 0.5, 1.0])
    assert np.any(np.abs(layout.wheel_rows @ ref) > layout.wheel_bound_m_s)
    sol = tracker.solve(np.zeros(3), np.tile(ref, (layout.problem.horizon, 1)), (1, 1, 1, 1))
    assert not sol.fallback
    assert sol.n_pieces_solved >= 2  # the relaxed solve, then the one with the rows
    assert np.all(np.abs(sol.horizon @ layout.wheel_rows.T) <= layout.wheel_bound_m_s + 1e-3)


# -- the first step keeps the steering rate (the exact check after the solve) -------------
def _first_step_ratio(v0, v1, branches, dt_s=0.05):
    """The largest steering change v0 -> v1 on the branches over max_steer_rate·dt."""
    start, _ = steer_for_branches(PAPER, v0, branches)
    end, _ = steer_for_branches(PAPER, v1, branches, start.steer_rad)
    moving = np.linalg.norm(contact_velocities(PAPER, v0), axis=-1) >= 0.02
    change = np.abs(end.steer_rad - start.steer_rad)[moving]
    return float(np.max(change, initial=0.0)) / (PAPER.max_steer_rate_rad_s * dt_s)


def _fuzz_states(n, seed):
    """Starts inside the smooth set (two thirds with slow wheels) and references."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        br = (1, 1, 1, 1) if rng.random() < 0.5 else tuple(int(b) for b in rng.choice((1, -1), 4))
        v0 = rng.uniform(-1, 1, 3) * VMAX
        speeds = np.linalg.norm(contact_velocities(PAPER, v0), axis=-1)
        kind = rng.integers(3)
        if kind:  # one wheel, or the fastest wheel, at 0.05-0.13 m/s
            v0 *= rng.uniform(0.05, 0.13) / (
                speeds[rng.integers(4)] if kind == 1 else speeds.max()
            )
        if np.all(np.abs(v0) <= VMAX) and in_smooth_set(PAPER, v0, br, margin=1e-4):
            out.append((v0, br, rng.uniform(-1, 1, 3) * VMAX))
    return out


def _fuzz_ticks(tracker, states):
    """(ratio, v0, reference, solution) of a cold tick and two on its plan (4 steps on)."""
    out = []
    for v0, br, ref in states:
        tracker.reset()
        for j in range(3):
            sol = tracker.solve(v0, ref, br, shift_steps=4 if j else 1)
            out.append((_first_step_ratio(v0, sol.command, br), v0, ref, sol))
            v0 = sol.horizon[3]
    return out


@pytest.mark.parametrize("backend", ["osqp", "daqp", "casadi"])
def test_the_first_step_never_exceeds_the_steering_rate(backend):
    states = _fuzz_states(25, seed=11)
    tracker = make_tracker(backend, PAPER)
    ticks = _fuzz_ticks(tracker, states)
    worst = max(t[0] for t in ticks)
    assert worst <= 1.05, worst
    step = PAPER.max_body_accel * tracker.problem.dt_s
    corrected = 0
    for _, v0, ref, sol in ticks:
        assert in_smooth_set(PAPER, sol.command, sol.branches, margin=-1e-3)
        assert np.all(in_smooth_set(PAPER, sol.horizon, sol.branches, margin=-1e-3))
        steps = np.diff(np.vstack([v0, sol.horizon]), axis=0)
        assert np.all(np.abs(steps) <= step * (1 + 1e-6) + 1e-3)
        assert sol.cost == pytest.approx(
            tracker.layout.cost(v0, np.tile(ref, (10, 1)), sol.horizon)
        )
        corrected += sol.steer_corrected
    assert corrected > 0  # the draw reaches the slow wheels where the rows break down
    # the same ticks without the check: the linearised rows alone let steps through
    unchecked = make_tracker(backend, PAPER, TrackerSettings.of(steer_rate_check=False))
    before = _fuzz_ticks(unchecked, states)
    assert sum(t[0] > 1.05 for t in before) >= 3
    assert unchecked.steer_corrections == 0


def test_steer_corrections_are_counted_and_reset():
    tracker = make_tracker("daqp", PAPER)
    v0, br, ref = np.array([0.0, 0.1, 0.0]), (1, 1, 1, 1), np.array([0.4, -0.1, 0.0])
    assert (
        _first_step_ratio(v0, tracker.solve(v0, ref, br, update_state=False).command, br) <= 1.05
    )
    assert tracker.steer_corrections == 0  # an evaluation counts nothing
    unchecked = make_tracker("daqp", PAPER, TrackerSettings.of(steer_rate_check=False))
    assert _first_step_ratio(v0, unchecked.solve(v0, ref, br).command, br) > 1.5
    sol = tracker.solve(v0, ref, br)
    assert sol.steer_corrected and tracker.steer_corrections == 1
    assert _first_step_ratio(v0, sol.command, br) <= 1.05
    tracker.reset()
    assert tracker.steer_corrections == 0


def test_a_shortened_step_stays_in_the_piece_and_the_limits():
    # without steering rows no pass can help: the step is shortened, horizon and all
    tracker = make_tracker("daqp", PAPER, TrackerSettings.of(steer_rate_linearisation=False))
    v0, br, ref = np.array([0.0, 0.1, 0.0]), (1, 1, 1, 1), np.array([0.4, -0.1, 0.0])
    raw = make_tracker(
        "daqp", PAPER, TrackerSettings.of(steer_rate_linearisation=False, steer_rate_check=False)
    ).solve(v0, ref, br)
    sol = tracker.solve(v0, ref, br)
    assert sol.steer_corrected and 0.0 < sol.steer_scale < 1.0
    assert np.allclose(sol.horizon, v0 + sol.steer_scale * (raw.horizon - v0))
    assert _first_step_ratio(v0, sol.command, br) <= 1.0 + 1e-9
    piece = smooth_set(PAPER, br)[sol.piece_index]
    assert piece.contains(sol.horizon, margin=-1e-6).all()
    step = PAPER.max_body_accel * tracker.problem.dt_s
    assert np.all(np.abs(np.diff(np.vstack([v0, sol.horizon]), axis=0)) <= step + 1e-6)
    assert sol.cost == pytest.approx(tracker.layout.cost(v0, np.tile(ref, (10, 1)), sol.horizon))
    assert sol.cost > raw.cost  # the price of the slower step


def _record(case: str, **measured: float) -> dict:
    """A ``run_cases`` record of one case with the given p50 / p99 / ratio."""
    from mpc4wis.bench import BENCH_CASES, _summary

    rounds = [
        {
            "ms": np.full(10, measured["p50"]),
            "cpu_ms": np.full(10, measured["p50"]),
            "solver_ms": np.full(10, measured["p50"] / measured["ratio"]),
            "pieces": np.ones(10),
            "fallbacks": 0,
            "truncated": 0,
        }
    ]
    return _summary(BENCH_CASES[case], rounds, None)


def test_bench_targets_of_the_real_time_backend():
    from mpc4wis.bench import BENCH_CASES

    n10 = {t.stat: t.limit for t in BENCH_CASES["daqp-closed-loop-N10"].targets}
    assert n10 == {"p50": 0.15, "p99": 0.5, "solver_ratio": 2.0}
    n20 = {t.stat: t.limit for t in BENCH_CASES["daqp-closed-loop-N20"].targets}
    assert n20 == {"p99": 1.0, "solver_ratio": 2.0}
    assert BENCH_CASES["daqp-all-N10"].targets == ()  # informational
    assert BENCH_CASES["osqp-closed-loop-N10"].target_ms == 10.0  # fits the period


def test_bench_records_name_each_missed_target():
    from mpc4wis.bench import missed_targets

    good = _record("daqp-closed-loop-N10", p50=0.1, ratio=1.5)
    assert good["meets_target"] and missed_targets([good]) == []
    slow = _record("daqp-closed-loop-N10", p50=0.6, ratio=6.0)
    assert not slow["meets_target"]
    missed = missed_targets([slow])
    assert len(missed) == 3
    assert any("p50 <= 0.15 ms" in m and "0.6" in m for m in missed)
    assert any("tick <= 2x solver at p50" in m and "6" in m for m in missed)


@pytest.mark.parametrize(("ratio", "status"), [(1.5, 0), (6.0, 1)])
def test_bench_check_exits_non_zero_on_a_missed_target(monkeypatch, capsys, ratio, status):
    import mpc4wis.bench

    record = _record("daqp-closed-loop-N10", p50=0.1, ratio=ratio)
    monkeypatch.setattr(mpc4wis.bench, "run_cases", lambda *a, **k: [record])
    args = _bench_parser().parse_args(["bench", "--check", "--cases", "daqp-closed-loop-N10"])
    assert args.func(args) == status
    err = capsys.readouterr().err
    assert ("tick <= 2x solver at p50 missed" in err) == bool(status)
    args = _bench_parser().parse_args(["bench", "--cases", "daqp-closed-loop-N10"])
    assert args.func(args) == 0  # without --check a miss is reported, not an error


def test_bench_reports_solver_and_cpu_time(capsys):
    import json

    args = _bench_parser().parse_args(
        ["bench", "--json", "--ticks", "5", "--rounds", "1", "--cases", "daqp-track-N10"]
    )
    assert args.func(args) == 0
    (case,) = json.loads(capsys.readouterr().out)["cases"]
    assert 0 < case["solver_p50_ms"] < case["p50_ms"]
    assert case["cpu_p50_ms"] > 0 and case["solver_ratio_p50"] > 1.0
    assert {c["stat"] for c in case["targets"]} == {"p99"}


def test_bench_target_names_are_checked():
    from mpc4wis.bench import Target

    with pytest.raises(ConfigurationError, match="solver_ratio"):
        Target("p95", 1.0)


@pytest.mark.parametrize("snap", [True, False])
def test_an_inexact_solution_is_moved_into_its_piece(monkeypatch, snap):
    # OSQP's solutions meet the piece rows within its tolerance only: where the optimum
    # rides a steering limit, the raw command points a wheel a hair past it (and the
    # motion controller would switch that wheel's branch). Moved inside, it never does.
    monkeypatch.setattr(OsqpTracker, "exact_solutions", not snap)
    tracker = make_tracker("osqp", PAPER)
    rng = np.random.default_rng(0)
    br = (1, 1, 1, 1)
    outside = 0
    for i in range(120):
        ref = rng.uniform(-1.0, 1.0, 3) * VMAX
        v0 = np.zeros(3) if i % 2 == 0 else rng.uniform(-0.3, 0.3, 3) * VMAX
        tracker.reset()
        sol = tracker.solve(v0, ref, br)
        piece = smooth_set(PAPER, br)[sol.piece_index]
        if sol.fallback or piece.margin_of(v0) < 0.0:
            continue  # (a step from outside the piece is shortened toward it)
        worst = min(piece.margin_of(sol.command), piece.margin_of(sol.horizon).min())
        outside += worst < 0.0
    assert (outside == 0) if snap else (outside >= 20)  # (27 of 97 on this draw)
