"""Simulation profiles: the world's parameters as one named choice, for either plant.

A profile sets what the robot's surroundings do to it: the plant's actuator, contact and
noise parameters (kinematic and MuJoCo) and the localisation's errors. The planners'
model of the robot is not touched: a profile makes the world differ from what they
believe, as the physical robot does.

``simulation``
    Today's defaults: the simulator's plant and an AMCL-like localisation in an uncluttered
    room (every shipped result was run with it).
``physical``
    The paper's physical robot, argued from what its authors say distinguishes it from
    their Gazebo runs ("in simulation there is no room clutter that interferes with the
    localization system, wheel-surface interaction is more predictable, and the robot can
    recover from discontinuity crossings more easily and quickly"):

    * *slower recovery*: the brushed steering motor under load repositions at half the
      rate the planners assume (``steer_rate_scale`` 0.5: 1.5 instead of 3 rad/s, so a
      180° flip takes about 2.1 s instead of 1.05 s) with three times the load
      disturbance (cogging, the tyre's scrub torque at rest: MuJoCo's torsional friction
      1.5× the default);
    * *less predictable wheel-surface interaction*: slip noise three times the
      simulation's and, on MuJoCo, each wheel's friction drawn with a 15 % spread per
      run and a lower mean (0.7, a smooth lab floor);
    * *clutter-disturbed localisation*: AMCL jitter doubled (2 cm, 0.6°) and a slowly
      varying bias 2.5× larger (5 cm, 1.7°) with a longer correlation time (10 s: the
      filter locks onto furniture for a while).

    These are estimates, not measurements of the paper's robot; the trends of its
    Table III, not its absolute numbers, are what a reproduction can check.
"""

from __future__ import annotations

from dataclasses import dataclass

from mpc4wis.errors import ConfigurationError
from mpc4wis.sim.mujoco_plant import MujocoPlantSettings
from mpc4wis.sim.plant import PlantSettings
from mpc4wis.sim.world import LocalisationNoise

__all__ = ["PROFILE_NAMES", "SimProfile", "get_profile"]


@dataclass(frozen=True)
class SimProfile:
    """The world's parameters under one name.

    Attributes
    ----------
    name
        The profile's name (``simulation``, ``physical``).
    description
        One line saying what it models.
    kinematic
        Settings of the kinematic plant (:class:`~mpc4wis.sim.plant.Plant`).
    mujoco
        Settings of the MuJoCo plant (:class:`~mpc4wis.sim.mujoco_plant.MujocoPlant`).
    localisation
        The localisation's errors.
    """

    name: str
    description: str
    kinematic: PlantSettings
    mujoco: MujocoPlantSettings
    localisation: LocalisationNoise


def _simulation() -> SimProfile:
    return SimProfile(
        "simulation",
        "the simulator's defaults: an uncluttered room, predictable floor, nominal steering",
        PlantSettings(),
        MujocoPlantSettings(),
        LocalisationNoise(),
    )


def _physical() -> SimProfile:
    base = PlantSettings()
    return SimProfile(
        "physical",
        "the paper's physical robot: steering at half rate under load, a less predictable "
        "floor, localisation disturbed by clutter",
        PlantSettings(
            steer_rate_scale=0.5,
            steer_duty_noise_std=3.0 * base.steer_duty_noise_std,
            slip_longitudinal_std=3.0 * base.slip_longitudinal_std,
            slip_lateral_std=3.0 * base.slip_lateral_std,
            slip_floor_m_s=2.0 * base.slip_floor_m_s,
            drive_speed_noise_std_rad_s=2.0 * base.drive_speed_noise_std_rad_s,
        ),
        MujocoPlantSettings(
            steer_rate_scale=0.5,
            friction_slide=0.7,
            friction_torsion_m=1.5 * MujocoPlantSettings.friction_torsion_m,
            friction_std=0.15,
            steer_torque_noise_std_nm=3.0 * MujocoPlantSettings.steer_torque_noise_std_nm,
            drive_torque_noise_std_nm=3.0 * MujocoPlantSettings.drive_torque_noise_std_nm,
        ),
        LocalisationNoise(
            xy_std_m=0.02,
            yaw_std_rad=0.01,
            bias_xy_std_m=0.05,
            bias_yaw_std_rad=0.03,
            bias_time_constant_s=10.0,
        ),
    )


_PROFILES = {"simulation": _simulation, "physical": _physical}
PROFILE_NAMES: tuple[str, ...] = tuple(_PROFILES)


def get_profile(profile: SimProfile | str | None) -> SimProfile:
    """Return the profile named ``profile`` (None = ``simulation``; a profile as it is).

    Raises
    ------
    ConfigurationError
        An unknown name.
    """
    if isinstance(profile, SimProfile):
        return profile
    name = "simulation" if profile is None else profile
    if name not in _PROFILES:
        raise ConfigurationError(
            f"profile: unknown profile {name!r}; choose from {', '.join(PROFILE_NAMES)}"
        )
    return _PROFILES[name]()
