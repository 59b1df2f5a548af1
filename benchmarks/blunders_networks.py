"""The default solve of synthetic networks (solver.simulate) against the wrong marks
of issue 10: two ids swapped on a photo, x and y swapped on a photo, one mark
moved by 600 px (scaled to the image width: 600 px of a 1500 px image).

    python benchmarks/blunders_networks.py [--seeds 0 5] [--ten]

Networks: Hattori & Myint's 10 convergent photos (c x0 y0 k1 estimated), a 20-photo
planar ring, a 20-photo ring with relief, a 40-photo aerial block (flat terrain,
many two-ray points) and a 28-photo facade; per seed 6 cases (2 of each kind, on
seeded photos and marks), every solve from our own approximation.

A case passes when the solve converges; the wrong marks are flagged or screened
(or the photo with x and y swapped is left unoriented, or the point a wrong
mark leaves unpositioned is named); no point of the solution lies more than 3
of its standard deviations from the clean network's (after a similarity); and
at most 0.5 % of the marks are flagged beyond the clean network's flags.
Prints a table per network and the cases that did not pass.

``--ten``: instead, per seed two cases of 10 % wrong marks: clicked anywhere in
the image, and 5-40 px off (scaled to the image width).  A case passes when the
solve converges; at least 90 % of the wrong marks are out (flagged, screened,
on a photo left unoriented or a point named unpositioned); no point lies more
than TEN_SIGMAS of its standard deviations from the clean network's, of those
with three rays or more in the solution (on a point of two rays a mark moved
along its epipolar line cannot be seen: the aerial block has 40 % of its points
on two photos); and at most 0.5 % of the good marks are flagged beyond the
clean network's flags.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from solver import simulate, solve  # noqa: E402
from solver.geometry.similarity import similarity_transform  # noqa: E402

NETWORKS = {
    "hattori": lambda s: simulate.hattori_convergent(rng=s, estimate=("c", "x0", "y0", "k1")),
    "planar ring": lambda s: simulate.ring_network(20, 120, planar=True, rng=s),
    "ring": lambda s: simulate.ring_network(20, 150, sigma_px=0.3, rng=s),
    "aerial": lambda s: simulate.aerial_block(rng=s),
    "facade": lambda s: simulate.facade_network(rng=s),
}
MAX_SIGMAS = 3.0
FALSE = 0.005
TEN_SIGMAS = 5.0
HIT = 0.9


def cases(P, seed):
    mk = P.marks
    g = np.random.default_rng(seed + 10)
    for t in range(6):
        i = int(g.integers(P.n_photos))
        sel = np.flatnonzero(mk.photo == i)
        if t % 3 == 2:
            k = int(g.choice(sel))
            yield "600 px", i, simulate.with_marks_moved(P, [k], [600 * P.cameras[0].width_px / 1500, 0.0]), {k}
        elif t % 3 == 1:
            yield "x and y swapped", i, simulate.with_xy_swapped(P, i)[0], set(sel.tolist())
        else:
            a, b = g.choice(sel, 2, replace=False)
            yield "ids swapped", i, simulate.with_ids_swapped(P, a, b), {int(a), int(b)}


def ten_cases(P, seed):
    """The --ten cases: (kind, project, wrong marks)."""
    Q, inj = simulate.with_marks_anywhere(P, 0.1, 700 + seed)
    yield "10 % anywhere", Q, set(np.flatnonzero(inj).tolist())
    sc = P.cameras[0].width_px / 1500
    Q, inj = simulate.with_random_blunders(P, 0.1, (5 * sc, 40 * sc), 800 + seed)
    yield "10 % 5-40 px", Q, set(np.flatnonzero(inj).tolist())


def judge_ten(P, Q, clean, r, wrong):
    """(passed, why not) of a --ten case."""
    if not r.converged:
        return False, r.message
    fl = {f["mark"] for f in r.flagged}
    out = fl | {s["mark"] for s in r.screened}
    named = np.isin(Q.marks.point, [P.point_index(p) for p in r.unpositioned])
    unor = np.isin(Q.marks.photo, [i for i, ph in enumerate(P.photos) if ph.id in r.unoriented])
    out |= set(np.flatnonzero(named | unor).tolist())
    hit = len(out & wrong) / max(len(wrong), 1)
    ok = r.point_ok & clean.point_ok
    s, R, t = similarity_transform(r.xyz[ok], clean.xyz[ok])
    # (a point left with two rays has no redundancy: a wrong mark on it cannot be seen)
    tested = ok & (np.bincount(Q.marks.point[r.used_marks], minlength=P.n_points) >= 3)
    tested &= np.nanmax(clean.xyz_std, axis=1) > 0  # (fixed control: no deviation to measure by)
    dev = np.linalg.norm(s * r.xyz[tested] @ R.T + t - clean.xyz[tested], axis=1) / np.nanmax(clean.xyz_std[tested],
                                                                                               axis=1)
    extra = len(fl - wrong - {f["mark"] for f in clean.flagged}) / (len(P.marks) - len(wrong))
    why = []
    if hit < HIT:
        why.append(f"{100 * hit:.0f} % of the wrong marks out")
    if dev.max() >= TEN_SIGMAS:
        why.append(f"a point {dev.max():.1f} sigmas off")
    if extra > FALSE:
        why.append(f"{100 * extra:.2f} % more flags")
    return not why, ", ".join(why)


def judge(P, Q, clean, r, kind, photo, wrong):
    """(passed, why not)."""
    if not r.converged:
        return False, r.message
    fl = {f["mark"] for f in r.flagged}
    scr = {s["mark"] for s in r.screened}
    named_points = {j for j in range(P.n_points) if P.point_ids[j] in r.unpositioned}
    found = all(k in fl or k in scr or Q.marks.point[k] in named_points for k in wrong)
    if kind == "x and y swapped":
        found = found or (P.photos[photo].id in r.unoriented and not r.used_marks[list(wrong)].any())
    ok = r.point_ok & clean.point_ok
    s, R, t = similarity_transform(r.xyz[ok], clean.xyz[ok])
    dev = np.linalg.norm(s * r.xyz[ok] @ R.T + t - clean.xyz[ok], axis=1) / np.nanmax(clean.xyz_std[ok], axis=1)
    extra = len(fl - wrong - {f["mark"] for f in clean.flagged}) / len(P.marks)
    why = []
    if not found:
        why.append("a wrong mark is used")
    if dev.max() >= MAX_SIGMAS:
        why.append(f"a point {dev.max():.1f} sigmas off")
    if extra > FALSE:
        why.append(f"{100 * extra:.2f} % more flags")
    return not why, ", ".join(why)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", nargs=2, type=int, default=[0, 5], metavar=("FIRST", "END"))
    ap.add_argument("--ten", action="store_true", help="10 %% wrong marks instead (see the docstring)")
    a = ap.parse_args(argv)
    rows, failed = [], []
    for name, make in NETWORKS.items():
        t0 = time.perf_counter()
        n = passed = 0
        for seed in range(*a.seeds):
            P, _ = make(seed)
            clean = solve(P)
            todo = ([(kind, None, Q, wrong) for kind, Q, wrong in ten_cases(P, seed)] if a.ten
                    else list(cases(P, seed)))
            for kind, photo, Q, wrong in todo:
                n += 1
                try:
                    r = solve(Q)
                    ok, why = judge_ten(P, Q, clean, r, wrong) if a.ten else judge(P, Q, clean, r, kind, photo, wrong)
                except Exception as e:  # (a ProjectError says what is wrong; anything else is a defect)
                    ok, why = False, f"{type(e).__name__}: {e}"
                passed += ok
                if not ok:
                    on = "" if photo is None else f" on photo {P.photos[photo].id}"
                    failed.append(f"{name}, seed {seed}, {kind}{on}: {why}")
        rows.append((name, n, passed, time.perf_counter() - t0))
    print("| network | cases | passed | s |")
    print("| --- | --- | --- | --- |")
    for name, n, passed, dt in rows:
        print(f"| {name} | {n} | {passed} | {dt:.0f} |")
    for f in failed:
        print("not passed:", f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
