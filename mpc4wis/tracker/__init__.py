"""The MPC velocity tracker: problem, search over the smooth set's pieces, backends, advisor.

Import the public API from :mod:`mpc4wis.mpc`.
"""
