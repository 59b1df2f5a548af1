"""Reading a COLMAP text model back, for the export tests (solver and add-on alike)."""
from __future__ import annotations

import os

import numpy as np


def parse_colmap(folder):
    """A minimal reader of COLMAP's text model (independent of the writer)."""
    d = folder / "sparse" / "0"
    rows = lambda name: [ln.split() for ln in (d / name).read_text().splitlines() if not ln.startswith("#")]
    cams = {}
    for r in rows("cameras.txt"):
        assert r[1] == "PINHOLE"
        cams[int(r[0])] = dict(w=int(r[2]), h=int(r[3]), K=np.array([float(v) for v in r[4:8]]))
    images, lines = {}, rows("images.txt")
    for a, b in zip(lines[::2], lines[1::2]):
        q = np.array([float(v) for v in a[1:5]])
        w, x, y, z = q / np.linalg.norm(q)
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        pts = np.array([float(v) for v in b]).reshape(-1, 3)
        images[int(a[0])] = dict(R=R, t=np.array([float(v) for v in a[5:8]]), cam=int(a[8]), name=a[9],
                                 xy=pts[:, :2], pid=pts[:, 2].astype(int))
    points = {}
    for r in rows("points3D.txt"):
        tr = np.array([int(v) for v in r[8:]]).reshape(-1, 2)
        points[int(r[0])] = dict(X=np.array([float(v) for v in r[1:4]]), rgb=[int(v) for v in r[4:7]], track=tr)
    return cams, images, points


def reproject(cams, images, points):
    """Distance (px) between each track element's pinhole projection and its 2D point."""
    out = []
    for pid, p in points.items():
        for iid, k in p["track"]:
            im = images[iid]
            assert im["pid"][k] == pid
            fx, fy, cx, cy = cams[im["cam"]]["K"]
            xc = im["R"] @ p["X"] + im["t"]
            assert xc[2] > 0  # in front of COLMAP's camera
            uv = np.array([fx * xc[0] / xc[2] + cx, fy * xc[1] / xc[2] + cy])
            out.append(np.linalg.norm(uv - im["xy"][k]))
    return np.array(out)
