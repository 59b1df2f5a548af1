"""Time and peak memory of the automatic approximation for 20, 200 and 600 photos.

    python benchmarks/bench_approximation.py [--quick]

Networks (solver.simulate): vertical aerial blocks in map coordinates (60 %/30 %
overlap) of 20, 200 and 600 photos, the largest with about 5 x 10^5 marks, and a
convergent ring of 200 photos; all without control, 1 % wrong marks.
Peak memory is that of Python allocations during approximate() (tracemalloc).
"""
from __future__ import annotations

import os
import sys
import time
import tracemalloc

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402

from solver import simulate  # noqa: E402
from solver.approximation import approximate  # noqa: E402


def networks(quick=False):
    yield "aerial 4 x 5", lambda: simulate.aerial_block(4, 5, points_per_photo=400, blunder_fraction=0.01)
    yield "aerial 10 x 20", lambda: simulate.aerial_block(10, 20, points_per_photo=600, blunder_fraction=0.01)
    yield "ring 200", lambda: simulate.ring_network(200, 400, blunder_fraction=0.01)
    if not quick:
        yield "aerial 20 x 30", lambda: simulate.aerial_block(20, 30, points_per_photo=800, blunder_fraction=0.01)


def main(argv=None):
    quick = "--quick" in (argv or sys.argv[1:])
    rows = []
    print(f"{'network':16} {'photos':>6} {'points':>7} {'marks':>8} {'oriented':>8} {'time s':>7} "
          f"{'peak MB':>8} {'rms px':>7} {'max dang':>8} {'screened':>8} {'caught':>6}")
    for name, make in networks(quick):
        project, truth = make()
        tracemalloc.start()
        t = time.perf_counter()
        r = approximate(project)
        dt = time.perf_counter() - t
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        dang, _ = simulate.project_truth_errors(r, truth)
        caught = np.isin(np.flatnonzero(truth["blunder"]), [s["mark"] for s in r.screened]).mean()
        row = (name, project.n_photos, project.n_points, len(project.marks), int(r.photo_ok.sum()), dt,
               peak / 2 ** 20, r.rms_px, float(dang.max()), len(r.screened), caught)
        rows.append(row)
        print(f"{row[0]:16} {row[1]:6d} {row[2]:7d} {row[3]:8d} {row[4]:8d} {row[5]:7.2f} {row[6]:8.0f} "
              f"{row[7]:7.2f} {row[8]:8.2f} {row[9]:8d} {row[10]:6.0%}", flush=True)
    return rows


if __name__ == "__main__":
    main()
