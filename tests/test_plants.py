import numpy as np
import pytest

from mpc4wis.cli.common import PLANT_CHOICES, PROFILE_CHOICES
from mpc4wis.errors import ConfigurationError
from mpc4wis.model import Robot, WheelCommand
from mpc4wis.sim.mujoco_plant import MujocoPlant, MujocoPlantSettings
from mpc4wis.sim.plant import Plant, PlantSettings
from mpc4wis.sim.plants import PLANT_NAMES, check_plant, make_plant
from mpc4wis.sim.profiles import PROFILE_NAMES, get_profile
from mpc4wis.sim.runner import run_closed_loop
from mpc4wis.sim.scenarios import load_scenario


def test_the_command_line_offers_exactly_the_plants_and_profiles() -> None:
    assert PLANT_CHOICES == PLANT_NAMES
    assert PROFILE_CHOICES == PROFILE_NAMES


@pytest.mark.parametrize(("name", "kind"), [("kinematic", Plant), ("mujoco", MujocoPlant)])
def test_make_plant_returns_the_kind_at_the_pose(name: str, kind: type) -> None:
    plant = make_plant(name, Robot.paper(), seed=3, initial_pose=(1.0, -2.0, 0.5))
    assert isinstance(plant, kind)
    np.testing.assert_allclose(plant.state.pose, [1.0, -2.0, 0.5], atol=1e-9)


def test_make_plant_takes_the_profiles_settings() -> None:
    physical = get_profile("physical")
    kin = make_plant(
        "kinematic", Robot.paper(), seed=0, initial_pose=(0, 0, 0), profile="physical"
    )
    assert isinstance(kin, Plant) and kin.settings == physical.kinematic
    mj = make_plant("mujoco", Robot.paper(), seed=0, initial_pose=(0, 0, 0), profile=physical)
    assert isinstance(mj, MujocoPlant) and mj.settings == physical.mujoco


def test_make_plant_puts_the_grid_into_the_mujoco_model() -> None:
    grid = load_scenario("maze").costmap.grid
    plain = make_plant("mujoco", Robot.paper(), seed=0, initial_pose=(0, 0, 0))
    walled = make_plant("mujoco", Robot.paper(), seed=0, initial_pose=(0, 0, 0), grid=grid)
    assert isinstance(plain, MujocoPlant) and isinstance(walled, MujocoPlant)
    assert walled.model.ngeom > plain.model.ngeom + 4


@pytest.mark.parametrize(
    ("plant", "settings", "words"),
    [
        ("kinematic", MujocoPlantSettings(), "takes PlantSettings"),
        ("mujoco", PlantSettings(), "takes MujocoPlantSettings"),
        ("gazebo", None, "unknown plant 'gazebo'"),
    ],
)
def test_make_plant_refuses_a_mismatch(plant: str, settings: object, words: str) -> None:
    with pytest.raises(ConfigurationError, match=words):
        make_plant(plant, Robot.paper(), seed=0, initial_pose=(0, 0, 0), settings=settings)  # type: ignore[arg-type]


def test_check_plant_names_the_choices() -> None:
    assert check_plant("mujoco") == "mujoco"
    with pytest.raises(ConfigurationError, match="kinematic, mujoco"):
        check_plant("bullet")


def test_the_physical_profile_slows_the_steering_of_both_plants() -> None:
    robot = Robot.paper()
    turned = {}
    for profile in ("simulation", "physical"):
        for kind in PLANT_NAMES:
            plant = make_plant(kind, robot, seed=0, initial_pose=(0, 0, 0), profile=profile)
            cmd = WheelCommand(np.full(4, 1.5), np.zeros(4))
            for _ in range(20):  # 0.2 s: the set-point still ramps (3 rad/s reach 0.6 rad)
                state = plant.step(cmd, 0.01)
            turned[(profile, kind)] = float(np.mean(state.steer_rad))
    for kind in PLANT_NAMES:
        ratio = turned[("physical", kind)] / turned[("simulation", kind)]
        # half the rate, so about half the angle after 0.2 s (servo lag moves it a little)
        assert 0.35 < ratio < 0.65, (kind, turned)


def test_a_run_names_its_plant_and_profile() -> None:
    result = run_closed_loop(
        "rectangle", "follow", seed=0, time_limit_s=2.0, plant="mujoco", profile="physical"
    )
    summary = result.summary(timings=False)
    assert (summary["plant"], summary["profile"]) == ("mujoco", "physical")
    assert result.sim_time_s == pytest.approx(2.0)
    assert result.log is not None and np.isfinite(result.log.pose).all()


def test_the_simulation_profile_changes_nothing() -> None:
    plain = run_closed_loop("rectangle", "follow", seed=1, time_limit_s=3.0)
    named = run_closed_loop("rectangle", "follow", seed=1, time_limit_s=3.0, profile="simulation")
    assert plain.log is not None and named.log is not None
    np.testing.assert_array_equal(plain.log.pose, named.log.pose)
    np.testing.assert_array_equal(plain.log.pose_estimate, named.log.pose_estimate)
