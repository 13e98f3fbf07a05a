"""Endpoint tables (ODrive's flat_endpoints.json) and the watchdog verdict."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mpc4wis.can.endpoints import (
    WATCHDOG_ENABLE,
    WATCHDOG_TIMEOUT,
    Endpoint,
    EndpointTable,
    watchdog_problem,
)
from mpc4wis.errors import ConfigurationError, Mpc4wisError


def test_the_simulated_table_has_the_watchdog_endpoints() -> None:
    table = EndpointTable.simulated()
    assert table[WATCHDOG_ENABLE].type == "bool"
    assert table[WATCHDOG_TIMEOUT].type == "float"
    assert table[WATCHDOG_ENABLE].id != table[WATCHDOG_TIMEOUT].id


def test_a_flat_endpoints_file_is_read(tmp_path: Path) -> None:
    path = tmp_path / "flat_endpoints.json"
    data = {
        "fw_version": "0.6.x",
        "endpoints": {
            WATCHDOG_TIMEOUT: {"id": 153, "type": "float", "access": "rw"},
            WATCHDOG_ENABLE: {"id": 154, "type": "bool", "access": "rw"},
            "axis0.pos_vel_mapper.config.name": {"id": 7, "type": "string", "access": "r"},
        },
    }
    path.write_text(json.dumps(data), encoding="utf-8")
    table = EndpointTable.from_json(path)
    assert table[WATCHDOG_TIMEOUT].id == 153
    # types that do not fit a CAN frame are left out, and asking for them says why
    assert "axis0.pos_vel_mapper.config.name" not in table
    with pytest.raises(ConfigurationError, match="does not fit a CAN frame"):
        table["axis0.pos_vel_mapper.config.name"]


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "not JSON"),
        ("[1, 2]", "'endpoints' object"),
        ('{"endpoints": 3}', "'endpoints' object"),
        ('{"endpoints": {"a": {"id": true, "type": "bool"}}}', "integer 'id'"),
        ('{"endpoints": {"a": {"id": 70000, "type": "bool"}}}', "0..65535"),
        ('{"endpoints": {"a": {"id": 3}}}', "no 'type'"),
    ],
)
def test_bad_endpoint_files(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "flat_endpoints.json"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigurationError, match=match):
        EndpointTable.from_json(path)


def test_an_unreadable_endpoints_file(tmp_path: Path) -> None:
    path = tmp_path / "bad.json"
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ConfigurationError, match="cannot be read"):
        EndpointTable.from_json(path)
    with pytest.raises(ConfigurationError, match="cannot be read"):
        EndpointTable.from_json(tmp_path / "missing.json")


@given(st.binary(max_size=64))
def test_any_bytes_load_or_raise_a_library_error(data: bytes) -> None:
    try:
        EndpointTable.from_mapping(json.loads(data.decode("utf-8")), "fuzz")
    except (UnicodeDecodeError, json.JSONDecodeError):
        return
    except Mpc4wisError:
        return


@pytest.mark.parametrize(
    ("kind", "value"),
    [("bool", True), ("bool", False), ("uint8", 200), ("int16", -3), ("uint32", 4_000_000_000)],
)
def test_values_round_trip_through_the_raw_field(kind: str, value: float) -> None:
    endpoint = Endpoint("x", 1, kind)
    raw = endpoint.to_raw(value)
    assert 0 <= raw < 2**32
    assert endpoint.from_raw(raw) == float(value)


@given(st.floats(width=32, allow_nan=False))
def test_floats_round_trip_through_the_raw_field(value: float) -> None:
    endpoint = Endpoint("x", 1, "float")
    assert endpoint.from_raw(endpoint.to_raw(value)) == value


@pytest.mark.parametrize(
    ("enabled", "timeout", "problem"),
    [
        (None, 0.1, "no answer"),
        (1.0, None, "no answer"),
        (0.0, 0.1, "watchdog off"),
        (1.0, 0.0, "0 disables it"),
        (1.0, math.nan, "0 disables it"),
        (1.0, 0.5, "longer than"),
        (1.0, 0.1, ""),
        (1.0, 0.05, ""),
    ],
)
def test_the_watchdog_verdict(enabled: float | None, timeout: float | None, problem: str) -> None:
    verdict = watchdog_problem(enabled, timeout, 0.1)
    assert (problem in verdict) if problem else verdict == ""
