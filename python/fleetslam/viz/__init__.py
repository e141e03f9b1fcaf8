"""Figures: maps with paths, in one consistent look."""

from .maps import MapPath, plot_map

__all__ = ["MapPath", "plot_map"]
