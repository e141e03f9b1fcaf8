"""Two benchmark-suite runs side by side: every case and metric, with the change in %.

    python3 bench/suite.py --json before.json            # at the old commit (its fleetslam installed)
    python3 bench/suite.py --json after.json             # at the new one
    python3 bench/compare.py before.json after.json [--cases intel-30 ...] [--all] [--check]

Prints one Markdown table: case, metric, A, B, change (B against A, in %), and a
note. A metric where lower is better (times, memory, relation error) that went up,
or one where higher is better (real-time factor, shared tiles) that went down, is
marked "worse"; the other way round "better"; changes under --noise % (default 5)
are left unmarked. A relation error that grew by more than --relation-tolerance-m
(default 0.002 m; the rotational one by --relation-tolerance-deg, 0.1°) and --noise %
is flagged **REGRESSION**: the speed work must not
make the maps worse (results vary between seeds: compare over several before
believing a small one). A case that ran in one file and not the other, or whose
status differs (ok, timeout, failed, skipped), gets a line of its own.

Rows where both sides are equal (counts such as scans read) are left out unless
--all. Exit status 0; with --check, 1 if any relation error regressed or a case that
was ok in A is not ok in B.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

sys.path.insert(0, str(Path(__file__).resolve().parent))
from suite import METRICS  # noqa: E402  (bench/ is not a package)

RELATION_KEYS = ("relation_error_m", "relation_error_deg")


def load(path: Path) -> Dict[str, Any]:
    doc = json.loads(Path(path).read_text(encoding="utf-8"))
    if not isinstance(doc, dict) or "cases" not in doc:
        raise SystemExit(f"{path}: not a bench/suite.py JSON file (no 'cases')")
    return doc


def show(v: Optional[float], unit: str) -> str:
    if v is None:
        return "-"
    if unit == "B":
        return f"{v / 2**20:.1f} MiB"
    if isinstance(v, int) or (isinstance(v, float) and v.is_integer() and abs(v) >= 100):
        return f"{int(v)}"
    digits = 3 if abs(v) < 1 else 2 if abs(v) < 100 else 1
    return f"{v:.{digits}f}" + (f" {unit}" if unit and unit not in ("x",) else "×" if unit == "x" else "")


def change(a: Optional[float], b: Optional[float]) -> Optional[float]:
    if a is None or b is None:
        return None
    if a == 0:
        return 0.0 if b == 0 else None
    return 100.0 * (b - a) / abs(a)


def note(key: str, better: str, a: Optional[float], b: Optional[float], pct: Optional[float],
         noise_pct: float, relation_tol: Dict[str, float]) -> Tuple[str, bool]:
    """(note, is a relation-error regression)."""
    if a is None or b is None or pct is None or better == "same":
        return "", False
    if key in RELATION_KEYS and b > a and pct > noise_pct and b - a > relation_tol[key]:
        return "**REGRESSION**", True
    if abs(pct) < noise_pct:
        return "", False
    worse = pct > 0 if better == "lower" else pct < 0
    return ("worse" if worse else "better"), False


def compare(a: Dict[str, Any], b: Dict[str, Any], cases: Optional[List[str]] = None, show_all: bool = False,
            noise_pct: float = 5.0, relation_tol_m: float = 0.002, relation_tol_deg: float = 0.1) -> Tuple[List[str], int]:
    """The table's lines and the number of problems (relation-error regressions, and
    cases ok in A but not in B)."""
    ca = {c["name"]: c for c in a["cases"]}
    cb = {c["name"]: c for c in b["cases"]}
    names = cases or list(dict.fromkeys([*ca, *cb]))
    la, lb = a.get("label", "A"), b.get("label", "B")
    lines = [f"A = {la}{' (quick)' if a.get('quick') else ''}, B = {lb}{' (quick)' if b.get('quick') else ''}", ""]
    if a.get("quick") != b.get("quick"):
        lines += ["warning: one run is --quick and the other is not; the numbers are not comparable", ""]
    if a.get("machine") != b.get("machine"):
        lines += [f"warning: different machines: {a.get('machine')} / {b.get('machine')}", ""]
    lines += ["| case | metric | A | B | change | note |", "|---|---|---|---|---|---|"]
    relation_tol = {"relation_error_m": relation_tol_m, "relation_error_deg": relation_tol_deg}
    problems = 0
    for name in names:
        ra, rb = ca.get(name), cb.get(name)
        if ra is None or rb is None:
            lines.append(f"| {name} | (case) | {'-' if ra is None else ra['status']} | {'-' if rb is None else rb['status']} | | only in {'B' if ra is None else 'A'} |")
            continue
        if ra["status"] != rb["status"] or ra.get("particles") != rb.get("particles"):
            bad = ra["status"] == "ok" and rb["status"] != "ok"
            problems += bad
            lines.append(f"| {name} | status, particles | {ra['status']}, {ra.get('particles')} | {rb['status']}, {rb.get('particles')} | "
                         f"| {'**' + rb['status'].upper() + '**' if bad else ''} |")
        ma, mb = ra.get("metrics", {}), rb.get("metrics", {})
        for key, label, unit, better in METRICS:
            va, vb = ma.get(key), mb.get(key)
            if va is None and vb is None:
                continue
            if va == vb and not show_all:
                continue
            pct = change(va, vb)
            text, regressed = note(key, better, va, vb, pct, noise_pct, relation_tol)
            problems += regressed
            shown_pct = "-" if pct is None else f"{pct:+.1f}%"
            lines.append(f"| {name} | {label} | {show(va, unit)} | {show(vb, unit)} | {shown_pct} | {text} |")
    return lines, problems


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("a", type=Path, metavar="A.json", help="the baseline (bench/suite.py --json)")
    p.add_argument("b", type=Path, metavar="B.json", help="the run to compare with it")
    p.add_argument("--cases", nargs="+", metavar="NAME", help="only these cases (default: all in either file)")
    p.add_argument("--all", action="store_true", help="also the metrics that are equal on both sides")
    p.add_argument("--noise", type=float, default=5.0, metavar="PCT", help="changes below this are not marked (default 5)")
    p.add_argument("--relation-tolerance-m", type=float, default=0.002, metavar="M",
                   help="a relation error must grow by more than this to be a regression (default 0.002)")
    p.add_argument("--relation-tolerance-deg", type=float, default=0.1, metavar="DEG",
                   help="the same for the rotational relation error (default 0.1)")
    p.add_argument("--check", action="store_true", help="exit 1 on a relation-error regression or a case no longer ok")
    args = p.parse_args(argv)
    lines, problems = compare(load(args.a), load(args.b), args.cases, args.all, args.noise, args.relation_tolerance_m,
                              args.relation_tolerance_deg)
    print("\n".join(lines))
    if problems:
        print(f"\n{problems} problem(s): relation-error regressions or cases no longer ok", file=sys.stderr)
    return 1 if args.check and problems else 0


if __name__ == "__main__":
    sys.exit(main())
