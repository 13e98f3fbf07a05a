"""The simulator's loop: a scenario's world around the navigation stack.

One run steps :class:`~mpc4wis.stack.NavigationStack` (global planner 1 Hz, local planner
5 Hz, flip manager 100 Hz) on the simulated clock against the simulated plant::

    scenario goals ─► NavigationStack ─► wheel commands ─► Plant ─► wheel state ─┐
          ▲                                                                      │
          └──── localisation (noisy pose, like AMCL) + odometry (noisy FK) ◄─────┘

The plant integrates physics in substeps of ``PlantSettings.physics_dt_s`` inside every
control period. The planners see the world through localisation and odometry; the metrics
use the true state. A run ends when every goal is reached or at the time limit.

Every random draw comes from one :class:`numpy.random.SeedSequence` of the run's seed
(goal jitter, plant noise, localisation and odometry), so the same seed gives the same
result, bit for bit. Planners are named as in the registry
(:mod:`mpc4wis.planning.registry`).
"""

from __future__ import annotations

import math
import sys
import time
import weakref
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from mpc4wis.errors import ConfigurationError, check_fields
from mpc4wis.flip_manager import FlipManager, FlipSettings
from mpc4wis.geometry import FloatArray
from mpc4wis.model import Robot, WheelCommand, forward_kinematics
from mpc4wis.planning.costmap import Costmap
from mpc4wis.planning.global_planner import GlobalPlanner
from mpc4wis.planning.interfaces import LocalPlanner
from mpc4wis.planning.progress import ProgressSettings
from mpc4wis.planning.registry import (
    PlannerParams,
    make_flip_manager,
    make_planner,
    planner_params,
)
from mpc4wis.schema import MAX_TIME_LIMIT_S
from mpc4wis.sim.metrics import count_entries
from mpc4wis.sim.mujoco_plant import MujocoPlantSettings
from mpc4wis.sim.plant import PlantSettings, PlantState
from mpc4wis.sim.plants import check_plant, make_plant
from mpc4wis.sim.profiles import SimProfile, get_profile
from mpc4wis.sim.result import RunLog, RunResult
from mpc4wis.sim.scenarios import Scenario, load_scenario
from mpc4wis.sim.world import LocalisationNoise, Localiser
from mpc4wis.stack import NavigationStack, StackSettings

__all__ = ["RunSettings", "run_closed_loop"]


# ---------------------------------------------------------------------------------------
# Run settings
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RunSettings:
    """Sensing and bookkeeping parameters of a run (the rates are arguments of the run).

    Parameters
    ----------
    localisation
        Localisation-noise model (bias + jitter); ``LocalisationNoise.none()`` for the truth.
    odometry_noise_std
        (3,) standard deviation of the white noise added to the odometry velocity
        ``(vx, vy, wz)`` in [m/s, m/s, rad/s].
    footprint_radius_m
        None: collisions and clearance are measured with the robot's footprint (its
        wheels' hull grown by its margin) and the planners check with it; a radius in
        [m]: a circle of that radius for both.
    rest_speed_m_s, rest_yaw_rate_rad_s
        Odometry below both counts as at rest (for goals that require a stop).
    log
        Keep the full time-stamped log in the result.
    progress
        The progress monitor's settings (stall detection, recoveries and the collision
        guard around the planner); None = the configuration's (its parameter file's
        ``[progress]``), for a planner object the defaults.
    """

    localisation: LocalisationNoise = field(default_factory=LocalisationNoise)
    odometry_noise_std: tuple[float, float, float] = (0.005, 0.005, 0.01)
    # the stack's defaults: the runner hands these to it (and measures clearance with the first)
    footprint_radius_m: float | None = StackSettings.footprint_radius_m
    rest_speed_m_s: float = StackSettings.rest_speed_m_s
    rest_yaw_rate_rad_s: float = StackSettings.rest_yaw_rate_rad_s
    log: bool = True
    progress: ProgressSettings | None = None

    def __post_init__(self) -> None:
        std = tuple(float(x) for x in self.odometry_noise_std)
        if len(std) != 3 or not all(math.isfinite(x) and x >= 0 for x in std):
            raise ConfigurationError(
                f"odometry_noise_std: expected 3 finite values >= 0, got {self.odometry_noise_std}"
            )
        object.__setattr__(self, "odometry_noise_std", std)
        check_fields(self, positive=("rest_speed_m_s", "rest_yaw_rate_rad_s"))
        check_fields(self, positive=("footprint_radius_m",), optional=True)
        if self.progress is not None and not isinstance(self.progress, ProgressSettings):
            raise ConfigurationError(
                f"progress: expected ProgressSettings or None, got {type(self.progress)!r}"
            )
        if not isinstance(self.localisation, LocalisationNoise):
            raise ConfigurationError(
                f"localisation: expected a LocalisationNoise, got {type(self.localisation)!r}"
            )


_GLOBAL_PLANNERS: weakref.WeakKeyDictionary[Costmap, GlobalPlanner] = weakref.WeakKeyDictionary()


def _global_planner(costmap: Costmap) -> GlobalPlanner:
    """Return a global planner for ``costmap``, reusing its graph across runs.

    The stack schedules the replanning, so the planner's own replan period is not used.
    """
    planner = _GLOBAL_PLANNERS.get(costmap)
    if planner is None:
        planner = GlobalPlanner(costmap)
        _GLOBAL_PLANNERS[costmap] = planner
    return planner


def _check_divides(control_rate_hz: float, rate_hz: float, name: str) -> None:
    """Refuse a planner rate that does not divide the control rate.

    The stack runs a planner at the first control tick at or after each due time; with a
    rate that divides the control rate, those calls are evenly spaced.
    """
    if not (isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and rate_hz > 0):
        raise ConfigurationError(f"{name}: must be a positive rate in Hz, got {rate_hz!r}")
    ratio = control_rate_hz / rate_hz
    k = round(ratio)
    if k < 1 or abs(ratio - k) > 1e-9 * ratio:
        raise ConfigurationError(
            f"{name}: {rate_hz} Hz must divide the control rate {control_rate_hz} Hz "
            "(so that the planner's calls fall on evenly spaced control ticks)"
        )


_SCENARIOS: dict[tuple[str, int, int], Scenario] = {}


def _scenario(scenario: Scenario | str | Path) -> Scenario:
    """Return the scenario, loading (and caching) a name or file.

    Scenarios are immutable, so a loaded one is reused by later runs (its costmap, and so
    the global planner's graph, is built once); a file is reloaded when it changes.
    """
    if isinstance(scenario, Scenario):
        return scenario
    if not isinstance(scenario, str | Path):
        raise ConfigurationError(
            f"scenario: expected a Scenario, a scenario name or a .toml path, got {scenario!r}"
        )
    key = (str(scenario), 0, 0)
    if isinstance(scenario, Path) or str(scenario).endswith(".toml"):
        try:
            stat = Path(scenario).stat()
            key = (str(Path(scenario).resolve()), stat.st_mtime_ns, stat.st_size)
        except OSError:
            return load_scenario(scenario)  # raises the loader's error for a missing file
    cached = _SCENARIOS.get(key)
    if cached is None:
        cached = load_scenario(scenario)
        if len(_SCENARIOS) >= 32:
            _SCENARIOS.clear()
        _SCENARIOS[key] = cached
    return cached


# ---------------------------------------------------------------------------------------
# The run
# ---------------------------------------------------------------------------------------
class _SimSensing:
    """Localisation and odometry of the simulated robot (the stack's :class:`Sensing`)."""

    def __init__(
        self,
        robot: Robot,
        state: PlantState,
        localiser: Localiser,
        odom_rng: np.random.Generator,
        odom_std: FloatArray,
    ) -> None:
        self.robot = robot
        self.state = state  # the world sets the newest plant state every step
        self._localiser = localiser
        self._rng = odom_rng
        self._std = odom_std

    def pose(self, t_s: float) -> FloatArray:
        """Return the localisation's noisy estimate of the true pose."""
        return self._localiser.observe(self.state.pose, t_s)

    def velocity(self, t_s: float) -> FloatArray:
        """Return the forward kinematics of the measured wheel state plus white noise."""
        v = forward_kinematics(self.robot, self.state.steer_rad, self.state.speed_rad_s)[0]
        out: FloatArray = v + self._rng.standard_normal(3) * self._std
        return out


def _stack_parts(
    planner: LocalPlanner | PlannerParams | str,
    flip_manager: FlipManager | str | None,
    robot: Robot | None,
    flip_settings: FlipSettings | None,
) -> tuple[Robot, LocalPlanner, FlipManager, ProgressSettings]:
    """Return the robot, the local planner, the flip manager and the monitor's settings."""
    params = planner_params(planner) if isinstance(planner, str) else planner
    if isinstance(flip_manager, FlipManager):
        fm = flip_manager
        robot = fm.robot
    elif flip_manager is None or isinstance(flip_manager, str):
        robot = Robot.paper() if robot is None else robot
        if isinstance(params, PlannerParams):
            fm = make_flip_manager(params, robot, flip_manager, flip_settings)
        else:
            fm = FlipManager(robot, flip_manager or "sticky", flip_settings)
    else:
        raise ConfigurationError(
            f"flip_manager: expected a FlipManager or a policy name, got {flip_manager!r}"
        )
    local = make_planner(params, robot) if isinstance(params, PlannerParams) else params
    if not isinstance(local, LocalPlanner):
        raise ConfigurationError(
            f"planner: {local!r} is not a LocalPlanner (needs name, reset(robot), plan(context))"
        )
    progress = params.progress if isinstance(params, PlannerParams) else ProgressSettings()
    return robot, local, fm, progress


def run_closed_loop(
    scenario: Scenario | str | Path,
    planner: LocalPlanner | PlannerParams | str = "follow",
    flip_manager: FlipManager | str | None = None,
    seed: int = 0,
    *,
    plan_rate_hz: float = 5.0,
    control_rate_hz: float = 100.0,
    global_rate_hz: float = 1.0,
    plant_settings: PlantSettings | MujocoPlantSettings | None = None,
    progress: bool = False,
    time_limit_s: float | None = None,
    robot: Robot | None = None,
    flip_settings: FlipSettings | None = None,
    settings: RunSettings | None = None,
    plant: str = "kinematic",
    profile: SimProfile | str | None = None,
) -> RunResult:
    """Run one scenario in closed loop and return its :class:`RunResult`.

    Parameters
    ----------
    scenario
        A :class:`Scenario`, a shipped scenario name or the path of a scenario file.
    planner
        A registry name (:func:`mpc4wis.planning.registry.planner_names`), the
        parameters of one (:class:`~mpc4wis.planning.registry.PlannerParams`), or a
        local planner.
    flip_manager
        A :class:`~mpc4wis.flip_manager.FlipManager` (its robot is used), or a policy name
        (``"basic"``, ``"shortest"``, ``"sticky"``); None = the configuration's policy (for
        a planner object: ``"sticky"``).
    seed
        Seed of everything random in the run (goal jitter, plant, localisation, odometry).
    plan_rate_hz, control_rate_hz, global_rate_hz
        Rates of the local planner, the flip manager and the global planner in [Hz];
        the planner rates must divide the control rate.
    plant_settings
        Actuator and noise parameters of the plant, of its kind (:class:`PlantSettings`
        for ``kinematic``, :class:`MujocoPlantSettings` for ``mujoco``); None = the
        profile's.
    progress
        Show a tqdm progress bar on stderr.
    time_limit_s
        Override the scenario's time limit in [s].
    robot
        The drive when ``flip_manager`` is not an object (None = ``Robot.paper()``).
    flip_settings
        Flip-manager settings when ``flip_manager`` is not an object (None = the
        configuration's, else defaults).
    settings
        Sensing and bookkeeping parameters (None = defaults).
    plant
        The physics: ``"kinematic"`` (:class:`~mpc4wis.sim.plant.Plant`) or ``"mujoco"``
        (:class:`~mpc4wis.sim.mujoco_plant.MujocoPlant`, the map's obstacles solid).
    profile
        The world's profile (:mod:`mpc4wis.sim.profiles`): ``"simulation"`` or
        ``"physical"``; it sets the plant's settings and the localisation noise (replacing
        ``settings.localisation``). None = ``simulation`` with ``settings`` as given.

    Raises
    ------
    ConfigurationError
        Unknown scenario / planner / policy / plant / profile, a malformed scenario file,
        bad rates.
    MujocoUnavailableError
        ``plant="mujoco"`` without the ``mujoco`` package.
    """
    t_wall0 = time.perf_counter()
    settings = RunSettings() if settings is None else settings
    if not isinstance(settings, RunSettings):
        raise ConfigurationError(f"settings: expected RunSettings, got {type(settings)!r}")
    check_plant(plant)
    world_profile = get_profile(profile)
    if profile is not None:
        settings = replace(settings, localisation=world_profile.localisation)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ConfigurationError(f"seed: expected an integer >= 0, got {seed!r}")
    base = _scenario(scenario)
    robot, local, fm, monitor = _stack_parts(planner, flip_manager, robot, flip_settings)
    if not (math.isfinite(control_rate_hz) and control_rate_hz > 0):
        raise ConfigurationError(f"control_rate_hz: must be positive, got {control_rate_hz!r}")
    _check_divides(control_rate_hz, plan_rate_hz, "plan_rate_hz")
    _check_divides(control_rate_hz, global_rate_hz, "global_rate_hz")
    limit_s = base.time_limit_s if time_limit_s is None else float(time_limit_s)
    if not (math.isfinite(limit_s) and 0 < limit_s <= MAX_TIME_LIMIT_S):
        raise ConfigurationError(
            f"time_limit_s: must be a positive duration of at most {MAX_TIME_LIMIT_S:g} s "
            f"(an hour of simulated time), got {limit_s!r}"
        )

    # -- seeding: one SeedSequence for every random source ----------------------------------
    seq_jitter, seq_plant, seq_loc, seq_odom = np.random.SeedSequence(int(seed)).spawn(4)
    world = base.jittered(np.random.default_rng(seq_jitter))
    physics = make_plant(
        plant,
        robot,
        seed=int(seq_plant.generate_state(1)[0]),
        initial_pose=world.start_pose,
        profile=world_profile,
        settings=plant_settings,
        grid=world.costmap.grid,
    )
    state = physics.state
    sensing = _SimSensing(
        robot,
        state,
        settings.localisation.localiser(np.random.default_rng(seq_loc)),
        np.random.default_rng(seq_odom),
        np.array(settings.odometry_noise_std),
    )
    stack = NavigationStack(
        robot,
        fm,
        local,
        goals=world.goals,
        costmap=world.costmap,
        global_planner=_global_planner(world.costmap),
        settings=StackSettings(
            control_rate_hz=control_rate_hz,
            plan_rate_hz=plan_rate_hz,
            global_rate_hz=global_rate_hz,
            footprint_radius_m=settings.footprint_radius_m,
            rest_speed_m_s=settings.rest_speed_m_s,
            rest_yaw_rate_rad_s=settings.rest_yaw_rate_rad_s,
            progress=monitor if settings.progress is None else settings.progress,
        ),
    )
    stack.reset(steer_rad=state.steer_rad)

    dt = 1.0 / control_rate_hz
    n_ticks = max(1, math.ceil(limit_s * control_rate_hz - 1e-9))
    log = _Log(n_ticks, robot.n_wheels, settings.log)
    bar = _progress_bar(limit_s, progress)
    k_done = 0
    try:
        for k in range(n_ticks):
            cmd = stack.step(k / control_rate_hz, state.steer_rad, state.speed_rad_s, sensing)
            if cmd is None:
                break  # every goal reached
            state = physics.step(cmd, dt)
            sensing.state = state
            log.record(k, (k + 1) / control_rate_hz, state, stack, cmd)
            k_done = k + 1
            if bar is not None and k % 100 == 99:
                bar.update(100 * dt)
    finally:
        if bar is not None:
            bar.close()
    result = _result(world, robot, local, stack, state, log, k_done, seed, settings, t_wall0)
    return replace(result, plant=plant, profile=world_profile.name)


class _Log:
    """The per-tick arrays of a run (only time and true pose without the full log)."""

    def __init__(self, n_ticks: int, n_wheels: int, keep: bool) -> None:
        rows = n_ticks if keep else 1
        self.keep = keep
        self.t = np.zeros(n_ticks)
        self.pose = np.zeros((n_ticks, 3))
        self.est = np.zeros((rows, 3))
        self.vplan = np.zeros((rows, 3))
        self.vcmd = np.zeros((rows, 3))
        self.vact = np.zeros((rows, 3))
        self.steer = np.zeros((rows, n_wheels))
        self.speed = np.zeros((rows, n_wheels))
        self.steer_cmd = np.zeros((rows, n_wheels))
        self.speed_cmd = np.zeros((rows, n_wheels))
        self.flip_state = np.zeros(rows, dtype=np.int8)
        self.goal = np.zeros(rows, dtype=np.int16)

    def record(
        self, k: int, t_s: float, state: PlantState, stack: NavigationStack, cmd: WheelCommand
    ) -> None:
        self.t[k] = t_s
        self.pose[k] = state.pose
        if not self.keep:
            return
        fm = stack.flip_manager
        self.est[k] = stack.pose_estimate
        self.vplan[k] = stack.velocity_planned
        self.vcmd[k] = fm.commanded_velocity
        self.vact[k] = state.body_velocity
        self.steer[k] = state.steer_rad
        self.speed[k] = state.speed_rad_s
        self.steer_cmd[k] = cmd.steer_rad
        self.speed_cmd[k] = cmd.speed_rad_s
        self.flip_state[k] = fm.state.value
        self.goal[k] = stack.goal_index

    def run_log(self, k_done: int, clearance: FloatArray) -> RunLog | None:
        if not self.keep:
            return None
        return RunLog(
            t_s=self.t[:k_done].copy(),
            pose=self.pose[:k_done].copy(),
            pose_estimate=self.est[:k_done].copy(),
            velocity_planned=self.vplan[:k_done].copy(),
            velocity_commanded=self.vcmd[:k_done].copy(),
            velocity_actual=self.vact[:k_done].copy(),
            steer_rad=self.steer[:k_done].copy(),
            speed_rad_s=self.speed[:k_done].copy(),
            steer_command_rad=self.steer_cmd[:k_done].copy(),
            speed_command_rad_s=self.speed_cmd[:k_done].copy(),
            flip_state=self.flip_state[:k_done].copy(),
            goal_index=self.goal[:k_done].copy(),
            clearance_m=np.asarray(clearance, dtype=np.float64).copy(),
        )


def _result(
    world: Scenario,
    robot: Robot,
    local: LocalPlanner,
    stack: NavigationStack,
    state: PlantState,
    log: _Log,
    k_done: int,
    seed: int,
    settings: RunSettings,
    t_wall0: float,
) -> RunResult:
    """Compute the metrics of a finished run."""
    poses = log.pose[:k_done]
    costmap = world.costmap
    clearance = costmap.clearance_at(poses[:, :2], "bilinear") if k_done else np.zeros(0)
    gap = stack.footprint.clearance(costmap, poses) if k_done else np.zeros(0)
    times = log.t[:k_done]
    fm, stats = stack.flip_manager, stack.stats
    events = fm.events
    if k_done:
        idx = np.clip(np.searchsorted(times, [e.t_s for e in events]), 0, k_done - 1)
        event_poses = poses[idx] if events else np.zeros((0, 3))
    else:
        event_poses = np.zeros((len(events), 3))
    sim_time = float(times[-1]) if k_done else 0.0
    reached_at = stats.finished_at_s if stats.goal_failure is None else None
    end_s = float(stats.finished_at_s) if stats.finished_at_s is not None else sim_time
    return RunResult(
        scenario=world.name,
        planner=str(getattr(local, "name", type(local).__name__)),
        policy=fm.policy,
        seed=int(seed),
        reached=reached_at is not None,
        goals_reached=stack.goal_index,
        n_goals=len(world.goals),
        collisions=count_entries(gap < 0.0),
        discontinuities=fm.discontinuities,
        wheel_flips=fm.wheel_flips,
        travel_time_s=end_s,
        min_clearance_m=float(np.min(gap)) if k_done else math.inf,
        scrub_m=float(state.scrub_m),
        planner_times_s=np.array(stats.planner_times_s),
        solve_times_s=np.array(stats.solve_times_s),
        events=events,
        event_poses=np.asarray(event_poses, dtype=np.float64),
        goal_times_s=tuple(stats.goal_times_s),
        drive_reversals=fm.drive_reversals,
        invalid_commands=fm.invalid_commands,
        thrash_holds=fm.thrash_holds,
        planner_failures=stats.planner_failures,
        recoveries=tuple(r.kind for r in stack.progress.recoveries),
        guard_stops=stack.progress.guard_stops,
        goal_failure=stats.goal_failure,
        yaw_per_m=_yaw_per_m(poses),
        global_plan_failures=stats.global_plan_failures,
        sim_time_s=end_s,
        wall_time_s=time.perf_counter() - t_wall0,
        goals=world.goals,
        paths=tuple(stats.paths),
        log=log.run_log(k_done, clearance),
        world=world,
        robot=robot,
    )


def _yaw_per_m(poses: FloatArray) -> float:
    """Return the total |Δyaw| [rad] over the distance travelled [m] (0 when at rest)."""
    if len(poses) < 2:
        return 0.0
    steps = np.diff(poses, axis=0)
    distance = float(np.sum(np.hypot(steps[:, 0], steps[:, 1])))
    turned = float(np.sum(np.abs(np.diff(np.unwrap(poses[:, 2])))))
    return turned / distance if distance > 1e-6 else 0.0


def _progress_bar(total_s: float, enabled: bool) -> Any:
    """Return a tqdm bar over simulated seconds on stderr, or None."""
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(
        total=round(total_s, 2),
        unit="sim-s",
        file=sys.stderr,
        leave=False,
        bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} sim-s [{elapsed}<{remaining}]",
    )
