import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from mpc4wis.errors import ConfigurationError
from mpc4wis.model import Robot
from mpc4wis.mpc import CasadiOptions, CasadiTracker, TrackerSettings
from mpc4wis.planning.registry import planner_params
from mpc4wis.tracker.backends import casadi_nlp
from mpc4wis.tracker.backends.casadi_nlp import (
    CACHE_ENV,
    cache_dir,
    find_compiler,
    problem_key,
    structure,
)
from mpc4wis.tracker.exact import exact_rows

PAPER = Robot.paper()
#: A short horizon: its C compiles in about a second.
SHORT = TrackerSettings.of(horizon=3)
#: A start whose reference asks the wheels to turn by up to 140 deg.
V0 = np.array([0.3, 0.0, 0.0])
REF = np.array([0.0, 0.3, 0.8])
FORWARD = (1, 1, 1, 1)


def nlp(settings=SHORT, **options):
    return CasadiTracker(PAPER, settings, CasadiOptions(method="nlp", **options))


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    folder = tmp_path / "cache"
    monkeypatch.setenv(CACHE_ENV, str(folder))
    return folder


def test_the_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "mine"))
    assert cache_dir() == tmp_path / "mine"
    monkeypatch.delenv(CACHE_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "mpc4wis"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path))
    assert cache_dir() == tmp_path / ".cache" / "mpc4wis"


def test_the_library_is_compiled_once_then_loaded(cache, capsys, monkeypatch):
    first = nlp()
    assert "compiled the exact tracker NLP (ipopt)" in capsys.readouterr().err
    libraries = list(cache.glob("*.so"))
    assert len(libraries) == 1
    stamp = libraries[0].stat().st_mtime_ns
    assert not list(cache.glob(".build-*"))  # no build folder left behind

    def no_compiler(*args, **kwargs):
        raise AssertionError("the cached library should have been loaded")

    monkeypatch.setattr(subprocess, "run", no_compiler)
    monkeypatch.setattr(casadi_nlp, "build_exact_nlp", no_compiler)  # no expression built
    again = nlp()
    assert capsys.readouterr().err == ""
    assert [p.stat().st_mtime_ns for p in cache.glob("*.so")] == [stamp]
    a = first.solve(V0, REF, FORWARD)
    b = again.solve(V0, REF, FORWARD)
    assert np.array_equal(a.horizon, b.horizon)


def test_each_problem_and_solver_has_its_own_library(cache):
    nlp()
    nlp(nlp_solver="sqpmethod")
    nlp(SHORT.replace(horizon=4))
    assert len(list(cache.glob("*.so"))) == 3
    assert len(list(cache.glob("tracker_nlp_sqpmethod_*.so"))) == 1


def test_the_key_covers_what_shapes_the_problem():
    a = CasadiTracker(PAPER, SHORT).layout
    b = CasadiTracker(PAPER, SHORT.replace(horizon=4)).layout
    c = CasadiTracker(PAPER, SHORT.replace(tracking_weight=(2.0, 1.0, 0.1))).layout
    slow = Robot.rectangular(max_steer_rate_rad_s=1.0)
    d = CasadiTracker(slow, SHORT).layout
    keys = {
        problem_key(PAPER, a, "ipopt", "gcc"),
        problem_key(PAPER, b, "ipopt", "gcc"),
        problem_key(PAPER, c, "ipopt", "gcc"),
        problem_key(slow, d, "ipopt", "gcc"),
        problem_key(PAPER, a, "sqpmethod", "gcc"),
        problem_key(PAPER, a, "ipopt", "clang"),
    }
    assert len(keys) == 6
    assert problem_key(PAPER, a, "ipopt", "gcc") == problem_key(
        PAPER, CasadiTracker(PAPER, SHORT).layout, "ipopt", "gcc"
    )


@pytest.mark.parametrize("nlp_solver", ["ipopt", "sqpmethod"])
def test_compiled_and_uncompiled_agree(cache, nlp_solver):
    compiled = nlp(nlp_solver=nlp_solver).solve(V0, REF, FORWARD)
    plain = nlp(nlp_solver=nlp_solver, codegen=False).solve(V0, REF, FORWARD)
    assert not compiled.fallback and not plain.fallback
    assert compiled.status == plain.status
    assert np.allclose(compiled.horizon, plain.horizon, atol=1e-6)
    assert compiled.cost == pytest.approx(plain.cost, rel=1e-6, abs=1e-9)


def test_a_missing_compiler_is_a_clear_error(cache, monkeypatch):
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setattr(casadi_nlp.shutil, "which", lambda name: None)
    with pytest.raises(ConfigurationError, match=r"no C compiler.*codegen=False"):
        find_compiler()
    with pytest.raises(ConfigurationError, match="codegen=False"):
        nlp()
    assert not cache.exists() or not list(cache.glob("*.so"))
    sol = nlp(codegen=False).solve(V0, REF, FORWARD)  # no compiler needed
    assert not sol.fallback


def test_a_failing_compiler_is_reported(cache, monkeypatch):
    monkeypatch.setenv("CC", "false")  # exits 1
    with pytest.raises(ConfigurationError, match=r"failed \(1\).*codegen=False"):
        nlp()
    assert not list(cache.glob("*.so"))


def test_the_exact_solution_keeps_the_exact_rows_the_linearised_one_breaks():
    settings = TrackerSettings()
    dt = settings.problem.dt_s
    qp = CasadiTracker(PAPER, settings).solve(V0, REF, FORWARD)
    exact = CasadiTracker(PAPER, settings, CasadiOptions(method="nlp", codegen=False)).solve(
        V0, REF, FORWARD
    )
    assert not qp.fallback and not exact.fallback
    assert np.max(exact_rows(PAPER, dt, V0, qp.horizon)) > 1e-3  # the QP turns too fast
    assert np.max(exact_rows(PAPER, dt, V0, exact.horizon)) <= 1e-7
    assert exact.cost >= qp.cost - 1e-9  # the exact rows cut the QP's optimum off


def test_an_exact_qp_solution_needs_no_nlp():
    tracker = nlp(codegen=False)
    conic = CasadiTracker(PAPER, SHORT.replace(steer_passes=1))
    straight = np.array([0.35, 0.02, 0.0])  # hardly a turn: no steering row binds
    sol = tracker.solve(V0, straight, FORWARD)
    assert tracker.nlp_skipped >= 1 and tracker.nlp_solves == 0
    assert np.array_equal(sol.horizon, conic.solve(V0, straight, FORWARD).horizon)
    turning = tracker.solve(V0, REF, FORWARD, update_state=False)
    assert tracker.nlp_solves >= 1  # the QP breaks the exact rows there
    assert np.max(exact_rows(PAPER, 0.05, V0, turning.horizon)) <= 1e-7


def test_a_failed_nlp_leaves_the_qp_solution(cache):
    conic = CasadiTracker(PAPER, SHORT.replace(steer_passes=1))
    tracker = nlp(codegen=False, nlp_max_iter=1)
    sol = tracker.solve(V0, REF, FORWARD)
    assert tracker.nlp_failures >= 1
    assert "nlp" in sol.status and not sol.fallback
    expected = conic.solve(V0, REF, FORWARD)
    assert np.allclose(sol.horizon, expected.horizon, atol=1e-9)


def test_the_row_counts_of_the_nlp():
    tracker = CasadiTracker(PAPER, SHORT)
    shape = structure(PAPER, tracker.layout)
    assert shape.n_linear == tracker.layout.blocks["steer"].start
    assert shape.n_exact == 2 * 3 * PAPER.n_wheels


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("nlp_solver", "snopt", r"nlp_solver: unknown nlpsol plugin 'snopt'.*ipopt"),
        ("qp_solver", "gurobi", r"qp_solver: unknown conic plugin 'gurobi'.*qrqp"),
        ("codegen", "yes", "codegen: expected True or False"),
        ("nlp_tol", 0.0, "nlp_tol"),
        ("nlp_max_iter", 0, "nlp_max_iter: must be an integer >= 1"),
        ("method", "exact", r"method: unknown method 'exact'.*nlp"),
    ],
)
def test_options_are_checked(field, value, message):
    with pytest.raises(ConfigurationError, match=message):
        CasadiOptions(**{field: value})


def test_the_registry_runs_the_exact_problem():
    solver = planner_params("mpc-casadi").planner.solver
    assert isinstance(solver, CasadiOptions)
    assert solver.method == "nlp" and solver.nlp_solver == "ipopt" and solver.codegen
    assert CasadiOptions().method == "conic"  # the QP stays reachable, for parity


def test_the_cache_folder_is_made_when_missing(tmp_path, monkeypatch):
    nested = tmp_path / "a" / "b"
    monkeypatch.setenv(CACHE_ENV, str(nested))
    nlp()
    assert nested.is_dir() and list(nested.glob("*.so"))
    assert os.access(nested, os.W_OK)
