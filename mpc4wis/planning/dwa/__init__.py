"""The modules of the paper's DWA reference planner.

Import the public API from :mod:`mpc4wis.dwa_reference`.
"""
