"""Time and peak memory of the automatic approximation for 20, 200 and 600 photos.

    python benchmarks/bench_approximation.py [--quick]

Networks (solver.simulate): vertical aerial blocks in map coordinates (60 %/30 %
overlap) of 20, 200 and 600 photos, the largest with about 5 x 10^5 marks, and a
convergent ring of 200 photos; all without control, 1 % wrong marks.
Peak memory is that of Python (numpy) allocations during a second, traced run
of approximate() (tracemalloc); "time s" is CPU time of the process (the machine may be shared),
"wall s" the elapsed time.  Building the 600-photo network takes a few minutes
(solver.simulate projects every point into every photo).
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
        yield "aerial 20 x 30", lambda: simulate.aerial_block(20, 30, points_per_photo=1000, blunder_fraction=0.01)


def main(argv=None):
    quick = "--quick" in (argv or sys.argv[1:])
    rows = []
    print(f"{'network':16} {'photos':>6} {'points':>7} {'marks':>8} {'oriented':>8} {'time s':>7} {'wall s':>7} "
          f"{'peak MB':>8} {'rms px':>7} {'max dang':>8} {'screened':>8} {'caught':>6}")
    for name, make in networks(quick):
        project, truth = make()
        t = time.perf_counter()
        c = time.process_time()
        r = approximate(project)
        dt = time.process_time() - c
        wall = time.perf_counter() - t
        tracemalloc.start()  # a second run for the memory (tracing slows numpy down)
        approximate(project)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        dang, _ = simulate.project_truth_errors(r, truth)
        caught = np.isin(np.flatnonzero(truth["blunder"]), [s["mark"] for s in r.screened]).mean()
        row = (name, project.n_photos, project.n_points, len(project.marks), int(r.photo_ok.sum()), dt, wall,
               peak / 2 ** 20, r.rms_px, float(dang.max()), len(r.screened), caught)
        rows.append(row)
        print(f"{row[0]:16} {row[1]:6d} {row[2]:7d} {row[3]:8d} {row[4]:8d} {row[5]:7.2f} {row[6]:7.2f} "
              f"{row[7]:8.0f} {row[8]:7.2f} {row[9]:8.2f} {row[10]:8d} {row[11]:6.0%}", flush=True)
    return rows


if __name__ == "__main__":
    main()
