"""Speed of automatic targets: detection per megapixel, referencing, and the
whole automatic pipeline on the real camcal photos.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_targets.py [--sizes 2 6 12 20 50] [--repeat 3]

Tables (wall-clock seconds, the best of ``--repeat`` runs; the machine is
shared: compare within one run; "cpu s" is the process time of the best run):

* detection: photos of 2 .. 50 MP made by tiling the coded sample's second photo
  (1600 x 1200, 86 targets of which 66 coded, and their rings' sectors; so a
  20 MP photo holds about 900 targets and three times as many candidates),
  grey float32 as the add-on reads them, and uint8 RGB as a photo file gives
  them; and a real camcal photo (PhotoModeler's sheet on a wooden floor, ~105
  targets) resampled to the same sizes (bigger targets, the same number);
* referencing: the loop (solver.referencing.loop) on camcal from eight seed
  marks per photo, and on the coded sample from nothing;
* the automatic pipeline on camcal: reading the 21 JPEGs (Blender's image
  loading), detection, referencing, and the final solve of the automatic marks.

The JPEGs are read with Pillow when it is installed, else with the bpy module.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
REPO = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, REPO)
sys.path.insert(1, os.path.join(REPO, "tests"))

import numpy as np  # noqa: E402

SHARED = os.path.join(REPO, "..", "shared", "data", "camcal")
SEEDS = ("1001", "1002", "1003", "1004", "59", "45", "96", "30")


def _read(path):
    from conftest import read_photo_array
    return read_photo_array(path)


def best_of(fn, repeat):
    out, best, cpu = None, np.inf, np.nan
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        dt = time.perf_counter() - t
        if dt < best:
            best, cpu = dt, time.process_time() - c
    return out, best, cpu


def bench_detection(sizes, repeat):
    from solver.sensor import detect
    tile = _read(os.path.join(REPO, "sample_coded", "photos", "IMG_02.jpg")).astype(np.float32)
    h, w = tile.shape
    print("\n| photo | pixels | targets (coded) | grey float32 s | ms/MP | uint8 RGB s | ms/MP |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for mp in sizes:
        n = mp * 1e6 / (w * h)
        nx = max(1, int(round(np.sqrt(n))))
        ny = max(1, int(round(n / nx)))
        img = np.tile(tile, (ny, nx))
        rgb = np.repeat(np.clip(img * 255, 0, 255).astype(np.uint8)[..., None], 3, axis=2)
        t, s, _ = best_of(lambda: detect.detect(img), repeat)
        _, s8, _ = best_of(lambda: detect.detect(rgb), repeat)
        px = img.size / 1e6
        print(f"| {nx} x {ny} tiles | {img.shape[1]} x {img.shape[0]} ({px:.1f} MP) | {len(t)}"
              f" ({int(np.sum(t.code > 0))}) | {s:.3f} | {1000 * s / px:.0f} | {s8:.3f} | {1000 * s8 / px:.0f} |")
        del img, rgb
    camcal = os.path.join(SHARED, "images", "P8250021.JPG")
    if not os.path.exists(camcal):
        return
    from scipy import ndimage
    photo = _read(camcal).astype(np.float32)
    for mp in sizes:
        z = np.sqrt(mp * 1e6 / photo.size)
        img = ndimage.zoom(photo, z, order=1)
        t, s, cpu = best_of(lambda: detect.detect(img), repeat)
        px = img.size / 1e6
        print(f"| camcal P8250021 resampled x{z:.2f} | {img.shape[1]} x {img.shape[0]} ({px:.1f} MP) | {len(t)} (0) |"
              f" {s:.3f} (cpu {cpu:.3f}) | {1000 * s / px:.0f} | | |")
        del img


def camcal_photos():
    from solver.io.tables import read_project
    from solver.referencing.commands import photo_path
    P = read_project(SHARED)
    t = time.perf_counter()
    photos = [_read(photo_path(P, i)) for i in range(P.n_photos)]
    return P, photos, time.perf_counter() - t


def bench_camcal(repeat):
    from solver import solve
    from solver.project import Marks
    from solver.referencing.loop import reference
    from solver.sensor import detect
    P, photos, t_read = camcal_photos()
    targets, t_det, cpu_det = best_of(lambda: [detect.detect(g) for g in photos], repeat)
    seeds = np.isin(P.marks.point, [P.point_index(p) for p in SEEDS])
    S = P.with_marks(P.marks.subset(seeds))
    ref, t_ref, cpu_ref = best_of(lambda: reference(S, targets), repeat)
    Q = ref.project
    final, t_solve, _ = best_of(lambda: solve(Q.with_marks(Marks(Q.marks.photo, Q.marks.point, Q.marks.xy_px,
                                                                 np.full(len(Q.marks), 0.1)))), repeat)
    dbat = solve(P)
    mp = photos[0].size / 1e6
    print(f"\ncamcal: {P.n_photos} photos of {mp:.1f} MP, {int(seeds.sum())} seed marks, DBAT's {len(P.marks)} marks")
    print("\n| stage | s | cpu s | what |")
    print("| --- | --- | --- | --- |")
    print(f"| read 21 JPEGs | {t_read:.2f} | | Blender's image loading (or Pillow) |")
    print(f"| detection | {t_det:.2f} | {cpu_det:.2f} | {sum(len(t) for t in targets)} targets,"
          f" {1000 * t_det / (mp * P.n_photos):.0f} ms/MP |")
    print(f"| referencing | {t_ref:.2f} | {cpu_ref:.2f} | {len(ref.rounds)} rounds (solves), {len(Q.marks)} marks |")
    print(f"| final solve | {t_solve:.2f} | | c {final.camera_params[0, 0]:.4f} mm (DBAT 7.457),"
          f" RMS {final.rms_px:.4f} px (DBAT's marks {dbat.rms_px:.4f}) |")
    print(f"| whole pipeline | {t_read + t_det + t_ref + t_solve:.2f} | | |")


def bench_sample(repeat):
    from solver.referencing.commands import detect_photos, photo_path, read_inputs
    from solver.referencing.loop import reference
    P = read_inputs(os.path.join(REPO, "sample_coded"))
    photos = [_read(photo_path(P, i)) for i in range(P.n_photos)]
    targets, t_det, _ = best_of(lambda: detect_photos(P, read=lambda i: photos[i]), repeat)
    ref, t_ref, cpu_ref = best_of(lambda: reference(P, targets), repeat)
    print(f"\ncoded sample: detection {t_det:.2f} s ({sum(len(t) for t in targets)} targets on {P.n_photos} photos),"
          f" referencing {t_ref:.2f} s (cpu {cpu_ref:.2f} s, {len(ref.rounds)} rounds, {len(ref.project.marks)} marks,"
          f" {int(np.sum(ref.result.photo_ok))}/{P.n_photos} photos)")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=float, nargs="+", default=[2, 6, 12, 20, 50], help="photo sizes in MP")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-camcal", action="store_true")
    args = ap.parse_args(argv)
    bench_detection(args.sizes, args.repeat)
    bench_sample(args.repeat)
    if not args.no_camcal and os.path.isdir(SHARED):
        bench_camcal(args.repeat)


if __name__ == "__main__":
    main()
