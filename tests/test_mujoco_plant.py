from __future__ import annotations

import math
import sys
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from mpc4wis.errors import ConfigurationError
from mpc4wis.model import Robot, WheelCommand, inverse_kinematics
from mpc4wis.planning.costmap import OccupancyGrid
from mpc4wis.sim.generator import ROBOT_KINDS, generate_robot
from mpc4wis.sim.mujoco_plant import (
    MujocoPlant,
    MujocoPlantSettings,
    MujocoUnavailableError,
    build_mjcf,
    drive_gain,
    mujoco_available,
    obstacle_boxes,
)
from mpc4wis.sim.plant import Plant, PlantSettings, PlantState
from mpc4wis.sim.scenarios import load_scenario

mujoco = pytest.importorskip("mujoco")

PAPER = Robot.paper()
# Uneven wheelbase and track, and every wheel with its own asymmetric range.
ASYM = Robot.rectangular(
    0.25,
    0.15,
    0.22,
    0.18,
    steer_min_deg=[-100.0, -150.0, -120.0, -170.0],
    steer_max_deg=[160.0, 110.0, 135.0, 100.0],
    name="asym",
)
TWO_WHEELS = generate_robot(0, 0, "irregular-asym")
THREE_WHEELS = generate_robot(1, 0, "irregular-asym")
SIX_WHEELS = generate_robot(3, 0, "irregular-asym")
ROBOTS = [PAPER, ASYM, TWO_WHEELS, THREE_WHEELS, SIX_WHEELS]
# A two-wheel robot stands on two frictionless casters across its wheel line.
STANDING = ROBOTS
CONTROL_DT_S = 0.01


def run(plant: MujocoPlant, command: WheelCommand, seconds: float) -> PlantState:
    for _ in range(round(seconds / CONTROL_DT_S)):
        plant.step(command, CONTROL_DT_S)
    return plant.state


def name_id(model: Any, kind: str, name: str) -> int:
    index = int(mujoco.mj_name2id(model, getattr(mujoco.mjtObj, f"mjOBJ_{kind}"), name))
    assert index >= 0, f"no {kind.lower()} named {name!r}"
    return index


def geom_name(model: Any, index: int) -> str:
    return str(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, int(index)))


def can_collide(model: Any, a: int, b: int) -> bool:
    """MuJoCo's contype / conaffinity filter of a geom pair."""
    ct, ca = model.geom_contype, model.geom_conaffinity
    return bool((ct[a] & ca[b]) or (ct[b] & ca[a]))


def test_the_robots_cover_two_to_six_wheels() -> None:
    assert sorted(r.n_wheels for r in ROBOTS) == [2, 3, 4, 4, 6]


# -- obstacle_boxes ------------------------------------------------------------------------
grids = st.builds(
    lambda occ, res, x0, y0: OccupancyGrid(occ, res, np.array([x0, y0])),
    hnp.arrays(np.bool_, st.tuples(st.integers(2, 12), st.integers(2, 12))),
    st.sampled_from([0.05, 0.1, 0.25, 1.0]),
    st.floats(-5.0, 5.0),
    st.floats(-5.0, 5.0),
)


def box_cells(boxes: np.ndarray, grid: OccupancyGrid) -> list[tuple[int, int, int, int]]:
    """Return each box as cell indices ``(r0, r1, c0, c1)``; boxes must lie on cell edges."""
    h, w = grid.shape
    res = grid.resolution_m
    x0, y0 = grid.origin_m
    out = []
    for xa, ya, xb, yb in boxes:
        edges = np.array([(ya - y0) / res, (yb - y0) / res, (xa - x0) / res, (xb - x0) / res])
        r0, r1, c0, c1 = (int(e) for e in np.round(edges))
        np.testing.assert_allclose(edges, [r0, r1, c0, c1], rtol=0, atol=1e-6)
        assert 0 <= c0 < c1 <= w and 0 <= r0 < r1 <= h
        out.append((r0, r1, c0, c1))
    return out


def rasterise(boxes: np.ndarray, grid: OccupancyGrid) -> np.ndarray:
    """Count how many boxes cover each cell."""
    counts = np.zeros(grid.shape, dtype=int)
    for r0, r1, c0, c1 in box_cells(boxes, grid):
        counts[r0:r1, c0:c1] += 1
    return counts


@settings(max_examples=150, deadline=None)
@given(grids)
def test_obstacle_boxes_cover_exactly_the_occupied_cells(grid: OccupancyGrid) -> None:
    boxes = obstacle_boxes(grid)
    assert boxes.shape == (len(boxes), 4) and boxes.dtype == np.float64
    counts = rasterise(boxes, grid)
    assert counts.max(initial=0) <= 1  # no two boxes share a cell
    np.testing.assert_array_equal(counts.astype(bool), grid.occupied)
    # Merged: every box holds whole runs of its rows, and none continues another upwards
    # with the same columns.
    free = np.pad(~grid.occupied, ((0, 0), (1, 1)), constant_values=True)
    cells = box_cells(boxes, grid)
    for r0, r1, c0, c1 in cells:
        assert free[r0:r1, c0].all() and free[r0:r1, c1 + 1].all()
        assert not any((c0, c1) == (d0, d1) and r1 == q0 for q0, _, d0, d1 in cells)


@pytest.mark.parametrize(
    "rows, expected",
    [
        (["....", "...."], 0),
        (["####", "####", "####"], 1),  # a full grid is one box
        (["#..#", "#..#", "#..#"], 2),  # two columns
        (["##..", "##..", "####"], 2),  # an L: the foot, then the upright
        (["#.#.", ".#.#"], 4),  # a chequerboard cannot merge
    ],
)
def test_obstacle_boxes_merge_rows_and_columns(rows: list[str], expected: int) -> None:
    grid = OccupancyGrid.from_rows(rows, 0.5, origin_m=(1.0, -2.0))
    boxes = obstacle_boxes(grid)
    assert boxes.shape == (expected, 4)
    np.testing.assert_array_equal(rasterise(boxes, grid), grid.occupied)
    if expected == 1:
        np.testing.assert_allclose(boxes[0], grid.bounds_m)


# -- build_mjcf ----------------------------------------------------------------------------
def check_robot_model(model: Any, robot: Robot, s: MujocoPlantSettings) -> None:
    n = robot.n_wheels
    assert model.nu == 2 * n
    assert model.njnt == 1 + 2 * n  # the free joint, then a steering and a wheel hinge each
    assert model.opt.timestep == pytest.approx(s.timestep_s)
    chassis = name_id(model, "BODY", "chassis")
    assert model.body_mass[chassis] == pytest.approx(s.chassis_mass_kg, rel=1e-6)
    w_max = robot.max_wheel_speed_rad_s
    for i in range(n):
        limits = [robot.steer_min_rad[i], robot.steer_max_rad[i]]
        steer = name_id(model, "JOINT", f"steer{i}")
        assert model.jnt_type[steer] == mujoco.mjtJoint.mjJNT_HINGE
        assert model.jnt_limited[steer]
        np.testing.assert_allclose(model.jnt_range[steer], limits, rtol=0, atol=1e-8)
        np.testing.assert_allclose(model.jnt_axis[steer], [0, 0, 1])
        drive = name_id(model, "JOINT", f"drive{i}")
        assert not model.jnt_limited[drive]
        np.testing.assert_allclose(model.jnt_axis[drive], [0, 1, 0])
        # The steering axis stands at the wheel's position in the chassis frame.
        body = name_id(model, "BODY", f"steer{i}")
        assert model.body_parentid[body] == chassis
        np.testing.assert_allclose(
            model.body_pos[body], [*robot.wheel_positions_m[i], 0.0], atol=1e-6
        )
        # steer{i}: a position servo on its joint, its set-point within the hard range.
        act = name_id(model, "ACTUATOR", f"steer{i}")
        assert model.actuator_trnid[act, 0] == steer
        np.testing.assert_allclose(model.actuator_ctrlrange[act], limits, rtol=0, atol=1e-8)
        assert model.actuator_gainprm[act, 0] == pytest.approx(s.steer_kp_nm_rad)
        np.testing.assert_allclose(
            model.actuator_biasprm[act, 1:3], [-s.steer_kp_nm_rad, -s.steer_kv_nms_rad]
        )
        np.testing.assert_allclose(
            model.actuator_forcerange[act], [-s.steer_torque_limit_nm, s.steer_torque_limit_nm]
        )
        # drive{i}: a velocity servo, its set-point within the wheel-speed limit.
        act = name_id(model, "ACTUATOR", f"drive{i}")
        assert model.actuator_trnid[act, 0] == drive
        np.testing.assert_allclose(model.actuator_ctrlrange[act], [-w_max, w_max], rtol=1e-6)
        kv = drive_gain(robot, s)
        assert model.actuator_gainprm[act, 0] == pytest.approx(kv)
        np.testing.assert_allclose(model.actuator_biasprm[act, 1:3], [0.0, -kv])
        wheel = name_id(model, "GEOM", f"wheel{i}")
        assert model.geom_type[wheel] == mujoco.mjtGeom.mjGEOM_CYLINDER
        np.testing.assert_allclose(
            model.geom_size[wheel, :2], [robot.wheel_radius_m, 0.5 * s.wheel_width_m], rtol=1e-5
        )  # the MJCF writes six significant digits
        assert model.geom_condim[wheel] == s.condim
        assert model.body_mass[model.geom_bodyid[wheel]] == pytest.approx(s.wheel_mass_kg)


@settings(max_examples=30, deadline=None)
@given(
    st.integers(0, 40),
    st.integers(0, 10_000),
    st.sampled_from(ROBOT_KINDS),
    st.sampled_from([3, 4, 6]),
    st.floats(0.01, 0.08),
)
def test_build_mjcf_models_any_generated_robot(
    index: int, seed: int, kind: str, condim: int, width_m: float
) -> None:
    robot = generate_robot(index, seed, kind)
    s = MujocoPlantSettings(condim=condim, wheel_width_m=width_m, chassis_mass_kg=7.5)
    check_robot_model(mujoco.MjModel.from_xml_string(build_mjcf(robot, s)), robot, s)


@pytest.mark.parametrize("robot", ROBOTS, ids=lambda r: r.name)
def test_build_mjcf_models_the_fixed_robots(robot: Robot) -> None:
    s = MujocoPlantSettings(timestep_s=0.001, steer_kp_nm_rad=12.0, drive_kv_nms_rad=0.7)
    check_robot_model(mujoco.MjModel.from_xml_string(build_mjcf(robot, s)), robot, s)


def test_build_mjcf_accepts_any_robot_name() -> None:
    robot = Robot.rectangular(name='quote " and <tag> & amp')
    model = mujoco.MjModel.from_xml_string(build_mjcf(robot))
    assert model.nu == 8


def test_the_default_settings_are_used_without_settings() -> None:
    assert build_mjcf(PAPER) == build_mjcf(PAPER, MujocoPlantSettings())
    assert build_mjcf(PAPER) != build_mjcf(PAPER, MujocoPlantSettings(friction_slide=0.5))


def test_obstacles_of_a_scenario_grid_become_boxes_around_the_map() -> None:
    grid = load_scenario("maze").costmap.grid
    s = MujocoPlantSettings()
    model = mujoco.MjModel.from_xml_string(build_mjcf(PAPER, s, grid))
    boxes = obstacle_boxes(grid)
    assert len(boxes) > 0
    obstacles = [g for g in range(model.ngeom) if geom_name(model, g).startswith("obstacle")]
    assert len(obstacles) == len(boxes) + 4  # the occupied cells, then the four border walls
    top = s.chassis_height_m + PAPER.wheel_radius_m
    for k, (xa, ya, xb, yb) in enumerate(boxes):
        g = name_id(model, "GEOM", f"obstacle{k}")
        assert model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
        np.testing.assert_allclose(
            model.geom_pos[g, :2], [(xa + xb) / 2, (ya + yb) / 2], atol=1e-5
        )
        np.testing.assert_allclose(
            model.geom_size[g, :2], [(xb - xa) / 2, (yb - ya) / 2], atol=1e-5
        )
        assert model.geom_pos[g, 2] - model.geom_size[g, 2] == pytest.approx(0.0, abs=1e-6)
        assert 2 * model.geom_size[g, 2] > top  # taller than the chassis
    # The border walls lie outside the grid and close it on all four sides.
    x0, y0, x1, y1 = grid.bounds_m
    walls = [name_id(model, "GEOM", f"obstacle{len(boxes) + k}") for k in range(4)]
    lo = model.geom_pos[walls, :2] - model.geom_size[walls, :2]
    hi = model.geom_pos[walls, :2] + model.geom_size[walls, :2]
    tol = 1e-5
    spans_x = (lo[:, 0] <= x0 + tol) & (hi[:, 0] >= x1 - tol)
    spans_y = (lo[:, 1] <= y0 + tol) & (hi[:, 1] >= y1 - tol)
    assert np.any(np.isclose(hi[:, 0], x0, atol=tol) & spans_y)  # west
    assert np.any(np.isclose(lo[:, 0], x1, atol=tol) & spans_y)  # east
    assert np.any(np.isclose(hi[:, 1], y0, atol=tol) & spans_x)  # south
    assert np.any(np.isclose(lo[:, 1], y1, atol=tol) & spans_x)  # north
    outside = (hi[:, 0] <= x0 + tol) | (lo[:, 0] >= x1 - tol)
    outside |= (hi[:, 1] <= y0 + tol) | (lo[:, 1] >= y1 - tol)
    assert outside.all()
    # Without the border only the cells remain; without a grid there is nothing.
    model = mujoco.MjModel.from_xml_string(build_mjcf(PAPER, s, grid, border=False))
    assert sum(geom_name(model, g).startswith("obstacle") for g in range(model.ngeom)) == len(
        boxes
    )
    model = mujoco.MjModel.from_xml_string(build_mjcf(PAPER, s))
    assert not any(geom_name(model, g).startswith("obstacle") for g in range(model.ngeom))


@pytest.mark.parametrize("robot", [PAPER, SIX_WHEELS], ids=lambda r: r.name)
def test_wheels_touch_only_the_floor_and_the_chassis_only_the_obstacles(robot: Robot) -> None:
    grid = load_scenario("maze").costmap.grid
    model = mujoco.MjModel.from_xml_string(build_mjcf(robot, grid=grid))
    floor = name_id(model, "GEOM", "floor")
    chassis = name_id(model, "GEOM", "chassis")
    wheels = [name_id(model, "GEOM", f"wheel{i}") for i in range(robot.n_wheels)]
    obstacles = [g for g in range(model.ngeom) if geom_name(model, g).startswith("obstacle")]
    others = [g for g in range(model.ngeom) if g not in {floor, chassis, *wheels, *obstacles}]
    for wheel in wheels:
        assert can_collide(model, wheel, floor)
        assert not can_collide(model, wheel, chassis)
        assert not any(can_collide(model, wheel, g) for g in obstacles)
        assert not any(can_collide(model, wheel, g) for g in wheels if g != wheel)
    assert all(can_collide(model, chassis, g) for g in obstacles)
    assert not can_collide(model, chassis, floor)
    assert not any(can_collide(model, g, h) for g in others for h in range(model.ngeom))


def test_wheels_close_together_do_not_collide_with_each_other() -> None:
    # Wheels 0.15 m apart with a radius of 0.09 m: pointing at each other they overlap.
    robot = Robot(
        wheel_positions_m=np.array([[0.075, 0.0], [-0.075, 0.0], [0.0, 0.25]]),
        steer_min_rad=np.full(3, -2.0),
        steer_max_rad=np.full(3, 2.0),
        wheel_radius_m=0.09,
    )
    plant = MujocoPlant(robot, MujocoPlantSettings.noiseless())
    run(plant, WheelCommand(np.zeros(3), np.zeros(3)), 0.5)
    d = plant.data
    pairs = {tuple(sorted(geom_name(plant.model, g) for g in pair)) for pair in d.contact.geom}
    assert pairs == {("floor", "wheel0"), ("floor", "wheel1"), ("floor", "wheel2")}
    # Settling on its three wheels moves it 15 um; wheels pushing each other apart, 6 mm.
    np.testing.assert_allclose(plant.state.pose, 0.0, atol=1e-4)


@pytest.mark.parametrize(
    "positions",
    [[[0.3, 0.0], [-0.3, 0.0]], [[0.3, 0.1], [0.0, 0.0], [-0.3, -0.1]]],
    ids=["two", "three"],
)
def test_wheels_on_a_line_need_a_footprint_margin(positions: list[list[float]]) -> None:
    n = len(positions)
    kwargs: dict[str, Any] = {
        "wheel_positions_m": np.array(positions),
        "steer_min_rad": np.full(n, -2.0),
        "steer_max_rad": np.full(n, 2.0),
    }
    with pytest.raises(ConfigurationError, match="footprint_margin_m"):
        build_mjcf(Robot(**kwargs, footprint_margin_m=0.0))
    with pytest.raises(ConfigurationError, match="footprint_margin_m"):
        MujocoPlant(Robot(**kwargs, footprint_margin_m=0.0))
    model = mujoco.MjModel.from_xml_string(build_mjcf(Robot(**kwargs, footprint_margin_m=0.05)))
    assert model.nu == 2 * n


# -- MujocoPlant: steering -----------------------------------------------------------------
# MuJoCo's joint limits are soft constraints. At rest the servo's set-point is clipped into
# the range, and a wheel arriving at its stop overshoots it by at most 0.35 mrad (measured);
# under way the wheel-floor contact twists a wheel held at its stop up to 5 mrad past it
# (measured over 180 hard random sequences on 3- to 6-wheel robots). Without the set-point's
# clip a command of 4 rad drives the servo (6 N m) 11 mrad past the stop even at rest.
REST_LIMIT_TOL_RAD = 1e-3
LIMIT_TOL_RAD = 0.01


@pytest.mark.parametrize("robot", STANDING, ids=lambda r: r.name)
def test_at_rest_a_target_beyond_the_limit_stops_at_the_hard_stop(robot: Robot) -> None:
    n = robot.n_wheels
    lo, hi = robot.steer_min_rad, robot.steer_max_rad
    plant = MujocoPlant(robot, MujocoPlantSettings())
    for target, stop in ((4.0, hi), (-4.0, lo), (0.0, np.zeros(n))):
        for _ in range(250):
            state = plant.step(WheelCommand(np.full(n, target), np.zeros(n)), CONTROL_DT_S)
            assert np.all(state.steer_rad >= lo - REST_LIMIT_TOL_RAD)
            assert np.all(state.steer_rad <= hi + REST_LIMIT_TOL_RAD)
        # ... and gets there: the proportional servo stops where its torque no longer beats
        # the floor's torsional friction, up to 8 mrad short (measured).
        np.testing.assert_allclose(state.steer_rad, stop, atol=0.012)


command_steps = st.lists(
    st.tuples(
        st.lists(st.floats(-4.0, 4.0), min_size=6, max_size=6),
        st.floats(-15.0, 15.0),
        st.sampled_from([0.005, 0.01, 0.013, 0.02]),
    ),
    min_size=1,
    max_size=6,
)


@settings(max_examples=40, deadline=None)
@given(
    st.sampled_from(STANDING),
    st.lists(st.floats(0.0, 1.0), min_size=6, max_size=6),
    command_steps,
    st.booleans(),
)
def test_steering_never_leaves_its_hard_range(
    robot: Robot, start: list[float], steps: list[tuple[list[float], float, float]], noisy: bool
) -> None:
    s = MujocoPlantSettings(friction_std=0.1) if noisy else MujocoPlantSettings.noiseless()
    n = robot.n_wheels
    lo, hi = robot.steer_min_rad, robot.steer_max_rad
    steer0 = lo + np.array(start[:n]) * (hi - lo)  # anywhere in the range, limits included
    plant = MujocoPlant(robot, s, seed=len(steps), initial_steer_rad=steer0)
    for steer, speed, dt_s in steps:
        command = WheelCommand(np.array(steer[:n]), np.full(n, speed))
        for _ in range(25):  # long enough to reach targets beyond the limits
            state = plant.step(command, dt_s)
            assert np.all(state.steer_rad >= lo - LIMIT_TOL_RAD)
            assert np.all(state.steer_rad <= hi + LIMIT_TOL_RAD)
            assert np.all(np.isfinite(state.pose)) and np.isfinite(state.scrub_m)


@pytest.mark.parametrize(
    "robot, scale, target_rad",
    [
        (PAPER, 1.0, 1.2),
        (PAPER, 1.0, -3.0),  # beyond the limit: slews to the stop
        (PAPER, 0.5, 2.0),
        (ASYM, 1.0, 2.5),
        (ASYM, 0.5, -1.5),
        (SIX_WHEELS, 1.0, -2.0),
    ],
    ids=lambda value: getattr(value, "name", str(value)),
)
def test_a_steering_step_is_rate_limited_and_settles(
    robot: Robot, scale: float, target_rad: float
) -> None:
    n = robot.n_wheels
    plant = MujocoPlant(robot, MujocoPlantSettings.noiseless(steer_rate_scale=scale))
    goal = np.clip(target_rad, robot.steer_min_rad, robot.steer_max_rad)
    rate = robot.max_steer_rate_rad_s * scale
    slew_s = float(np.abs(goal).max()) / rate
    command = WheelCommand(np.full(n, target_rad), np.zeros(n))
    angles = np.array(
        [plant.step(command, CONTROL_DT_S).steer_rad for _ in range(round((slew_s + 1.0) / 0.01))]
    )
    # The mean rate from 20 % to 80 % of the move is the ramp's (measured within 9 %: the
    # 10 ms sampling of a short move) ...
    fraction = angles / goal
    t20 = np.argmax(fraction >= 0.2, axis=0)
    t80 = np.argmax(fraction >= 0.8, axis=0)
    mean_rate = 0.6 * np.abs(goal) / ((t80 - t20) * CONTROL_DT_S)
    np.testing.assert_allclose(mean_rate, rate, rtol=0.12)
    # ... and no 10 ms step is much faster (measured up to 1.40 times the ramp: the stick and
    # slip of the wheel's torsional friction on the floor around the servo's lag).
    assert np.abs(np.diff(angles, axis=0)).max() <= 1.5 * rate * CONTROL_DT_S
    # It settles within 0.01 rad at most 0.5 s after the ramp ends (measured up to 0.39 s),
    # without overshoot, and ends within 2 mrad (measured up to 1.1 mrad).
    error = np.abs(angles - goal)
    settle_s = (np.flatnonzero(error.max(axis=1) > 0.01).max() + 1) * CONTROL_DT_S
    assert settle_s <= slew_s + 0.5
    assert np.max(np.sign(goal) * (angles - goal)) <= 2e-3
    assert error[-1].max() <= 2e-3


# -- MujocoPlant: driving ------------------------------------------------------------------
@pytest.mark.parametrize(
    "robot, speed_m_s, yaw",
    [(PAPER, 0.3, 0.0), (PAPER, -0.2, 0.0), (PAPER, 0.3, 2.0), (ASYM, 0.25, -1.0)],
    ids=lambda value: getattr(value, "name", str(value)),
)
def test_driving_straight_moves_the_body_by_speed_times_time(
    robot: Robot, speed_m_s: float, yaw: float
) -> None:
    accel = 2.0
    s = MujocoPlantSettings.noiseless(drive_max_accel_m_s2=accel)
    plant = MujocoPlant(robot, s, initial_pose=(1.0, -1.0, yaw))
    n = robot.n_wheels
    t_s = 3.0
    state = run(
        plant, WheelCommand(np.zeros(n), np.full(n, speed_m_s / robot.wheel_radius_m)), t_s
    )
    heading = np.array([math.cos(yaw), math.sin(yaw)])
    moved = state.pose[:2] - (1.0, -1.0)
    # v t less the speed ramp's lag v^2 / (2 a). Measured 0.15 % short: the wheels sink
    # 0.1 mm into the floor (a smaller rolling radius) and MuJoCo's soft friction creeps
    # while the body accelerates. 1 % leaves margin and still catches a wrong radius or
    # sign.
    expected = speed_m_s * t_s - math.copysign(speed_m_s**2 / (2 * accel), speed_m_s)
    assert moved @ heading == pytest.approx(expected, rel=0.01)
    assert abs(moved @ [-heading[1], heading[0]]) < 1e-3  # measured 1.5 um
    assert state.pose[2] == pytest.approx(yaw, abs=1e-3)  # measured under 1 urad
    np.testing.assert_allclose(state.body_velocity, [speed_m_s, 0, 0], atol=2e-3)
    np.testing.assert_allclose(state.speed_rad_s, speed_m_s / robot.wheel_radius_m, rtol=2e-3)


@pytest.mark.parametrize("wz", [0.8, -0.5])
def test_a_pure_rotation_turns_the_body_on_the_spot(wz: float) -> None:
    command = inverse_kinematics(PAPER, [0.0, 0.0, wz])
    plant = MujocoPlant(
        PAPER, MujocoPlantSettings.noiseless(), initial_steer_rad=command.steer_rad
    )
    yaws = []
    for _ in range(500):
        state = plant.step(command, CONTROL_DT_S)
        assert -math.pi < state.pose[2] <= math.pi
        yaws.append(state.pose[2])
    yaw = np.unwrap(yaws)
    rate = (yaw[-1] - yaw[99]) / 4.0  # after a second of spin-up
    wrapped = bool(np.any(np.abs(np.diff(yaws)) > math.pi))
    assert wrapped == (abs(yaw[-1]) > math.pi)  # the fast turn wraps, the slow one not
    # Measured 0.89 and 0.86 of the command: each cylinder touches the floor at two rim
    # points 40 mm apart that fight each other along a curved path, and the proportional
    # wheel servos droop under that load. The band still fails a wrong sign, a wrong lever
    # arm or a wheel that does not drive.
    assert 0.75 <= rate / wz <= 1.01
    np.testing.assert_allclose(state.pose[:2], 0.0, atol=1e-3)  # it turns on the spot
    np.testing.assert_allclose(state.body_velocity[:2], 0.0, atol=1e-3)


def test_the_pose_starts_where_asked_and_moves_in_the_world_frame() -> None:
    command = inverse_kinematics(PAPER, [0.0, 0.3, 0.0])  # sideways left in the body frame
    plant = MujocoPlant(
        PAPER, MujocoPlantSettings.noiseless(), 0, (1.0, 2.0, math.pi / 2), command.steer_rad
    )
    state = plant.state
    assert state.t_s == 0.0 and state.scrub_m == 0.0
    np.testing.assert_allclose(state.pose, [1.0, 2.0, math.pi / 2], atol=1e-9)
    np.testing.assert_allclose(state.steer_rad, command.steer_rad, atol=1e-9)
    state = run(plant, command, 2.0)
    x, y, yaw = state.pose
    assert x == pytest.approx(1.0 - 0.6, abs=0.03)  # facing north, left is west
    assert y == pytest.approx(2.0, abs=1e-3)
    assert yaw == pytest.approx(math.pi / 2, abs=1e-3)
    np.testing.assert_allclose(state.body_velocity, [0.0, 0.3, 0.0], atol=2e-3)


def test_drive_speed_is_clipped_at_the_wheel_limit() -> None:
    plant = MujocoPlant(PAPER, MujocoPlantSettings.noiseless())
    state = run(plant, WheelCommand(np.zeros(4), np.full(4, 100.0)), 2.0)
    np.testing.assert_allclose(state.speed_rad_s, PAPER.max_wheel_speed_rad_s, rtol=2e-3)


def test_periods_that_are_not_multiples_of_the_physics_step() -> None:
    plant = MujocoPlant(PAPER, MujocoPlantSettings.noiseless(drive_max_accel_m_s2=2.0))
    command = WheelCommand(np.zeros(4), np.full(4, 0.2 / PAPER.wheel_radius_m))
    for _ in range(100):
        state = plant.step(command, 0.0073)
    assert state.t_s == pytest.approx(0.73)
    assert plant.model.opt.timestep <= plant.settings.timestep_s
    # the ramp's distance less the drive servo's lag: ~17 ms (wheel and a quarter of the
    # chassis on a 1.5 N m s/rad servo) at 0.2 m/s, 3.4 mm (measured 3.0 mm)
    assert state.pose[0] == pytest.approx(0.2 * 0.73 - 0.2**2 / 4.0 - 0.0034, abs=0.0015)


# -- MujocoPlant: scrub --------------------------------------------------------------------
@pytest.mark.parametrize(
    "steer",
    [
        np.array([-0.1, -0.1, 0.1, 0.1]),  # toe-in on both axles
        np.array([-0.3, -0.3, 0.3, 0.3]),
        np.array([0.6, 0.0, 0.0, 0.6]),  # front and rear disagree on the direction
    ],
    ids=["toe-in-0.1", "toe-in-0.3", "front-steered"],
)
def test_wheels_that_fight_each_other_scrub(steer: np.ndarray) -> None:
    speed = np.full(4, 3.0)
    travelled_m = 2.0 * float(speed.sum()) * PAPER.wheel_radius_m  # 2 s, all wheels
    straight = MujocoPlant(PAPER, MujocoPlantSettings.noiseless())
    straight_scrub = run(straight, WheelCommand(np.zeros(4), speed), 2.0).scrub_m
    fighting = MujocoPlant(PAPER, MujocoPlantSettings.noiseless(), initial_steer_rad=steer)
    scrub = run(fighting, WheelCommand(steer, speed), 2.0).scrub_m
    # Straight: measured 0.7 % of the distance (MuJoCo's soft friction creeps while the
    # body accelerates); the weakest fight, 0.1 rad of toe-in, 13 %.
    assert straight_scrub <= 0.01 * travelled_m
    assert scrub >= 0.05 * travelled_m
    assert scrub >= 10 * straight_scrub


@pytest.mark.parametrize("robot", [PAPER, ASYM], ids=lambda r: r.name)
@pytest.mark.parametrize(
    "v", [[0.3, 0.0, 0.0], [0.2, 0.2, 0.0], [0.0, -0.3, 0.0], [-0.25, 0.1, 0.0], [0.3, 0.0, 0.3]]
)
def test_a_consistent_wheel_set_barely_scrubs(robot: Robot, v: list[float]) -> None:
    command = inverse_kinematics(robot, v)
    plant = MujocoPlant(
        robot, MujocoPlantSettings.noiseless(), initial_steer_rad=command.steer_rad
    )
    for k in range(200):  # ramp up within the body limits, then hold
        state = plant.step(inverse_kinematics(robot, np.array(v) * min(1.0, (k + 1) / 50)), 0.01)
    travelled_m = 2.0 * float(np.abs(command.speed_rad_s).sum()) * robot.wheel_radius_m
    # Measured 0.8 % of the distance (1.1 % on the arc); a steered wheel that scrubs, or a
    # slip computed with the wrong heading, is far above 2 %.
    assert state.scrub_m <= 0.02 * travelled_m
    # Measured within 1 mm/s (9 mm/s and 6 mrad/s on the arc, which turns a little short).
    np.testing.assert_allclose(state.body_velocity, v, atol=0.015)


def test_scrub_never_decreases_and_a_robot_at_rest_does_not_scrub() -> None:
    steer = np.array([0.4, -0.2, 0.1, 0.5])
    plant = MujocoPlant(ASYM, MujocoPlantSettings(), initial_steer_rad=steer)
    previous = 0.0
    for _ in range(100):
        scrub = plant.step(WheelCommand(steer, np.array([3.0, -1.0, 2.0, 4.0])), 0.01).scrub_m
        assert scrub >= previous
        previous = scrub
    assert previous > 0.01
    resting = MujocoPlant(PAPER, MujocoPlantSettings.noiseless())
    assert run(resting, WheelCommand(np.zeros(4), np.zeros(4)), 1.0).scrub_m < 1e-4


# -- MujocoPlant: randomness ---------------------------------------------------------------
def scripted_run(seed: int, s: MujocoPlantSettings) -> np.ndarray:
    plant = MujocoPlant(ASYM, s, seed)
    rows = []
    for k in range(120):
        v = np.array([0.3 * math.cos(0.05 * k), 0.2 * math.sin(0.03 * k), 0.3])
        command = inverse_kinematics(ASYM, v)
        state = plant.step(command, CONTROL_DT_S)
        rows.append(
            np.concatenate(
                [
                    state.pose,
                    state.body_velocity,
                    state.steer_rad,
                    state.speed_rad_s,
                    [state.scrub_m],
                ]
            )
        )
    return np.array(rows)


NOISY = MujocoPlantSettings(friction_std=0.1)


def test_same_seed_same_run_and_different_seeds_differ() -> None:
    a = scripted_run(3, NOISY)
    np.testing.assert_array_equal(a, scripted_run(3, NOISY))  # bit for bit
    assert not np.allclose(a, scripted_run(4, NOISY))
    # Torque noise alone (no friction draw) also depends on the seed.
    default = MujocoPlantSettings()
    assert default.friction_std == 0.0
    assert not np.allclose(scripted_run(3, default), scripted_run(4, default))


def test_without_noise_the_seed_does_not_matter() -> None:
    quiet = MujocoPlantSettings.noiseless()
    np.testing.assert_array_equal(scripted_run(1, quiet), scripted_run(2, quiet))


def dof(plant: MujocoPlant, joint: str) -> int:
    return int(plant.model.jnt_dofadr[name_id(plant.model, "JOINT", joint)])


def test_noiseless_settings_apply_no_torque_noise() -> None:
    quiet = MujocoPlantSettings.noiseless(timestep_s=0.001)
    assert quiet.timestep_s == 0.001  # overrides pass through ...
    assert quiet.friction_std == 0.0  # ... and the noise stays off
    assert quiet.steer_torque_noise_std_nm == 0.0 and quiet.drive_torque_noise_std_nm == 0.0
    command = inverse_kinematics(PAPER, [0.2, 0.1, 0.3])
    plant = MujocoPlant(PAPER, quiet)
    for _ in range(20):
        plant.step(command, CONTROL_DT_S)
        np.testing.assert_array_equal(plant.data.qfrc_applied, 0.0)
    noisy = MujocoPlant(PAPER, MujocoPlantSettings())
    samples = []
    for _ in range(20):
        noisy.step(command, CONTROL_DT_S)
        samples.append(noisy.data.qfrc_applied.copy())
    forces = np.array(samples)
    np.testing.assert_array_equal(forces[:, :6], 0.0)  # nothing on the free body
    s = noisy.settings
    for i in range(4):
        steer, drive = forces[:, dof(noisy, f"steer{i}")], forces[:, dof(noisy, f"drive{i}")]
        assert np.std(steer) == pytest.approx(s.steer_torque_noise_std_nm, rel=0.5)
        assert np.std(drive) == pytest.approx(s.drive_torque_noise_std_nm, rel=0.5)


def test_wheel_friction_is_drawn_once_per_run_from_the_seed() -> None:
    def friction(seed: int, s: MujocoPlantSettings) -> np.ndarray:
        plant = MujocoPlant(SIX_WHEELS, s, seed)
        wheels = [name_id(plant.model, "GEOM", f"wheel{i}") for i in range(6)]
        return np.array(plant.model.geom_friction[wheels])

    quiet = friction(0, MujocoPlantSettings())
    np.testing.assert_allclose(quiet[:, 0], 0.8)
    varied = friction(5, MujocoPlantSettings(friction_std=0.1))
    assert np.all(varied[:, 0] != 0.8) and np.all(np.abs(varied[:, 0] / 0.8 - 1) < 0.5)
    np.testing.assert_array_equal(varied[:, 1:], quiet[:, 1:])  # only the sliding friction
    np.testing.assert_array_equal(varied, friction(5, MujocoPlantSettings(friction_std=0.1)))
    assert not np.allclose(varied, friction(6, MujocoPlantSettings(friction_std=0.1)))


# -- MujocoPlant: the state ----------------------------------------------------------------
def test_state_arrays_are_read_only_snapshots() -> None:
    plant = MujocoPlant(PAPER)
    state = plant.state
    for name in ("pose", "body_velocity", "steer_rad", "steer_rate_rad_s", "speed_rad_s"):
        with pytest.raises(ValueError, match="read-only"):
            getattr(state, name)[0] = 1.0
    steer = np.full(4, 0.3)
    speed = np.full(4, 2.0)
    new = plant.step(WheelCommand(steer, speed), CONTROL_DT_S)
    np.testing.assert_array_equal(steer, 0.3)  # the caller's arrays are untouched
    np.testing.assert_array_equal(speed, 2.0)
    assert new.t_s == pytest.approx(CONTROL_DT_S) and state.t_s == 0.0
    assert plant.state is new  # the same snapshot until the next step
    np.testing.assert_array_equal(state.steer_rad, 0.0)  # the old snapshot did not move
    assert not np.array_equal(new.steer_rad, state.steer_rad)


# -- MujocoPlant: bad input ----------------------------------------------------------------
@pytest.mark.parametrize(
    "command, match",
    [
        (WheelCommand(np.full(4, np.nan), np.zeros(4)), "NaN"),
        (WheelCommand(np.zeros(4), np.array([0, 0, np.inf, 0])), "NaN or infinite"),
        (WheelCommand(np.zeros(3), np.zeros(4)), "4 values"),
        (WheelCommand(np.zeros(4), np.zeros((2, 4))), "4 values"),
        (WheelCommand(np.zeros(4), np.array(["a", "b", "c", "d"])), "command"),
        (3.0, "WheelCommand"),
    ],
)
def test_bad_commands_are_refused(command: Any, match: str) -> None:
    plant = MujocoPlant(PAPER)
    with pytest.raises(ConfigurationError, match=match):
        plant.step(command, CONTROL_DT_S)
    assert plant.state.t_s == 0.0


@pytest.mark.parametrize("dt_s", [0.0, -0.01, float("nan"), float("inf"), "0.01", None])
def test_bad_periods_are_refused(dt_s: Any) -> None:
    with pytest.raises(ConfigurationError, match="dt_s"):
        MujocoPlant(PAPER).step(WheelCommand(np.zeros(4), np.zeros(4)), dt_s)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"settings": PlantSettings()}, "settings"),
        ({"robot": "paper"}, "robot"),
        ({"initial_steer_rad": np.full(4, 3.0)}, "initial_steer_rad"),
        ({"initial_steer_rad": [0.0, 0.0, 0.0, -2.3]}, "initial_steer_rad"),
        ({"initial_steer_rad": np.zeros(3)}, "initial_steer_rad"),
        ({"initial_steer_rad": [0.0, np.nan, 0.0, 0.0]}, "initial_steer_rad"),
        ({"initial_pose": (0.0, np.nan, 0.0)}, "initial_pose"),
        ({"initial_pose": (0.0, 0.0)}, "initial_pose"),
    ],
    ids=str,
)
def test_bad_construction_is_refused(kwargs: dict[str, Any], match: str) -> None:
    args = {"robot": PAPER, **kwargs}
    with pytest.raises(ConfigurationError, match=match):
        MujocoPlant(**args)


def test_an_initial_steering_angle_at_the_limit_is_accepted() -> None:
    plant = MujocoPlant(
        ASYM, MujocoPlantSettings.noiseless(), initial_steer_rad=ASYM.steer_min_rad
    )
    np.testing.assert_allclose(plant.state.steer_rad, ASYM.steer_min_rad, atol=1e-9)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"timestep_s": 0.0}, "timestep_s"),
        ({"timestep_s": 0.01}, "timestep_s"),  # too coarse
        ({"chassis_mass_kg": -1.0}, "chassis_mass_kg"),
        ({"wheel_width_m": 0.0}, "wheel_width_m"),
        ({"steer_kp_nm_rad": float("nan")}, "steer_kp_nm_rad"),
        ({"steer_kv_nms_rad": -0.1}, "steer_kv_nms_rad"),
        ({"steer_rate_scale": 0.0}, "steer_rate_scale"),
        ({"friction_torsion_m": -0.001}, "friction_torsion_m"),
        ({"friction_std": -0.1}, "friction_std"),
        ({"drive_torque_noise_std_nm": -1.0}, "drive_torque_noise_std_nm"),
        ({"drive_max_accel_m_s2": 0.0}, "drive_max_accel_m_s2"),
        ({"drive_max_accel_m_s2": float("inf")}, "drive_max_accel_m_s2"),
        ({"condim": 5}, "condim"),
        ({"condim": 1}, "condim"),
        ({"condim": 4.0}, "condim"),  # MJCF wants an integer
    ],
    ids=str,
)
def test_bad_settings_name_the_field(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        MujocoPlantSettings(**kwargs)


def test_good_settings_are_kept() -> None:
    assert MujocoPlantSettings().drive_max_accel_m_s2 is None  # derived from the robot
    assert MujocoPlantSettings(drive_max_accel_m_s2=1.5).drive_max_accel_m_s2 == 1.5
    assert MujocoPlantSettings(condim=np.int64(6)).condim == 6
    assert MujocoPlantSettings(steer_kv_nms_rad=0.0, friction_std=0.0).steer_kv_nms_rad == 0.0


# -- mujoco missing ------------------------------------------------------------------------
def test_mujoco_is_available_here() -> None:
    assert mujoco_available()


def test_without_mujoco_the_plant_says_how_to_install_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setitem(sys.modules, "mujoco", None)  # `import mujoco` now fails
    assert not mujoco_available()
    with pytest.raises(MujocoUnavailableError, match=r"pip install") as info:
        MujocoPlant(PAPER)
    assert isinstance(info.value, ImportError)
    assert "kinematic" in str(info.value)  # ... and names the plant that needs nothing
    assert "<mujoco" in build_mjcf(PAPER)  # writing the model needs no mujoco


# -- MujocoPlant: obstacles ----------------------------------------------------------------
WALL_X_M = 1.5
WALL_GRID = OccupancyGrid.empty((-1.0, -1.5, 3.0, 1.5), 0.05).with_rectangles(
    [(WALL_X_M, -1.5, WALL_X_M + 0.2, 1.5)]
)


@pytest.mark.parametrize("yaw", [0.0, 0.3])
def test_a_chassis_driven_into_a_wall_stops_at_it(yaw: float) -> None:
    plant = MujocoPlant(
        PAPER, MujocoPlantSettings.noiseless(), initial_pose=(0.0, 0.0, yaw), grid=WALL_GRID
    )
    assert plant.chassis_contacts == 0
    command = WheelCommand(np.zeros(4), np.full(4, 0.3 / PAPER.wheel_radius_m))
    outline = PAPER.footprint.outline_m()
    touched = 0
    for _ in range(600):  # 6 s at 0.3 m/s: 1.8 m, well past the wall
        x, _, th = plant.step(command, CONTROL_DT_S).pose
        c, s = math.cos(th), math.sin(th)
        front = float(np.max(x + c * outline[:, 0] - s * outline[:, 1]))
        assert front <= WALL_X_M + 5e-3  # the chassis never passes through the wall
        touched = max(touched, plant.chassis_contacts)
    assert touched > 0 and plant.chassis_contacts > 0
    assert front >= WALL_X_M - 5e-3  # it got there and pushes against it
    assert abs(plant.state.body_velocity[0]) < 0.05


def test_an_open_floor_has_no_chassis_contacts() -> None:
    plant = MujocoPlant(PAPER, MujocoPlantSettings.noiseless())
    run(plant, inverse_kinematics(PAPER, [0.3, 0.1, 0.2]), 1.0)
    assert plant.chassis_contacts == 0


# -- against the kinematic plant -----------------------------------------------------------
def test_the_kinematic_plant_and_mujoco_end_near_each_other() -> None:
    kinematic = Plant(PAPER, PlantSettings.noiseless())
    dynamic = MujocoPlant(PAPER, MujocoPlantSettings.noiseless())
    previous = None
    for k in range(400):
        ramp = min(1.0, (k + 1) / 50)
        if k < 150:
            v = [0.3, 0.0, 0.0]
        elif k < 300:
            v = [0.2, 0.15, 0.0]  # the wheels steer while rolling
        else:
            v = [0.25, 0.0, 0.2]
        command = inverse_kinematics(PAPER, np.array(v) * ramp, "shortest", previous)
        previous = command.steer_rad
        a = kinematic.step(command, CONTROL_DT_S)
        b = dynamic.step(command, CONTROL_DT_S)
    # 0.95 m in 4 s; measured 19 mm and 0.024 rad apart (the contact slips while the
    # wheels steer under way, and turns about 14 % short, see the rotation test). 50 mm and
    # 0.05 rad leave margin; a body-frame or sign error would be off by decimetres.
    assert math.hypot(*a.pose[:2]) > 0.9
    assert math.hypot(*(a.pose[:2] - b.pose[:2])) < 0.05
    assert abs(math.remainder(a.pose[2] - b.pose[2], 2 * math.pi)) < 0.05
    np.testing.assert_allclose(b.steer_rad, a.steer_rad, atol=0.03)
    np.testing.assert_allclose(b.body_velocity, a.body_velocity, atol=0.05)


def test_a_two_wheel_robot_stands_on_its_casters_and_drives_across_its_line() -> None:
    robot = TWO_WHEELS
    plant = MujocoPlant(robot, MujocoPlantSettings.noiseless())
    names = [plant.model.geom(i).name for i in range(plant.model.ngeom)]
    assert names.count("caster0") == names.count("caster1") == 1
    across = np.clip(np.full(2, np.pi / 2), robot.steer_min_rad, robot.steer_max_rad)
    state = run(plant, WheelCommand(across, np.zeros(2)), 1.0)  # steered across at rest
    state = run(plant, WheelCommand(across, np.full(2, 3.0)), 2.0)
    w, _, _, z = plant.data.qpos[3:7]
    tilt = 2.0 * np.arccos(min(1.0, float(np.hypot(w, z))))
    assert tilt < np.radians(1.0)  # without the casters it tipped to 68°
    speed_m_s = 3.0 * robot.wheel_radius_m
    assert np.hypot(*state.pose[:2]) > 0.8 * speed_m_s * 2.0 - 0.05  # casters do not brake
    paper = MujocoPlant(PAPER).model
    assert "caster0" not in [paper.geom(i).name for i in range(paper.ngeom)]
