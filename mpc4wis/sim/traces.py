"""Compact traces of runs, to ship and to plot without running again.

A :class:`RunTrace` keeps what the figures of a run need: its metrics, goals, paths, the
true pose, the wheel angles and the commanded and actual body velocity, resampled to a
few Hz. :func:`save_traces` writes traces into one compressed ``.npz`` file (no pickles),
:func:`load_traces` reads them back; a trace draws itself like a run
(:meth:`RunTrace.plot`, :meth:`RunTrace.plot_wheels`). The sweep writes the first seed
of every scenario and configuration as ``traces.npz`` beside ``results.json``.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mpc4wis.errors import ConfigurationError
from mpc4wis.geometry import FloatArray
from mpc4wis.planning.interfaces import Goal

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from mpc4wis.sim.result import RunResult
    from mpc4wis.sim.scenarios import Scenario

__all__ = ["RunTrace", "TraceLog", "load_traces", "save_traces", "trace_of"]

#: Arrays of a trace's log, each (K, ...) at the trace's rate.
_LOG_ARRAYS = ("t_s", "pose", "steer_rad", "velocity_commanded", "velocity_actual")
#: Scalars of a trace, as in a run's summary.
_SCALARS = (
    "scenario",
    "planner",
    "policy",
    "seed",
    "reached",
    "goals_reached",
    "n_goals",
    "discontinuities",
    "wheel_flips",
    "collisions",
    "travel_time_s",
)


@dataclass(frozen=True, eq=False)
class TraceLog:
    """The resampled log of a trace: time [s], true pose, wheel angles [rad], velocities."""

    t_s: FloatArray
    pose: FloatArray
    steer_rad: FloatArray
    velocity_commanded: FloatArray
    velocity_actual: FloatArray

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


@dataclass(frozen=True, eq=False)
class RunTrace:
    """What the figures of one run need (see the module notes).

    Attributes
    ----------
    scenario, planner, policy, seed, reached, goals_reached, n_goals, discontinuities,
    wheel_flips, collisions, travel_time_s
        As in :class:`~mpc4wis.sim.result.RunResult`.
    goals
        The run's (jittered) goals.
    paths
        The first global path towards each goal.
    event_poses
        (E, 3) true pose at each discontinuity event.
    log
        The resampled :class:`TraceLog`.
    steer_limits_rad
        (N, 2) the robot's steering limits, for the wheel-angle figure.
    source
        The scenario file of a run on a user's scenario ("" for a shipped one, loaded by
        name).
    """

    scenario: str
    planner: str
    policy: str
    seed: int
    reached: bool
    goals_reached: int
    n_goals: int
    discontinuities: int
    wheel_flips: int
    collisions: int
    travel_time_s: float
    goals: tuple[Goal, ...]
    paths: tuple[FloatArray, ...]
    event_poses: FloatArray
    log: TraceLog
    steer_limits_rad: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    source: str = ""

    @cached_property
    def world(self) -> Scenario:
        """The run's scenario, for the map the figures draw: its file, else its name."""
        from mpc4wis.sim.scenarios import load_scenario

        return load_scenario(self.source or self.scenario)

    def plot(self, ax: Axes | None = None) -> Axes:
        """Draw the run over its map, as :meth:`RunResult.plot` does."""
        from mpc4wis.io.plotting import plot_run

        return plot_run(self, ax=ax)

    def plot_wheels(self, axes: Any = None) -> Any:
        """Draw the wheel angles and the body velocity over time (two axes)."""
        from mpc4wis.io.plotting import plot_wheel_traces

        return plot_wheel_traces(self, axes)


def trace_of(result: RunResult, rate_hz: float = 10.0) -> RunTrace:
    """Return the trace of a run made with its log, resampled to ``rate_hz``."""
    log = result.log
    if log is None or len(log) == 0:
        raise ConfigurationError("result: the run has no log; run it with its log kept")
    pick = np.union1d(log.every(rate_hz), [len(log) - 1])  # the last sample too
    # float32 halves the file; TraceLog's fields are typed for the float64 it reads back
    arrays: dict[str, Any] = {
        name: np.asarray(getattr(log, name))[pick].astype(np.float32) for name in _LOG_ARRAYS
    }
    world = result.world
    return RunTrace(
        **{key: getattr(result, key) for key in _SCALARS},
        goals=result.goals,
        paths=tuple(np.asarray(p, dtype=np.float32) for p in result.paths),
        event_poses=np.asarray(result.event_poses, dtype=np.float32),
        log=TraceLog(**arrays),
        steer_limits_rad=result.steer_limits_rad,
        # absolute, so that the trace finds its map from another working directory
        source="" if world is None or world.shipped else str(Path(world.source).resolve()),
    )


def save_traces(path: str | Path, traces: Sequence[RunTrace]) -> Path:
    """Write traces into one compressed ``.npz`` file (no pickles) and return its path."""
    out = Path(path)
    arrays: dict[str, Any] = {}
    meta: list[dict[str, Any]] = []
    for i, tr in enumerate(traces):
        meta.append(
            {
                **{key: getattr(tr, key) for key in _SCALARS},
                "goals": [
                    [g.x_m, g.y_m, g.yaw_rad, g.xy_tolerance_m, g.yaw_tolerance_rad, g.stop]
                    for g in tr.goals
                ],
                "n_paths": len(tr.paths),
                "source": tr.source,
            }
        )
        for name in _LOG_ARRAYS:
            arrays[f"{i}/{name}"] = getattr(tr.log, name)
        arrays[f"{i}/event_poses"] = tr.event_poses
        arrays[f"{i}/steer_limits_rad"] = tr.steer_limits_rad
        for k, p in enumerate(tr.paths):
            arrays[f"{i}/path{k}"] = p
    arrays["meta"] = np.array(json.dumps(meta, allow_nan=False))
    np.savez_compressed(out, **arrays)
    return out


def load_traces(path: str | Path) -> list[RunTrace]:
    """Read the traces of :func:`save_traces`."""
    # np.load gets an open file that this function closes: a file that is no archive
    # leaves nothing open behind
    try:
        with Path(path).open("rb") as handle:
            return _read_npz(handle, path)
    except OSError as exc:
        raise ConfigurationError(f"traces {path}: cannot be read ({exc})") from exc


def _read_npz(handle: Any, path: str | Path) -> list[RunTrace]:
    """Return the traces in the open file ``handle`` of ``path``."""
    try:
        data = np.load(handle, allow_pickle=False)
    except (ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ConfigurationError(f"traces {path}: cannot be read ({exc})") from exc
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise ConfigurationError(f"traces {path}: cannot be read (one array, not an .npz)")
    with data:
        try:
            return _traces(data)
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            # a foreign or damaged .npz: a missing array, bad JSON or a wrong layout
            raise ConfigurationError(
                f"traces {path}: not a traces file of mpc4wis ({type(exc).__name__}: {exc}); "
                "write it with save_traces (mpc4wis experiment writes traces.npz)"
            ) from exc


def _traces(data: Any) -> list[RunTrace]:
    """Return the traces in an opened ``.npz`` of :func:`save_traces`."""
    meta = json.loads(str(data["meta"]))
    out = []
    for i, m in enumerate(meta):
        goals = tuple(Goal(*g) for g in m.pop("goals"))
        n_paths = m.pop("n_paths")
        out.append(
            RunTrace(
                **m,
                goals=goals,
                paths=tuple(data[f"{i}/path{k}"] for k in range(n_paths)),
                event_poses=data[f"{i}/event_poses"],
                log=TraceLog(**{name: data[f"{i}/{name}"] for name in _LOG_ARRAYS}),
                steer_limits_rad=data[f"{i}/steer_limits_rad"],
            )
        )
    return out
