"""The simulator's world around the real-time loop's simulated drives.

``mpc4wis simulate`` runs the navigation stack on the simulated clock against a plant in a
jittered scenario. :class:`SimWorld` builds the same world for the CAN loop's
:class:`~mpc4wis.can.sim_drives.SimulatedDrives`: the same seed gives the same jittered
goals and start pose, the same plant noise and the same localisation noise as
:func:`~mpc4wis.sim.runner.run_closed_loop`, so an autonomous run on simulated drives can
be compared with the simulator's run of that seed::

    drives (their thread) ──► RecordingPlant.step ──► true poses (recorded)
                                                          │
    loop ◄── SimulatedPoseSource (rate, latency, noise) ◄─┘
    metrics (collisions, clearance, scrub) ◄── recorded true poses + scenario costmap

The plant is wrapped in a :class:`RecordingPlant` that keeps every true pose it reaches, so
that :meth:`SimWorld.metrics` measures the run as the simulator measures its runs.
"""

from __future__ import annotations

import math
import threading
from pathlib import Path
from typing import Any

import numpy as np

from mpc4wis.errors import ConfigurationError, check_non_negative, check_positive
from mpc4wis.footprint import Footprint
from mpc4wis.geometry import FloatArray
from mpc4wis.model import Robot, WheelCommand
from mpc4wis.sim.localisation import SimulatedPoseSource
from mpc4wis.sim.metrics import count_entries
from mpc4wis.sim.mujoco_plant import MujocoPlantSettings
from mpc4wis.sim.plant import PlantSettings, PlantState
from mpc4wis.sim.plants import PlantLike, check_plant, make_plant
from mpc4wis.sim.profiles import SimProfile, get_profile
from mpc4wis.sim.runner import _scenario
from mpc4wis.sim.scenarios import Scenario
from mpc4wis.sim.world import LocalisationNoise, Localiser

__all__ = ["RecordingPlant", "SimWorld", "jittered_scenario"]

#: Rows the recording starts with (10 s at the drives' 100 Hz encoder rate).
_INITIAL_ROWS = 1024


class RecordingPlant:
    """A plant that records the time and true pose after every step (thread-safe).

    It is a ``mpc4wis.can.sim_drives.Physics``: the drives step it from their thread while
    others read its state, pose and recording.

    Parameters
    ----------
    plant
        The plant to step (owned by the wrapper from now on: step it only through here).
    """

    def __init__(self, plant: PlantLike) -> None:
        self._plant = plant
        self._lock = threading.Lock()
        self._t = np.zeros(_INITIAL_ROWS)
        self._pose = np.zeros((_INITIAL_ROWS, 3))
        self._n = 0

    @property
    def state(self) -> PlantState:
        """The present plant state (an immutable snapshot)."""
        with self._lock:
            return self._plant.state

    def step(self, command: WheelCommand, dt_s: float) -> PlantState:
        """Hold ``command`` for ``dt_s`` seconds, record the new pose and return the state."""
        with self._lock:
            state = self._plant.step(command, dt_s)
            if self._n == len(self._t):
                self._grow()
            self._t[self._n] = state.t_s
            self._pose[self._n] = state.pose
            self._n += 1
            return state

    def _grow(self) -> None:
        """Double the recording's capacity (under the lock)."""
        rows = 2 * len(self._t)
        t, pose = np.zeros(rows), np.zeros((rows, 3))
        t[: self._n] = self._t[: self._n]
        pose[: self._n] = self._pose[: self._n]
        self._t, self._pose = t, pose

    def pose(self) -> FloatArray:
        """Return a copy (3,) of the true pose ``(x, y, yaw)`` in [m, m, rad]."""
        with self._lock:
            return np.array(self._plant.state.pose, dtype=np.float64)

    def recording(self) -> tuple[FloatArray, FloatArray, float]:
        """Return copies of the step times (K,) [s], the poses (K, 3) and the scrub [m]."""
        with self._lock:
            n = self._n
            return self._t[:n].copy(), self._pose[:n].copy(), float(self._plant.state.scrub_m)


def jittered_scenario(scenario: Scenario | str | Path, seed: int) -> Scenario:
    """Return the scenario as ``simulate`` runs it with ``seed`` (its goals jittered).

    The same share of the seed as :class:`SimWorld` and
    :func:`~mpc4wis.sim.runner.run_closed_loop` use, so a loop in another process than
    the simulated drives plans to the goals the drives' world has.
    """
    seq_jitter = np.random.SeedSequence(int(seed)).spawn(4)[0]
    return _scenario(scenario).jittered(np.random.default_rng(seq_jitter))


class SimWorld:
    """A scenario's world for simulated drives, seeded as the simulator seeds a run.

    Parameters
    ----------
    scenario
        A :class:`Scenario`, a shipped scenario name or the path of a scenario file.
    robot
        The drive (its footprint measures collisions and clearance).
    seed
        Seed of the world, split as :func:`~mpc4wis.sim.runner.run_closed_loop` splits it:
        goal jitter, plant noise, localisation (the odometry's share is not used here: the
        loop computes odometry from the drives' encoders).
    plant_settings
        Actuator and noise parameters of the plant, of its kind (None = the profile's).
    localisation
        Localisation-noise model (None = the profile's, else the simulator's default).
    pose_rate_hz
        Rate of the localisation's fixes in [Hz].
    pose_latency_s
        Delay of each fix after its sample in [s].
    footprint_radius_m
        None: the robot's footprint measures the clearance; a radius in [m]: a circle
        (as ``RunSettings.footprint_radius_m``).
    plant
        The physics, ``"kinematic"`` or ``"mujoco"`` (:mod:`mpc4wis.sim.plants`).
    profile
        The world's profile (:mod:`mpc4wis.sim.profiles`; None = ``simulation``).

    Attributes
    ----------
    world
        The jittered scenario (goals and start pose as ``simulate`` has them for the seed).
    robot
        The drive.
    physics
        The plant at the world's start pose, recording its true poses; hand it to
        ``SimulatedDrives(..., physics=world.physics)``.
    localiser
        The localisation's stateful estimator (shared by every :meth:`pose_source`).
    footprint
        The footprint the metrics use.
    """

    def __init__(
        self,
        scenario: Scenario | str | Path,
        robot: Robot,
        seed: int = 0,
        *,
        plant_settings: PlantSettings | MujocoPlantSettings | None = None,
        localisation: LocalisationNoise | None = None,
        pose_rate_hz: float = 10.0,
        pose_latency_s: float = 0.05,
        footprint_radius_m: float | None = None,
        plant: str = "kinematic",
        profile: SimProfile | str | None = None,
    ) -> None:
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ConfigurationError(f"seed: expected an integer >= 0, got {seed!r}")
        if not isinstance(robot, Robot):
            raise ConfigurationError(f"robot: expected a Robot, got {type(robot)!r}")
        check_plant(plant)
        chosen = get_profile(profile)
        noise = chosen.localisation if localisation is None else localisation
        if not isinstance(noise, LocalisationNoise):
            raise ConfigurationError(
                f"localisation: expected a LocalisationNoise or None, got {type(noise)!r}"
            )
        self.pose_rate_hz = check_positive(pose_rate_hz, "pose_rate_hz")
        self.pose_latency_s = check_non_negative(pose_latency_s, "pose_latency_s")
        if footprint_radius_m is None:
            self.footprint: Footprint = robot.footprint
        else:
            self.footprint = Footprint.circle(
                check_positive(footprint_radius_m, "footprint_radius_m")
            )
        base = _scenario(scenario)
        # The runner's split: jitter, plant, localisation, odometry.
        seq_jitter, seq_plant, seq_loc, _ = np.random.SeedSequence(int(seed)).spawn(4)
        self.seed = int(seed)
        self.world: Scenario = base.jittered(np.random.default_rng(seq_jitter))
        self.robot = robot
        self.plant = plant
        self.profile = chosen.name
        self.physics = RecordingPlant(
            make_plant(
                plant,
                robot,
                seed=int(seq_plant.generate_state(1)[0]),
                initial_pose=self.world.start_pose,
                profile=chosen,
                settings=plant_settings,
                grid=self.world.costmap.grid,
            )
        )
        self.localiser: Localiser = noise.localiser(np.random.default_rng(seq_loc))

    def pose_source(self, clock_start_s: float | None = None) -> SimulatedPoseSource:
        """Return the localisation's fixes of the true pose, at the world's rate and latency.

        Parameters
        ----------
        clock_start_s
            Time of the first sample on the caller's clock in [s]; None = the first poll.
        """
        return SimulatedPoseSource(
            self.true_pose,
            self.localiser,
            rate_hz=self.pose_rate_hz,
            latency_s=self.pose_latency_s,
            start_s=clock_start_s,
        )

    def true_pose(self) -> FloatArray:
        """Return a copy (3,) of the true pose ``(x, y, yaw)`` in [m, m, rad]."""
        return self.physics.pose()

    def trajectory(self) -> tuple[FloatArray, FloatArray]:
        """Return copies of the plant times (K,) [s] and true poses (K, 3) after each step."""
        t_s, poses, _ = self.physics.recording()
        return t_s, poses

    def metrics(self) -> dict[str, Any]:
        """Return the run's metrics from the true poses, as the simulator computes them.

        Returns
        -------
        dict
            ``collisions`` (entries into contact of the footprint), ``min_clearance_m``
            (smallest footprint clearance, ``inf`` before the first step), ``scrub_m``
            (the plant's integrated scrub), ``distance_m`` (path length from the start
            pose), ``true_pose`` (the present pose as a list) and ``steps``.
        """
        _, poses, scrub_m = self.physics.recording()
        k = len(poses)
        gap = self.footprint.clearance(self.world.costmap, poses) if k else np.zeros(0)
        path = np.vstack([self.world.start_pose[None, :], poses])
        steps = np.diff(path[:, :2], axis=0)
        pose = path[-1]
        return {
            "collisions": count_entries(gap < 0.0),
            "min_clearance_m": float(np.min(gap)) if k else math.inf,
            "scrub_m": scrub_m,
            "distance_m": float(np.sum(np.hypot(steps[:, 0], steps[:, 1]))),
            "true_pose": [float(v) for v in pose],
            "steps": k,
        }
