"""The SLAM benchmark's relation metric."""

import gzip
import json
import math

import numpy as np
import pytest

from fleetslam.evaluation import (
    RelationResult,
    evaluate_relations,
    evaluate_relations_files,
    load_relations,
)
from fleetslam.geometry import relative_poses
from fleetslam.io import FormatError, write_tum

from conftest import DATASETS



def _trajectory(n=200, seed=0):
    rng = np.random.default_rng(seed)
    stamps = 976052857.337284 + np.cumsum(rng.uniform(0.1, 0.3, n))
    steps = np.column_stack([rng.uniform(0, 0.3, n), rng.normal(0, 0.02, n), rng.normal(0, 0.2, n)])
    poses = np.zeros((n, 3))
    for k in range(1, n):
        x, y, th = poses[k - 1]
        dx, dy, dth = steps[k]
        poses[k] = [x + math.cos(th) * dx - math.sin(th) * dy,
                    y + math.sin(th) * dx + math.cos(th) * dy,
                    (th + dth + math.pi) % (2 * math.pi) - math.pi]
    return stamps, poses


def _relations_from(stamps, poses, pairs):
    """Relations as a benchmark file would hold them: 6-decimal stamps."""
    i, j = np.asarray(pairs).T
    delta = relative_poses(poses[i], poses[j])
    return np.column_stack([np.round(stamps[i], 6), np.round(stamps[j], 6), delta])


def test_exact_relations_give_zero_error():
    stamps, poses = _trajectory()
    pairs = [(k, k + 1) for k in range(199)] + [(0, 150), (120, 10)]
    relations = _relations_from(stamps, poses, pairs)
    result = evaluate_relations(stamps, poses, relations)
    assert isinstance(result, RelationResult)
    assert result.matched == result.total == len(pairs)
    assert result.unmatched_stamps == []
    assert result.translation_mean_m < 1e-9 and result.rotation_mean_deg < 1e-9
    assert len(result.translation_errors_m) == len(pairs)


def test_unsorted_trajectory_is_fine():
    stamps, poses = _trajectory()
    relations = _relations_from(stamps, poses, [(3, 60), (61, 62)])
    order = np.random.default_rng(5).permutation(len(stamps))
    result = evaluate_relations(stamps[order], poses[order], relations)
    assert result.matched == 2 and result.translation_mean_m < 1e-9


def test_perturbed_relation_gives_known_error():
    stamps, poses = _trajectory()
    relations = _relations_from(stamps, poses, [(10, 11), (20, 21), (30, 40)])
    # Claim the pose at t2 is 0.3 m further along x and 0.1 rad more turned
    # (in t1's frame) than the trajectory says.
    relations[0, 2] += 0.3
    relations[0, 4] += 0.1
    result = evaluate_relations(stamps, poses, relations)
    assert result.translation_errors_m == pytest.approx([0.3, 0.0, 0.0], abs=1e-9)
    assert result.rotation_errors_deg == pytest.approx([math.degrees(0.1), 0.0, 0.0], abs=1e-9)
    assert result.translation_mean_m == pytest.approx(0.1)
    assert result.translation_std_m == pytest.approx(np.std([0.3, 0, 0]))  # ddof=0
    assert result.rotation_mean_deg == pytest.approx(math.degrees(0.1) / 3)


def test_errors_split_by_span_into_local_and_loop_closing():
    stamps, poses = _trajectory()
    stamps = stamps[0] + 5 * (stamps - stamps[0])  # 200 s of data
    # Neighbours (under 5 s apart), a mid-range pair and two loop pairs.
    pairs = [(k, k + 1) for k in range(0, 100, 10)] + [(0, 60), (5, 190), (190, 3)]
    assert max(stamps[k + 1] - stamps[k] for k in range(0, 100, 10)) < 5
    assert 5 < stamps[60] - stamps[0] < 100 and stamps[190] - stamps[5] > 100 and stamps[190] - stamps[3] > 100
    relations = _relations_from(stamps, poses, pairs)
    relations[-2:, 2] += [0.4, 0.2]  # the loop pairs are off by 0.4 and 0.2 m
    relations[0, 3] += 0.1  # one local pair by 0.1 m
    result = evaluate_relations(stamps, poses, relations)
    local, middle, loop = result.by_span()
    assert (local["from_secs"], local["to_secs"], local["relations"]) == (0.0, 5.0, 10)
    assert (middle["relations"], loop["relations"], loop["to_secs"]) == (1, 2, None)
    assert local["translation_mean_m"] == pytest.approx(0.01, abs=1e-9)
    assert middle["translation_mean_m"] == pytest.approx(0.0, abs=1e-9)
    assert loop["translation_mean_m"] == pytest.approx(0.3, abs=1e-9)
    # The shares add up to the overall mean; a span given backwards (t2 < t1) counts by its length.
    assert sum(r["share_of_mean_m"] for r in (local, middle, loop)) == pytest.approx(result.translation_mean_m)
    assert [r["relations"] for r in result.by_span((1000.0,))] == [13, 0]
    assert result.by_span((1000.0,))[1]["translation_mean_m"] is None
    assert "2 relations, translational 0.300 m" in result.span_table()


def test_eval_relations_by_span_on_the_command_line(tmp_path, capsys):
    from fleetslam.cli import main

    stamps, poses = _trajectory()
    stamps = stamps[0] + 5 * (stamps - stamps[0])
    relations = _relations_from(stamps, poses, [(0, 1), (2, 3), (5, 190)])
    relations[2, 2] += 0.5
    traj_path = write_tum(tmp_path / "traj.tum", stamps, poses)
    relations_path = tmp_path / "x.relations"
    with open(relations_path, "w") as f:
        for t1, t2, x, y, yaw in relations:
            f.write(f"{t1:.6f} {t2:.6f} {x:.6f} {y:.6f} 0 0 0 {yaw:.6f}\n")
    assert main(["eval", "relations", str(traj_path), str(relations_path), "--by-span"]) == 0
    text = capsys.readouterr().out
    assert "t2 - t1 0-5 s: 2 relations" in text and "t2 - t1 >= 100 s: 1 relations, translational 0.500 m" in text
    assert main(["eval", "relations", str(traj_path), str(relations_path), "--by-span", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["by_span"]
    assert [r["relations"] for r in rows] == [2, 0, 1]
    assert rows[1]["translation_mean_m"] is None
    assert main(["eval", "relations", str(traj_path), str(relations_path), "--json"]) == 0
    assert "by_span" not in json.loads(capsys.readouterr().out)


def test_rotation_error_wraps_around_pi():
    stamps = np.array([1.0, 2.0])
    poses = np.array([[0, 0, 3.1], [0, 0, -3.1]])
    # The trajectory turns by 2 pi - 6.2 (through +-pi); the relation says
    # 0.01 rad less, written one full turn up.
    relations = np.array([[1.0, 2.0, 0.0, 0.0, (2 * math.pi - 6.2) - 0.01 + 2 * math.pi]])
    result = evaluate_relations(stamps, poses, relations)
    assert result.rotation_errors_deg[0] == pytest.approx(math.degrees(0.01), abs=1e-7)


def test_unmatched_stamps_are_counted():
    stamps, poses = _trajectory()
    relations = _relations_from(stamps, poses, [(1, 2), (3, 4), (5, 6), (7, 8)])
    relations[1, 1] += 0.01  # 10 ms away from any scan
    relations[2, 0] = stamps[-1] + 100.0  # after the trajectory ends
    relations[3, 0] += 0.0004  # within the 1 ms tolerance
    result = evaluate_relations(stamps, poses, relations)
    assert (result.matched, result.total) == (2, 4)
    assert len(result.unmatched_stamps) == 2
    assert result.unmatched_stamps[0] == pytest.approx(relations[1, 1])
    assert "2/4 relations matched" in result.summary()
    tight = evaluate_relations(stamps, poses, relations, tolerance_secs=1e-4)
    assert tight.matched == 1


def test_nothing_matched_gives_nan_and_json_none():
    result = evaluate_relations(np.array([1.0]), np.zeros((1, 3)), np.array([[5.0, 6.0, 0, 0, 0]]))
    assert result.matched == 0 and math.isnan(result.translation_mean_m)
    assert json.loads(json.dumps(result.to_dict()))["translation_mean_m"] is None


def test_summary_and_dict():
    result = RelationResult(0.0441, 0.0392, 1.914, 1.668, 2984, 2984)
    assert result.summary() == (
        "translational 0.044 ± 0.039 m, rotational 1.91 ± 1.67°, 2984/2984 relations matched"
    )
    as_dict = result.to_dict()
    assert as_dict["matched"] == 2984 and "translation_errors_m" not in as_dict
    json.dumps(as_dict)


def test_files_round_trip(tmp_path):
    stamps, poses = _trajectory()
    relations = _relations_from(stamps, poses, [(k, k + 5) for k in range(0, 190, 7)])
    traj_path = write_tum(tmp_path / "traj.tum", stamps, poses)
    relations_path = tmp_path / "x.relations"
    with open(relations_path, "w") as f:
        f.write("# timestamp1 timestamp2 x y z roll pitch yaw\n\n")
        for t1, t2, x, y, yaw in relations:
            f.write(f"{t1:.6f} {t2:.6f} {x:.6f} {y:.6f} 0.000000 0.000000 -0.000000 {yaw:.6f}\n")
    loaded = load_relations(relations_path)
    assert loaded.shape == (len(relations), 5)
    result = evaluate_relations_files(traj_path, relations_path)
    assert result.matched == result.total == len(relations)
    assert result.translation_mean_m < 1e-5 and result.rotation_mean_deg < 1e-3


@pytest.mark.parametrize("line, field", [("1 2 3 4 5 6 7", None), ("1 2 3 4 5 6 7 yaw", "yaw"),
                                         ("1 t 3 4 5 6 7 8", "t2")])
def test_bad_relation_lines(tmp_path, line, field):
    path = tmp_path / "bad.relations"
    path.write_text("1 2 0 0 0 0 0 0\n\n" + line + "\n")
    with pytest.raises(FormatError) as caught:
        load_relations(path)
    assert caught.value.line == 3 and caught.value.field == field
    assert "bad.relations:3:" in str(caught.value)


def _raw_odometry(clf_path):
    """Stamps and odometry poses of the FLASER lines of a CARMEN log."""
    stamps, poses = [], []
    with gzip.open(clf_path, "rt") as f:
        for line in f:
            if not line.startswith("FLASER "):
                continue
            parts = line.split()
            n = int(parts[1])
            odom = parts[2 + n + 3 : 2 + n + 6]  # after the laser pose triple
            poses.append([float(v) for v in odom])
            stamps.append(float(parts[2 + n + 6]))
    return np.array(stamps), np.array(poses)


@pytest.mark.dataset
def test_intel_raw_odometry_matches_published_value():
    if not (DATASETS / "intel.clf.gz").exists():
        pytest.skip(f"real datasets not found at {DATASETS} (need ../shared/datasets beside the checkout)")
    stamps, poses = _raw_odometry(DATASETS / "intel.clf.gz")
    relations = load_relations(DATASETS / "intel.relations")
    result = evaluate_relations(stamps, poses, relations)
    assert result.matched == result.total == 2984
    # README: raw odometry on Intel scores 7.37 ± 14.35 m.
    assert 6.5 <= result.translation_mean_m <= 8.2, result.summary()
