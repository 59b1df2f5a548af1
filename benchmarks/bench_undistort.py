"""Time, peak memory and map accuracy of undistorting a photo (solver.sensor.undistort).

    python benchmarks/bench_undistort.py [--quick]

Photos: 1600 x 1200 (2 MP) and 6000 x 4000 (24 MP) RGB, as float32 (what the
add-on reads from Blender) and uint8 (what the COLMAP export reads from a file);
the lens is a strong wide-angle (about 80 px of radial distortion in the
corners, plus decentring and affinity).  "time s" is the best of a few runs
(wall clock; the machine is shared), "peak MB" the peak of Python (numpy)
allocations of one traced run beyond the input image (tracemalloc),
"map err px" the largest difference between the interpolated distortion map
that undistort_image samples with and the exact map (solver.sensor.camera.distort at
every pixel), over row blocks at the top, middle and bottom of the image.

Measured on the project's 2-core machine (shared), float32 / uint8:
before (f61b7e3: float64 map, 256-row blocks) 2 MP 0.27 / 0.26 s, 24 MP 5.3 / 3.9 s,
peak 60 / 259 MB; after (a54c809) 2 MP 0.08 / 0.08 s, 24 MP 1.14 / 1.17 s,
peak 16 / 108 MB; map error unchanged (0.0007 px at 2 MP, 0.0002 px at 24 MP).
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
from solver.sensor import undistort as U  # noqa: E402


def camera(w, h):
    """A wide-angle lens on a sensor 23.5 mm wide, whatever the pixel count."""
    pixel = 23.5 / w
    return simulate.default_camera(width_px=w, height_px=h, pixel_mm=pixel, c=16.0, k1=-1.2e-4, k2=2e-7,
                                   p1=1e-5, p2=-8e-6, x0=0.04, y0=-0.03, b1=1e-4, b2=-5e-5)


def map_error(cam, rows=64):
    """Largest |interpolated - exact| map difference (px) over three row blocks."""
    p = cam.params
    err = 0.0
    for r0 in (0, cam.height_px // 2 - rows // 2, cam.height_px - rows):
        exact = U.source_positions(cam, p, slice(r0, r0 + rows))
        got = U._map_rows(cam, p, r0, r0 + rows)
        err = max(err, float(np.max(np.abs(got - exact))))
    return err


def measure(w, h, dtype, repeats):
    cam = camera(w, h)
    g = np.random.default_rng(0)
    img = (g.random((h, w, 3)) * 255).astype(dtype)
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        U.undistort_image(img, cam)
        best = min(best, time.perf_counter() - t)
    tracemalloc.start()
    out = U.undistort_image(img, cam)
    peak = tracemalloc.get_traced_memory()[1] - out.nbytes
    tracemalloc.stop()
    return best, peak / 1e6, out.nbytes / 1e6


def main(argv=None):
    quick = "--quick" in (argv or sys.argv[1:])
    cases = [(1600, 1200, np.float32, 5), (1600, 1200, np.uint8, 5)]
    if not quick:
        cases += [(6000, 4000, np.float32, 2), (6000, 4000, np.uint8, 2)]
    print(f"{'photo':>11} {'MP':>5} {'dtype':>7} {'time s':>7} {'peak MB':>8} {'out MB':>7} {'map err px':>10}")
    errs = {}
    for w, h, dt, rep in cases:
        if (w, h) not in errs:
            errs[w, h] = map_error(camera(w, h))
        t, peak, outmb = measure(w, h, dt, rep)
        print(f"{w:>5} x {h:<4} {w * h / 1e6:5.1f} {np.dtype(dt).name:>7} {t:7.3f} {peak:8.0f} {outmb:7.0f} "
              f"{errs[w, h]:10.5f}")


if __name__ == "__main__":
    main()
