"""PhotoModeler's camcal solution (../shared/data/camcal/dbat/camcal-pmexport.txt),
parsed for tests and benchmarks: photo centres and angles, object points."""
from __future__ import annotations

from pathlib import Path

import numpy as np

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared"
CAMCAL = SHARED / "data" / "camcal"
PMEXPORT = CAMCAL / "dbat" / "camcal-pmexport.txt"


def read_pmexport(path=PMEXPORT):
    """Returns (camera line values, photos {image file name: (X0 (3,), angles deg (3,))},
    points {id: xyz (3,)})."""
    lines = Path(path).read_text().splitlines()
    cam = [float(t) for t in lines[3].split()]
    photos, points = {}, {}
    last = max(k for k, ln in enumerate(lines) if ln.strip().lower().endswith(".jpg"))
    i = 5
    while i < len(lines):
        t = lines[i].split()
        if len(t) == 2 and t[1].lower().endswith(".jpg"):
            v = [float(x) for x in lines[i + 1].split()[1:7]]
            photos[Path(t[1]).name] = (np.array(v[:3]), np.array(v[3:6]))
            i += 2
            continue
        if len(t) == 7 and "." not in t[0] and i > last + 4:
            try:
                points[t[0]] = np.array([float(x) for x in t[1:4]])
            except ValueError:
                pass
        i += 1
    return cam, photos, points


def pm_start(project, with_camera=False):
    """A Result holding PhotoModeler's solution as a start (its angles are
    (kappa, phi, omega) in degrees with R = from_opk(omega, phi, kappa))."""
    from solver.geometry import rotation
    from solver.result import empty_result
    cam, photos, points = read_pmexport()
    r = empty_result(project)
    for i, ph in enumerate(project.photos):
        X0, ang = photos[Path(ph.path).name]
        k, p, o = np.radians(ang)
        r.R[i] = rotation.from_opk(o, p, k)
        r.X0[i] = X0
        r.photo_ok[i] = True
    for j, pid in enumerate(project.point_ids):
        if pid in points:
            r.xyz[j] = points[pid]
            r.point_ok[j] = True
    if with_camera:
        c = project.cameras[0]
        W, H = c.sensor_mm
        r.camera_params[0, :3] = [cam[0], cam[1] - W / 2, H / 2 - cam[2]]
    return r
