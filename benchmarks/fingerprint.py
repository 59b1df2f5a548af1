"""Result fingerprints: solve a fixed set of reference projects and write each
result JSON, so that two versions of the solver can be compared number by number.

    .venv/bin/python benchmarks/fingerprint.py write OUT_DIR          # solve and write OUT_DIR/<name>.json
    .venv/bin/python benchmarks/fingerprint.py compare OLD_DIR NEW_DIR [--rtol 0] [--keys sigma0 cameras]

``compare`` prints, per project, the largest relative difference of any number
(0 means bit for bit) and the first differing keys; it exits 1 when a
difference exceeds ``--rtol`` or a key is missing.  Timings are left out.

The projects: the bundled sample (with control, and as a free network), camcal
(../shared, fixed control, free network), and synthetic networks from
solver.simulate (Hattori's convergent calibration, a 3-D ring, a planar ring,
an aerial block in map coordinates, a ring with 3 % blunders).  The shared ones
are skipped with a message when ../shared is missing.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
SHARED = REPO.parent / "shared"


def _projects():
    from solver import read_project, simulate

    out = {}
    out["sample"] = lambda: (read_project(str(REPO / "sample")), {})
    out["sample-free"] = lambda: (read_project(str(REPO / "sample")), {"no_control": True})
    if (SHARED / "data" / "camcal").is_dir():
        out["camcal"] = lambda: (read_project(str(SHARED / "data" / "camcal")), {})
        out["camcal-free"] = lambda: (read_project(str(SHARED / "data" / "camcal")), {"no_control": True})
    else:
        print(f"fingerprint: {SHARED} not found: camcal skipped", file=sys.stderr)
    out["hattori-calibration"] = lambda: (simulate.hattori_convergent(
        sigma_px=0.5, rng=3, estimate=("c", "x0", "y0", "k1", "k2", "p1", "p2"))[0], {})
    out["ring-3d"] = lambda: (simulate.ring_network(24, 150, rng=5)[0], {})
    out["ring-planar"] = lambda: (simulate.ring_network(20, 120, planar=True, rng=6)[0], {})
    out["aerial"] = lambda: (simulate.aerial_block(3, 8, rng=7)[0], {})
    out["ring-blunders"] = lambda: (simulate.ring_network(24, 150, rng=8, blunder_fraction=0.03)[0], {})
    return out


def _result_json(project, options) -> dict:
    from solver import solve

    result = solve(project, **options)
    d = result.to_dict()
    d.pop("timing_s", None)
    if result.residuals_px is not None:
        d["residuals_px"] = [[None if not math.isfinite(v) else float(v) for v in row]
                             for row in np.asarray(result.residuals_px, float)]
    return d


def write(out_dir: str, only=None) -> None:
    os.makedirs(out_dir, exist_ok=True)
    for name, make in _projects().items():
        if only and name not in only:
            continue
        project, options = make()
        d = _result_json(project, options)
        with open(os.path.join(out_dir, name + ".json"), "w", encoding="utf-8") as f:
            json.dump(d, f, indent=0, sort_keys=True)
        print(f"{name}: sigma0 {d.get('sigma0')}, {len(d.get('flagged', []))} flagged", file=sys.stderr)


def _diff(a, b, path, out):
    """Largest relative difference; appends differing paths to ``out``."""
    if isinstance(a, dict) and isinstance(b, dict):
        worst = 0.0
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                out.append(f"{path}/{k}: only in {'new' if k in b else 'old'}")
                worst = math.inf
                continue
            worst = max(worst, _diff(a[k], b[k], f"{path}/{k}", out))
        return worst
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.append(f"{path}: length {len(a)} -> {len(b)}")
            return math.inf
        worst = 0.0
        for i, (x, y) in enumerate(zip(a, b)):
            worst = max(worst, _diff(x, y, f"{path}[{i}]", out))
        return worst
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        if a == b:
            return 0.0
        rel = abs(a - b) / max(abs(a), abs(b), 1e-300)
        out.append(f"{path}: {a!r} -> {b!r} (rel {rel:.2e})")
        return rel
    if a != b:
        out.append(f"{path}: {a!r} -> {b!r}")
        return math.inf
    return 0.0


def _select(d: dict, keys) -> dict:
    """Only the given top-level keys (and, for "cameras", only the parameter values)."""
    if not keys:
        return d
    out = {k: d.get(k) for k in keys}
    if "cameras" in out and isinstance(out["cameras"], dict):
        out["cameras"] = {c: {k: v for k, v in cam.items() if k not in ("std", "correlation")}
                          for c, cam in out["cameras"].items()}
    return out


def compare(old_dir: str, new_dir: str, rtol: float = 0.0, keys=None) -> int:
    status = 0
    for f in sorted(Path(old_dir).glob("*.json")):
        g = Path(new_dir) / f.name
        if not g.exists():
            print(f"{f.stem}: missing in {new_dir}")
            status = 1
            continue
        diffs = []
        worst = _diff(_select(json.loads(f.read_text()), keys), _select(json.loads(g.read_text()), keys), "", diffs)
        ok = worst <= rtol
        status |= 0 if ok else 1
        print(f"{f.stem:22s} largest relative difference {worst:.3g}{'' if ok else '  FAIL'}")
        for line in diffs[:6]:
            print("    " + line)
        if len(diffs) > 6:
            print(f"    ... {len(diffs) - 6} more")
    return status


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("write")
    w.add_argument("out")
    w.add_argument("--only", nargs="*")
    c = sub.add_parser("compare")
    c.add_argument("old")
    c.add_argument("new")
    c.add_argument("--rtol", type=float, default=0.0)
    c.add_argument("--keys", nargs="*", help="compare only these top-level keys (e.g. sigma0 cameras)")
    a = ap.parse_args(argv)
    if a.cmd == "write":
        write(a.out, a.only)
        return 0
    return compare(a.old, a.new, a.rtol, a.keys)


if __name__ == "__main__":
    sys.exit(main())
