"""Datasets: the built-in example log."""

from fleetslam.datasets.synthetic import write_room_log

__all__ = ["write_room_log"]
