"""Agreement of this solver with reference fingerprints (benchmarks/fingerprint.py)
in what must not change where there are no blunders: sigma0 and the camera
parameters (and, with ``--all``, every number).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/agreement.py /work/fp/1-rodrigues --rtol 1e-6

A camera parameter whose value is small against its standard deviation (k2,
p1, p2 of a ring: |p| ~ sigma) can differ from the reference by more than
``--rtol`` relative only because the reference itself stopped that far from
the optimum (the iteration stops when the cost no longer decreases: a change of
a millionth of a sigma in a flat direction); ``--sigma-tol`` (default 1e-5)
accepts a difference below that many of the parameter's standard deviations,
and the worst difference in sigmas is printed beside the relative one.

Every fingerprint project is solved twice: as the default solve does (flagged
marks excluded) and with ``keep_flagged=True`` (every mark kept: the
least-squares solution an older reference holds).  Projects whose default solve
flags nothing must agree in both; the others in the kept solve, or, when the
reference itself left its flagged marks out (references written since the
blunder handling ends in a clean solution), in the default solve, whose flagged
marks are then compared too.  Prints one
line per project and exits 1 when a difference exceeds ``--rtol``.  Iteration
counts and messages are printed, not compared (a sounder convergence test may
stop one iteration earlier or later).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import fingerprint  # noqa: E402

KEYS = ("sigma0", "cameras")
SKIP = {"std", "correlation"}  # statistics of the parameters: compared with --all only


def _pick(d, everything):
    if everything:
        return {k: v for k, v in d.items() if k not in ("iterations", "message", "timing_s", "warnings")}
    out = {k: d[k] for k in KEYS if k in d}
    out["cameras"] = {cid: {k: v for k, v in cam.items() if k not in SKIP} for cid, cam in out.get("cameras", {}).items()}
    return out


def _worst_in_sigmas(ref: dict, new: dict) -> float:
    """The largest difference of a camera parameter in units of its (reference) standard deviation."""
    worst = 0.0
    for cid, cam in ref.get("cameras", {}).items():
        std = cam.get("std", {})
        for k, sd in std.items():
            b = new.get("cameras", {}).get(cid, {}).get(k)
            if b is not None and cam.get(k) is not None and sd:
                worst = max(worst, abs(cam[k] - b) / sd)
    return worst


def _worst_relative(ref: dict, new: dict, rtol: float, sigma_tol: float) -> float:
    """The largest relative difference of sigma0 and of the camera parameters that are
    not within ``sigma_tol`` of their standard deviation."""
    worst = abs(ref["sigma0"] - new["sigma0"]) / abs(ref["sigma0"]) if ref.get("sigma0") else 0.0
    for cid, cam in ref.get("cameras", {}).items():
        std = cam.get("std", {})
        for k, v in cam.items():
            b = new.get("cameras", {}).get(cid, {}).get(k)
            if not isinstance(v, (int, float)) or b is None or v == b:
                continue
            if std.get(k) and abs(v - b) <= sigma_tol * std[k]:
                continue
            worst = max(worst, abs(v - b) / max(abs(v), abs(b)))
    return worst


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("reference", help="folder of reference fingerprints (fingerprint.py write)")
    ap.add_argument("--rtol", type=float, default=1e-6)
    ap.add_argument("--sigma-tol", type=float, default=1e-5,
                    help="camera parameters also agree within this many of their standard deviations")
    ap.add_argument("--all", action="store_true", help="compare every number, not only sigma0 and the cameras")
    a = ap.parse_args(argv)
    status = 0
    for name, make in fingerprint._projects().items():
        f = Path(a.reference) / f"{name}.json"
        if not f.exists():
            print(f"{name}: no reference")
            continue
        ref = json.loads(f.read_text())
        project, options = make()
        default = fingerprint._result_json(project, options)
        kept = fingerprint._result_json(project, dict(options, keep_flagged=True))
        # a reference that left its flagged marks out (the default since the blunder handling ends
        # in a clean solution) is compared with the default solve: the same marks flagged, the same
        # clean solution; an older one (flags kept) with the least-squares solution of every mark
        excluded = any(f.get("excluded") for f in ref.get("flagged", []))
        rows = [("default", default)] if excluded else (
            [("kept", kept)] + ([("default", default)] if not default.get("flagged") else []))
        for label, d in rows:
            diffs = []
            worst = fingerprint._diff(_pick(ref, a.all), _pick(d, a.all), "", diffs)
            if label == "default" and excluded:
                marks = sorted(f["mark"] for f in ref.get("flagged", []))
                if marks != sorted(f["mark"] for f in d.get("flagged", [])):
                    worst = math.inf
                    diffs.insert(0, "flagged marks differ")
            in_sigma = _worst_in_sigmas(ref, d)
            rel_other = _worst_relative(ref, d, a.rtol, a.sigma_tol)
            ok = worst <= a.rtol or (rel_other <= a.rtol and in_sigma <= a.sigma_tol)
            status |= 0 if ok else 1
            print(f"{name:20s} {label:8s} largest relative difference {worst:.2e}, cameras in sigmas "
                  f"{in_sigma:.1e}"
                  f"{'' if ok else '  FAIL'}  (iterations {ref.get('iterations')} -> {d.get('iterations')}, "
                  f"flagged {len(ref.get('flagged', []))} -> {len(d.get('flagged', []))}"
                  f"{'' if label == 'kept' else ' excluded'})")
            for line in diffs[:4] if not ok or math.isinf(worst) else []:
                print("    " + line)
    return status


if __name__ == "__main__":
    sys.exit(main())
