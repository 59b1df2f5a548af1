"""Live solving: how long a re-solve takes after one change of the marks.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_live.py [--photos 50] [--points 40] [--repeat 7]

The network: ``solver.simulate.ring_network`` with 50 photos and 40 points
(about 2,000 marks, c x0 y0 k1 k2 estimated).  From the full solution of the
project less one change, the change is made and :func:`solver.live.resolve`
runs (warm start from the last solution, at most LIVE_ITERATIONS iterations,
precision and blunder detection deferred).  Cases: a new mark of a solved
point, a mark moved by 2 px, a deleted mark, the second ray of a new point
(intersected first), and, for comparison, the cold start a new photo causes
and the full solve.  "dev/sigma" compares the live solution with the same
start adjusted to convergence (same datum): the largest difference of a
point coordinate in units of that coordinate's standard deviation.  Times are the best and the median of
``--repeat`` runs (a loaded machine is noisy: the best is the figure).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from solver import live, pipeline, simulate  # noqa: E402
from solver.project import Marks  # noqa: E402

GOAL_S = 0.1


def without(P, drop):
    keep = np.ones(len(P.marks), bool)
    keep[drop] = False
    return P.with_marks(P.marks.subset(keep))


def moved(P, k, d_px):
    xy = P.marks.xy_px.copy()
    xy[k] += d_px
    return P.with_marks(Marks(P.marks.photo, P.marks.point, xy, P.marks.sigma_px))


def timed(fn, repeat):
    ts, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return min(ts), float(np.median(ts)), out


def deviation(r, ref, std):
    ok = r.point_ok & ref.point_ok & np.all(np.isfinite(std), axis=1)
    if not ok.any():
        return float("nan")
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.abs(r.xyz[ok] - ref.xyz[ok]) / std[ok]
    return float(np.nanmax(d))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--photos", type=int, default=50)
    ap.add_argument("--points", type=int, default=40)
    ap.add_argument("--repeat", type=int, default=7)
    a = ap.parse_args(argv)
    P, _truth = simulate.ring_network(a.photos, a.points, sigma_px=0.3, rng=3,
                                      estimate=("c", "x0", "y0", "k1", "k2"))
    m = P.marks
    rng = np.random.default_rng(0)
    full_s, _, full = timed(lambda: pipeline.solve(P), max(1, a.repeat // 3))
    print(f"network: {P.n_photos} photos, {P.n_points} points, {len(m)} marks; full solve "
          f"(approximation, adjustment, precision, blunders) {full_s:.3f} s, sigma0 {full.sigma0:.3f}")
    rows = []

    # 1. a new mark of a solved point on an oriented photo
    k = int(rng.integers(len(m)))
    before = pipeline.solve(without(P, [k]))
    rows.append(("new mark of a solved point", P, before))
    # 2. a mark moved by 2 px
    k2 = int(rng.integers(len(m)))
    rows.append(("mark moved by 2 px", moved(P, k2, (2.0, -1.0)), full))
    # 3. a deleted mark
    rows.append(("mark deleted", without(P, [k2]), full))
    # 4. the second ray of a new point: the point has been marked on one photo only before
    j = int(P.marks.point[k])
    of_j = np.flatnonzero(m.point == j)
    before4 = pipeline.solve(without(P, of_j[1:]))
    P4 = without(P, of_j[2:])
    rows.append(("second ray of a new point", P4, before4))
    # 5. a photo that can now be oriented (cold start: the approximation)
    i = 0
    of_i = np.flatnonzero(m.photo == i)
    before5 = pipeline.solve(without(P, of_i))
    P5 = without(P, of_i[live.MIN_PHOTO_MARKS:])
    rows.append(("new photo reaches 5 marks (cold)", P5, before5))

    print()
    print(f"| change | start | iterations | best (ms) | median (ms) | goal {GOAL_S * 1000:.0f} ms | dev/sigma | converged |")
    print("| --- | --- | ---: | ---: | ---: | --- | ---: | --- |")
    for name, proj, prev in rows:
        best, med, r = timed(lambda: live.resolve(proj, prev), a.repeat)
        # the same network adjusted to convergence from the same start (same datum), with precision
        ref = live.resolve(proj, prev, max_iterations=100)
        ref_std = full.xyz_std
        ok = "yes" if best < GOAL_S else ("n/a (cold)" if r.live["start"] == "cold" else "NO")
        print(f"| {name} | {r.live['start']} | {r.iterations} | {1000 * best:.1f} | {1000 * med:.1f} | {ok} | "
              f"{deviation(r, ref, ref_std):.3f} | {r.converged} |")
    print()
    print("warm: previous photos, points and camera parameters by id, new points intersected, at most "
          f"{live.LIVE_ITERATIONS} iterations, no precision, no blunder detection; dev/sigma: largest |live - full| "
          "point coordinate (the same start adjusted to convergence) in units of its standard deviation")


if __name__ == "__main__":
    main()
