"""The benchmark logs in ../shared/datasets, mapped with the default config.

Skips with a message where the folder is absent (a user's fresh machine). Each log is
mapped once per session; the checks are that every relation matches a pose and that
the filter is far better than raw odometry (README of the datasets: Intel 7.37 m,
ACES 0.55 m, Freiburg 079 6.50 m, MIT CSAIL 1.68 m), and that the default config beats
the benchmark's published GMapping errors on every log.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fleetslam import _native
from fleetslam.cli import main
from fleetslam.evaluation import evaluate_relations, evaluate_relations_files, load_relations

from conftest import DATASETS

LOGS = ["intel", "aces", "fr079", "mit-csail"]

pytestmark = [
    pytest.mark.skipif(not DATASETS.is_dir(), reason=f"the shared datasets folder {DATASETS} is absent: real-log checks skipped"),
    pytest.mark.dataset,
    pytest.mark.slow,
]


RAW_ODOMETRY_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "raw-odometry.toml"


def mapped_once(tmp_path_factory, *extra: str):
    cache = {}

    def get(name: str) -> Path:
        if name not in cache:
            out = tmp_path_factory.mktemp(name)
            assert main(["map", str(DATASETS / f"{name}.clf.gz"), "-o", str(out), "-q", *extra]) == 0
            cache[name] = out
        return cache[name]

    return get


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    """The default config: laser-stabilized odometry into the paper's filter."""
    return mapped_once(tmp_path_factory)


@pytest.fixture(scope="module")
def raw_outputs(tmp_path_factory):
    """Raw odometry, with the refined proposal."""
    return mapped_once(tmp_path_factory, "--config", str(RAW_ODOMETRY_CONFIG))


@pytest.mark.parametrize("name", LOGS)
@pytest.mark.parametrize("which", ["default", "raw-odometry"])
def test_filter_is_far_better_than_odometry(name, which, outputs, raw_outputs):
    out = (outputs if which == "default" else raw_outputs)(name)
    relations = DATASETS / f"{name}.relations"
    slam = evaluate_relations_files(out / "trajectory.tum", relations)
    log = _native.read_carmen(DATASETS / f"{name}.clf.gz")
    odom = evaluate_relations(log.scan_stamps(1), log.scan_odometry(1), load_relations(relations))
    print(f"{name} ({which}): SLAM {slam.summary()}; odometry {odom.summary()}")
    assert slam.matched == slam.total, f"{slam.total - slam.matched} relations without a pose"
    assert slam.translation_mean_m < 0.5 * odom.translation_mean_m
    assert slam.rotation_mean_deg < odom.rotation_mean_deg


@pytest.fixture(scope="module")
def lodo_outputs(tmp_path_factory):
    cache = {}

    def get(name: str) -> Path:
        if name not in cache:
            out = tmp_path_factory.mktemp(f"lodo-{name}")
            assert main(["lodo", str(DATASETS / f"{name}.clf.gz"), "-o", str(out), "-q"]) == 0
            cache[name] = out
        return cache[name]

    return get


@pytest.mark.parametrize("name", LOGS)
def test_lodometry_is_below_raw_odometry(name, lodo_outputs):
    out = lodo_outputs(name)
    relations = DATASETS / f"{name}.relations"
    lodo = evaluate_relations_files(out / "trajectory.tum", relations)
    log = _native.read_carmen(DATASETS / f"{name}.clf.gz")
    odom = evaluate_relations(log.scan_stamps(1), log.scan_odometry(1), load_relations(relations))
    print(f"{name}: lodometry {lodo.summary()}; odometry {odom.summary()}")
    assert lodo.matched == lodo.total
    assert lodo.translation_mean_m < 0.5 * odom.translation_mean_m
    assert lodo.rotation_mean_deg < odom.rotation_mean_deg


#: The benchmark's published GMapping (RBPF) mean translational errors (Kümmerle et
#: al. 2009; ../shared/datasets/README.md).
GMAPPING_M = {"intel": 0.070, "aces": 0.060, "fr079": 0.061, "mit-csail": 0.049}


@pytest.mark.parametrize("name", LOGS)
def test_default_config_beats_published_gmapping(name, outputs):
    slam = evaluate_relations_files(outputs(name) / "trajectory.tum", DATASETS / f"{name}.relations")
    run = json.loads((outputs(name) / "run.json").read_text())
    print(f"{name}: {slam.summary()}; loops {run['loops']}")
    assert slam.matched == slam.total
    assert slam.translation_mean_m < GMAPPING_M[name], slam.summary()
    assert run["loops"]["loop_edges"] > 0


def test_loop_closing_mends_a_bad_seed(tmp_path):
    """Seed 3 is one of the filter's bad Intel seeds: its early loops come out bent
    (0.209 m without loop closing, `[loops] enabled = false`)."""
    out = tmp_path / "intel-3"
    assert main(["map", str(DATASETS / "intel.clf.gz"), "-o", str(out), "-q", "--seed", "3"]) == 0
    slam = evaluate_relations_files(out / "trajectory.tum", DATASETS / "intel.relations")
    print(f"intel (seed 3): {slam.summary()}")
    assert slam.translation_mean_m < GMAPPING_M["intel"], slam.summary()


@pytest.mark.parametrize("name", LOGS)
def test_outputs_cover_every_scan(name, outputs):
    out = outputs(name)
    run = json.loads((out / "run.json").read_text())
    assert run["counts"]["scans_read"] == run["counts"]["scans_in_log"]
    assert run["timings"]["real_time_factor"] > 1.0
    lines = [l for l in (out / "trajectory.tum").read_text().splitlines() if not l.startswith("#")]
    assert len(lines) == run["counts"]["scans_in_log"]


REFINED_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "refined.toml"


def test_refined_config_keeps_intel_straight_where_the_plain_filter_bends(tmp_path):
    """Seed 3 is one of the plain filter's bad Intel seeds (0.209 m, bent early loops,
    without loop closing); with `configs/refined.toml` it gives 0.038 m before loop
    closing (docs/design/refinement.md)."""
    out = tmp_path / "intel-refined"
    assert main(["map", str(DATASETS / "intel.clf.gz"), "-o", str(out), "-q", "--seed", "3",
                 "--config", str(REFINED_CONFIG)]) == 0
    slam = evaluate_relations_files(out / "trajectory.tum", DATASETS / "intel.relations")
    print(f"intel (refined, seed 3): {slam.summary()}")
    assert slam.matched == slam.total
    assert slam.translation_mean_m < 0.07, slam.summary()  # GMapping's published 0.070 m


@pytest.mark.parametrize("name", LOGS)
def test_a_team_of_one_maps_as_one_robot(name):
    """Each log as a team of one: the team filter reads its scans in file order (Intel's
    stamps go backwards 631 times) and gives `fleetslam map`'s trajectory bit for bit,
    before loop closing and after (the team's graph with one chain is one robot's)."""
    log = _native.read_carmen(str(DATASETS / f"{name}.clf.gz"))
    one = _native.Mapper(log)
    while not one.done:
        one.step(1000)
    team = _native.TeamMapper([(name, log)], name)
    while not team.done:
        team.step(2000)
    for closing in ("before loop closing", "after loop closing"):
        stamps, poses = one.trajectory()
        team_stamps, team_poses = team.trajectory(0)
        assert len(stamps) == len(team_stamps) == log.scan_count, closing
        assert np.array_equal(stamps, team_stamps), closing
        assert np.array_equal(poses, team_poses), f"{name}, {closing}: largest difference {np.abs(poses - team_poses).max()}"
        if closing.startswith("before"):
            loops, team_loops = one.close_loops(), team.close_loops()
            assert loops == {**team_loops, "secs": loops["secs"]}, (loops, team_loops)
            assert loops["loop_edges"] > 0


def test_fleetslam_team_maps_the_intel_log_as_it_is(tmp_path, outputs):
    """A folder holding only intel.clf.gz (stamps that go backwards): `fleetslam team`
    runs, and writes `fleetslam map`'s trajectory."""
    folder = tmp_path / "intel-team"
    folder.mkdir()
    (folder / "intel.clf.gz").symlink_to(DATASETS / "intel.clf.gz")
    assert main(["team", str(folder), "-o", str(tmp_path / "out"), "-q"]) == 0
    written = (tmp_path / "out" / "trajectories" / "intel.tum").read_bytes()
    assert written == (outputs("intel") / "trajectory.tum").read_bytes()
    run = json.loads((tmp_path / "out" / "run.json").read_text())
    assert run["loops"]["loop_edges"] > 0 and run["loops"]["cross_robot_edges"] == 0
