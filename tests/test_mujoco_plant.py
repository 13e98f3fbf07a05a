from __future__ import annotations

import sys
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from mpc4wis.errors import ConfigurationError
from mpc4wis.model import Robot, WheelCommand
from mpc4wis.planning.costmap import OccupancyGrid
from mpc4wis.sim.generator import ROBOT_KINDS, generate_robot
from mpc4wis.sim.mujoco_plant import (
    MujocoPlant,
    MujocoPlantSettings,
    MujocoUnavailableError,
    build_mjcf,
    mujoco_available,
    obstacle_boxes,
)
from mpc4wis.sim.plant import PlantState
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
# A two-wheel robot has no support across its wheel line, and in MuJoCo its chassis does not
# touch the floor: with the wheels steered across the line it tips over. The dynamic tests
# use robots that stand.
STANDING = [PAPER, ASYM, THREE_WHEELS, SIX_WHEELS]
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
        assert model.actuator_gainprm[act, 0] == pytest.approx(s.drive_kv_nms_rad)
        np.testing.assert_allclose(model.actuator_biasprm[act, 1:3], [0.0, -s.drive_kv_nms_rad])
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
