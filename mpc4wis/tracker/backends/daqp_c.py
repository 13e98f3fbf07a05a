"""DAQP's C entry point, called through ctypes on buffers that live as long as the tracker.

``daqp.solve`` converts its six arrays to memoryviews, allocates the solution and the
multipliers and builds a result dict on every call: on the tracker's QPs, whose own
solve takes 10-40 µs, that wrapper costs about as much again. DAQP's Python extension
module also exports its C functions (``daqp_quadprog``, ``daqp_default_settings``), so
:class:`CDaqp` binds one problem to fixed buffers once and each solve is one C call.

The structures mirror DAQP's C headers (``DAQPProblem``, ``DAQPSettings``,
``DAQPResult``) of the versions in :data:`KNOWN_VERSIONS`; for any other version, or when
the extension does not export the functions, or when a first test solve disagrees with
``daqp.solve``, :func:`c_daqp_available` says no and the backend keeps the Python call.
"""

from __future__ import annotations

import ctypes
import functools
import importlib.metadata
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mpc4wis.geometry import FloatArray

__all__ = ["KNOWN_VERSIONS", "CDaqp", "c_daqp_available"]

#: DAQP releases whose C structures the classes below mirror (major.minor).
KNOWN_VERSIONS: tuple[str, ...] = ("0.11",)

_double_p = ctypes.POINTER(ctypes.c_double)
_int_p = ctypes.POINTER(ctypes.c_int)


class _Problem(ctypes.Structure):
    _fields_ = [
        ("n", ctypes.c_int),
        ("m", ctypes.c_int),
        ("ms", ctypes.c_int),
        ("H", _double_p),
        ("f", _double_p),
        ("A", _double_p),
        ("bupper", _double_p),
        ("blower", _double_p),
        ("sense", _int_p),
        ("break_points", _int_p),
        ("nh", ctypes.c_int),
        ("problem_type", ctypes.c_int),
    ]


class _Settings(ctypes.Structure):
    _fields_ = [
        ("primal_tol", ctypes.c_double),
        ("dual_tol", ctypes.c_double),
        ("zero_tol", ctypes.c_double),
        ("pivot_tol", ctypes.c_double),
        ("progress_tol", ctypes.c_double),
        ("cycle_tol", ctypes.c_int),
        ("iter_limit", ctypes.c_int),
        ("fval_bound", ctypes.c_double),
        ("eps_prox", ctypes.c_double),
        ("eta_prox", ctypes.c_double),
        ("rho_soft", ctypes.c_double),
        ("rel_subopt", ctypes.c_double),
        ("abs_subopt", ctypes.c_double),
        ("sing_tol", ctypes.c_double),
        ("refactor_tol", ctypes.c_double),
        ("time_limit", ctypes.c_double),
        ("w_soft", ctypes.c_double),
        ("eq_reduction", ctypes.c_int),
        ("presolve", ctypes.c_int),
    ]


class _Result(ctypes.Structure):
    _fields_ = [
        ("x", _double_p),
        ("lam", _double_p),
        ("fval", ctypes.c_double),
        ("soft_slack", ctypes.c_double),
        ("exitflag", ctypes.c_int),
        ("iter", ctypes.c_int),
        ("nodes", ctypes.c_int),
        ("solve_time", ctypes.c_double),
        ("setup_time", ctypes.c_double),
    ]


def _library() -> ctypes.CDLL | None:
    """Return DAQP's extension module as a C library when its version is known, else None."""
    try:
        import daqp

        version = importlib.metadata.version("daqp")
    except (ImportError, importlib.metadata.PackageNotFoundError):
        return None
    if ".".join(version.split(".")[:2]) not in KNOWN_VERSIONS:
        return None
    try:
        lib = ctypes.CDLL(daqp.__file__)
        quadprog, defaults = lib.daqp_quadprog, lib.daqp_default_settings
    except (OSError, AttributeError):
        return None
    quadprog.argtypes = [ctypes.POINTER(_Result), ctypes.POINTER(_Problem)]
    quadprog.argtypes.append(ctypes.POINTER(_Settings))
    quadprog.restype = None
    defaults.argtypes = [ctypes.POINTER(_Settings)]
    defaults.restype = None
    return lib


def _pointer(arr: np.ndarray, kind: type) -> ctypes._Pointer:  # type: ignore[type-arg]
    return arr.ctypes.data_as(ctypes.POINTER(kind))


class CDaqp:
    """One least-distance problem of fixed size on buffers, solved by DAQP's C function.

    Parameters
    ----------
    m_rows
        (m, n) C-contiguous buffer of the constraint rows, written by the caller before
        each :meth:`solve` (the Hessian is the identity, the linear term zero).
    upper, lower
        (m,) buffers of the rows' bounds (``±1e30``: absent).
    iter_limit
        DAQP's iteration limit.

    Raises
    ------
    RuntimeError
        When DAQP's C functions are not available (check :func:`c_daqp_available`).
    """

    def __init__(
        self, m_rows: FloatArray, upper: FloatArray, lower: FloatArray, iter_limit: int
    ) -> None:
        lib = _library()
        if lib is None:
            raise RuntimeError("DAQP's C functions are not available in this daqp install")
        m, n = m_rows.shape
        for name, arr, shape in (("m_rows", m_rows, (m, n)), ("upper", upper, (m,))):
            if arr.shape != shape or arr.dtype != np.float64 or not arr.flags.c_contiguous:
                raise ValueError(f"{name}: expected a C-contiguous float64 array of {shape}")
        if lower.shape != (m,) or lower.dtype != np.float64 or not lower.flags.c_contiguous:
            raise ValueError(f"lower: expected a C-contiguous float64 array of ({m},)")
        # the buffers must outlive the structures that point into them
        self._keep = (m_rows, upper, lower)
        self._eye, self._zero = np.eye(n), np.zeros(n)
        self._sense = np.zeros(m, dtype=np.intc)
        self.x, self.lam = np.zeros(n), np.zeros(m)
        self._problem = _Problem(
            n,
            m,
            0,
            _pointer(self._eye, ctypes.c_double),
            _pointer(self._zero, ctypes.c_double),
            _pointer(m_rows, ctypes.c_double),
            _pointer(upper, ctypes.c_double),
            _pointer(lower, ctypes.c_double),
            _pointer(self._sense, ctypes.c_int),
            None,
            0,
            0,
        )
        self._settings = _Settings()
        lib.daqp_default_settings(ctypes.byref(self._settings))
        self._settings.iter_limit = int(iter_limit)
        self._result = _Result(
            _pointer(self.x, ctypes.c_double), _pointer(self.lam, ctypes.c_double)
        )
        self._lib = lib
        self._call = functools.partial(
            lib.daqp_quadprog,
            ctypes.byref(self._result),
            ctypes.byref(self._problem),
            ctypes.byref(self._settings),
        )

    def compiled_call(self) -> tuple[NDArray[Any], ...]:
        """Return what compiled code needs to call DAQP's C function on this problem.

        ``(structs, res_f, res_i, slots, x, lam, set_f)``: the addresses of the result,
        problem and settings structures and of ``daqp_quadprog(result, problem,
        settings)`` (uint64), float64 and int32 views of the result structure, the
        indices of its exit flag, solve time and set-up time in them and of the time
        limit in ``set_f``, the solution and multiplier buffers, and a float64 view of
        the settings structure (see :func:`mpc4wis.tracker.fused.daqp_tick`). The time
        limit is set to none here. The addresses hold while this object lives.
        """
        self._settings.time_limit = 0.0
        function = ctypes.cast(self._lib.daqp_quadprog, ctypes.c_void_p).value
        structs = np.array(
            [ctypes.addressof(s) for s in (self._result, self._problem, self._settings)]
            + [function],
            dtype=np.uint64,
        )
        raw = np.frombuffer(memoryview(self._result).cast("B"), dtype=np.uint8)  # a view
        res_f, res_i = raw.view(np.float64), raw.view(np.int32)
        slots = np.array(
            [
                _Result.exitflag.offset // 4,
                _Result.solve_time.offset // 8,
                _Result.setup_time.offset // 8,
                _Settings.time_limit.offset // 8,
            ],
            dtype=np.int64,
        )
        settings = np.frombuffer(memoryview(self._settings).cast("B"), dtype=np.uint8)
        set_f = settings[: settings.size // 8 * 8].view(np.float64)
        return structs, res_f, res_i, slots, self.x, self.lam, set_f

    def solve(self, time_limit_s: float = 0.0) -> tuple[int, float]:
        """Solve the problem in the buffers; return DAQP's exit flag and its own time [s].

        The solution and the multipliers are in :attr:`x` and :attr:`lam` (overwritten by
        the next solve). ``time_limit_s`` 0 means none.
        """
        self._settings.time_limit = time_limit_s
        self._call()
        res = self._result
        return int(res.exitflag), float(res.setup_time + res.solve_time)


@functools.cache
def c_daqp_available() -> bool:
    """Return True when :class:`CDaqp` works here: it agrees with ``daqp.solve`` on a test."""
    if _library() is None:
        return False
    import daqp

    rows = np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    upper = np.array([1e30, -1.0, 1e30])
    lower = np.array([0.5, -1e30, -1e30])
    solver = CDaqp(rows.copy(), upper.copy(), lower.copy(), 1000)
    flag, _ = solver.solve()
    x, _, ref_flag, info = daqp.solve(np.eye(2), np.zeros(2), rows, upper, lower)
    return bool(
        flag == ref_flag
        and np.allclose(solver.x, x, atol=1e-12)
        and np.allclose(solver.lam, info["lam"], atol=1e-12)
    )
