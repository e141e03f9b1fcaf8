"""Bad input gets a clear error that names the place: no traceback, no crash."""

from __future__ import annotations

import gzip
import subprocess
import sys
from pathlib import Path

import pytest

from fleetslam.datasets import write_room_log as write_log


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fleetslam", *args], capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def good_lines(tmp_path_factory) -> list:
    path = tmp_path_factory.mktemp("good") / "room.clf"
    write_log(path, n=30)
    return path.read_text().splitlines()


def first_flaser(lines: list) -> int:
    return next(i for i, l in enumerate(lines) if l.startswith("FLASER"))


def check_error(tmp_path: Path, lines: list, *expected: str) -> str:
    log = tmp_path / "bad.clf"
    log.write_text("\n".join(lines) + "\n")
    r = run_cli("map", str(log), "-o", str(tmp_path / "out"), "-q")
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and "panicked" not in r.stderr, r.stderr
    for e in expected:
        assert e in r.stderr, (e, r.stderr)
    return r.stderr


def test_truncated_line(tmp_path, good_lines):
    lines = list(good_lines)
    i = first_flaser(lines)
    lines[i] = " ".join(lines[i].split()[:100])
    check_error(tmp_path, lines, "bad.clf", f":{i + 1}:", "FLASER")


def test_field_that_is_not_a_number(tmp_path, good_lines):
    lines = list(good_lines)
    i = first_flaser(lines)
    parts = lines[i].split()
    parts[20] = "1.2x"
    lines[i] = " ".join(parts)
    err = check_error(tmp_path, lines, "bad.clf", f":{i + 1}:", "1.2x")
    assert "range" in err


def test_beam_count_that_does_not_match(tmp_path, good_lines):
    lines = list(good_lines)
    i = first_flaser(lines)
    parts = lines[i].split()
    parts[1] = "200"
    lines[i] = " ".join(parts)
    check_error(tmp_path, lines, "bad.clf", f":{i + 1}:")


def test_empty_file(tmp_path):
    check_error(tmp_path, [""], "bad.clf", "no laser scans")


def test_missing_file(tmp_path):
    r = run_cli("map", str(tmp_path / "nowhere.clf"), "-o", str(tmp_path / "out"), "-q")
    assert r.returncode == 2 and "nowhere.clf" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_truncated_gzip(tmp_path, good_lines):
    data = gzip.compress(("\n".join(good_lines) + "\n").encode())
    log = tmp_path / "cut.clf.gz"
    log.write_bytes(data[: len(data) // 2])
    r = run_cli("map", str(log), "-o", str(tmp_path / "out"), "-q")
    assert r.returncode == 2 and "cut.clf.gz" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_bad_config(tmp_path, good_lines):
    log = tmp_path / "ok.clf"
    log.write_text("\n".join(good_lines) + "\n")
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[filter]\nparticles = 10\n\n[grid]\nresolution_m = \"fine\"\n")
    r = run_cli("map", str(log), "-o", str(tmp_path / "out"), "--config", str(cfg), "-q")
    assert r.returncode == 2 and "bad.toml" in r.stderr and "line 5" in r.stderr and "Traceback" not in r.stderr, r.stderr
    cfg.write_text("[sensor]\nhit_sigma_m = -1\n")
    r = run_cli("map", str(log), "-o", str(tmp_path / "out"), "--config", str(cfg), "-q")
    assert r.returncode == 2 and "[sensor] hit_sigma_m" in r.stderr, r.stderr
    r = run_cli("map", str(log), "-o", str(tmp_path / "out"), "--config", str(tmp_path / "none.toml"), "-q")
    assert r.returncode == 2 and "none.toml" in r.stderr, r.stderr


def test_bad_trajectory_for_eval(tmp_path):
    traj = tmp_path / "t.tum"
    traj.write_text("1.0 0 0 0 0 0 0 1\n2.0 0 zero 0 0 0 0 1\n")
    rel = tmp_path / "r.rel"
    rel.write_text("1.0 2.0 0 0 0 0 0 0\n")
    r = run_cli("eval", "relations", str(traj), str(rel))
    assert r.returncode == 2 and "t.tum:2" in r.stderr and "Traceback" not in r.stderr, r.stderr
