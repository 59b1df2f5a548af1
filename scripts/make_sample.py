# SPDX-License-Identifier: GPL-3.0-or-later
"""Make the bundled sample project (``sample/``): photos rendered by Blender.

    .venv/bin/python scripts/make_sample.py [--out sample] [--keep-renders DIR]

A grey plate with two boxes (one of them stepped) carries circular targets
(a white disc inside a black ring).  Ten cameras with known orientation look
at it; Blender's Workbench engine renders each view as an ideal pinhole photo
with a known principal distance and principal point, and numpy then warps it
by a known lens distortion (the camera model of the project tables), adds a
little noise and writes it as a grey JPEG.

The marks are measurements, not the truth: each target is found in the JPEG
near its true projection and measured by an intensity-weighted blob centroid.
Targets that are occluded, seen too obliquely or cut by the image border are
not marked.  The script writes the project tables (cameras, photos, marks,
control, scale bar, check points), ``truth.json`` with the true cameras and
points, and prints how far the measured marks lie from the true projections.

Runs with the ``bpy`` module (the pinned bpy 5.0.1 of ``.venv``) or inside
Blender: ``blender --background --python scripts/make_sample.py -- --out sample``.
Deterministic apart from Blender's anti-aliasing (the noise has a fixed seed).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO not in sys.path:
    sys.path.insert(0, REPO)

import bpy  # noqa: E402

from solver.sensor import camera as cm  # noqa: E402
from solver.project import PARAM_KEYS, Camera, Photo, make_project  # noqa: E402
from solver.simulate import look_at  # noqa: E402
from solver.io.tables import write_project  # noqa: E402

# -- the true camera ------------------------------------------------------------
WIDTH, HEIGHT, PIXEL_MM = 1600, 1200, 0.015          # a 24 x 18 mm sensor
NOMINAL_FOCAL_MM = 20.0                              # what the lens says: the first guess
TRUE = {"c": 20.25, "x0": 0.060, "y0": -0.045, "k1": 6.0e-5, "k2": -4.0e-8}
ESTIMATE = ("c", "x0", "y0", "k1", "k2")
MARGIN_PX = 48                                       # overscan of the ideal render (distortion)
JPEG_QUALITY = 90
NOISE = 1.5 / 255                                    # image noise before JPEG
SIGMA_PX = 0.1                                       # a-priori sigma of a mark
MAX_INCIDENCE_DEG = 70                               # steeper views of a target are not marked

# -- the object (metres; plate top at z = 0) ----------------------------------------
PLATE = ((-0.50, -0.37, -0.02), (0.50, 0.37, 0.0))
BOXES = {  # name: (min corner, max corner)
    "box_a": ((-0.25, -0.04, 0.0), (-0.06, 0.16, 0.12)),
    "box_b_low": ((0.03, -0.19, 0.0), (0.27, 0.01, 0.08)),
    "box_b_high": ((0.03, -0.19, 0.08), (0.14, 0.01, 0.18)),
}
GREYS = {"plate": 0.05, "box_a": 0.09, "box_b_low": 0.07, "box_b_high": 0.11}  # linear
DISC_R, RING_R = 0.008, 0.016                        # white disc and black ring radii
RING_LIFT, DISC_LIFT = 0.0002, 0.0004                # above the surface (no z-fighting)


def targets():
    """Target centres (on the white disc) and their surface normals."""
    pts, nrm = [], []

    def add(p, n):
        n = np.asarray(n, float)
        pts.append(np.asarray(p, float) + DISC_LIFT * n)
        nrm.append(n)

    def clear_of_boxes(x, y, gap=0.03):
        for lo, hi in BOXES.values():
            if lo[0] - gap < x < hi[0] + gap and lo[1] - gap < y < hi[1] + gap:
                return False
        return True

    for y in (-0.32, -0.17, 0.0, 0.17, 0.32):            # the plate
        for x in (-0.45, -0.3, -0.15, 0.0, 0.15, 0.3, 0.45):
            if clear_of_boxes(x, y):
                add((x, y, 0.0), (0, 0, 1))
    (ax0, ay0, _), (ax1, ay1, az1) = BOXES["box_a"]
    for x, y in ((ax0 + 0.04, ay0 + 0.04), (ax1 - 0.04, ay0 + 0.04), (ax0 + 0.04, ay1 - 0.04),
                 (ax1 - 0.04, ay1 - 0.04), ((ax0 + ax1) / 2, (ay0 + ay1) / 2)):
        add((x, y, az1), (0, 0, 1))
    add((ax0 + 0.05, ay0, 0.06), (0, -1, 0))             # box A sides
    add((ax1 - 0.05, ay0, 0.06), (0, -1, 0))
    add((ax1, ay0 + 0.05, 0.06), (1, 0, 0))
    add((ax1, ay1 - 0.05, 0.06), (1, 0, 0))
    add((ax0, (ay0 + ay1) / 2, 0.06), (-1, 0, 0))
    add(((ax0 + ax1) / 2, ay1, 0.06), (0, 1, 0))
    (bx0, by0, _), (bx1, by1, bz1) = BOXES["box_b_low"]
    (_, _, _), (hx1, _, hz1) = BOXES["box_b_high"]
    add(((hx1 + bx1) / 2, by0 + 0.05, bz1), (0, 0, 1))  # the step
    add(((hx1 + bx1) / 2, by1 - 0.05, bz1), (0, 0, 1))
    add((bx0 + 0.035, by0 + 0.05, hz1), (0, 0, 1))       # the top
    add((bx0 + 0.075, by1 - 0.05, hz1), (0, 0, 1))
    add((bx0 + 0.04, by0, 0.04), (0, -1, 0))             # box B sides, low and high
    add((bx1 - 0.04, by0, 0.04), (0, -1, 0))
    add(((bx0 + hx1) / 2, by0, 0.13), (0, -1, 0))
    add((bx1, by0 + 0.05, 0.04), (1, 0, 0))
    add((bx1, by1 - 0.05, 0.04), (1, 0, 0))
    add((hx1, (by0 + by1) / 2, 0.13), (1, 0, 0))
    add(((bx0 + bx1) / 2, by1, 0.04), (0, 1, 0))
    add((bx0, (by0 + by1) / 2, 0.04), (-1, 0, 0))
    return np.round(np.array(pts), 6), np.array(nrm)


def cameras():
    """Twelve convergent views: ten around the object, alternately low and high,
    and two from above; views turned by 0, 90 or -90 degrees about their axis
    (for the self-calibration)."""
    aim = np.array([0.0, -0.01, 0.05])
    centres, Rs = [], []
    rolls = (0, 90, 0, -90, 0, 0, 90, 0, -90, 0)
    for k in range(10):
        az = np.radians(18 + 36 * k + (4 if k % 2 else -3))
        low = k % 2 == 0
        c = np.array([(0.80 if low else 0.72) * np.cos(az), (0.70 if low else 0.64) * np.sin(az),
                      0.34 if low else 0.70])
        centres.append(c)
        Rs.append(look_at(c, aim + [0.01 * (k % 3), -0.01 * (k % 2), -0.02 * low], roll_deg=rolls[k]))
    for c, roll in (((0.08, -0.18, 0.95), 0), ((-0.10, 0.14, 0.90), 90)):
        centres.append(np.array(c))
        Rs.append(look_at(c, aim, up=(0, 1, 0), roll_deg=roll))
    return np.array(centres), np.array(Rs)


# -- Blender scene --------------------------------------------------------------------
def _material(name, grey):
    m = bpy.data.materials.new(name)
    m.diffuse_color = (grey, grey, grey, 1.0)
    return m


def _mesh_object(name, verts, faces, mat):
    """A mesh object of one material in the scene's collection."""
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts, [], faces)
    me.materials.append(mat)
    ob = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def _box(name, lo, hi, mat):
    lo, hi = np.array(lo), np.array(hi)
    v = [(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    f = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return _mesh_object(name, v, f, mat)


def _disc(name, centre, normal, radius, mat, n=96):
    normal = normal / np.linalg.norm(normal)
    u = np.cross(normal, (0, 0, 1) if abs(normal[2]) < 0.9 else (1, 0, 0))
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    a = 2 * np.pi * np.arange(n) / n
    ring = centre + radius * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * v)
    verts = [tuple(centre)] + [tuple(p) for p in ring]
    faces = [(0, 1 + i, 1 + (i + 1) % n) for i in range(n)]
    return _mesh_object(name, verts, faces, mat)


def workbench_scene(render_aa="16"):
    """A factory-fresh scene rendered by Workbench: flat material colours, no
    outlines, cavities, shadows or highlights, the Standard view transform."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.render.engine = "BLENDER_WORKBENCH"
    sh = sc.display.shading
    sh.light = "FLAT"
    sh.color_type = "MATERIAL"
    for attr in ("show_object_outline", "show_cavity", "show_shadows", "show_specular_highlight", "show_xray"):
        if hasattr(sh, attr):
            setattr(sh, attr, False)
    sc.display.render_aa = render_aa
    sc.view_settings.view_transform = "Standard"
    sc.view_settings.look = "None"
    sc.render.film_transparent = False
    if sc.world is None:
        sc.world = bpy.data.worlds.new("World")
    sc.world.color = (0.02, 0.02, 0.02)
    return sc


def build_scene(xyz, normals):
    sc = workbench_scene()
    lo, hi = PLATE
    _box("plate", lo, hi, _material("plate", GREYS["plate"]))
    for name, (lo, hi) in BOXES.items():
        _box(name, lo, hi, _material(name, GREYS[name]))
    white, black = _material("target_white", 1.0), _material("target_black", 0.0)
    for j, (p, n) in enumerate(zip(xyz, normals)):
        surface = p - DISC_LIFT * n
        _disc(f"ring_{j + 1}", surface + RING_LIFT * n, n, RING_R, black)
        _disc(f"disc_{j + 1}", p, n, DISC_R, white)
    return sc, camera_object(sc, TRUE)


def camera_object(sc, true, supersample=1):
    """The scene's camera for the ideal render of the true camera (c, x0, y0), and
    the render settings (16-bit grey PNG, ``supersample`` times the resolution)."""
    cam = bpy.data.cameras.new("camera")
    ob = bpy.data.objects.new("camera", cam)
    sc.collection.objects.link(ob)
    sc.camera = ob
    # The ideal render is larger than the photo by MARGIN_PX on every side, so that
    # the distortion warp never samples outside it.
    w, h = WIDTH + 2 * MARGIN_PX, HEIGHT + 2 * MARGIN_PX
    sc.render.resolution_x, sc.render.resolution_y = w * supersample, h * supersample
    sc.render.resolution_percentage = 100
    sc.render.pixel_aspect_x = sc.render.pixel_aspect_y = 1.0
    cam.sensor_fit = "HORIZONTAL"
    cam.sensor_width = w * PIXEL_MM
    cam.lens_unit = "MILLIMETERS"
    cam.lens = true["c"]
    # Blender's shift moves the image window (in units of the larger image side):
    # the principal point then lies at -shift * sensor_width from the image centre.
    cam.shift_x = -true["x0"] / cam.sensor_width
    cam.shift_y = -true["y0"] / cam.sensor_width
    cam.clip_start, cam.clip_end = 0.05, 10.0
    sc.render.image_settings.file_format = "PNG"
    sc.render.image_settings.color_mode = "BW"
    sc.render.image_settings.color_depth = "16"
    return ob


def _load_grey(path):
    img = bpy.data.images.load(path)
    w, h = img.size
    buf = np.empty(w * h * 4, np.float32)
    img.pixels.foreach_get(buf)
    bpy.data.images.remove(img)
    return buf.reshape(h, w, 4)[::-1, :, 0].astype(float)  # top row first


def _save_jpeg(scene, grey, path):
    h, w = grey.shape
    img = bpy.data.images.new("photo", w, h, alpha=False)
    rgba = np.ones((h, w, 4), np.float32)
    rgba[..., :3] = grey[::-1, :, None]
    img.pixels.foreach_set(rgba.ravel())
    s = scene.render.image_settings
    old = (s.file_format, s.color_mode, s.color_depth)
    s.file_format, s.color_mode, s.quality = "JPEG", "BW", JPEG_QUALITY
    img.save_render(path, scene=scene)
    s.file_format = old[0]
    s.color_mode = old[1]
    bpy.data.images.remove(img)


def photo_camera(params):
    return Camera("cam", WIDTH, HEIGHT, PIXEL_MM, params, ESTIMATE)


def distort_render(ideal, params, rng):
    """The photo (distorted) from the ideal render: every photo pixel samples the
    render where its ray really points (measured -> ideal by the correction)."""
    from scipy import ndimage

    cam = photo_camera(params)
    render = Camera("render", WIDTH + 2 * MARGIN_PX, HEIGHT + 2 * MARGIN_PX, PIXEL_MM, params)
    yy, xx = np.mgrid[0:HEIGHT, 0:WIDTH]
    px = np.stack([xx + 0.5, yy + 0.5], axis=-1).reshape(-1, 2)
    ideal_mm = cm.undistort(cm.pixel_to_image(px, cam), params) + params[[cm.X0, cm.Y0]]
    src = cm.image_to_pixel(ideal_mm, render) - 0.5  # array index of the sampled position
    out = ndimage.map_coordinates(ideal, [src[:, 1], src[:, 0]], order=3, mode="nearest")
    out = out.reshape(HEIGHT, WIDTH) + rng.normal(0.0, NOISE, (HEIGHT, WIDTH))
    return np.clip(out, 0.0, 1.0)


def visible(scene, centre, X, n, rim_radius=RING_R, rim_drop=DISC_LIFT, max_incidence_deg=MAX_INCIDENCE_DEG):
    """Target X (normal n) seen whole from centre: facing it (within
    ``max_incidence_deg``) and not occluded at its centre nor at 12 points of its
    rim (``rim_radius`` around it, ``rim_drop`` below it)."""
    import mathutils

    d = centre - X
    dist = np.linalg.norm(d)
    if np.dot(n, d / dist) < np.cos(np.radians(max_incidence_deg)):
        return False
    u = np.cross(n, (0, 0, 1) if abs(n[2]) < 0.9 else (1, 0, 0))
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    dg = bpy.context.evaluated_depsgraph_get()
    probes = [X] + [X - rim_drop * n + rim_radius * (np.cos(a) * u + np.sin(a) * v) for a in np.linspace(0, 2 * np.pi, 12, endpoint=False)]
    for p in probes:
        ray = p - centre
        length = np.linalg.norm(ray)
        hit, *_ = scene.ray_cast(dg, mathutils.Vector(centre), mathutils.Vector(ray / length), distance=length - 0.003)
        if hit:
            return False
    return True


def measure_blob(img, guess, radius_px):
    """Intensity-weighted centroid of the white disc nearest ``guess`` (pixel frame),
    or None when it is not cleanly found."""
    from scipy import ndimage

    h = int(np.ceil(2.4 * radius_px)) + 3
    x, y = int(np.floor(guess[0])), int(np.floor(guess[1]))
    if x - h < 0 or y - h < 0 or x + h + 1 > img.shape[1] or y + h + 1 > img.shape[0]:
        return None
    win = img[y - h:y + h + 1, x - h:x + h + 1]
    lo, hi = np.percentile(win, 10), np.percentile(win, 99.5)
    if hi - lo < 0.3:
        return None
    mask = win > (lo + hi) / 2
    lab, nlab = ndimage.label(mask)
    if nlab == 0:
        return None
    gy, gx = guess[1] - (y - h) - 0.5, guess[0] - (x - h) - 0.5
    cy, cx = np.nonzero(lab)
    k = lab[cy, cx][np.argmin((cy - gy) ** 2 + (cx - gx) ** 2)]
    blob = lab == k
    if blob[0, :].any() or blob[-1, :].any() or blob[:, 0].any() or blob[:, -1].any():
        return None  # runs into the window edge: not an isolated disc
    if blob.sum() < 12:
        return None
    region = ndimage.binary_dilation(blob, iterations=1)
    wgt = np.where(region, np.clip(win - lo, 0.0, None), 0.0)
    iy, ix = np.mgrid[0:win.shape[0], 0:win.shape[1]]
    s = wgt.sum()
    return np.array([(wgt * ix).sum() / s + x - h + 0.5, (wgt * iy).sum() / s + y - h + 0.5])


def main(argv=None):
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=os.path.join(REPO, "sample"), help="the project folder to write")
    ap.add_argument("--keep-renders", metavar="DIR", help="also keep the ideal (undistorted) renders here")
    ap.add_argument("--verbose", action="store_true", help="print every mark's error and every rejected view")
    args = ap.parse_args(argv)

    rng = np.random.default_rng(20250601)
    xyz, normals = targets()
    centres, Rs = cameras()
    params = cm.param_vector(TRUE)
    ids = [str(j + 1) for j in range(len(xyz))]
    scene, cam_ob = build_scene(xyz, normals)
    out = os.path.abspath(args.out)
    os.makedirs(os.path.join(out, "photos"), exist_ok=True)
    tmp = tempfile.mkdtemp(prefix="crp-sample-")
    cam = photo_camera(params)
    photos, marks, errors, dropped = [], [], [], 0
    import mathutils

    try:
        for i, (C, R) in enumerate(zip(centres, Rs)):
            pid = f"IMG_{i + 1:02d}"
            M = np.eye(4)
            M[:3, :3], M[:3, 3] = R.T, C  # camera axes as columns: Blender's camera frame
            cam_ob.matrix_world = mathutils.Matrix(M.tolist())
            render_path = os.path.join(tmp, pid + ".png")
            scene.render.filepath = render_path
            bpy.ops.render.render(write_still=True)
            if args.keep_renders:
                os.makedirs(args.keep_renders, exist_ok=True)
                shutil.copy(render_path, args.keep_renders)
            photo = distort_render(_load_grey(render_path), params, rng)
            rel = f"photos/{pid}.jpg"
            _save_jpeg(scene, photo, os.path.join(out, rel))
            photos.append(Photo(pid, 0, rel))
            measured = _load_grey(os.path.join(out, rel))
            true_px = cm.project_to_pixel(cam, R, C, xyz)
            n_marked = 0
            for j in range(len(xyz)):
                if not visible(scene, C, xyz[j], normals[j]):
                    continue
                radius_px = TRUE["c"] * DISC_R / np.linalg.norm(xyz[j] - C) / PIXEL_MM
                m = measure_blob(measured, true_px[j], radius_px)
                if m is None or np.linalg.norm(m - true_px[j]) > 1.5:
                    dropped += 1
                    if args.verbose:
                        print("  rejected", pid, ids[j], None if m is None else m - true_px[j], true_px[j].round(1))
                    continue
                if args.verbose:
                    d = C - xyz[j]
                    ang = np.degrees(np.arccos(np.dot(normals[j], d / np.linalg.norm(d))))
                    print(f"  ok {pid} {ids[j]} angle {ang:.0f} err {np.linalg.norm(m - true_px[j]):.3f}")
                marks.append((pid, ids[j], round(float(m[0]), 4), round(float(m[1]), 4), SIGMA_PX))
                errors.append(m - true_px[j])
                n_marked += 1
            print(f"{pid}: {n_marked} targets marked", flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    # A point needs three rays to be a fair part of the sample: fewer are not marked.
    rays = {}
    for row in marks:
        rays[row[1]] = rays.get(row[1], 0) + 1
    few = {pt for pt in ids if rays.get(pt, 0) < 3}
    if few:
        print(f"not marked (fewer than 3 rays): {' '.join(sorted(few, key=int))}")
        keep = [k for k, row in enumerate(marks) if row[1] not in few]
        marks = [marks[k] for k in keep]
        errors = [errors[k] for k in keep]
    errors = np.array(errors)
    # Control: four plate targets near the corners and one on top of box B, held fixed.
    def nearest(p):
        return int(np.argmin(np.linalg.norm(xyz - p, axis=1)))

    control = [nearest(p) for p in ((-0.45, -0.32, 0), (0.45, -0.32, 0), (0.45, 0.32, 0), (-0.45, 0.32, 0),
                                    (0.07, -0.14, 0.18))]
    bar = (nearest((-0.45, 0.0, 0)), nearest((0.45, 0.0, 0)))
    checks = [nearest((-0.155, 0.06, 0.12)), nearest((0.2, -0.14, 0.08))]
    nominal = cm.param_vector({"c": NOMINAL_FOCAL_MM})
    cam_table = Camera("cam", WIDTH, HEIGHT, PIXEL_MM, nominal, ESTIMATE)
    project = make_project(
        [cam_table], photos, marks,
        control_rows=[(ids[j], *xyz[j], 0.0, 0.0, 0.0) for j in control],
        scalebar_rows=[(ids[bar[0]], ids[bar[1]], round(float(np.linalg.norm(xyz[bar[0]] - xyz[bar[1]])), 6), 0.0001)],
        checkpoint_rows=[(ids[j], *xyz[j]) for j in checks])
    write_project(project, out)
    truth = {
        "about": "the true cameras and points of the sample (scripts/make_sample.py); object frame in metres,"
                 " R turns object vectors into the camera frame (project.py)",
        "camera": {"camera": "cam", "width_px": WIDTH, "height_px": HEIGHT, "pixel_mm": PIXEL_MM,
                   **{k: float(params[i]) for i, k in enumerate(PARAM_KEYS)}},
        "photos": {p.id: {"center": centres[i].tolist(), "R": Rs[i].tolist()} for i, p in enumerate(photos)},
        "points": {ids[j]: {"xyz": xyz[j].tolist(), "normal": normals[j].tolist(), "marked": ids[j] not in few}
                   for j in range(len(xyz))},
        "control": [ids[j] for j in control],
        "scalebar": [ids[bar[0]], ids[bar[1]]],
        "checkpoints": [ids[j] for j in checks],
        "marks_vs_truth_px": {"rms": float(np.sqrt(np.mean(errors ** 2))), "max": float(np.abs(errors).max()),
                              "n": int(len(errors)), "dropped": int(dropped)},
    }
    with open(os.path.join(out, "truth.json"), "w", encoding="utf-8") as f:
        json.dump(truth, f, indent=1)
        f.write("\n")
    rays = np.bincount(project.marks.point, minlength=project.n_points)
    print(f"{len(photos)} photos, {len(xyz)} targets, {len(marks)} marks ({dropped} views rejected);"
          f" rays per point {rays.min()}..{rays.max()}")
    print(f"measured marks minus true projections: rms {truth['marks_vs_truth_px']['rms']:.3f} px,"
          f" max {truth['marks_vs_truth_px']['max']:.3f} px; mean {errors.mean(axis=0).round(3)} px")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
