"""Where the navigator plans: in the control step, in a thread, or in a process of its own.

The navigation stack hands every due :class:`~mpc4wis.navigator.PlanRequest` to a planning
executor and takes the newest :class:`~mpc4wis.navigator.Plan` it has::

    control step ──submit(request)──► executor ──► Navigator.plan ──► Plan
         ▲                                                              │
         └──────────────────────────── poll() ◄─────────────────────────┘

* :class:`InlinePlanning` plans inside ``submit`` (the simulator: a step waits for its
  plan, so a run is the same bit for bit whatever the machine's speed);
* :class:`ThreadPlanning` plans in a thread of this process (shares the GIL with the
  control loop: a planner's Python code can hold the loop up for the interpreter's switch
  interval);
* :class:`ProcessPlanning` plans in a process of its own (a pipe in between; the loop's
  process keeps its GIL), built from a picklable :class:`~mpc4wis.navigator.NavigatorSpec`.

In the thread and the process a request that arrives while the planner is busy replaces
the one still waiting (the newest pose wins), and an exception in the planner comes back
as a plan with :attr:`~mpc4wis.navigator.Plan.error` set instead of raising into the loop.
A planning process never outlives the process that started it.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing as mp
import os
import select
import signal
import threading
import time
import traceback
from multiprocessing.connection import Connection
from typing import Any, Protocol

import numpy as np

from mpc4wis.errors import ConfigurationError, SolverError
from mpc4wis.navigator import (
    FilterNavigator,
    FilterSpec,
    Navigator,
    NavigatorSpec,
    NavigatorSummary,
    Plan,
    PlanRequest,
    StackStats,
)

__all__ = [
    "EXECUTORS",
    "InlinePlanning",
    "PlanningExecutor",
    "ProcessPlanning",
    "ThreadPlanning",
    "make_executor",
]

#: The executors by name.
EXECUTORS = ("inline", "thread", "process")
#: How long a planning process may take to import, build and prepare its planner [s].
START_TIMEOUT_S = 120.0
#: How often a planning process checks that its parent still runs [s].
_PARENT_POLL_S = 0.2
#: The planner's niceness beside the loop: on a busy host the CPU goes to the 100 Hz loop
#: (and the drives) first; a late plan only slows the robot, late feedback stops it.
PLANNER_NICENESS = 10


def _lower_priority() -> None:
    """Make the calling thread (Linux: only it; elsewhere the process) yield the CPU."""
    with contextlib.suppress(OSError, AttributeError):
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), PLANNER_NICENESS)
    # SCHED_BATCH (Linux, no privilege needed): a planner woken by the loop's request does
    # not preempt the loop, which would otherwise lose its core in the middle of a cycle
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))


class PlanningExecutor(Protocol):
    """Runs a navigator's planning cycles somewhere."""

    name: str

    def start(self, warm_up: PlanRequest | None = None) -> None:
        """Build and prepare the navigator (blocks until it can plan).

        ``warm_up`` is a request planned once and forgotten (first-call costs), or None.
        """
        ...

    def reset(self) -> None:
        """Start the mission again."""
        ...

    def submit(self, request: PlanRequest) -> None:
        """Ask for a plan (never blocks for the planning in the thread and process)."""
        ...

    def poll(self) -> Plan | None:
        """Return the newest plan that arrived since the last poll, or None."""
        ...

    def summary(self) -> NavigatorSummary:
        """Return the navigator's statistics so far (final after :meth:`close`)."""
        ...

    def close(self) -> None:
        """Stop planning (idempotent)."""
        ...


def _error_plan(request: PlanRequest, exc: BaseException, elapsed_s: float) -> Plan:
    return Plan(
        request.t_s,
        np.full(3, np.nan),
        None,
        -1,
        planner_time_s=elapsed_s,
        error=f"{type(exc).__name__}: {exc}",
    )


def _plan_safely(navigator: Navigator | FilterNavigator, request: PlanRequest) -> Plan:
    """Plan, turning an exception into a plan that carries it."""
    t0 = time.perf_counter()
    try:
        return navigator.plan(request)
    except Exception as exc:  # the loop decides what a crashed planner means
        return _error_plan(request, exc, time.perf_counter() - t0)


def _warm_up(navigator: Navigator | FilterNavigator, request: PlanRequest | None) -> None:
    """Plan once from ``request`` and forget it (first-call costs before the drives arm)."""
    if request is None:
        return
    with contextlib.suppress(SolverError, ValueError, ConfigurationError):
        navigator.plan(request)
    navigator.reset()


# ---------------------------------------------------------------------------------------
class InlinePlanning:
    """Plan inside :meth:`submit` (the simulator's executor).

    Parameters
    ----------
    navigator
        The navigator.
    """

    name = "inline"

    def __init__(self, navigator: Navigator | FilterNavigator) -> None:
        self.navigator = navigator
        self._plan: Plan | None = None

    def start(self, warm_up: PlanRequest | None = None) -> None:
        """Nothing to start: the navigator plans in the caller's step (no warm-up)."""

    def reset(self) -> None:
        """Start the mission again."""
        self.navigator.reset()
        self._plan = None

    def submit(self, request: PlanRequest) -> None:
        """Plan now (exceptions propagate to the caller)."""
        self._plan = self.navigator.plan(request)

    def poll(self) -> Plan | None:
        """Return the plan of the last :meth:`submit`, once."""
        plan, self._plan = self._plan, None
        return plan

    def summary(self) -> NavigatorSummary:
        """Return the navigator's statistics."""
        return self.navigator.summary()

    def close(self) -> None:
        """Nothing to stop."""


# ---------------------------------------------------------------------------------------
class ThreadPlanning:
    """Plan in a daemon thread of this process.

    Parameters
    ----------
    navigator
        The navigator (used only by the planning thread once started).
    """

    name = "thread"

    def __init__(self, navigator: Navigator | FilterNavigator) -> None:
        self.navigator = navigator
        self._cond = threading.Condition()
        self._pending: PlanRequest | None = None
        self._reset = False
        self._plan: Plan | None = None
        self._stop = False
        self._thread: threading.Thread | None = None

    def start(self, warm_up: PlanRequest | None = None) -> None:
        """Warm the planner up and start the thread."""
        if self._thread is not None:
            return
        _warm_up(self.navigator, warm_up)
        self._thread = threading.Thread(target=self._run, name="mpc4wis-planner", daemon=True)
        self._thread.start()

    def reset(self) -> None:
        """Start the mission again (in the planning thread, before its next plan)."""
        with self._cond:
            self._pending, self._plan, self._reset = None, None, True
            self._cond.notify()
        if self._thread is None:
            self.navigator.reset()
            self._reset = False

    def submit(self, request: PlanRequest) -> None:
        """Queue ``request`` (replacing one still waiting)."""
        if self._thread is None:
            raise ConfigurationError("ThreadPlanning: call start() before submit()")
        with self._cond:
            self._pending = request
            self._cond.notify()

    def poll(self) -> Plan | None:
        """Return the newest plan, once."""
        with self._cond:
            plan, self._plan = self._plan, None
        return plan

    def summary(self) -> NavigatorSummary:
        """Return the navigator's statistics."""
        return self.navigator.summary()

    def close(self) -> None:
        """Stop the thread after its present plan."""
        with self._cond:
            self._stop = True
            self._cond.notify()
        if self._thread is not None:
            self._thread.join(timeout=10.0)

    def _run(self) -> None:
        _lower_priority()
        while True:
            with self._cond:
                while not (self._stop or self._reset or self._pending is not None):
                    self._cond.wait()
                if self._stop:
                    return
                reset, self._reset = self._reset, False
                request, self._pending = self._pending, None
            if reset:
                self.navigator.reset()
            if request is None:
                continue
            plan = _plan_safely(self.navigator, request)
            with self._cond:
                if not self._reset:  # a plan of the mission before a reset is dropped
                    self._plan = plan


# ---------------------------------------------------------------------------------------
def _die_with_parent(parent_pid: int) -> None:
    """Ask the kernel to end this process when its parent ends; poll as well."""
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    if os.getppid() != parent_pid:  # the parent died before the request was made
        os._exit(0)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(_PARENT_POLL_S)
        os._exit(0)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _serve(
    conn: Connection, spec: NavigatorSpec | FilterSpec, warm: PlanRequest | None, parent: int
) -> None:
    """Serve as the planning process: build, prepare, then plan the newest request."""
    _die_with_parent(parent)
    _lower_priority()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when planning stops
    try:
        navigator = spec.build()
        _warm_up(navigator, warm)
    except Exception as exc:
        conn.send(("failed", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))
        return
    conn.send(("ready", None))
    try:
        while True:
            messages = [conn.recv()]
            while conn.poll():
                messages.append(conn.recv())
            request: PlanRequest | None = None
            for kind, payload in messages:
                if kind == "close":
                    conn.send(("summary", navigator.summary()))
                    return
                if kind == "reset":
                    navigator.reset()
                    request = None
                elif kind == "summary":
                    conn.send(("summary", navigator.summary()))
                else:
                    request = payload  # the newest request wins
            if request is not None:
                conn.send(("plan", _plan_safely(navigator, request)))
    except (EOFError, BrokenPipeError, ConnectionResetError):
        return  # the parent has gone


class ProcessPlanning:
    """Plan in a process of its own (``spawn``: nothing of the loop's threads is copied).

    Parameters
    ----------
    spec
        The recipe of the navigator, built in the planning process.
    start_timeout_s
        How long :meth:`start` waits for the process to be ready in [s].
    """

    name = "process"

    def __init__(
        self,
        spec: NavigatorSpec | FilterSpec,
        start_timeout_s: float = START_TIMEOUT_S,
    ) -> None:
        if not isinstance(spec, NavigatorSpec | FilterSpec):
            raise ConfigurationError(
                f"spec: expected a NavigatorSpec or FilterSpec, got {type(spec)!r}"
            )
        self.spec = spec
        self._timeout_s = start_timeout_s
        self._conn: Connection | None = None
        self._poller: Any = None
        self._proc: Any = None
        self._summary: NavigatorSummary | None = None
        self.error: str | None = None

    @property
    def pid(self) -> int | None:
        """The planning process's pid once started."""
        return None if self._proc is None else int(self._proc.pid)

    def start(self, warm_up: PlanRequest | None = None) -> None:
        """Start the process and wait until its planner is built and warmed up."""
        if self._proc is not None:
            return
        ctx = mp.get_context("spawn")
        ours, theirs = ctx.Pipe(duplex=True)
        proc = ctx.Process(
            target=_serve,
            args=(theirs, self.spec, warm_up, os.getpid()),
            name="mpc4wis-planner",
            daemon=True,
        )
        proc.start()
        theirs.close()
        self._conn, self._proc = ours, proc
        if hasattr(select, "poll"):
            # Connection.poll builds a selector on every call (about 30 us, several times
            # that in a cold 100 Hz cycle); one poll object on the pipe's end costs ~1 us
            self._poller = select.poll()
            self._poller.register(ours.fileno(), select.POLLIN)
        if not ours.poll(self._timeout_s):
            self.close()
            raise SolverError(
                f"planning process: not ready after {self._timeout_s:g} s (building and "
                "preparing the planner)"
            )
        kind, payload = ours.recv()
        if kind != "ready":
            self.close()
            raise ConfigurationError(f"planning process: could not build the planner: {payload}")

    def reset(self) -> None:
        """Start the mission again (plans of the old mission still in the pipe are dropped)."""
        if self._conn is None:
            return  # not started: the process builds a fresh navigator
        self._send(("reset", None))
        self._drain()

    def submit(self, request: PlanRequest) -> None:
        """Send ``request`` to the planning process."""
        self._send(("plan", request))

    def poll(self) -> Plan | None:
        """Return the newest plan in the pipe, or None (a dead process: a plan with an error)."""
        plans = self._drain()
        if plans:
            return plans[-1]
        if self._proc is not None and not self._proc.is_alive() and self.error is None:
            self.error = f"planning process exited (code {self._proc.exitcode})"
            return Plan(0.0, np.full(3, np.nan), None, -1, error=self.error)
        return None

    def summary(self) -> NavigatorSummary:
        """Return the navigator's statistics (asked of the process while it runs)."""
        if self._summary is not None:
            return self._summary
        if self._conn is None or self._proc is None or not self._proc.is_alive():
            return NavigatorSummary(StackStats())
        self._send(("summary", None))
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and self._summary is None:
            self._drain(timeout_s=0.05)
        return self._summary if self._summary is not None else NavigatorSummary(StackStats())

    def close(self) -> None:
        """Ask for the final statistics, then end the process (idempotent)."""
        if self._proc is None:
            return
        if self._proc.is_alive() and self._conn is not None:
            self._summary = None
            self._send(("close", None))
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline and self._summary is None and self._proc.is_alive():
                self._drain(timeout_s=0.05)
        self._proc.join(timeout=2.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=2.0)
        if self._conn is not None:
            self._conn.close()
        self._conn = None
        self._poller = None
        self._proc = None

    def _send(self, message: tuple[str, Any]) -> None:
        if self._conn is None:
            raise ConfigurationError("ProcessPlanning: call start() first")
        with contextlib.suppress(BrokenPipeError, ConnectionResetError, OSError):
            self._conn.send(message)

    def _drain(self, timeout_s: float = 0.0) -> list[Plan]:
        plans: list[Plan] = []
        conn = self._conn
        if conn is None:
            return plans
        try:
            ready = self._readable(conn, timeout_s)
            while ready:
                kind, payload = conn.recv()
                if kind == "plan":
                    plans.append(payload)
                elif kind == "summary":
                    self._summary = payload
                ready = self._readable(conn, 0.0)
        except (EOFError, OSError):
            pass
        return plans

    def _readable(self, conn: Connection, timeout_s: float) -> bool:
        # a closed far end reads as ready too (POLLHUP): recv then raises EOFError
        if self._poller is None:
            return bool(conn.poll(timeout_s))
        return bool(self._poller.poll(timeout_s * 1e3))


def make_executor(
    name: str,
    navigator: Navigator | FilterNavigator | None = None,
    spec: NavigatorSpec | FilterSpec | None = None,
) -> PlanningExecutor:
    """Return the executor ``name`` (:data:`EXECUTORS`) for a navigator or its recipe."""
    if name == "inline" or name == "thread":
        if navigator is None:
            if spec is None:
                raise ConfigurationError(f"executor {name!r}: needs a navigator or a spec")
            navigator = spec.build()
        return InlinePlanning(navigator) if name == "inline" else ThreadPlanning(navigator)
    if name == "process":
        if spec is None:
            raise ConfigurationError(
                "executor 'process': needs a NavigatorSpec (the planner is built in the "
                "planning process)"
            )
        return ProcessPlanning(spec)
    raise ConfigurationError(f"executor: expected one of {', '.join(EXECUTORS)}, got {name!r}")
