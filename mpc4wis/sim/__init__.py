"""Closed-loop simulation: plant, world, scenarios, global planner and runner."""
