"""``mpc4wis robot --planner``: goal missions on the CAN loop from the command line."""

from __future__ import annotations

import json
import socket
from pathlib import Path

import pytest

from mpc4wis.can.bus import open_bus
from mpc4wis.cli import main

#: Against the wall clock (loops, threads, processes): run apart from parallel tests.
pytestmark = pytest.mark.realtime

REPO = Path(__file__).resolve().parents[1]

#: A short open-floor course: one goal 0.8 m ahead (a few seconds of driving).
SHORT = ["--goal", "0.8,0", "--time-limit-s", "20"]
#: Simulated drives share the test host's two cores with the loop, the planner and
#: pytest: their encoder frames can come further apart than real drives' 30 ms bound,
#: so these runs use the shared-host feedback bounds (the safety tests keep the robot's).
HOST = ["--robot", str(REPO / "examples" / "robot_sim_host.toml")]


def run_json(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, dict]:  # type: ignore[type-arg]
    code = main(args)
    out, err = capsys.readouterr()
    try:
        return code, json.loads(out)
    except json.JSONDecodeError:
        pytest.fail(f"exit {code} without a JSON report; stderr: {err[-3000:]}")


@pytest.mark.parametrize("executor", ["process", "thread"])
def test_a_goal_on_an_open_floor_is_reached_on_simulated_drives(
    executor: str, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["robot", "--interface", "virtual", "--simulate", "--planner", "follow", *SHORT, *HOST]
    code, report = run_json([*args, "--executor", executor, "--quiet", "--json"], capsys)
    assert code == 0, report["events"]
    # the summary fields of `simulate --json` come first
    assert list(report)[:7] == [
        "reached",
        "collisions",
        "discontinuities",
        "wheel_flips",
        "travel_time_s",
        "min_clearance_m",
        "scrub_m",
    ]
    assert report["reached"] and report["collisions"] == 0 and report["goals_reached"] == 1
    assert 0.5 < report["travel_time_s"] < 20.0
    assert report["executor"] == executor and report["stale_plans"] == 0
    assert report["planner_latency_p99_s"] > 0.0 and report["faults"] == []
    assert report["mission"]["pose_fixes"]["accepted"] > 5  # the world's localisation
    assert report["world"]["steps"] > 100 and report["scenario"] == "open-floor+goal"


def test_the_status_line_reports_the_goal_and_the_planner(
    capsys: pytest.CaptureFixture[str],
) -> None:
    args = ["robot", "--interface", "virtual", "--simulate", "--planner", "follow", *SHORT, *HOST]
    assert main([*args, "--executor", "thread"]) == 0
    captured = capsys.readouterr()
    lines = [ln for ln in captured.err.splitlines() if ln.startswith("robot: t ")]
    assert lines and "goal 1/1" in lines[0] and "planner p99" in lines[0]
    assert "summary: reached 1/1 goals of open-floor+goal with follow" in captured.out


def _multicast_available(port: int) -> bool:
    try:
        bus = open_bus("udp_multicast", None, port)
    except Exception:
        return False
    bus.shutdown()
    return True


@pytest.mark.parametrize("given", ["scenario", "goal"])
def test_the_drives_and_their_world_in_a_second_process(
    given: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = int(probe.getsockname()[1])
    if not _multicast_available(port):
        pytest.skip("UDP multicast on the loopback interface is not available here")
    course = tmp_path / "short.toml"
    course.write_text(
        'name = "short"\ntime_limit_s = 20.0\njitter_m = 0.0\n'
        "[map]\nresolution_m = 0.05\nbounds_m = [-2.0, -2.0, 3.0, 2.0]\n"
        "[start]\nx_m = 0.0\ny_m = 0.0\nyaw_deg = 0.0\n"
        "[[goals]]\nx_m = 0.8\ny_m = 0.0\n"
    )
    args = ["robot", "--interface", "udp_multicast", "--port", str(port), "--simulate"]
    where = ["--scenario", str(course)] if given == "scenario" else SHORT
    mission = ["--planner", "follow", *where, *HOST, "--quiet", "--json"]
    code, report = run_json([*args, *mission], capsys)
    name = "short" if given == "scenario" else "open-floor+goal"
    assert report["scenario"] == name and report["collisions"] == 0
    assert report["world"]["steps"] > 10  # the child's world measured the true trajectory
    assert report["mission"]["pose_fixes"]["accepted"] >= 1  # fixes came over UDP
    if code != 0:
        # Two cores, three busy processes (loop, drives, planner): the simulated drives
        # can starve and their feedback go stale or late; that must be all, and safe.
        starved = {"stale_feedback", "late_feedback", "missing_heartbeat", "estop"}
        assert set(report["faults"]) <= starved, report["events"]
        assert report["events"][-1]["kind"] in ("disarmed", "estop")
        assert report["counters"]["blocked_after_disarm"] == 0
    else:
        assert report["reached"] and report["mission"]["pose_fixes"]["accepted"] > 5


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--commands", "c.toml", "--scenario", "maze"], "--scenario: only for a goal mission"),
        (["--planner", "follow"], "--planner: give the goals"),
        (["--planner", "follow", "--goal", "1,0", "--pose-udp", "0"], "--pose-udp: with"),
        (["--planner", "follow", "--goal", "1,0", "--repeat"], "--repeat: only for"),
        (["--planner", "follow", "--goal", "1,0", "--plan-rate-hz", "0"], "--plan-rate-hz"),
    ],
)
def test_mission_options_are_checked_before_anything_arms(
    extra: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["robot", "--interface", "virtual", "--simulate", *extra]) == 2
    assert message in capsys.readouterr().err


def test_a_goal_on_simulated_drives_over_mujoco(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["robot", "--interface", "virtual", "--simulate", "--planner", "follow", *SHORT, *HOST]
    world = ["--plant", "mujoco", "--profile", "physical"]
    code, report = run_json([*args, *world, "--executor", "thread", "--quiet", "--json"], capsys)
    assert (report["plant"], report["profile"]) == ("mujoco", "physical")
    assert report["world"]["steps"] > 100  # the MuJoCo plant stepped by the drives
    assert report["collisions"] == 0 and report["counters"]["blocked_after_disarm"] == 0
    if code == 0:
        assert report["reached"] and report["goals_reached"] == 1
    else:  # two busy cores can starve the simulated drives: that must be all, and safe
        starved = {"stale_feedback", "late_feedback", "missing_heartbeat", "estop"}
        assert set(report["faults"]) <= starved, report["events"]
