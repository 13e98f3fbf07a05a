"""The tracker's exact NLP on CasADi: built once, compiled to C once, cached, then loaded.

:func:`build_exact_nlp` writes the problem of one piece with the steering-rate limit exact
(:mod:`mpc4wis.tracker.exact`): the QP's cost and linear rows (accel, velocity box, wheel
polygon, piece of the smooth set; their values are parameters, as in the QP) and, in place
of the linearised steering block, the two exact rows per wheel and step.

:func:`exact_nlp_solver` returns it as an ``nlpsol`` (IPOPT, or ``sqpmethod`` with a
``conic`` plugin for its QPs). With code generation, the functions the solver evaluates
(cost, rows, their derivatives and the Hessian of the Lagrangian) are generated as C by
``generate_dependencies``, compiled once with the system C compiler into a shared library
and kept in a per-user cache (:func:`cache_dir`), keyed by a hash of everything that shapes
them (:func:`problem_key`); a later construction loads the library without building any
expression. Without it the expressions are evaluated by CasADi's virtual machine.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mpc4wis.errors import ConfigurationError
from mpc4wis.model import Robot
from mpc4wis.tracker import exact
from mpc4wis.tracker.problem import QpLayout

__all__ = [
    "CACHE_ENV",
    "COMPILER_FLAGS",
    "NLP_SOLVERS",
    "ExactNlp",
    "build_exact_nlp",
    "cache_dir",
    "compiled_library",
    "exact_nlp_solver",
    "find_compiler",
    "problem_key",
    "structure",
]

#: The environment variable that overrides the cache folder.
CACHE_ENV = "MPC4WIS_CACHE_DIR"
#: The ``nlpsol`` plugins of the exact problem.
NLP_SOLVERS: tuple[str, ...] = ("ipopt", "sqpmethod")
#: Flags of the compiler call. Measured on the paper robot at N = 10 (gcc 12, a shared
#: two-core machine): -O1 and -O2 compile in about 11 s, -O0 in 2 s; IPOPT's solves took
#: the same time with any of them and uncompiled, within the noise (its own work
#: dominates a solve of this size).
COMPILER_FLAGS: tuple[str, ...] = ("-O1", "-fPIC", "-shared")
_FORMAT = 1  # bump when the generated functions change meaning
_SOURCES = (Path(__file__), Path(exact.__file__))


@dataclass(frozen=True)
class ExactNlp:
    """The structure of the exact NLP of one layout.

    Attributes
    ----------
    n_linear
        Rows of the QP kept as linear rows (all blocks before the steering block).
    n_exact
        Exact steering rows (two per wheel and step), bounded above by 0.
    """

    n_linear: int
    n_exact: int


def structure(robot: Robot, layout: QpLayout) -> ExactNlp:
    """Return the row counts of the exact NLP of ``layout``."""
    blocks = layout.blocks
    n_linear = blocks["steer"].start if "steer" in blocks else layout.n_rows
    return ExactNlp(n_linear, 2 * layout.problem.horizon * robot.n_wheels)


def build_exact_nlp(robot: Robot, layout: QpLayout) -> dict[str, Any]:
    """Return the exact NLP of one piece as CasADi's ``{"x", "p", "f", "g"}`` (SX).

    ``x`` is the horizon ``[v_1; ...; v_N]`` (3N); ``p = [v_0; q; A values]`` (the start
    velocity, the QP's linear cost term and the values of A in its CSC order); ``f`` the
    QP's cost ``1/2 x^T P x + q^T x``; ``g`` the rows ``A x`` of every block before the
    steering block, then the exact rows (:func:`mpc4wis.tracker.exact.exact_rows` order:
    step, wheel, sign), each ``<= 0``.
    """
    import casadi as ca

    problem = layout.problem
    n_h, n_w = problem.horizon, robot.n_wheels
    shape = structure(robot, layout)
    x = ca.SX.sym("x", layout.n_vars)
    v0 = ca.SX.sym("v0", 3)
    q = ca.SX.sym("q", layout.n_vars)
    a_data = ca.SX.sym("a", layout.nnz)
    sparsity = ca.Sparsity(
        layout.n_rows, layout.n_vars, layout.indptr.tolist(), layout.indices.tolist()
    )
    a_mat = ca.SX(sparsity, a_data)
    hess = layout.hessian
    p_mat = ca.DM(
        ca.Sparsity(hess.shape[0], hess.shape[1], hess.indptr.tolist(), hess.indices.tolist()),
        hess.data,
    )
    cost = 0.5 * ca.dot(x, ca.mtimes(p_mat, x)) + ca.dot(q, x)
    rows = [ca.mtimes(a_mat, x)[: shape.n_linear]]
    m = robot.contact_matrix
    slope = exact.tan_step(robot, problem.dt_s)
    prev = v0
    for k in range(n_h):
        now = x[3 * k : 3 * k + 3]
        for i in range(n_w):
            mi = ca.DM(m[i])
            u, w = ca.mtimes(mi, prev), ca.mtimes(mi, now)
            rows.extend(exact.exact_steer_rows(u[0], u[1], w[0], w[1], slope))
        prev = now
    return {"x": x, "p": ca.vertcat(v0, q, a_data), "f": cost, "g": ca.vertcat(*rows)}


def cache_dir() -> Path:
    """Return the folder of compiled problems: ``$MPC4WIS_CACHE_DIR``, else the user cache.

    The user cache is ``$XDG_CACHE_HOME/mpc4wis``, else ``~/.cache/mpc4wis``.
    """
    override = os.environ.get(CACHE_ENV)
    if override:
        return Path(override).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "mpc4wis"


def find_compiler() -> str:
    """Return the C compiler: ``$CC``, else ``gcc``, ``cc`` or ``clang`` on the PATH.

    Raises
    ------
    ConfigurationError
        When none is found.
    """
    candidates = [os.environ.get("CC", ""), "gcc", "cc", "clang"]
    for name in candidates:
        if name:
            found = shutil.which(name)
            if found:
                return found
    raise ConfigurationError(
        "codegen: no C compiler found (tried $CC, gcc, cc, clang) to compile the exact "
        "tracker NLP; install one, set CC, or pass CasadiOptions(codegen=False) to "
        "evaluate it uncompiled (slower)"
    )


def problem_key(robot: Robot, layout: QpLayout, plugin: str, compiler: str) -> str:
    """Return the hash that names the compiled library of a problem (hex SHA-256).

    It covers everything the generated C depends on: the contact matrix and the steering
    limit of the robot, the horizon, step and weights (through P), the rows and their
    sparsity, the ``nlpsol`` plugin (it picks the functions generated), the CasADi
    version, the compiler and its flags, and the source of the code that builds the NLP.
    """
    import casadi as ca

    hess = layout.hessian
    h = hashlib.sha256()
    meta = {
        "format": _FORMAT,
        "casadi": str(getattr(ca, "__version__", "")),
        "plugin": plugin,
        "compiler": compiler,
        "flags": COMPILER_FLAGS,
        "slope": exact.tan_step(robot, layout.problem.dt_s),
        "shape": [layout.n_vars, layout.n_rows, layout.nnz, structure(robot, layout).n_linear],
    }
    h.update(json.dumps(meta, sort_keys=True).encode())
    for array in (
        robot.contact_matrix,
        hess.data,
        hess.indices,
        hess.indptr,
        layout.indptr,
        layout.indices,
    ):
        h.update(np.ascontiguousarray(array).tobytes())
    for source in _SOURCES:
        h.update(source.read_bytes())
    return h.hexdigest()


def _solver_options(plugin: str, options: Any) -> dict[str, Any]:
    """Return the ``nlpsol`` options of ``plugin`` from :class:`CasadiOptions`."""
    common: dict[str, Any] = {"print_time": False, "error_on_fail": False}
    tol = options.nlp_tol
    if plugin == "ipopt":
        return {
            **common,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.tol": tol,
            "ipopt.max_iter": options.nlp_max_iter,
            # (the adaptive barrier strategy took a quarter fewer iterations on 15
            # tracker NLPs, but in closed loop its figure-8 p99 ticks were 0.34-0.35 s
            # against the monotone one's 0.05 s, and it failed on 2 maze NLPs)
        }
    qp_options: dict[str, Any] = {"error_on_fail": False}
    if options.qp_solver == "qrqp":
        qp_options.update(print_iter=False, print_header=False, print_info=False)
    elif options.qp_solver == "osqp":
        qp_options["osqp"] = {"verbose": False}
    elif options.qp_solver == "qpoases":
        qp_options["printLevel"] = "none"
    return {
        **common,
        # an exact Hessian of the Lagrangian is indefinite (so are the exact rows): the
        # convex QP plugins need a positive definite one
        "hessian_approximation": "limited-memory",
        "qpsol": options.qp_solver,
        "qpsol_options": qp_options,
        "print_header": False,
        "print_iteration": False,
        "print_status": False,
        "tol_pr": tol,
        "tol_du": tol,
        "max_iter": options.nlp_max_iter,
    }


def compiled_library(
    robot: Robot, layout: QpLayout, plugin: str, solver_options: dict[str, Any] | None = None
) -> tuple[Path, bool]:
    """Return the compiled library of a problem and whether this call compiled it.

    A library in the cache is reused; otherwise its C code is generated and compiled into
    the cache (written under a temporary name and moved into place, so that processes
    sharing the cache never load a half-written file). The compile time is reported on
    stderr. ``solver_options`` are the ``nlpsol`` options of the solver the functions are
    generated from (only their choice of functions matters, e.g. the exact Hessian).

    Raises
    ------
    ConfigurationError
        When no C compiler is found, the cache folder cannot be written, or the compiler
        fails.
    """
    import casadi as ca

    compiler = find_compiler()
    key = problem_key(robot, layout, plugin, Path(compiler).name)
    folder = cache_dir()
    name = f"tracker_nlp_{plugin}_{key[:24]}"
    library = folder / f"{name}.so"
    if library.exists():
        return library, False
    start = time.perf_counter()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigurationError(
            f"codegen: cannot create the cache folder {folder} ({exc}); set {CACHE_ENV} to a "
            "writable folder or pass CasadiOptions(codegen=False)"
        ) from exc
    opts = {"print_time": False} if solver_options is None else solver_options
    solver = ca.nlpsol(name, plugin, build_exact_nlp(robot, layout), opts)
    with tempfile.TemporaryDirectory(dir=folder, prefix=".build-") as tmp:
        # the functions the solver evaluates (generate_dependencies, but into a folder)
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        gen.add(solver.oracle())
        for function in solver.get_function():
            gen.add(solver.get_function(function))
        source = Path(gen.generate(str(tmp) + os.sep))
        target = Path(tmp) / f"{name}.so"
        cmd = [compiler, *COMPILER_FLAGS, str(source), "-o", str(target), "-lm"]
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            raise ConfigurationError(
                f"codegen: {' '.join(cmd)} failed ({done.returncode}): "
                f"{done.stderr.strip()[:500]}; pass CasadiOptions(codegen=False) to evaluate "
                "the NLP uncompiled"
            )
        os.replace(target, library)
    print(
        f"mpc4wis: compiled the exact tracker NLP ({plugin}) in "
        f"{time.perf_counter() - start:.1f} s into {library}",
        file=sys.stderr,
    )
    return library, True


def exact_nlp_solver(robot: Robot, layout: QpLayout, options: Any) -> Any:
    """Return the exact NLP's ``nlpsol`` (a ``casadi.Function``) for :class:`CasadiOptions`.

    ``options.nlp_solver`` picks the plugin; with ``options.codegen`` the functions it
    evaluates come from the compiled library (:func:`compiled_library`), otherwise from
    the expressions.
    """
    import casadi as ca

    plugin = options.nlp_solver
    opts = _solver_options(plugin, options)
    if options.codegen:
        library, _ = compiled_library(robot, layout, plugin, opts)
        return ca.nlpsol("mpc4wis_tracker_nlp", plugin, str(library), opts)
    return ca.nlpsol("mpc4wis_tracker_nlp", plugin, build_exact_nlp(robot, layout), opts)
