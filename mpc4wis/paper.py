"""Numbers published in the seed paper, for side-by-side comparison (no computation here).

``SIM_TABLE_II`` is the paper's Table II (Gazebo simulation): per scenario and
configuration, the mean / median / std of the discontinuity count and of the travel time
in [s]; ``ROBOT_TABLE_III`` the physical-robot table.
"""

from __future__ import annotations

__all__ = ["PAPER_CONFIG_IDS", "ROBOT_TABLE_III", "SIM_TABLE_II", "paper_row"]

PAPER_CONFIG_IDS = (
    "baseline-1",
    "baseline-2",
    "aug-DWA-1",
    "aug-DWA-2",
    "aug-DWA-3",
    "aug-DWA-4",
)

# scenario -> config -> (count mean, median, std, time mean, median, std)
Row = tuple[float, float, float, float, float, float]

SIM_TABLE_II: dict[str, dict[str, Row]] = {
    "figure-8": {
        "baseline-1": (11.1, 7.5, 10.6, 52.0, 44.3, 15.7),
        "baseline-2": (3.7, 3.0, 2.7, 39.7, 39.5, 2.3),
        "aug-DWA-1": (1.2, 1.0, 1.2, 38.4, 37.1, 2.6),
        "aug-DWA-2": (1.2, 1.0, 0.6, 38.5, 38.3, 1.3),
        "aug-DWA-3": (1.6, 1.5, 0.7, 37.3, 37.3, 1.4),
        "aug-DWA-4": (1.5, 1.0, 1.0, 38.4, 38.4, 1.6),
    },
    "figure-x": {
        "baseline-1": (30.9, 26.5, 9.9, 89.4, 84.9, 12.8),
        "baseline-2": (5.9, 6.5, 3.4, 62.3, 61.6, 5.4),
        "aug-DWA-1": (4.2, 4.0, 2.0, 59.3, 58.2, 5.8),
        "aug-DWA-2": (2.2, 2.0, 1.9, 56.0, 56.0, 6.5),
        "aug-DWA-3": (5.8, 6.0, 1.6, 64.4, 67.2, 7.3),
        "aug-DWA-4": (3.1, 4.0, 2.2, 59.1, 58.3, 8.7),
    },
    "rectangle": {
        "baseline-1": (15.4, 8.5, 14.6, 53.9, 47.9, 16.8),
        "baseline-2": (5.5, 6.0, 2.2, 42.7, 43.7, 3.4),
        "aug-DWA-1": (1.5, 1.0, 1.0, 39.5, 39.5, 1.9),
        "aug-DWA-2": (2.2, 2.5, 1.2, 39.4, 38.9, 1.7),
        "aug-DWA-3": (3.3, 3.5, 2.7, 41.9, 40.8, 4.2),
        "aug-DWA-4": (2.6, 2.5, 1.4, 39.0, 38.6, 1.8),
    },
    "maze": {
        "baseline-1": (18.3, 11.5, 19.3, 142.1, 132.9, 23.8),
        "baseline-2": (7.3, 8.0, 3.7, 128.1, 128.2, 3.2),
        "aug-DWA-1": (3.3, 3.0, 1.0, 123.3, 122.8, 2.1),
        "aug-DWA-2": (2.3, 2.5, 1.2, 124.1, 123.1, 3.7),
        "aug-DWA-3": (4.2, 4.0, 1.9, 125.6, 125.8, 2.9),
        "aug-DWA-4": (2.6, 2.5, 1.7, 123.1, 122.7, 2.1),
    },
}

ROBOT_TABLE_III: dict[str, dict[str, Row]] = {
    "figure-8": {
        "baseline-1": (18.6, 15.5, 14.2, 166.3, 172.0, 85.6),
        "baseline-2": (4.8, 5.0, 3.3, 76.9, 76.7, 24.4),
        "aug-DWA-1": (1.4, 1.0, 2.2, 46.4, 40.3, 13.5),
        "aug-DWA-2": (2.0, 2.0, 1.8, 50.1, 48.8, 10.2),
        "aug-DWA-3": (2.2, 1.5, 2.5, 52.8, 47.3, 18.3),
        "aug-DWA-4": (1.5, 1.0, 1.6, 48.4, 49.3, 12.6),
    },
    "figure-x": {
        "baseline-1": (38.4, 36.0, 13.7, 319.6, 327.2, 81.5),
        "baseline-2": (8.4, 9.0, 3.2, 153.9, 164.2, 52.2),
        "aug-DWA-1": (6.8, 7.0, 1.6, 87.3, 88.3, 6.7),
        "aug-DWA-2": (4.3, 4.0, 2.5, 72.4, 70.2, 10.1),
        "aug-DWA-3": (8.4, 6.5, 4.2, 97.2, 100.9, 21.8),
        "aug-DWA-4": (5.6, 5.5, 2.4, 90.8, 88.1, 15.2),
    },
    "rectangle": {
        "baseline-1": (16.2, 12.0, 13.9, 135.4, 125.1, 69.1),
        "baseline-2": (2.2, 2.0, 0.92, 53.9, 53.6, 9.0),
        "aug-DWA-1": (1.7, 1.5, 1.2, 48.1, 48.1, 7.7),
        "aug-DWA-2": (1.8, 2.0, 1.3, 50.5, 51.3, 6.9),
        "aug-DWA-3": (1.7, 1.0, 1.4, 47.6, 44.5, 8.9),
        "aug-DWA-4": (2.0, 2.0, 1.1, 53.7, 52.5, 9.1),
    },
    "maze": {
        "baseline-1": (35.3, 16.0, 41.5, 337.0, 204.2, 265.1),
        "baseline-2": (8.8, 10.0, 2.8, 215.2, 194.8, 61.4),
        "aug-DWA-1": (3.7, 3.0, 1.6, 149.3, 147.1, 9.9),
        "aug-DWA-2": (2.2, 2.0, 1.0, 137.5, 137.8, 3.7),
        "aug-DWA-3": (4.1, 3.0, 2.8, 149.0, 144.8, 14.0),
        "aug-DWA-4": (2.5, 2.0, 2.0, 141.5, 139.4, 8.1),
    },
}


def paper_row(scenario: str, config: str, table: str = "sim") -> Row | None:
    """Return the paper's row for a scenario and configuration, or None when it has none."""
    source = SIM_TABLE_II if table == "sim" else ROBOT_TABLE_III
    return source.get(scenario, {}).get(config)
