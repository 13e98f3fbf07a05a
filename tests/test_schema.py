"""The one validation layer: reading files, locating keys, messages, strict types."""

from __future__ import annotations

import contextlib
import math
from pathlib import Path
from typing import Literal

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc4wis.errors import ConfigurationError, Mpc4wisError
from mpc4wis.model import Robot
from mpc4wis.schema import (
    CommandsFile,
    Document,
    RobotFile,
    ScenarioFile,
    model_for,
    parse_toml,
    read_toml,
    validate,
)

TEXT = """# a comment with [brackets] and key = 1
top = 1

[robot]
name = "a # not a comment"
list = [
  1,   # [tricky]
  2,
]
after = 3

[[wheels]]
x_m = 0.1

[[wheels]]
x_m = 0.2  # second

[tracker.problem]
horizon = 10
"""


@pytest.mark.parametrize(
    ("loc", "line"),
    [
        (("top",), 2),
        (("robot",), 4),
        (("robot", "name"), 5),
        (("robot", "after"), 10),
        (("robot", "absent"), 4),  # the table's line when the key is missing
        (("wheels", 0, "x_m"), 13),
        (("wheels", 1, "x_m"), 16),
        (("wheels", 1, "y_m"), 15),
        (("tracker", "problem", "horizon"), 19),
        (("tracker", "problem"), 18),
        (("nowhere", "key"), None),
    ],
)
def test_keys_are_located_past_comments_strings_and_arrays(loc, line) -> None:
    doc = parse_toml(TEXT, "t.toml", "test file")
    assert doc.line(loc) == line


def test_error_messages_name_kind_file_line_and_path() -> None:
    doc = parse_toml(TEXT, "t.toml", "test file")
    err = doc.error(("wheels", 1, "x_m"), "too far")
    assert str(err) == "test file t.toml, line 16: wheels[1].x_m: too far"
    assert str(Document("k", "src", "", {}).error(("a",), "m")) == "k src: a: m"


def test_reading_refuses_what_is_not_utf8_toml(tmp_path: Path) -> None:
    with pytest.raises(ConfigurationError, match="cannot be read"):
        read_toml(tmp_path / "missing.toml", "robot file")
    latin = tmp_path / "latin.toml"
    latin.write_bytes('name = "Müller"\n'.encode("latin-1"))
    with pytest.raises(ConfigurationError, match=r"latin\.toml: is not UTF-8 text \(byte 9"):
        read_toml(latin, "robot file")
    binary = tmp_path / "binary.toml"
    binary.write_bytes(bytes(range(256)))
    with pytest.raises(ConfigurationError, match="is not UTF-8"):
        Robot.from_toml(binary)
    broken = tmp_path / "broken.toml"
    broken.write_text("[robot\n")
    with pytest.raises(ConfigurationError, match=r"broken\.toml: not valid TOML.*line 1"):
        read_toml(broken, "robot file")


WHEELS = "".join(
    f"[[wheels]]\nx_m = {x}\ny_m = {y}\nsteer_min_deg = -130\nsteer_max_deg = 130\n"
    for x, y in [(0.2, 0.2), (-0.2, 0.2)]
)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (
            "[robot]\nwheel_radius_m = true\n" + WHEELS,
            r"line 2: robot\.wheel_radius_m: expected a",
        ),
        ('[robot]\nwheel_radius_m = "big"\n' + WHEELS, r"robot\.wheel_radius_m: expected a num"),
        ("[robot]\nwheel_radius_m = nan\n" + WHEELS, r"wheel_radius_m: must be finite"),
        ("[robot]\nwheel_radius = 0.1\n" + WHEELS, r"did you mean wheel_radius_m"),
        ('robot = "x"\n' + WHEELS, r"line 1: robot: expected a table"),
        ("wheels = [1, 2]\n", r"wheels\[0\]: expected a table"),
        ("[robot]\nmax_body_accel = [1.0, 2.0]\n" + WHEELS, r"robot\.max_body_accel\[2\]"),
        (WHEELS.replace("x_m = 0.2", "x_m = true", 1), r"line 2: wheels\[0\]\.x_m"),
        ("[robot]\n", r"wheels: missing; a robot needs at least 2 \[\[wheels\]\]"),
        ("[bogus]\n" + WHEELS, r"line 1: bogus: unknown table"),
    ],
)
def test_robot_files(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "r.toml"
    path.write_text(text)
    with pytest.raises(Mpc4wisError, match=match):
        Robot.from_toml(path)


def test_commands_and_scenarios_share_the_layer() -> None:
    doc = parse_toml("[[segments]]\nduration_s = 0\n", "c.toml", "commands file")
    with pytest.raises(ConfigurationError, match=r"line 2: segments\[0\]\.duration_s: must be >"):
        validate(CommandsFile, doc)
    text = 'time_limit_s = 5\n[map]\n[start]\nx_m = 0\ny_m = 0\n[[goals]]\nx_m = 1\ny_m = "n"\n'
    doc = parse_toml(text, "s.toml", "scenario file")
    with pytest.raises(ConfigurationError, match=r"line 8: goals\[0\]\.y_m: expected a number"):
        validate(ScenarioFile, doc)


def test_a_table_checked_on_its_own_keeps_its_place() -> None:
    doc = parse_toml("[[wheels]]\nx_m = 1\n[can]\nsteer_node_ids = [0, true]\n", "r", "robot file")
    from mpc4wis.schema import CanTable

    with pytest.raises(ConfigurationError, match=r"line 4: can\.steer_node_ids\[1\]"):
        validate(CanTable, doc, doc.data["can"], ("can",))
    assert validate(CanTable, doc, {"steer_node_ids": 3}, ("can",)).steer_node_ids == [3]
    with pytest.raises(ConfigurationError, match=r"line 1: wheels\[0\]\.y_m: missing"):
        validate(RobotFile, doc)


def test_layouts_from_type_hints_are_strict() -> None:
    layout = model_for(
        "Example",
        {
            "x": float,
            "n": int,
            "flag": bool,
            "mode": Literal["a", "b"],
            "limit": float | None,
            "triple": tuple[float, float, float],
            "ids": tuple[int, ...],
        },
    )
    ok = layout.model_validate({"x": 1, "limit": "none", "triple": [1, 2, 3], "ids": [4]})
    assert ok.model_fields_set == {"x", "limit", "triple", "ids"}
    assert (ok.x, ok.limit, ok.triple, ok.ids) == (1.0, None, (1.0, 2.0, 3.0), (4,))
    doc = Document("test file", "t", "", {})
    for bad in ({"x": True}, {"n": 1.5}, {"flag": 1}, {"mode": "c"}, {"x": math.inf}, {"y": 1}):
        with pytest.raises(ConfigurationError):
            validate(layout, doc, bad)


@settings(max_examples=150, deadline=None)
@given(
    st.recursive(
        st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
        lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner),
        max_leaves=12,
    )
)
def test_any_robot_data_gives_a_robot_or_a_package_error(data) -> None:
    with contextlib.suppress(Mpc4wisError):
        Robot.from_mapping(data if isinstance(data, dict) else {"robot": data})
