import numpy as np
import pytest

from mpc4wis.errors import ConfigurationError
from mpc4wis.sim.runner import run_closed_loop
from mpc4wis.sim.traces import RunTrace, load_traces, save_traces, trace_of


@pytest.fixture(scope="module")
def run():
    return run_closed_loop("rectangle", "aug-DWA-2", seed=1, time_limit_s=6.0)


def test_trace_resamples_the_log_and_keeps_the_metrics(run) -> None:
    trace = trace_of(run, rate_hz=10.0)
    assert isinstance(trace, RunTrace)
    t = trace.log.t_s
    assert t[0] == pytest.approx(run.log.t_s[0])
    assert t[-1] == pytest.approx(run.log.t_s[-1], abs=1e-5)  # the last sample is kept
    assert np.median(np.diff(t)) == pytest.approx(0.1, abs=1e-6)
    assert trace.log.steer_rad.shape == (len(t), 4)
    assert trace.log.pose.dtype == np.float32
    for key in ("discontinuities", "wheel_flips", "travel_time_s", "planner", "seed"):
        assert getattr(trace, key) == getattr(run, key)
    assert trace.steer_limits_rad.shape == (4, 2)


def test_traces_round_trip_through_npz(run, tmp_path) -> None:
    trace = run.trace()
    path = save_traces(tmp_path / "traces.npz", [trace, trace_of(run, rate_hz=2.0)])
    back = load_traces(path)
    assert len(back) == 2
    assert back[0].goals == trace.goals
    assert back[0].n_goals == trace.n_goals and back[0].scenario == "rectangle"
    np.testing.assert_array_equal(back[0].log.steer_rad, trace.log.steer_rad)
    np.testing.assert_array_equal(back[0].event_poses, trace.event_poses)
    assert len(back[0].paths) == len(trace.paths)
    for a, b in zip(back[0].paths, trace.paths, strict=True):
        np.testing.assert_array_equal(a, b)
    assert len(back[1].log) < len(back[0].log)


def test_trace_plots_like_a_run(run) -> None:
    import matplotlib.pyplot as plt

    trace = run.trace()
    ax = trace.plot()
    assert ax.lines  # paths, trajectory
    axes = trace.plot_wheels()
    assert len(axes[0].lines) >= 4 and len(axes[1].lines) == 6
    plt.close("all")


def test_unreadable_traces_say_so(tmp_path) -> None:
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ConfigurationError, match="cannot be read"):
        load_traces(bad)


def test_a_trace_of_a_users_scenario_draws_its_map(run, tmp_path) -> None:
    import matplotlib.pyplot as plt

    from mpc4wis.sim.scenarios import scenario_path

    text = scenario_path("rectangle").read_text(encoding="utf-8")
    assert 'name = "rectangle"' in text
    path = tmp_path / "room.toml"
    path.write_text(text.replace('name = "rectangle"', 'name = "my-room"'), encoding="utf-8")
    mine = run_closed_loop(path, "follow", seed=0, time_limit_s=1.0)
    back = load_traces(save_traces(tmp_path / "t.npz", [mine.trace()]))[0]
    assert back.scenario == "my-room" and back.source == str(path.resolve())
    assert back.world.name == "my-room"
    back.plot()
    plt.close("all")
    assert run.trace().source == ""  # a shipped scenario is loaded by its name
