"""Time and peak memory of the automatic approximation for 20, 200 and 600 photos,
and how close it lands from the start a user has (c from EXIF a few percent off,
no distortion) on networks with strong distortion.

    python benchmarks/bench_approximation.py [--quick] [--lens]

``--lens`` prints only the second table: per network the largest angle error
(deg) and centre error (% of the object distance) of the approximation against
the truth after a similarity, for c 4 % long and 4 % short, and the c and k1 it
found (camcal: against its own adjustment, from the camera table's c = 7.5 mm).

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


def lens_networks():
    yield "facade 28", lambda: simulate.facade_network()
    yield "planar target 20", lambda: simulate.ring_network(20, 120, planar=True, rng=6, k1=-1.5e-3, k2=5e-6)
    yield "ring 60", lambda: simulate.ring_network(60, 600, rng=11, k1=-1.2e-3, k2=3e-6)


def _errors(r, xyz, R, X0):
    from solver.geometry.similarity import similarity_transform
    ok = r.point_ok
    s, Rs, t = similarity_transform(r.xyz[ok], xyz[ok])
    po = r.photo_ok
    dang = max(simulate.angle_deg(a @ Rs.T, b) for a, b in zip(r.R[po], R[po]))
    dist = np.median(np.linalg.norm(X0 - xyz.mean(0), axis=1))
    return dang, 100 * float(np.max(np.linalg.norm(s * r.X0[po] @ Rs.T + t - X0[po], axis=1)) / dist)


def lens_table():
    from dataclasses import replace
    print(f"{'network':18} {'marks':>6} {'c start':>8} {'max dang':>8} {'dpos %':>7} {'c':>8} {'c true':>8} "
          f"{'k1':>10} {'k1 true':>10} {'time s':>7}")
    rows = []
    for name, make in lens_networks():
        project, truth = make()
        cam = project.cameras[0]
        for f in (1.04, 0.96):
            p0 = np.zeros_like(cam.params)
            p0[0] = cam.params[0] * f
            t = time.process_time()
            r = approximate(replace(project, cameras=[replace(cam, params=p0)]))
            dt = time.process_time() - t
            dang, dpos = _errors(r, truth["xyz"], truth["R"], truth["X0"])
            rows.append((name, len(project.marks), p0[0], dang, dpos, r.camera_params[0, 0], cam.params[0],
                         r.camera_params[0, 3], cam.params[3], dt))
    shared = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "shared", "data", "camcal")
    if os.path.isdir(shared):
        from solver import read_project, solve
        project = read_project(shared)
        ref = solve(project)
        t = time.process_time()
        r = approximate(project.without_control())
        dt = time.process_time() - t
        dang, dpos = _errors(r, ref.xyz, ref.R, ref.X0)
        rows.append(("camcal (real)", len(project.marks), project.cameras[0].params[0], dang, dpos,
                     r.camera_params[0, 0], ref.camera_params[0, 0], r.camera_params[0, 3], ref.camera_params[0, 3], dt))
    for row in rows:
        print(f"{row[0]:18} {row[1]:6d} {row[2]:8.3f} {row[3]:8.2f} {row[4]:7.2f} {row[5]:8.3f} {row[6]:8.3f} "
              f"{row[7]:10.3e} {row[8]:10.3e} {row[9]:7.2f}", flush=True)
    return rows


def main(argv=None):
    if "--lens" in (argv or sys.argv[1:]):
        return lens_table()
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
