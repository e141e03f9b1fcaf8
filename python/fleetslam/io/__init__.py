"""File formats: TUM trajectories and ROS map_server occupancy maps.

Every reader raises :class:`FormatError` (a ``ValueError``) for malformed
input, with a message that names the file, the line and the field, so callers
only need to catch ``FormatError`` and ``OSError``.
"""

from __future__ import annotations

from .errors import FormatError, PathLike, number_rows
from .mapfiles import GridBands, as_bands, read_map, write_map
from .tum import read_tum, write_tum

__all__ = ["FormatError", "PathLike", "number_rows", "read_tum", "write_tum", "read_map", "write_map", "GridBands", "as_bands"]
