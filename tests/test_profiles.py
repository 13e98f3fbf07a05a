import pytest

from mpc4wis.errors import ConfigurationError
from mpc4wis.sim.mujoco_plant import MujocoPlantSettings
from mpc4wis.sim.plant import PlantSettings
from mpc4wis.sim.profiles import PROFILE_NAMES, SimProfile, get_profile
from mpc4wis.sim.world import LocalisationNoise


def test_simulation_is_the_default_and_todays_settings() -> None:
    profile = get_profile(None)
    assert profile.name == "simulation"
    assert profile.kinematic == PlantSettings()
    assert profile.mujoco == MujocoPlantSettings()
    assert profile.localisation == LocalisationNoise()


def test_physical_is_slower_noisier_and_less_certain() -> None:
    sim, phys = get_profile("simulation"), get_profile("physical")
    assert phys.kinematic.steer_rate_scale < sim.kinematic.steer_rate_scale
    assert phys.mujoco.steer_rate_scale < sim.mujoco.steer_rate_scale
    assert phys.kinematic.slip_lateral_std > sim.kinematic.slip_lateral_std
    assert phys.mujoco.friction_std > sim.mujoco.friction_std
    assert phys.localisation.xy_std_m > sim.localisation.xy_std_m
    assert phys.localisation.bias_xy_std_m > sim.localisation.bias_xy_std_m


def test_a_profile_object_passes_through() -> None:
    custom = SimProfile(
        "lab", "a test", PlantSettings(), MujocoPlantSettings(), LocalisationNoise.none()
    )
    assert get_profile(custom) is custom


def test_an_unknown_profile_names_the_choices() -> None:
    with pytest.raises(ConfigurationError, match=", ".join(PROFILE_NAMES)):
        get_profile("gazebo")
