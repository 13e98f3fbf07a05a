"""Closed-loop simulation: plant, localisation noise, scenarios, runner, results, traces."""
