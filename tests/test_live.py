"""The live view (--rerun, --rerun-save): a recorded .rrd holds the entities, and
without rerun-sdk the options say what to install."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from test_team_cli import run_cli, write_team

pytestmark = pytest.mark.slow

HINT = 'pip install "fleetslam[viz]"'


def _rerun_cli() -> str:
    exe = Path(sys.executable).parent / "rerun"
    return os.fspath(exe) if exe.exists() else (shutil.which("rerun") or "rerun")


def entities(rrd: Path) -> str:
    """`rerun rrd print -vv` of a recording: its entity paths and timelines among the rest."""
    r = subprocess.run([_rerun_cli(), "rrd", "print", "-vv", os.fspath(rrd)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return r.stdout + r.stderr


def check_rrd(rrd: Path, *paths: str) -> None:
    data = rrd.read_bytes()
    assert data[:4] == b"RRF2" and len(data) > 10_000, (data[:8], len(data))
    printed = entities(rrd)
    for p in paths:
        assert p in printed, p


def test_team_and_map_record_an_rrd_with_the_entities(tmp_path: Path) -> None:
    pytest.importorskip("rerun", reason='rerun-sdk is not installed (pip install "fleetslam[viz]")')
    team = write_team(tmp_path / "team")
    rrd = tmp_path / "team.rrd"
    r = run_cli("team", str(team), "-o", str(tmp_path / "t"), "--particles", "10", "--rerun-save", str(rrd), "-q")
    assert r.returncode == 0, r.stderr
    check_rrd(rrd, "/map", "/robots/a/causal", "/robots/a/causal/particles", "/robots/b/causal", "/robots/b/acausal",
              "/robots/b/acausal/particles", "/encounters", "/encounters/points", "data_time")
    rrd = tmp_path / "map.rrd"
    r = run_cli("map", "-o", str(tmp_path / "m"), "--rerun-save", str(rrd), "-q")
    assert r.returncode == 0, r.stderr
    check_rrd(rrd, "/map", "/robots/example/causal", "/robots/example/causal/particles")


def test_the_demo_records_an_rrd(tmp_path: Path) -> None:
    pytest.importorskip("rerun", reason='rerun-sdk is not installed (pip install "fleetslam[viz]")')
    rrd = tmp_path / "demo.rrd"
    # About a minute, like tests/test_demo.py (measured: a 3.4 MB recording).
    r = run_cli("demo", "-o", str(tmp_path / "demo"), "--rerun-save", str(rrd), "-q")
    assert r.returncode == 0, r.stderr
    check_rrd(rrd, "/map", "/robots/robot0/causal", "/robots/robot3/acausal", "/encounters/points")


@pytest.mark.parametrize("command", ["map", "team", "demo"])
def test_without_rerun_the_options_say_what_to_install(command: str, tmp_path: Path) -> None:
    team = write_team(tmp_path / "team")
    args = {"map": ["map"], "team": ["team", str(team)], "demo": ["demo"]}[command]
    # sys.modules["rerun"] = None makes `import rerun` fail as if it were not installed.
    code = "import sys; sys.modules['rerun'] = None; from fleetslam.cli import main; sys.exit(main(sys.argv[1:]))"
    for flag in (["--rerun"], ["--rerun-save", str(tmp_path / "x.rrd")]):
        r = subprocess.run([sys.executable, "-c", code, *args, "-o", str(tmp_path / "out"), *flag, "-q"],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2, r.stderr
        assert HINT in r.stderr and "--rerun needs the viz extra" in r.stderr and "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
