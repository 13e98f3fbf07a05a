import functools
import os

import matplotlib
import pytest
from hypothesis import settings

from mpc4wis.sim.video import prefer_offscreen_gl

# Tests never open a window.
matplotlib.use("Agg")
# MuJoCo renders offscreen: it reads MUJOCO_GL once, at its first import, so EGL is chosen
# on a headless machine before any test imports mujoco.
prefer_offscreen_gl()

# CI and `make test` replay a fixed set of examples (`--hypothesis-profile=ci`, or CI set:
# reproducible builds); a plain pytest explores new ones.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


@pytest.fixture(autouse=True, scope="session")
def _codegen_cache(tmp_path_factory):
    """Compiled tracker NLPs go to a folder of the session, not the user's cache."""
    if os.environ.get("MPC4WIS_CACHE_DIR"):
        yield
        return
    os.environ["MPC4WIS_CACHE_DIR"] = str(tmp_path_factory.mktemp("mpc4wis-cache"))
    yield
    os.environ.pop("MPC4WIS_CACHE_DIR", None)


@pytest.fixture(scope="session")
def paper_run():
    """``paper_run(scenario, planner)``: the paper robot's closed-loop run, seed 0, once.

    The pinned-log test and the planners' own tests check the same runs; each is driven
    once per session (results are read, never changed).
    """
    from mpc4wis.model import Robot
    from mpc4wis.sim.runner import run_closed_loop

    @functools.cache
    def run(scenario: str, planner: str):
        return run_closed_loop(scenario, planner, seed=0, robot=Robot.paper())

    return run
