"""Agreement of this solver with reference fingerprints (benchmarks/fingerprint.py)
in what must not change where there are no blunders: sigma0 and the camera
parameters (and, with ``--all``, every number).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/agreement.py /work/fp/1-rodrigues --rtol 1e-6

Every fingerprint project is solved twice: as the default solve does (flagged
marks excluded) and with ``keep_flagged=True`` (every mark kept: the
least-squares solution the reference holds).  Projects whose default solve
flags nothing must agree in both; the others in the kept solve.  Prints one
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("reference", help="folder of reference fingerprints (fingerprint.py write)")
    ap.add_argument("--rtol", type=float, default=1e-6)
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
        rows = [("kept", kept)] + ([("default", default)] if not default.get("flagged") else [])
        for label, d in rows:
            diffs = []
            worst = fingerprint._diff(_pick(ref, a.all), _pick(d, a.all), "", diffs)
            ok = worst <= a.rtol
            status |= 0 if ok else 1
            print(f"{name:20s} {label:8s} largest relative difference {worst:.2e}"
                  f"{'' if ok else '  FAIL'}  (iterations {ref.get('iterations')} -> {d.get('iterations')}, "
                  f"flagged {len(ref.get('flagged', []))} -> {len(d.get('flagged', []))}"
                  f"{'' if label == 'kept' else ' excluded'})")
            for line in diffs[:4] if not ok or math.isinf(worst) else []:
                print("    " + line)
    return status


if __name__ == "__main__":
    sys.exit(main())
