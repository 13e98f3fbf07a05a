"""A second, independent plant: the drive as a MuJoCo multibody with wheel-floor contact.

:func:`build_mjcf` writes an MJCF model of any :class:`~mpc4wis.model.Robot` (pure: a
string out, no I/O); :class:`MujocoPlant` steps it behind the interface of
:class:`mpc4wis.sim.plant.Plant` (wheel commands in, :class:`~mpc4wis.sim.plant.PlantState`
out), so the simulator's loop, the sweeps and the CAN loop's simulated drives run on
either.

The model
---------
* a **chassis**: a free body, its collision shape the robot's footprint (the wheels' hull
  grown by ``Robot.footprint_margin_m``) extruded to ``chassis_height_m``, its mass
  ``chassis_mass_kg`` spread uniformly over that prism;
* per wheel a **steering hinge** about the vertical through the wheel's position, limited
  to the wheel's hard range, driven by a position servo (``kp``, ``kv``, a torque limit)
  whose set-point is ramped at ``Robot.max_steer_rate_rad_s`` (times
  ``steer_rate_scale``) as a drive's trajectory generator does, and reflected rotor
  inertia (``armature``);
* per wheel a **wheel hinge** about its axle with a velocity servo (gain, torque limit)
  whose set-point is clipped at ``Robot.max_wheel_speed_rad_s`` and ramped at the drive's
  acceleration limit;
* **contact**: each wheel is a cylinder on the floor plane, ``condim = 4`` (sliding
  friction in the contact plane and torsional friction about the normal, so that steering
  at rest scrubs against the floor, and rolling resistance left out); the chassis collides
  with the scenario's walls, posts and pillars (its occupied cells merged into boxes) and
  with the map's border, the wheels only with the floor.

Friction defaults and their sources: sliding 0.8 (rubber on dry concrete or linoleum,
0.6-0.9 in engineering tables); torsional 0.008 m, MuJoCo's torsional coefficient being
a length (torque = coefficient × normal force): for a circular contact patch of radius
``a`` the torsional torque of Coulomb friction is (2/3) μ a N, with a ≈ 15 mm for a
160 mm hub wheel under ~30 N, ≈ 0.008 m; MuJoCo's own defaults are 1, 0.005, 0.0001
(documentation of ``geom/@friction``, ``@condim``).

Randomness (seeded): each wheel's friction is scaled by ``1 + friction_std · N(0, 1)``
once per run (surface variance), and white torques of ``steer_torque_noise_std_nm`` /
``drive_torque_noise_std_nm`` act on the steering and wheel hinges every physics step.
MuJoCo itself is deterministic: the same seed gives the same run.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from mpc4wis.errors import ConfigurationError, Mpc4wisError, check_fields
from mpc4wis.geometry import FloatArray, wrap_angle
from mpc4wis.model import Robot, WheelCommand
from mpc4wis.sim.mujoco_kernels import ramp_controls, slip_speeds
from mpc4wis.sim.plant import (
    PlantState,
    body_limit_wheel_accel_m_s2,
    command_arrays,
    initial_pose_array,
    initial_steer,
    read_only,
)

if TYPE_CHECKING:
    from mpc4wis.planning.costmap import OccupancyGrid

__all__ = [
    "DEFAULT_DRIVE_KV_NMS_RAD",
    "MujocoPlant",
    "MujocoPlantSettings",
    "MujocoUnavailableError",
    "build_mjcf",
    "drive_gain",
    "free_joint_qpos",
    "mujoco_available",
    "obstacle_boxes",
    "require_mujoco",
]


class MujocoUnavailableError(Mpc4wisError, ImportError):
    """The ``mujoco`` package is not installed (``pip install .[mujoco]``)."""


def mujoco_available() -> bool:
    """Return True when the ``mujoco`` package imports."""
    try:
        require_mujoco()
    except MujocoUnavailableError:
        return False
    return True


def require_mujoco() -> Any:
    """Return the ``mujoco`` module, or raise :class:`MujocoUnavailableError` saying how."""
    try:
        import mujoco
    except ImportError as exc:
        raise MujocoUnavailableError(
            "plant 'mujoco' needs the mujoco package: pip install '.[mujoco]' (or "
            "pip install 'mujoco>=3.2'); the kinematic plant (--plant kinematic) needs nothing"
        ) from exc
    except RuntimeError as exc:  # mujoco refuses an unknown MUJOCO_GL at import
        raise MujocoUnavailableError(
            f"mujoco did not start: {exc} (MUJOCO_GL is "
            f"{os.environ.get('MUJOCO_GL')!r}; unset it, or set egl, osmesa or glfw)"
        ) from exc
    return mujoco


@dataclass(frozen=True)
class MujocoPlantSettings:
    """Masses, servos, contact and noise of the MuJoCo plant.

    Parameters
    ----------
    timestep_s
        MuJoCo's physics step in [s] (semi-implicit ``Euler`` integrator);
        :meth:`MujocoPlant.step` splits its period into steps of at most this length. Not
        ``implicitfast``: MuJoCo's implicit integrators size the contact impulses for the
        inertia without the servos' ``timestep · kv``, so a driven wheel lags its contact
        and the chassis outruns its wheels (by 15 % while accelerating, at 2 ms and the
        default gains). Euler treats the servo gains explicitly: a wheel off the floor
        stays stable while ``timestep_s · drive_kv_nms_rad`` is under twice its axle
        inertia, ``wheel_mass_kg · r²`` (3.8e-3 kg m² for the paper's wheels: a gain under
        1.9 N m s/rad at 2 ms).
    chassis_mass_kg
        Mass of the chassis in [kg] (without the wheels).
    chassis_height_m
        Height of the chassis prism in [m]; it starts at the axles' height.
    wheel_mass_kg
        Mass of one wheel (hub motor included) in [kg].
    wheel_width_m
        Width of a wheel's cylinder in [m].
    steer_kp_nm_rad, steer_kv_nms_rad
        Position servo of a steering hinge: torque per error in [N m/rad] and per error rate
        in [N m s/rad].
    steer_torque_limit_nm
        Largest steering torque in [N m].
    steer_armature_kgm2
        Reflected rotor inertia of the steering motor and gearbox in [kg m²].
    steer_damping_nms_rad
        Viscous friction of the steering gearbox in [N m s/rad].
    steer_rate_scale
        The steering set-point's ramp as a multiple of ``Robot.max_steer_rate_rad_s``
        (below 1: a drive slower than the planner believes).
    drive_kv_nms_rad
        Velocity servo of a wheel hinge: torque per speed error in [N m s/rad]. None = 1.5,
        capped at 80 % of what the Euler step keeps stable for the robot's wheel
        (:func:`drive_gain`: a lighter or smaller wheel than the paper's gets a lower gain).
    drive_torque_limit_nm
        Largest wheel torque in [N m].
    drive_max_accel_m_s2
        Ramp of the wheel-speed set-point as a rim acceleration in [m/s²]; None = the
        largest wheel acceleration the robot's ``max_body_accel`` can ask for.
    friction_slide, friction_torsion_m, friction_roll_m
        Wheel-floor friction: sliding coefficient, torsional coefficient in [m], rolling
        coefficient in [m] (used only with ``condim`` 6).
    condim
        Contact dimensionality of the wheels (3: sliding only, 4: + torsion, 6: + rolling).
    friction_std
        Relative standard deviation of each wheel's friction, drawn once per run.
    steer_torque_noise_std_nm, drive_torque_noise_std_nm
        Standard deviations of white torques on the steering and wheel hinges per physics
        step in [N m] (cogging, load, floor unevenness).
    """

    timestep_s: float = 0.002
    chassis_mass_kg: float = 12.0
    chassis_height_m: float = 0.1
    wheel_mass_kg: float = 0.6
    wheel_width_m: float = 0.04
    steer_kp_nm_rad: float = 30.0
    steer_kv_nms_rad: float = 1.0
    steer_torque_limit_nm: float = 6.0
    steer_armature_kgm2: float = 0.01
    steer_damping_nms_rad: float = 0.05
    steer_rate_scale: float = 1.0
    drive_kv_nms_rad: float | None = None
    drive_torque_limit_nm: float = 3.0
    drive_max_accel_m_s2: float | None = None
    friction_slide: float = 0.8
    friction_torsion_m: float = 0.008
    friction_roll_m: float = 0.0001
    condim: int = 4
    friction_std: float = 0.0
    steer_torque_noise_std_nm: float = 0.02
    drive_torque_noise_std_nm: float = 0.005

    def __post_init__(self) -> None:
        check_fields(
            self,
            positive=(
                "timestep_s",
                "chassis_mass_kg",
                "chassis_height_m",
                "wheel_mass_kg",
                "wheel_width_m",
                "steer_kp_nm_rad",
                "steer_torque_limit_nm",
                "steer_armature_kgm2",
                "steer_rate_scale",
                "drive_torque_limit_nm",
                "friction_slide",
            ),
            non_negative=(
                "steer_kv_nms_rad",
                "steer_damping_nms_rad",
                "friction_torsion_m",
                "friction_roll_m",
                "friction_std",
                "steer_torque_noise_std_nm",
                "drive_torque_noise_std_nm",
            ),
        )
        if self.timestep_s > 0.005:
            raise ConfigurationError(
                f"timestep_s: {self.timestep_s} s is too coarse for stiff wheel contact; "
                "use 0.001-0.002 s"
            )
        # An integer: the MJCF attribute refuses 4.0, which `in (3, 4, 6)` lets through.
        if not isinstance(self.condim, int | np.integer) or self.condim not in (3, 4, 6):
            raise ConfigurationError(f"condim: expected 3, 4 or 6, got {self.condim!r}")
        gain = self.drive_kv_nms_rad
        if gain is not None and not (math.isfinite(gain) and gain > 0):
            raise ConfigurationError(
                f"drive_kv_nms_rad: must be positive or None (derived), got {gain!r}"
            )
        accel = self.drive_max_accel_m_s2
        if accel is not None and not (math.isfinite(accel) and accel > 0):
            raise ConfigurationError(
                f"drive_max_accel_m_s2: must be positive or None (derived), got {accel!r}"
            )

    @classmethod
    def noiseless(cls, **overrides: Any) -> MujocoPlantSettings:
        """Return settings with every noise source switched off (and ``overrides``)."""
        values: dict[str, Any] = {
            "friction_std": 0.0,
            "steer_torque_noise_std_nm": 0.0,
            "drive_torque_noise_std_nm": 0.0,
        }
        values.update(overrides)
        return cls(**values)


# ---------------------------------------------------------------------------------------
# The model (pure)
# ---------------------------------------------------------------------------------------
def obstacle_boxes(grid: OccupancyGrid) -> FloatArray:
    """Return the occupied cells of ``grid`` merged into axis-aligned boxes.

    Runs of occupied cells in a row are merged, then runs with the same columns in
    consecutive rows; the result covers exactly the occupied cells.

    Returns
    -------
    ndarray
        (B, 4) boxes ``(x_min, y_min, x_max, y_max)`` in [m].
    """
    occ = np.asarray(grid.occupied, dtype=bool)
    h, w = occ.shape
    padded = np.zeros((h, w + 2), dtype=np.int8)
    padded[:, 1:-1] = occ
    edges = np.diff(padded, axis=1)
    rows_on, cols_on = np.nonzero(edges == 1)
    _, cols_off = np.nonzero(edges == -1)  # same row order: every run has an end
    open_runs: dict[tuple[int, int], int] = {}  # (c0, c1) -> first row
    boxes: list[tuple[int, int, int, int]] = []
    by_row: dict[int, list[tuple[int, int]]] = {}
    for r, c0, c1 in zip(rows_on.tolist(), cols_on.tolist(), cols_off.tolist(), strict=True):
        by_row.setdefault(r, []).append((c0, c1))
    for r in range(h + 1):
        runs = set(by_row.get(r, ()))
        for run in [k for k in open_runs if k not in runs]:
            boxes.append((open_runs.pop(run), run[0], r, run[1]))
        for run in runs:
            open_runs.setdefault(run, r)
    res = grid.resolution_m
    x0, y0 = float(grid.origin_m[0]), float(grid.origin_m[1])
    out = np.array(
        [[x0 + c0 * res, y0 + r0 * res, x0 + c1 * res, y0 + r1 * res] for r0, c0, r1, c1 in boxes],
        dtype=np.float64,
    ).reshape(-1, 4)
    return out


def _chassis_vertices(robot: Robot, height_m: float) -> FloatArray:
    """Return the vertices (2P, 3) of the footprint prism (the hull grown by the margin)."""
    fp = robot.footprint
    hull = np.asarray(fp.hull_m, dtype=np.float64)
    angles = np.linspace(0.0, 2.0 * math.pi, 16, endpoint=False)
    ring = fp.margin_m * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    outline = (hull[:, None, :] + ring[None, :, :]).reshape(-1, 2)
    if fp.margin_m == 0.0 and len(hull) < 3:
        raise ConfigurationError(
            "robot: the chassis needs an area; give footprint_margin_m > 0 for a robot whose "
            "wheels lie on a line"
        )
    low = np.column_stack([outline, np.zeros(len(outline))])
    high = np.column_stack([outline, np.full(len(outline), height_m)])
    return np.vstack([low, high])


#: Radius of a support caster in [m].
_CASTER_RADIUS_M = 0.02


def _casters(robot: Robot) -> list[str]:
    """Return two frictionless ball casters for a robot whose wheels lie on one line.

    Nothing else holds such a robot up across its wheel line (the chassis does not touch
    the floor), and with the wheels steered across the line it tips over; a real
    two-wheel swerve base has casters there. Balls on the footprint's edge, either side of
    the line through the centroid, touching the floor; ``condim`` 1 with priority over
    the floor's (a contact takes the larger ``condim`` of its geoms otherwise): they
    carry load and never steer; massless, so that the chassis weighs what the settings
    say. None for a robot whose wheels span an area.
    """
    wheels = np.asarray(robot.wheel_positions_m, dtype=np.float64)
    centred = wheels - wheels.mean(axis=0)
    _, sv, vt = np.linalg.svd(centred, full_matrices=True)
    if len(wheels) >= 3 and sv[1] > 1e-6 * max(1.0, float(sv[0])):
        return []
    normal = vt[1] if len(wheels) > 1 else np.array([0.0, 1.0])
    fp = robot.footprint
    reach = float(np.max(np.abs(np.asarray(fp.hull_m) @ normal))) + fp.margin_m
    offset = max(reach - _CASTER_RADIUS_M, _CASTER_RADIUS_M)
    z = _CASTER_RADIUS_M - float(robot.wheel_radius_m)
    centre = wheels.mean(axis=0)
    out = []
    for k, sign in enumerate((1.0, -1.0)):
        x, y = centre + sign * offset * normal
        out.append(
            f'      <geom name="caster{k}" type="sphere" size="{_CASTER_RADIUS_M}" '
            f'pos="{x:.6g} {y:.6g} {z:.6g}" mass="0" condim="1" priority="1" '
            'contype="1" conaffinity="0" rgba="0.3 0.3 0.3 1"/>'
        )
    return out


def _fmt(values: ArrayLike) -> str:
    return " ".join(f"{float(v):.6g}" for v in np.ravel(values))


#: The drive servo's gain when the settings leave it to the robot, [N m s/rad].
DEFAULT_DRIVE_KV_NMS_RAD = 1.5
#: The largest share of the Euler step's stability bound a derived drive gain takes.
_DRIVE_KV_SHARE = 0.8


def drive_gain(robot: Robot, settings: MujocoPlantSettings) -> float:
    """Return the wheels' velocity-servo gain in [N m s/rad] for ``robot``.

    The explicit ``settings.drive_kv_nms_rad``, checked; None: 1.5 N m s/rad capped at
    80 % of the Euler step's bound (the paper's wheels keep 1.5).

    Raises
    ------
    ConfigurationError
        An explicit gain with ``timestep_s · drive_kv_nms_rad`` at or above twice the
        wheel's axle inertia: the Euler step would make a lifted or sliding wheel's speed
        servo oscillate.
    """
    radius = float(robot.wheel_radius_m)
    twice_inertia = settings.wheel_mass_kg * radius * radius  # 2 × (m r² / 2) about the axle
    bound = twice_inertia / settings.timestep_s
    gain = settings.drive_kv_nms_rad
    if gain is None:
        return min(DEFAULT_DRIVE_KV_NMS_RAD, _DRIVE_KV_SHARE * bound)
    if gain >= bound:
        raise ConfigurationError(
            f"drive_kv_nms_rad: {gain:g} N m s/rad at timestep_s {settings.timestep_s:g} s is "
            f"more than the Euler step keeps stable for a {settings.wheel_mass_kg:g} kg wheel "
            f"of radius {radius:g} m (timestep_s · drive_kv_nms_rad must stay under "
            f"{twice_inertia:.3g} kg m²); lower the gain below {bound:.3g}, or timestep_s "
            f"below {twice_inertia / gain:.3g} s, or leave the gain out (derived)"
        )
    return float(gain)


def build_mjcf(
    robot: Robot,
    settings: MujocoPlantSettings | None = None,
    grid: OccupancyGrid | None = None,
    *,
    border: bool = True,
) -> str:
    """Return the MJCF text of ``robot`` on a floor, with ``grid``'s obstacles as boxes.

    Parameters
    ----------
    robot
        The drive.
    settings
        Masses, servos and contact (None = defaults).
    grid
        The scenario's occupancy grid; None = an empty floor.
    border
        Walls along the grid's border (everything outside the grid is occupied, as in the
        costmap).

    Raises
    ------
    ConfigurationError
        An explicit drive gain the Euler step cannot hold (:func:`drive_gain`).

    Notes
    -----
    Names: the chassis body ``chassis``; per wheel ``i`` the joints ``steer{i}`` and
    ``drive{i}``, the actuators ``steer{i}`` (position) and ``drive{i}`` (velocity) and the
    geom ``wheel{i}``. The wheel geoms have contact type 1 (the floor) and no affinity, the
    chassis 2 (the obstacles), so wheels never touch the chassis, the walls or each other.
    """
    s = MujocoPlantSettings() if settings is None else settings
    radius = float(robot.wheel_radius_m)
    drive_kv = drive_gain(robot, s)
    half_width = 0.5 * s.wheel_width_m
    verts = _chassis_vertices(robot, s.chassis_height_m)
    span = 50.0
    lines = [
        f'<mujoco model="{_xml_name(robot.name)}">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{s.timestep_s:.6g}" integrator="Euler" cone="elliptic"/>',
        "  <asset>",
        f'    <mesh name="chassis" vertex="{_fmt(verts)}"/>',
        "  </asset>",
        "  <worldbody>",
        '    <light pos="0 0 6" dir="0 0 -1" directional="true"/>',
        f'    <geom name="floor" type="plane" size="{span} {span} 0.1" contype="1" '
        'conaffinity="1" rgba="0.85 0.85 0.8 1"/>',
    ]
    if grid is not None:
        lines += _obstacle_geoms(grid, border, s.chassis_height_m + radius + 0.1)
    lines += [
        f'    <body name="chassis" pos="0 0 {radius:.6g}">',
        '      <freejoint name="base"/>',
        f'      <geom name="chassis" type="mesh" mesh="chassis" mass="{s.chassis_mass_kg:.6g}" '
        'contype="2" conaffinity="2" rgba="0.2 0.4 0.8 0.6"/>',
        *_casters(robot),
    ]
    friction = f"{s.friction_slide:.6g} {s.friction_torsion_m:.6g} {s.friction_roll_m:.6g}"
    for i, (x, y) in enumerate(np.asarray(robot.wheel_positions_m, dtype=np.float64)):
        lo, hi = float(robot.steer_min_rad[i]), float(robot.steer_max_rad[i])
        lines += [
            f'      <body name="steer{i}" pos="{x:.6g} {y:.6g} 0">',
            f'        <joint name="steer{i}" type="hinge" axis="0 0 1" range="{lo:.9g} {hi:.9g}" '
            f'armature="{s.steer_armature_kgm2:.6g}" damping="{s.steer_damping_nms_rad:.6g}"/>',
            f'        <geom type="cylinder" size="{0.3 * radius:.6g} 0.01" pos="0 0 {radius:.6g}" '
            'mass="0.1" contype="0" conaffinity="0" rgba="0.3 0.3 0.3 1"/>',
            f'        <body name="wheel{i}">',
            f'          <joint name="drive{i}" type="hinge" axis="0 1 0"/>',
            f'          <geom name="wheel{i}" type="cylinder" '
            f'size="{radius:.6g} {half_width:.6g}" '
            f'euler="{math.pi / 2:.9g} 0 0" mass="{s.wheel_mass_kg:.6g}" condim="{s.condim}" '
            # conaffinity 0: a wheel is collided by the floor (its conaffinity 1) only; with 1
            # the wheels of a close pair (0.15 m apart, radius 0.09 m) collided.
            f'friction="{friction}" contype="1" conaffinity="0" rgba="0.1 0.1 0.1 1"/>',
            "        </body>",
            "      </body>",
        ]
    lines += ["    </body>", "  </worldbody>", "  <actuator>"]
    for i in range(robot.n_wheels):
        lo, hi = float(robot.steer_min_rad[i]), float(robot.steer_max_rad[i])
        lines.append(
            f'    <position name="steer{i}" joint="steer{i}" kp="{s.steer_kp_nm_rad:.6g}" '
            f'kv="{s.steer_kv_nms_rad:.6g}" ctrlrange="{lo:.9g} {hi:.9g}" '
            f'forcerange="{-s.steer_torque_limit_nm:.6g} {s.steer_torque_limit_nm:.6g}"/>'
        )
    w_max = float(robot.max_wheel_speed_rad_s)
    for i in range(robot.n_wheels):
        lines.append(
            f'    <velocity name="drive{i}" joint="drive{i}" kv="{drive_kv:.9g}" '
            f'ctrlrange="{-w_max:.6g} {w_max:.6g}" '
            f'forcerange="{-s.drive_torque_limit_nm:.6g} {s.drive_torque_limit_nm:.6g}"/>'
        )
    lines += ["  </actuator>", "</mujoco>", ""]
    return "\n".join(lines)


def _xml_name(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name) or "robot"


def _obstacle_geoms(grid: OccupancyGrid, border: bool, height_m: float) -> list[str]:
    boxes = obstacle_boxes(grid)
    if border:
        x0, y0, x1, y1 = grid.bounds_m
        t = 0.1
        walls = np.array(
            [
                [x0 - t, y0 - t, x1 + t, y0],
                [x0 - t, y1, x1 + t, y1 + t],
                [x0 - t, y0, x0, y1],
                [x1, y0, x1 + t, y1],
            ]
        )
        boxes = np.vstack([boxes, walls])
    half_h = 0.5 * height_m
    out = []
    for k, (xa, ya, xb, yb) in enumerate(boxes):
        out.append(
            f'    <geom name="obstacle{k}" type="box" '
            f'pos="{0.5 * (xa + xb):.6g} {0.5 * (ya + yb):.6g} {half_h:.6g}" '
            f'size="{0.5 * (xb - xa):.6g} {0.5 * (yb - ya):.6g} {half_h:.6g}" '
            'contype="2" conaffinity="2" rgba="0.5 0.45 0.4 1"/>'
        )
    return out


# ---------------------------------------------------------------------------------------
# The plant
# ---------------------------------------------------------------------------------------
def free_joint_qpos(pose: ArrayLike, height_m: float) -> FloatArray:
    """Return the chassis' free-joint coordinates (..., 7) of planar poses (..., 3).

    The position ``(x, y, height_m)`` [m] and the unit quaternion ``(w, x, y, z)`` of a
    turn by the yaw about the vertical.
    """
    p = np.asarray(pose, dtype=np.float64)
    half = 0.5 * p[..., 2]
    out = np.zeros((*p.shape[:-1], 7))
    out[..., 0:2] = p[..., 0:2]
    out[..., 2] = height_m
    out[..., 3] = np.cos(half)
    out[..., 6] = np.sin(half)
    return out


def _frozen(values: FloatArray) -> FloatArray:
    values.setflags(write=False)
    return values


def _yaw(quat: FloatArray) -> float:
    w, x, y, z = quat.tolist()
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class MujocoPlant:
    """The drive as a MuJoCo multibody, stepped at the control period.

    The interface of :class:`mpc4wis.sim.plant.Plant`: :attr:`state` and :meth:`step`.

    Parameters
    ----------
    robot
        The drive.
    settings
        Masses, servos, contact and noise (None = :class:`MujocoPlantSettings` defaults).
    seed
        Seed of the friction draw and the torque noise.
    initial_pose
        World pose ``(x, y, yaw)`` at t = 0 in [m, m, rad].
    initial_steer_rad
        (N,) steering angles at t = 0 (default 0 clipped into each range).
    grid
        The scenario's occupancy grid (its obstacles become static boxes); None = a floor.

    Raises
    ------
    MujocoUnavailableError
        ``mujoco`` is not installed.
    """

    def __init__(
        self,
        robot: Robot,
        settings: MujocoPlantSettings | None = None,
        seed: int = 0,
        initial_pose: ArrayLike = (0.0, 0.0, 0.0),
        initial_steer_rad: ArrayLike | None = None,
        grid: OccupancyGrid | None = None,
    ) -> None:
        mujoco = require_mujoco()
        if not isinstance(robot, Robot):
            raise ConfigurationError(f"robot: expected a Robot, got {type(robot)!r}")
        settings = MujocoPlantSettings() if settings is None else settings
        if not isinstance(settings, MujocoPlantSettings):
            raise ConfigurationError(
                f"settings: expected MujocoPlantSettings, got {type(settings)!r}"
            )
        pose = initial_pose_array(initial_pose)
        self.robot = robot
        self.settings = settings
        self.seed = int(seed)
        self._mj = mujoco
        n = robot.n_wheels
        self._n = n
        self._lo = np.array(robot.steer_min_rad, dtype=np.float64)
        self._hi = np.array(robot.steer_max_rad, dtype=np.float64)
        steer0 = initial_steer(initial_steer_rad, self._lo, self._hi)
        self.mjcf = build_mjcf(robot, settings, grid)
        self.model = mujoco.MjModel.from_xml_string(self.mjcf)
        self.data = mujoco.MjData(self.model)
        self._rng = np.random.default_rng(self.seed)
        self._index(robot)
        if settings.friction_std > 0.0:
            scale = 1.0 + settings.friction_std * self._rng.standard_normal(n)
            self.model.geom_friction[self._wheel_geoms, 0] *= np.clip(scale, 0.2, None)
        # Pose, steering and the servos' set-points at the start.
        d = self.data
        d.qpos[0:7] = free_joint_qpos(pose, float(robot.wheel_radius_m))
        d.qpos[self._steer_q] = steer0
        d.ctrl[self._steer_act] = steer0
        mujoco.mj_forward(self.model, d)
        self._steer_set = steer0.copy()
        self._speed_set = np.zeros(n)
        self._max_rate = float(robot.max_steer_rate_rad_s) * settings.steer_rate_scale
        self._max_speed = float(robot.max_wheel_speed_rad_s)
        self._radius = float(robot.wheel_radius_m)
        accel = settings.drive_max_accel_m_s2
        if accel is None:
            accel = body_limit_wheel_accel_m_s2(robot)
        self._max_wheel_accel = accel / self._radius
        self._t_s = 0.0
        self._scrub_m = 0.0
        self._state: PlantState | None = None
        self._steps_cache: dict[tuple[int, float], FloatArray] = {}
        self._check_actuators()
        self._buffers = (self.data.ctrl, self.data.qfrc_applied, self.data.qpos, self.data.qvel)
        self._noise_cols = np.concatenate([self._steer_v, self._drive_v])
        wheels = np.asarray(robot.wheel_positions_m, dtype=np.float64)
        self._wheel_xy = (np.ascontiguousarray(wheels[:, 0]), np.ascontiguousarray(wheels[:, 1]))

    def _check_actuators(self) -> None:
        """Check the actuators' order that :meth:`step` writes its rows in."""
        if not (
            np.array_equal(self._steer_act, np.arange(self._n))
            and np.array_equal(self._drive_act, np.arange(self._n, 2 * self._n))
        ):
            raise RuntimeError("build_mjcf: the actuators are not steering, then drives")

    def _index(self, robot: Robot) -> None:
        """Find the addresses of the joints, actuators and geoms by name."""
        m, mj = self.model, self._mj
        n = robot.n_wheels

        def ids(kind: Any, fmt: str) -> list[int]:
            return [int(mj.mj_name2id(m, kind, fmt.format(i))) for i in range(n)]

        steer_j = ids(mj.mjtObj.mjOBJ_JOINT, "steer{}")
        drive_j = ids(mj.mjtObj.mjOBJ_JOINT, "drive{}")
        self._steer_q = np.array([m.jnt_qposadr[j] for j in steer_j], dtype=np.intp)
        self._steer_v = np.array([m.jnt_dofadr[j] for j in steer_j], dtype=np.intp)
        self._drive_v = np.array([m.jnt_dofadr[j] for j in drive_j], dtype=np.intp)
        self._steer_act = np.array(ids(mj.mjtObj.mjOBJ_ACTUATOR, "steer{}"), dtype=np.intp)
        self._drive_act = np.array(ids(mj.mjtObj.mjOBJ_ACTUATOR, "drive{}"), dtype=np.intp)
        self._wheel_geoms = np.array(ids(mj.mjtObj.mjOBJ_GEOM, "wheel{}"), dtype=np.intp)
        self._chassis_geom = int(mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, "chassis"))

    # -- state -----------------------------------------------------------------------------
    @property
    def state(self) -> PlantState:
        """The present :class:`~mpc4wis.sim.plant.PlantState`."""
        if self._state is None:
            d = self.data
            yaw = _yaw(d.qpos[3:7])
            c, s = math.cos(yaw), math.sin(yaw)
            vwx, vwy = float(d.qvel[0]), float(d.qvel[1])
            body = (c * vwx + s * vwy, -s * vwx + c * vwy, float(d.qvel[5]))
            self._state = PlantState(
                t_s=self._t_s,
                pose=read_only([float(d.qpos[0]), float(d.qpos[1]), wrap_angle(yaw)]),
                body_velocity=read_only(body),
                # fancy indexing copies already: only the flag to set
                steer_rad=_frozen(d.qpos[self._steer_q]),
                steer_rate_rad_s=_frozen(d.qvel[self._steer_v]),
                speed_rad_s=_frozen(d.qvel[self._drive_v]),
                scrub_m=self._scrub_m,
            )
        return self._state

    @property
    def chassis_contacts(self) -> int:
        """Number of contacts between the chassis and an obstacle at the present step."""
        d = self.data
        geoms = d.contact.geom[: d.ncon]
        return int(np.count_nonzero(np.any(geoms == self._chassis_geom, axis=1)))

    # -- time step -------------------------------------------------------------------------
    def step(self, command: WheelCommand, dt_s: float) -> PlantState:
        """Hold ``command`` for ``dt_s`` seconds and return the new state.

        Parameters
        ----------
        command
            Steering set-points [rad] (clipped into each range, then ramped at the steering
            rate) and drive-speed set-points [rad/s] (clipped at the speed limit, then
            ramped at the acceleration limit).
        dt_s
            Duration in [s]; split into equal MuJoCo steps of at most
            ``MujocoPlantSettings.timestep_s``.
        """
        if not (isinstance(dt_s, int | float) and math.isfinite(dt_s) and dt_s > 0):
            raise ConfigurationError(f"dt_s: must be a positive finite duration, got {dt_s!r}")
        steer_ref, speed_ref = command_arrays(command, self._n)
        n_sub = max(1, math.ceil(dt_s / self.settings.timestep_s - 1e-9))
        h = dt_s / n_sub
        self.model.opt.timestep = h
        # The set-points' ramps over the sub-steps, then the steps, then the slip: the
        # arithmetic of the period in two compiled calls (mujoco_kernels; a few dozen
        # small numpy calls otherwise, more dispatch than work).
        ctrl = np.empty((n_sub, 2 * self._n))
        ramp_controls(
            self._steer_set,
            self._speed_set,
            steer_ref,
            speed_ref,
            self._lo,
            self._hi,
            self._max_speed,
            self._steps(n_sub, h),
            self._max_rate,
            self._max_wheel_accel,
            ctrl,
        )
        self._steer_set = ctrl[-1, : self._n].copy()
        self._speed_set = ctrl[-1, self._n :].copy()
        qpos, qvel = self._advance(ctrl, n_sub)
        slip = np.empty((n_sub, self._n))
        px, py = self._wheel_xy
        slip_speeds(qpos, qvel, px, py, self._steer_q, self._drive_v, self._radius, slip)
        self._scrub_m += float(slip.sum()) * h
        self._t_s += dt_s
        self._state = None
        return self.state

    def _steps(self, n_sub: int, h: float) -> FloatArray:
        """Return (and cache) the times ``k h``, k = 1..n_sub, (n_sub,) in [s]."""
        key = (n_sub, h)
        cached = self._steps_cache.get(key)
        if cached is None:
            cached = np.arange(1, n_sub + 1, dtype=np.float64) * h
            self._steps_cache[key] = cached
        return cached

    def _advance(self, ctrl: FloatArray, n_sub: int) -> tuple[FloatArray, FloatArray]:
        """Step MuJoCo ``n_sub`` times under the rows of ``ctrl`` (the actuators' order).

        Returns ``qpos`` (n_sub, nq) and ``qvel`` (n_sub, nv) after every step. Whole rows
        are written per step (per-index writes would double the Python cost; MuJoCo's
        rollout, measured, costs more than this loop at five steps).
        """
        m, d, step = self.model, self.data, self._mj.mj_step
        forces = self._noise(n_sub, m.nv)
        qpos = np.empty((n_sub, m.nq))
        qvel = np.empty((n_sub, m.nv))
        # MjData's arrays are views of its buffers, fetched once (each attribute access
        # builds a new view)
        d_ctrl, d_force, d_qpos, d_qvel = self._buffers
        for j in range(n_sub):
            d_ctrl[:] = ctrl[j]
            if forces is not None:
                d_force[:] = forces[j]
            step(m, d)
            qpos[j] = d_qpos
            qvel[j] = d_qvel
        return qpos, qvel

    def _noise(self, n_sub: int, nv: int) -> FloatArray | None:
        """Return the sub-steps' disturbance torques (n_sub, nv) on the hinges, or None."""
        s = self.settings
        if s.steer_torque_noise_std_nm == 0.0 and s.drive_torque_noise_std_nm == 0.0:
            return None
        draw = self._rng.standard_normal((2, n_sub, self._n))
        forces = np.zeros((n_sub, nv))
        # one write for both kinds of hinge: [steer torques | drive torques] per sub-step
        forces[:, self._noise_cols] = np.concatenate(
            [s.steer_torque_noise_std_nm * draw[0], s.drive_torque_noise_std_nm * draw[1]], axis=1
        )
        return forces
