"""Export a solve as a COLMAP text model with the photos undistorted to pinhole.

The layout is the one COLMAP's image undistorter writes, which OpenMVS,
Gaussian-splatting and NeRF tools read as it is::

    FOLDER/images/<photo>.png      the undistorted photos
    FOLDER/sparse/0/cameras.txt    one PINHOLE camera per camera: fx fy cx cy
    FOLDER/sparse/0/images.txt     per photo: qw qx qy qz tx ty tz, the camera, the name,
                                   then its marks (undistorted) with their point ids
    FOLDER/sparse/0/points3D.txt   per point: X Y Z, colour, error, track

Geometry.  The undistorted photo (solver.undistort_image) keeps the size,
pixel pitch and principal point of the photo, so its pinhole camera is
``fx = fy = c / pixel_mm``, ``cx = width/2 + x0/pixel_mm``, ``cy = height/2 -
y0/pixel_mm`` in pixels (COLMAP's pixel frame is ours: origin at the top-left
corner, the centre of the first pixel at 0.5).  COLMAP's camera looks along
+z with y down, ours along -z with y up, so COLMAP's world-to-camera rotation
is ``F R`` with ``F = diag(1, -1, -1)`` and its translation ``-F R X0``;
``qw qx qy qz`` is that rotation as a unit quaternion (Hamilton, w first).
"""
from __future__ import annotations

import os

import numpy as np

from ..project import ProjectError
from ..sensor import undistort as ud
from .images import read_image, write_png
from .outputs import Staging, staged

F = np.diag([1.0, -1.0, -1.0])


def quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (w >= 0)."""
    R = np.asarray(R, float)
    t = np.trace(R)
    if t > 0:
        s = 2.0 * np.sqrt(1.0 + t)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quaternion_matrix(q) -> np.ndarray:
    """Inverse of :func:`quaternion`."""
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def pinhole(cam, params) -> tuple:
    """(fx, fy, cx, cy) in pixels of the undistorted photo of a camera."""
    p = np.asarray(params, float)
    f = p[0] / cam.pixel_mm
    return f, f, cam.width_px / 2 + p[1] / cam.pixel_mm, cam.height_px / 2 - p[2] / cam.pixel_mm


def world_to_camera(R: np.ndarray, X0: np.ndarray) -> tuple:
    """COLMAP's (R, t) of a photo: x_cam = R X + t (camera +z forward, y down)."""
    Rc = F @ R
    return Rc, -Rc @ X0


def _image_name(photo, write_images: bool) -> str:
    base = os.path.basename(photo.path.replace("\\", "/")) if photo.path else ""
    stem = os.path.splitext(base)[0] if base else f"photo_{photo.id}"
    if write_images:
        return stem + ".png"
    return base or stem + ".png"


def write_colmap(result, folder, *, images: bool = True, reader=None, writer=None, used_only: bool = True,
                 progress=None, staging: Staging | None = None) -> dict:
    """Write the COLMAP model (and, with ``images``, the undistorted photos).

    reader(path) -> array (h, w[, c]) reads a photo (default: PNG/PPM here,
    other formats with Pillow); writer(path, array) writes one (default PNG;
    the file name always ends in .png).  Photos that are not oriented are left
    out; points need to be solved and marks used by the adjustment
    (``used_only``).  progress(fraction) is called after each photo.  Every
    file is staged and renamed into place once all are written (or when the
    caller commits ``staging``): a failure leaves an existing model as it was.
    Returns ``{"images": n written, "skipped": {photo id:
    reason}, "points": n, "cameras": n, "folder": path}``.
    """
    with staged(staging) as st:
        return _write_colmap(result, os.fspath(folder), images, reader or read_image, writer, used_only, progress, st)


def _write_colmap(result, folder, images, reader, writer, used_only, progress, st: Staging) -> dict:
    P = result.project
    model = os.path.join(folder, "sparse", "0")
    img_dir = os.path.join(folder, "images")
    if writer is None:
        def writer(path, image):
            write_png(path, image, staging=st)
    else:
        user_writer = writer

        def writer(path, image):  # the caller's writer, through a temporary file
            tmp = st.path(path)
            user_writer(tmp, image)
    cams = P.cameras
    params = np.asarray(result.camera_params, float)
    oriented = [i for i in range(P.n_photos) if result.photo_ok[i]]
    if not oriented:
        raise ProjectError("no photo is oriented: nothing to export to COLMAP")
    names, seen = {}, set()
    for i in oriented:
        n = _image_name(P.photos[i], images)
        if n in seen:
            stem, ext = os.path.splitext(n)
            n = f"{stem}_{P.photos[i].id}{ext}"
        seen.add(n)
        names[i] = n

    # marks on the undistorted photos
    m = P.marks
    used = np.ones(len(m), bool) if (result.used_marks is None or not used_only) else result.used_marks.copy()
    keep = used & result.photo_ok[m.photo] & result.point_ok[m.point]
    und = np.full((len(m), 2), np.nan)
    cam_of_mark = np.array([P.photos[i].camera for i in m.photo], int) if len(m) else np.zeros(0, int)
    for k, cam in enumerate(cams):
        sel = cam_of_mark == k
        if sel.any():
            und[sel] = ud.undistort_points_px(m.xy_px[sel], cam, params[k])

    # reprojection error on the undistorted photos, per mark
    err = np.full(len(m), np.nan)
    for i in oriented:
        sel = np.flatnonzero((m.photo == i) & keep)
        if not len(sel):
            continue
        fx, fy, cx, cy = pinhole(cams[P.photos[i].camera], params[P.photos[i].camera])
        Rc, t = world_to_camera(result.R[i], result.X0[i])
        xc = result.xyz[m.point[sel]] @ Rc.T + t
        uv = np.column_stack([fx * xc[:, 0] / xc[:, 2] + cx, fy * xc[:, 1] / xc[:, 2] + cy])
        err[sel] = np.linalg.norm(uv - und[sel], axis=1)

    # the undistorted photos (and the colour of the points)
    skipped, written = {}, 0
    colour = np.full((P.n_points, 3), 128, np.uint8)
    coloured = np.zeros(P.n_points, bool)
    if images:
        for n_done, i in enumerate(oriented):
            if progress is not None:
                progress(n_done / len(oriented))
            ph = P.photos[i]
            cam = cams[ph.camera]
            if not ph.path:
                skipped[ph.id] = "the photo has no image file"
                continue
            path = ph.path if os.path.isabs(ph.path) else os.path.join(P.root or "", ph.path)
            try:
                pix = np.asarray(reader(path))
            except (ProjectError, OSError, ValueError) as e:
                skipped[ph.id] = str(e)
                continue
            if pix.shape[0] != cam.height_px or pix.shape[1] != cam.width_px:
                skipped[ph.id] = (f"{os.path.basename(path)} is {pix.shape[1]} x {pix.shape[0]} px, camera"
                                  f" {cam.id} is {cam.width_px} x {cam.height_px} px")
                continue
            out = ud.undistort_image(pix, cam, params[ph.camera])
            writer(os.path.join(img_dir, names[i]), out)
            written += 1
            sel = np.flatnonzero((m.photo == i) & keep)
            sel = sel[~coloured[m.point[sel]]]
            if len(sel):
                c = ud.sample_bilinear(out, und[sel])
                c = np.clip(np.rint(c), 0, 255).astype(np.uint8)
                colour[m.point[sel]] = c[:, :3] if c.ndim == 2 and c.shape[1] >= 3 else \
                    np.repeat(c.reshape(len(sel), -1)[:, :1], 3, axis=1)
                coloured[m.point[sel]] = True

    # cameras.txt
    lines = ["# Camera list with one line of data per camera:",
             "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
             f"# Number of cameras: {len(cams)}"]
    for k, cam in enumerate(cams):
        fx, fy, cx, cy = pinhole(cam, params[k])
        lines.append(f"{k + 1} PINHOLE {cam.width_px} {cam.height_px} {_n(fx)} {_n(fy)} {_n(cx)} {_n(cy)}")
    _write(st, os.path.join(model, "cameras.txt"), lines)

    # images.txt: every mark of the photo is a POINT2D; its index is used by the tracks
    point_id = np.where(result.point_ok, np.arange(P.n_points) + 1, -1)
    track = {j: [] for j in range(P.n_points)}
    lines = ["# Image list with two lines of data per image:",
             "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
             "#   POINTS2D[] as (X, Y, POINT3D_ID)",
             f"# Number of images: {len(oriented)}"]
    for i in oriented:
        Rc, t = world_to_camera(result.R[i], result.X0[i])
        q = quaternion(Rc)
        lines.append(f"{i + 1} {' '.join(_n(v) for v in q)} {' '.join(_n(v) for v in t)} "
                     f"{P.photos[i].camera + 1} {names[i]}")
        sel = np.flatnonzero((m.photo == i) & np.all(np.isfinite(und), axis=1))
        pts = []
        for n, s in enumerate(sel):
            pid = int(point_id[m.point[s]]) if keep[s] else -1
            pts.append(f"{_n(und[s, 0])} {_n(und[s, 1])} {pid}")
            if pid > 0:
                track[int(m.point[s])].append((i + 1, n))
        lines.append(" ".join(pts))
    _write(st, os.path.join(model, "images.txt"), lines)

    # points3D.txt
    lines = ["# 3D point list with one line of data per point:",
             "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)"]
    n_points = 0
    body = []
    for j in range(P.n_points):
        if not result.point_ok[j] or not track[j]:
            continue
        e = err[(m.point == j) & keep]
        e = float(np.nanmean(e)) if np.isfinite(e).any() else 0.0
        X = result.xyz[j]
        body.append(f"{j + 1} {_n(X[0])} {_n(X[1])} {_n(X[2])} {colour[j, 0]} {colour[j, 1]} {colour[j, 2]} {_n(e)} "
                    + " ".join(f"{a} {b}" for a, b in track[j]))
        n_points += 1
    lines.append(f"# Number of points: {n_points}")
    _write(st, os.path.join(model, "points3D.txt"), lines + body)
    return {"images": written, "skipped": skipped, "points": n_points, "cameras": len(cams), "folder": folder}


def _n(v) -> str:
    """A number in full precision, also for numpy 2 scalars (whose repr names the type)."""
    return repr(float(v))


def _write(st: Staging, path, lines):
    st.write_text(path, "\n".join(lines) + "\n", newline="\n")
