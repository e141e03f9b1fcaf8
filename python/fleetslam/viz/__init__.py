"""Figures: maps with paths, in one consistent look."""

from .drift import plot_drift
from .maps import MapPath, plot_map

__all__ = ["MapPath", "plot_map", "plot_drift"]
