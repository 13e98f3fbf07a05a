"""``mpc4wis ros2``: the loop as a ROS 2 node, with a second process playing the ROS side."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from mpc4wis.cli import main
from mpc4wis.ros2.participant import CYCLONEDDS_URI, ROS_DOMAIN_ID, loopback_config

#: Against the wall clock (loops, threads, processes): run apart from parallel tests.
pytestmark = pytest.mark.realtime

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def slack_robot(tmp_path_factory: pytest.TempPathFactory) -> list[str]:
    """The shared-host robot with feedback bounds slack enough for three processes.

    These tests check the ROS 2 side, not the loop's timing: the loop, the filter or
    planner process and the ROS node share two cores with pytest here, and a starved
    simulated drive must not end a run whose topics are under test.
    """
    text = (REPO / "examples" / "robot_sim_host.toml").read_text()
    for key, value in (
        ("feedback_timeout_s", "0.2"),
        ("heartbeat_timeout_s", "0.6"),
        ("drive_watchdog_s", "0.25"),
        ("max_feedback_latency_s", "0.15"),
    ):
        lines = [
            f"{key} = {value}" if line.startswith(f"{key} =") else line
            for line in text.splitlines()
        ]
        text = "\n".join(lines) + "\n"
    path = tmp_path_factory.mktemp("robot") / "slack.toml"
    path.write_text(text)
    return ["--robot", str(path)]


#: A domain of this run's own (parallel runs on one host must not hear each other).
DOMAIN = 100 + os.getpid() % 50
os.environ[CYCLONEDDS_URI] = loopback_config()  # before any participant: loopback only

#: The ROS 2 side: a node with its own participant (no mpc4wis code on the wire path but
#: the generated message types); rosbags' own CDR decodes the bytes it receives.
NODE = """
import json, math, select, sys, time
from rosbags.typesys import Stores, get_typestore
from mpc4wis.ros2 import convert, messages as m
from mpc4wis.ros2.participant import Ros2Participant
store = get_typestore(Stores.ROS2_JAZZY)
seen = {"odom": 0, "tf": 0, "tf_static": 0, "joint_states": 0, "diagnostics": 0}
first = {}
with Ros2Participant() as p:
    subs = {
        "odom": p.subscriber("/odom", m.Odometry),
        "tf": p.subscriber("/tf", m.TFMessage, "tf"),
        "tf_static": p.subscriber("/tf_static", m.TFMessage, "tf_static"),
        "joint_states": p.subscriber("/joint_states", m.JointState, "sensor_data"),
        "diagnostics": p.subscriber("/diagnostics", m.DiagnosticArray),
    }
    {setup}
    start, t0 = time.time(), None
    # until the test closes stdin (its run is over), at most {seconds} s; t counts from
    # the first odometry heard, so the script plays while the run runs however slow it starts
    while time.time() - start < {seconds} and not select.select([sys.stdin], [], [], 0)[0]:
        if t0 is None and seen["odom"]:
            t0 = time.time()
        t = 0.0 if t0 is None else time.time() - t0
        {each}
        for key, sub in subs.items():
            got = sub.take()
            seen[key] += len(got)
            if got:  # the newest: the odometry's covariance after driving
                first[key] = got[-1]
        time.sleep(0.05)
odom = store.deserialize_cdr(first["odom"].serialize(), "nav_msgs/msg/Odometry")
joints = store.deserialize_cdr(first["joint_states"].serialize(), "sensor_msgs/msg/JointState")
static = first["tf_static"]
print(json.dumps({
    "seen": seen,
    "odom_frames": [odom.header.frame_id, odom.child_frame_id],
    "odom_cov_xx": float(odom.pose.covariance[0]),
    "odom_cov_zz": float(odom.pose.covariance[14]),
    "odom_stamp_s": odom.header.stamp.sec + 1e-9 * odom.header.stamp.nanosec,
    "joints": list(joints.name),
    "static": [(t.header.frame_id, t.child_frame_id) for t in static.transforms],
    "now_s": time.time(),
}))
"""


def ros_node(seconds: float, setup: str = "", each: str = "pass") -> subprocess.Popen[str]:
    code = NODE.replace("{setup}", setup).replace("{each}", each)
    code = code.replace("{seconds}", str(seconds))
    env = {**os.environ, CYCLONEDDS_URI: loopback_config(), ROS_DOMAIN_ID: str(DOMAIN)}
    return subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(code)],
        env=env,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def finish(node: subprocess.Popen[str]) -> dict:  # type: ignore[type-arg]
    out, err = node.communicate(input="", timeout=60)  # closes its stdin: the node ends
    assert node.returncode == 0, err
    return json.loads(out)


@pytest.fixture
def run(slack_robot: list[str], capsys: pytest.CaptureFixture[str], monkeypatch):  # type: ignore[no-untyped-def]
    def go(args: list[str]) -> tuple[int, dict]:  # type: ignore[type-arg]
        monkeypatch.setenv(ROS_DOMAIN_ID, str(DOMAIN))
        code = main(
            ["ros2", "--interface", "virtual", "--simulate", *slack_robot, *args, "--json"]
        )
        return code, json.loads(capsys.readouterr().out)

    return go


#: A teleop that turns its heading from 120° to 140°, past the wheels' 130°.
TELEOP = (
    "pub = p.publisher('/cmd_vel_in', m.TwistStamped)",
    "h = math.radians(120.0 if t < 2.5 else 140.0); "
    "pub.write(convert.twist_stamped(time.time(), 0.3 * math.cos(h), 0.3 * math.sin(h), 0.0))",
)


@pytest.mark.parametrize("filtered", [True, False], ids=["filter", "no-filter"])
def test_the_filter_drives_the_robot_from_a_ros_node_and_publishes_its_state(
    filtered: bool,
    run,  # type: ignore[no-untyped-def]
) -> None:
    node = ros_node(60.0, *TELEOP)
    extra = [] if filtered else ["--no-filter"]
    code, report = run(["--mode", "filter", "--duration-s", "6", *extra])
    seen = finish(node)
    assert code == 0, report["events"]
    # a starved host hears fewer commands (20 Hz published, seen here as low as 7 Hz);
    # each command counts at most once, at the first cycle that sends what it made
    received, samples = report["cmd_vel_in"]["received"], report["latency"]["samples"]
    assert received > 15 and 10 < samples <= received
    # from the command's stamp to the set-point made of it: the 20 Hz filter rate and
    # the filter's process beside the loop (unfiltered: the 100 Hz loop's next cycle)
    assert 0.0 < report["latency"]["p50_s"] < (0.1 if filtered else 0.05)
    assert report["publish_errors"] == 0
    if filtered:  # past 130° the robot slides along the boundary: no stop
        assert report["discontinuities"] == 0 and report["filter"]["tracked"] > 10
    else:  # the flip manager stops and swings the wheels when the heading crosses 130°
        assert report["discontinuities"] >= 1 and "filter" not in report
    # the ROS side heard every topic, and rosbags' CDR reads the bridge's bytes
    assert all(seen["seen"][k] > 0 for k in ("odom", "tf", "joint_states", "diagnostics"))
    assert seen["seen"]["tf_static"] == 1
    assert seen["odom_frames"] == ["odom", "base_link"]
    assert seen["odom_cov_xx"] > 0.0 and seen["odom_cov_zz"] >= 1e6  # real, z unobserved
    assert abs(seen["odom_stamp_s"] - seen["now_s"]) < 30.0  # wall-clock stamps
    assert seen["joints"][:1] == ["front_left_steer"] and len(seen["joints"]) == 8
    assert ("base_link", "front_left_steer_link") in [tuple(s) for s in seen["static"]]


# Sent once, as `ros2 topic pub --once` does: when the node's subscription has matched.
GOAL = (
    "pub = p.publisher('/goal_pose', m.PoseStamped); sent = False",
    "sent = sent or (pub.matched_subscribers() > 0 and "
    "pub.write(convert.pose_stamped(time.time(), 1.5, 0.0, 0.785)) is None)",
)
PLAN = (
    "pub = p.publisher('/plan', m.Path); sent = False",
    "sent = sent or (pub.matched_subscribers() > 0 and pub.write(convert.path_msg("
    "time.time(), [[0, 0, 0.785], [0.8, 0.0, 0.785], [1.5, 0.0, 0.785]])) is None)",
)


@pytest.mark.parametrize(("mode", "topic"), [("navigator", GOAL), ("controller", PLAN)])
def test_a_goal_or_a_plan_from_a_ros_node_is_reached(
    mode: str,
    topic: tuple[str, str],
    run,  # type: ignore[no-untyped-def]
) -> None:
    node = ros_node(25.0, *topic)
    args = ["--mode", mode, "--planner", "follow", "--scenario", "rectangle"]
    code, report = run([*args, "--max-goals", "1", "--duration-s", "40"])
    node.kill()
    node.communicate()
    assert code == 0, report["events"]
    assert report["goals"]["taken"] == 1 and report["goals"]["refused"] == 0
    assert report["world"]["collisions"] == 0
    x, y, _ = report["world"]["true_pose"]
    assert abs(x - 1.5) < 0.3 and abs(y) < 0.3
    assert report["mission"]["goals_reached"] == 1


MAP_AND_GOAL = (
    "from mpc4wis.sim.scenarios import load_scenario; "
    "grid = load_scenario('rectangle').costmap.grid; "
    "p.publisher('/map', m.OccupancyGrid, 'map').write("
    "convert.occupancy_grid_to_msg(grid, time.time())); " + GOAL[0],
    GOAL[1],
)


def test_a_navigator_without_a_scenario_plans_on_the_latched_map(run) -> None:  # type: ignore[no-untyped-def]
    node = ros_node(25.0, *MAP_AND_GOAL)  # the map is published before the navigator starts
    args = ["--mode", "navigator", "--planner", "follow", "--start", "0,0,45", "--max-goals", "1"]
    code, report = run([*args, "--duration-s", "40"])
    node.kill()
    node.communicate()
    assert code == 0, report["events"]
    assert report["goals"]["taken"] == 1 and report["goals_reached"] == 1
    assert report["mission"]["goals_reached"] == 1


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--mode", "filter", "--max-goals", "1"], "--max-goals: only for"),
        (["--mode", "navigator", "--no-filter", "--scenario", "maze"], "--no-filter: only"),
        (["--mode", "navigator", "--scenario", "maze", "--start", "0,0,0"], "--start: the"),
        (["--mode", "controller", "--map-wait-s", "0.3"], "/map: no map within 0.3 s"),
        (["--mode", "filter", "--filter-rate-hz", "0"], "--filter-rate-hz"),
    ],
)
def test_options_are_checked_before_anything_runs(
    extra: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["ros2", "--interface", "virtual", "--simulate", *extra]) == 2
    assert message in capsys.readouterr().err


def test_a_ros2_run_is_recorded_in_the_ros2_mcap_profile(tmp_path: Path, run) -> None:  # type: ignore[no-untyped-def]
    from mpc4wis.io.recording import read_mcap

    bag = tmp_path / "run.mcap"
    code, report = run(["--mode", "filter", "--duration-s", "1.5", "--record", str(bag)])
    assert code == 0, report["events"]
    topics = {m.topic for m in read_mcap(bag)}
    assert {"/odom", "/tf", "/joint_states", "/cmd_vel"} <= topics
