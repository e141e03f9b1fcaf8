"""`fleetslam map` end to end on a small log the test writes itself."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fleetslam.cli import main
from fleetslam.config import parse_toml
from fleetslam.io import read_map, read_tum

from fleetslam.datasets import write_room_log as write_log


@pytest.fixture(scope="module")
def room_log(tmp_path_factory) -> tuple:
    path = tmp_path_factory.mktemp("log") / "room.clf"
    truth = write_log(path)
    return path, np.array(truth)


@pytest.fixture(scope="module")
def mapped(room_log, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("out")
    assert main(["map", str(room_log[0]), "-o", str(out), "--particles", "20", "--seed", "3", "-q"]) == 0
    return out


def final_error(poses: np.ndarray, truth: np.ndarray) -> float:
    # Both start at the same pose (the map frame is the first odometry pose, which is
    # the true first pose here), so compare directly.
    return float(np.hypot(*(poses[-1, :2] - truth[-1, :2])))


def test_map_writes_every_output(mapped: Path):
    for name in ["map.pgm", "map.yaml", "map.png", "trajectory.tum", "run.json", "config.toml"]:
        assert (mapped / name).stat().st_size > 0, name


def test_the_map_read_from_the_tiles_a_band_at_a_time_is_the_whole_map(room_log, mapped: Path):
    from fleetslam import _native
    from fleetslam.io import write_map
    from fleetslam.pipeline import read_input
    from fleetslam.results import log_odds_to_probability

    mapper = _native.Mapper(read_input(room_log[0]), (mapped / "config.toml").read_text())
    while not mapper.done:
        mapper.step(500)
    mapper.close_loops()
    log_odds, resolution_m, origin_xy = mapper.map_log_odds()
    grid = mapper.map_grid()
    height, width = grid.shape
    assert (height, width) == log_odds.shape and height > 10
    assert (grid.resolution_m, grid.origin_xy) == (resolution_m, origin_xy)
    bands = [grid.log_odds_rows(start, start + 7) for start in range(0, height, 7)]
    assert np.array_equal(np.concatenate(bands), log_odds)
    assert grid.log_odds_rows(height, height + 5).shape == (0, width) and grid.log_odds_rows(5, 2).shape == (0, width)
    # `fleetslam map` wrote its map.pgm band by band: the same bytes as the whole array's.
    write_map(mapped / "whole", log_odds_to_probability(log_odds), resolution_m, origin_xy)
    assert (mapped / "whole.pgm").read_bytes() == (mapped / "map.pgm").read_bytes()
    (mapped / "whole.pgm").unlink(), (mapped / "whole.yaml").unlink()


def test_trajectory_has_a_pose_for_every_scan(room_log, mapped: Path):
    stamps, poses = read_tum(mapped / "trajectory.tum")
    assert len(stamps) == len(room_log[1])
    assert np.all(np.diff(stamps) > 0)


def test_filter_beats_odometry(room_log, mapped: Path):
    from fleetslam import _native

    truth = room_log[1]
    _, poses = read_tum(mapped / "trajectory.tum")
    odom = _native.read_carmen(room_log[0]).scan_odometry(1)
    slam_err, odom_err = final_error(poses, truth), final_error(odom, truth)
    assert odom_err > 0.5, "the test log's odometry should drift"
    assert slam_err < 0.3 * odom_err, (slam_err, odom_err)


def test_map_matches_the_room(mapped: Path):
    prob, resolution_m, origin = read_map(mapped / "map.yaml")
    assert resolution_m == pytest.approx(0.05)
    # A cell on the south wall (y = 0) at x = 3 m is occupied, the room's middle free.
    def at(x, y):
        return prob[int(math.floor((y - origin[1]) / resolution_m)), int(math.floor((x - origin[0]) / resolution_m))]

    walls = [at(3.0, 0.01), at(3.0, -0.01), at(3.0, 0.03), at(3.0, -0.03)]
    assert np.nanmax(walls) == 1.0
    assert at(3.0, 4.0) == 0.0


def test_run_json_and_config_describe_the_run(mapped: Path):
    run = json.loads((mapped / "run.json").read_text())
    assert run["config"]["filter"]["particles"] == 20 and run["config"]["filter"]["seed"] == 3
    assert run["counts"]["scans_read"] == 240
    assert 0 < run["counts"]["scans_used"] <= 240
    assert run["timings"]["real_time_factor"] > 0
    assert parse_toml((mapped / "config.toml").read_text()) == run["config"]
    # The process's high-water mark at the end of each phase, in order.
    phases = run["peak_rss_bytes_by_phase"]
    assert list(phases) == ["read", "filter", "loop_closing", "drawing", "writing"]
    marks = list(phases.values()) + [run["peak_rss_bytes"]]
    assert marks[0] > 0 and marks == sorted(marks)


def test_same_seed_same_output_other_seed_other_output(room_log, mapped: Path, tmp_path: Path):
    assert main(["map", str(room_log[0]), "-o", str(tmp_path / "a"), "--particles", "20", "--seed", "3", "-q"]) == 0
    assert (tmp_path / "a" / "trajectory.tum").read_bytes() == (mapped / "trajectory.tum").read_bytes()
    assert (tmp_path / "a" / "map.pgm").read_bytes() == (mapped / "map.pgm").read_bytes()
    assert main(["map", str(room_log[0]), "-o", str(tmp_path / "b"), "--particles", "20", "--seed", "4", "-q"]) == 0
    assert (tmp_path / "b" / "trajectory.tum").read_bytes() != (mapped / "trajectory.tum").read_bytes()


def test_serial_run_equals_parallel_run(room_log, mapped: Path, tmp_path: Path):
    cfg = tmp_path / "serial.toml"
    cfg.write_text("[filter]\nparallel = false\n")
    out = tmp_path / "serial"
    assert main(["map", str(room_log[0]), "-o", str(out), "--particles", "20", "--seed", "3", "--config", str(cfg), "-q"]) == 0
    assert (out / "trajectory.tum").read_bytes() == (mapped / "trajectory.tum").read_bytes()


def test_config_file_is_used_and_written(room_log, tmp_path: Path):
    cfg = tmp_path / "my.toml"
    cfg.write_text("[grid]\nresolution_m = 0.1\n[filter]\nparticles = 5\n")
    out = tmp_path / "out"
    # --particles wins over the file.
    assert main(["map", str(room_log[0]), "-o", str(out), "--config", str(cfg), "--particles", "7", "-q"]) == 0
    used = parse_toml((out / "config.toml").read_text())
    assert used["grid"]["resolution_m"] == 0.1 and used["filter"]["particles"] == 7
    _, res, _ = read_map(out / "map.yaml")
    assert res == pytest.approx(0.1)


def test_config_command_prints_the_defaults():
    from fleetslam import _native
    from fleetslam.config import default_config_toml

    out = subprocess.run([sys.executable, "-m", "fleetslam", "config"], capture_output=True, text=True, check=True).stdout
    # Every default but the particles, whose default depends on the command: a copy
    # of this file leaves each command its own.
    assert _native.resolve_config(out, "printed") == default_config_toml()
    cfg = parse_toml(out)
    assert {"filter", "motion", "sensor", "grid", "decimation", "input"} <= set(cfg)
    assert "particles" not in cfg["filter"] and "# particles = 30 for one robot" in out and "60 for a team" in out
    assert parse_toml(default_config_toml())["filter"]["particles"] == 30


def test_the_team_defaults_lie_under_the_file_and_the_flags(tmp_path: Path):
    from fleetslam.config import TEAM_PARTICLES, load_config, team_defaults

    def particles(*args) -> int:
        return parse_toml(load_config(*args))["filter"]["particles"]

    assert particles(None, None, team_defaults()) == TEAM_PARTICLES  # a node: its team's size not known yet
    assert particles(None, None, team_defaults(3)) == TEAM_PARTICLES
    assert particles(None, None, team_defaults(1)) == particles() == 30  # a team of one is one robot
    cfg = tmp_path / "c.toml"
    cfg.write_text("[filter]\nparticles = 12\n[grid]\nresolution_m = 0.1\n")
    assert particles(cfg, None, team_defaults(3)) == 12
    assert particles(cfg, {"filter": {"particles": 5}}, team_defaults(3)) == 5
    assert parse_toml(load_config(cfg, None, team_defaults(3)))["grid"]["resolution_m"] == 0.1
    # The --particles help names both defaults (cli.py keeps them as text, to start
    # without the engine).
    from fleetslam.cli import PARTICLES_HELP

    assert f"default {particles()} for one robot, {TEAM_PARTICLES} for a team" in PARTICLES_HELP


def test_eval_relations_command(mapped: Path, tmp_path: Path, capsys):
    stamps, poses = read_tum(mapped / "trajectory.tum")
    rel = tmp_path / "rel.txt"
    # Relations taken from the trajectory itself: zero error.
    lines = []
    for i in range(0, len(stamps) - 5, 5):
        a, b = poses[i], poses[i + 5]
        c, s = math.cos(a[2]), math.sin(a[2])
        dx, dy = b[0] - a[0], b[1] - a[1]
        lines.append(f"{stamps[i]:.6f} {stamps[i + 5]:.6f} {c * dx + s * dy:.9f} {-s * dx + c * dy:.9f} 0 0 0 {b[2] - a[2]:.9f}")
    rel.write_text("\n".join(lines) + "\n")
    assert main(["eval", "relations", str(mapped / "trajectory.tum"), str(rel), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["matched"] == len(lines) and result["translation_mean_m"] < 1e-5


def test_lodo_writes_the_lodometric_trajectory_and_its_map(room_log, tmp_path: Path):
    from fleetslam import _native

    out = tmp_path / "lodo"
    assert main(["lodo", str(room_log[0]), "-o", str(out), "-q"]) == 0
    run = json.loads((out / "run.json").read_text())
    assert run["command"] == "lodo" and run["config"]["filter"]["particles"] == 1
    assert run["lodometry"]["scans"] == 240 and run["lodometry"]["matched"] > 200
    _, poses = read_tum(out / "trajectory.tum")
    truth = room_log[1]
    odom = _native.read_carmen(room_log[0]).scan_odometry(1)
    # Lodometry alone drifts far less than the odometry it starts from.
    assert final_error(poses, truth) < 0.3 * final_error(odom, truth)
    assert (out / "map.pgm").stat().st_size > 0 and (out / "map.png").stat().st_size > 0


def test_raw_odometry_stays_available(room_log, tmp_path: Path):
    cfg = tmp_path / "raw.toml"
    cfg.write_text('[input]\nmotion = "odometry"\n')
    out = tmp_path / "raw"
    assert main(["map", str(room_log[0]), "-o", str(out), "--config", str(cfg), "--particles", "10", "-q"]) == 0
    run = json.loads((out / "run.json").read_text())
    assert run["config"]["input"]["motion"] == "odometry" and run["lodometry"] is None


def test_drift_figure_flag(room_log, tmp_path: Path):
    out = tmp_path / "drift"
    assert main(["map", str(room_log[0]), "-o", str(out), "--particles", "10", "--drift-figure", "-q"]) == 0
    assert (out / "drift.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "drift.png" in json.loads((out / "run.json").read_text())["outputs"]
