"""Read and write the folder-of-CSV project tables (docs: project-tables.md).

Errors name the file, the line and the column; nothing is half-read: a
project is either returned whole or a ProjectError is raised.
"""
from __future__ import annotations

import csv
import math
import os
from dataclasses import replace

import numpy as np

from ..project import PARAM_INDEX, PARAM_KEYS, PARAM_NAMES, Camera, Photo, Project, ProjectError, make_project
from .outputs import Staging
from .text import Table, file_kind

REQUIRED = {
    "cameras.csv": ("camera", "width_px", "height_px", "pixel_mm", "focal_mm"),
    "photos.csv": ("photo", "camera"),
    "marks.csv": ("photo", "point", "x_px", "y_px"),
    "control.csv": ("point",),
    "scalebars.csv": ("point_a", "point_b", "distance"),
    "checkpoints.csv": ("point", "X", "Y", "Z"),
}


def _swapped_hint(t, jp: int, jx: int, jy: int, size: dict) -> str:
    """'; every mark ... inside with x and y exchanged: ...' when every mark of the
    table (those that read as numbers) lies inside its image with x and y exchanged
    (the columns in the wrong order, or portrait photos of a landscape camera), else ''."""
    n = 0
    for _, r in t.rows:
        try:
            W, H, _ = size[r[jp]]
            x, y = float(r[jx]), float(r[jy])
        except (ValueError, IndexError, KeyError):
            continue
        if not (0.0 <= y <= W and 0.0 <= x <= H):
            return ""
        n += 1
    return (f"; all {n} marks lie inside their image with x and y exchanged: are the columns x_px and y_px "
            "swapped, or are the photos portrait and the camera's width and height exchanged?") if n else ""


def _read(folder: str, name: str, required: bool):
    path = os.path.join(folder, name)
    kind = file_kind(path)
    if kind == "missing":
        if required:
            raise ProjectError(f"{name}: not found in {folder}")
        return None
    if kind != "file":  # never taken for a missing optional table: the control would be dropped unseen
        raise ProjectError(f"{name}: is {kind}")
    t = Table(path, REQUIRED[name])
    if required and not t.rows:
        raise ProjectError(f"{name}: the table has a header (line {t.header_line}) but no rows")
    return t


def _unique(t: Table, line: int, key, seen: dict, what: str) -> None:
    """A key (an id, a pair of ids) may appear once: the second is an error naming both lines."""
    if key in seen:
        raise ProjectError(f"{t.name}, line {line}: {what} is listed twice (also on line {seen[key]}); which row is"
                           " meant?")
    seen[key] = line


def _id(t: Table, line: int, r: list, column: str) -> str:
    return t.identifier(line, r, column)


def _checked(t: Table, line: int, column: str, v: float, **kind) -> float:
    """The value, or a ProjectError at its cell when it is out of range (feasibility.value_problem)."""
    from ..approximation.feasibility import value_problem
    why = value_problem(v, **kind)
    if why:
        raise ProjectError(f"{t.where_column(line, column)}: {why}")
    return v


def _param_column(name: str, prefix: str = "") -> str:
    """The cameras.csv column of a parameter: its result key (x0_mm, k1, ...; c is
    focal_mm), with the prefix "s" for its prior (sc_mm, sk1, ...)."""
    key = PARAM_KEYS[PARAM_INDEX[name]]
    return "focal_mm" if (name == "c" and not prefix) else prefix + key


def read_project(folder: str) -> Project:
    """Read a project-tables folder into a Project (validated: see the module)."""
    # the ranges of the values are the solver's (imported here: `import solver` stays light)
    from ..approximation.feasibility import MIN_SIGMA_PX, camera_problem
    folder = os.fspath(folder)
    if not os.path.isdir(folder):
        raise ProjectError(f"{folder}: not a folder" if os.path.exists(folder) else f"{folder}: folder not found")
    t = _read(folder, "cameras.csv", True)
    cameras, cam_of, cam_line = [], {}, {}
    for line, r in t.rows:
        cid = _id(t, line, r, "camera")
        _unique(t, line, cid, cam_line, f"camera {cid!r}")
        w = t.number(line, r, "width_px", required=True, positive=True)
        h = t.number(line, r, "height_px", required=True, positive=True)
        for col, v in (("width_px", w), ("height_px", h)):
            if v != int(v):
                raise ProjectError(f"{t.where_column(line, col)}: {v:g} is not a whole number of pixels")
        pix = t.number(line, r, "pixel_mm", required=True, positive=True)
        f = t.number(line, r, "focal_mm", required=True, positive=True)
        params = np.zeros(len(PARAM_NAMES))
        params[0] = f
        for k, name in enumerate(PARAM_NAMES[1:], start=1):
            params[k] = t.number(line, r, _param_column(name), default=0.0)
        est = tuple(t.text(line, r, "estimate").split())
        bad = [e for e in est if e not in PARAM_NAMES]
        if bad:
            raise ProjectError(f"{t.where_column(line, 'estimate')}: unknown parameter(s) {' '.join(bad)}"
                               f" (known: {' '.join(PARAM_NAMES)})")
        twice = sorted({e for e in est if est.count(e) > 1})
        if twice:
            raise ProjectError(f"{t.where_column(line, 'estimate')}: {' '.join(twice)} listed twice")
        why = camera_problem(w, h, pix, f, params)
        if why:
            raise ProjectError(f"cameras.csv, line {line}: camera {cid!r}: {why}")
        prior = np.full(len(PARAM_NAMES), np.nan)
        for k, name in enumerate(PARAM_NAMES):
            prior[k] = t.number(line, r, _param_column(name, "s"), nonnegative=True)
        cam_of[cid] = len(cameras)
        cameras.append(Camera(cid, int(w), int(h), pix, params, est,
                              None if np.all(np.isnan(prior)) else prior))

    t = _read(folder, "photos.csv", True)
    photos, seen = [], {}
    for line, r in t.rows:
        pid, cid = _id(t, line, r, "photo"), _id(t, line, r, "camera")
        _unique(t, line, pid, seen, f"photo {pid!r}")
        if cid not in cam_of:
            raise ProjectError(f"{t.where_column(line, 'camera')}: photo {pid!r} names camera {cid!r},"
                               f" which is not in cameras.csv (cameras: {_some(cam_of)})")
        photos.append(Photo(pid, cam_of[cid], t.text(line, r, "path")))

    t = _read(folder, "marks.csv", True)
    photo_of = {p.id: p for p in photos}
    marks, seen = [], {}
    jp, jq, jx, jy, js = (t.col.get(c) for c in ("photo", "point", "x_px", "y_px", "sigma_px"))
    size = {pid: (cameras[p.camera].width_px, cameras[p.camera].height_px,
                  max(cameras[p.camera].width_px, cameras[p.camera].height_px)) for pid, p in photo_of.items()}
    printable = set()
    for line, r in t.rows:
        try:  # the fast path of a good row (10^6 rows in seconds); any doubt takes the checked path below
            ph, pt = r[jp], r[jq]
            x, y = float(r[jx]), float(r[jy])
            s = float(r[js]) if js is not None and r[js] != "" else 1.0
            W, H, WH = size[ph]
            good = (0.0 <= x <= W and 0.0 <= y <= H and MIN_SIGMA_PX <= s <= WH and pt != ""
                    and (ph, pt) not in seen and (pt in printable or pt.isprintable()))
        except (ValueError, IndexError, KeyError):
            good = False
        if good:
            seen[ph, pt] = line
            printable.add(pt)
            marks.append((ph, pt, x, y, s))
            continue
        ph, pt = _id(t, line, r, "photo"), _id(t, line, r, "point")
        if ph not in photo_of:
            raise ProjectError(f"{t.where_column(line, 'photo')}: {ph!r} is not in photos.csv"
                               f" (photos: {_some(photo_of)})")
        _unique(t, line, (ph, pt), seen, f"the mark of point {pt!r} on photo {ph!r}")
        s = t.number(line, r, "sigma_px", default=1.0, positive=True)
        x = t.number(line, r, "x_px", required=True)
        y = t.number(line, r, "y_px", required=True)
        cam = cameras[photo_of[ph].camera]
        _checked(t, line, "sigma_px", s, sigma_px=True, image_px=max(cam.width_px, cam.height_px))
        for col, v, lim in (("x_px", x, cam.width_px), ("y_px", y, cam.height_px)):
            if not 0.0 <= v <= lim:
                raise ProjectError(f"{t.where_column(line, col)}: point {pt!r} on photo {ph!r} at {v:g} px is"
                                   f" outside the {cam.width_px} x {cam.height_px} px image of camera {cam.id!r}"
                                   " (pixels from the top-left corner, x right, y down)"
                                   + _swapped_hint(t, jp, jx, jy, size))
        marks.append((ph, pt, x, y, s))
    marked = {m[1] for m in marks}

    control, ctrl_line = [], {}
    t = _read(folder, "control.csv", False)
    if t is not None:
        for line, r in t.rows:
            pt = _id(t, line, r, "point")
            _unique(t, line, pt, ctrl_line, f"control point {pt!r}")
            xyz = [_checked(t, line, c, t.number(line, r, c)) if t.text(line, r, c) else math.nan for c in "XYZ"]
            sig = [_checked(t, line, "s" + c, t.number(line, r, "s" + c, default=0.0, nonnegative=True), sigma=True)
                   for c in "XYZ"]
            if all(math.isnan(v) for v in xyz):
                raise ProjectError(f"control.csv, line {line}: point {pt!r} has no coordinate (X, Y and Z are"
                                   " blank or missing)")
            control.append((pt, *xyz, *sig))

    scalebars = []
    t = _read(folder, "scalebars.csv", False)
    if t is not None:
        seen = {}
        for line, r in t.rows:
            a, b = _id(t, line, r, "point_a"), _id(t, line, r, "point_b")
            if a == b:
                raise ProjectError(f"scalebars.csv, line {line}: a scale bar needs two different points, not"
                                   f" {a!r} twice")
            _unique(t, line, frozenset((a, b)), seen, f"the scale bar {a}-{b}")
            for q in (a, b):
                if q not in marked:
                    raise ProjectError(f"scalebars.csv, line {line}: point {q!r} of the scale bar {a}-{b} is not"
                                       " marked on any photo")
            d = _checked(t, line, "distance", t.number(line, r, "distance", required=True, positive=True), length=True)
            sd = _checked(t, line, "sigma", t.number(line, r, "sigma", default=0.0, nonnegative=True), sigma=True)
            scalebars.append((a, b, d, sd))

    checks = []
    t = _read(folder, "checkpoints.csv", False)
    if t is not None:
        seen = {}
        for line, r in t.rows:
            pt = _id(t, line, r, "point")
            _unique(t, line, pt, seen, f"check point {pt!r}")
            if pt in ctrl_line:
                raise ProjectError(f"checkpoints.csv, line {line}: point {pt!r} is also a control point"
                                   f" (control.csv, line {ctrl_line[pt]}); a check point must not take part in"
                                   " the solution")
            checks.append((pt, *[_checked(t, line, c, t.number(line, r, c, required=True)) for c in "XYZ"]))

    return make_project(cameras, photos, marks, control, scalebars, checks, root=os.path.abspath(folder))


def _some(ids, n: int = 8) -> str:
    ids = list(ids)
    return ", ".join(ids[:n]) + (f", ... ({len(ids)} in all)" if len(ids) > n else "")


def _fmt(v) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return ""
        return repr(float(v))
    return str(v)


def _write(st: Staging, path, header, rows):
    with st.open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in rows:
            w.writerow([_fmt(v) for v in r])


def rebase_photo_paths(project: Project, folder: str) -> Project:
    """The project with its photo paths made relative to ``folder`` (the one
    rebaser of photo paths; every table writer uses it).

    An absolute path becomes relative to ``folder`` (it stays absolute when it
    is on another drive); a relative path is first resolved against the
    project's ``root`` (the folder it was read from); without a root it is
    taken as relative to ``folder`` already and kept.  Separators are written
    as ``/`` so that the tables read the same on every system."""
    folder = os.path.abspath(os.fspath(folder))
    photos = []
    for ph in project.photos:
        path = ph.path
        if path:
            full = path if os.path.isabs(path) else (os.path.join(project.root, path) if project.root else None)
            if full is not None:
                try:
                    path = os.path.relpath(os.path.normpath(full), folder)
                except ValueError:  # another drive (Windows)
                    path = os.path.normpath(full)
            path = path.replace(os.sep, "/")
        photos.append(replace(ph, path=path))
    return replace(project, photos=photos, root=folder)


def write_project(project: Project, folder: str, staging: Staging | None = None) -> None:
    """Write a Project as a project-tables folder (creating it), the photo
    paths rebased to the folder (:func:`rebase_photo_paths`).  All tables are
    renamed into place together once every one is written (or, given a
    ``staging``, when the caller commits it); a table the project does not
    have (no control, ...) is removed only then, so that an old one cannot
    mix with the new tables."""
    if staging is None:
        with Staging() as st:
            return write_project(project, folder, st)
    st = staging
    P = rebase_photo_paths(project, folder)
    priors = [c.prior_sigma if c.prior_sigma is not None else np.full(len(PARAM_NAMES), np.nan) for c in P.cameras]
    with_prior = [k for k in range(len(PARAM_NAMES)) if any(np.isfinite(p[k]) for p in priors)]
    _write(st, os.path.join(folder, "cameras.csv"),
           ["camera", "width_px", "height_px", "pixel_mm", _param_column("c"), "estimate",
            *[_param_column(n) for n in PARAM_NAMES[1:]], *[_param_column(PARAM_NAMES[k], "s") for k in with_prior]],
           [[c.id, c.width_px, c.height_px, float(c.pixel_mm), float(c.params[0]), " ".join(c.estimate),
             *[float(v) for v in c.params[1:]], *[float(p[k]) for k in with_prior]] for c, p in zip(P.cameras, priors)])
    _write(st, os.path.join(folder, "photos.csv"), ["photo", "camera", "path"],
           [[p.id, P.cameras[p.camera].id, p.path] for p in P.photos])
    m = P.marks
    _write(st, os.path.join(folder, "marks.csv"), ["photo", "point", "x_px", "y_px", "sigma_px"],
           [[P.photos[m.photo[i]].id, P.point_ids[m.point[i]], float(m.xy_px[i, 0]), float(m.xy_px[i, 1]),
             float(m.sigma_px[i])] for i in range(len(m))])
    for name, n in (("control.csv", len(P.control)), ("scalebars.csv", len(P.scalebars)),
                    ("checkpoints.csv", len(P.checkpoints))):
        if not n:
            st.remove(os.path.join(folder, name))
    if len(P.control):
        _write(st, os.path.join(folder, "control.csv"), ["point", "X", "Y", "Z", "sX", "sY", "sZ"],
               [[P.point_ids[P.control.point[i]], *map(float, P.control.xyz[i]), *map(float, P.control.sigma[i])]
                for i in range(len(P.control))])
    if len(P.scalebars):
        s = P.scalebars
        _write(st, os.path.join(folder, "scalebars.csv"), ["point_a", "point_b", "distance", "sigma"],
               [[P.point_ids[s.a[i]], P.point_ids[s.b[i]], float(s.distance[i]), float(s.sigma[i])]
                for i in range(len(s))])
    if len(P.checkpoints):
        q = P.checkpoints
        _write(st, os.path.join(folder, "checkpoints.csv"), ["point", "X", "Y", "Z"],
               [[P.point_ids[q.point[i]], *map(float, q.xyz[i])] for i in range(len(q))])
