"""Parameter files: every registry entry dumps and reads back exactly; errors name key and line."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from mpc4wis.cli import main as cli_main
from mpc4wis.errors import ConfigurationError
from mpc4wis.mpc import DaqpOptions
from mpc4wis.planning.params import (
    load_params,
    params_from_text,
    params_to_mapping,
    params_to_toml,
)
from mpc4wis.planning.registry import planner_names, planner_params


@pytest.mark.parametrize("name", planner_names())
def test_a_dump_reads_back_as_the_preset(name: str) -> None:
    params = planner_params(name)
    text = params_to_toml(params)
    assert params_from_text(text) == params
    # and the file names every parameter: the tables hold every field of the settings
    tables = params_to_mapping(params)
    if params.planner is not None:
        planner_fields = {f.name for f in dataclasses.fields(params.planner)}
        assert planner_fields - {"tracker", "solver", "flip"} <= set(tables["planner"])


def test_a_partial_file_changes_only_what_it_says() -> None:
    text = """
name = "aug-DWA-2"
label = "wider"

[planner]
samples = [9, 9, 9]
max_speed_xy_m_s = 0.4

[critics.SwerveConstraint]
gamma = 30
"""
    params = params_from_text(text)
    base = planner_params("aug-DWA-2")
    assert params.label == "wider" and params.run_label == "wider"
    assert params.planner == dataclasses.replace(
        base.planner, samples=(9, 9, 9), max_speed_xy_m_s=0.4
    )
    swerve = {c.name: c for c in params.critics}["SwerveConstraint"]
    assert swerve.params["gamma"] == 30.0 and swerve.params["scale"] == "paper"
    assert params.flip_manager == base.flip_manager and params.policy == base.policy


def test_none_unsets_and_the_chain_can_change() -> None:
    text = """
name = "baseline-1"
[planner]
critics = ["Obstacle", "PathDist", "Smoothness"]
max_velocity = [0.3, 0.3, 0.6]
[critics.Smoothness]
scale = "none"
dv_max = 0.3
"""
    params = params_from_text(text)
    assert [c.name for c in params.critics] == ["Obstacle", "PathDist", "Smoothness"]
    smooth = params.critics[-1].params
    assert smooth == {"dv_max": 0.3, "scale": None}  # class defaults for the rest
    assert params.planner.max_velocity == (0.3, 0.3, 0.6)
    again = params_from_text('name = "baseline-1"\n[planner]\nmax_velocity = "none"\n')
    assert again.planner.max_velocity is None


def test_the_tracker_tables_and_a_change_of_backend() -> None:
    text = """
name = "mpc-osqp"
[tracker]
backend = "daqp"
[tracker.problem]
horizon = 15
[tracker.search]
time_budget_s = 0.002
[tracker.daqp]
max_iter = 50
[flip_advisor]
hold_time_s = 1.0
"""
    params = params_from_text(text)
    assert params.backend == "daqp"
    tracker = params.planner.tracker
    assert (tracker.problem.horizon, tracker.search.time_budget_s) == (15, 0.002)
    assert params.planner.solver == DaqpOptions(max_iter=50)
    assert params.planner.flip.hold_time_s == 1.0


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ('name = "follow"\nspeed = 3\n', r"line 2: speed: unknown key"),
        ('name = "follow"\n[tracker]\nbackend = "osqp"\n', r"line 2: tracker: a follow planner"),
        ('name = "teleport"\n', r"line 1: name: .*unknown planner 'teleport'"),
        ('policy = "basic"\n', r"name: missing"),
        ('name = "follow"\npolicy = "greedy"\n', r"line 2: policy: expected one of"),
        ('name = "follow"\n\n[planner]\nlookahead_m = true\n', r"line 4: planner\.lookahead_m"),
        ('name = "follow"\n[planner]\nlookahead_m = -1.0\n', r"line 3: planner\.lookahead_m: "),
        ('name = "follow"\n[planner]\nlookahed_m = 1.0\n', r"did you mean lookahead_m"),
        ('name = "aug-DWA-1"\n[critics.Bogus]\nscale = 1\n', r"line 2: critics\.Bogus: 'Bogus'"),
        ('name = "aug-DWA-1"\n[critics.PathDist]\nscale = "paper"\n', r"critics\.PathDist"),
        ('name = "mpc-daqp"\n[tracker.osqp]\neps_abs = 1e-3\n', r"tracker\.osqp: unknown key"),
        ('name = "mpc-daqp"\n[tracker.daqp]\nmax_iter = 0\n', r"tracker\.daqp\.max_iter"),
        ('name = "mpc-daqp"\n[tracker.problem]\nhorizon = 0\n', r"tracker\.problem\.horizon"),
        ('name = "mpc-daqp"\n[tracker]\nbackend = "qp"\n', r"line 3: tracker\.backend: unknown"),
        ('name = "aug-DWA-2"\n[critics.PathDist]\nscale = -1.0\n', r"critics\.PathDist: scale"),
        (
            'name = "aug-DWA-2"\n[critics.SwerveConstraint]\nalpha_swerve = -1.0\n',
            r"line 2: critics\.SwerveConstraint: alpha_swerve: must be",
        ),
    ],
)
def test_errors_name_the_file_the_key_and_the_line(text: str, match: str) -> None:
    with pytest.raises(ConfigurationError, match=r"parameter file mine\.toml.*" + match):
        params_from_text(text, source="mine.toml")


def test_a_file_and_a_planner_must_agree(tmp_path: Path) -> None:
    path = tmp_path / "p.toml"
    path.write_text(params_to_toml(planner_params("aug-DWA-3")))
    assert load_params(path, "aug-DWA-3") == planner_params("aug-DWA-3")
    with pytest.raises(ConfigurationError, match="configures 'aug-DWA-3', but 'follow'"):
        load_params(path, "follow")
    bare = tmp_path / "bare.toml"
    bare.write_text("[planner]\nlookahead_m = 0.8\n")
    assert load_params(bare, "follow").planner.lookahead_m == 0.8


def _summary(out: str) -> dict[str, object]:
    data = json.loads(out)
    return {k: v for k, v in data.items() if "time" not in k or k == "travel_time_s"}


def test_simulate_with_a_dumped_file_is_the_preset(tmp_path: Path, capsys) -> None:
    assert cli_main(["config", "--dump", "aug-DWA-2"]) == 0
    path = tmp_path / "p.toml"
    path.write_text(capsys.readouterr().out)
    run = ["simulate", "--scenario", "rectangle", "--seed", "2", "--time-limit-s", "6", "--json"]
    assert cli_main([*run, "--planner", "aug-DWA-2"]) == 1  # six seconds reach no goal
    by_name = _summary(capsys.readouterr().out)
    assert cli_main([*run, "--config", str(path)]) == 1
    by_file = _summary(capsys.readouterr().out)
    assert by_file == by_name and by_name["planner"] == "aug-DWA-2"
    assert by_name["policy"] == "basic"


def test_config_lists_checks_and_refuses(tmp_path: Path, capsys) -> None:
    assert cli_main(["config", "--list"]) == 0
    listing = capsys.readouterr().out
    for name in planner_names():
        assert name in listing
    path = tmp_path / "p.toml"
    path.write_text('name = "mpc-osqp"\n[tracker.problem]\nhorizon = 12\n')
    assert cli_main(["config", "--check", str(path)]) == 0
    assert "tracker.problem.horizon: 10 -> 12" in capsys.readouterr().out
    assert cli_main(["config", "--dump", "teleport"]) == 2
    assert "unknown planner 'teleport'" in capsys.readouterr().err
