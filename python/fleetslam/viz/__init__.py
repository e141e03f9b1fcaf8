"""Figures: maps with paths, in one consistent look."""

from .drift import plot_drift
from .maps import MapPath, plot_map
from .team import plot_encounter_diagram, plot_map_vs_truth, plot_robot_maps, plot_team_map, robot_colors

__all__ = [
    "MapPath",
    "plot_map",
    "plot_drift",
    "plot_team_map",
    "plot_map_vs_truth",
    "plot_robot_maps",
    "plot_encounter_diagram",
    "robot_colors",
]
