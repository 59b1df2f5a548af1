"""JAICOV's and AICON 3D Studio's flat files: ``.ior`` (the camera), ``.eor``
(the photos), ``.obc`` (the points), ``.phc`` (the marks) and ``.scale``
(scale bars), read as JAICOV's readers read them
(``org.applied_geodesy.util.io.reader.aicon``), all in mm.

* ``.ior``: line 1 ``camera -999 c x0 y0 A1 A2 r0`` (c negative: the image
  plane in front), line 2 ``A3``, line 3 ``B1 B2``, line 4 ``C1 C2``, line 5
  ``sensor_w sensor_h width_px height_px``;
* ``.eor``: ``photo camera X0 Y0 Z0 omega phi kappa order active state``; a
  photo is used when its rotation order is 0 (omega-phi-kappa), it is active
  and oriented (state not 1) and of the camera;
* ``.obc``: ``point X Y Z sX sY sZ rays active new datum``; inactive points are
  left out;
* ``.phc``: ``photo point x y sx sy vx vy code active parameter``, image
  coordinates in mm from the sensor centre (x right, y up: our image frame);
  marks of inactive photos and of points the ``.obc`` does not hold are left
  out, as JAICOV leaves them; their precision is ``sqrt(sx sy)`` (JAICOV's
  weights) unless the caller gives one (AICON's a-priori 0.0005 mm);
* ``.scale``: ``id "name" point_a point_b length sigma active``.

The camera model (JAICOV's ``PartialDerivativeFactory``): the ideal point
``xs = -c kx/N``, ``ys = -c ky/N`` with ``(kx, ky, N) = R^T (X - X0)`` and
``R = R_omega R_phi R_kappa`` -- our frame with our ``R = R^T`` of theirs
and ``c`` positive -- and the distortion ADDED at the ideal point:
``x = x0 + xs + dx(xs, ys)`` with the radial ``xs * sum A_i (r^2i - r0^2i)``,
the decentring of B1 B2 (our p1 p2 form) and the affinity ``C1 xs + C2 ys``
(x only).  Ours is the correction form (the correction at the measured
point), the inverse, so the parameters do not carry over one to one: the
constant part of the radial term (``-sum A_i r0^2i``, a scale) goes into
c, the rest is fitted by least squares over the sensor (:func:`camera_from_jaicov`,
whose residual the import states).  With k3 estimated the adjustment takes up
what the fit leaves.
"""
from __future__ import annotations

import math
import os

import numpy as np

from ..project import PARAM_INDEX, PARAM_NAMES, Camera, Photo, Project, ProjectError, make_project
from ..sensor import camera as cm
from .text import TextFile

#: the files of a project, by extension
EXTENSIONS = ("ior", "eor", "obc", "phc", "scale")
#: grid of the distortion fit over the sensor (points across x, y)
FIT_GRID = (49, 33)
#: the parameters the fit chooses (c x0 y0 are set directly)
FIT_PARAMS = ("k1", "k2", "k3", "p1", "p2", "b1", "b2")
#: what the import estimates: JAICOV's example estimates c, x0, y0, A1, A2, B1, B2; our correction
#: form needs k3 as well to take up the inverse of the radial terms
ESTIMATE = ("c", "x0", "y0", "k1", "k2", "k3", "p1", "p2")


def _file(t: TextFile, min_fields: int):
    t.end_check("JAICOV's and AICON's files")
    for no, line in t.data_lines():
        f = t.split(no, line)
        if len(f) < min_fields:
            raise ProjectError(f"{t.name}, line {no}: {len(f)} values, at least {min_fields} expected")
        yield no, f


def _jaicov_distortion(xs, ys, A, r0, B, C):
    """JAICOV's distortion (dx, dy) added at the ideal point (xs, ys) relative to the principal point."""
    r2 = xs * xs + ys * ys
    rad = sum(a * (r2 ** (i + 1) - r0 ** (2 * (i + 1))) for i, a in enumerate(A))
    dx = xs * rad + B[0] * (r2 + 2 * xs * xs) + B[1] * 2 * xs * ys + C[0] * xs + C[1] * ys
    dy = ys * rad + B[1] * (r2 + 2 * ys * ys) + B[0] * 2 * xs * ys
    return dx, dy


def camera_from_jaicov(c, x0, y0, A, r0, B, C, sensor_mm, size_px, id: str = "1", estimate=ESTIMATE) -> tuple:
    """Our Camera for JAICOV's interior orientation, and the fit's (RMS, largest) misfit in mm.

    The constant part of the radial term, ``K0 = sum A_i r0^2i``, scales every
    ideal point by ``1 - K0``: ours has it in c (``c (1 - K0)``).  The rest is the
    correction at the measured point fitted by least squares on a grid over the
    sensor (linear in k1 k2 k3 p1 p2 b1 b2)."""
    c = abs(float(c))
    W, H = (int(v) for v in size_px)
    sw, sh = (float(v) for v in sensor_mm)
    if not (c > 0 and W > 0 and H > 0 and sw > 0 and sh > 0):
        raise ProjectError(f"camera {id}: the principal distance, the sensor size and the image size must be"
                           " positive")
    pixel = sh / H
    K0 = sum(a * r0 ** (2 * (i + 1)) for i, a in enumerate(A))
    scale = 1.0 - K0
    gx = np.linspace(-sw / 2, sw / 2, FIT_GRID[0]) - x0
    gy = np.linspace(-sh / 2, sh / 2, FIT_GRID[1]) - y0
    qx, qy = (g.ravel() for g in np.meshgrid(gx, gy))  # the ideal points of our camera (c' = c (1 - K0))
    xs, ys = qx / scale, qy / scale  # JAICOV's ideal points
    dx, dy = _jaicov_distortion(xs, ys, A, r0, B, C)
    bx, by = xs + dx, ys + dy  # the measured points, relative to the principal point
    J = cm.correction_partials(bx, by)  # (n, 2, 7): d(dx, dy) / d(k1 k2 k3 p1 p2 b1 b2)
    target = np.column_stack([qx - bx, qy - by])
    theta, *_ = np.linalg.lstsq(J.reshape(-1, 7), target.reshape(-1), rcond=None)
    misfit = np.linalg.norm((J.reshape(-1, 7) @ theta - target.reshape(-1)).reshape(-1, 2), axis=1)
    p = np.zeros(len(PARAM_NAMES))
    p[PARAM_INDEX["c"]], p[PARAM_INDEX["x0"]], p[PARAM_INDEX["y0"]] = c * scale, x0, y0
    for name, v in zip(FIT_PARAMS, theta):
        p[PARAM_INDEX[name]] = v
    return Camera(str(id), W, H, pixel, p, tuple(estimate)), (float(np.sqrt(np.mean(misfit ** 2))),
                                                              float(misfit.max()))


def read_ior(path) -> dict:
    """The camera of a ``.ior`` file: id, c, x0, y0, A (3,), r0, B (2,), C (2,), sensor_mm, size_px."""
    t = TextFile(path, sep=None)
    t.end_check("JAICOV's and AICON's files")
    rows = list(t.data_lines())
    need = (8, 1, 2, 2, 4)
    if len(rows) < len(need):
        raise ProjectError(f"{t.name}: {len(rows)} lines; a .ior file has 5 (c x0 y0 A1 A2 r0 / A3 / B1 B2 / C1 C2"
                           " / sensor and image size)")
    f = []
    for (no, line), n in zip(rows, need):
        v = t.split(no, line)
        if len(v) < n:
            raise ProjectError(f"{t.name}, line {no}: {len(v)} values, {n} expected")
        f.append((no, v))
    (n1, a), (n2, b), (n3, cc), (n4, d), (n5, e) = f
    num = lambda no, v, j, what: t.number(no, v, j, what)  # noqa: E731
    out = {"id": a[0], "c": num(n1, a, 2, "c"), "x0": num(n1, a, 3, "x0"), "y0": num(n1, a, 4, "y0"),
           "A": (num(n1, a, 5, "A1"), num(n1, a, 6, "A2"), num(n2, b, 0, "A3")), "r0": num(n1, a, 7, "r0"),
           "B": (num(n3, cc, 0, "B1"), num(n3, cc, 1, "B2")), "C": (num(n4, d, 0, "C1"), num(n4, d, 1, "C2")),
           "sensor_mm": (num(n5, e, 0, "sensor width"), num(n5, e, 1, "sensor height")),
           "size_px": (t.integer(n5, e, 2, "width_px", positive=True), t.integer(n5, e, 3, "height_px",
                                                                                    positive=True))}
    if out["c"] == 0 or out["r0"] < 0:
        raise ProjectError(f"{t.name}, line {n1}: the principal distance must not be 0 nor r0 negative")
    return out


def read_jaicov(path, *, sigma_mm: float | None = None) -> Project:
    """A Project from JAICOV's / AICON's files; ``path`` is any of them (or their
    common stem); the others are found beside it (.scale is optional).

    sigma_mm: the a-priori precision of every image coordinate in mm (AICON's
    0.0005 mm); by default each mark's ``sqrt(sx sy)`` from the .phc, as JAICOV
    weights them.  What was assumed is in ``Project.notes``."""
    path = os.fspath(path)
    stem, ext = os.path.splitext(path)
    if ext.lower().lstrip(".") not in EXTENSIONS:
        stem = path
    files = {e: stem + "." + e for e in EXTENSIONS}
    for e in ("ior", "eor", "obc", "phc"):
        if not os.path.isfile(files[e]):
            raise ProjectError(f"{os.path.basename(files[e])}: not found beside {os.path.basename(path)} (a JAICOV"
                               " project is the .ior, .eor, .obc and .phc files of one name)")
    notes = []
    ior = read_ior(files["ior"])
    cam, (fit_rms, fit_max) = camera_from_jaicov(ior["c"], ior["x0"], ior["y0"], ior["A"], ior["r0"], ior["B"],
                                                 ior["C"], ior["sensor_mm"], ior["size_px"], id=ior["id"])
    notes.append(f"camera {cam.id}: JAICOV's distortion (added at the ideal point) converted to our correction form"
                 f" by a least-squares fit over the sensor: misfit RMS {fit_rms * 1000:.3f} um, largest"
                 f" {fit_max * 1000:.3f} um; c {ior['c']:g} -> {cam.params[0]:.6f} mm (the constant radial term);"
                 f" estimated: {' '.join(cam.estimate)} (b1 b2 held at the converted C1 C2)")

    t = TextFile(files["eor"], sep=None)
    photos, skipped = [], 0
    for no, f in _file(t, 11):
        order, active, state = f[8], f[9], f[10]
        if f[1] != ior["id"] or order != "0" or active == "0" or state == "1":
            skipped += 1
            continue
        for j, what in ((2, "X0"), (3, "Y0"), (4, "Z0"), (5, "omega"), (6, "phi"), (7, "kappa")):
            t.number(no, f, j, what)  # checked, not used: the solver orients the photos itself
        if any(p.id == f[0] for p in photos):
            raise ProjectError(f"{t.name}, line {no}: photo {f[0]} is listed twice")
        photos.append(Photo(f[0], 0, ""))
    if skipped:
        notes.append(f"{skipped} photos of {t.name} left out (inactive, not oriented, another camera or another"
                     " rotation order), as JAICOV leaves them")
    photo_ids = {p.id for p in photos}

    t = TextFile(files["obc"], sep=None)
    points, seen = {}, {}
    for no, f in _file(t, 4):
        if len(f) >= 11 and f[8] == "0":
            continue
        if f[0] in seen:
            raise ProjectError(f"{t.name}, line {no}: point {f[0]} is listed twice (line {seen[f[0]]})")
        seen[f[0]] = no
        points[f[0]] = [t.number(no, f, j, what) for j, what in ((1, "X"), (2, "Y"), (3, "Z"))]

    t = TextFile(files["phc"], sep=None)
    pixel = cam.pixel_mm
    marks, where, dropped = [], {}, 0
    for no, f in _file(t, 11):
        if int(t.number(no, f, 9, "active")) <= 0 or f[0] not in photo_ids or f[1] not in points:
            dropped += 1
            continue
        x, y = t.number(no, f, 2, "x"), t.number(no, f, 3, "y")
        sx, sy = t.number(no, f, 4, "sx", positive=True), t.number(no, f, 5, "sy", positive=True)
        if (f[0], f[1]) in where:
            raise ProjectError(f"{t.name}, line {no}: point {f[1]} is measured twice on photo {f[0]} (also line"
                               f" {where[f[0], f[1]]})")
        where[f[0], f[1]] = no
        px = x / pixel + cam.width_px / 2
        py = cam.height_px / 2 - y / pixel
        if not (0 <= px <= cam.width_px and 0 <= py <= cam.height_px):
            raise ProjectError(f"{t.name}, line {no}: point {f[1]} on photo {f[0]} at ({x:g}, {y:g}) mm is outside"
                               f" the {ior['sensor_mm'][0]:g} x {ior['sensor_mm'][1]:g} mm sensor")
        s = (sigma_mm if sigma_mm is not None else math.sqrt(sx * sy)) / pixel
        marks.append((f[0], f[1], px, py, s))
    if not marks:
        raise ProjectError(f"{t.name}: no marks of the active photos and points")
    if dropped:
        notes.append(f"{dropped} image points of {t.name} left out (inactive, of a photo left out, or of a point"
                     " not in the .obc), as JAICOV leaves them")
    notes.append("mark precision: " + (f"{sigma_mm:g} mm for every mark" if sigma_mm is not None else
                                       "sqrt(sx sy) of the .phc (JAICOV's weights; AICON's a-priori is 0.0005 mm:"
                                       " sigma_mm)"))
    bars = []
    if os.path.isfile(files["scale"]):
        t = TextFile(files["scale"], sep=None)
        t.end_check("JAICOV's and AICON's files")
        for no, line in t.data_lines():
            rest = line[line.rfind('"') + 1:] if '"' in line else line.split(None, 1)[-1]
            f = rest.split()
            if len(f) < 5:
                raise ProjectError(f"{t.name}, line {no}: a scale bar is id \"name\" point_a point_b length sigma"
                                   " active")
            if f[4] == "0" or f[0] not in points or f[1] not in points:
                continue
            bars.append((f[0], f[1], t.number(no, f, 2, "length", positive=True),
                         t.number(no, f, 3, "sigma", nonnegative=True)))
    else:
        notes.append("no .scale file: the scale is free")
    notes.append("no control: a free network (the .obc coordinates and the .eor orientations are AICON's solution,"
                 " not used)")
    P = make_project([cam], photos, marks, scalebar_rows=bars, root=os.path.dirname(os.path.abspath(path)))
    P.notes = notes
    return P


def read_obc(path) -> dict:
    """The points of an ``.obc`` file (AICON's solution): ``{id: (xyz (3,), std (3,))}``, active ones."""
    t = TextFile(path, sep=None)
    out = {}
    for no, f in _file(t, 7):
        if len(f) >= 11 and f[8] == "0":
            continue
        v = [t.number(no, f, j, "value") for j in range(1, 7)]
        out[f[0]] = (np.array(v[:3]), np.array(v[3:]))
    return out
