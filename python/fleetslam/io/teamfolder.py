"""The file layout of a team dataset folder: one CARMEN log per robot,
``<robot>.clf`` or ``<robot>.clf.gz``, the robot's name being the file stem (and an
optional ``team.toml``, read by :func:`fleetslam.team.load_team`)."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional, Tuple

from fleetslam.io.errors import FormatError, PathLike

LOG_SUFFIXES = (".clf.gz", ".clf")


def robot_name(path: Path) -> Optional[str]:
    """The robot a log belongs to (its file stem), or None if it is not a team log."""
    for suffix in LOG_SUFFIXES:
        if path.name.endswith(suffix) and len(path.name) > len(suffix):
            return path.name[: -len(suffix)]
    return None


def team_logs(folder: PathLike) -> List[Tuple[str, Path]]:
    """(robot name, log path) of every robot log in a team folder, sorted by name;
    FormatError naming the folder when it is none, has no logs, or two for a robot."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FormatError(folder, "not a folder (a team dataset is a folder of <robot>.clf logs)")
    logs = sorted((name, p) for p in folder.iterdir() if p.is_file() and (name := robot_name(p)) is not None)
    names = [n for n, _ in logs]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise FormatError(folder, f"robot {repeated[0]!r} has both a .clf and a .clf.gz log; keep one")
    if not logs:
        raise FormatError(folder, "no robot logs found (expected <robot>.clf or <robot>.clf.gz files)")
    return logs
