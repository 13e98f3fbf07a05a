from __future__ import annotations

import json
import math

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pytest

from mpc4wis.cli import main as cli_main
from mpc4wis.errors import ConfigurationError, SolverError
from mpc4wis.flip_manager import FlipManager, FlipSettings, FlipState
from mpc4wis.model import Robot
from mpc4wis.planning.follower import PathFollower
from mpc4wis.planning.interfaces import PlannerContext, PlannerOutput
from mpc4wis.planning.progress import ProgressSettings
from mpc4wis.sim.metrics import count_entries, timing_stats
from mpc4wis.sim.result import SUMMARY_FIELDS
from mpc4wis.sim.runner import RunSettings, run_closed_loop

SHORT_S = 12.0


class Recorder:
    """A follower that records what it saw."""

    name = "recorder"

    def __init__(self, robot: Robot | None = None) -> None:
        self.inner = PathFollower(robot)
        self.contexts: list[PlannerContext] = []

    def reset(self, robot: Robot) -> None:
        self.inner.reset(robot)
        self.contexts = []

    def plan(self, context: PlannerContext) -> PlannerOutput:
        self.contexts.append(context)
        return self.inner.plan(context)


class Constant:
    """A planner that always answers the same velocity (or raises)."""

    name = "constant"

    def __init__(self, velocity, error: Exception | None = None) -> None:
        self.velocity = np.asarray(velocity, dtype=float)
        self.error = error

    def reset(self, robot: Robot) -> None:
        pass

    def plan(self, context: PlannerContext) -> PlannerOutput:
        if self.error is not None:
            raise self.error
        return PlannerOutput(velocity=self.velocity)


@pytest.fixture(scope="module")
def short_run():
    return run_closed_loop("rectangle", "follow", "sticky", seed=3, time_limit_s=SHORT_S)


def test_same_seed_gives_the_same_result(short_run) -> None:
    again = run_closed_loop("rectangle", "follow", "sticky", seed=3, time_limit_s=SHORT_S)
    assert again.summary(timings=False) == short_run.summary(timings=False)
    for name in short_run.log.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(again.log, name), getattr(short_run.log, name))
    assert again.to_json(timings=False) == short_run.to_json(timings=False)


def test_different_seeds_differ(short_run) -> None:
    other = run_closed_loop("rectangle", "follow", "sticky", seed=4, time_limit_s=SHORT_S)
    assert not np.array_equal(other.log.pose, short_run.log.pose)
    assert [g.xy.tolist() for g in other.goals] != [g.xy.tolist() for g in short_run.goals]
    assert other.scrub_m != short_run.scrub_m


def test_summary_has_the_paper_fields_first(short_run) -> None:
    summary = short_run.summary()
    assert tuple(summary)[: len(SUMMARY_FIELDS)] == SUMMARY_FIELDS
    data = json.loads(short_run.to_json())
    for key in (
        *SUMMARY_FIELDS,
        "goals_reached",
        "n_goals",
        "seed",
        "scenario",
        "planner",
        "policy",
        "planner_time_median_s",
        "events",
    ):
        assert key in data
    assert data["scenario"] == "rectangle" and data["planner"] == "follow"
    assert data["seed"] == 3 and data["policy"] == "sticky"
    with_log = json.loads(short_run.to_json(include_log=True))
    assert len(with_log["log"]["t_s"]) == len(short_run.log)


def test_log_is_consistent(short_run) -> None:
    log = short_run.log
    k = len(log)
    assert k == round(SHORT_S * 100)  # not reached in 12 s: every tick logged
    assert not short_run.reached and short_run.travel_time_s == pytest.approx(SHORT_S)
    np.testing.assert_allclose(np.diff(log.t_s), 0.01)
    for name in log.__dataclass_fields__:
        assert getattr(log, name).shape[0] == k
    assert set(np.unique(log.flip_state)) <= {s.value for s in FlipState}
    assert log.steer_rad.shape == (k, 4)
    assert np.all(log.steer_rad >= Robot.paper().steer_min_rad - 1e-9)
    assert np.all(log.steer_rad <= Robot.paper().steer_max_rad + 1e-9)
    # The planners see a noisy pose close to the truth.
    err = np.linalg.norm(log.pose_estimate[:, :2] - log.pose[:, :2], axis=1)
    assert 0.0 < np.median(err) < 0.1
    assert np.all(np.diff(log.goal_index) >= 0)
    assert short_run.goals_reached == int(log.goal_index[-1])


def test_planners_run_at_their_rates() -> None:
    for rate, step in ((5.0, 0.2), (10.0, 0.1)):
        rec = Recorder()
        run_closed_loop("rectangle", rec, "sticky", seed=0, time_limit_s=3.0, plan_rate_hz=rate)
        times = np.array([c.t_s for c in rec.contexts])
        np.testing.assert_allclose(np.diff(times), step, atol=1e-9)
        assert len(times) == round(3.0 / step)
        ctx = rec.contexts[-1]
        assert ctx.path.shape[1] == 2 and ctx.path.shape[0] >= 2
        assert ctx.branches.shape == (4,)


def test_odometry_is_fk_of_the_measured_wheels_plus_noise() -> None:
    rec = Recorder()
    result = run_closed_loop("rectangle", rec, "sticky", seed=0, time_limit_s=4.0)
    odo = np.array([c.velocity for c in rec.contexts])
    idx = np.array([round(c.t_s * 100) - 1 for c in rec.contexts[1:]])
    actual = result.log.velocity_actual[idx]
    err = np.abs(odo[1:] - actual)
    assert np.median(err[:, 0]) < 0.03
    assert np.any(err > 0)


def test_nan_planner_is_a_counted_safe_stop() -> None:
    result = run_closed_loop(
        "rectangle", Constant([math.nan, 0, 0]), "sticky", seed=0, time_limit_s=1.0
    )
    assert result.invalid_commands == 100
    assert json.loads(result.to_json(include_log=True))["log"]["velocity_planned"][0][0] is None
    assert np.all(np.isfinite(result.log.steer_command_rad))
    assert np.all(result.log.speed_command_rad_s == 0.0)
    assert not result.reached


def test_solver_failure_is_counted() -> None:
    planner = Constant([0, 0, 0], error=SolverError("no"))
    result = run_closed_loop("rectangle", planner, "sticky", seed=0, time_limit_s=1.0)
    assert result.planner_failures == 5
    assert result.invalid_commands == 100


def test_collisions_count_entries_not_samples() -> None:
    assert count_entries([False, True, True, False, True]) == 2
    assert count_entries([True, True]) == 1
    assert count_entries([]) == 0
    # Driving straight into a wall (with the guard off, which would stop it): one
    # collision however long the contact lasts.
    unguarded = RunSettings(progress=ProgressSettings(enabled=False, guard=False))
    result = run_closed_loop(
        "rectangle",
        Constant([0.0, -0.3, 0.0]),
        "sticky",
        seed=0,
        time_limit_s=8.0,
        settings=unguarded,
    )
    assert result.collisions == 1
    assert result.min_clearance_m < 0.0
    guarded = run_closed_loop(
        "rectangle", Constant([0.0, -0.3, 0.0]), "sticky", seed=0, time_limit_s=8.0
    )
    assert guarded.collisions == 0 and guarded.guard_stops > 0


def test_timing_stats() -> None:
    stats = timing_stats([0.001, 0.003, 0.002])
    assert stats["count"] == 3 and stats["median_s"] == pytest.approx(0.002)
    assert timing_stats([])["mean_s"] is None


def test_controller_instance_and_policy_are_used() -> None:
    mc = FlipManager(Robot.paper(), "basic", FlipSettings(thrash_guard=False))
    result = run_closed_loop("rectangle", "follow", mc, seed=0, time_limit_s=2.0)
    assert result.policy == "basic"


def test_bad_inputs_raise_configuration_errors(tmp_path) -> None:
    with pytest.raises(ConfigurationError, match="unknown scenario"):
        run_closed_loop("moon", "follow")
    with pytest.raises(ConfigurationError):
        run_closed_loop(tmp_path / "missing.toml", "follow")
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\ntime_limit_s = "soon"\n', encoding="utf-8")
    with pytest.raises(ConfigurationError, match=r"bad\.toml"):
        run_closed_loop(bad, "follow")
    with pytest.raises(ConfigurationError, match="unknown planner"):
        run_closed_loop("rectangle", "teleport")
    with pytest.raises(ConfigurationError, match="policy"):
        run_closed_loop("rectangle", "follow", "greedy")
    with pytest.raises(ConfigurationError, match="plan_rate_hz"):
        run_closed_loop("rectangle", "follow", plan_rate_hz=7.0)
    with pytest.raises(ConfigurationError, match="seed"):
        run_closed_loop("rectangle", "follow", seed=-1)


def test_a_changed_scenario_file_is_reloaded(tmp_path) -> None:
    from mpc4wis.sim.scenarios import scenario_path

    own = tmp_path / "mine.toml"
    own.write_text(scenario_path("rectangle").read_text(encoding="utf-8"), encoding="utf-8")
    result = run_closed_loop(own, "follow", seed=0, time_limit_s=0.5)
    assert result.scenario == "rectangle"
    own.write_text('name = "mine"\n[map]\nresolution_m = -1\n', encoding="utf-8")
    with pytest.raises(ConfigurationError, match=r"mine\.toml"):
        run_closed_loop(str(own), "follow", seed=0, time_limit_s=0.5)


def test_plot_marks_every_event() -> None:
    mc = FlipManager(Robot.paper(), "basic", FlipSettings(thrash_guard=False))
    result = run_closed_loop("figure-x", "follow", mc, seed=0, time_limit_s=20.0)
    assert result.discontinuities > 0
    ax = result.plot()
    crosses = [ln for ln in ax.get_lines() if ln.get_marker() == "x"]
    assert len(crosses) == 1 and len(crosses[0].get_xdata()) == result.discontinuities
    np.testing.assert_allclose(crosses[0].get_xdata(), result.event_poses[:, 0])
    plt.close(ax.figure)


def test_cli_json_and_plot(tmp_path, capsys) -> None:
    out = tmp_path / "run.png"
    code = cli_main(
        [
            "simulate",
            "--scenario",
            "rectangle",
            "--seed",
            "1",
            "--time-limit-s",
            "3",
            "--json",
            "-o",
            str(out),
        ]
    )
    assert code == 1  # three seconds do not reach the goals
    data = json.loads(capsys.readouterr().out)
    assert data["seed"] == 1 and data["reached"] is False
    assert set(SUMMARY_FIELDS) <= set(data)
    assert out.stat().st_size > 1000
    assert cli_main(["simulate", "--scenario", "moon", "--json"]) == 2
    assert "unknown scenario" in capsys.readouterr().err


class Sweep:
    """Drive backwards, then turn the velocity direction from 180 deg to 90 deg."""

    name = "sweep"

    def reset(self, robot: Robot) -> None:
        pass

    def plan(self, context: PlannerContext) -> PlannerOutput:
        t = context.t_s
        angle = math.radians(180.0 - 90.0 * min(max(t - 1.5, 0.0) / 3.0, 1.0))
        return PlannerOutput(velocity=np.array([0.3 * math.cos(angle), 0.3 * math.sin(angle), 0]))


@pytest.mark.parametrize(("policy", "events"), [("basic", 1), ("shortest", 0), ("sticky", 0)])
def test_delta_max_crossing_on_the_noisy_plant(policy: str, events: int) -> None:
    result = run_closed_loop("rectangle", Sweep(), policy, seed=0, time_limit_s=7.0)
    assert result.discontinuities == events
    assert result.wheel_flips == 4 * events
    states = result.log.states()
    seen = [s for i, s in enumerate(states) if i == 0 or states[i - 1] is not s]
    if events:
        assert seen == [
            FlipState.TRACKING,
            FlipState.STOPPING,
            FlipState.REPOSITIONING,
            FlipState.RESUMING,
            FlipState.TRACKING,
        ]
    else:
        assert seen == [FlipState.TRACKING]


def test_progress_bar_runs(capsys) -> None:
    run_closed_loop("rectangle", "follow", seed=0, time_limit_s=2.0, progress=True)
    assert "sim-s" in capsys.readouterr().err
