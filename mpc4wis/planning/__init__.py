"""The planning layer: local-planner interface, maps, global planner and local planners."""
