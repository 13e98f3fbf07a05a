"""The closed-loop logs stay bit-identical: four scenarios x four planners, seed 0.

``data/closed_loop_logs.json`` holds, per run, the SHA-256 of every array of the run's log
(true and estimated pose, planned / commanded / actual velocity, wheel states and commands,
flip state, goal index, clearance) and of its discontinuity events, plus the headline
metrics. A change that only moves code must leave every digest as it is; a change that
moves results on purpose regenerates the file (``python tests/test_closed_loop_logs.py``)
and says so in its commit.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mpc4wis.model import Robot
from mpc4wis.sim.result import RunResult
from mpc4wis.sim.runner import run_closed_loop

DATA = Path(__file__).parent / "data" / "closed_loop_logs.json"
SCENARIOS = ("rectangle", "figure-x", "figure-8", "maze")
PLANNERS = ("follow", "aug-DWA-2", "mpc-osqp", "mpc-daqp")


def log_digest(result: RunResult) -> str:
    """SHA-256 of every log array (name, dtype, shape, bytes) and of the events."""
    assert result.log is not None
    h = hashlib.sha256()
    log = result.log
    for name in sorted(log.__dataclass_fields__):
        array = np.ascontiguousarray(getattr(log, name))
        h.update(name.encode())
        h.update(str(array.dtype).encode())
        h.update(str(array.shape).encode())
        h.update(array.tobytes())
    events = [
        [e.t_s, *map(list, (e.wheels, e.from_branches, e.to_branches, e.velocity)), e.cause]
        for e in result.events
    ]
    h.update(json.dumps(events).encode())
    return h.hexdigest()


def metrics(result: RunResult) -> dict[str, Any]:
    """The headline metrics, for a readable message when a digest moves."""
    return {
        "reached": bool(result.reached),
        "goals_reached": result.goals_reached,
        "collisions": result.collisions,
        "discontinuities": result.discontinuities,
        "wheel_flips": result.wheel_flips,
        "travel_time_s": float(result.travel_time_s),
        "min_clearance_m": float(result.min_clearance_m),
        "scrub_m": float(result.scrub_m),
        "drive_reversals": result.drive_reversals,
        "planner_failures": result.planner_failures,
    }


def run(scenario: str, planner: str) -> RunResult:
    return run_closed_loop(scenario, planner, seed=0, robot=Robot.paper())


EXPECTED: dict[str, dict[str, Any]] = json.loads(DATA.read_text()) if DATA.exists() else {}


@pytest.mark.parametrize("planner", PLANNERS)
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_log_is_bit_identical(scenario: str, planner: str, paper_run) -> None:  # type: ignore[no-untyped-def]
    expected = EXPECTED[f"{scenario}/{planner}"]
    result = paper_run(scenario, planner)
    assert metrics(result) == expected["metrics"]
    assert log_digest(result) == expected["log_sha256"], (
        f"{scenario}/{planner}: the log moved although the metrics did not"
    )


if __name__ == "__main__":  # regenerate the expected digests (say so in the commit)
    out = {}
    for s in SCENARIOS:
        for p in PLANNERS:
            r = run(s, p)
            out[f"{s}/{p}"] = {"log_sha256": log_digest(r), "metrics": metrics(r)}
            print(s, p, out[f"{s}/{p}"]["metrics"], flush=True)
    DATA.write_text(json.dumps(out, indent=1) + "\n")
    sys.exit(0)
