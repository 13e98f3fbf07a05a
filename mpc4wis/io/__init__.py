"""Edges of the package towards people and files: figures (matplotlib) and recordings (MCAP)."""
