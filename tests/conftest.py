import os

import matplotlib
from hypothesis import settings

# Tests never open a window.
matplotlib.use("Agg")

# CI replays a fixed set of examples (reproducible builds); local runs explore new ones.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
