"""The default solve of the bundled sample against the wrong marks a user makes,
case by case, with the rules of issue 10: check points within CHECK_MM of
sample/truth.json and c within C_MM, the injected blunders flagged (at least
90 %, a mark outside the image counts: it is never used, and so do the marks of
a point named unpositioned because its rays do not meet) with at most 0.5 %
false alarms.

    python benchmarks/blunders_sample.py [--free] [--quick] [FAMILY ...]

Families (the marks are the sample's 284):
  600       every mark moved by 600 px (+x, +y, and 600 px diagonally)
  swap      two point ids swapped on a photo: 250 random pairs (seeded)
  xy        x and y swapped on one photo, every photo (the check points need
            two photos besides it: where one is seen on just one other, it
            cannot be positioned, which is reported, not counted)
  ten       10 % of the marks 5-40 px off in a random direction, seeds 0-79
            (a point with two of its three rays wrong cannot be told: those
            cases may miss or falsely flag a mark of it)
  anywhere  10 % of the marks clicked anywhere in their image (uniform, so they
            stay inside it), seeds 500-519
  sizes     10 % of the marks 1-3, 3-8, 40-200 and 200-1200 px off, seeds
            1000-1019 each

``--free``: without control (check points compared after a similarity of the
points to the truth, fitted again without the points far off).  ``--quick``: a tenth of the cases.  Prints a table (per
family: cases, passed, the worst check point and c errors, the lowest share
flagged, the highest false-alarm share) and the cases that did not pass.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from solver import read_project, simulate, solve  # noqa: E402
from solver.geometry.similarity import similarity_transform  # noqa: E402

CHECK_MM = 0.1
C_MM = 0.01
HIT = 0.9
FALSE = 0.005


def cases(P, family, quick):
    """(label, project, injected mask, whether the flags are counted) of a family."""
    mk = P.marks
    n = len(mk.xy_px)
    g = np.random.default_rng(123)
    step = 10 if quick else 1
    if family == "600":
        for k in range(0, n, step):
            for d in ((600.0, 0.0), (0.0, 600.0), (-424.0, 424.0)):
                yield f"mark {k} moved {d}", simulate.with_marks_moved(P, [k], d), np.isin(np.arange(n), [k]), True
    elif family == "swap":
        for t in range(250):
            i = int(g.integers(P.n_photos))
            a, b = g.choice(np.flatnonzero(mk.photo == i), 2, replace=False)
            if t % step:
                continue
            yield (f"ids of marks {a} and {b} swapped on {P.photos[i].id}", simulate.with_ids_swapped(P, a, b),
                   np.isin(np.arange(n), [a, b]), True)
    elif family == "xy":
        for i in range(P.n_photos):
            Q, sel = simulate.with_xy_swapped(P, i)
            yield f"x and y swapped on {P.photos[i].id}", Q, np.isin(np.arange(n), sel), False
    elif family == "ten":
        for seed in range(0, 80, step):
            Q, injected = simulate.with_random_blunders(P, 0.1, (5, 40), seed)
            yield f"10 % blunders, seed {seed}", Q, injected, True
    elif family == "anywhere":
        for seed in range(500, 520, step):
            Q, injected = simulate.with_marks_anywhere(P, 0.1, seed)
            yield f"10 % clicked anywhere, seed {seed}", Q, injected, True
    elif family == "sizes":
        for px in ((1, 3), (3, 8), (40, 200), (200, 1200)):
            for seed in range(1000, 1020, step):
                Q, injected = simulate.with_random_blunders(P, 0.1, px, seed)
                yield f"10 % {px[0]}-{px[1]} px off, seed {seed}", Q, injected, True


def judge(P, truth, r, injected, count_flags, free):
    """(passed, check point error mm, c error mm, share flagged, false-alarm share)."""
    txyz = np.array([truth["points"].get(pid, {}).get("xyz", [np.nan] * 3) for pid in P.point_ids], float)
    X = r.xyz
    if free:  # into the truth's frame by a similarity of the points (again without those far off)
        ok = r.point_ok & np.all(np.isfinite(txyz), axis=1)
        for _ in range(2):
            s, R, t = similarity_transform(X[ok], txyz[ok])
            e = np.linalg.norm(s * X @ R.T + t - txyz, axis=1)
            ok &= e <= 5 * np.median(e[ok])
        X = s * X @ R.T + t
    cps = P.checkpoints.point
    seen = r.point_ok[cps]
    ck = float(np.max(1000 * np.linalg.norm(X[cps[seen]] - txyz[cps[seen]], axis=1))) if seen.any() else np.nan
    dc = abs(float(r.camera_params[0, 0]) - truth["camera"]["c_mm"])
    flagged = {f["mark"] for f in r.flagged}
    outside = {s["mark"] for s in r.screened if "outside" in s["reason"]}
    # a point whose rays do not meet (two of three marks wrong) is named and not used, none of its
    # marks flagged (which are wrong cannot be told)
    apart = {P.point_index(p) for p, why in r.unpositioned.items() if "do not meet" in why}
    apart = set(np.flatnonzero(np.isin(P.marks.point, list(apart))).tolist())
    inj = set(np.flatnonzero(injected).tolist())
    hit = len((flagged | outside | apart) & inj) / max(len(inj), 1)
    false = len(flagged - inj) / (len(injected) - len(inj))
    # a check point the wrong photo leaves with one ray cannot be positioned: said, not counted
    unseen_ok = seen.all() or all(P.point_ids[j] in r.unpositioned for j in cps[~seen])
    passed = bool(r.converged and (np.isnan(ck) or ck < CHECK_MM) and unseen_ok and dc < C_MM
                  and (hit >= HIT or not count_flags) and false <= FALSE)
    return passed, ck, dc, hit, false


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("families", nargs="*", default=["600", "swap", "xy", "ten", "anywhere", "sizes"])
    ap.add_argument("--free", action="store_true", help="solve without control")
    ap.add_argument("--quick", action="store_true", help="a tenth of the cases")
    a = ap.parse_args(argv)
    P = read_project(str(REPO / "sample"))
    truth = json.loads((REPO / "sample" / "truth.json").read_text(encoding="utf-8"))
    opts = {"no_control": True} if a.free else {}
    rows, failed = [], []
    for fam in a.families:
        t0 = time.perf_counter()
        res = []
        for label, Q, injected, count in cases(P, fam, a.quick):
            try:
                r = solve(Q, **opts)
            except Exception as e:  # (a ProjectError says what is wrong; anything else is a defect)
                failed.append(f"{fam}: {label}: {type(e).__name__}: {e}")
                res.append((False, np.nan, np.nan, 0.0, 0.0, count))
                continue
            j = judge(P, truth, r, injected, count, a.free)
            res.append(j + (count,))
            if not j[0]:
                failed.append(f"{fam}: {label}: converged {r.converged}, check points {j[1]:.3f} mm, "
                              f"c {j[2]:.4f} mm, flagged {100 * j[3]:.0f} %, false alarms {100 * j[4]:.2f} %")
        arr = np.array([x[1:5] for x in res], float)
        hits = [x[3] for x in res if x[5]]
        rows.append((fam, len(res), sum(x[0] for x in res), np.nanmax(arr[:, 0]), np.nanmax(arr[:, 1]),
                     min(hits) if hits else np.nan, float(np.max(arr[:, 3])), time.perf_counter() - t0))
    print(f"sample{' without control' if a.free else ''}: default solve against wrong marks")
    print("| family | cases | passed | worst check point mm | worst c mm | lowest flagged | most false alarms | s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for fam, n, ok, ck, dc, hit, fa, dt in rows:
        hit_s = "-" if np.isnan(hit) else f"{100 * hit:.0f} %"
        print(f"| {fam} | {n} | {ok} | {ck:.3f} | {dc:.4f} | {hit_s} | {100 * fa:.2f} % | {dt:.0f} |")
    for f in failed:
        print("not passed:", f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
