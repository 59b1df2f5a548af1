"""PhotoModeler's table exports and status report.

PhotoModeler writes its project as tables ("Export > 2D/3D point data"):

* the 2D table, one row per mark: ``Object Point ID, Photo #, X (pixels),
  Y (pixels), Residual X, Residual Y, ..., Mark Type, ...``;
* the 3D table, one row per point: ``Id, Name, Photos (used), X/Y/Z (project
  units), X/Y/Z Precision, ..., Control Name, ..., Type, ...``, where a held
  control coordinate has the precision ``fixed``;
* a control file ``id, name, X, Y, Z[, sX, sY, sZ]`` (as PhotoModeler imports
  it, e.g. ``ctrlpts-fixed.txt``);
* the status report (a text tree) naming the photos (``Photo 1: P8250021.JPG``),
  the cameras (``Camera1: Olympus C4040Z 2272x1704 inf focus``) and, when the
  camera was calibrated in the project, its calibration.

The tables carry neither the image size nor the camera: those come from the
report, from :func:`read_pm_export_camera` (DBAT's PhotoModeler export
template) or from the caller (:func:`pm_camera`).

PhotoModeler's camera (as DBAT reproduces it): image millimetres, the format
``(format_w, format_h)`` over ``(width_px, height_px)``, the principal point
(xp, yp) given from the top-left corner with y DOWN, and the correction
``ideal = measured + radial + decentring`` with our formula and coefficients
of the same signs (K1-K3, P1, P2 carry over unchanged: our self-calibration
of the camcal photos, y up, finds p1 = -6.124e-5 and p2 = -4.423e-5 where
DBAT reports P1 = -6.128e-5 and P2 = -4.412e-5 and PhotoModeler -6e-5 and
-4e-5).  A format whose pixel is not square becomes the affinity term
``b1 = pixel_w/pixel_h - 1`` with ``pixel_mm = pixel_h`` (exact for the
affine part; the distortion is then evaluated at x scaled by ``1 + b1``, a
difference of ``b1 * xb * d(dx)/dxb``: 0.02 px at mid-radius and 0.1 px in
the corners for the 0.04 % aspect and 8 % distortion of the sample camera).
"""
from __future__ import annotations

import math
import os
import re

import numpy as np

from ..project import Camera, Photo, Project, ProjectError, make_project
from ..sensor.camera import param_vector
from .text import UTF8_OR_ANSI, Table, TextFile, read_text

#: columns of the 2D table the importer needs
MARK_COLUMNS = ("Object Point ID", "Photo #", "X (pixels)", "Y (pixels)")
#: columns of the 3D table the importer needs
POINT_COLUMNS = ("Id", "X (project units)", "Y (project units)", "Z (project units)")


# -- the camera ---------------------------------------------------------------------------------
def pm_camera(width_px: int, height_px: int, focal_mm: float, principal_point_mm=None, format_mm=None,
              K=(0.0, 0.0, 0.0), P=(0.0, 0.0), id: str = "1", estimate=()) -> Camera:
    """A Camera of our model from PhotoModeler's calibration values.

    principal_point_mm: (xp, yp) from the top-left corner, y down (default: the
        image centre); format_mm: (width, height) of the format (default: square
        pixels from the height, or from the width if only it is known).
    """
    W, H = int(width_px), int(height_px)
    if W <= 0 or H <= 0 or not focal_mm > 0:
        raise ProjectError(f"camera {id}: the image size and focal length must be positive")
    if format_mm is None:
        raise ProjectError(f"camera {id}: the format size (sensor width/height in mm) is needed")
    fw, fh = (float(v) if v is not None else math.nan for v in format_mm)
    if not math.isfinite(fh):
        fh = fw * H / W
    if not math.isfinite(fw):
        fw = fh * W / H
    pix_x, pix_y = fw / W, fh / H
    if principal_point_mm is None:
        principal_point_mm = (fw / 2, fh / 2)
    xp, yp = map(float, principal_point_mm)
    K = tuple(K) + (0.0,) * (3 - len(K))
    P = tuple(P) + (0.0,) * (2 - len(P))
    p = param_vector({"c": focal_mm, "x0": (xp / pix_x - W / 2) * pix_y, "y0": fh / 2 - yp, "k1": K[0], "k2": K[1],
                      "k3": K[2], "p1": P[0], "p2": P[1], "b1": pix_x / pix_y - 1.0})
    return Camera(str(id), W, H, pix_y, p, tuple(estimate))


def read_pm_export_camera(path) -> Camera:
    """The camera of a PhotoModeler export written through DBAT's template
    (``camcal-pmexport.txt``): line 2 ``tol maxiter width_px height_px``, line 4
    ``c xp yp format_w format_h K1 K2 K3 P1 P2``."""
    t = TextFile(path, comment="", sep=None, encodings=UTF8_OR_ANSI)
    lines = t.lines
    if len(lines) < 4:
        raise ProjectError(f"{t.name}: too short for a PhotoModeler export (needs 4 header lines)")
    no2, l2 = lines[1]
    no4, l4 = lines[3]
    f2, f4 = t.split(no2, l2), t.split(no4, l4)
    vals2 = [t.number(no2, f2, j, name) for j, name in ((2, "width_px"), (3, "height_px"))]
    names4 = ("c", "xp", "yp", "format_w", "format_h", "K1", "K2", "K3", "P1", "P2")
    v = [t.number(no4, f4, j, name) for j, name in enumerate(names4)]
    return pm_camera(int(vals2[0]), int(vals2[1]), v[0], (v[1], v[2]), (v[3], v[4]), v[5:8], v[8:10])


# -- the status report ----------------------------------------------------------------------------
_CAL_LABELS = (  # label prefix (lower case) -> key; PhotoModeler's and DBAT's wording
    ("focal length", "c"), ("camera constant", "c"), ("principal distance", "c"),
    ("xp", "xp"), ("px - principal point x", "xp"), ("yp", "yp"), ("py - principal point y", "yp"),
    ("fw", "fw"), ("format width", "fw"), ("fh", "fh"), ("format height", "fh"),
    ("k1", "K1"), ("k2", "K2"), ("k3", "K3"), ("p1", "P1"), ("p2", "P2"),
)
_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def read_report(path) -> dict:
    """What the status report says: ``{"photos": {number: file name},
    "cameras": [{"name", "width_px", "height_px", "calibration": {...}}],
    "units": "meters"}``; calibration keys c xp yp fw fh K1 K2 K3 P1 P2 (mm),
    present only when the report lists them."""
    text = read_text(path, UTF8_OR_ANSI)
    if not text.strip():
        raise ProjectError(f"{os.path.basename(path)}: the file is empty")
    photos, cameras, units = {}, [], ""
    cal_cam = None
    pending = None
    for no, line in enumerate(text.split("\n"), start=1):
        s = line.strip()
        m = re.match(r"Photo (\d+):\s*(.+)$", s)
        if m:
            photos[m.group(1)] = m.group(2).strip()
            cal_cam = None
            continue
        m = re.match(r"Camera(\d+)\s*(?:\(.*?\))?\s*:?\s*(.*)$", s)
        if m:
            name = m.group(2).strip()
            size = re.search(r"(\d{2,6})\s*x\s*(\d{2,6})", name)
            cam = next((c for c in cameras if c["number"] == m.group(1)), None)
            if cam is None:
                cam = {"number": m.group(1), "name": name, "width_px": None, "height_px": None,
                       "calibration": {}}
                cameras.append(cam)
            if size and cam["width_px"] is None:
                cam["width_px"], cam["height_px"] = int(size.group(1)), int(size.group(2))
            if name and not cam["name"]:
                cam["name"] = name
            cal_cam = cam
            continue
        m = re.match(r"Project Units:\s*(\w+)", s)
        if m:
            units = m.group(1)
        low = s.lower().rstrip(":")
        if cal_cam is not None:
            for label, key in _CAL_LABELS:
                if low == label or low.startswith(label + " ") or low.startswith(label + ":"):
                    pending = key
                    break
            m = re.match(r"Value:\s*(" + _NUM + ")", s)
            if m and pending:
                cal_cam["calibration"].setdefault(pending, float(m.group(1)))
                pending = None
            m = re.match(r"Image (width|height):\s*$", s)
            if m:
                pending = "image_" + m.group(1)
    for cam in cameras:  # DBAT-style reports state the image size as values
        cal = cam["calibration"]
        if cam["width_px"] is None and "image_width" in cal:
            cam["width_px"], cam["height_px"] = int(cal["image_width"]), int(cal.get("image_height", 0))
    return {"photos": photos, "cameras": cameras, "units": units}


def report_camera(report: dict, index: int = 0, id: str = "1") -> Camera | None:
    """The camera of a parsed report when it carries a full calibration, else None."""
    if not report["cameras"] or index >= len(report["cameras"]):
        return None
    cam = report["cameras"][index]
    cal = cam["calibration"]
    if cam["width_px"] is None or "c" not in cal or not ("fw" in cal or "fh" in cal):
        return None
    return pm_camera(cam["width_px"], cam["height_px"], cal["c"],
                     (cal["xp"], cal["yp"]) if "xp" in cal and "yp" in cal else None,
                     (cal.get("fw"), cal.get("fh")), [cal.get(k, 0.0) for k in ("K1", "K2", "K3")],
                     [cal.get(k, 0.0) for k in ("P1", "P2")], id=id)


# -- the tables -----------------------------------------------------------------------------------
#: PhotoModeler's marking precisions (px): its sub-pixel markers (circular/LSM/centroid targets,
#: coded targets, sub-pixel corners and templates) and every other mark (manual, SmartPoints,
#: "Non-sub-pixel")
SUBPIXEL_SIGMA_PX, PIXEL_SIGMA_PX = 0.1, 1.0
_SUBPIXEL_WORDS = ("sub-pixel", "subpixel", "sub pixel", "lsm", "circular", "centroid", "target", "coded")
_NOT_SUBPIXEL_WORDS = ("non-sub", "non sub", "nonsub", "not sub", "no sub")


def mark_type_sigma(kind: str) -> float:
    """The a-priori precision of a mark from its "Mark Type": 0.1 px for PhotoModeler's
    sub-pixel markers, 1 px for the others (a "Non-sub-pixel" mark is one of them)."""
    k = kind.strip().lower()
    if any(w in k for w in _NOT_SUBPIXEL_WORDS):
        return PIXEL_SIGMA_PX
    return SUBPIXEL_SIGMA_PX if any(w in k for w in _SUBPIXEL_WORDS) else PIXEL_SIGMA_PX


def _table(path, required, what: str) -> Table:
    first = required[0].lower()
    t = Table(path, required, find_header=lambda low: bool(low) and low[0] == first, what=what,
              encodings=UTF8_OR_ANSI)
    t.end_check("PhotoModeler's tables")
    return t


def read_marks_table(path, sigma_px=None) -> list:
    """Rows ``(file, line, photo number, point id, x_px, y_px, sigma_px, mark type)`` of a 2D table.

    sigma_px: the a-priori precision of every mark; by default from its mark
    type (:func:`mark_type_sigma`; 1 px without a Mark Type column)."""
    t = _table(path, MARK_COLUMNS, "2D point table (Object Point ID, Photo #, X (pixels), Y (pixels))")
    out, seen = [], {}
    for no, f in t.rows:
        pt = t.text(no, f, "Object Point ID", required=True)
        ph = str(t.integer(no, f, t.col["Photo #"], "Photo #", positive=True))
        x = t.number(no, f, "X (pixels)", required=True)
        y = t.number(no, f, "Y (pixels)", required=True)
        if (ph, pt) in seen:
            raise ProjectError(f"{t.name}, line {no}: point {pt} is marked twice on photo {ph}"
                               f" (also on line {seen[ph, pt]})")
        seen[ph, pt] = no
        kind = t.text(no, f, "Mark Type")
        s = float(sigma_px) if sigma_px is not None else mark_type_sigma(kind)
        out.append((t.name, no, ph, pt, x, y, s, kind))
    if not out:
        raise ProjectError(f"{t.name}: the 2D table has a header (line {t.header_line}) but no marks")
    return out


def read_points_table(path) -> dict:
    """The 3D table: ``{id: {"xyz": (3,), "precision": (3,) (0 = fixed, nan =
    not given), "control_name": str, "type": str, "used": bool, "line": int}}``."""
    t = _table(path, POINT_COLUMNS, "3D point table (Id, Name, ..., X (project units), ...)")
    out = {}
    for no, f in t.rows:
        pid = t.text(no, f, "Id", required=True)
        if pid in out:
            raise ProjectError(f"{t.name}, line {no}: point {pid} is listed twice (also on line {out[pid]['line']})")
        xyz = [t.number(no, f, f"{c} (project units)", required=True) for c in "XYZ"]
        prec = []
        for c in "XYZ":
            col = f"{c} Precision"
            s = t.text(no, f, col).lower()
            prec.append(0.0 if s == "fixed" else t.number(no, f, col, nonnegative=True))
        used = t.text(no, f, "Use In Processing", default="yes").lower()
        if used not in ("yes", "no"):
            raise ProjectError(f"{t.where_column(no, 'Use In Processing')}: {used!r}, expected yes or no")
        out[pid] = {"xyz": np.array(xyz), "precision": np.array(prec, float),
                    "control_name": t.text(no, f, "Control Name"), "type": t.text(no, f, "Type"),
                    "used": used == "yes", "line": no}
    return out


#: the layouts of a control file by its number of values: which column holds what
_CONTROL_LAYOUTS = {4: ("id", "X", "Y", "Z"), 5: ("id", "name", "X", "Y", "Z"),
                    6: ("id", "name", "X", "Y", "Z", "s"), 7: ("id", "X", "Y", "Z", "sX", "sY", "sZ"),
                    8: ("id", "name", "X", "Y", "Z", "sX", "sY", "sZ")}


def read_control_file(path, notes: list | None = None) -> list:
    """Rows ``(id, X, Y, Z, sX, sY, sZ)`` of a control file as PhotoModeler imports
    it: ``id[, name], X, Y, Z[, s | sX, sY, sZ]`` (the layout follows from the
    number of values, the same on every line); a missing or negative precision
    means held fixed (PhotoModeler's rule), written as 0."""
    t = TextFile(path, encodings=UTF8_OR_ANSI)
    t.end_check("control files")
    out, seen, layout = [], {}, None
    for no, line in t.data_lines():
        f = t.split(no, line)
        if layout is None:
            if len(f) not in _CONTROL_LAYOUTS:
                raise ProjectError(f"{t.name}, line {no}: {len(f)} values; a control file has id[, name], X, Y, Z"
                                   f"[, sigma | sX, sY, sZ] (4 to 8 values){t.separator_hint(line)}")
            layout, first = _CONTROL_LAYOUTS[len(f)], no
        elif len(f) != len(layout):
            raise ProjectError(f"{t.name}, line {no}: {len(f)} values, but line {first} has {len(layout)}"
                               f" ({', '.join(layout)})")
        col = {name: j for j, name in enumerate(layout)}
        pid = t.cell(no, f, 0, "Id")
        if pid in seen:
            raise ProjectError(f"{t.name}, line {no}: control point {pid} is listed twice (line {seen[pid]})")
        seen[pid] = no
        xyz = [t.number(no, f, col[c], c) for c in "XYZ"]
        if "s" in col:
            sig = [t.number(no, f, col["s"], "sigma")] * 3
        else:
            sig = [t.number(no, f, col["s" + c], "sigma" + c) if "s" + c in col else 0.0 for c in "XYZ"]
        if any(s < 0 for s in sig) and notes is not None:
            notes.append(f"{t.name}, line {no}: a negative precision holds control point {pid} fixed"
                         " (PhotoModeler's rule)")
        out.append((pid, *xyz, *[max(s, 0.0) for s in sig]))
    if not out:
        raise ProjectError(f"{t.name}: no control points")
    return out


# -- the whole project ----------------------------------------------------------------------------
def read_photomodeler(points2d, points3d=None, control=None, report=None, camera: Camera | None = None, *,
                      sigma_px=None, images_dir=None, control_from_3d: bool = True) -> Project:
    """A Project from PhotoModeler's exports.

    points2d: the 2D table (marks), or several (e.g. the SmartPoints and the
    control marks of one project): their marks are merged, a mark in two of
    them is an error.  points3d: the 3D table; its Control rows give the
    control when no control file is given (``control_from_3d``), its points
    not used in processing are left out (a control point that is not used
    becomes a check point).  control: a control file.  report: the status
    report (photo names, image size, calibration if listed).  camera: the
    camera (overrides the report); one camera is used for all photos.
    images_dir: where the photo files are (photo paths are relative to the
    first 2D table's folder).  Control points that are never marked are left
    out.  A weighted control point of the 3D table brings PhotoModeler's
    adjusted coordinates and precisions; give the control file for the
    a-priori values.  What the import assumed is in ``Project.notes``.
    """
    tables = [points2d] if isinstance(points2d, (str, os.PathLike)) else list(points2d)
    if not tables:
        raise ProjectError("no 2D point table given")
    notes = []
    marks, where = [], {}
    for path in tables:
        for row in read_marks_table(path, sigma_px):
            name, no, ph, pt = row[:4]
            if (ph, pt) in where:
                raise ProjectError(f"{name}, line {no}: point {pt} on photo {ph} is also marked in"
                                   f" {where[ph, pt][0]}, line {where[ph, pt][1]}")
            where[ph, pt] = (name, no)
            marks.append(row)
    if sigma_px is None:
        kinds = {}
        for m in marks:
            kinds.setdefault((m[7] or "(no mark type)", m[6]), 0)
            kinds[m[7] or "(no mark type)", m[6]] += 1
        notes.append("mark precision from the mark type: " + ", ".join(
            f"{k} {s:g} px ({n} marks)" for (k, s), n in sorted(kinds.items())))
    rep = read_report(report) if report is not None else None
    if camera is None and rep is not None:
        camera = report_camera(rep)
        if camera is not None:
            notes.append(f"camera from the status report {os.path.basename(report)}")
    first = tables[0]
    if camera is None:
        why = "" if rep is None else (" (the report lists no calibration)" if rep["cameras"] else
                                      " (the report lists no camera)")
        raise ProjectError(f"{os.path.basename(first)}: PhotoModeler's tables carry no camera{why}; give one"
                           " (pm_camera(...) or read_pm_export_camera(...))")
    for name, no, ph, pt, x, y, *_ in marks:
        for col, v, size in ((3, x, camera.width_px), (4, y, camera.height_px)):
            if not 0.0 <= v <= size:
                raise ProjectError(f"{name}, line {no}, column {col} ({'XY'[col - 3]} (pixels)): point {pt} on"
                                   f" photo {ph} at {v:g} px is outside the {camera.width_px} x {camera.height_px}"
                                   " px image of the camera")
    root = os.path.dirname(os.path.abspath(first))
    names = rep["photos"] if rep is not None else {}
    if names:
        for name, no, ph, pt, *_ in marks:
            if ph not in names:
                raise ProjectError(f"{name}, line {no}, column 2 (Photo #): photo {ph} is not among the photos"
                                   f" of {os.path.basename(report)} ({', '.join(sorted(names, key=int))})")
    pts = read_points_table(points3d) if points3d is not None else None
    checks = []
    if pts is not None:
        absent = sorted({m[3] for m in marks} - set(pts), key=lambda v: (len(v), v))
        if absent:  # PhotoModeler's 3D table lists every point: a table cut at a line end lists fewer
            notes.append(f"{len(absent)} point(s) marked in the 2D table(s) are not in {os.path.basename(points3d)}"
                         f" (e.g. {', '.join(absent[:6])}): is the 3D table complete, of this project? Their"
                         " marks are kept as tie points")
        unused = {pid for pid, d in pts.items() if not d["used"]}
        as_check = sorted(pid for pid in unused if pts[pid]["type"].lower() == "control")
        unused -= set(as_check)
        if unused:
            dropped = [m for m in marks if m[3] in unused]
            marks = [m for m in marks if m[3] not in unused]
            notes.append(f"{len(unused)} points of {os.path.basename(points3d)} are not used in processing: their"
                         f" {len(dropped)} marks are left out")
        if as_check:
            checks = [(pid, *map(float, pts[pid]["xyz"])) for pid in as_check]
            notes.append(f"control points not used in processing become check points (their marks are kept as tie"
                         f" points): {', '.join(as_check)}")
    numbers = sorted({m[2] for m in marks}, key=int)
    photos = []
    for ph in numbers:
        path = ""
        if ph in names:
            file = names[ph]
            path = os.path.relpath(os.path.join(os.path.abspath(images_dir), file), root) if images_dir else file
        photos.append(Photo(ph, 0, path))
    marked = {m[3] for m in marks}
    ctrl = []
    if control is not None:
        ctrl = [r for r in read_control_file(control, notes) if r[0] in marked]
    elif pts is not None and control_from_3d:
        for pid, d in pts.items():
            if d["type"].lower() == "control" and d["used"] and pid in marked:
                prec = np.where(np.isnan(d["precision"]), 0.0, d["precision"])
                ctrl.append((pid, *map(float, d["xyz"]), *map(float, prec)))
        if any(any(v != 0 for v in r[4:]) for r in ctrl):
            notes.append(f"weighted control from {os.path.basename(points3d)}: PhotoModeler's adjusted coordinates"
                         " and precisions (give the control file for the a-priori values)")
    checks = [r for r in checks if r[0] in marked]
    if not ctrl:
        notes.append("no control: the solution is a free network")
    P = make_project([camera], photos, [m[2:7] for m in marks], ctrl, checkpoint_rows=checks, root=root)
    P.notes = notes
    return P
