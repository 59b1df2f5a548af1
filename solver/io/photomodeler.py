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
from .text import TextFile, read_text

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
    t = TextFile(path, comment="")
    lines = t.lines
    if len(lines) < 4:
        raise ProjectError(f"{t.name}: too short for a PhotoModeler export (needs 4 header lines)")
    no2, l2 = lines[1]
    no4, l4 = lines[3]
    f2, f4 = l2.split(), l4.split()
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
    text = read_text(path)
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
def _header(t: TextFile, required, what: str):
    """Find the header row (PhotoModeler writes a few unit lines above it)."""
    need = [c.lower() for c in required]
    first = None
    for no, line in t.data_lines():
        fields = t.split(no, line)
        low = [f.lower() for f in fields]
        if low and low[0] == need[0]:
            missing = [c for c, n in zip(required, need) if n not in low]
            if missing:
                raise ProjectError(f"{t.name}, line {no}: missing column(s) {', '.join(missing)} in the header of"
                                   f" the {what}")
            return no, {f: j for j, f in enumerate(low)}
        first = first or no
    raise ProjectError(f"{t.name}: no header row starting with {required[0]!r} found; is this PhotoModeler's"
                       f" {what}?")


def _rows(t: TextFile, header_line: int):
    for no, line in t.data_lines():
        if no > header_line:
            yield no, t.split(no, line)


def read_marks_table(path, sigma_px=None) -> list:
    """Rows ``(line, photo number, point id, x_px, y_px, sigma_px)`` of the 2D table.

    sigma_px: the a-priori precision of a mark; by default 0.1 px for
    sub-pixel marks (mark types with LSM, circular, target or sub-pixel in the
    name) and 1 px for the others."""
    t = TextFile(path)
    hno, col = _header(t, MARK_COLUMNS, "2D point table (Object Point ID, Photo #, X (pixels), Y (pixels))")
    jp, jf, jx, jy = (col[c.lower()] for c in MARK_COLUMNS)
    jt = col.get("mark type")
    out, seen = [], {}
    for no, f in _rows(t, hno):
        pt = t.cell(no, f, jp, "Object Point ID")
        ph = str(t.integer(no, f, jf, "Photo #"))
        x = t.number(no, f, jx, "X (pixels)")
        y = t.number(no, f, jy, "Y (pixels)")
        if (ph, pt) in seen:
            raise ProjectError(f"{t.name}, line {no}: point {pt} is marked twice on photo {ph}"
                               f" (also on line {seen[ph, pt]})")
        seen[ph, pt] = no
        if sigma_px is not None:
            s = float(sigma_px)
        else:
            kind = f[jt].lower() if jt is not None and jt < len(f) else ""
            s = 0.1 if any(k in kind for k in ("lsm", "circ", "target", "sub")) else 1.0
        out.append((no, ph, pt, x, y, s))
    if not out:
        raise ProjectError(f"{t.name}: the 2D table has a header but no marks")
    return out


def read_points_table(path) -> dict:
    """The 3D table: ``{id: {"xyz": (3,), "precision": (3,) (0 = fixed, nan =
    not given), "control_name": str, "type": str, "line": int}}``."""
    t = TextFile(path)
    hno, col = _header(t, POINT_COLUMNS, "3D point table (Id, Name, ..., X (project units), ...)")
    jid = col["id"]
    jxyz = [col[f"{c.lower()} (project units)"] for c in "XYZ"]
    jprec = [col.get(f"{c.lower()} precision") for c in "XYZ"]
    jname, jtype = col.get("control name"), col.get("type")
    out = {}
    for no, f in _rows(t, hno):
        pid = t.cell(no, f, jid, "Id")
        if pid in out:
            raise ProjectError(f"{t.name}, line {no}: point {pid} is listed twice")
        xyz = [t.number(no, f, j, f"{c} (project units)") for j, c in zip(jxyz, "XYZ")]
        prec = []
        for j, c in zip(jprec, "XYZ"):
            s = f[j].strip().lower() if j is not None and j < len(f) else ""
            prec.append(0.0 if s == "fixed" else t.number(no, f, j, f"{c} Precision", required=False)
                        if j is not None else math.nan)
        out[pid] = {"xyz": np.array(xyz), "precision": np.array(prec, float),
                    "control_name": f[jname].strip() if jname is not None and jname < len(f) else "",
                    "type": f[jtype].strip() if jtype is not None and jtype < len(f) else "", "line": no}
    return out


def read_control_file(path) -> list:
    """Rows ``(id, X, Y, Z, sX, sY, sZ)`` of a PhotoModeler control file
    ``id, name, X, Y, Z[, sX, sY, sZ]``; a missing precision means held fixed."""
    t = TextFile(path)
    out, seen = [], {}
    for no, line in t.data_lines():
        f = t.split(no, line)
        pid = t.cell(no, f, 0, "Id")
        if pid in seen:
            raise ProjectError(f"{t.name}, line {no}: control point {pid} is listed twice (line {seen[pid]})")
        seen[pid] = no
        xyz = [t.number(no, f, j, c) for j, c in zip((2, 3, 4), "XYZ")]
        sig = [t.number(no, f, j, "sigma" + c, required=False, default=0.0) for j, c in zip((5, 6, 7), "XYZ")]
        if any(s < 0 for s in sig):
            raise ProjectError(f"{t.name}, line {no}: negative precision for control point {pid}")
        out.append((pid, *xyz, *sig))
    if not out:
        raise ProjectError(f"{t.name}: no control points")
    return out


# -- the whole project ----------------------------------------------------------------------------
def read_photomodeler(points2d, points3d=None, control=None, report=None, camera: Camera | None = None, *,
                      sigma_px=None, images_dir=None, control_from_3d: bool = True) -> Project:
    """A Project from PhotoModeler's exports.

    points2d: the 2D table (marks).  points3d: the 3D table; its Control rows
    give the control when no control file is given (``control_from_3d``).
    control: a control file.  report: the status report (photo names, image
    size, calibration if listed).  camera: the camera (overrides the report);
    one camera is used for all photos.  images_dir: where the photo files
    are (photo paths are relative to the 2D table's folder).
    Control points that are never marked are left out.  A weighted control
    point of the 3D table brings PhotoModeler's adjusted coordinates and
    precisions; give the control file for the a-priori values.
    """
    marks = read_marks_table(points2d, sigma_px)
    rep = read_report(report) if report is not None else None
    if camera is None and rep is not None:
        camera = report_camera(rep)
    if camera is None:
        why = "" if rep is None else (" (the report lists no calibration)" if rep["cameras"] else
                                      " (the report lists no camera)")
        raise ProjectError(f"{os.path.basename(points2d)}: PhotoModeler's tables carry no camera{why}; give one"
                           " (pm_camera(...) or read_pm_export_camera(...))")
    root = os.path.dirname(os.path.abspath(points2d))
    names = rep["photos"] if rep is not None else {}
    t_name = os.path.basename(points2d)
    if names:
        for no, ph, pt, *_ in marks:
            if ph not in names:
                raise ProjectError(f"{t_name}, line {no}, column 2 (Photo #): photo {ph} is not among the photos"
                                   f" of {os.path.basename(report)} ({', '.join(sorted(names, key=int))})")
    numbers = sorted({m[1] for m in marks}, key=int)
    photos = []
    for ph in numbers:
        path = ""
        if ph in names:
            file = names[ph]
            path = os.path.relpath(os.path.join(os.path.abspath(images_dir), file), root) if images_dir else file
        photos.append(Photo(ph, 0, path))
    marked = {m[2] for m in marks}
    ctrl = []
    if control is not None:
        ctrl = [r for r in read_control_file(control) if r[0] in marked]
    elif points3d is not None and control_from_3d:
        pts = read_points_table(points3d)
        for pid, d in pts.items():
            if d["type"].lower() == "control" and pid in marked:
                prec = np.where(np.isnan(d["precision"]), 0.0, d["precision"])
                ctrl.append((pid, *map(float, d["xyz"]), *map(float, prec)))
    elif points3d is not None:
        read_points_table(points3d)  # still check it
    cam = camera
    return make_project([cam], photos, [m[1:] for m in marks], ctrl, root=root)
