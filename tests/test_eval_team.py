"""Evaluation of a team run against ground truth: alignment, ATE, RPE, coverage, map accuracy, CLI."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from fleetslam.evaluation.team import TeamEvaluation, dilate, evaluate_team, fit_se2
from fleetslam.geometry import apply_se2, inverse
from fleetslam.io import write_map, write_tum

RESOLUTION_M = 0.05
#: Walls of the synthetic world (segments, m): the room's outline, an inner wall, a box.
WALLS = [((0, 0), (12, 0)), ((12, 0), (12, 10)), ((12, 10), (0, 10)), ((0, 10), (0, 0)),
         ((4, 0), (4, 6)), ((8, 6), (9, 6)), ((9, 6), (9, 7)), ((9, 7), (8, 7)), ((8, 7), (8, 6))]
WALL_HALF_WIDTH_M = 0.06
#: truth_from_estimate of the synthetic estimates: the team's frame is the origin robot's.
TRUTH_FROM_ESTIMATE = (3.0, -1.5, 0.7)


def _world_prob(world_xy):
    """Truth classification of world points: 1 on walls, 0 inside the room, NaN outside."""
    x, y = world_xy[..., 0], world_xy[..., 1]
    distance = np.full(x.shape, np.inf)
    for (ax, ay), (bx, by) in WALLS:
        dx, dy = bx - ax, by - ay
        t = np.clip(((x - ax) * dx + (y - ay) * dy) / (dx * dx + dy * dy), 0.0, 1.0)
        distance = np.minimum(distance, np.hypot(x - ax - t * dx, y - ay - t * dy))
    prob = np.where((x > -0.1) & (x < 12.1) & (y > -0.1) & (y < 10.1), 0.0, np.nan)
    prob[distance <= WALL_HALF_WIDTH_M] = 1.0
    return prob


def _grid(origin_xy, shape, world_from_grid=(0.0, 0.0, 0.0), prob_of=_world_prob):
    """A grid in its own frame, each cell classified at its centre mapped to the world."""
    height, width = shape
    cx = origin_xy[0] + (np.arange(width) + 0.5) * RESOLUTION_M
    cy = origin_xy[1] + (np.arange(height) + 0.5) * RESOLUTION_M
    centres = np.stack(np.meshgrid(cx, cy), axis=-1).reshape(-1, 2)
    world = apply_se2(world_from_grid, centres)
    return prob_of(world).reshape(shape)


def _truth_trajectories():
    """Three robots driving loops in the room, 10 scans a second for 40 s."""
    t = np.arange(400) * 0.1
    out = {}
    for k, (cx, cy, r) in enumerate([(2.0, 5.0, 1.2), (8.0, 3.0, 2.0), (7.0, 8.5, 0.8)]):
        stamps = np.round(1_000_000.0 + 0.013 * k + t, 6)
        angle = 0.25 * t + k
        poses = np.column_stack([cx + r * np.cos(angle), cy + r * np.sin(angle), angle + math.pi / 2])
        out[f"robot{k}"] = (stamps, poses)
    return out


@pytest.fixture
def team(tmp_path):
    """A truth folder and an OUTDIR: the estimate is the truth in another frame plus noise."""
    truthdir, outdir = tmp_path / "dataset" / "truth", tmp_path / "out"
    truth = _truth_trajectories()
    estimate_from_truth = inverse(TRUTH_FROM_ESTIMATE)
    rng = np.random.default_rng(3)
    for name, (stamps, poses) in truth.items():
        write_tum(truthdir / f"{name}.tum", stamps, poses)
        noisy = poses + np.column_stack([rng.normal(0, 0.01, (len(poses), 2)), rng.normal(0, 0.005, len(poses))])
        write_tum(outdir / "trajectories" / f"{name}.tum", stamps, apply_se2(estimate_from_truth, noisy))
    truth_origin, truth_shape = (-1.0, -1.0), (240, 280)
    write_map(truthdir / "map", _grid(truth_origin, truth_shape), RESOLUTION_M, truth_origin)
    # The estimate's grid covers the world in the estimate's frame.
    est_origin = (-3.0, -6.0)
    write_map(outdir / "map", _grid(est_origin, (400, 400), TRUTH_FROM_ESTIMATE), RESOLUTION_M, est_origin)
    return tmp_path / "dataset", truthdir, outdir


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "fleetslam", *map(str, args)],
                          capture_output=True, text=True, timeout=120)


def test_fit_se2_is_exact_without_noise():
    rng = np.random.default_rng(0)
    source = rng.uniform(-5, 5, (50, 2))
    target = apply_se2((1.0, -2.0, 2.5), source)
    assert fit_se2(source, target) == pytest.approx((1.0, -2.0, 2.5), abs=1e-9)


def test_alignment_recovers_the_transform_and_ate_is_the_noise(team):
    _, truthdir, outdir = team
    result = evaluate_team(outdir, truthdir, write_outputs=False)
    assert isinstance(result, TeamEvaluation)
    assert result.truth_from_estimate == pytest.approx(TRUTH_FROM_ESTIMATE, abs=5e-3)
    assert result.aligned_positions == 1200
    for robot in result.robots.values():
        assert robot.joined and robot.coverage == 1.0 and robot.matched == 400
        # Position noise 0.01 m on x and y: RMSE about 0.014 m.
        assert 0.010 < robot.ate_rmse_m < 0.020, robot
        assert robot.ate_mean_m < robot.ate_rmse_m < robot.ate_max_m < 0.06
        assert 0.003 < robot.heading_rmse_rad < 0.008
        # Two independent noises per pair: about 0.02 m.
        assert robot.rpe_pairs == 390 and 0.01 < robot.rpe_translation_rmse_m < 0.03
    assert 0.010 < result.team_ate_rmse_m < 0.020


def test_rpe_measures_a_drift_in_heading(tmp_path):
    truthdir, outdir = tmp_path / "truth", tmp_path / "out"
    stamps, poses = _truth_trajectories()["robot1"]
    write_tum(truthdir / "robot1.tum", stamps, poses)
    write_tum(outdir / "trajectories" / "robot1.tum", stamps, poses)
    exact = evaluate_team(outdir, truthdir, write_outputs=False).robots["robot1"]
    assert exact.ate_rmse_m < 1e-5 and exact.rpe_translation_rmse_m < 1e-5 and exact.rpe_rotation_rmse_rad < 1e-5
    # The estimate turns 0.02 rad a second too much (about the world origin).
    drifting = np.array([apply_se2((0.0, 0.0, 0.02 * (t - stamps[0])), p[None])[0] for t, p in zip(stamps, poses)])
    write_tum(outdir / "trajectories" / "robot1.tum", stamps, drifting)
    robot = evaluate_team(outdir, truthdir, delta_secs=2.0, write_outputs=False).robots["robot1"]
    assert robot.rpe_rotation_rmse_rad == pytest.approx(0.04, rel=1e-3)
    assert robot.rpe_rotation_mean_rad == pytest.approx(0.04, rel=1e-3)
    assert robot.ate_rmse_m > 0.1


def test_coverage_counts_dropped_and_shifted_stamps(team):
    _, truthdir, outdir = team
    path = outdir / "trajectories" / "robot1.tum"
    rows = [line for line in path.read_text().splitlines() if not line.startswith("#")]
    kept = [line for k, line in enumerate(rows) if k % 4 != 0]  # drops 100 of 400
    # 0.5 ms off still matches at the default tolerance; 5 ms off does not.
    first = kept[0].split()
    kept[0] = " ".join([f"{float(first[0]) + 0.0005:.6f}"] + first[1:])
    second = kept[1].split()
    kept[1] = " ".join([f"{float(second[0]) + 0.005:.6f}"] + second[1:])
    path.write_text("\n".join(kept) + "\n")
    result = evaluate_team(outdir, truthdir, write_outputs=False)
    robot = result.robots["robot1"]
    assert robot.estimated_poses == 300 and robot.matched == 299
    assert robot.coverage == pytest.approx(299 / 400)
    assert result.robots["robot0"].coverage == 1.0
    loose = evaluate_team(outdir, truthdir, tolerance_secs=0.01, write_outputs=False).robots["robot1"]
    assert loose.matched == 300


def test_missing_robot_is_not_joined(team):
    _, truthdir, outdir = team
    (outdir / "trajectories" / "robot2.tum").unlink()
    result = evaluate_team(outdir, truthdir, write_outputs=False)
    robot = result.robots["robot2"]
    assert not robot.joined and robot.coverage == 0.0 and robot.matched == 0
    assert math.isnan(robot.ate_rmse_m)
    entry = result.to_dict()["robots"]["robot2"]
    assert entry["joined"] is False and entry["coverage"] == 0.0 and entry["ate_rmse_m"] is None
    assert result.to_dict()["team"]["joined"] == 2
    assert result.robots["robot0"].ate_rmse_m < 0.02
    assert "robot2" in result.summary() and " no " in result.summary()


def test_map_in_the_same_transform_scores_high(team):
    _, truthdir, outdir = team
    m = evaluate_team(outdir, truthdir, write_outputs=False).map
    assert m is not None
    assert m.occupied_precision > 0.95, m
    assert m.occupied_recall_observed > 0.95 and m.occupied_recall_all > 0.95, m
    assert m.free_precision > 0.95 and m.free_recall > 0.9, m
    assert m.true_occupied_cells > 1000


def test_wrong_map_scores_low(team):
    _, truthdir, outdir = team
    # Walls 1.3 m and 0.3 rad away from where the trajectories put them.
    wrong_from_estimate = (1.3, 0.4, 0.3)
    world_from_grid = TRUTH_FROM_ESTIMATE
    est_origin = (-3.0, -6.0)
    wrong = _grid(est_origin, (400, 400), world_from_grid,
                  prob_of=lambda xy: _world_prob(apply_se2(wrong_from_estimate, xy)))
    write_map(outdir / "map", wrong, RESOLUTION_M, est_origin)
    m = evaluate_team(outdir, truthdir, write_outputs=False).map
    assert m.occupied_precision < 0.3 and m.occupied_recall_all < 0.3, m


def test_partial_map_keeps_recall_over_observed_walls(team):
    _, truthdir, outdir = team
    est_origin = (-3.0, -6.0)

    def left_part(xy):  # the estimate only saw the world left of x = 5 m
        prob = _world_prob(xy)
        prob[xy[:, 0] > 5.0] = np.nan
        return prob

    write_map(outdir / "map", _grid(est_origin, (400, 400), TRUTH_FROM_ESTIMATE, prob_of=left_part),
              RESOLUTION_M, est_origin)
    m = evaluate_team(outdir, truthdir, write_outputs=False).map
    assert m.occupied_precision > 0.95 and m.occupied_recall_observed > 0.95, m
    assert 0.2 < m.occupied_recall_all < 0.6, m
    assert m.free_precision > 0.95 and m.free_recall < 0.6, m


def test_dilate_reaches_the_eight_neighbours():
    mask = np.zeros((5, 5), dtype=bool)
    mask[2, 2] = True
    grown = dilate(mask)
    assert grown.sum() == 9 and grown[1:4, 1:4].all()
    edge = np.zeros((3, 3), dtype=bool)
    edge[0, 0] = True
    assert dilate(edge).sum() == 4


def test_cli_writes_eval_json_and_figure(team):
    dataset, _, outdir = team
    (outdir / "trajectories" / "robot2.tum").unlink()
    r = run_cli("eval", "team", outdir, dataset)  # a dataset folder: its truth/ is used
    assert r.returncode == 0, r.stderr
    assert "robot0" in r.stdout and "robot2" in r.stdout and "map:" in r.stdout, r.stdout
    data = json.loads((outdir / "eval.json").read_text())
    assert set(data) >= {"alignment", "team", "robots", "map", "tolerance_secs", "delta_secs"}
    assert data["robots"]["robot2"]["joined"] is False
    assert data["map"]["occupied_precision"] > 0.95
    png = outdir / "map_vs_truth.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000

    r = run_cli("eval", "team", outdir, dataset / "truth", "--json", "--tolerance", "0.002")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["tolerance_secs"] == 0.002


def test_cli_bad_trajectory_names_file_and_line(team):
    _, truthdir, outdir = team
    path = outdir / "trajectories" / "robot1.tum"
    lines = path.read_text().splitlines()
    lines[2] = lines[2].replace(lines[2].split()[2], "nope", 1)
    path.write_text("\n".join(lines) + "\n")
    r = run_cli("eval", "team", outdir, truthdir)
    assert r.returncode == 2 and "robot1.tum:3" in r.stderr and "field y" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr


def test_cli_bad_map_yaml_names_file_and_field(team):
    _, truthdir, outdir = team
    yaml = outdir / "map.yaml"
    yaml.write_text(yaml.read_text().replace("resolution: 0.05", "resolution: fine"))
    r = run_cli("eval", "team", outdir, truthdir)
    assert r.returncode == 2 and "map.yaml" in r.stderr and "resolution" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr


def test_cli_missing_folders(tmp_path, team):
    _, truthdir, outdir = team
    r = run_cli("eval", "team", tmp_path / "nowhere", truthdir)
    assert r.returncode == 2 and "nowhere" in r.stderr, r.stderr
    r = run_cli("eval", "team", outdir, tmp_path / "no-truth")
    assert r.returncode == 2 and "no-truth" in r.stderr, r.stderr
    (tmp_path / "single").mkdir()
    r = run_cli("eval", "team", tmp_path / "single", truthdir)
    assert r.returncode == 2 and "trajectories" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
