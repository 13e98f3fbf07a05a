import json
from pathlib import Path

import pytest

from mpc4wis.errors import ConfigurationError
from mpc4wis.experiments import RECORD_FIELDS
from mpc4wis.table_iii import compare_profiles, load_sweep, main

SCENARIOS = ("rectangle", "maze")


def record(scenario: str, config: str, seed: int, disc: float, time_s: float) -> dict:
    rec = dict.fromkeys(RECORD_FIELDS)
    rec.update(
        scenario=scenario,
        config=config,
        seed=seed,
        status="ok",
        discontinuities=disc,
        travel_time_s=time_s,
        collisions=0,
        min_clearance_m=0.2,
    )
    return rec


def sweep(slow: float, tracker_disc: float = 0.0) -> list[dict]:
    """baseline-1 > baseline-2 > aug-DWA-1 in stops, aug no slower; a tracker quicker."""
    rows = {
        "baseline-1": (9.0, 60.0),
        "baseline-2": (5.0, 50.0),
        "aug-DWA-1": (2.0, 45.0),
        "mpc-daqp": (tracker_disc, 35.0),
    }
    return [
        record(s, c, k, disc, time_s * slow + k)
        for s in SCENARIOS
        for c, (disc, time_s) in rows.items()
        for k in range(3)
    ]


def test_every_check_holds_when_the_physical_world_is_slower() -> None:
    cmp = compare_profiles(sweep(1.0), sweep(1.3), "mujoco")
    assert cmp.ok
    kinds = {c["check"] for c in cmp.checks}
    assert kinds >= {"physical slower than simulation", "tracker beats the best aug-DWA"}
    assert sum(c["check"] == "physical slower than simulation" for c in cmp.checks) == 8
    text = cmp.to_markdown()
    assert "# Table III: the physical profile on the mujoco plant" in text
    # ours, (simulation), [paper's physical robot], {paper's Gazebo}
    assert "| baseline-2 | 5.0 / 66.0 (5.0 / 51.0) [2.0 / 53.6] {6.0 / 43.7} |" in text
    assert "8 of 8 hold" in text


def test_the_checks_fail_where_they_should() -> None:
    cmp = compare_profiles(sweep(1.0), sweep(0.9, tracker_disc=1.0))
    assert not cmp.ok
    failed = {(c["check"], c["config"]) for c in cmp.checks if not c["ok"]}
    assert ("physical slower than simulation", "aug-DWA-1") in failed
    assert ("tracker beats the best aug-DWA", "mpc-daqp") in failed  # 1 > 2/3
    assert "fails: maze / mpc-daqp" in cmp.to_markdown()


def write(folder: Path, runs: list[dict], profile: str, plant: str = "mujoco") -> Path:
    folder.mkdir()
    meta = {"profile": profile, "plant": plant}
    (folder / "results.json").write_text(json.dumps({"meta": meta, "runs": runs}))
    return folder


def test_the_command_writes_the_report_and_says_whether_it_holds(tmp_path, capsys) -> None:
    sim = write(tmp_path / "sim", sweep(1.0), "simulation")
    phys = write(tmp_path / "phys", sweep(1.2), "physical")
    out = tmp_path / "t3.md"
    assert main([str(sim), str(phys), "-o", str(out)]) == 0
    assert "Table III" in out.read_text()
    worse = write(tmp_path / "worse", sweep(0.8), "physical")
    assert main([str(sim), str(worse)]) == 1
    assert "fails:" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("profiles", "plants", "words"),
    [
        (("physical", "physical"), ("mujoco", "mujoco"), "a simulation-profile sweep"),
        (("simulation", "physical"), ("kinematic", "mujoco"), "different plants"),
    ],
)
def test_mismatched_sweeps_are_refused(tmp_path, capsys, profiles, plants, words) -> None:
    a = write(tmp_path / "a", sweep(1.0), profiles[0], plants[0])
    b = write(tmp_path / "b", sweep(1.2), profiles[1], plants[1])
    assert main([str(a), str(b)]) == 2
    assert words in capsys.readouterr().err


def test_a_folder_without_results_is_a_clear_error(tmp_path) -> None:
    with pytest.raises(ConfigurationError, match=r"no results\.json"):
        load_sweep(tmp_path)
    (tmp_path / "results.json").write_text("[]")
    with pytest.raises(ConfigurationError, match=r"not a results\.json"):
        load_sweep(tmp_path)
