"""The robustness report: targets against the best reference, and a generated sweep."""

from __future__ import annotations

import json

import pytest

from mpc4wis.cli import main
from mpc4wis.model import Robot
from mpc4wis.robustness import robustness_report, run_generated_sweep
from mpc4wis.sim.scenarios import load_scenario


def rec(scenario, config, *, robot="r", status="ok", disc=0, flips=0, time=10.0, col=0, yaw=0.1):
    return {
        "scenario": scenario,
        "robot": robot,
        "config": config,
        "status": status,
        "discontinuities": disc,
        "wheel_flips": flips,
        "travel_time_s": time,
        "collisions": col,
        "yaw_per_m": yaw,
        "scenario_file": None,
    }


def test_targets_against_the_best_reference_of_each_metric():
    records = [
        rec("a", "aug-DWA-1", disc=6, flips=9, time=12.0),
        rec("a", "aug-DWA-2", disc=9, flips=3, time=10.0),
        rec("a", "mpc-daqp", disc=2, flips=1, time=9.9),
        rec("b", "aug-DWA-1", disc=2, flips=1, time=20.0),
        rec("b", "mpc-daqp", disc=1, flips=0, time=20.6),
        rec("b", "mpc-daqp", disc=1, flips=0, time=21.0),
        rec("b", "mpc-daqp", status="timeout", disc=1, time=80.0, col=1),
    ]
    report = robustness_report(records, configs=("mpc-daqp",), held={"a": True, "b": False})
    a, b = report.of("mpc-daqp")
    assert (a.ref_discontinuities, a.ref_wheel_flips, a.best_reference) == (6, 3, "aug-DWA-2")
    assert a.discontinuities_ok and a.wheel_flips_ok and a.time_ratio == pytest.approx(0.99)
    # below 3, the target is 0
    assert not b.discontinuities_ok and b.wheel_flips_ok
    assert (b.runs, b.reached, b.contacts) == (3, 2, 1) and not b.all_reached
    assert b.time_ratio == pytest.approx(20.8 / 20.0)
    totals = report.totals("mpc-daqp")
    assert totals["time_le_best"] == 1 and totals["time_within_5pct"] == 2
    assert totals["held_cases"] == 1
    verdicts = report.passed("mpc-daqp")
    assert not verdicts["every goal reached"] and not verdicts["0 contacts"]
    assert verdicts["time never > +5 %"] and not verdicts["time <= best on >= 95 %"]
    assert report.worst("mpc-daqp", 1) == [b]
    text = report.to_markdown()
    assert "## mpc-daqp" in text and "| b | r | 2/3 | 1 |" in text
    assert json.dumps(report.to_dict(), allow_nan=False)
    assert report.plot().axes


def test_a_case_is_a_course_with_one_robot():
    records = [
        rec("a", "aug-DWA-1", robot="x", time=10.0),
        rec("a", "aug-DWA-1", robot="y", time=30.0),
        rec("a", "mpc-daqp", robot="x", time=11.0),
        rec("a", "mpc-daqp", robot="y", time=20.0),
    ]
    report = robustness_report(records, configs=("mpc-daqp",), held={"a": False})
    ratios = {c.robot: c.time_ratio for c in report.of("mpc-daqp")}
    assert ratios == {"x": pytest.approx(1.1), "y": pytest.approx(2 / 3)}


def test_a_generated_sweep_writes_replayable_files(tmp_path):
    (tmp_path / "worst").mkdir()  # a figure of an earlier report: gone with the new one
    (tmp_path / "worst" / "mpc-daqp-posts-free-999-gone.png").write_bytes(b"")
    sweep, _ = run_generated_sweep(
        tmp_path,
        1,
        "aug-DWA-1,mpc-daqp",
        families=["posts"],
        n_robots=2,
        runs=1,
        time_limit_s=3.0,
        worst_figures=1,
    )
    courses = sorted((tmp_path / "generated" / "courses").glob("*.toml"))
    robots = sorted((tmp_path / "generated" / "robots").glob("*.toml"))
    assert len(courses) == 1 and len(robots) == 2
    names = {Robot.from_toml(p).name for p in robots}
    assert {r["robot"] for r in sweep.records} == names
    assert len(sweep.records) == 4 and {r["status"] for r in sweep.records} == {"timeout"}
    assert all(load_scenario(r["scenario_file"]).name == r["scenario"] for r in sweep.records)
    assert (tmp_path / "robustness.md").read_text().startswith("# Robustness")
    data = json.loads((tmp_path / "robustness.json").read_text())
    assert data["configs"] == ["mpc-daqp"] and len(data["checks"]) == 2
    figures = [p.name for p in (tmp_path / "worst").glob("*.png")]
    assert len(figures) == 1 and figures[0].startswith(f"mpc-daqp-{courses[0].stem}-")
    assert (tmp_path / "time_ratio.png").exists()


def test_the_cli_runs_a_generated_sweep_with_a_given_robot(tmp_path, capsys):
    robot = tmp_path / "wide.toml"
    Robot.rectangular(0.25, 0.25, 0.18, 0.18, name="wide").to_toml(robot)
    code = main(
        [
            "experiment",
            "--generate",
            "1",
            "--family",
            "open",
            "--robot",
            str(robot),
            "--configs",
            "follow",
            "--runs",
            "1",
            "--jobs",
            "1",
            "--time-limit-s",
            "2",
            "--no-figures",
            "--quiet",
            "-o",
            str(tmp_path / "out"),
        ]
    )
    assert code == 0
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    assert [r["robot"] for r in data["runs"]] == ["wide"]
    assert data["runs"][0]["scenario"].startswith("open-")


def test_parts_of_a_generated_sweep_merge_into_one(tmp_path):
    common = dict(families=["open"], n_robots=1, runs=1, time_limit_s=2.0, worst_figures=0)
    a, _ = run_generated_sweep(tmp_path / "a", 1, "aug-DWA-1", **common)
    b, _ = run_generated_sweep(tmp_path / "b", 1, "mpc-daqp", **common)
    code = main(
        [
            "experiment",
            "--merge",
            str(tmp_path / "a"),
            str(tmp_path / "b"),
            "--quiet",
            "--no-figures",
            "-o",
            str(tmp_path / "m"),
        ]
    )
    assert code == 0
    merged = json.loads((tmp_path / "m" / "results.json").read_text())["runs"]
    assert sorted(r["config"] for r in merged) == ["aug-DWA-1", "mpc-daqp"]
    ours = {r["config"]: r for r in a.records + b.records}
    for rec in merged:
        assert rec["travel_time_s"] == ours[rec["config"]]["travel_time_s"]
        assert load_scenario(rec["scenario_file"]).name == rec["scenario"]
    assert (tmp_path / "m" / "robustness.md").exists()
    meta = json.loads((tmp_path / "m" / "results.json").read_text())["meta"]
    assert [e["configs"] for e in meta["merged_from"]] == [["aug-DWA-1"], ["mpc-daqp"]]
    assert "replaced" not in meta
    # a rerun of one configuration replaces its runs in the merged sweep, in place
    rerun, _ = run_generated_sweep(tmp_path / "r", 1, "mpc-daqp", **{**common, "runs": 2})
    m = str(tmp_path / "m")
    assert main(["experiment", "--merge", m, str(tmp_path / "r"), "--quiet", "-o", m]) == 0
    data = json.loads((tmp_path / "m" / "results.json").read_text())
    again = [(r["config"], r["seed"]) for r in data["runs"]]
    assert sorted(again) == [("aug-DWA-1", 0), ("mpc-daqp", 0), ("mpc-daqp", 1)]
    by_seed = {r["seed"]: r for r in rerun.records}
    for rec in data["runs"]:
        if rec["config"] == "mpc-daqp":
            assert rec["travel_time_s"] == by_seed[rec["seed"]]["travel_time_s"]
    assert [e["part"] for e in data["meta"]["merged_from"]] == ["a", "r"]
    assert data["meta"]["replaced"] == [{**meta["merged_from"][1]}]
    # a part on other courses does not merge
    run_generated_sweep(tmp_path / "c", 1, "follow", **{**common, "families": ["posts"]})
    assert (
        main(
            [
                "experiment",
                "--merge",
                str(tmp_path / "a"),
                str(tmp_path / "c"),
                "-o",
                str(tmp_path / "x"),
            ]
        )
        == 2
    )


def _drive(courses, robots, config):
    from mpc4wis.sim.runner import run_closed_loop

    for course in courses:
        for robot in robots:
            result = run_closed_loop(course.scenario(), config, seed=0, robot=robot)
            yield course.name, robot.name, result


def test_the_tracker_drives_generated_courses_with_generated_robots():
    # one course of each family and an asymmetric robot: not the sweep's courses (seed 1)
    from mpc4wis.sim.generator import generate_courses, generate_robots

    courses = generate_courses(4, seed=7, headings=("held",))
    robot = generate_robots(2, seed=7)[1]
    for name, _, result in _drive(courses, [robot], "mpc-daqp"):
        assert result.reached, (name, result.goal_failure)
        assert result.collisions == 0, name


@pytest.mark.slow
def test_the_trackers_reach_every_goal_without_contact_on_unseen_courses_and_robots():
    from mpc4wis.sim.generator import generate_courses, generate_robots

    courses = generate_courses(8, seed=11)
    robots = generate_robots(4, seed=11)
    for config in ("mpc-daqp", "mpc-osqp"):
        for name, robot, result in _drive(courses, robots, config):
            assert result.reached, (config, name, robot, result.goal_failure)
            assert result.collisions == 0, (config, name, robot)
