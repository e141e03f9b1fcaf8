"""Where a node's own records come from.

A source hands the node its robot's records as CARMEN lines, in order, as they
become due (`poll`). `ReplaySource` replays a log or a bag at a multiple of real
time; a live driver is another class with the same three members (`poll`, `ended`,
`start`), turning the robot's laser and odometry messages into the same lines (the
writers in the engine's ``io/lines.rs`` make them from a log's records).
"""

from __future__ import annotations

import gzip
import time
from pathlib import Path
from typing import Dict, List, Optional

from fleetslam import _native
from fleetslam.io import FormatError
from fleetslam.net.wire import UNDERSTOOD, Refused, check_line, line_stamp


class ReplaySource:
    """A robot's log (CARMEN .clf/.clf.gz) or bag replayed at `rate` times real time.
    A CARMEN log's lines go out as they are (comments and message types the team
    filter does not read are left out); a bag's scans, odometry and detections go
    out as ODOM, ROBOTLASER1 and ROBOTSEEN lines (each scan with its odometry as
    `scan_odometry` says, the config's `[input] scan_odometry`)."""

    def __init__(self, path: Path, robot: str, rate: float, laser_id: int = 1, scan_odometry: str = "interpolate"):
        self.path = Path(path)
        self.rate = rate
        self.skipped: Dict[str, int] = {}
        self.lines = self._read_bag(robot, laser_id, scan_odometry) if _is_bag(self.path) else self._read_carmen()
        if not self.lines:
            raise FormatError(self.path, "no records to replay")
        stamps, last = [], float("-inf")
        for line in self.lines:
            s = line_stamp(line)
            last = s if s is not None else last
            stamps.append(last)
        self.stamps = stamps
        self.next = 0
        self._wall0: Optional[float] = None
        self._stamp0 = 0.0

    def _read_carmen(self) -> List[str]:
        raw = self.path.read_bytes()
        if raw[:2] == b"\x1f\x8b":
            raw = gzip.decompress(raw)
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as e:
            raise FormatError(self.path, f"not UTF-8 text at byte {e.start}") from None
        lines = []
        for number, line in enumerate(text.splitlines(), start=1):
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            kind = line.split(None, 1)[0]
            if kind not in UNDERSTOOD:
                self.skipped[kind] = self.skipped.get(kind, 0) + 1
                continue
            try:
                check_line(line, str(self.path), number)
            except Refused as e:
                raise _native.LogFormatError(str(e)) from None
            lines.append(line)
        return lines

    def _read_bag(self, robot: str, laser_id: int, scan_odometry: str) -> List[str]:
        from fleetslam.io.bags import read_input, read_team_bag

        try:
            log = read_team_bag(self.path).get(robot)
        except FormatError:
            log = None
        if log is None:
            log = read_input(self.path)
        return log.carmen_lines(laser_id, "bag", scan_odometry)

    def start(self, first: int, now: Optional[float] = None) -> None:
        """Replay from record `first` (the records before it are in the node's log
        already), its time being now."""
        self.next = min(first, len(self.lines))
        self._wall0 = time.monotonic() if now is None else now
        self._stamp0 = self.stamps[self.next] if self.next < len(self.lines) else 0.0

    def poll(self, now: Optional[float] = None) -> List[str]:
        """The records due by `now`, from the next one on."""
        if self._wall0 is None:
            self.start(0, now)
        now = time.monotonic() if now is None else now
        due_stamp = self._stamp0 + (now - self._wall0) * self.rate
        first = self.next
        while self.next < len(self.lines) and self.stamps[self.next] <= due_stamp:
            self.next += 1
        return self.lines[first:self.next]

    @property
    def ended(self) -> bool:
        return self.next >= len(self.lines)

    def __len__(self) -> int:
        return len(self.lines)


def _is_bag(path: Path) -> bool:
    from fleetslam.io.bags import is_bag

    return is_bag(path)
