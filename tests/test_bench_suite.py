"""bench/suite.py and bench/compare.py end to end, on shrunk cases (--quick, few
particles): every field is in the JSON, a timeout is reported as such, compare.py
flags a relation-error regression. No timing is asserted (the suite's numbers are
for comparing commits, not for tests)."""

from __future__ import annotations

import copy
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from conftest import DATASETS

pytestmark = pytest.mark.slow

BENCH = Path(__file__).resolve().parents[1] / "bench"
TEAM_CASE = "team4-1h-100"


def load_suite():
    spec = importlib.util.spec_from_file_location("bench_suite", BENCH / "suite.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


suite = load_suite()


def run_script(name: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(BENCH / name), *args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("suite")
    r = run_script("suite.py", "--quick", "--cases", "frontend", TEAM_CASE, "--particles", "5", "-o", str(out),
                   "--json", str(out / "a.json"), "--label", "a")
    assert r.returncode == 0, r.stdout + r.stderr
    return out, r, json.loads((out / "a.json").read_text())


def test_json_has_every_field(quick_run):
    out, _, doc = quick_run
    for key in ("schema", "label", "started", "quick", "particles_override", "git", "fleetslam", "machine", "metrics", "cases"):
        assert key in doc, key
    assert doc["quick"] is True and doc["label"] == "a" and doc["particles_override"] == 5
    assert isinstance(doc["machine"]["cpu"], str) and doc["machine"]["cpu"], doc["machine"]
    assert [m["key"] for m in doc["metrics"]] == suite.METRIC_KEYS
    cases = {c["name"]: c for c in doc["cases"]}
    assert list(cases) == ["frontend", TEAM_CASE]
    for c in cases.values():
        assert set(c["metrics"]) == set(suite.METRIC_KEYS)
    team = cases[TEAM_CASE]
    assert team["status"] == "ok" and team["particles"] == 5
    m = team["metrics"]
    for key in ("wall_secs", "cpu_secs", "mapping_secs", "write_secs", "data_secs", "real_time_factor", "scans_read", "scans_used",
                "update_ms_mean", "update_ms_p99", "update_ms_max", "backlog_max", "peak_rss_bytes", "grid_live_tiles",
                "grid_tile_refs", "grid_bytes", "grid_shared_share", "grid_full_copy_fraction"):
        assert m[key] is not None, key
    assert m["data_secs"] == pytest.approx(suite.QUICK_TEAM_SECS, abs=1.0)
    assert 0 < m["scans_used"] <= m["scans_read"]
    assert 0 < m["grid_full_copy_fraction"] <= 1 and 0 <= m["grid_shared_share"] <= 1
    assert m["grid_live_tiles"] <= m["grid_tile_refs"]
    assert m["relation_error_m"] is None  # no relations for a simulated team
    # The simulated team is cached in the output folder.
    assert (out / "data" / f"team4-{suite.QUICK_TEAM_SECS:g}s-seed1" / "team.toml").exists()
    # The team's run.json has the counts block the suite reads.
    run = json.loads((out / TEAM_CASE / "run.json").read_text())
    assert run["counts"]["scans_used"] == m["scans_used"]
    bins = run["timings"]["update_ms_by_backlog"]
    assert bins and sum(b["updates"] for b in bins) == m["scans_used"]
    assert bins[-1]["backlog_to"] >= m["backlog_max"]

    front = cases["frontend"]
    if not DATASETS.is_dir():
        assert front["status"] == "skipped" and "absent" in front["reason"]
        return
    assert front["status"] == "ok" and front["particles"] == 1
    fm = front["metrics"]
    for key in ("wall_secs", "scans_read", "scans_used", "update_ms_mean", "frontend_ms_per_scan_mean",
                "frontend_ms_per_scan_max", "frontend_match_secs", "relation_error_m", "relations_matched"):
        assert fm[key] is not None, key
    assert fm["data_secs"] <= suite.QUICK_LOG_SECS + 1.0


def test_table_has_a_row_per_case(quick_run):
    _, r, _ = quick_run
    lines = r.stdout.splitlines()
    assert lines[0] == suite.TABLE_HEADER
    assert lines[1].count("---") == lines[0].count(" | ") + 1
    assert any(line.startswith(f"| {TEAM_CASE} | ok | 5 |") for line in lines)
    assert any(line.startswith("| frontend | ") for line in lines)
    assert "| case | backlog (scans) | updates | mean ms | p99 ms | max ms |" in lines


def test_the_paper_case_simulates_slow_robots_and_maps_with_the_papers_config(tmp_path):
    # The suite's --config goes to the other cases; the paper case keeps its own.
    # --sim-seed picks the simulated team (the hours are seeds 1, 11 and 23).
    other = tmp_path / "other.toml"
    other.write_text("[grid]\nresolution_m = 0.05\n")
    r = run_script("suite.py", "--quick", "--cases", "paper-team4-1h-500", "--particles", "5", "--config", str(other),
                   "--sim-seed", "11", "-o", str(tmp_path / "out"), "--json", str(tmp_path / "p.json"))
    assert r.returncode == 0, r.stdout + r.stderr
    doc = json.loads((tmp_path / "p.json").read_text())
    case = doc["cases"][0]
    assert doc["sim_seed"] == 11
    assert case["status"] == "ok" and case["particles"] == 5
    assert case["argv"][case["argv"].index("--config") + 1] == str(suite.REPO / "configs" / "paper.toml")
    run = json.loads((tmp_path / "out" / "paper-team4-1h-500" / "run.json").read_text())
    assert run["config"]["grid"]["resolution_m"] == 0.1 and run["config"]["grid"]["particle_free_m"] == 0.0
    sim = tomllib.loads(Path(case["input"], "sim.toml").read_text())
    assert sim["robot"]["max_speed_mps"] == suite.PAPER_MAX_SPEED_MPS == 0.2
    assert sim["sim"]["seed"] == 11 and "seed11" in Path(case["input"]).name
    assert case["metrics"]["data_secs"] == pytest.approx(suite.QUICK_TEAM_SECS, abs=1.0)


def test_a_case_past_its_timeout_is_reported(quick_run, tmp_path):
    out, _, _ = quick_run
    r = run_script("suite.py", "--quick", "--cases", TEAM_CASE, "--particles", "5", "--timeout", "0.5",
                   "-o", str(out), "--json", str(tmp_path / "t.json"))
    assert r.returncode == 1
    case = json.loads((tmp_path / "t.json").read_text())["cases"][0]
    assert case["status"] == "timeout" and "timed out" in case["reason"]
    assert f"| {TEAM_CASE} | timeout |" in r.stdout


def test_compare_shows_changes_and_flags_relation_regressions(quick_run, tmp_path):
    a = copy.deepcopy(quick_run[2])
    b = copy.deepcopy(a)
    b["label"] = "b"
    for ca, cb in zip(a["cases"], b["cases"]):
        # The frontend case may be skipped (no datasets): give it numbers to compare.
        ca["metrics"]["wall_secs"] = ca["metrics"]["wall_secs"] or 1.0
        cb["metrics"]["wall_secs"] = 0.5 * ca["metrics"]["wall_secs"]
        if ca["name"] == "frontend":
            ca["metrics"]["relation_error_m"] = 0.02
            cb["metrics"]["relation_error_m"] = 0.07
    (tmp_path / "a.json").write_text(json.dumps(a))
    (tmp_path / "b.json").write_text(json.dumps(b))
    r = run_script("compare.py", str(tmp_path / "a.json"), str(tmp_path / "b.json"))
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].startswith("A = a (quick), B = b (quick)")
    assert "| case | metric | A | B | change | note |" in lines
    wall = next(line for line in lines if line.startswith(f"| {TEAM_CASE} | wall time |"))
    assert "-50.0%" in wall and "better" in wall
    regression = next(line for line in lines if line.startswith("| frontend | relation error (translation) |"))
    assert "**REGRESSION**" in regression
    assert run_script("compare.py", str(tmp_path / "a.json"), str(tmp_path / "b.json"), "--check").returncode == 1
    # The same file twice: nothing changes, nothing is flagged.
    same = run_script("compare.py", str(tmp_path / "a.json"), str(tmp_path / "a.json"), "--check")
    assert same.returncode == 0 and "REGRESSION" not in same.stdout and "worse" not in same.stdout


def test_metrics_of_a_team_run_json_without_counts():
    run = {"timings": {"data_secs": 10.0, "mapping_secs": 1.0, "real_time_factor": 10.0},
           "robots": {"a": {"scans": 30}, "b": {"scans": 12}}, "filter": {"updates": 20},
           "grid": {"tile_refs": 40, "unique_tiles": 10, "shared_tiles": 5, "tile_bytes": 4096, "slot_bytes": 100}}
    m = suite.metrics_of_run(run)
    assert (m["scans_read"], m["scans_used"]) == (42, 20)
    assert m["grid_full_copy_fraction"] == 0.25 and m["grid_shared_share"] == 0.5 and m["grid_bytes"] == 4196


def test_repeated_runs_report_the_median_run_and_the_spread(tmp_path):
    r = run_script("suite.py", "--quick", "--cases", TEAM_CASE, "--particles", "5", "--repeat", "3",
                   "-o", str(tmp_path / "out"), "--json", str(tmp_path / "r.json"))
    assert r.returncode == 0, r.stdout + r.stderr
    doc = json.loads((tmp_path / "r.json").read_text())
    assert doc["repeat"] == 3
    case = doc["cases"][0]
    runs = case["repeats"]
    assert case["status"] == "ok" and len(runs) == 3
    factors = sorted(m["real_time_factor"] for m in runs)
    assert case["metrics"]["real_time_factor"] == factors[1]
    # Every run maps the same data the same way; only the timings differ.
    assert len({(m["scans_used"], m["grid_live_tiles"]) for m in runs}) == 1
    row = next(line for line in r.stdout.splitlines() if line.startswith(f"| {TEAM_CASE} | 3 | "))
    assert f"{factors[1]:.1f} [{factors[0]:.1f}, {factors[2]:.1f}]" in row
    assert "| case | runs | wall (s) | real time × | update ms mean |" in r.stdout


def test_the_median_run_is_an_ok_run_the_lower_middle_one():
    def result(status, factor, wall):
        return {"status": status, "metrics": {"real_time_factor": factor, "wall_secs": wall}}
    runs = [result("ok", 90.0, 1.0), result("ok", 70.0, 1.0), result("ok", 80.0, 1.0), result("ok", 100.0, 1.0)]
    assert suite.median_run(runs)["metrics"]["real_time_factor"] == 80.0
    # Runs that did not end ok do not count while one did.
    failed = [result("failed", 85.0, 1.0), result("timeout", 95.0, 1.0)]
    assert suite.median_run(runs[1:3] + failed)["metrics"]["real_time_factor"] == 70.0
    # Without a real-time factor (the front end alone): the median wall time.
    walls = [result("ok", None, w) for w in (3.0, 1.0, 2.0)]
    assert suite.median_run(walls)["metrics"]["wall_secs"] == 2.0
