"""Every bad input is one clear error: a table of files and command lines, and properties.

Each case is a file's content or a command line with the error class and a fragment of
the message it must give. The command line runs in this process (``mpc4wis.cli.main``):
a case passes when the exit status is not 0, stderr holds no traceback and its last line
is the one-line error with the fragment, and the subcommand raises the case's class.
Every case fails before a closed-loop run
starts, so each takes a fraction of a second. The properties feed every file loader
arbitrary bytes and TOML-like text: it loads or raises an :class:`Mpc4wisError`.
"""

from __future__ import annotations

import contextlib
import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mpc4wis.can.config import load_robot_file
from mpc4wis.can.sources import ScriptedSource
from mpc4wis.cli import build_parser, main
from mpc4wis.constraints import (
    constraint_matrix,
    in_smooth_set,
    is_feasible,
    region_map,
    signature,
)
from mpc4wis.errors import ConfigurationError, Mpc4wisError
from mpc4wis.model import MAX_WHEELS, Robot
from mpc4wis.planning.costmap import MAX_GRID_CELLS, OccupancyGrid
from mpc4wis.planning.interfaces import Goal
from mpc4wis.planning.params import load_params
from mpc4wis.sim.scenarios import load_scenario
from mpc4wis.sim.traces import load_traces

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
COMMANDS = str(EXAMPLES / "commands.toml")
ROBOT_RUN = ("robot", "--interface", "virtual", "--simulate", "--commands", COMMANDS)

# ---------------------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------------------
BINARY = bytes(range(256))
LATIN1 = 'name = "Müller"\n'.encode("latin-1")


def wheels(n: int) -> str:
    """Return ``n`` [[wheels]] tables on a circle (distinct positions, ±130°)."""
    return "".join(
        f"[[wheels]]\nx_m = {0.3 * math.cos(2 * math.pi * i / n):.6f}\n"
        f"y_m = {0.3 * math.sin(2 * math.pi * i / n):.6f}\n"
        "steer_min_deg = -130\nsteer_max_deg = 130\n"
        for i in range(n)
    )


WHEELS = wheels(4)

SCENARIO = """time_limit_s = 30
[map]
resolution_m = 0.1
bounds_m = [0, 0, 6, 4]
[start]
x_m = 1.0
y_m = 2.0
yaw_deg = 0
[[goals]]
x_m = 5.0
y_m = 2.0
"""

SEGMENTS = "[[segments]]\nduration_s = 1.0\nvx = 0.2\nvy = 0.0\nwz = 0.1\n"

PARAMS = 'name = "aug-DWA-2"\npolicy = "basic"\n'


def replace_value(text: str, key: str, value: str, table: str | None = None) -> str:
    """Return ``text`` with the first ``key = ...`` (in ``[table]`` when given) set to value."""
    start = 0 if table is None else text.index(f"[{table}]")
    match = re.compile(rf"^{key} = .*$", re.M).search(text, start)
    assert match is not None, (key, table)
    return text[: match.start()] + f"{key} = {value}" + text[match.end() :]


@dataclass(frozen=True)
class Case:
    """One bad input: what to run, the error it must give, a fragment of its message.

    ``argv`` holds ``{file}`` where the path of a file with ``content`` goes and
    ``{tmp}`` for the test's temporary directory.
    """

    argv: tuple[str, ...]
    fragment: str
    content: str | bytes | None = None
    error: type[Exception] = ConfigurationError


def _cases() -> dict[str, Case]:
    cases: dict[str, Case] = {}
    cases.update(_robot_cases())
    cases.update(_scenario_cases())
    cases.update(_params_cases())
    cases.update(_can_cases())
    cases.update(_commands_cases())
    cases.update(_output_cases())
    cases.update(_argument_cases())
    return cases


# -- robot files -------------------------------------------------------------------------
ROBOT_KEYS = ("wheel_radius_m", "max_wheel_speed_rad_s", "max_steer_rate_rad_s")
WHEEL_KEYS = ("x_m", "y_m", "steer_min_deg", "steer_max_deg")
#: Values no number of a file may take, and a fragment of what the error says.
NOT_A_NUMBER = {
    "true": "expected a number, got true (a boolean)",
    "false": "expected a number, got false (a boolean)",
    '"0.25"': "expected a number, got '0.25' (a string)",
    "[0.25]": "expected a number",
    "{ a = 1 }": "expected a number",
    "nan": "must be finite",
    "inf": "must be finite",
    "-inf": "must be finite",
}


def regions(robot_text: str | bytes, fragment: str) -> Case:
    """Return the case of ``mpc4wis regions --robot FILE`` with that file."""
    return Case(("regions", "--robot", "{file}"), fragment, robot_text)


def _robot_cases() -> dict[str, Case]:
    robot = (
        "[robot]\n" + "".join(f"{k} = 1.0\n" for k in ROBOT_KEYS) + "footprint_margin_m = 0.1\n"
    )
    base = robot + WHEELS
    cases = {
        "robot-binary": regions(BINARY, "is not UTF-8 text (byte 128"),
        "robot-latin-1": regions(LATIN1 + WHEELS.encode(), "is not UTF-8 text (byte 9"),
        "robot-empty": regions("", "wheels: missing; a robot needs at least 2 [[wheels]]"),
        "robot-not-toml": regions("[robot\n", "not valid TOML"),
        "robot-is-a-string": regions('robot = "x"\n' + WHEELS, "robot: expected a table"),
        "robot-wheels-numbers": regions("wheels = [1, 2]\n", "wheels[0]: expected a table"),
        "robot-one-wheel": regions(wheels(1), "wheels: a robot needs at least 2 [[wheels]]"),
        "robot-unknown-table": regions("[bogus]\n" + WHEELS, "bogus: unknown table"),
        "robot-unknown-key": regions(
            "[robot]\nwheel_radius = 0.1\n" + WHEELS, "did you mean wheel_radius_m"
        ),
        "robot-wheel-missing-x": regions(
            WHEELS.replace("x_m = 0.300000\n", "", 1), "wheels[0].x_m: missing"
        ),
        "robot-name-number": regions("[robot]\nname = 3\n" + WHEELS, "expected a string"),
        "robot-narrow-flag-string": regions(
            '[robot]\nallow_narrow_range = "yes"\n' + WHEELS, "expected true or false"
        ),
        "robot-inverted-limits": regions(
            replace_value(WHEELS, "steer_min_deg", "140"), "limits are inverted"
        ),
        "robot-narrow-range": regions(
            replace_value(WHEELS, "steer_min_deg", "10"), "under 180 deg"
        ),
        "robot-same-position": regions(wheels(4).replace("-0.300000", "0.300000"), "same point"),
        "robot-body-accel-short": regions(
            "[robot]\nmax_body_accel = [1.0, 2.0]\n" + WHEELS, "robot.max_body_accel[2]"
        ),
        "robot-body-velocity-zero": regions(
            "[robot]\nmax_body_velocity = [0.5, 0.0, 1.0]\n" + WHEELS, "must be positive"
        ),
        "robot-body-velocity-bool": regions(
            "[robot]\nmax_body_velocity = [0.5, true, 1.0]\n" + WHEELS, "max_body_velocity[1]"
        ),
    }
    for n in (MAX_WHEELS + 1, 12, 200, 2000):
        cases[f"robot-{n}-wheels"] = regions(
            wheels(n), f"{n} wheels; mpc4wis handles at most {MAX_WHEELS}"
        )
    for key in (*ROBOT_KEYS, "footprint_margin_m"):
        for value, fragment in NOT_A_NUMBER.items():
            cases[f"robot-{key}-{value}"] = regions(
                replace_value(base, key, value), f"robot.{key}: {fragment}"
            )
        cases[f"robot-{key}-huge"] = regions(
            replace_value(base, key, "1e300"), f"{key}: 1e+300 is over the limit of 1e+06"
        )
        cases[f"robot-{key}-negative"] = regions(replace_value(base, key, "-1.0"), f"{key}: must")
    for key in ROBOT_KEYS:
        cases[f"robot-{key}-zero"] = regions(replace_value(base, key, "0"), "positive")
    for key in WHEEL_KEYS:
        for value, fragment in NOT_A_NUMBER.items():
            cases[f"wheel-{key}-{value}"] = regions(
                replace_value(WHEELS, key, value), f"wheels[0].{key}: {fragment}"
            )
        cases[f"wheel-{key}-huge"] = regions(
            replace_value(WHEELS, key, "1e300"), "is over the limit of 1e+06"
        )
    return cases


# -- scenario files ----------------------------------------------------------------------
def simulate(scenario_text: str | bytes, fragment: str) -> Case:
    """Return the case of ``mpc4wis simulate --scenario FILE`` (it fails while loading)."""
    return Case(("simulate", "--scenario", "{file}", "--no-progress"), fragment, scenario_text)


#: (table or None, key) of every number of SCENARIO.
SCENARIO_NUMBERS = (
    (None, "time_limit_s"),
    ("map", "resolution_m"),
    ("start", "x_m"),
    ("start", "y_m"),
    ("start", "yaw_deg"),
    ("[goals]", "x_m"),
    ("[goals]", "y_m"),
)


def _scenario_cases() -> dict[str, Case]:
    cases = {
        "scenario-binary": simulate(BINARY, "is not UTF-8 text"),
        "scenario-latin-1": simulate(LATIN1, "is not UTF-8 text"),
        "scenario-empty": simulate("", "time_limit_s: missing"),
        "scenario-not-toml": simulate("time_limit_s = \n", "not valid TOML"),
        "scenario-no-map": simulate(SCENARIO.split("[map]")[0], "map: missing"),
        "scenario-no-goals": simulate(SCENARIO.split("[[goals]]")[0], "goals: missing"),
        "scenario-no-start": simulate(
            SCENARIO.replace("[start]\nx_m = 1.0\ny_m = 2.0\nyaw_deg = 0\n", ""),
            "start: missing",
        ),
        "scenario-no-bounds": simulate(
            SCENARIO.replace("bounds_m = [0, 0, 6, 4]\n", ""), "add bounds_m"
        ),
        "scenario-unknown-key": simulate("speed = 1\n" + SCENARIO, "speed: unknown key"),
        "scenario-bounds-1e5": simulate(
            SCENARIO.replace("[0, 0, 6, 4]", "[-1e5, -1e5, 1e5, 1e5]").replace("0.1", "0.05"),
            f"over the limit of {MAX_GRID_CELLS:,}",
        ),
        "scenario-resolution-1e-4": simulate(
            SCENARIO.replace("resolution_m = 0.1", "resolution_m = 1e-4"),
            "cells, over the limit of 4,000,000",
        ),
        "scenario-bounds-inverted": simulate(
            SCENARIO.replace("[0, 0, 6, 4]", "[6, 4, 0, 0]"), "x_min < x_max"
        ),
        "scenario-bounds-three": simulate(
            SCENARIO.replace("[0, 0, 6, 4]", "[0, 0, 6]"), "bounds_m"
        ),
        "scenario-bounds-nan": simulate(
            SCENARIO.replace("[0, 0, 6, 4]", "[0, 0, nan, 4]"), "must be finite"
        ),
        "scenario-resolution-coarse": simulate(
            SCENARIO.replace("resolution_m = 0.1", "resolution_m = 2"), "<= 0.5"
        ),
        "scenario-time-limit-a-year": simulate(
            SCENARIO.replace("time_limit_s = 30", "time_limit_s = 3e7"), "<= 3600"
        ),
        "scenario-rows-and-bounds": simulate(
            SCENARIO.replace("[map]\n", '[map]\nrows = ["....", "...."]\n'), "not both"
        ),
        "scenario-rows-ragged": simulate(
            SCENARIO.replace("bounds_m = [0, 0, 6, 4]", 'rows = ["....", "..."]'),
            "pad the rows",
        ),
        "scenario-start-outside": simulate(
            SCENARIO.replace("x_m = 1.0", "x_m = 100.0"), "outside the map"
        ),
        "scenario-goal-outside": simulate(
            SCENARIO.replace("x_m = 5.0", "x_m = -5.0"), "outside the map"
        ),
        "scenario-unknown-map-table": simulate(SCENARIO + "[map.dummy]\n", "unknown table"),
        "scenario-yaw-word": simulate(SCENARIO + 'yaw_deg = "north"\n', "goals[0].yaw_deg"),
        "scenario-goal-stop-number": simulate(SCENARIO + "stop = 1\n", "expected true or false"),
        "scenario-tolerance-zero": simulate(SCENARIO + "xy_tolerance_m = 0\n", "must be > 0"),
        "scenario-inflation-below-radius": simulate(
            SCENARIO.replace("[map]\n", "[map]\ninflation_radius_m = 0.1\n"),
            "must exceed robot_radius_m",
        ),
        "scenario-circle-short": simulate(
            SCENARIO.replace("[map]\n", "[map]\ncircles = [[1, 1]]\n"), "map.circles[0]"
        ),
        "scenario-missing-file": Case(
            ("simulate", "--scenario", "{tmp}/nowhere.toml"), "no scenario file"
        ),
        "scenario-unknown-name": Case(("simulate", "--scenario", "mazzze"), "unknown scenario"),
    }
    for table, key in SCENARIO_NUMBERS:
        where = {None: key, "[goals]": f"goals[0].{key}"}.get(table, f"{table}.{key}")
        for value, fragment in NOT_A_NUMBER.items():
            text = replace_value(SCENARIO, key, value, table)
            cases[f"scenario-{where}-{value}"] = simulate(text, f"{where}: {fragment}")
    return cases


# -- parameter files ---------------------------------------------------------------------
def check(params_text: str | bytes, fragment: str) -> Case:
    """Return the case of ``mpc4wis config --check FILE``."""
    return Case(("config", "--check", "{file}"), fragment, params_text)


def _params_cases() -> dict[str, Case]:
    cases = {
        "params-binary": check(BINARY, "is not UTF-8 text"),
        "params-latin-1": check(LATIN1, "is not UTF-8 text"),
        "params-empty": check("", "name: missing"),
        "params-not-toml": check("name = [\n", "not valid TOML"),
        "params-name-number": check("name = 3\n", "expected a registry name"),
        "params-unknown-planner": check('name = "nope"\n', "unknown planner"),
        "params-unknown-key": check(PARAMS + "speed = 1\n", "speed: unknown key"),
        "params-bad-policy": check(PARAMS.replace('"basic"', '"fast"'), "expected one of"),
        "params-label-number": check(PARAMS + "label = 3\n", "expected a string"),
        "params-planner-not-table": check(PARAMS + "planner = 3\n", "expected a table"),
        "params-table-of-other-kind": check(PARAMS + "[tracker]\n", "has no [tracker]"),
        "params-critic-not-in-chain": check(PARAMS + "[critics.Nope]\n", "not in the chain"),
        "params-tracker-backend": check(
            'name = "mpc-daqp"\n[tracker]\nbackend = "nope"\n', "tracker.backend"
        ),
        "params-tracker-unknown-key": check(
            'name = "mpc-daqp"\n[tracker]\nspeed = 1\n', "tracker.speed: unknown key"
        ),
        "params-run-config-latin-1": Case(
            ("simulate", "--config", "{file}", "--no-progress"), "is not UTF-8 text", LATIN1
        ),
        "params-experiment-config-binary": Case(
            ("experiment", "--config", "{file}", "-o", "{tmp}/out"), "is not UTF-8", BINARY
        ),
        "params-robot-config-empty": Case(
            (*ROBOT_RUN, "--config", "{file}"),
            "name: missing",
            "",
        ),
    }
    flip = PARAMS + "[flip_manager]\n"
    for key in ("moving_speed_m_s", "stop_timeout_s", "reposition_timeout_s"):
        for value, fragment in NOT_A_NUMBER.items():
            cases[f"params-flip_manager-{key}-{value}"] = check(
                flip + f"{key} = {value}\n", f"flip_manager.{key}: {fragment}"
            )
    return cases


# -- [can] tables ------------------------------------------------------------------------
def robot_run(robot_text: str | bytes, fragment: str, *extra: str) -> Case:
    """Return the case of ``mpc4wis robot ... --robot FILE`` (it fails before the bus)."""
    argv = ("robot", "--interface", "virtual", "--simulate", "--commands", COMMANDS)
    return Case((*argv, "--robot", "{file}", *extra), fragment, robot_text)


CAN_NUMBERS = (
    "control_rate_hz",
    "encoder_period_s",
    "heartbeat_period_s",
    "feedback_timeout_s",
    "heartbeat_timeout_s",
    "drive_watchdog_s",
    "arm_timeout_s",
    "stop_timeout_s",
    "stop_decel_m_s2",
    "error_window_s",
)


def _can_cases() -> dict[str, Case]:
    can = WHEELS + "[can]\n"
    cases = {
        "can-robot-binary": robot_run(BINARY, "is not UTF-8 text"),
        "can-robot-latin-1": robot_run(LATIN1, "is not UTF-8 text"),
        "can-robot-empty": robot_run("", "wheels: missing"),
        "can-not-a-table": robot_run("can = 3\n" + WHEELS, "can: expected a table"),
        "can-unknown-key": robot_run(can + "rate = 100\n", "can.rate: unknown key"),
        "can-rate-1e6": robot_run(can + "control_rate_hz = 1e6\n", "must lie in 10..200 Hz"),
        "can-rate-201": robot_run(can + "control_rate_hz = 201\n", "must lie in 10..200 Hz"),
        "can-rate-5": robot_run(can + "control_rate_hz = 5\n", "must lie in 10..200 Hz"),
        "can-rate-0.01": robot_run(can + "control_rate_hz = 0.01\n", "must lie in 10..200 Hz"),
        "can-feedback-timeout-1e9": robot_run(
            can + "feedback_timeout_s = 1e9\n", "longer drives blind"
        ),
        "can-feedback-timeout-under-a-period": robot_run(
            can + "control_rate_hz = 20\nfeedback_timeout_s = 0.03\n", "one control period"
        ),
        "can-watchdog-1ms": robot_run(
            can + "drive_watchdog_s = 0.001\n", "shorter trips on jitter"
        ),
        "can-watchdog-10s": robot_run(can + "drive_watchdog_s = 10\n", "drive on that long"),
        "can-heartbeat-timeout-1e3": robot_run(
            can + "heartbeat_timeout_s = 1000\n", "must be at most"
        ),
        "can-stop-timeout-short": robot_run(
            can + "stop_timeout_s = 0.05\n", "shorter than a controlled stop"
        ),
        "can-stop-timeout-1e4": robot_run(can + "stop_timeout_s = 1e4\n", "stop_timeout_s"),
        "can-arm-timeout-1e4": robot_run(can + "arm_timeout_s = 1e4\n", "arm_timeout_s"),
        "can-disarm-confirm-tiny": robot_run(
            can + "disarm_confirm_s = 0.001\n", "confirmed by a heartbeat"
        ),
        "can-endpoints-missing": robot_run(
            can + 'endpoints_file = "no-such.json"\n', "flat_endpoints.json"
        ),
        "can-node-id-bool": robot_run(can + "steer_node_ids = [0, true, 2, 3]\n", "ids[1]"),
        "can-node-id-float": robot_run(can + "drive_node_ids = 4.5\n", "expected an integer"),
        "can-node-id-64": robot_run(can + "drive_node_ids = [4, 5, 6, 64]\n", "node"),
        "can-node-id-duplicate": robot_run(can + "drive_node_ids = [0, 5, 6, 7]\n", "used twice"),
        "can-node-ids-three": robot_run(can + "steer_node_ids = [0, 1, 2]\n", "expected 4 values"),
        "can-direction-2": robot_run(can + "steer_direction = 2\n", "direction"),
        "can-gear-zero": robot_run(can + "drive_gear_ratio = 0\n", "gear"),
        "can-offset-string": robot_run(can + 'steer_offset_deg = "x"\n', "steer_offset_deg"),
        "can-error-frames-zero": robot_run(can + "max_error_frames = 0\n", "max_error_frames"),
        "can-send-failures-float": robot_run(
            can + "max_send_failures = 1.5\n", "expected an integer"
        ),
        "can-feedback-under-period": robot_run(
            can + "feedback_timeout_s = 0.001\n", "shorter than one"
        ),
    }
    for key in CAN_NUMBERS:
        for value, fragment in {**NOT_A_NUMBER, "-1.0": "must be"}.items():
            cases[f"can-{key}-{value}"] = robot_run(
                can + f"{key} = {value}\n", f"can.{key}: " + fragment.split(" (")[0]
            )
    return cases


# -- command scripts ---------------------------------------------------------------------
def commands(commands_text: str | bytes, fragment: str) -> Case:
    """Return the case of ``mpc4wis robot --commands FILE``."""
    argv = ("robot", "--interface", "virtual", "--simulate", "--commands", "{file}")
    return Case(argv, fragment, commands_text)


def _commands_cases() -> dict[str, Case]:
    cases = {
        "commands-binary": commands(BINARY, "is not UTF-8 text (byte 128"),
        "commands-latin-1": commands(LATIN1, "is not UTF-8 text"),
        "commands-empty": commands("", "segments: missing"),
        "commands-not-toml": commands("[[segments]\n", "not valid TOML"),
        "commands-segments-number": commands("segments = 3\n", "segments: expected a list"),
        "commands-no-segment": commands("segments = []\n", "at least one [[segments]]"),
        "commands-unknown-key": commands(SEGMENTS + "speed = 1\n", "segments[0].speed: unknown"),
        "commands-no-duration": commands(
            SEGMENTS.replace("duration_s = 1.0\n", ""), "duration_s: missing"
        ),
        "commands-duration-zero": commands(SEGMENTS.replace("= 1.0", "= 0"), "must be > 0"),
        "commands-duration-negative": commands(SEGMENTS.replace("= 1.0", "= -2"), "must be > 0"),
    }
    for key in ("duration_s", "vx", "vy", "wz"):
        for value, fragment in NOT_A_NUMBER.items():
            cases[f"commands-{key}-{value}"] = commands(
                replace_value(SEGMENTS, key, value), f"segments[0].{key}: " + fragment
            )
    return cases


# -- output paths ------------------------------------------------------------------------
def _output_cases() -> dict[str, Case]:
    sim = ("simulate", "--scenario", "rectangle", "--no-progress")
    rob = ("robot", "--interface", "virtual", "--simulate", "--commands", COMMANDS)
    exp = ("experiment", "--scenarios", "rectangle", "--configs", "follow", "--runs", "1")
    missing = "{tmp}/missing/run"
    return {
        "simulate-o-missing-folder": Case((*sim, "-o", missing + ".png"), "does not exist"),
        "simulate-o-txt": Case((*sim, "-o", "{tmp}/run.txt"), "one of .png, .svg, .pdf"),
        "simulate-o-no-suffix": Case((*sim, "-o", "{tmp}/run"), "without a suffix"),
        "simulate-o-directory": Case((*sim, "-o", "{tmp}"), "cannot write"),
        "simulate-record-missing-folder": Case(
            (*sim, "--record", missing + ".mcap"), "missing does not exist"
        ),
        "simulate-record-bag": Case((*sim, "--record", "{tmp}/r.bag"), "ending in .mcap"),
        "robot-record-missing-folder": Case(
            (*rob, "--record", missing + ".mcap"), "missing does not exist"
        ),
        "robot-record-txt": Case((*rob, "--record", "{tmp}/r.txt"), "ending in .mcap"),
        "robot-record-existing-bag": Case((*rob, "--record", "{tmp}"), "exists already"),
        "simulate-record-bag-missing-folder": Case(
            (*sim, "--record", missing), "missing does not exist"
        ),
        "robot-log-missing-folder": Case((*rob, "--log", missing + ".blf"), "does not exist"),
        "robot-log-xyz": Case((*rob, "--log", "{tmp}/f.xyz"), ".asc, .blf, .csv, .log, .trc"),
        "planes-o-txt": Case(("planes", "-o", "{tmp}/p.txt"), "one of .png, .svg, .pdf"),
        "planes-o-under-a-file": Case(
            ("planes", "-o", "{file}/p.png"), "input.toml is a file", ""
        ),
        "experiment-o-a-file": Case((*exp, "-o", "{file}"), "is a file, not a directory", ""),
        "experiment-o-under-a-file": Case((*exp, "-o", "{file}/out"), "lies under the file", ""),
        "merge-o-a-file": Case(
            ("experiment", "--merge", "{tmp}", "-o", "{file}"), "is a file", ""
        ),
        "bench-plot-txt": Case(("bench", "--plot", "{tmp}/b.txt"), "one of .png, .svg, .pdf"),
        "bench-plot-under-a-file": Case(
            ("bench", "--plot", "{file}/b/c.png"), "under the file", ""
        ),
    }


# -- other arguments ---------------------------------------------------------------------
def _argument_cases() -> dict[str, Case]:
    sim = ("simulate", "--scenario", "rectangle", "--no-progress")
    rob = ("robot", "--interface", "virtual", "--simulate", "--commands", COMMANDS)
    exp = ("experiment", "--scenarios", "rectangle", "--configs", "follow", "--runs", "1")
    exp_out = ("--jobs", "1", "--quiet", "--no-figures", "-o", "{tmp}/out")
    gen = ("experiment", "--configs", "follow", "--runs", "1", *exp_out)
    cases = {
        "udp-commands-gone": Case((*rob[:-2], "--udp-commands", "5600"), "ros2 --mode filter"),
        "robot-port-0": Case((*rob, "--port", "0"), "--port 0: a port is between 1 and 65535"),
        "robot-port-70000": Case((*rob, "--port", "70000"), "between 1 and 65535"),
        "drives-sim-port": Case(
            ("drives-sim", "--interface", "udp_multicast", "--port", "99999"), "65535"
        ),
        "robot-duration-negative": Case((*rob, "--duration-s", "-1"), "--duration-s"),
        "robot-duration-nan": Case((*rob, "--duration-s", "nan"), "--duration-s"),
        "robot-duration-zero": Case((*rob, "--duration-s", "0"), "--duration-s"),
        "robot-virtual-alone": Case(
            ("robot", "--interface", "virtual", "--commands", COMMANDS), "add --simulate"
        ),
        "robot-rt-priority-200": Case((*rob, "--rt-priority", "200"), "1..99"),
        "robot-rt-priority-0": Case((*rob, "--rt-priority", "0"), "1..99"),
        "simulate-time-limit-negative": Case((*sim, "--time-limit-s", "-1"), "time_limit_s"),
        "simulate-time-limit-nan": Case((*sim, "--time-limit-s", "nan"), "time_limit_s"),
        "simulate-time-limit-inf": Case((*sim, "--time-limit-s", "inf"), "time_limit_s"),
        "simulate-time-limit-a-year": Case((*sim, "--time-limit-s", "3e7"), "at most 3600 s"),
        "simulate-plan-rate-zero": Case((*sim, "--plan-rate-hz", "0"), "plan_rate_hz"),
        "simulate-plan-rate-nan": Case((*sim, "--plan-rate-hz", "nan"), "plan_rate_hz"),
        "simulate-plan-rate-3": Case((*sim, "--plan-rate-hz", "3"), "must divide"),
        "simulate-plan-rate-1e6": Case((*sim, "--plan-rate-hz", "1e6"), "must divide"),
        "simulate-seed-negative": Case((*sim, "--seed", "-1"), "seed"),
        "simulate-planner-unknown": Case((*sim, "--planner", "nope"), "unknown planner"),
        "simulate-steer-limit-nan": Case((*sim, "--steer-limit-deg", "nan"), "finite"),
        "simulate-steer-limit-zero": Case((*sim, "--steer-limit-deg", "0"), "inverted or equal"),
        "regions-steer-limit-negative": Case(
            ("regions", "--steer-limit-deg", "-10"), "inverted or equal"
        ),
        "planes-dpi-zero": Case(("planes", "-o", "{tmp}/p.png", "--dpi", "0"), "--dpi 0"),
        "config-dump-unknown": Case(("config", "--dump", "nope"), "unknown planner"),
        "config-check-missing": Case(("config", "--check", "{tmp}/none.toml"), "cannot be read"),
        "config-check-directory": Case(("config", "--check", "{tmp}"), "cannot be read"),
        "experiment-runs-zero": Case((*exp[:-1], "0", *exp_out), "runs"),
        "experiment-jobs-zero": Case((*exp, "--jobs", "0", "-o", "{tmp}/out"), "jobs"),
        "experiment-seed-negative": Case((*exp, *exp_out, "--seed", "-1"), "seed"),
        "experiment-configs-unknown": Case(
            ("experiment", "--configs", "nope", *exp_out), "unknown configuration"
        ),
        "experiment-scenarios-unknown": Case(
            ("experiment", "--scenarios", "nope", *exp_out), "unknown scenario"
        ),
        "experiment-scenario-file-bad": Case(
            ("experiment", "--scenarios", "{file}", *exp_out), "x: unknown key", "x = 1\n"
        ),
        "experiment-scenario-file-missing": Case(
            ("experiment", "--scenarios", "{tmp}/none.toml", *exp_out), "no scenario file"
        ),
        "experiment-scheduler-no-dask": Case(
            (*exp, *exp_out, "--scheduler", "tcp://127.0.0.1:1"), "only used with"
        ),
        "experiment-robot-latin-1": Case((*exp, *exp_out, "--robot", "{file}"), "UTF-8", LATIN1),
        "generate-zero": Case((*gen, "--generate", "0"), "--generate: must be an integer >= 1"),
        "generate-robots-zero": Case(
            (*gen, "--generate", "1", "--generate-robots", "0"), "--generate-robots"
        ),
        "generate-family-unknown": Case(
            (*gen, "--generate", "1", "--family", "bogus"), "unknown family 'bogus'"
        ),
        "merge-nothing-there": Case(
            ("experiment", "--merge", "{tmp}/none", "-o", "{tmp}/m"), "no results.json"
        ),
        "bench-ticks-zero": Case(("bench", "--ticks", "0"), "--ticks"),
        "bench-rounds-zero": Case(("bench", "--rounds", "0"), "--rounds"),
        "bench-budget-nan": Case(("bench", "--budget-ms", "nan"), "--budget-ms"),
    }
    for name, content, fragment in (
        ("binary", BINARY, "not a results.json"),
        ("latin-1", b'{"meta": "\xe9"}', "not a results.json"),
        ("not-json", "{bad", "not a results.json"),
        ("a-list", "[1, 2]", "expected 'meta'"),
        ("runs-a-number", json.dumps({"meta": {}, "runs": 3}), "expected 'meta'"),
        ("meta-wrong-types", json.dumps(_meta(wall_time_s="long")), "a number meta.wall_time_s"),
        ("run-without-seed", json.dumps(_meta(runs=[{"scenario": "s"}])), "'runs', each with"),
    ):
        cases[f"merge-results-{name}"] = Case(
            ("experiment", "--merge", "{file}", "-o", "{tmp}/m"), fragment, content
        )
    return cases


def _meta(**changes: object) -> dict[str, object]:
    """Return a part's results.json with ``changes`` (to ``meta``, or ``runs``)."""
    runs = changes.pop("runs", [])
    meta = {"scenarios": [], "configs": [], "wall_time_s": 1.0, "created": "today", **changes}
    return {"meta": meta, "runs": runs}


CASES = _cases()


def _materialise(case: Case, tmp_path: Path) -> list[str]:
    """Write the case's file and return its command line."""
    file = tmp_path / "input.toml"
    if case.content is not None:
        if "--merge" in case.argv and "{file}" in case.argv[2]:
            file = tmp_path / "part"  # a merge reads DIR/results.json
            file.mkdir()
            (file / "results.json").write_bytes(_bytes(case.content))
        else:
            file.write_bytes(_bytes(case.content))
    return [a.replace("{file}", str(file)).replace("{tmp}", str(tmp_path)) for a in case.argv]


def _bytes(content: str | bytes) -> bytes:
    return content.encode("utf-8") if isinstance(content, str) else content


@pytest.mark.parametrize("name", list(CASES))
def test_a_bad_input_is_a_one_line_error(
    name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    case = CASES[name]
    argv = _materialise(case, tmp_path)
    code = main(argv)
    err = capsys.readouterr().err
    assert code != 0, (argv, err)
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"mpc4wis {argv[0]}: error: "), err
    assert case.fragment in last, last
    assert not any(tmp_path.rglob("*.mcap")) and not (tmp_path / "out").exists()
    # the class behind the message: the subcommand itself raises it
    args = build_parser().parse_args(argv)
    with pytest.raises(case.error) as info:
        args.func(args)
    assert str(info.value) in last


# ---------------------------------------------------------------------------------------
# The same loaders without the command line: the error class and the message
# ---------------------------------------------------------------------------------------
LOADERS: dict[str, Callable[[Path], object]] = {
    "robot": Robot.from_toml,
    "robot-and-can": load_robot_file,
    "scenario": load_scenario,
    "params": load_params,
    "commands": ScriptedSource.from_toml,
}


@pytest.mark.parametrize("loader", list(LOADERS))
@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        (BINARY, "is not UTF-8 text (byte 128: b'\\x80'); save it as UTF-8"),
        (LATIN1, "is not UTF-8 text (byte 9: b'\\xfc'); save it as UTF-8"),
        (b"\xef\xbb\xbf\xff", "is not UTF-8 text"),
        (b"key = 'unterminated\n", "not valid TOML"),
        (b"= 1\n", "not valid TOML"),
        (b"", "missing"),
        (b"[x]\n[x]\n", "not valid TOML"),
    ],
    ids=["binary", "latin-1", "bom-then-garbage", "open-string", "no-key", "empty", "twice"],
)
def test_every_loader_names_the_file_and_the_fix(
    loader: str, content: bytes, fragment: str, tmp_path: Path
) -> None:
    path = tmp_path / f"{loader}.toml"
    path.write_bytes(content)
    with pytest.raises(ConfigurationError) as info:
        LOADERS[loader](path)
    assert str(path) in str(info.value)
    assert fragment in str(info.value)


@pytest.mark.parametrize("n", [1, MAX_WHEELS + 1, 32, 200, 2000, 200_000])
def test_the_wheel_count_is_checked_before_any_work(n: int) -> None:
    angles = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    positions = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    limits = np.full(n, math.radians(130.0))
    with pytest.raises(ConfigurationError, match="at least 2" if n < 2 else "at most 8"):
        Robot(positions, -limits, limits)


NON_FINITE = [math.nan, math.inf, -math.inf]


@pytest.mark.parametrize("bad", NON_FINITE)
@pytest.mark.parametrize(
    "call",
    [
        lambda v: signature(constraint_matrix(Robot.paper()), v),
        lambda v: region_map(Robot.paper()).region_of(v),
        lambda v: in_smooth_set(Robot.paper(), v, (1, 1, 1, 1)),
        lambda v: is_feasible(Robot.paper(), v),
        lambda v: region_map(Robot.paper()).region_of(np.stack([np.zeros(3), v])),
    ],
    ids=["signature", "region_of", "in_smooth_set", "is_feasible", "region_of-batch"],
)
def test_a_non_finite_velocity_is_refused(call: Callable[[object], object], bad: float) -> None:
    with pytest.raises(ConfigurationError, match="v: velocities must be finite"):
        call(np.array([0.3, bad, 0.1]))


@pytest.mark.parametrize("bad", NON_FINITE)
def test_a_non_finite_margin_or_matrix_is_refused(bad: float) -> None:
    robot = Robot.paper()
    with pytest.raises(ConfigurationError, match="margin"):
        in_smooth_set(robot, [0.1, 0.0, 0.0], (1, 1, 1, 1), margin=bad)
    b = np.array(constraint_matrix(robot))
    b[0, 0] = bad
    with pytest.raises(ConfigurationError, match="B: every entry must be finite"):
        signature(b, [0.1, 0.0, 0.0])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"x_m": True}, "goal x_m: must be a finite number, got True"),
        ({"y_m": math.nan}, "goal y_m"),
        ({"x_m": "1"}, "goal x_m"),
        ({"yaw_rad": math.inf}, "goal yaw_rad"),
        ({"xy_tolerance_m": 0.0}, "goal xy_tolerance_m"),
        ({"yaw_tolerance_rad": -1.0}, "goal yaw_tolerance_rad"),
        ({"stop": 1}, "goal stop: expected True or False"),
    ],
)
def test_goals_refuse_what_is_not_a_goal(kwargs: dict[str, object], match: str) -> None:
    fields: dict[str, object] = {"x_m": 1.0, "y_m": 2.0, **kwargs}
    with pytest.raises(ConfigurationError, match=match):
        Goal(**fields)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("bounds", "resolution"),
    [((-1e5, -1e5, 1e5, 1e5), 0.05), ((0, 0, 10, 10), 1e-4), ((0, 0, 100.05, 100), 0.05)],
)
def test_grids_are_capped_before_they_are_allocated(
    bounds: tuple[float, ...], resolution: float
) -> None:
    with pytest.raises(ConfigurationError, match=f"over the limit of {MAX_GRID_CELLS:,}"):
        OccupancyGrid.empty(bounds, resolution)


def test_the_largest_grid_still_loads() -> None:
    assert OccupancyGrid.empty((0, 0, 100, 100), 0.05).shape == (2000, 2000)


@pytest.mark.parametrize(
    ("content", "fragment"),
    [(BINARY, "cannot be read"), (b"PK\x03\x04broken", "cannot be read"), (None, "not a traces")],
)
def test_a_foreign_traces_file_is_refused(
    content: bytes | None, fragment: str, tmp_path: Path
) -> None:
    path = tmp_path / "traces.npz"
    if content is None:
        np.savez(path, meta=np.array("[{}]"))  # an npz without the arrays of a trace
    else:
        path.write_bytes(content)
    with pytest.raises(ConfigurationError, match=fragment):
        load_traces(path)


# ---------------------------------------------------------------------------------------
# A sweep with a failed run exits non-zero and says how many failed
# ---------------------------------------------------------------------------------------
def test_a_sweep_with_one_failed_run_exits_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import mpc4wis.experiments as experiments

    real = experiments._execute

    def flaky(spec: experiments.RunSpec) -> object:
        if spec.seed == 1:
            raise RuntimeError("an injected fault")
        return real(spec)

    monkeypatch.setattr(experiments, "_execute", flaky)
    argv = ["experiment", "--scenarios", "rectangle", "--configs", "follow", "--runs", "2"]
    options = ["--jobs", "1", "--time-limit-s", "0.2", "--quiet", "--no-figures"]
    code = main([*argv, *options, "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 1
    assert "1 of 2 runs failed" in err and "seed 1: RuntimeError: an injected fault" in err
    records = json.loads((tmp_path / "out" / "results.json").read_text())["runs"]
    assert [r["status"] for r in records] == ["timeout", "failed"]


def test_a_sweep_without_a_failed_run_exits_0(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["experiment", "--scenarios", "rectangle", "--configs", "follow", "--runs", "1"]
    options = ["--jobs", "1", "--time-limit-s", "0.2", "--quiet", "--no-figures"]
    assert main([*argv, *options, "-o", str(tmp_path / "out")]) == 0  # a timeout is a result
    assert "failed" not in capsys.readouterr().err


# ---------------------------------------------------------------------------------------
# Properties: any bytes, any TOML-like text -> a loaded file or an Mpc4wisError
# ---------------------------------------------------------------------------------------
HEADERS = (
    "[robot]",
    "[[wheels]]",
    "[can]",
    "[map]",
    "[start]",
    "[[goals]]",
    "[goal_defaults]",
    "[[segments]]",
    "[planner]",
    "[flip_manager]",
    "[progress]",
    "[tracker]",
    "[tracker.problem]",
    "[critics.Obstacle]",
)
KEYS = (
    "name",
    "policy",
    "label",
    "time_limit_s",
    "resolution_m",
    "bounds_m",
    "rows",
    "x_m",
    "y_m",
    "yaw_deg",
    "steer_min_deg",
    "steer_max_deg",
    "wheel_radius_m",
    "max_body_accel",
    "control_rate_hz",
    "steer_node_ids",
    "drive_direction",
    "duration_s",
    "vx",
    "wz",
    "backend",
    "critics",
    "stop",
)
VALUES = (
    "true",
    "0",
    "-1",
    "1e300",
    "nan",
    "-inf",
    "0.25",
    "130",
    "-130",
    '"x"',
    '"none"',
    '"aug-DWA-2"',
    '"mpc-daqp"',
    '"basic"',
    "[]",
    "[1, 2]",
    "[0, 0, 5, 5]",
    "[-1e9, -1e9, 1e9, 1e9]",
    '["#..", "..."]',
    "{}",
    "{ a = 1 }",
    "1979-05-27",
)
LINES = st.one_of(
    st.sampled_from(HEADERS),
    st.builds(lambda k, v: f"{k} = {v}", st.sampled_from(KEYS), st.sampled_from(VALUES)),
    st.builds(
        lambda k, x: f"{k} = {x!r}",
        st.sampled_from(KEYS),
        st.floats() | st.integers(-(2**70), 2**70),
    ),
    st.text(max_size=12),
)
TOMLISH = st.lists(LINES, max_size=25).map("\n".join)


def _loads_or_refuses(loader: str, content: bytes, folder: Path) -> None:
    path = folder / f"{loader}.toml"
    path.write_bytes(content)
    with contextlib.suppress(Mpc4wisError):
        LOADERS[loader](path)


@pytest.mark.parametrize("loader", list(LOADERS))
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(content=st.binary(max_size=200))
def test_any_bytes_load_or_raise_a_package_error(
    loader: str, content: bytes, tmp_path_factory: pytest.TempPathFactory
) -> None:
    _loads_or_refuses(loader, content, tmp_path_factory.mktemp(loader))


@pytest.mark.parametrize("loader", list(LOADERS))
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(text=TOMLISH)
def test_any_toml_like_text_loads_or_raises_a_package_error(
    loader: str, text: str, tmp_path_factory: pytest.TempPathFactory
) -> None:
    _loads_or_refuses(
        loader, text.encode("utf-8", "surrogatepass"), tmp_path_factory.mktemp(loader)
    )


def test_an_output_file_that_is_a_directory_is_refused(tmp_path: Path) -> None:
    from mpc4wis.cli.common import check_output

    (tmp_path / "run.png").mkdir()
    with pytest.raises(ConfigurationError, match=r"run\.png: is a directory; give a file name"):
        check_output(tmp_path / "run.png", (".png",), "-o")
