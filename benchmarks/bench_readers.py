"""Time and peak memory of reading big project tables (solver.io.tables.read_project).

    python benchmarks/bench_readers.py [--rows 1000000] [--repeat 2]

A marks.csv of ``--rows`` rows (1000 photos of 1000 points each at 10^6, 35 MB)
beside the sample's camera and control: "read s" is the best of ``--repeat``
reads of the whole folder (wall clock; the machine is shared), "refuse s" the
time to refuse the same table with one bad number in its last row (every row is
read and checked before the error), "peak MB" the peak resident memory of this
process (ru_maxrss, the generated text included).

Measured on the project's 2-core machine (shared, load 3-5), 10^6 rows:
before (c6df9a0: every cell through the checked accessors) 42-47 s, 1.0 GB;
after (7b1e0c4: a fast path for the rows that need no message) 12-16 s, 1.0 GB.
"""
from __future__ import annotations

import argparse
import os
import resource
import shutil
import sys
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
REPO = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, REPO)

import numpy as np  # noqa: E402

from solver.io.tables import read_project  # noqa: E402
from solver.project import ProjectError  # noqa: E402


def make(folder: str, rows: int, bad_last: bool = False) -> None:
    os.makedirs(folder, exist_ok=True)
    for name in ("cameras.csv", "control.csv"):
        shutil.copy(os.path.join(REPO, "sample", name), folder)
    per = 1000
    n_photos = max(1, rows // per)
    with open(os.path.join(folder, "photos.csv"), "w") as f:
        f.write("photo,camera,path\n" + "".join(f"IMG_{i:05d},cam,\n" for i in range(n_photos)))
    g = np.random.default_rng(0)
    xy = g.uniform([0, 0], [1600, 1200], (rows, 2))
    with open(os.path.join(folder, "marks.csv"), "w") as f:
        f.write("photo,point,x_px,y_px,sigma_px\n")
        for k0 in range(0, rows, 100_000):
            f.write("".join(f"IMG_{k // per:05d},{k % per},{xy[k, 0]:.4f},{xy[k, 1]:.4f},0.5\n"
                            for k in range(k0, min(rows, k0 + 100_000))))
        if bad_last:
            f.write("IMG_00000,X1,12.5,1O.5,0.5\n")


def best(fn, repeat: int) -> float:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return min(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        good, bad = os.path.join(tmp, "good"), os.path.join(tmp, "bad")
        make(good, a.rows)
        make(bad, a.rows, bad_last=True)
        t_read = best(lambda: read_project(good), a.repeat)

        def refuse():
            try:
                read_project(bad)
            except ProjectError:
                return
            raise AssertionError("the bad row was not refused")
        t_refuse = best(refuse, a.repeat)
        mb = os.path.getsize(os.path.join(good, "marks.csv")) / 2 ** 20
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"{'rows':>9} {'MB':>6} {'read s':>8} {'refuse s':>9} {'peak MB':>8}")
    print(f"{a.rows:>9} {mb:>6.1f} {t_read:>8.2f} {t_refuse:>9.2f} {peak:>8.0f}")


if __name__ == "__main__":
    main()
