"""`fleetslam team` on small teams written here from the built-in example room: robot
b drives the same loops as robot a, 8 s behind it, and a sees b once."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from fleetslam.datasets import write_room_log
from fleetslam.io import read_tum

SCANS = 120
LAG_S = 8.0
STEP_S = 0.2  # the example log's scan period


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fleetslam", *args], capture_output=True, text=True, timeout=300)


def relative(a, b):
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return c * dx + s * dy, -s * dx + c * dy, math.atan2(math.sin(b[2] - a[2]), math.cos(b[2] - a[2]))


def shift_log(path: Path, seconds: float) -> None:
    """Moves every stamp of a log written by write_room_log by `seconds`."""
    out = []
    for line in path.read_text().splitlines():
        f = line.split()
        if f and f[0] in ("ODOM", "FLASER"):
            f[-3] = f"{float(f[-3]) + seconds:.6f}"
            f[-1] = f"{float(f[-1]) + seconds:.6f}"
            line = " ".join(f)
        out.append(line)
    path.write_text("\n".join(out) + "\n")


def write_team(folder: Path, seen_at_scan: int = 60, observed: str = "b", lag_s: float = LAG_S) -> Path:
    """a starts at t = 1000 s; b drives a's loops `lag_s` later. a sees b once."""
    folder.mkdir(parents=True, exist_ok=True)
    truth = write_room_log(folder / "a.clf", n=SCANS, seed=1)
    write_room_log(folder / "b.clf", n=SCANS, seed=2)
    shift_log(folder / "b.clf", lag_s)
    lag = int(round(lag_s / STEP_S))
    t = 1000.0 + STEP_S * seen_at_scan
    x, y, th = relative(truth[seen_at_scan], truth[max(seen_at_scan - lag, 0)])
    with open(folder / "a.clf", "a") as f:
        f.write(f"ROBOTSEEN {observed} {x:.6f} {y:.6f} {th:.6f} {t:.6f} nohost {t:.6f}\n")
    return folder


def move_last_sighting(team: Path, dx: float, dtheta: float, then: tuple = ()) -> None:
    """Moves a's last ROBOTSEEN (write_team's) by dx along x and dtheta in heading,
    and appends the lines `then` after it."""
    lines = (team / "a.clf").read_text().splitlines()
    seen = lines[-1].split()
    assert seen[0] == "ROBOTSEEN"
    seen[2], seen[4] = f"{float(seen[2]) + dx:.6f}", f"{float(seen[4]) + dtheta:.6f}"
    (team / "a.clf").write_text("\n".join(lines[:-1] + [" ".join(seen), *then]) + "\n")


@pytest.fixture(scope="module")
def team_dir(tmp_path_factory) -> Path:
    return write_team(tmp_path_factory.mktemp("team") / "room")


def test_virtual_mode_maps_all_of_b_and_writes_every_output(team_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    r = run_cli("team", str(team_dir), "-o", str(out), "--particles", "10")
    assert r.returncode == 0, r.stderr
    for name in ("map.pgm", "map.yaml", "map.png", "encounters.csv", "encounters.png", "run.json", "config.toml",
                 "trajectories/a.tum", "trajectories/b.tum"):
        assert (out / name).stat().st_size > 0, name
    run = json.loads((out / "run.json").read_text())
    assert run["command"] == "team" and run["mode"] == "virtual" and run["origin"] == "a"
    assert list(run["peak_rss_bytes_by_phase"]) == ["read", "filter", "loop_closing", "drawing", "writing"]
    b = run["robots"]["b"]
    assert b["joined"] and b["via"] == "causal" and b["joined_by"] == "a"
    assert b["scans_in_map"] == b["scans"] == SCANS
    # The robots' front ends together: every scan of both robots went through one.
    front = run["lodometry"]
    assert front["scans"] == sum(r["scans"] for r in run["robots"].values()) and front["ms_per_scan_mean"] > 0
    # The team back end: both robots' chains, tied by the one encounter.
    loops = run["loops"]
    assert loops["encounter_edges"] == 1 and loops["rejected_encounters"] == 0 and loops["motion_edges"] > 10, loops
    stamps, _ = read_tum(out / "trajectories" / "b.tum")
    assert len(stamps) == SCANS and stamps[0] == pytest.approx(1000.0 + LAG_S)
    rows = list(csv.DictReader(open(out / "encounters.csv")))
    assert [(e["observer"], e["observed"], e["instance"], e["outcome"]) for e in rows] == [("a", "b", "causal", "joined")]
    assert 'mode = "virtual"' in (out / "config.toml").read_text()
    assert "b: joined (seen by a (causal)" in r.stderr


def test_join_mode_leaves_out_b_before_the_encounter(team_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    r = run_cli("team", str(team_dir), "-o", str(out), "--particles", "10", "--mode", "join", "-q")
    assert r.returncode == 0, r.stderr
    b = json.loads((out / "run.json").read_text())["robots"]["b"]
    # a sees b at a's scan 60, which is b's scan 60 - 40 = 20.
    assert b["joined"] and abs((SCANS - b["scans_in_map"]) - 20) <= 1, b


def test_known_mode_needs_initial_poses(team_dir: Path, tmp_path: Path) -> None:
    r = run_cli("team", str(team_dir), "-o", str(tmp_path / "out"), "--mode", "known", "-q")
    assert r.returncode == 2
    assert "initial_poses" in r.stderr and "Traceback" not in r.stderr


def test_same_seed_same_output(team_dir: Path, tmp_path: Path) -> None:
    outs = []
    for k in range(2):
        out = tmp_path / f"out{k}"
        assert run_cli("team", str(team_dir), "-o", str(out), "--particles", "8", "--seed", "5", "-q").returncode == 0
        outs.append((out / "trajectories" / "b.tum").read_bytes() + (out / "map.pgm").read_bytes())
    assert outs[0] == outs[1]


def check_bad(args, *expected: str) -> str:
    r = run_cli(*args)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and "panicked" not in r.stderr, r.stderr
    for e in expected:
        assert e in r.stderr, (e, r.stderr)
    return r.stderr


def test_bad_team_folders_get_clear_messages(team_dir: Path, tmp_path: Path) -> None:
    out = str(tmp_path / "out")
    check_bad(("team", str(tmp_path / "missing"), "-o", out, "-q"), "missing", "not a folder")
    (tmp_path / "empty").mkdir()
    check_bad(("team", str(tmp_path / "empty"), "-o", out, "-q"), "no robot logs")
    check_bad(("team", str(team_dir), "-o", out, "--origin", "zed", "-q"), "zed", "robots: a, b")

    bad = write_team(tmp_path / "badtoml")
    (bad / "team.toml").write_text('robot_radius_m = "wide"\n')
    check_bad(("team", str(bad), "-o", out, "-q"), "team.toml", "robot_radius_m")
    (bad / "team.toml").write_text("[initial_poses]\na = [1.0, 2.0]\n")
    check_bad(("team", str(bad), "-o", out, "-q"), "team.toml", "initial_poses.a")
    (bad / "team.toml").write_text("origin = \n")
    check_bad(("team", str(bad), "-o", out, "-q"), "team.toml", "not valid TOML")
    (bad / "team.toml").write_text("teammates_in_scans = 1\n")
    check_bad(("team", str(bad), "-o", out, "-q"), "team.toml", "teammates_in_scans", "true or false")


def test_odd_but_valid_teams_run_with_a_message(tmp_path: Path) -> None:
    # The two robots share a room: without this, b joins where its scans fit a's map.
    no_overlap = tmp_path / "no-overlap.toml"
    no_overlap.write_text("[team]\njoin_by_overlap = false\n")
    # A detection naming a robot that is not in the team.
    unknown = write_team(tmp_path / "unknown", observed="zed")
    r = run_cli("team", str(unknown), "-o", str(tmp_path / "o1"), "--particles", "5", "--config", str(no_overlap))
    assert r.returncode == 0, r.stderr
    assert "zed" in r.stderr and "not a robot of the team" in r.stderr
    assert "b: never joined" in r.stderr
    run = json.loads((tmp_path / "o1" / "run.json").read_text())
    assert not run["robots"]["b"]["joined"] and not (tmp_path / "o1" / "trajectories" / "b.tum").exists()
    assert any("zed" in w for w in run["warnings"])

    # Many bad lines: a few are printed, all are in run.json.
    many = write_team(tmp_path / "many", observed="zed")
    with open(many / "a.clf", "a") as f:
        for k in range(7):
            f.write(f"ROBOTSEEN ghost{k} 1.0 0.0 0.0 {1001.0 + k:.6f} nohost {1001.0 + k:.6f}\n")
    r = run_cli("team", str(many), "-o", str(tmp_path / "o5"), "--particles", "5")
    assert r.returncode == 0, r.stderr
    assert r.stderr.count("warning:") == 5 and "... and 3 more warnings (all in run.json)" in r.stderr, r.stderr
    assert len(json.loads((tmp_path / "o5" / "run.json").read_text())["warnings"]) == 8

    # One log: single-robot mapping, said so.
    single = tmp_path / "single"
    single.mkdir()
    write_room_log(single / "solo.clf", n=40)
    r = run_cli("team", str(single), "-o", str(tmp_path / "o2"), "--particles", "5")
    assert r.returncode == 0 and "a team of one robot" in r.stderr, r.stderr

    # Logs with no overlap in time (b starts after a ends): the encounter finds no
    # scan of b near it and b never joins.
    apart = write_team(tmp_path / "apart", lag_s=1000.0, seen_at_scan=60)
    r = run_cli("team", str(apart), "-o", str(tmp_path / "o3"), "--particles", "5", "--config", str(no_overlap))
    assert r.returncode == 0, r.stderr
    assert "b has no scan within" in r.stderr and "b: never joined" in r.stderr

    # An encounter at the very first scan joins.
    first = write_team(tmp_path / "first", seen_at_scan=0, lag_s=0.0)
    r = run_cli("team", str(first), "-o", str(tmp_path / "o4"), "--particles", "5", "-q")
    assert r.returncode == 0, r.stderr
    b = json.loads((tmp_path / "o4" / "run.json").read_text())["robots"]["b"]
    assert b["joined"] and b["scans_in_map"] == SCANS


def test_a_join_by_encounter_is_checked_against_the_map(tmp_path: Path) -> None:
    # b's scans at its join are matched against a's map once: where the encounter is
    # right they fit there; where the detection is 1.5 m and 0.5 rad off, the match
    # says so in a warning and run.json, and b stays where the encounter put it.
    good = write_team(tmp_path / "good")
    bad = write_team(tmp_path / "bad")
    move_last_sighting(bad, 1.5, 0.5)
    checks = {}
    for team in (good, bad):
        out = tmp_path / f"{team.name}-out"
        r = run_cli("team", str(team), "-o", str(out), "--particles", "10", "-q")
        assert r.returncode == 0, r.stderr
        run = json.loads((out / "run.json").read_text())
        b = run["robots"]["b"]
        assert b["joined_how"] == "encounter" and b["joined_by"] == "a", b
        checks[team.name] = (b["overlap"]["check_of_encounter_join"], run["warnings"])
    check, warnings = checks["good"]
    assert check["agrees"] and check["offset_m"] < 0.1 and not warnings, checks["good"]
    check, warnings = checks["bad"]
    assert not check["agrees"] and 1.2 < check["offset_m"] < 1.8 and 0.4 < check["offset_rad"] < 0.6, check
    assert any("b: joined at an encounter" in w and "reported, not applied" in w for w in warnings), warnings


def test_encounters_that_contradict_the_map_are_warned_of(tmp_path: Path) -> None:
    # b joins at a's first sighting and a sees it again every 4 scans after. Where the
    # join is right, every encounter agrees with the map. Where the first detection is
    # 3 m and 1.5 rad off, b is mapped there, the back end all but ignores the later
    # (right) encounters, and the run says that a robot may be in the wrong place.
    truth = write_room_log(tmp_path / "truth.clf", n=SCANS, seed=1)
    lag = int(round(LAG_S / STEP_S))
    runs = {}
    for name, off in (("good", (0.0, 0.0)), ("bad", (3.0, 1.5))):
        team = write_team(tmp_path / name)
        later = []
        for k in range(64, SCANS, 4):
            t = 1000.0 + STEP_S * k
            x, y, th = relative(truth[k], truth[k - lag])
            later.append(f"ROBOTSEEN b {x:.6f} {y:.6f} {th:.6f} {t:.6f} nohost {t:.6f}")
        move_last_sighting(team, *off, then=later)
        out = tmp_path / f"{name}-out"
        r = run_cli("team", str(team), "-o", str(out), "--particles", "10", "-q")
        assert r.returncode == 0, r.stderr
        runs[name] = json.loads((out / "run.json").read_text())
    contradicted = [w for run in runs.values() for w in run["warnings"] if "may have joined in the wrong place" in w]
    good, bad = runs["good"]["loops"], runs["bad"]["loops"]
    assert good["encounter_edges"] == bad["encounter_edges"] == 15, (good, bad)
    assert good["rejected_encounters"] == 0 and bad["rejected_encounters"] >= 10, (good, bad)
    assert len(contradicted) == 1 and contradicted[0].startswith(f"{bad['rejected_encounters']} of 15 encounters"), contradicted
    assert not any("wrong place" in w for w in runs["good"]["warnings"]), runs["good"]["warnings"]


def test_a_robot_does_not_join_where_a_robot_in_the_map_sees_through_it(tmp_path: Path) -> None:
    # Without a's sighting, b joins where its scans fit a's map: b drives a's loops
    # 8 s later, in a's view, but these logs are of one robot each, so a's beams pass
    # where b stands. Declared as robots that show in each other's scans, the team
    # refuses those matches and b never joins; undeclared (the default), it joins.
    runs = {}
    for flag in ("false", "true", None):
        team = write_team(tmp_path / str(flag))
        lines = [line for line in (team / "a.clf").read_text().splitlines() if not line.startswith("ROBOTSEEN")]
        (team / "a.clf").write_text("\n".join(lines) + "\n")
        (team / "team.toml").write_text('origin = "a"\n' + (f"teammates_in_scans = {flag}\n" if flag else ""))
        out = tmp_path / f"{flag}-out"
        r = run_cli("team", str(team), "-o", str(out), "--particles", "10", "-q")
        assert r.returncode == 0, r.stderr
        runs[flag] = json.loads((out / "run.json").read_text())
    for flag in ("false", None):
        b = runs[flag]["robots"]["b"]
        assert b["joined_how"] == "overlap" and b["overlap"]["seen_through"] == 0, (flag, b)
        assert runs[flag]["team"]["teammates_in_scans"] is False
    b = runs["true"]["robots"]["b"]
    assert not b["joined"] and b["overlap"]["seen_through"] >= 3 and b["overlap"]["tries"] > 3, b
    assert runs["true"]["team"]["teammates_in_scans"] is True


def test_a_team_defaults_to_the_team_particle_count_and_a_team_of_one_to_one_robots(team_dir: Path, tmp_path: Path) -> None:
    """A team's filter holds every robot's pose, so a team of two or more gets
    TEAM_PARTICLES unless the config file or --particles says otherwise; a team of one
    is one robot and keeps `fleetslam map`'s count, as do the maps of each robot alone."""
    from fleetslam.config import TEAM_PARTICLES, default_config_toml, parse_toml

    one_robot = parse_toml(default_config_toml())["filter"]["particles"]

    def particles(out: Path) -> int:
        return json.loads((out / "run.json").read_text())["config"]["filter"]["particles"]

    assert run_cli("team", str(team_dir), "-o", str(tmp_path / "t"), "--robot-maps", "-q").returncode == 0
    assert particles(tmp_path / "t") == TEAM_PARTICLES != one_robot
    # Each robot mapped alone takes one robot's count, and says so beside its maps.
    assert parse_toml((tmp_path / "t" / "robot_maps" / "config.toml").read_text())["filter"]["particles"] == one_robot
    cfg = tmp_path / "c.toml"
    cfg.write_text("[filter]\nparticles = 7\n")
    assert run_cli("team", str(team_dir), "-o", str(tmp_path / "f"), "--config", str(cfg), "-q").returncode == 0
    assert particles(tmp_path / "f") == 7
    single = tmp_path / "single"
    single.mkdir()
    write_room_log(single / "only.clf", n=40, seed=1)
    assert run_cli("team", str(single), "-o", str(tmp_path / "o"), "-q").returncode == 0
    assert particles(tmp_path / "o") == one_robot
