"""A robot's log in a node's data folder: ``DIR/<robot>.clf``, the robot's records in
sequence order with no gaps (record ``seq`` is line ``seq + 1``), so the folder is a
team dataset that ``fleetslam team DIR`` reads.

Appends are buffered and written and fsynced in batches (`sync`). A node killed in the
middle of a write leaves a torn last line (no newline): opening the log drops it.
When the robot's data has ended, the log's last line is the comment
``# fleetslam end N`` (N records in all); the CARMEN reader skips comments.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path
from typing import Dict, List, Optional, Tuple

from fleetslam.net.wire import line_stamp

END_PREFIX = "# fleetslam end "


class RobotLog:
    def __init__(self, path: Path, robot: str):
        self.path = Path(path)
        self.robot = robot
        self.lines: List[str] = []
        #: Each line's ipc_timestamp (the previous line's if it has none).
        self.stamps: List[float] = []
        self.end: Optional[int] = None
        self.end_written = False
        #: Records that came ahead of a gap: seq -> line.
        self.ahead: Dict[int, str] = {}
        self.torn_bytes_dropped = 0
        self._buffer: List[str] = []
        self._lock = threading.Lock()
        self._open()

    def _open(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists():
            data = self.path.read_bytes()
            keep = data.rfind(b"\n") + 1
            if keep < len(data):
                # A write cut short by a crash: the tail after the last newline.
                self.torn_bytes_dropped = len(data) - keep
                with open(self.path, "r+b") as f:
                    f.truncate(keep)
                    os.fsync(f.fileno())
                data = data[:keep]
            for raw in data.decode("utf-8", errors="replace").splitlines():
                if raw.startswith(END_PREFIX):
                    try:
                        self.end = int(raw[len(END_PREFIX):])
                        self.end_written = True
                    except ValueError:
                        pass
                elif raw and not raw.startswith("#"):
                    self._take(raw)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)

    def _take(self, line: str) -> None:
        self.lines.append(line)
        stamp = line_stamp(line)
        self.stamps.append(stamp if stamp is not None else (self.stamps[-1] if self.stamps else float("-inf")))

    def __len__(self) -> int:
        return len(self.lines)

    @property
    def complete(self) -> bool:
        return self.end is not None and len(self.lines) >= self.end

    def add(self, seq: int, lines: List[str]) -> Tuple[int, int]:
        """Records seq, seq + 1, ...: those next in order are appended (with any held
        ahead that they reach), later ones are held until the gap is filled, earlier
        ones are duplicates. Returns (appended, duplicates)."""
        appended = duplicates = 0
        with self._lock:
            for i, line in enumerate(lines):
                s = seq + i
                if s < len(self.lines) or s in self.ahead or (self.end is not None and s >= self.end):
                    duplicates += 1
                elif s == len(self.lines):
                    self._append(line)
                    appended += 1
                    while len(self.lines) in self.ahead:
                        self._append(self.ahead.pop(len(self.lines)))
                        appended += 1
                else:
                    self.ahead[s] = line
            self._maybe_end()
        return appended, duplicates

    def set_end(self, end: int) -> None:
        with self._lock:
            if self.end is None and end >= len(self.lines):
                self.end = end
                self.ahead = {s: v for s, v in self.ahead.items() if s < end}
                self._maybe_end()

    def _append(self, line: str) -> None:
        self._take(line)
        self._buffer.append(line + "\n")

    def _maybe_end(self) -> None:
        if self.end is not None and not self.end_written and len(self.lines) == self.end:
            self._buffer.append(f"{END_PREFIX}{self.end}\n")
            self.end_written = True

    def gap(self) -> bool:
        """Whether records are known to be missing (held ahead of a gap, or fewer than
        the announced end)."""
        return bool(self.ahead) or (self.end is not None and len(self.lines) < self.end)

    def sync(self) -> int:
        """Writes the buffered lines and fsyncs; returns the lines written."""
        with self._lock:
            if not self._buffer:
                return 0
            data = "".join(self._buffer).encode("utf-8")
            n = len(self._buffer)
            self._buffer = []
        view = memoryview(data)
        while view:
            written = os.write(self._fd, view)
            view = view[written:]
        os.fsync(self._fd)
        return n

    def read(self, start: int, stop: int) -> List[str]:
        with self._lock:
            return self.lines[start:stop]

    def close(self) -> None:
        self.sync()
        os.close(self._fd)
