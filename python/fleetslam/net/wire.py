"""What goes over the wire, and the checks a payload passes before anything uses it.

Every key expression starts with ``fleetslam/<team>/``, and every payload names its
team too, so a node never mixes teams even on a shared Zenoh network:

| key expression | what |
|---|---|
| ``fleetslam/<team>/records/<robot>`` | a robot's records: ``{"v", "team", "robot", "seq", "lines", "sent"}``, ``lines`` its CARMEN lines ``seq``, ``seq + 1``, ...; or its end: ``{"v", "team", "robot", "end"}`` (it has ``end`` records in all) |
| ``fleetslam/<team>/log/<robot>`` | queryable on every node: ``?from=A;to=B`` answers the records it holds of that robot, as a records payload (plus ``end`` when known) |
| ``fleetslam/<team>/spec/<node>`` | queryable: the team's robots and team.toml |
| ``fleetslam/<team>/map/<node>`` | the node's current map (published every period, and a queryable for the latest) |
| ``fleetslam/<team>/state/<node>`` | each joined robot's pose and the encounters so far |
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from typing import List, Optional

from fleetslam import _native

PROTOCOL = 1
#: A team or robot name: what fits in one key-expression chunk and a file name.
NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$")
#: Largest payload accepted (a laser line is a few kB; replies carry many lines).
MAX_PAYLOAD_BYTES = 16 << 20
#: Most lines in one payload.
MAX_LINES = 5000
#: The message types a node takes into its logs (what the team filter reads).
UNDERSTOOD = ("ODOM", "FLASER", "RLASER", "ROBOTLASER1", "ROBOTLASER2", "ROBOTLASER3", "ROBOTLASER4", "RAWLASER1",
              "RAWLASER2", "RAWLASER3", "RAWLASER4", "PARAM", "ROBOTSEEN")


def key(team: str, kind: str, name: str = "*") -> str:
    return f"fleetslam/{team}/{kind}/{name}"


class Refused(ValueError):
    """A payload that is not taken; `reason` is the counter it goes to."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


@dataclass
class Records:
    team: str
    robot: str
    #: Sequence number of lines[0]; empty lines with `end` only for an end marker.
    seq: int
    lines: List[str]
    #: The robot's record count, when its data has ended.
    end: Optional[int] = None
    #: Wall-clock time of publishing (seconds since the epoch), for latency.
    sent: Optional[float] = None


def encode_records(r: Records) -> bytes:
    d = {"v": PROTOCOL, "team": r.team, "robot": r.robot, "seq": r.seq, "lines": r.lines}
    if r.end is not None:
        d["end"] = r.end
    if r.sent is not None:
        d["sent"] = r.sent
    return json.dumps(d, separators=(",", ":")).encode("utf-8")


def encode_end(team: str, robot: str, end: int) -> bytes:
    return encode_records(Records(team, robot, end, [], end=end))


def line_stamp(line: str) -> Optional[float]:
    """A CARMEN line's ipc_timestamp (the third field from the end), if it has one."""
    parts = line.rsplit(None, 3)
    if len(parts) < 4:
        return None
    try:
        v = float(parts[-3])
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def check_line(line: str, source: str, number: int = 1) -> None:
    """Raises Refused('malformed') unless `line` is one whole CARMEN record that the
    log reader takes (so a node's logs always read back with `fleetslam team`);
    messages name `source`:`number`."""
    where = f"{source}:{number}"
    if not line or "\n" in line or "\r" in line or line.lstrip().startswith("#"):
        raise Refused("malformed", f"{where}: not one CARMEN line")
    kind = line.split(None, 1)[0]
    if kind not in UNDERSTOOD:
        raise Refused("malformed", f"{where}: message type {kind[:40]!r} is not one a node logs")
    if line_stamp(line) is None:
        raise Refused("malformed", f"{where}: {kind} has no ipc_timestamp")
    try:
        _native.parse_carmen_piece(line + "\n", source, number)
    except _native.LogFormatError as e:
        raise Refused("malformed", str(e)) from None


def laser_of(line: str) -> int:
    """The laser a line's scan is from (1 front, 2 rear, ...), 0 for other records."""
    kind = line[:12].split(None, 1)[0] if line else ""
    if kind in ("FLASER", "ROBOTLASER1", "RAWLASER1"):
        return 1
    if kind in ("RLASER", "ROBOTLASER2", "RAWLASER2"):
        return 2
    if kind in ("ROBOTLASER3", "ROBOTLASER4", "RAWLASER3", "RAWLASER4"):
        return int(kind[-1])
    return 0


def decode_records(payload: bytes, team: str, robots, key_robot: Optional[str] = None) -> Records:
    """The records in a payload, checked: JSON of the right shape, this team, a robot of
    the team (the one the key names, if given), and every line a CARMEN record.
    Raises Refused with reason 'foreign_team', 'unknown_robot' or 'malformed'."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise Refused("malformed", f"payload of {len(payload)} bytes (most {MAX_PAYLOAD_BYTES})")
    try:
        d = json.loads(payload.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):
        raise Refused("malformed", "payload is not JSON") from None
    if not isinstance(d, dict) or d.get("v") != PROTOCOL:
        raise Refused("malformed", f"not a records payload of protocol {PROTOCOL}")
    if d.get("team") != team:
        raise Refused("foreign_team", f"payload of team {str(d.get('team'))[:64]!r}, this node is on team {team!r}")
    robot = d.get("robot")
    if not isinstance(robot, str) or robot not in robots or (key_robot is not None and robot != key_robot):
        raise Refused("unknown_robot", f"robot {str(robot)[:64]!r} is not one of the team's ({', '.join(robots)})"
                      + (f" or not the key's {key_robot!r}" if key_robot else ""))
    seq, lines, end, sent = d.get("seq"), d.get("lines"), d.get("end"), d.get("sent")

    def count(v) -> bool:
        return isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 2**53

    if not count(seq) or not isinstance(lines, list) or len(lines) > MAX_LINES:
        raise Refused("malformed", "seq must be a count and lines a list")
    if end is not None and (not count(end) or end < seq + len(lines)):
        raise Refused("malformed", "end must be a count at or after the lines")
    if sent is not None and not (isinstance(sent, (int, float)) and math.isfinite(sent)):
        raise Refused("malformed", "sent must be a number")
    unknown = set(d) - {"v", "team", "robot", "seq", "lines", "end", "sent"}
    if unknown:
        raise Refused("malformed", f"unknown field {sorted(unknown)[0][:40]!r}")
    for i, line in enumerate(lines):
        if not isinstance(line, str):
            raise Refused("malformed", f"{robot} record {seq + i}: not a string")
        check_line(line, f"{robot} record", seq + i)
    return Records(team, robot, seq, lines, end=end, sent=float(sent) if sent is not None else None)


def check_name(name: str, what: str) -> Optional[str]:
    """What is wrong with a team or robot name, if anything."""
    if not NAME_RE.match(name or ""):
        return f"{what} {name!r} must be 1-64 letters, digits, '_', '-' or '.', not starting with '-' or '.'"
    return None
