"""Benchmarks of the CAN real-time loop.

``make bench`` runs them with pytest-benchmark:

* ``test_cycle_work``: the work of one RUNNING cycle without any other thread in the
  process: feedback snapshot, forward-kinematics odometry, one step of the loop's
  navigation stack (the velocity source and the flip manager) and the eight
  cantools-encoded set-points, sent to a bus that drops them;
* ``test_loop_against_simulated_drives``: the loop itself for a few seconds against the
  simulated drives on a virtual bus (the plant and three receive threads share the
  interpreter, so its wall-clock work includes their GIL time); its p50 / p99 work, CPU time
  and deadline misses go to ``extra_info``.

The 60 s run reported in docs/robot.md::

    .venv/bin/python -m mpc4wis.can.loop --bench 60
    .venv/bin/python benchmarks/bench_can_loop.py 60       # the same

Budget: the loop's own work under 20 % of the 10 ms period at p99.
"""

from __future__ import annotations

import sys
from typing import Any

import can
import numpy as np
import pytest

from mpc4wis.can.config import CanSettings
from mpc4wis.can.driver import DriveBus
from mpc4wis.can.loop import (
    BENCH_SEGMENTS,
    LoopSensing,
    LoopSettings,
    main,
    run_virtual,
    velocity_stack,
)
from mpc4wis.can.protocol import AxisState, Codec
from mpc4wis.can.sources import ScriptedSource
from mpc4wis.geometry import step_pose
from mpc4wis.model import Robot, forward_kinematics

ROBOT = Robot.paper()
SETTINGS = CanSettings.default(ROBOT)
PERIOD_S = SETTINGS.period_s


class NullBus(can.BusABC):  # type: ignore[misc]
    """A bus that accepts every frame and never receives one."""

    def __init__(self) -> None:
        super().__init__(channel="null")
        self.sent = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent += 1

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        return None, False


def test_cycle_work(benchmark: Any) -> None:
    drives = DriveBus(NullBus(), SETTINGS)  # not started: no receive thread
    codec = Codec()
    for axis in SETTINGS.axes:  # fresh feedback and heartbeats, as the notifier would store
        drives._on_message(codec.encoder_estimates(axis.node_id, 0.01, 0.5))
        drives._on_message(codec.heartbeat(axis.node_id, 0, AxisState.CLOSED_LOOP_CONTROL))
    stack = velocity_stack(ROBOT, ScriptedSource(BENCH_SEGMENTS, repeat=True), SETTINGS)
    stack.reset(np.zeros(4))
    odometry = LoopSensing()  # the loop's own sensing, copies and all
    state = {"t": 0.0}

    def cycle() -> None:
        t = state["t"]
        snap = drives.snapshot()
        v_meas, _ = forward_kinematics(ROBOT, snap.steer_rad, snap.speed_rad_s)
        odometry.pose_now = step_pose(odometry.pose_now, v_meas, PERIOD_S)
        odometry.velocity_now = v_meas
        cmd = stack.step(t, snap.steer_rad, snap.speed_rad_s, odometry)
        assert cmd is not None  # the script repeats
        drives.send_command(cmd)
        state["t"] = t + PERIOD_S

    benchmark(cycle)
    assert drives.counters.tx > 0


@pytest.mark.parametrize("seconds", [5.0])
def test_loop_against_simulated_drives(benchmark: Any, seconds: float) -> None:
    result: dict[str, Any] = {}

    def run() -> None:
        result["run"] = run_virtual(
            ROBOT,
            ScriptedSource(BENCH_SEGMENTS, repeat=True),
            duration_s=seconds,
            loop_settings=LoopSettings(),
        )

    benchmark.pedantic(run, rounds=1, iterations=1)
    stats = result["run"].report.stats
    benchmark.extra_info.update(
        {
            "cycles": stats.cycles,
            "period_p50_ms": stats.period_p50_s * 1e3,
            "period_p99_ms": stats.period_p99_s * 1e3,
            "work_p50_ms": stats.work_p50_s * 1e3,
            "work_p99_ms": stats.work_p99_s * 1e3,
            "cpu_p50_ms": stats.cpu_p50_s * 1e3,
            "cpu_p99_ms": stats.cpu_p99_s * 1e3,
            "deadline_misses": stats.deadline_misses,
        }
    )
    print(stats.format_text())
    assert stats.cpu_p99_s < 0.2 * PERIOD_S


if __name__ == "__main__":
    sys.exit(main(["--bench", sys.argv[1] if len(sys.argv) > 1 else "60"]))
