import json

import pytest

from mpc4wis.cli import main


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
