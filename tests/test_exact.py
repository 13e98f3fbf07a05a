import math

import casadi
import numpy as np
import pytest

from mpc4wis.model import Robot
from mpc4wis.tracker.exact import exact_rows, exact_steer_rows, step_angles, tan_step

PAPER = Robot.paper()
DT = 0.05
LIMIT = PAPER.max_steer_rate_rad_s * DT


def test_the_slope_is_the_tangent_of_one_step_capped_below_a_right_angle():
    assert tan_step(PAPER, DT) == pytest.approx(math.tan(LIMIT))
    fast = Robot.rectangular(max_steer_rate_rad_s=100.0)
    assert math.isfinite(tan_step(fast, DT)) and tan_step(fast, DT) > 1e5


def test_the_rows_hold_exactly_when_no_wheel_turns_by_more_than_a_step():
    rng = np.random.default_rng(3)
    v0 = rng.uniform(-0.4, 0.4, (400, 3))
    v1 = v0 + rng.normal(0.0, 0.08, (400, 3))
    within = turned = 0
    for a, b in zip(v0, v1, strict=True):
        rows = exact_rows(PAPER, DT, a, b[None, :])[0]  # (n_w, 2)
        angles = np.abs(step_angles(PAPER, a, b[None, :])[0])
        holds = np.all(rows <= 0.0, axis=-1)
        clear = np.abs(angles - LIMIT) > 1e-9  # off the boundary itself
        assert np.array_equal(holds[clear], (angles <= LIMIT)[clear])
        within += int(np.sum(holds))
        turned += int(np.sum(~holds))
    assert within > 100 and turned > 100  # both sides of the limit were drawn


def test_a_wheel_that_stops_meets_the_rows_and_a_reversal_does_not():
    v0 = np.array([0.3, 0.0, 0.0])
    stop = exact_rows(PAPER, DT, v0, np.zeros((1, 3)))
    assert np.all(stop == 0.0)
    reverse = exact_rows(PAPER, DT, v0, -v0[None, :])
    assert np.all(np.max(reverse, axis=-1) > 0.0)
    assert np.allclose(np.abs(step_angles(PAPER, v0, -v0[None, :])), math.pi)


def test_rows_follow_each_step_of_a_horizon():
    v0 = np.array([0.2, 0.0, 0.0])
    horizon = np.array([[0.2, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.2, 0.0]])
    rows = exact_rows(PAPER, DT, v0, horizon)
    assert rows.shape == (3, PAPER.n_wheels, 2)
    assert np.all(rows[0] <= 0.0) and np.all(rows[2] <= 0.0)  # held
    assert np.all(np.max(rows[1], axis=-1) > 0.0)  # a quarter turn in one step
    assert np.allclose(np.abs(step_angles(PAPER, v0, horizon)[1]), 0.5 * math.pi)


def test_the_same_function_builds_the_casadi_rows():
    u = casadi.SX.sym("u", 2)
    w = casadi.SX.sym("w", 2)
    slope = tan_step(PAPER, DT)
    rows = casadi.Function(
        "rows", [u, w], [casadi.vertcat(*exact_steer_rows(u[0], u[1], w[0], w[1], slope))]
    )
    a, b = np.array([0.3, 0.1]), np.array([0.2, 0.25])
    expected = exact_steer_rows(a[0], a[1], b[0], b[1], slope)
    assert np.allclose(np.asarray(rows(a, b)).reshape(-1), expected)
