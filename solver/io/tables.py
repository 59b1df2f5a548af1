"""Read and write the folder-of-CSV project tables (docs: project-tables.md).

Errors name the file, the line and the column; nothing is half-read: a
project is either returned whole or a ProjectError is raised.
"""
from __future__ import annotations

import csv
import io
import math
import os

import numpy as np

from ..project import PARAM_NAMES, Camera, Photo, Project, ProjectError, make_project

REQUIRED = {
    "cameras.csv": ("camera", "width_px", "height_px", "pixel_mm", "focal_mm"),
    "photos.csv": ("photo", "camera"),
    "marks.csv": ("photo", "point", "x_px", "y_px"),
    "control.csv": ("point",),
    "scalebars.csv": ("point_a", "point_b", "distance"),
    "checkpoints.csv": ("point", "X", "Y", "Z"),
}


class _Table:
    """Rows of one CSV file with their line numbers, and typed cell access."""

    def __init__(self, path: str, text: str):
        self.path = path
        self.name = os.path.basename(path)
        lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines()) if ln.strip() and not ln.lstrip().startswith("#")]
        if not lines:
            raise ProjectError(f"{self.name}: the file is empty (no header row)")
        reader = csv.reader(io.StringIO("\n".join(ln for _, ln in lines)))
        rows = list(reader)
        self.header = [h.strip() for h in rows[0]]
        self.rows = [(lines[k][0], r) for k, r in enumerate(rows[1:], start=1)]
        self.col = {h: j for j, h in enumerate(self.header)}
        missing = [c for c in REQUIRED.get(self.name, ()) if c not in self.col]
        if missing:
            raise ProjectError(f"{self.name}, line {lines[0][0]}: missing column(s) {', '.join(missing)}")

    def has(self, column: str) -> bool:
        return column in self.col

    def text(self, line, row, column, default=""):
        j = self.col.get(column)
        if j is None or j >= len(row):
            return default
        return row[j].strip()

    def number(self, line, row, column, default=math.nan, required=False):
        s = self.text(line, row, column)
        if s == "":
            if required:
                raise ProjectError(f"{self.name}, line {line}, column {column}: a value is required")
            return default
        try:
            v = float(s)
        except ValueError:
            raise ProjectError(f"{self.name}, line {line}, column {column}: {s!r} is not a number") from None
        if not math.isfinite(v):
            raise ProjectError(f"{self.name}, line {line}, column {column}: {s!r} is not a finite number")
        return v


def _read(folder: str, name: str, required: bool):
    path = os.path.join(folder, name)
    if not os.path.exists(path):
        if required:
            raise ProjectError(f"{name}: not found in {folder}")
        return None
    try:
        with open(path, encoding="utf-8-sig") as f:
            text = f.read()
    except UnicodeDecodeError as e:
        raise ProjectError(f"{name}: not UTF-8 text ({e})") from None
    try:
        return _Table(path, text)
    except csv.Error as e:
        raise ProjectError(f"{name}: not a valid CSV file ({e})") from None


def read_project(folder: str) -> Project:
    """Read a project-tables folder into a Project."""
    folder = os.fspath(folder)
    if not os.path.isdir(folder):
        raise ProjectError(f"{folder}: not a folder")
    t = _read(folder, "cameras.csv", True)
    cameras, cam_of = [], {}
    for line, r in t.rows:
        cid = t.text(line, r, "camera")
        if not cid:
            raise ProjectError(f"cameras.csv, line {line}, column camera: empty id")
        if cid in cam_of:
            raise ProjectError(f"cameras.csv, line {line}: camera {cid!r} is listed twice")
        w = t.number(line, r, "width_px", required=True)
        h = t.number(line, r, "height_px", required=True)
        pix = t.number(line, r, "pixel_mm", required=True)
        f = t.number(line, r, "focal_mm", required=True)
        for col, v in (("width_px", w), ("height_px", h), ("pixel_mm", pix), ("focal_mm", f)):
            if v <= 0:
                raise ProjectError(f"cameras.csv, line {line}, column {col}: must be positive, not {v:g}")
        params = np.zeros(len(PARAM_NAMES))
        params[0] = f
        for k, name in enumerate(PARAM_NAMES[1:], start=1):
            col = name + "_mm" if name in ("x0", "y0") else name
            params[k] = t.number(line, r, col, default=0.0)
        est = tuple(t.text(line, r, "estimate").split())
        bad = [e for e in est if e not in PARAM_NAMES]
        if bad:
            raise ProjectError(f"cameras.csv, line {line}, column estimate: unknown parameter(s) {' '.join(bad)}"
                               f" (known: {' '.join(PARAM_NAMES)})")
        prior = np.full(len(PARAM_NAMES), np.nan)
        for k, name in enumerate(PARAM_NAMES):
            col = "s" + (name + "_mm" if name in ("c", "x0", "y0") else name)
            prior[k] = t.number(line, r, col)
        cam_of[cid] = len(cameras)
        cameras.append(Camera(cid, int(round(w)), int(round(h)), pix, params, est,
                              None if np.all(np.isnan(prior)) else prior))

    t = _read(folder, "photos.csv", True)
    photos, seen = [], set()
    for line, r in t.rows:
        pid, cid = t.text(line, r, "photo"), t.text(line, r, "camera")
        if not pid:
            raise ProjectError(f"photos.csv, line {line}, column photo: empty id")
        if pid in seen:
            raise ProjectError(f"photos.csv, line {line}: photo {pid!r} is listed twice")
        if cid not in cam_of:
            raise ProjectError(f"photos.csv, line {line}, column camera: photo {pid!r} names camera {cid!r},"
                               " which is not in cameras.csv")
        seen.add(pid)
        photos.append(Photo(pid, cam_of[cid], t.text(line, r, "path")))

    t = _read(folder, "marks.csv", True)
    photo_ids = {p.id for p in photos}
    marks, seen = [], set()
    for line, r in t.rows:
        ph, pt = t.text(line, r, "photo"), t.text(line, r, "point")
        if ph not in photo_ids:
            raise ProjectError(f"marks.csv, line {line}, column photo: {ph!r} is not in photos.csv")
        if not pt:
            raise ProjectError(f"marks.csv, line {line}, column point: empty id")
        if (ph, pt) in seen:
            raise ProjectError(f"marks.csv, line {line}: point {pt!r} is marked twice on photo {ph!r}")
        seen.add((ph, pt))
        s = t.number(line, r, "sigma_px", default=1.0)
        if s <= 0:
            raise ProjectError(f"marks.csv, line {line}, column sigma_px: must be positive, not {s:g}")
        marks.append((ph, pt, t.number(line, r, "x_px", required=True), t.number(line, r, "y_px", required=True), s))

    control = []
    t = _read(folder, "control.csv", False)
    if t is not None:
        for line, r in t.rows:
            pt = t.text(line, r, "point")
            xyz = [t.number(line, r, c) for c in "XYZ"]
            sig = [t.number(line, r, "s" + c, default=0.0) for c in "XYZ"]
            if all(math.isnan(v) for v in xyz):
                raise ProjectError(f"control.csv, line {line}: point {pt!r} has no coordinate")
            if any(s < 0 for s in sig):
                raise ProjectError(f"control.csv, line {line}: negative standard deviation for point {pt!r}")
            control.append((pt, *xyz, *sig))

    scalebars = []
    t = _read(folder, "scalebars.csv", False)
    if t is not None:
        for line, r in t.rows:
            a, b = t.text(line, r, "point_a"), t.text(line, r, "point_b")
            d = t.number(line, r, "distance", required=True)
            if d <= 0 or a == b:
                raise ProjectError(f"scalebars.csv, line {line}: a scale bar needs two different points and a"
                                   " positive distance")
            scalebars.append((a, b, d, t.number(line, r, "sigma", default=0.0)))

    checks = []
    t = _read(folder, "checkpoints.csv", False)
    if t is not None:
        for line, r in t.rows:
            checks.append((t.text(line, r, "point"), *[t.number(line, r, c, required=True) for c in "XYZ"]))

    return make_project(cameras, photos, marks, control, scalebars, checks, root=os.path.abspath(folder))


def _fmt(v) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return ""
        return repr(float(v))
    return str(v)


def _write(path, header, rows):
    tmp = path + ".tmp"
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in rows:
            w.writerow([_fmt(v) for v in r])
    os.replace(tmp, path)


def write_project(project: Project, folder: str) -> None:
    """Write a Project as a project-tables folder (creating it)."""
    os.makedirs(folder, exist_ok=True)
    P = project
    _write(os.path.join(folder, "cameras.csv"),
           ["camera", "width_px", "height_px", "pixel_mm", "focal_mm", "estimate", "x0_mm", "y0_mm",
            "k1", "k2", "k3", "p1", "p2", "b1", "b2"],
           [[c.id, c.width_px, c.height_px, float(c.pixel_mm), float(c.params[0]), " ".join(c.estimate),
             *[float(v) for v in c.params[1:]]] for c in P.cameras])
    _write(os.path.join(folder, "photos.csv"), ["photo", "camera", "path"],
           [[p.id, P.cameras[p.camera].id, p.path] for p in P.photos])
    m = P.marks
    _write(os.path.join(folder, "marks.csv"), ["photo", "point", "x_px", "y_px", "sigma_px"],
           [[P.photos[m.photo[i]].id, P.point_ids[m.point[i]], float(m.xy_px[i, 0]), float(m.xy_px[i, 1]),
             float(m.sigma_px[i])] for i in range(len(m))])
    if len(P.control):
        _write(os.path.join(folder, "control.csv"), ["point", "X", "Y", "Z", "sX", "sY", "sZ"],
               [[P.point_ids[P.control.point[i]], *map(float, P.control.xyz[i]), *map(float, P.control.sigma[i])]
                for i in range(len(P.control))])
    if len(P.scalebars):
        s = P.scalebars
        _write(os.path.join(folder, "scalebars.csv"), ["point_a", "point_b", "distance", "sigma"],
               [[P.point_ids[s.a[i]], P.point_ids[s.b[i]], float(s.distance[i]), float(s.sigma[i])]
                for i in range(len(s))])
    if len(P.checkpoints):
        q = P.checkpoints
        _write(os.path.join(folder, "checkpoints.csv"), ["point", "X", "Y", "Z"],
               [[P.point_ids[q.point[i]], *map(float, q.xyz[i])] for i in range(len(q))])
