"""The steering-limit velocity filter: smooth commands out, inputs inside passed unchanged."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc4wis.constraints import in_smooth_set, smooth_set
from mpc4wis.errors import ConfigurationError
from mpc4wis.flip_manager import FlipManager
from mpc4wis.model import Robot, inverse_kinematics
from mpc4wis.stack import NavigationStack, StackSettings
from mpc4wis.velocity_filter import VelocityFilter, VelocityFilterSettings

PAPER = Robot.paper()
#: Asymmetric limits: the front wheels reach further one way, the rear the other.
LOPSIDED = Robot.rectangular(
    half_wheelbase_front_m=0.25,
    half_wheelbase_rear_m=0.25,
    half_track_left_m=0.18,
    half_track_right_m=0.18,
    steer_min_deg=[-100.0, -140.0, -140.0, -100.0],
    steer_max_deg=[140.0, 100.0, 100.0, 140.0],
)
FORWARD = (1, 1, 1, 1)
_FILTERS: dict[str, VelocityFilter] = {}


def prepared(robot: Robot) -> VelocityFilter:
    """One prepared filter per robot for the module (pieces take a second to build)."""
    key = "paper" if robot is PAPER else "lopsided"
    if key not in _FILTERS:
        f = VelocityFilter(robot)
        f.prepare()
        _FILTERS[key] = f
    f = _FILTERS[key]
    f.reset()
    return f


def random_inputs(rng: np.random.Generator, robot: Robot, n: int) -> np.ndarray:
    """Inputs up to 1.5 times the velocity limits, a tenth of them held for a while."""
    limits = np.asarray(robot.max_body_velocity)
    v = rng.uniform(-1.5, 1.5, (n, 3)) * limits
    held = rng.random(n) < 0.9
    for k in np.flatnonzero(held)[1:]:  # the same input again: controllers publish at rate
        v[k] = v[k - 1]
    return v


@pytest.mark.parametrize("robot", [PAPER, LOPSIDED], ids=["paper", "lopsided"])
def test_no_command_leaves_the_smooth_set_over_random_inputs(robot: Robot) -> None:
    f = prepared(robot)
    rng = np.random.default_rng(7)
    n = 5000  # two robots: 10^4 inputs
    inputs = random_inputs(rng, robot, n)
    branches, v0 = FORWARD, np.zeros(3)
    outputs, out_branches, flips = [], [], 0
    for k in range(n):
        out = f.filter(0.05 * k, inputs[k], v0, branches)
        outputs.append(out.velocity)
        out_branches.append(out.branches)
        if out.flip:
            flips += 1
            branches = out.branches  # the flip manager switches at rest
            v0 = np.zeros(3)
        else:
            v0 = out.velocity
    outputs_ = np.array(outputs)
    pairs = zip(outputs_, out_branches, strict=True)
    assert all(in_smooth_set(robot, v, b, margin=-1e-9) for v, b in pairs)
    assert np.all(np.abs(outputs_) <= np.asarray(robot.max_body_velocity) + 1e-9)
    stats = f.stats()
    # all three answers occur: passed, tracked along the boundary, deliberate flips
    assert stats["passed"] > 100 and stats["tracked"] > 100 and stats["flips"] > 5
    assert flips >= stats["flips"]


def _inside_samples(robot: Robot, branches: tuple[int, ...], n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    limits = np.asarray(robot.max_body_velocity)
    v = rng.uniform(-1.0, 1.0, (n, 3)) * limits
    return v[in_smooth_set(robot, v, branches, margin=1e-6)]


@pytest.mark.parametrize("robot", [PAPER, LOPSIDED], ids=["paper", "lopsided"])
def test_inputs_inside_the_set_pass_unchanged_from_rest(robot: Robot) -> None:
    f = prepared(robot)
    samples = _inside_samples(robot, FORWARD, 2000, seed=3)
    assert len(samples) > 200
    for k, v in enumerate(samples):
        out = f.filter(0.05 * k, v, np.zeros(3), FORWARD)
        assert out.passed and not out.flip and out.status == "passed"
        assert np.array_equal(out.velocity, v)  # bit for bit
    assert f.stats()["passed"] == len(samples)


@settings(max_examples=200, deadline=None)
@given(
    piece=st.integers(0, 100),
    a=st.tuples(*[st.floats(0.0, 1.0)] * 3),
    scale=st.floats(0.05, 1.0),
    mix=st.floats(0.0, 1.0),
)
def test_an_input_in_the_piece_of_the_present_command_passes(
    piece: int, a: tuple[float, float, float], scale: float, mix: float
) -> None:
    f = prepared(PAPER)
    pieces = smooth_set(PAPER, FORWARD)
    p = pieces[piece % len(pieces)]
    # two velocities inside one convex piece: its centre mixed with a point of it
    d = np.asarray(a) - 0.5
    v_in = p.center + mix * d
    if not p.contains(v_in, 1e-6):
        v_in = p.center.copy()
    limits = np.asarray(PAPER.max_body_velocity)
    v_in = v_in * scale * float(np.min(limits / np.maximum(np.abs(v_in), 1e-12)))
    v0 = 0.5 * p.center * float(np.min(limits))
    out = f.filter(0.0, v_in, v0, FORWARD)
    assert out.passed and np.array_equal(out.velocity, v_in)


def test_a_command_the_wheels_cannot_follow_slides_along_the_boundary() -> None:
    f = VelocityFilter(PAPER, VelocityFilterSettings(flips=False))
    # straight ahead, then a turn on the spot: the yaw rate alone leaves the forward set
    # of this robot's ±130° wheels only where it asks for more than the wheels reach
    outside = np.array([-0.4, 0.3, 0.0])
    assert not in_smooth_set(PAPER, outside, FORWARD)
    v0 = np.zeros(3)
    for k in range(40):
        out = f.filter(0.05 * k, outside, v0, FORWARD)
        assert not out.passed and not out.flip
        assert in_smooth_set(PAPER, out.velocity, FORWARD, margin=-1e-9)
        v0 = out.velocity
    assert float(np.linalg.norm(v0)) > 0.05  # it moves, inside the set, toward the input
    assert f.stats()["tracked"] == 40


def test_a_lasting_command_on_the_other_branches_becomes_a_flip_until_switched() -> None:
    f = prepared(PAPER)
    v0, t = np.zeros(3), 0.0
    for _ in range(20):  # driving forward: passed
        v0 = f.filter(t, [0.4, 0.0, 0.0], v0, FORWARD).velocity
        t += 0.05
    backwards = np.array([-0.45, 0.0, 0.0])
    out, first = None, t
    for _ in range(80):
        out = f.filter(t, backwards, v0, FORWARD)
        if out.flip:
            break
        assert in_smooth_set(PAPER, out.velocity, FORWARD, margin=-1e-9)
        v0, t = out.velocity, t + 0.05
    assert out is not None and out.flip and out.status == "flip-request"
    assert out.branches == (-1, -1, -1, -1)
    # moving, a flip needs a stop: the filter first slows down inside the present set
    assert t > first
    assert in_smooth_set(PAPER, out.velocity, out.branches, margin=-1e-9)
    # repeated while the wheels have not switched, forgotten once they have
    again = f.filter(t + 0.05, backwards, np.zeros(3), FORWARD)
    assert again.flip and again.branches == out.branches
    after = f.filter(t + 0.1, backwards, np.zeros(3), out.branches)
    assert not after.flip and after.passed
    assert f.stats()["flips"] == 1


def test_a_slide_far_from_the_inputs_direction_becomes_a_flip_after_the_hold_time() -> None:
    from mpc4wis.tracker.advisor import FlipAdvisorSettings

    # a flip the advisor would never pay for: only the deviation bound asks for it
    costly = FlipAdvisorSettings(weight=1e6)
    bound = VelocityFilterSettings(flip=costly, max_deviation_deg=30.0, deviation_hold_s=0.4)
    f = VelocityFilter(PAPER, bound)
    v0, t = np.zeros(3), 0.0
    for _ in range(20):  # moving forward
        v0 = f.filter(t, [0.4, 0.0, 0.0], v0, FORWARD).velocity
        t += 0.05
    backwards = np.array([-0.4, 0.05, 0.0])  # 173°: the best slide is 130°, 43° off
    first, out = t, None
    for _ in range(60):
        out = f.filter(t, backwards, v0, FORWARD)
        if out.flip:
            break
        v0, t = out.velocity, t + 0.05
    assert out is not None and out.flip and in_smooth_set(PAPER, out.velocity, out.branches)
    assert t - first >= bound.deviation_hold_s - 1e-9
    # without the bound the slide goes on
    g = VelocityFilter(PAPER, VelocityFilterSettings(flip=costly, max_deviation_deg=None))
    v0 = np.zeros(3)
    for k in range(60):
        out = g.filter(0.05 * k, backwards, v0, FORWARD)
        assert not out.flip
        v0 = out.velocity


def test_a_non_finite_input_decelerates_to_rest_inside_the_set() -> None:
    f = prepared(PAPER)
    v0 = np.array([0.4, 0.0, 0.0])
    out = f.filter(0.0, [np.nan, 0.0, 0.0], v0, FORWARD)
    assert out.status == "stop" and not out.flip
    assert 0.0 <= out.velocity[0] < 0.4 and in_smooth_set(PAPER, out.velocity, FORWARD)
    assert f.stats()["stops"] == 1


def test_the_answer_is_read_only() -> None:
    out = prepared(PAPER).filter(0.0, [0.1, 0.0, 0.0], np.zeros(3), FORWARD)
    with pytest.raises(ValueError, match="read-only"):
        out.velocity[0] = 1.0


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda f: f.filter(0.0, [0.1, 0.0], np.zeros(3), FORWARD), "v_in: expected"),
        (lambda f: f.filter(0.0, [0.1, 0.0, 0.0], np.zeros(3), (1, 1, 1)), "branches"),
        (lambda f: f.filter(float("nan"), [0.1, 0.0, 0.0], np.zeros(3), FORWARD), "t_s"),
    ],
)
def test_bad_calls_are_refused_by_name(call, message: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ConfigurationError, match=message):
        call(prepared(PAPER))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"backend": "nope"}, "nope"),
        ({"flips": 1}, "flips"),
        ({"request_timeout_s": 0.0}, "request_timeout_s"),
        ({"max_deviation_deg": 0.0}, "max_deviation_deg"),
        ({"tracker": object()}, "tracker: expected TrackerSettings"),
    ],
)
def test_settings_are_checked(kwargs: dict, message: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(ConfigurationError, match=message):
        VelocityFilterSettings(**kwargs)


class _Still:
    def pose(self, t_s: float) -> np.ndarray:
        return np.zeros(3)

    def velocity(self, t_s: float) -> np.ndarray:
        return np.zeros(3)


def _drive(stack: NavigationStack, seconds: float) -> None:
    """Step the stack with the wheels following their commands exactly."""
    steer, speed = np.zeros(4), np.zeros(4)
    for k in range(round(seconds * 100)):
        cmd = stack.step(0.01 * k, steer, speed, _Still())
        assert cmd is not None
        steer, speed = np.asarray(cmd.steer_rad), np.asarray(cmd.speed_rad_s)


def test_the_stack_filters_a_velocity_mission_and_its_flips_go_through_the_manager() -> None:
    # a teleop that turns its heading from 120° to 140°, past the wheels' 130°: without the
    # filter the flip manager stops and swings every wheel by 160°; with it the robot
    # slides along the 130° boundary, a flip not being worth its stop
    def teleop(t_s: float, pose: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        heading = np.radians(120.0 if t_s < 2.0 else 140.0)
        return 0.4 * np.array([np.cos(heading), np.sin(heading), 0.0])

    counts = {}
    for filtered in (False, True):
        fm = FlipManager(PAPER)
        vf = prepared(PAPER) if filtered else None
        s = StackSettings(velocity_rate_hz=20.0)
        stack = NavigationStack(PAPER, fm, velocity_source=teleop, velocity_filter=vf, settings=s)
        stack.prepare()
        _drive(stack, 5.0)
        counts[filtered] = fm.discontinuities
        if filtered:  # still on the forward branches, on their boundary
            assert tuple(fm.branches) == FORWARD
            assert in_smooth_set(PAPER, stack.velocity_planned, FORWARD, margin=-1e-9)
    assert counts == {False: 1, True: 0}


def test_a_filter_needs_a_source_and_the_same_robot() -> None:
    with pytest.raises(ConfigurationError, match="velocity_filter: filters the commands"):
        NavigationStack(PAPER, FlipManager(PAPER), velocity_filter=prepared(PAPER))
    other = VelocityFilter(LOPSIDED, VelocityFilterSettings(flips=False))
    with pytest.raises(ConfigurationError, match="another robot"):
        NavigationStack(
            PAPER, FlipManager(PAPER), velocity_source=lambda t, p, v: None, velocity_filter=other
        )


def test_inverse_kinematics_of_a_passed_input_is_continuous() -> None:
    # a sanity check of "inside": the wheels realise a passed input on their branches
    v = _inside_samples(PAPER, FORWARD, 50, seed=11)[0]
    out = prepared(PAPER).filter(0.0, v, np.zeros(3), FORWARD)
    angles, _ = inverse_kinematics(PAPER, out.velocity)
    assert np.all(np.abs(angles) <= np.radians(130.0) + 1e-9)
