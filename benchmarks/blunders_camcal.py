"""The default solve of camcal (the real 21-photo calibration in ../shared/data/camcal)
against the wrong marks of issue 10, judged against camcal's own clean solve
(it has no truth): the wrong marks out (at least 90 %: flagged, screened or on
a point named unpositioned), at most 0.5 % of the good marks flagged beyond the
clean solve's flags, c within C_SIGMAS of its standard deviations and every
point of three rays or more within POINT_SIGMAS of its own of the clean
solve's (the control is fixed: no similarity).

    python benchmarks/blunders_camcal.py [FAMILY ...]
    CAMCAL_DIR=DIR python benchmarks/blunders_camcal.py     # a variant of camcal's tables

camcal's control is the calibration sheet's four corners at their nominal
coordinates, held fixed; the photos put any one of them 2.6 mm (30 sigmas) off
the plane of the other three (the sheet is not flat: 1003 above it, or 1001
below it, the same twist).  Which corner is wrong cannot be told: the clean
solve flags 20 of 1003's 21 marks, and the misfit left on the other corners'
marks is what a change of the marks tips over, flagging another corner's en
bloc.  With one corner as a tie point (a copy of the tables without its control
row, given as CAMCAL_DIR) every case passes, with 1001 or with 1003 alike.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from collections import Counter
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from solver import read_project, simulate, solve  # noqa: E402
from solver.project import replace  # noqa: E402

CAMCAL = Path(os.environ.get("CAMCAL_DIR", str(REPO / ".." / "shared" / "data" / "camcal")))
HIT = 0.9
FALSE = 0.005
C_SIGMAS = 3.0
POINT_SIGMAS = 5.0


def cases(P, family):
    """(label, project, the wrong marks) of a family."""
    mk = P.marks
    n = len(mk.xy_px)
    g = np.random.default_rng(21)
    if family == "600":
        for k in g.choice(n, 20, replace=False):
            yield f"mark {k} 600 px", simulate.with_marks_moved(P, [int(k)], [600.0, 0.0]), {int(k)}
    elif family == "swap":
        for _ in range(20):
            i = int(g.integers(P.n_photos))
            a, b = g.choice(np.flatnonzero(mk.photo == i), 2, replace=False)
            pt = mk.point.copy()
            pt[a], pt[b] = pt[b], pt[a]
            yield f"photo {P.photos[i].id}: marks {a} and {b} swapped", P.with_marks(replace(mk, point=pt)), \
                {int(a), int(b)}
    elif family == "ten":
        for seed in range(10):
            Q, inj = simulate.with_random_blunders(P, 0.1, (5.0, 40.0), seed)
            yield f"10 % 5-40 px, seed {seed}", Q, set(np.flatnonzero(inj).tolist())
    elif family == "anywhere":
        for seed in range(10):
            Q, inj = simulate.with_marks_anywhere(P, 0.1, seed)
            yield f"10 % anywhere, seed {seed}", Q, set(np.flatnonzero(inj).tolist())
    else:
        raise SystemExit(f"unknown family {family!r}")


def judge(P, clean, r, wrong):
    """(passed, hit share, extra-flag share, c shift in sigmas, worst point in sigmas, why, extra flags)."""
    if not r.converged:
        return False, 0.0, 0.0, np.nan, np.nan, r.message, set()
    fl = {f["mark"] for f in r.flagged}
    named = np.isin(P.marks.point, [P.point_index(p) for p in r.unpositioned])
    out = fl | {s["mark"] for s in r.screened} | set(np.flatnonzero(named).tolist())
    hit = len(out & wrong) / max(len(wrong), 1)
    extra = fl - wrong - {f["mark"] for f in clean.flagged}
    share = len(extra) / (len(P.marks) - len(wrong))
    dc = abs(float(r.camera_params[0, 0] - clean.camera_params[0, 0])) / float(clean.camera_std[0, 0])
    rays = np.bincount(P.marks.point[r.used_marks], minlength=P.n_points)
    tested = r.point_ok & clean.point_ok & (rays >= 3) & (np.nanmax(clean.xyz_std, axis=1) > 0)
    dev = np.linalg.norm(r.xyz[tested] - clean.xyz[tested], axis=1) / np.nanmax(clean.xyz_std[tested], axis=1)
    worst = float(dev.max()) if len(dev) else 0.0
    why = []
    if hit < HIT:
        why.append(f"{100 * hit:.0f} % of the wrong marks out")
    if share > FALSE:
        why.append(f"{100 * share:.2f} % more flags")
    if dc >= C_SIGMAS:
        why.append(f"c {dc:.1f} sigmas off")
    if worst >= POINT_SIGMAS:
        why.append(f"a point {worst:.1f} sigmas off")
    return not why, hit, share, dc, worst, ", ".join(why), extra


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("families", nargs="*", default=["600", "swap", "ten", "anywhere"])
    a = ap.parse_args(argv)
    if not CAMCAL.is_dir():
        print(f"camcal is not there ({CAMCAL.resolve()}): this benchmark needs ../shared beside the repository")
        return 1
    P = read_project(str(CAMCAL))
    clean = solve(P)
    print(f"camcal: default solve against wrong marks (the clean solve: sigma0 {clean.sigma0:.4f}, "
          f"{len(clean.flagged)} flags, c {clean.camera_params[0, 0]:.5f} +- {clean.camera_std[0, 0]:.5f} mm)")
    print("| family | cases | passed | lowest share out | most extra flags | worst c shift (sigmas) "
          "| worst point (sigmas) | s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    failed = []
    for fam in a.families:
        t0 = time.perf_counter()
        res = []
        for label, Q, wrong in cases(P, fam):
            r = solve(Q)
            ok, hit, share, dc, worst, why, extra = judge(P, clean, r, wrong)
            res.append((ok, hit, share, dc, worst))
            if not ok:
                on = Counter(P.point_ids[P.marks.point[k]] for k in extra).most_common(3)
                failed.append(f"{fam}: {label}: {why}" + (f" (extra flags on points {on})" if on else ""))
        arr = np.array([x[1:] for x in res], float)
        print(f"| {fam} | {len(res)} | {sum(x[0] for x in res)} | {100 * np.nanmin(arr[:, 0]):.0f} % "
              f"| {100 * np.nanmax(arr[:, 1]):.2f} % | {np.nanmax(arr[:, 2]):.2f} | {np.nanmax(arr[:, 3]):.1f} "
              f"| {time.perf_counter() - t0:.0f} |")
    for f in failed:
        print("not passed:", f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
