import math

import numpy as np
import pytest

from mpc4wis.errors import ConfigurationError
from mpc4wis.io.recording import TOPICS, McapRecorder, read_mcap
from mpc4wis.sim.runner import run_closed_loop


@pytest.fixture(scope="module")
def short_run():
    return run_closed_loop("maze", "follow", "basic", seed=3, time_limit_s=12.0)


def test_run_round_trips_through_mcap(short_run, tmp_path) -> None:
    path = tmp_path / "run.mcap"
    counts = short_run.save_mcap(path)
    messages = list(read_mcap(path))
    topics = {m.topic for m in messages}
    n = len(short_run.log)
    assert counts["/ground_truth/odom"] == n
    assert counts["/discontinuity_events"] == len(short_run.events)
    assert topics == {t for t, c in counts.items() if c > 0}
    odom = [m for m in messages if m.topic == "/ground_truth/odom"]
    stamps = np.array([m.log_time_ns for m in odom]) * 1e-9
    np.testing.assert_allclose(stamps, short_run.log.t_s, atol=1e-9)
    last = odom[-1].message
    assert last.header.frame_id == "map"
    assert last.pose.pose.position.x == pytest.approx(short_run.log.pose[-1, 0])
    yaw = 2 * math.atan2(last.pose.pose.orientation.z, last.pose.pose.orientation.w)
    assert math.cos(yaw - short_run.log.pose[-1, 2]) == pytest.approx(1.0)
    joints = next(m for m in messages if m.topic == "/joint_states").message
    assert len(joints.name) == 8 and joints.name[0] == "front_left_steer"


def test_decimated_recording(short_run, tmp_path) -> None:
    counts = short_run.save_mcap(tmp_path / "slow.mcap", rate_hz=10.0)
    assert counts["/cmd_vel"] == pytest.approx(len(short_run.log) / 10, abs=2)
    with pytest.raises(ConfigurationError, match="rate_hz"):
        short_run.save_mcap(tmp_path / "bad.mcap", rate_hz=-1.0)


def test_recorder_writes_events_with_their_fields(tmp_path) -> None:
    path = tmp_path / "ev.mcap"
    with McapRecorder(path, ["a", "b"]) as rec:
        rec.twist("/cmd_vel", 0.5, (0.1, 0.0, float("nan")))
        rec.event(1.25, (1,), (1, 1), (1, -1), (0.2, 0.0, 0.1), "basic")
    msgs = list(read_mcap(path))
    assert [m.topic for m in msgs] == ["/cmd_vel", "/discontinuity_events"]
    assert msgs[0].message.angular.z == 0.0  # NaN is never written
    ev = msgs[1].message
    assert msgs[1].log_time_ns == 1_250_000_000
    assert list(ev.to_branches) == [1, -1] and ev.cause == "basic"
    assert set(TOPICS) >= {"/cmd_vel", "/discontinuity_events"}


def test_can_loop_records_the_same_topics(tmp_path) -> None:
    from mpc4wis.can.loop import run_virtual
    from mpc4wis.can.recording import LoopRecorder
    from mpc4wis.can.sources import ScriptedSource, Segment
    from mpc4wis.flip_manager import FlipManager
    from mpc4wis.model import Robot

    robot = Robot.paper()
    controller = FlipManager(robot)
    path = tmp_path / "loop.mcap"
    recorder = LoopRecorder(path, robot, controller)
    source = ScriptedSource([Segment(0.6, vx=0.2), Segment(0.6, vx=-0.2, vy=0.15)])
    try:
        run = run_virtual(robot, source, flip_manager=controller, cycle_hook=recorder)
    finally:
        recorder.close()
    messages = list(read_mcap(path))
    counts = recorder.counts
    assert counts["/joint_states"] == counts["/localization/odom"] >= run.report.stats.cycles - 1
    assert {m.topic for m in messages} >= {"/localization/odom", "/joint_states", "/cmd_vel"}
    assert counts["/discontinuity_events"] == len(controller.events)
    times = [m.log_time_ns for m in messages if m.topic == "/joint_states"]
    assert times == sorted(times)
