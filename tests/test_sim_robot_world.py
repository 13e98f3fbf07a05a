from __future__ import annotations

import math
import threading

import can
import numpy as np
import pytest

from mpc4wis.can.sim_drives import SimulatedDrives
from mpc4wis.errors import ConfigurationError
from mpc4wis.footprint import Footprint
from mpc4wis.model import Robot, WheelCommand
from mpc4wis.planning.interfaces import PlannerContext, PlannerOutput
from mpc4wis.planning.progress import ProgressSettings
from mpc4wis.sim.metrics import count_entries
from mpc4wis.sim.plant import PlantSettings
from mpc4wis.sim.robot_world import RecordingPlant, SimWorld
from mpc4wis.sim.runner import RunSettings, run_closed_loop
from mpc4wis.sim.world import LocalisationNoise

#: Against the wall clock (loops, threads, processes): run apart from parallel tests.
pytestmark = pytest.mark.realtime

ROBOT = Robot.paper()
DT_S = 0.01


class Constant:
    """A planner that always answers the same body velocity."""

    name = "constant"

    def __init__(self, velocity: list[float]) -> None:
        self.velocity = np.asarray(velocity, dtype=float)

    def reset(self, robot: Robot) -> None:
        pass

    def plan(self, context: PlannerContext) -> PlannerOutput:
        return PlannerOutput(velocity=self.velocity)


def _forward() -> WheelCommand:
    return WheelCommand(np.zeros(ROBOT.n_wheels), np.full(ROBOT.n_wheels, 2.0))


@pytest.mark.parametrize("seed", [0, 7])
def test_goals_and_start_are_the_simulators(seed: int) -> None:
    result = run_closed_loop(
        "rectangle", "follow", seed=seed, time_limit_s=0.05, settings=RunSettings(log=False)
    )
    world = SimWorld("rectangle", ROBOT, seed).world
    assert world.goals == result.goals
    assert result.world is not None
    np.testing.assert_array_equal(world.start_pose, result.world.start_pose)
    assert world.goals != SimWorld("rectangle", ROBOT, seed + 1).world.goals  # jittered


def test_the_plant_replays_the_simulators_run_and_metrics() -> None:
    # Straight into a wall with the guard off: a collision the metrics must see as the
    # simulator does, from the same plant noise.
    unguarded = RunSettings(progress=ProgressSettings(enabled=False, guard=False))
    result = run_closed_loop(
        "rectangle",
        Constant([0.0, -0.3, 0.0]),
        "sticky",
        seed=2,
        time_limit_s=8.0,
        settings=unguarded,
    )
    log = result.log
    assert log is not None and result.collisions == 1
    world = SimWorld("rectangle", ROBOT, seed=2)
    for steer, speed in zip(log.steer_command_rad, log.speed_command_rad_s, strict=True):
        world.physics.step(WheelCommand(steer, speed), DT_S)
    t_s, poses = world.trajectory()
    np.testing.assert_array_equal(poses, log.pose)  # bit for bit: same seed, same start
    np.testing.assert_allclose(t_s, log.t_s, rtol=0, atol=1e-9)
    metrics = world.metrics()
    assert metrics["collisions"] == result.collisions
    assert metrics["min_clearance_m"] == result.min_clearance_m
    assert metrics["scrub_m"] == result.scrub_m
    assert metrics["true_pose"] == [float(v) for v in log.pose[-1]]


def test_metrics_by_hand() -> None:
    world = SimWorld("rectangle", ROBOT, seed=1)
    empty = world.metrics()
    assert empty["steps"] == 0 and empty["collisions"] == 0 and empty["distance_m"] == 0.0
    assert empty["min_clearance_m"] == math.inf
    assert empty["true_pose"] == [float(v) for v in world.world.start_pose]
    for _ in range(150):
        world.physics.step(_forward(), DT_S)
    _, poses = world.trajectory()
    gap = ROBOT.footprint.clearance(world.world.costmap, poses)
    path = np.vstack([world.world.start_pose, poses])
    metrics = world.metrics()
    assert metrics["collisions"] == count_entries(gap < 0.0)
    assert metrics["min_clearance_m"] == float(np.min(gap))
    assert metrics["scrub_m"] == world.physics.state.scrub_m > 0.0
    distance = float(np.sum(np.hypot(*np.diff(path[:, :2], axis=0).T)))
    assert metrics["distance_m"] == pytest.approx(distance) and distance > 0.2
    assert metrics["steps"] == 150
    # A circle footprint (as RunSettings.footprint_radius_m) measures with the circle.
    circle = SimWorld("rectangle", ROBOT, seed=1, footprint_radius_m=0.1)
    for _ in range(150):
        circle.physics.step(_forward(), DT_S)
    expected = Footprint.circle(0.1).clearance(circle.world.costmap, circle.trajectory()[1])
    assert circle.metrics()["min_clearance_m"] == float(np.min(expected))
    assert circle.metrics()["min_clearance_m"] != metrics["min_clearance_m"]


def test_the_recording_grows_and_returns_copies() -> None:
    world = SimWorld("rectangle", ROBOT, plant_settings=PlantSettings(physics_dt_s=0.005))
    for _ in range(2100):  # past two doublings of the initial rows
        world.physics.step(_forward(), DT_S)
    t_s, poses = world.trajectory()
    assert t_s.shape == (2100,) and poses.shape == (2100, 3)
    np.testing.assert_allclose(t_s, DT_S * np.arange(1, 2101), atol=1e-9)
    np.testing.assert_array_equal(poses[-1], world.true_pose())
    assert np.all(np.hypot(*np.diff(poses[:, :2], axis=0).T) > 0.0)  # nothing lost in a copy
    t_s[:] = -1.0
    poses[:] = np.nan
    world.true_pose()[:] = np.nan
    again_t, again_poses = world.trajectory()
    assert again_t[0] > 0.0 and np.isfinite(again_poses).all()
    assert np.isfinite(world.true_pose()).all()


def test_readers_beside_a_stepping_thread() -> None:
    world = SimWorld("rectangle", ROBOT, seed=4)
    n_steps = 600
    errors: list[BaseException] = []

    def drive() -> None:
        try:
            for _ in range(n_steps):
                world.physics.step(_forward(), DT_S)
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    thread = threading.Thread(target=drive)
    thread.start()
    seen = 0
    while thread.is_alive() or seen == 0:
        t_s, poses = world.trajectory()
        assert len(t_s) == len(poses) >= seen
        assert np.all(np.diff(t_s) > 0.0)
        assert np.isfinite(world.true_pose()).all()
        assert world.metrics()["steps"] >= len(t_s)
        seen = len(t_s)
    thread.join()
    assert not errors
    assert len(world.trajectory()[0]) == n_steps


def test_the_drives_start_at_the_simulators_start_pose() -> None:
    world = SimWorld("maze", ROBOT, seed=3)
    assert isinstance(world.physics, RecordingPlant)
    with can.Bus(interface="virtual", channel="robot-world-test") as bus:
        drives = SimulatedDrives(bus, ROBOT, physics=world.physics)
        np.testing.assert_array_equal(drives.pose, world.world.start_pose)


def test_pose_source_samples_the_true_pose() -> None:
    world = SimWorld(
        "rectangle",
        ROBOT,
        localisation=LocalisationNoise.none(),
        pose_rate_hz=20.0,
        pose_latency_s=0.02,
    )
    source = world.pose_source(clock_start_s=100.0)
    assert source.poll(100.0) == []  # sampled, not yet released
    fixes = source.poll(100.02)
    assert [f.stamp_s for f in fixes] == [100.0]
    np.testing.assert_array_equal(fixes[0].pose, world.world.start_pose)
    np.testing.assert_array_equal(fixes[0].covariance, np.zeros((3, 3)))
    noisy = SimWorld("rectangle", ROBOT, seed=5).pose_source(clock_start_s=0.0)
    noisy.poll(0.0)
    fix = noisy.poll(0.05)[0]
    noise = LocalisationNoise()
    np.testing.assert_allclose(
        np.diag(fix.covariance), noise.white_std**2 + noise.bias_std**2, rtol=1e-12
    )
    assert 0.0 < np.linalg.norm(fix.pose - world.world.start_pose) < 0.2


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"seed": -1}, "seed"),
        ({"pose_rate_hz": 0.0}, "pose_rate_hz"),
        ({"pose_latency_s": -0.1}, "pose_latency_s"),
        ({"footprint_radius_m": -0.2}, "footprint_radius_m"),
        ({"localisation": "amcl"}, "localisation"),
        ({"plant_settings": {}}, "plant_settings"),
    ],
)
def test_bad_inputs_name_the_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigurationError, match=field):
        SimWorld("rectangle", ROBOT, **kwargs)  # type: ignore[arg-type]


def test_an_unknown_scenario_is_a_configuration_error() -> None:
    with pytest.raises(ConfigurationError):
        SimWorld("no-such-scenario", ROBOT)
