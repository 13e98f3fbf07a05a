"""The plants behind one interface: choose the physics of a run by name.

``kinematic`` is :class:`mpc4wis.sim.plant.Plant` (actuator models, least-squares contact);
``mujoco`` is :class:`mpc4wis.sim.mujoco_plant.MujocoPlant` (a multibody with wheel-floor
contact and the scenario's obstacles as solid geometry; needs the ``mujoco`` extra).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

from numpy.typing import ArrayLike

from mpc4wis.errors import ConfigurationError
from mpc4wis.model import Robot, WheelCommand
from mpc4wis.sim.mujoco_plant import MujocoPlant, MujocoPlantSettings
from mpc4wis.sim.plant import Plant, PlantSettings, PlantState
from mpc4wis.sim.profiles import SimProfile, get_profile

if TYPE_CHECKING:
    from mpc4wis.planning.costmap import OccupancyGrid

__all__ = ["PLANT_NAMES", "PlantLike", "check_plant", "make_plant"]

PLANT_NAMES: tuple[str, ...] = ("kinematic", "mujoco")


class PlantLike(Protocol):
    """What the simulator's loop needs of a plant."""

    @property
    def state(self) -> PlantState:
        """The present state."""
        ...

    def step(self, command: WheelCommand, dt_s: float) -> PlantState:
        """Hold ``command`` for ``dt_s`` seconds and return the new state."""
        ...


def check_plant(plant: str) -> str:
    """Return ``plant`` if it names a plant, else raise :class:`ConfigurationError`."""
    if plant not in PLANT_NAMES:
        raise ConfigurationError(
            f"plant: unknown plant {plant!r}; choose from {', '.join(PLANT_NAMES)}"
        )
    return plant


def make_plant(
    plant: str,
    robot: Robot,
    *,
    seed: int,
    initial_pose: ArrayLike,
    profile: SimProfile | str | None = None,
    settings: PlantSettings | MujocoPlantSettings | None = None,
    grid: OccupancyGrid | None = None,
) -> PlantLike:
    """Return a plant of kind ``plant`` at ``initial_pose``.

    Parameters
    ----------
    plant
        ``"kinematic"`` or ``"mujoco"``.
    robot
        The drive.
    seed
        Seed of the plant's noise.
    initial_pose
        World pose ``(x, y, yaw)`` at t = 0 in [m, m, rad].
    profile
        The profile whose settings the plant takes (None = ``simulation``).
    settings
        Settings of that plant's kind, replacing the profile's.
    grid
        The scenario's occupancy grid (the MuJoCo plant's obstacles; the kinematic plant
        has none, the metrics see the map).

    Raises
    ------
    ConfigurationError
        An unknown plant, or settings of the other kind.
    MujocoUnavailableError
        ``plant="mujoco"`` without the ``mujoco`` package.
    """
    check_plant(plant)
    chosen = get_profile(profile)
    if plant == "kinematic":
        if settings is not None and not isinstance(settings, PlantSettings):
            raise ConfigurationError(
                f"plant_settings: the kinematic plant takes PlantSettings, got "
                f"{type(settings).__name__}"
            )
        return Plant(
            robot,
            chosen.kinematic if settings is None else settings,
            seed=seed,
            initial_pose=initial_pose,
        )
    if settings is not None and not isinstance(settings, MujocoPlantSettings):
        raise ConfigurationError(
            f"plant_settings: the mujoco plant takes MujocoPlantSettings, got "
            f"{type(settings).__name__}"
        )
    return MujocoPlant(
        robot,
        chosen.mujoco if settings is None else settings,
        seed=seed,
        initial_pose=initial_pose,
        grid=grid,
    )
