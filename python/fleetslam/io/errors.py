"""What every reader shares: :class:`FormatError`, which names the file, the line
and the field, and a reader of whitespace-separated number tables."""

from __future__ import annotations

import os
import math
from typing import Iterator, List, Optional, Sequence, Tuple, Union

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


def number_rows(path: PathLike, fields: Sequence[str]) -> Iterator[Tuple[int, List[float]]]:
    """Yields ``(line_no, values)`` for each line of a whitespace-separated table of
    finite numbers with the given fields; ``#`` comments and blank lines are
    skipped. Raises :class:`FormatError` naming the file, line and field."""
    with open(path, "r", encoding="utf-8", errors="replace") as f:
        for line_no, line in enumerate(f, start=1):
            text = line.strip()
            if not text or text.startswith("#"):
                continue
            parts = text.split()
            if len(parts) != len(fields):
                raise FormatError(
                    path, f"expected {len(fields)} fields ({' '.join(fields)}), got {len(parts)}", line=line_no
                )
            values = []
            for name, part in zip(fields, parts):
                try:
                    value = float(part)
                except ValueError:
                    raise FormatError(path, f"not a number: {part!r}", line_no, name) from None
                if not math.isfinite(value):
                    raise FormatError(path, f"not a finite number: {part!r}", line_no, name)
                values.append(value)
            yield line_no, values
