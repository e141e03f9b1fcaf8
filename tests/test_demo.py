"""`fleetslam demo`, the Quick start's main command, end to end (about a minute)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from fleetslam.config import TEAM_PARTICLES

pytestmark = pytest.mark.slow


def test_the_demo_maps_the_team_and_says_where(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    r = subprocess.run([sys.executable, "-m", "fleetslam", "demo", "-o", str(out), "-q"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert f"demo written to {out}/" in r.stdout and "report.md" in r.stdout
    for name in ("report.md", "map.png", "map_vs_truth.png", "robot_maps.png", "encounters.png", "encounters.csv",
                 "eval.json", "run.json", "config.toml", "team/team.toml", "team/truth/map.yaml"):
        assert (out / name).stat().st_size > 0, name
    run = json.loads((out / "run.json").read_text())
    ev = json.loads((out / "eval.json").read_text())
    assert sorted(run["robots"]) == ["robot0", "robot1", "robot2", "robot3"]
    assert run["config"]["filter"]["particles"] == TEAM_PARTICLES  # a team's default
    assert "particles = 30\n" in (out / "robot_maps" / "config.toml").read_text()  # each robot alone: one robot's
    for name, robot in ev["robots"].items():
        # Every robot joins, all of its data is in the map (virtual mode), and it is
        # where the truth says (measured: 0.056-0.071 m RMSE at seed 1).
        assert robot["joined"] and robot["coverage"] == 1.0, (name, robot)
        assert robot["ate_rmse_m"] < 0.2, (name, robot)
    # Data recorded before a join entered the map through acausal instances.
    assert any(r["via"] == "causal" and r["joined_at"] > 50.0 for r in run["robots"].values())
    assert ev["map"]["occupied_precision"] > 0.8 and ev["map"]["occupied_recall_observed"] > 0.85, ev["map"]
    report = (out / "report.md").read_text()
    assert "| robot3 | yes |" in report and "![map vs truth](map_vs_truth.png)" in report
