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

# CI replays a fixed set of examples (reproducible builds); local runs explore new ones.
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
