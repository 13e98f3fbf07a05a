"""The closed-loop runner: scenario -> global planner -> local planner -> controller -> plant.

One run is a multi-rate loop on the simulated clock::

    global planner (1 Hz) ─► local planner (5 Hz) ─► FlipManager (100 Hz) ─► Plant

The plant integrates physics in substeps of ``PlantSettings.physics_dt_s`` inside every
control period. The planners see the world through localisation (a noisy pose, like AMCL)
and odometry (forward kinematics of the measured wheel state plus noise); the metrics use
the true state. Goals are taken in order: a goal is reached when the estimated position is
within its tolerance (and its heading, when it has one); the last goal and goals with
``stop=True`` must also be reached at rest. A run ends when every goal is reached or at
the time limit.

Every random draw comes from one :class:`numpy.random.SeedSequence` of the run's seed
(goal jitter, plant noise, localisation and odometry), so the same seed gives the same
result, bit for bit.

Planners are looked up by name in a registry, filled with one line per planner and
imported only when used::

    register_planner("follow", "mpc4wis.planning.follower:PathFollower")
"""

from __future__ import annotations

import importlib
import math
import sys
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mpc4wis.errors import ConfigurationError, InfeasibleProblemError, SolverError, check_fields
from mpc4wis.flip_manager import POLICIES, FlipManager, FlipSettings
from mpc4wis.model import Robot, forward_kinematics
from mpc4wis.planning.costmap import Costmap
from mpc4wis.planning.global_planner import GlobalPlanner
from mpc4wis.planning.interfaces import Goal, LocalPlanner, PlannerContext
from mpc4wis.sim.metrics import count_entries
from mpc4wis.sim.plant import Plant, PlantSettings
from mpc4wis.sim.result import RunLog, RunResult
from mpc4wis.sim.scenarios import Scenario, load_scenario
from mpc4wis.sim.world import LocalisationNoise

__all__ = [
    "PLANNERS",
    "PlannerSpec",
    "RunSettings",
    "make_planner",
    "planner_names",
    "planner_spec",
    "register_planner",
    "run_closed_loop",
]

FloatArray = NDArray[np.float64]
PlannerFactory = Callable[..., LocalPlanner]


# ---------------------------------------------------------------------------------------
# Planner registry
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlannerSpec:
    """A registered local planner.

    Attributes
    ----------
    name
        The name used on the command line and in experiments.
    factory
        A callable ``factory(robot, **kwargs) -> LocalPlanner`` or a ``"module:attribute"``
        string naming one (imported on first use).
    kwargs
        Keyword arguments passed to the factory.
    policy
        The controller policy this configuration is meant to run with (e.g. ``"basic"`` for
        the paper's baseline-1), or None for the default ``"sticky"``.
    flip_settings
        Flip-manager settings of this configuration, or None for the defaults.
    """

    name: str
    factory: PlannerFactory | str
    kwargs: dict[str, Any] = field(default_factory=dict)
    policy: str | None = None
    flip_settings: FlipSettings | None = None

    def resolve(self) -> PlannerFactory:
        """Return the factory callable, importing its module when given as a string."""
        if not isinstance(self.factory, str):
            return self.factory
        module_name, _, attr = self.factory.partition(":")
        if not module_name or not attr:
            raise ConfigurationError(
                f"planner {self.name!r}: factory {self.factory!r} must be 'module:attribute'"
            )
        try:
            module = importlib.import_module(module_name)
            factory = getattr(module, attr)
        except (ImportError, AttributeError) as exc:
            raise ConfigurationError(
                f"planner {self.name!r}: cannot import {self.factory!r} ({exc}); check the "
                "registration or install the planner's dependencies"
            ) from exc
        if not callable(factory):
            raise ConfigurationError(f"planner {self.name!r}: {self.factory!r} is not callable")
        out: PlannerFactory = factory
        return out


#: Registered local planners by name (fill it with :func:`register_planner`).
PLANNERS: dict[str, PlannerSpec] = {}


def register_planner(
    name: str,
    factory: PlannerFactory | str,
    *,
    policy: str | None = None,
    flip_settings: FlipSettings | None = None,
    **kwargs: Any,
) -> None:
    """Register a local planner under ``name`` (replacing an earlier registration).

    Parameters
    ----------
    name
        The planner's name, e.g. ``"dwa"`` or ``"mpc-osqp"``.
    factory
        ``factory(robot, **kwargs) -> LocalPlanner``, or a ``"module:attribute"`` string so
        that the module (and its solver) is imported only when the planner is used.
    policy
        Controller policy this configuration runs with (None = ``"sticky"``).
    flip_settings
        Flip-manager settings of this configuration (None = defaults).
    **kwargs
        Passed to the factory.
    """
    if not isinstance(name, str) or not name:
        raise ConfigurationError(f"name: a planner needs a non-empty name, got {name!r}")
    if policy is not None and policy not in POLICIES:
        raise ConfigurationError(
            f"policy: unknown policy {policy!r} for planner {name!r}; choose one of {POLICIES}"
        )
    if not (isinstance(factory, str) or callable(factory)):
        raise ConfigurationError(f"factory: planner {name!r} needs a callable or 'module:attr'")
    PLANNERS[name] = PlannerSpec(name, factory, dict(kwargs), policy, flip_settings)


def planner_names() -> tuple[str, ...]:
    """Return the registered planner names, sorted."""
    return tuple(sorted(PLANNERS))


def planner_spec(name: str) -> PlannerSpec:
    """Return the registration of ``name``; unknown names list the known ones."""
    spec = PLANNERS.get(name)
    if spec is None:
        raise ConfigurationError(
            f"planner: unknown planner {name!r}; choose one of {', '.join(planner_names())}"
        )
    return spec


def make_planner(name: str, robot: Robot) -> LocalPlanner:
    """Build the registered planner ``name`` for ``robot``."""
    spec = planner_spec(name)
    planner = spec.resolve()(robot, **spec.kwargs)
    if not isinstance(planner, LocalPlanner):
        raise ConfigurationError(
            f"planner {name!r}: the factory returned {type(planner)!r}, which lacks the "
            "LocalPlanner methods name / reset(robot) / plan(context)"
        )
    return planner


register_planner("follow", "mpc4wis.planning.follower:PathFollower")
#: The tracker configurations (MPC velocity tracker); the factories load OSQP/CasADi lazily.
MPC_CONFIGS: dict[str, dict[str, str]] = {
    "mpc-osqp": {"factory": "mpc4wis.planning.mpc_planner:MpcPlanner", "backend": "osqp"},
    "mpc-casadi": {"factory": "mpc4wis.planning.mpc_planner:MpcPlanner", "backend": "casadi"},
    "mpc-daqp": {"factory": "mpc4wis.planning.mpc_planner:MpcPlanner", "backend": "daqp"},
    "dwa-mpc": {"factory": "mpc4wis.planning.mpc_planner:DwaMpcPlanner", "backend": "osqp"},
}


def register_mpc_planners() -> None:
    """Register :data:`MPC_CONFIGS` (sticky policy: flips come only as requests)."""
    for name, spec in MPC_CONFIGS.items():
        register_planner(
            name, spec["factory"], policy="sticky", backend=spec["backend"], label=name
        )


register_mpc_planners()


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
        Radius of the circular footprint for collisions and clearance in [m].
    rest_speed_m_s, rest_yaw_rate_rad_s
        Odometry below both counts as at rest (for goals that require a stop).
    log
        Keep the full time-stamped log in the result.
    """

    localisation: LocalisationNoise = field(default_factory=LocalisationNoise)
    odometry_noise_std: tuple[float, float, float] = (0.005, 0.005, 0.01)
    footprint_radius_m: float = 0.3
    rest_speed_m_s: float = 0.03
    rest_yaw_rate_rad_s: float = 0.05
    log: bool = True

    def __post_init__(self) -> None:
        std = tuple(float(x) for x in self.odometry_noise_std)
        if len(std) != 3 or not all(math.isfinite(x) and x >= 0 for x in std):
            raise ConfigurationError(
                f"odometry_noise_std: expected 3 finite values >= 0, got {self.odometry_noise_std}"
            )
        object.__setattr__(self, "odometry_noise_std", std)
        check_fields(
            self, positive=("footprint_radius_m", "rest_speed_m_s", "rest_yaw_rate_rad_s")
        )
        if not isinstance(self.localisation, LocalisationNoise):
            raise ConfigurationError(
                f"localisation: expected a LocalisationNoise, got {type(self.localisation)!r}"
            )


_GLOBAL_PLANNERS: weakref.WeakKeyDictionary[Costmap, GlobalPlanner] = weakref.WeakKeyDictionary()


def _global_planner(costmap: Costmap, period_s: float) -> GlobalPlanner:
    """Return a global planner for ``costmap``, reusing its graph across runs."""
    planner = _GLOBAL_PLANNERS.get(costmap)
    if planner is None:
        planner = GlobalPlanner(costmap, replan_period_s=period_s)
        _GLOBAL_PLANNERS[costmap] = planner
    return planner


def _ratio(control_rate_hz: float, rate_hz: float, name: str) -> int:
    if not (isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and rate_hz > 0):
        raise ConfigurationError(f"{name}: must be a positive rate in Hz, got {rate_hz!r}")
    ratio = control_rate_hz / rate_hz
    k = round(ratio)
    if k < 1 or abs(ratio - k) > 1e-9 * ratio:
        raise ConfigurationError(
            f"{name}: {rate_hz} Hz must divide the control rate {control_rate_hz} Hz "
            "(the loop runs every planner on whole control ticks)"
        )
    return int(k)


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
def run_closed_loop(
    scenario: Scenario | str | Path,
    planner: LocalPlanner | str,
    controller: FlipManager | str = "sticky",
    seed: int = 0,
    *,
    plan_rate_hz: float = 5.0,
    control_rate_hz: float = 100.0,
    global_rate_hz: float = 1.0,
    plant_settings: PlantSettings | None = None,
    progress: bool = False,
    time_limit_s: float | None = None,
    robot: Robot | None = None,
    flip_settings: FlipSettings | None = None,
    settings: RunSettings | None = None,
) -> RunResult:
    """Run one scenario in closed loop and return its :class:`RunResult`.

    Parameters
    ----------
    scenario
        A :class:`Scenario`, a shipped scenario name or the path of a scenario file.
    planner
        A local planner, or the name of a registered one (see :func:`register_planner`).
    controller
        A :class:`FlipManager` (its robot is used), or a policy name
        (``"basic"``, ``"shortest"``, ``"sticky"``).
    seed
        Seed of everything random in the run (goal jitter, plant, localisation, odometry).
    plan_rate_hz, control_rate_hz, global_rate_hz
        Rates of the local planner, the motion controller and the global planner in [Hz];
        the planner rates must divide the control rate.
    plant_settings
        Actuator and noise parameters of the plant (None = defaults).
    progress
        Show a tqdm progress bar on stderr.
    time_limit_s
        Override the scenario's time limit in [s].
    robot
        The drive when ``controller`` is a policy name (None = ``Robot.paper()``).
    flip_settings
        Flip-manager settings when ``controller`` is a policy name (None = the planner's
        registered settings, else defaults).
    settings
        Sensing and bookkeeping parameters (None = defaults).

    Raises
    ------
    ConfigurationError
        Unknown scenario / planner / policy, a malformed scenario file, bad rates.
    """
    t_wall0 = time.perf_counter()
    settings = RunSettings() if settings is None else settings
    if not isinstance(settings, RunSettings):
        raise ConfigurationError(f"settings: expected RunSettings, got {type(settings)!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ConfigurationError(f"seed: expected an integer >= 0, got {seed!r}")
    base = _scenario(scenario)
    spec = planner_spec(planner) if isinstance(planner, str) else None
    if isinstance(controller, FlipManager):
        mc = controller
        robot = mc.robot
    elif isinstance(controller, str):
        robot = Robot.paper() if robot is None else robot
        if flip_settings is None and spec is not None:
            flip_settings = spec.flip_settings
        mc = FlipManager(robot, controller, flip_settings)
    else:
        raise ConfigurationError(
            f"controller: expected a FlipManager or a policy name, got {controller!r}"
        )
    local = make_planner(planner, robot) if isinstance(planner, str) else planner
    if not isinstance(local, LocalPlanner):
        raise ConfigurationError(
            f"planner: {local!r} is not a LocalPlanner (needs name, reset(robot), plan(context))"
        )
    if not (math.isfinite(control_rate_hz) and control_rate_hz > 0):
        raise ConfigurationError(f"control_rate_hz: must be positive, got {control_rate_hz!r}")
    plan_every = _ratio(control_rate_hz, plan_rate_hz, "plan_rate_hz")
    global_every = _ratio(control_rate_hz, global_rate_hz, "global_rate_hz")
    limit_s = base.time_limit_s if time_limit_s is None else float(time_limit_s)
    if not (math.isfinite(limit_s) and limit_s > 0):
        raise ConfigurationError(f"time_limit_s: must be a positive duration, got {limit_s!r}")

    # -- seeding: one SeedSequence for every random source ----------------------------------
    seq_jitter, seq_plant, seq_loc, seq_odom = np.random.SeedSequence(int(seed)).spawn(4)
    world = base.jittered(np.random.default_rng(seq_jitter))
    plant = Plant(
        robot,
        PlantSettings() if plant_settings is None else plant_settings,
        seed=int(seq_plant.generate_state(1)[0]),
        initial_pose=world.start_pose,
    )
    localiser = settings.localisation.localiser(np.random.default_rng(seq_loc))
    odom_rng = np.random.default_rng(seq_odom)
    odom_std = np.array(settings.odometry_noise_std)
    gplanner = _global_planner(world.costmap, 1.0 / global_rate_hz)
    state = plant.state
    mc.reset(steer_rad=state.steer_rad)
    local.reset(robot)

    dt = 1.0 / control_rate_hz
    n_ticks = max(1, math.ceil(limit_s * control_rate_hz - 1e-9))
    n = robot.n_wheels
    keep_log = settings.log
    rows = n_ticks if keep_log else 1
    log_t = np.zeros(n_ticks)
    log_pose = np.zeros((n_ticks, 3))
    log_est = np.zeros((rows, 3))
    log_vplan = np.zeros((rows, 3))
    log_vcmd = np.zeros((rows, 3))
    log_vact = np.zeros((rows, 3))
    log_steer = np.zeros((rows, n))
    log_speed = np.zeros((rows, n))
    log_steer_cmd = np.zeros((rows, n))
    log_speed_cmd = np.zeros((rows, n))
    log_state = np.zeros(rows, dtype=np.int8)
    log_goal = np.zeros(rows, dtype=np.int16)

    goals: tuple[Goal, ...] = world.goals
    n_goals = len(goals)
    goal_i = 0
    goal_times: list[float] = []
    paths: list[FloatArray] = []
    path: FloatArray = np.vstack([world.start_pose[:2], goals[0].xy])
    path_goal = -1
    planner_times: list[float] = []
    solve_times: list[float] = []
    planner_failures = 0
    global_failures = 0
    v_plan = np.zeros(3)
    last_command = np.zeros(3)
    requested: NDArray[np.int8] | None = None
    estimate = np.array(state.pose)
    odometry = np.zeros(3)
    reached_at: float | None = None
    costmap = world.costmap
    bar = _progress_bar(limit_s, progress)
    k_done = 0
    try:
        for k in range(n_ticks):
            t = k / control_rate_hz
            if k % plan_every == 0:
                estimate = localiser.observe(state.pose, t)
                odometry = forward_kinematics(robot, state.steer_rad, state.speed_rad_s)[0]
                odometry = odometry + odom_rng.standard_normal(3) * odom_std
                # Goal bookkeeping on the robot's belief, like a navigation stack.
                while goal_i < n_goals and _goal_reached(
                    goals[goal_i], estimate, odometry, goal_i == n_goals - 1, settings
                ):
                    goal_times.append(t)
                    goal_i += 1
                if goal_i >= n_goals:
                    reached_at = t
                    break
                goal = goals[goal_i]
                if path_goal != goal_i or k % global_every == 0:
                    try:
                        path = gplanner.plan(estimate[:2], goal.xy, t_s=t)
                    except InfeasibleProblemError:
                        global_failures += 1
                        if path_goal != goal_i:
                            path = np.vstack([estimate[:2], goal.xy])
                    if path_goal != goal_i:
                        paths.append(np.array(path))
                        path_goal = goal_i
                context = PlannerContext(
                    t_s=t,
                    pose=estimate,
                    velocity=odometry,
                    last_command=last_command,
                    path=path,
                    goal=goal,
                    costmap=costmap,
                    robot=robot,
                    branches=mc.branches,
                    footprint_radius_m=settings.footprint_radius_m,
                )
                t0 = time.perf_counter()
                try:
                    out = local.plan(context)
                except (SolverError, InfeasibleProblemError):
                    out = None
                planner_times.append(time.perf_counter() - t0)
                if out is None:
                    planner_failures += 1
                    v_plan = np.full(3, np.nan)
                    requested = None
                else:
                    v_plan = np.asarray(out.velocity, dtype=np.float64).reshape(-1)
                    if v_plan.shape != (3,):
                        raise ConfigurationError(
                            f"planner {local.name!r}: velocity must be (vx, vy, wz), got shape "
                            f"{v_plan.shape}"
                        )
                    requested = None if out.branches is None else np.asarray(out.branches)
                    solve_times.append(float(out.solve_time_s))
                last_command = v_plan if np.isfinite(v_plan).all() else np.zeros(3)
            cmd = mc.step(t, v_plan, state.steer_rad, state.speed_rad_s, dt, requested)
            state = plant.step(cmd, dt)
            log_t[k] = (k + 1) / control_rate_hz
            log_pose[k] = state.pose
            if keep_log:
                log_est[k] = estimate
                log_vplan[k] = v_plan
                log_vcmd[k] = mc.commanded_velocity
                log_vact[k] = state.body_velocity
                log_steer[k] = state.steer_rad
                log_speed[k] = state.speed_rad_s
                log_steer_cmd[k] = cmd.steer_rad
                log_speed_cmd[k] = cmd.speed_rad_s
                log_state[k] = mc.state.value
                log_goal[k] = goal_i
            k_done = k + 1
            if bar is not None and k % 100 == 99:
                bar.update(100 * dt)
    finally:
        if bar is not None:
            bar.close()

    # -- metrics ------------------------------------------------------------------------------
    poses = log_pose[:k_done]
    clearance = costmap.clearance_at(poses[:, :2], "bilinear") if k_done else np.zeros(0)
    gap = clearance - settings.footprint_radius_m
    collisions = count_entries(gap < 0.0)
    times = log_t[:k_done]
    events = mc.events
    if k_done:
        idx = np.clip(np.searchsorted(times, [e.t_s for e in events]), 0, k_done - 1)
        event_poses = poses[idx] if events else np.zeros((0, 3))
    else:
        event_poses = np.zeros((len(events), 3))
    sim_time = float(times[-1]) if k_done else 0.0
    log = None
    if keep_log:
        log = RunLog(
            t_s=times.copy(),
            pose=poses.copy(),
            pose_estimate=log_est[:k_done].copy(),
            velocity_planned=log_vplan[:k_done].copy(),
            velocity_commanded=log_vcmd[:k_done].copy(),
            velocity_actual=log_vact[:k_done].copy(),
            steer_rad=log_steer[:k_done].copy(),
            speed_rad_s=log_speed[:k_done].copy(),
            steer_command_rad=log_steer_cmd[:k_done].copy(),
            speed_command_rad_s=log_speed_cmd[:k_done].copy(),
            flip_state=log_state[:k_done].copy(),
            goal_index=log_goal[:k_done].copy(),
            clearance_m=np.asarray(clearance, dtype=np.float64).copy(),
        )
    policy = mc.policy
    return RunResult(
        scenario=world.name,
        planner=str(getattr(local, "name", type(local).__name__)),
        policy=policy,
        seed=int(seed),
        reached=reached_at is not None,
        goals_reached=goal_i,
        n_goals=n_goals,
        collisions=collisions,
        discontinuities=mc.discontinuities,
        wheel_flips=mc.wheel_flips,
        travel_time_s=float(reached_at) if reached_at is not None else sim_time,
        min_clearance_m=float(np.min(gap)) if k_done else math.inf,
        scrub_m=float(state.scrub_m),
        planner_times_s=np.array(planner_times),
        solve_times_s=np.array(solve_times),
        events=events,
        event_poses=np.asarray(event_poses, dtype=np.float64),
        goal_times_s=tuple(goal_times),
        drive_reversals=mc.drive_reversals,
        invalid_commands=mc.invalid_commands,
        thrash_holds=mc.thrash_holds,
        planner_failures=planner_failures,
        global_plan_failures=global_failures,
        sim_time_s=float(reached_at) if reached_at is not None else sim_time,
        wall_time_s=time.perf_counter() - t_wall0,
        goals=goals,
        paths=tuple(paths),
        log=log,
        world=world,
    )


def _goal_reached(
    goal: Goal, estimate: FloatArray, odometry: FloatArray, last: bool, settings: RunSettings
) -> bool:
    """Return True when the estimated pose satisfies ``goal`` (at rest where required)."""
    dx, dy = estimate[0] - goal.x_m, estimate[1] - goal.y_m
    if dx * dx + dy * dy > goal.xy_tolerance_m**2:
        return False
    if goal.yaw_rad is not None:
        err = (estimate[2] - goal.yaw_rad + math.pi) % (2.0 * math.pi) - math.pi
        if abs(err) > goal.yaw_tolerance_rad:
            return False
    if goal.stop or last:
        speed = math.hypot(float(odometry[0]), float(odometry[1]))
        return (
            speed <= settings.rest_speed_m_s and abs(odometry[2]) <= settings.rest_yaw_rate_rad_s
        )
    return True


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
