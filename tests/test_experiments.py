import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from mpc4wis.cli.experiment import register
from mpc4wis.dwa_reference import PAPER_CONFIGS
from mpc4wis.errors import ConfigurationError
from mpc4wis.experiments import (
    RECORD_FIELDS,
    RunSpec,
    format_comparison,
    format_table,
    format_trends,
    paper_trends,
    resolve_configs,
    resolve_scenarios,
    run_one,
    run_sweep,
    summarise,
    winner,
)
from mpc4wis.planning.registry import PLANNERS, planner_names, register_planner
from mpc4wis.sim.scenarios import SCENARIO_NAMES
from mpc4wis.sim.traces import load_traces


# -- names ---------------------------------------------------------------------------------------
def test_resolve_scenarios():
    assert resolve_scenarios("all") == SCENARIO_NAMES
    assert resolve_scenarios("maze, rectangle,maze") == ("maze", "rectangle")
    assert resolve_scenarios(["figure-8"]) == ("figure-8",)
    with pytest.raises(ConfigurationError, match="unknown scenario 'moon'"):
        resolve_scenarios("rectangle,moon")
    with pytest.raises(ConfigurationError, match="no scenario file"):
        resolve_scenarios("missing.toml")
    with pytest.raises(ConfigurationError):
        resolve_scenarios(" , ")


def test_resolve_configs():
    assert resolve_configs("paper") == PAPER_CONFIGS
    assert resolve_configs("aug-DWA-2,baseline-2") == ("aug-DWA-2", "baseline-2")
    everything = resolve_configs("all")
    assert everything[: len(PAPER_CONFIGS)] == PAPER_CONFIGS
    assert set(planner_names()) <= set(everything)
    with pytest.raises(ConfigurationError, match="unknown configuration 'aug-DWA-7'"):
        resolve_configs("aug-DWA-7")


# -- statistics and the table ---------------------------------------------------------------------
def record(scenario, config, seed, disc, time_s, status="ok"):
    rec = dict.fromkeys(RECORD_FIELDS)
    rec.update(
        scenario=scenario,
        config=config,
        seed=seed,
        status=status,
        discontinuities=None if status == "failed" else disc,
        travel_time_s=None if status == "failed" else time_s,
        collisions=0,
        min_clearance_m=0.2,
    )
    return rec


def synthetic():
    recs = []
    for seed, (a, b, c) in enumerate([(5, 1, 1), (7, 2, 1), (9, 1, 2)]):
        recs.append(record("maze", "baseline-2", seed, a, 130.0 + seed))
        recs.append(record("maze", "aug-DWA-1", seed, b, 125.0 - seed))
        recs.append(record("maze", "aug-DWA-2", seed, c, 124.0))
    recs.append(record("maze", "aug-DWA-2", 3, None, None, status="failed"))
    recs.append(record("maze", "aug-DWA-1", 3, 12, 300.0, status="timeout"))
    return recs


def test_summary_statistics():
    summary = summarise(synthetic())["maze"]
    s = summary["baseline-2"]["discontinuities"]
    assert (s["n"], s["mean"], s["median"]) == (3, 7.0, 7.0)
    assert s["std"] == pytest.approx(np.std([5, 7, 9], ddof=1))
    aug1 = summary["aug-DWA-1"]
    # The timed-out run counts for discontinuities, not for the travel time.
    assert aug1["discontinuities"]["n"] == 4 and aug1["travel_time_s"]["n"] == 3
    assert (aug1["runs"], aug1["ok"], aug1["timeout"], aug1["failed"]) == (4, 3, 1, 0)
    aug2 = summary["aug-DWA-2"]
    assert (aug2["runs"], aug2["failed"], aug2["discontinuities"]["n"]) == (4, 1, 3)


def test_winner_follows_the_paper_rule():
    stats = {
        "a": {"m": {"n": 3, "median": 1.0, "mean": 1.4, "std": 0.5}},
        "b": {"m": {"n": 3, "median": 1.0, "mean": 1.2, "std": 0.9}},  # same median, lower mean
        "c": {"m": {"n": 3, "median": 2.0, "mean": 0.1, "std": 0.1}},
        "d": {"m": {"n": 0, "median": None, "mean": None, "std": None}},
    }
    assert winner(stats, "m") == "b"
    stats["a"]["m"]["mean"] = 1.2  # tie on median and mean: lower std wins
    assert winner(stats, "m") == "a"
    assert winner({"d": stats["d"]}, "m") is None


def test_table_layout_and_bold_winners():
    table = format_table(summarise(synthetic()))
    lines = [line for line in table.splitlines() if line.startswith("| ")]
    header, rows = lines[0], lines[1:]
    assert "Disc. median" in header and "Time std (s)" in header
    assert len(rows) == 3
    by_config = {row.split("|")[2].strip(): row for row in rows}
    # aug-DWA-1 and aug-DWA-2 share the median count 1; aug-DWA-2 has the lower mean.
    assert "**1.3**" in by_config["aug-DWA-2"]
    assert "**" not in by_config["baseline-2"]
    assert "**124.0**" in by_config["aug-DWA-2"] or "**124.0**" in by_config["aug-DWA-1"]
    assert "3/4" in by_config["aug-DWA-2"] and by_config["aug-DWA-2"].rstrip(" |").endswith("1")


def test_comparison_puts_the_papers_medians_beside_ours():
    recs = [
        *synthetic(),
        record("maze", "mpc-daqp", 0, 0, 120.0),
        record("lab", "aug-DWA-1", 0, 1, 9.0),
    ]
    table = format_comparison(summarise(recs))
    rows = {
        line.split("|")[1].strip(): line for line in table.splitlines() if line.startswith("| ")
    }
    assert rows["config"].split("|")[2].strip() == "maze"  # a scenario the paper lacks is left out
    assert "| 7.0 / 131.0 (8.0 / 128.2) |" in rows["baseline-2"]  # ours, then the paper's
    assert rows["mpc-daqp"].endswith("| 0.0 / 120.0 |")  # no paper column for our trackers
    assert format_comparison(summarise([record("lab", "follow", 0, 1, 9.0)])) == ""


def trend_records(b1, b2, aug, aug_time, b2_time=130.0):
    recs = []
    for seed in range(3):
        recs.append(record("maze", "baseline-1", seed, b1, 150.0))
        recs.append(record("maze", "baseline-2", seed, b2, b2_time))
        for k in range(4):
            recs.append(record("maze", f"aug-DWA-{k + 1}", seed, aug, aug_time))
    return recs


@pytest.mark.parametrize(
    ("b1", "b2", "aug", "aug_time", "failing"),
    [
        (12, 6, 2, 125.0, set()),
        (6, 6, 2, 125.0, {"baseline-1 > baseline-2 (discontinuities)"}),
        (12, 6, 6, 125.0, {f"aug-DWA-{k} < baseline-2 (discontinuities)" for k in range(1, 5)}),
        (12, 6, 2, 131.0, {f"aug-DWA-{k} <= baseline-2 (travel time)" for k in range(1, 5)}),
        (12, 6, 2, 130.0, set()),  # equal travel time is no longer
    ],
)
def test_paper_trends_check_the_medians(b1, b2, aug, aug_time, failing):
    trends = paper_trends(summarise(trend_records(b1, b2, aug, aug_time)))
    assert len(trends) == 9
    assert {t["trend"] for t in trends if not t["ok"]} == failing
    text = format_trends(trends)
    assert text.count("\n") == 1 and text.startswith("- maze: ")
    assert ("FAILS" in text) == bool(failing)


def test_paper_trends_skip_missing_configurations():
    recs = [r for r in trend_records(12, 6, 2, 125.0) if r["config"] != "baseline-1"]
    trends = paper_trends(summarise(recs))
    assert len(trends) == 8 and all(t["ok"] for t in trends)


# -- runs ---------------------------------------------------------------------------------------
def test_failed_runs_are_recorded_not_dropped():
    class Broken:
        name = "broken"

        def reset(self, robot):
            pass

        def plan(self, context):
            raise RuntimeError("planner exploded")

    register_planner("test-broken", lambda robot: Broken())
    try:
        rec, result = run_one(RunSpec("rectangle", "test-broken", 0, time_limit_s=2.0))
    finally:
        PLANNERS.pop("test-broken", None)
    assert result is None
    assert rec["status"] == "failed" and "planner exploded" in rec["error"]
    assert set(RECORD_FIELDS) <= set(rec)


def test_a_run_that_fails_on_a_scenario_file_is_filed_under_its_name(tmp_path):
    from mpc4wis.sim.scenarios import scenario_path

    path = tmp_path / "my-copy.toml"
    path.write_text(scenario_path("rectangle").read_text().replace('"rectangle"', '"lap"'))
    failed, _ = run_one(RunSpec(str(path), "no-such-config", 0))
    finished, _ = run_one(RunSpec(str(path), "follow", 0, time_limit_s=1.0))
    assert failed["status"] == "failed" and finished["status"] == "timeout"
    assert failed["scenario"] == finished["scenario"] == "lap"
    assert failed["scenario_file"] == finished["scenario_file"] == str(path)
    broken = tmp_path / "broken.toml"
    broken.write_text("name = [")
    assert run_one(RunSpec(str(broken), "follow", 0))[0]["scenario"] == "broken"


def test_every_record_names_its_robot_and_a_sweep_over_robots_keeps_them_apart(tmp_path):
    from mpc4wis.model import Robot

    wide = Robot.rectangular(0.25, 0.25, 0.18, 0.18, name="wide")
    sweep = run_sweep(
        "rectangle",
        "follow",
        runs=1,
        time_limit_s=1.0,
        robot=[Robot.paper(), wide],
        out_dir=tmp_path,
        figures=False,
    )
    robots = [(r["robot"], r["robot_sha256"]) for r in sweep.records]
    assert robots == [("paper", Robot.paper().digest), ("wide", wide.digest)]
    assert set(sweep.summary) == {"rectangle @ paper", "rectangle @ wide"}
    meta = json.loads((tmp_path / "results.json").read_text())["meta"]
    assert [r["name"] for r in meta["robots"]] == ["paper", "wide"]
    assert Robot.from_mapping(__import__("tomllib").loads(meta["robots"][1]["toml"])) == wide
    with pytest.raises(ConfigurationError, match="share a name"):
        run_sweep("rectangle", "follow", robot=[wide, wide])


def test_timeout_is_recorded():
    rec, result = run_one(
        RunSpec("rectangle", "baseline-1", 0, time_limit_s=3.0, keep_result=True)
    )
    assert rec["status"] == "timeout" and rec["reached"] is False
    assert result is not None and result.sim_time_s <= 3.0 + 1e-9


def check_records(records, scenarios, configs, runs):
    assert len(records) == len(scenarios) * len(configs) * runs
    keys = [(r["scenario"], r["config"], r["seed"]) for r in records]
    assert keys == [(s, c, k) for s in scenarios for c in configs for k in range(runs)]
    for rec in records:
        assert set(RECORD_FIELDS) <= set(rec)
        assert rec["status"] in ("ok", "timeout", "goal-failed", "failed")
        assert rec["robot"] == "paper" and len(rec["robot_sha256"]) == 16
        if rec["status"] != "failed":
            assert isinstance(rec["discontinuities"], int)
            assert isinstance(rec["wheel_flips"], int)
            assert rec["travel_time_s"] > 0
            assert rec["planner_calls"] > 0 and rec["planner_time_median_s"] > 0
            assert rec["policy"] in ("basic", "shortest")
            assert isinstance(rec["events"], list)


def test_ci_sized_sweep_writes_results_table_and_figure(tmp_path):
    configs = ("baseline-2", "aug-DWA-2", "aug-DWA-4")  # three of the paper's six
    sweep = run_sweep("rectangle", ",".join(configs), runs=1, jobs=2, out_dir=tmp_path)
    check_records(sweep.records, ["rectangle"], configs, 1)
    assert any(r["status"] == "ok" for r in sweep.records)
    policies = {r["config"]: r["policy"] for r in sweep.records}
    assert policies["baseline-2"] == "shortest" and policies["aug-DWA-4"] == "basic"
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["meta"]["configs"] == list(configs)
    check_records(data["runs"], ["rectangle"], configs, 1)
    table = (tmp_path / "table.md").read_text()
    assert table.count("| rectangle | baseline-2 |") == 1 and "**" in table
    assert "| config | rectangle |" in table  # the medians beside the paper's
    assert (tmp_path / "rectangle.png").stat().st_size > 10_000
    assert sweep.figures == [tmp_path / "rectangle.png"]
    traces = load_traces(tmp_path / "traces.npz")
    assert [t.planner for t in traces] == list(configs)
    by_config = {r["config"]: r for r in sweep.records}
    for trace in traces:
        assert trace.discontinuities == by_config[trace.planner]["discontinuities"]


@pytest.mark.realtime  # a cluster of processes, with the scheduler's own timeouts
def test_dask_executor_on_a_local_cluster(tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        sweep = run_sweep(
            "rectangle",
            "baseline-1,aug-DWA-2",
            runs=1,
            executor="dask",
            scheduler=cluster.scheduler_address,
            out_dir=tmp_path,
            time_limit_s=2.0,
            figures=False,
        )
    check_records(sweep.records, ["rectangle"], ["baseline-1", "aug-DWA-2"], 1)
    assert {r["status"] for r in sweep.records} == {"timeout"}
    assert (tmp_path / "results.json").exists() and not (tmp_path / "rectangle.png").exists()


@pytest.mark.parametrize(
    "kwargs",
    [
        {"runs": 0},
        {"jobs": 0},
        {"executor": "threads"},
        {"scheduler": "tcp://127.0.0.1:8786"},
    ],
)
def test_bad_sweep_arguments_raise(kwargs):
    with pytest.raises(ConfigurationError):
        run_sweep("rectangle", "baseline-1", **kwargs)


def test_cli_runs_a_sweep(tmp_path, capsys):
    parser = argparse.ArgumentParser(prog="mpc4wis")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(
        [
            "experiment",
            "--scenarios",
            "rectangle",
            "--configs",
            "baseline-1",
            "--runs",
            "2",
            "--jobs",
            "1",
            "--time-limit-s",
            "2",
            "--no-figures",
            "-o",
            str(tmp_path),
        ]
    )
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "| rectangle | baseline-1 |" in out and "2 runs (0 failed, 2 timed out" in out
    data = json.loads((tmp_path / "results.json").read_text())
    assert [r["seed"] for r in data["runs"]] == [0, 1]


@pytest.mark.slow
def test_the_full_sweep_shows_the_papers_trends(tmp_path):
    """The reproduction of Table II (``make experiments``): 4 scenarios x 6 configurations x
    10 seeds, about 10 minutes on two cores. Medians in every scenario: baseline-1 has more
    discontinuities than baseline-2, every aug-DWA configuration fewer, and no aug-DWA
    configuration travels longer than baseline-2."""
    sweep = run_sweep("all", "paper", runs=10, jobs=2, out_dir=tmp_path, figures=False)
    check_records(sweep.records, list(SCENARIO_NAMES), PAPER_CONFIGS, 10)
    assert all(r["status"] == "ok" for r in sweep.records), [
        (r["scenario"], r["config"], r["seed"], r["status"])
        for r in sweep.records
        if r["status"] != "ok"
    ]
    trends = paper_trends(sweep.summary)
    assert len(trends) == 9 * len(SCENARIO_NAMES)
    assert all(t["ok"] for t in trends), format_trends(trends)
    # Every scenario exercises the discontinuities (the paper: 3-8 for baseline-2).
    for scenario in SCENARIO_NAMES:
        assert sweep.summary[scenario]["baseline-2"]["discontinuities"]["median"] >= 2


def _children(pid):
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


@pytest.mark.realtime  # waits for processes to exit
@pytest.mark.skipif(not __import__("sys").platform.startswith("linux"), reason="reads /proc")
def test_a_killed_sweep_leaves_no_worker_running():
    import os
    import signal
    import subprocess
    import sys
    import time

    code = (
        "from mpc4wis.experiments import run_sweep\n"
        "run_sweep('rectangle', 'follow', runs=6, jobs=2, time_limit_s=60.0, figures=False)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code])
    try:
        deadline = time.monotonic() + 60.0
        workers: list[int] = []
        while time.monotonic() < deadline and len(workers) < 2:
            workers = [p for p in _children(proc.pid) if "spawn_main" in _cmdline(p)]
            time.sleep(0.2)
        assert len(workers) == 2
        time.sleep(1.0)  # the workers are running their first runs
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and any(_alive(p) for p in workers):
            time.sleep(0.2)
        assert not any(_alive(p) for p in workers)
    finally:
        proc.kill()


def _cmdline(pid):
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")
    except OSError:
        return ""


def _alive(pid):
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_a_physical_sweep_is_compared_with_table_iii() -> None:
    from mpc4wis.experiments import sweep_table
    from mpc4wis.paper import ROBOT_TABLE_III

    recs = [record("maze", "aug-DWA-2", s, 2, 140.0 + s) for s in range(3)]
    physical = sweep_table(summarise(recs), "mujoco", "physical")
    assert "(mujoco plant, physical profile)" in physical
    assert "Table III (its physical robot)" in physical and "Table II " not in physical
    paper = ROBOT_TABLE_III["maze"]["aug-DWA-2"]
    assert f"2.0 / 141.0 ({paper[1]:.1f} / {paper[4]:.1f})" in physical
    plain = sweep_table(summarise(recs))
    assert "plant" not in plain.splitlines()[0] and "Table II (Gazebo)" in plain
