"""Edges of the package towards people, files and processes: figures, recordings, pose fixes.

Figures (matplotlib), recordings (MCAP), and pose fixes over UDP on loopback
(:mod:`mpc4wis.io.pose_link`).
"""
