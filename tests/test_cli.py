import json

import pytest

from mpc4wis.cli import main
from mpc4wis.planning.registry import planner_names


def test_regions_json_paper(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["regions", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n_signatures"] == 46
    assert out["n_regions"] == 12
    assert [r["region"] for r in out["regions"]] == list(range(12))
    assert out["regions"][0]["preferred"] == "forward"
    assert out["regions"][0]["sample_velocity"] == [1.0, 0.0, 0.0]
    assert sum(r["signatures"] for r in out["regions"]) == 46


def test_regions_table_for_other_limit(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["regions", "--steer-limit-deg", "90"]) == 0
    out = capsys.readouterr().out
    assert "4 signatures in 4 regions" in out


def test_regions_from_robot_file(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    from mpc4wis.model import Robot

    path = tmp_path / "r.toml"
    Robot.rectangular(steer_min_deg=-120, steer_max_deg=120).to_toml(path)
    assert main(["regions", "--robot", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["n_regions"] == 12


def test_bad_robot_file_is_a_clean_error(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[robot\n")
    assert main(["regions", "--robot", str(path)]) == 2
    assert "not valid TOML" in capsys.readouterr().err


def test_planes_writes_png(tmp_path) -> None:
    out = tmp_path / "planes.png"
    assert main(["planes", "--steer-limit-deg", "120", "-o", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("name", planner_names())
def test_every_registry_name_simulates_and_records(name: str, tmp_path, capsys) -> None:
    from mpc4wis.io.recording import read_mcap

    record = tmp_path / "run.mcap"
    args = ["simulate", "--scenario", "rectangle", "--planner", name, "--seed", "0"]
    code = main([*args, "--time-limit-s", "1.0", "--json", "--record", str(record)])
    assert code == 1  # one second reaches no goal
    summary = json.loads(capsys.readouterr().out)
    assert summary["planner"] == name and summary["sim_time_s"] == pytest.approx(1.0)
    topics = {m.topic for m in read_mcap(record)}
    assert {"/ground_truth/odom", "/cmd_vel", "/joint_states"} <= topics


def test_simulate_records_a_bag_directory(tmp_path, capsys) -> None:
    from mpc4wis.io.recording import read_mcap

    bag = tmp_path / "run"
    args = ["simulate", "--scenario", "rectangle", "--seed", "0", "--time-limit-s", "0.5"]
    assert main([*args, "--json", "--record", str(bag)]) == 1
    capsys.readouterr()
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml", "run_0.mcap"]
    assert {"/odom", "/tf", "/tf_static"} <= {m.topic for m in read_mcap(bag)}


def test_output_paths_are_checked_before_the_run(tmp_path, capsys) -> None:
    missing = tmp_path / "nowhere" / "run.png"
    assert main(["simulate", "--scenario", "rectangle", "-o", str(missing)]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["simulate", "--scenario", "rectangle", "--record", str(tmp_path / "r.bag")]) == 2
    assert ".mcap" in capsys.readouterr().err


def test_a_reader_that_leaves_early_gets_no_traceback() -> None:
    import subprocess
    import sys

    # The reader closes the pipe before the command has written anything (`| head -c 0`).
    proc = subprocess.Popen(
        [sys.executable, "-m", "mpc4wis.cli", "regions", "--steer-limit-deg", "150"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert proc.stdout is not None
    proc.stdout.close()
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 141
    assert b"Traceback" not in err and b"BrokenPipe" not in err, err.decode()


def test_simulate_on_mujoco_with_the_physical_profile(tmp_path, capsys) -> None:
    video = tmp_path / "run.mp4"
    args = ["simulate", "--scenario", "rectangle", "--planner", "follow", "--time-limit-s", "2"]
    code = main(
        [*args, "--plant", "mujoco", "--profile", "physical", "--json", "--video", str(video)]
    )
    summary = json.loads(capsys.readouterr().out)
    assert code == 1  # two seconds reach no goal
    assert (summary["plant"], summary["profile"]) == ("mujoco", "physical")
    assert video.stat().st_size > 1000


def test_simulate_without_offscreen_rendering_writes_the_figure(
    tmp_path, capsys, monkeypatch
) -> None:
    import mpc4wis.sim.video as video_module

    monkeypatch.setattr(video_module, "video_unavailable_reason", lambda: "no GL here")
    video = tmp_path / "run.mp4"
    args = ["simulate", "--scenario", "rectangle", "--planner", "follow", "--time-limit-s", "1"]
    main([*args, "--video", str(video)])
    err = capsys.readouterr().err
    assert "no video: no GL here" in err
    assert not video.exists() and (tmp_path / "run.png").stat().st_size > 1000


def test_an_unknown_plant_is_refused(capsys) -> None:
    with pytest.raises(SystemExit):
        main(["simulate", "--scenario", "rectangle", "--plant", "gazebo"])
    assert "invalid choice: 'gazebo'" in capsys.readouterr().err


def test_a_video_that_is_not_mp4_is_refused_before_the_run(capsys) -> None:
    assert main(["simulate", "--scenario", "rectangle", "--video", "run.avi"]) == 2
    assert "give a file ending in .mp4" in capsys.readouterr().err


def test_experiment_records_plant_and_profile(tmp_path, capsys) -> None:
    args = ["experiment", "--scenarios", "rectangle", "--configs", "follow", "--runs", "1"]
    out = tmp_path / "sweep"
    options = ["--jobs", "1", "--time-limit-s", "2", "--no-figures", "--quiet", "-o", str(out)]
    code = main([*args, *options, "--plant", "mujoco", "--profile", "physical"])
    data = json.loads((out / "results.json").read_text())
    assert code == 0
    assert (data["meta"]["plant"], data["meta"]["profile"]) == ("mujoco", "physical")
    assert {(r["plant"], r["profile"]) for r in data["runs"]} == {("mujoco", "physical")}
    assert "mujoco plant, physical profile" in (out / "table.md").read_text()
