"""`fleetslam simulate` end to end: the team dataset folder, its contents, determinism."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from fleetslam import _native
from fleetslam.cli import main
from fleetslam.io import read_map, read_tum, write_map
from fleetslam.simulate import simulate_team

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROBOTS = ["robot0", "robot1", "robot2", "robot3"]


def _simulate(out: Path, *extra: str) -> int:
    return main(["simulate", "-o", str(out), "-q", *extra])


@pytest.fixture(scope="module")
def team(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("team")
    assert _simulate(out, "--duration", "60", "--seed", "3") == 0
    return out


def test_writes_the_team_folder(team: Path):
    for name in [f"{r}.clf" for r in ROBOTS] + ["team.toml", "sim.toml", "truth/map.pgm", "truth/map.yaml"]:
        assert (team / name).stat().st_size > 0, name
    for r in ROBOTS:
        assert (team / "truth" / f"{r}.tum").stat().st_size > 0
    t = tomllib.loads((team / "team.toml").read_text())
    assert t["origin"] == "robot0"
    assert t["robot_radius_m"] == 0.2
    assert t["detector"] == {"range_m": 8.0, "sigma_xy_m": 0.03, "sigma_theta_rad": 0.02}
    assert sorted(t["initial_poses"]) == ROBOTS
    s = tomllib.loads((team / "sim.toml").read_text())
    assert s["sim"]["seed"] == 3 and s["sim"]["duration_s"] == 60.0 and len(s["robots"]) == 4


def test_logs_parse_and_truth_has_a_pose_per_scan(team: Path):
    t = tomllib.loads((team / "team.toml").read_text())
    detections = 0
    for r in ROBOTS:
        log = _native.read_carmen(team / f"{r}.clf")
        assert log.scan_count == 301  # 5 Hz over 60 s, and the scan at 0
        assert log.odometry_count == 601  # 10 Hz
        assert log.skipped == {}
        detections += log.detection_count
        # Pairs start in sight of each other: each sees its partner right away.
        partner = {"robot0": "robot1", "robot1": "robot0", "robot2": "robot3", "robot3": "robot2"}[r]
        assert f"ROBOTSEEN {partner} " in (team / f"{r}.clf").read_text().split("\nROBOTLASER1", 2)[1]
        stamps, poses = read_tum(team / "truth" / f"{r}.tum")
        assert len(stamps) == log.scan_count
        np.testing.assert_allclose(stamps, log.scan_stamps(1), atol=1e-6)
        # The first true pose is the team file's initial pose; odometry starts at 0.
        np.testing.assert_allclose(poses[0], t["initial_poses"][r], atol=1e-6)
        np.testing.assert_allclose(log.scan_odometry(1)[0], [0.0, 0.0, 0.0], atol=1e-9)
    assert detections >= 4 * 10


def test_truth_map_covers_the_building(team: Path):
    prob, res, origin = read_map(team / "truth" / "map.yaml")
    assert res == pytest.approx(0.05)
    free_m2 = np.sum(prob == 0.0) * res * res
    assert free_m2 >= 600.0, free_m2
    assert np.sum(prob == 1.0) > 0 and np.isnan(prob).any()


def test_same_seed_same_files(team: Path, tmp_path: Path):
    again = tmp_path / "again"
    assert _simulate(again, "--duration", "60", "--seed", "3") == 0
    files = sorted(p.relative_to(team) for p in team.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file())
    for f in files:
        assert (team / f).read_bytes() == (again / f).read_bytes(), f
    other = tmp_path / "other"
    assert _simulate(other, "--duration", "60", "--seed", "4") == 0
    assert (team / "robot0.clf").read_bytes() != (other / "robot0.clf").read_bytes()


def test_rerun_from_sim_toml_is_identical(team: Path, tmp_path: Path):
    rerun = tmp_path / "rerun"
    assert _simulate(rerun, "--config", str(team / "sim.toml")) == 0
    for r in ROBOTS:
        assert (team / f"{r}.clf").read_bytes() == (rerun / f"{r}.clf").read_bytes()


def test_default_pairs_meet_early(tmp_path: Path):
    result = simulate_team(tmp_path / "meet", duration_s=300.0, seed=1, progress=False)
    assert result.first_cross_encounter_s is not None
    assert result.first_cross_encounter_s < 200.0, result.first_cross_encounter_s


def _room_map(path: Path) -> Path:
    # A 10 x 8 m room with a wall stub; occupied 1, free 0.
    res = 0.05
    prob = np.zeros((int(8 / res), int(10 / res)))
    prob[:2, :] = prob[-2:, :] = 1.0
    prob[:, :2] = prob[:, -2:] = 1.0
    prob[: int(5 / res), 99:102] = 1.0
    write_map(path / "room", prob, res, (-1.0, -2.0))
    return path / "room.yaml"


def test_map_worlds_yaml_and_png(tmp_path: Path):
    yaml_path = _room_map(tmp_path)
    out = tmp_path / "yaml"
    assert _simulate(out, "--world", str(yaml_path), "--robots", "3", "--duration", "20") == 0
    logs = sorted(p.name for p in out.glob("*.clf"))
    assert logs == ["robot0.clf", "robot1.clf", "robot2.clf"]
    s = tomllib.loads((out / "sim.toml").read_text())
    assert s["world"]["source"] == str(yaml_path)
    # Starts lie in the room's frame (origin -1, -2).
    for spec in s["robots"]:
        x, y, _ = spec["start"]
        assert -1.0 < x < 9.0 and -2.0 < y < 6.0
    import matplotlib.image as mpimg

    prob, _, _ = read_map(yaml_path)
    png = tmp_path / "room.png"
    mpimg.imsave(png, np.where(prob[::-1] > 0.5, 0.0, 1.0), cmap="gray", vmin=0, vmax=1)
    out = tmp_path / "png"
    assert _simulate(out, "--world", str(png), "--robots", "2", "--duration", "10") == 0
    assert _native.read_carmen(out / "robot1.clf").scan_count == 51


@pytest.mark.parametrize(
    "args, message",
    [
        (["--robots", "0"], "--robots must be between 1 and 64"),
        (["--duration", "-5"], "--duration must be a positive number"),
        (["--duration", "nan"], "--duration must be a positive number"),
        (["--seed", "-1"], "--seed must be between"),
        (["--world", "plan.txt"], "--world must be 'generated'"),
        (["--world", "missing.yaml"], "missing.yaml"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(tmp_path: Path, capsys, args, message):
    assert _simulate(tmp_path / "bad", *args) == 2
    err = capsys.readouterr().err
    assert err.startswith("fleetslam: error: ") and message in err, err
    assert err.count("\n") == 1, err


def test_bad_config_names_section_and_field(tmp_path: Path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[laser]\nrate_hz = 3.0\n")
    assert _simulate(tmp_path / "bad", "--config", str(cfg)) == 2
    err = capsys.readouterr().err
    assert "[laser] rate_hz" in err and str(cfg) in err and err.count("\n") == 1, err
    cfg.write_text("[[robots]]\nstart = [-50.0, 0.0, 0.0]\n")
    assert _simulate(tmp_path / "bad", "--config", str(cfg)) == 2
    err = capsys.readouterr().err
    assert "robot0's start" in err and err.count("\n") == 1, err
    assert _simulate(tmp_path / "bad", "--config", str(tmp_path / "nope.toml")) == 2
    assert "nope.toml" in capsys.readouterr().err


def test_argparse_errors_exit_2(tmp_path: Path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["simulate", "-o", str(tmp_path), "--robots", "two"])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        main(["simulate"])  # -o is required
    assert e.value.code == 2
