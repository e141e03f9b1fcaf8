"""fleetslam: multi-robot 2D laser SLAM with Rao-Blackwellized particle filters."""

__version__ = "0.1.0"
