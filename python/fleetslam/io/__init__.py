"""File formats: TUM trajectories and ROS map_server occupancy maps.

Every reader raises :class:`FormatError` (a ``ValueError``) for malformed
input, with a message that names the file, the line and the field, so callers
only need to catch ``FormatError`` and ``OSError``.
"""

from __future__ import annotations

import os
from typing import Optional, Union

PathLike = Union[str, "os.PathLike[str]"]


class FormatError(ValueError):
    """A file that does not follow its format.

    ``str(error)`` reads ``FILE:LINE: field NAME: what is wrong``; the parts
    are also kept as ``path``, ``line`` (1-based, or None) and ``field``
    (or None).
    """

    def __init__(
        self,
        path: PathLike,
        message: str,
        line: Optional[int] = None,
        field: Optional[str] = None,
    ) -> None:
        self.path = os.fspath(path)
        self.line = line
        self.field = field
        self.reason = message
        where = self.path if line is None else f"{self.path}:{line}"
        what = message if field is None else f"field {field}: {message}"
        super().__init__(f"{where}: {what}")

    def __reduce__(self):  # keep pickling (multiprocessing) working
        return (type(self), (self.path, self.reason, self.line, self.field))


# Imported after FormatError: the submodules import it from here.
from .mapfiles import read_map, write_map  # noqa: E402
from .tum import read_tum, write_tum  # noqa: E402

__all__ = ["FormatError", "read_tum", "write_tum", "read_map", "write_map"]
