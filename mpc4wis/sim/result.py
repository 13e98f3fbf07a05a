"""The outcome of one closed-loop run: metrics, events and the time-stamped log."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from mpc4wis.errors import ConfigurationError
from mpc4wis.flip_manager import DiscontinuityEvent, FlipState
from mpc4wis.geometry import FloatArray
from mpc4wis.planning.interfaces import Goal
from mpc4wis.sim.metrics import finite_or_none, timing_stats

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from mpc4wis.model import Robot
    from mpc4wis.sim.scenarios import Scenario
    from mpc4wis.sim.traces import RunTrace

__all__ = ["SUMMARY_FIELDS", "RunLog", "RunResult"]


#: The metric fields every summary starts with, in this order.
SUMMARY_FIELDS: tuple[str, ...] = (
    "reached",
    "collisions",
    "discontinuities",
    "wheel_flips",
    "travel_time_s",
    "min_clearance_m",
    "scrub_m",
)


@dataclass(frozen=True, eq=False)
class RunLog:
    """Time-stamped arrays of a run, one row per control tick (read-only).

    Attributes
    ----------
    t_s
        (K,) time of each control tick in [s] (the state is logged after the tick).
    pose
        (K, 3) true world pose ``(x, y, yaw)``.
    pose_estimate
        (K, 3) the pose the planners last saw (localisation output, held between plans).
    velocity_planned
        (K, 3) the local planner's last body-velocity command (NaN where it was invalid).
    velocity_commanded
        (K, 3) what the motion controller asked the wheels to realise
        (``FlipManager.commanded_velocity``).
    velocity_actual
        (K, 3) the plant's body velocity (least-squares fit of the contact velocities).
    steer_rad, speed_rad_s
        (K, N) measured steering angles [rad] and drive speeds [rad/s].
    steer_command_rad, speed_command_rad_s
        (K, N) the wheel command sent in that tick.
    flip_state
        (K,) :class:`~mpc4wis.flip_manager.FlipState` value per tick.
    goal_index
        (K,) index of the active goal (``n_goals`` once all are reached).
    clearance_m
        (K,) distance from the robot's centre to the nearest obstacle in [m].
    """

    t_s: FloatArray
    pose: FloatArray
    pose_estimate: FloatArray
    velocity_planned: FloatArray
    velocity_commanded: FloatArray
    velocity_actual: FloatArray
    steer_rad: FloatArray
    speed_rad_s: FloatArray
    steer_command_rad: FloatArray
    speed_command_rad_s: FloatArray
    flip_state: NDArray[np.int8]
    goal_index: NDArray[np.int16]
    clearance_m: FloatArray

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            array = getattr(self, name)
            if isinstance(array, np.ndarray):
                array.setflags(write=False)

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def every(self, rate_hz: float | None) -> NDArray[np.intp]:
        """Return the indices of ticks about ``1 / rate_hz`` apart (None: every tick)."""
        n = len(self)
        if rate_hz is None or n < 2:
            return np.arange(n)
        if not rate_hz > 0:
            raise ConfigurationError(f"rate_hz: must be positive, got {rate_hz}")
        step = max(1, round(1.0 / (rate_hz * float(np.median(np.diff(self.t_s))))))
        return np.arange(0, n, step)

    def states(self) -> list[FlipState]:
        """Return the flip-manager state of every tick as :class:`FlipState` members."""
        members = {s.value: s for s in FlipState}
        return [members[int(v)] for v in self.flip_state]

    def to_dict(self) -> dict[str, list[Any]]:
        """Return the log as JSON-friendly lists (NaN becomes None)."""
        out: dict[str, list[Any]] = {}
        for name in self.__dataclass_fields__:
            array = np.asarray(getattr(self, name))
            if array.dtype.kind == "f":
                obj = np.where(np.isfinite(array), array, np.nan).astype(object)
                obj[~np.isfinite(array)] = None
                out[name] = obj.tolist()
            else:
                out[name] = array.tolist()
        return out


@dataclass(frozen=True, eq=False)
class RunResult:
    """Metrics, events and log of one closed-loop run.

    Attributes
    ----------
    scenario, planner, policy, seed
        What was run: scenario name, local-planner name, controller policy and seed.
    reached
        True when every goal was reached (the last one at rest) within the time limit.
    goals_reached, n_goals
        Goals reached in order, and the number of goals.
    collisions
        Number of entries of the footprint into an obstacle (not samples in contact).
    discontinuities
        Number of stop-and-reposition events (the paper's metric).
    wheel_flips
        Number of wheel flips, whatever caused them (also at rest).
    travel_time_s
        Time at which the last goal was reached, or the simulated time when it was not.
    min_clearance_m
        Smallest gap in [m] between the circular footprint and an obstacle (negative when
        they overlapped).
    scrub_m
        Total scrub in [m]: lateral wheel slip integrated over all wheels.
    planner_times_s
        Wall time of every local-planner call in [s] (``perf_counter`` around ``plan``).
    solve_times_s
        The planners' own ``PlannerOutput.solve_time_s`` of every call in [s] (solver time).
    events
        The discontinuity events.
    event_poses
        (E, 3) true pose at each event.
    goal_times_s
        Time at which each reached goal was reached.
    drive_reversals, invalid_commands, thrash_holds, planner_failures, global_plan_failures
        Diagnostics of the controller and the planners.
    sim_time_s, wall_time_s
        Simulated and wall-clock duration of the run in [s].
    goals
        The (jittered) goals of this run.
    paths
        The first global path planned towards each goal (world frame, (M, 2) each).
    log
        The time-stamped :class:`RunLog`, or None when the run was made without one.
    world
        The jittered :class:`~mpc4wis.sim.scenarios.Scenario` (map and goals), for plots.
    robot
        The drive that ran.
    recoveries
        The progress monitor's recoveries, in order (``"replan"``, ``"flip"``, ...).
    guard_stops
        Planning cycles whose command the collision guard replaced by a stop.
    goal_failure
        Why the run stopped at a goal it could not reach, or None.
    yaw_per_m
        Total heading change driven per metre travelled in [rad/m] (true pose).
    plant, profile
        The physics the run was made on (``kinematic``, ``mujoco``) and the world's
        profile (``simulation``, ``physical``).
    """

    scenario: str
    planner: str
    policy: str
    seed: int
    reached: bool
    goals_reached: int
    n_goals: int
    collisions: int
    discontinuities: int
    wheel_flips: int
    travel_time_s: float
    min_clearance_m: float
    scrub_m: float
    planner_times_s: FloatArray
    solve_times_s: FloatArray
    events: tuple[DiscontinuityEvent, ...]
    event_poses: FloatArray
    goal_times_s: tuple[float, ...]
    drive_reversals: int
    invalid_commands: int
    thrash_holds: int
    planner_failures: int
    global_plan_failures: int
    sim_time_s: float
    wall_time_s: float
    goals: tuple[Goal, ...]
    paths: tuple[FloatArray, ...]
    log: RunLog | None = None
    world: Scenario | None = field(default=None, repr=False)
    robot: Robot | None = field(default=None, repr=False)
    recoveries: tuple[str, ...] = ()
    guard_stops: int = 0
    goal_failure: str | None = None
    yaw_per_m: float = 0.0
    plant: str = "kinematic"
    profile: str = "simulation"

    @property
    def real_time_factor(self) -> float:
        """Simulated time per wall-clock time (how many times faster than real time)."""
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else float("inf")

    def summary(self, timings: bool = True) -> dict[str, Any]:
        """Return the metrics as a flat JSON-friendly dict.

        The first keys are exactly :data:`SUMMARY_FIELDS`. With ``timings=False`` the
        wall-clock fields (planner and solver times, wall time, real-time factor) are left
        out, so two runs with the same seed give identical summaries.
        """
        out: dict[str, Any] = {
            "reached": bool(self.reached),
            "collisions": int(self.collisions),
            "discontinuities": int(self.discontinuities),
            "wheel_flips": int(self.wheel_flips),
            "travel_time_s": float(self.travel_time_s),
            "min_clearance_m": finite_or_none(self.min_clearance_m),
            "scrub_m": float(self.scrub_m),
            "goals_reached": int(self.goals_reached),
            "n_goals": int(self.n_goals),
            "drive_reversals": int(self.drive_reversals),
            "invalid_commands": int(self.invalid_commands),
            "thrash_holds": int(self.thrash_holds),
            "planner_failures": int(self.planner_failures),
            "global_plan_failures": int(self.global_plan_failures),
            "recoveries": len(self.recoveries),
            "guard_stops": int(self.guard_stops),
            "goal_failure": self.goal_failure,
            "yaw_per_m": float(self.yaw_per_m),
            "sim_time_s": float(self.sim_time_s),
            "seed": int(self.seed),
            "scenario": self.scenario,
            "planner": self.planner,
            "policy": self.policy,
            "robot": None if self.robot is None else self.robot.name,
            "robot_sha256": None if self.robot is None else self.robot.digest,
            "plant": self.plant,
            "profile": self.profile,
        }
        if timings:
            stats = timing_stats(self.planner_times_s)
            out["planner_calls"] = stats["count"]
            for key in ("mean_s", "median_s", "p99_s", "max_s"):
                out[f"planner_time_{key}"] = stats[key]
            solve = timing_stats(self.solve_times_s)
            for key in ("mean_s", "median_s", "p99_s", "max_s"):
                out[f"solve_time_{key}"] = solve[key]
            out["wall_time_s"] = float(self.wall_time_s)
            out["real_time_factor"] = finite_or_none(self.real_time_factor)
        return out

    def events_as_dicts(self) -> list[dict[str, Any]]:
        """Return the events as JSON-friendly dicts (with the true pose at each)."""
        out = []
        for event, pose in zip(self.events, self.event_poses, strict=True):
            out.append(
                {
                    "t_s": event.t_s,
                    "wheels": list(event.wheels),
                    "from_branches": list(event.from_branches),
                    "to_branches": list(event.to_branches),
                    "velocity": list(event.velocity),
                    "cause": event.cause,
                    "pose": [float(p) for p in pose],
                }
            )
        return out

    def to_json(
        self, include_log: bool = False, timings: bool = True, indent: int | None = None
    ) -> str:
        """Return one JSON object: the summary fields, ``events``, and ``log`` on request."""
        data = self.summary(timings=timings)
        data["events"] = self.events_as_dicts()
        data["goal_times_s"] = list(self.goal_times_s)
        if include_log and self.log is not None:
            data["log"] = self.log.to_dict()
        return json.dumps(data, indent=indent, allow_nan=False)

    def save_mcap(self, path: str | Path, rate_hz: float | None = None) -> dict[str, int]:
        """Write the run as a ROS 2 recording (see :mod:`mpc4wis.io.recording`).

        Stamps are simulated time from t = 0 (the epoch).

        Parameters
        ----------
        path
            Output ``.mcap`` file (Foxglove, PlotJuggler and ``ros2 bag`` open it with no
            ROS install), or a rosbag2 bag directory to create (a path without a suffix).
        rate_hz
            Rate of the 100 Hz streams in the file (None: every control tick).

        Returns
        -------
        dict
            Messages written per topic.
        """
        from mpc4wis.io.recording import save_run_mcap

        return save_run_mcap(self, path, rate_hz=rate_hz)

    def plot(self, ax: Axes | None = None) -> Axes:
        """Draw the map, the planned paths, the trajectory, the goals and × at each event.

        Needs matplotlib (imported here, lazily); returns the axes.
        """
        from mpc4wis.io.plotting import plot_run

        return plot_run(self, ax=ax)

    @property
    def steer_limits_rad(self) -> FloatArray:
        """(N, 2) the robot's steering limits in [rad] (empty without a robot)."""
        return np.zeros((0, 2)) if self.robot is None else self.robot.steer_limits_rad

    def trace(self, rate_hz: float = 10.0) -> RunTrace:
        """Return the run's compact :class:`~mpc4wis.sim.traces.RunTrace` at ``rate_hz``."""
        from mpc4wis.sim.traces import trace_of

        return trace_of(self, rate_hz)
