# SPDX-License-Identifier: GPL-3.0-or-later
"""Make the coded-target sample (``sample_coded/``): photos rendered by Blender
of an object carrying our own printed target sheets, and no marks at all.

    .venv/bin/python scripts/make_coded_sample.py [--out sample_coded]

The object: a grey plate with two boxes.  Paper sheets printed by
``python -m solver targets-sheet`` (the SVG, imported with Blender's SVG
importer, so the targets are exactly those of the sheet) lie on the plate and
on the boxes' faces: the 81 coded targets, 15 mm dots.  Uncoded light dots
(retro-reflective style, 15 mm) sit on the bare grey faces.  Twelve
cameras look at it from all round, some turned about their axis, some low
and oblique; Blender's Workbench renders each view as an ideal pinhole photo
(4 x 4 supersampled without anti-aliasing: each pixel the area covered),
numpy blurs it (a different defocus per photo), warps it by a known lens
distortion (the camera model of the project tables), adds noise and writes a
grey JPEG (scripts/make_sample.py's helpers).

Written: cameras.csv (nominal focal length, parameters to estimate),
photos.csv, control.csv (four coded targets on the plate, as a calibrated
target field would give them), checkpoints.csv (two on the boxes), and
``truth.json``: the true camera, orientations and target centres, and per
photo the targets a person would mark (facing the camera at most
MAX_INCIDENCE_DEG off, not occluded, the whole dot inside the photo and at
least 2 * MIN_SEMI_AXIS_PX across), with their true image positions.  No
marks.csv: ``python -m solver detect sample_coded -o OUT`` makes it.

Runs with the ``bpy`` module or inside Blender (``blender --background
--python scripts/make_coded_sample.py -- --out sample_coded``).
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
for p in (REPO, os.path.join(REPO, "scripts")):
    if p not in sys.path:
        sys.path.insert(0, p)

import bpy  # noqa: E402
import addon_utils  # noqa: E402  (Blender's, after bpy)
import mathutils  # noqa: E402
from scipy import ndimage  # noqa: E402

import make_sample as ms  # noqa: E402  (the scene helpers, the JPEG writer, the distortion warp)
from solver.io import sheet  # noqa: E402
from solver.io.tables import write_project  # noqa: E402
from solver.project import PARAM_KEYS, Camera, Photo, make_project  # noqa: E402
from solver.sensor import camera as cm  # noqa: E402
from solver.simulate import look_at  # noqa: E402

# -- the true camera (the photo format of scripts/make_sample.py: 1600 x 1200, 15 um) ---------------------
WIDTH, HEIGHT, PIXEL_MM = ms.WIDTH, ms.HEIGHT, ms.PIXEL_MM
NOMINAL_FOCAL_MM = 16.0
TRUE = {"c": 16.4, "x0": -0.05, "y0": 0.035, "k1": -2.2e-4, "k2": 6.0e-7}
ESTIMATE = ("c", "x0", "y0", "k1", "k2")
BLUR_PX = (0.5, 1.2)  # Gaussian defocus, per photo in this range
#: the ideal photo is rendered without anti-aliasing at SUPERSAMPLE times the resolution and averaged
#: over SUPERSAMPLE x SUPERSAMPLE blocks: every pixel the covered area, exactly centred (Workbench's
#: anti-aliasing patterns shift the whole image by a few hundredths of a pixel, e.g. (+0.04, -0.05) px
#: at 16 samples: more than the detector's own error)
SUPERSAMPLE = 4
JPEG_QUALITY = 88
MAX_INCIDENCE_DEG = 70  # a person would not mark a target seen more obliquely,
MIN_SEMI_AXIS_PX = 2.5  # or whose dot is less than 5 px across in its narrowest direction

# -- the object (metres; plate top at z = 0) -------------------------------------------------------------
PLATE = ((-0.60, -0.45, -0.02), (0.60, 0.45, 0.0))
BOX_A = ((-0.40, -0.10, 0.0), (0.0, 0.20, 0.25))
BOX_B = ((0.12, -0.28, 0.0), (0.42, -0.03, 0.12))
GREY = {"plate": 0.06, "box_a": 0.09, "box_b": 0.075}
PAPER, INK, DOT = 0.75, 0.015, 0.9  # linear greys: sheet paper, printed black, uncoded light dots
DOT_DIAMETER_MM = 15.0
PAPER_LIFT, INK_LIFT = 0.0003, 0.0006  # above the surface (no z-fighting)
MARGIN_MM = 5.0

# The sheets: (ids, page width x height in mm, origin of the page's lower-left corner, page x axis, page y axis)
# page axes are unit vectors in the object frame; their cross product is the face's outward normal.
X, Y, Z = np.eye(3)
SHEETS = [
    (range(1, 13), (800.0, 92.0), (-0.40, -0.44, 0.0), X, Y),  # plate, front strip
    (range(13, 25), (800.0, 92.0), (0.40, 0.44, 0.0), -X, -Y),  # plate, back strip (upside down)
    (range(25, 40), (380.0, 280.0), (-0.39, -0.09, BOX_A[1][2]), X, Y),  # box A top
    (range(40, 52), (380.0, 230.0), (-0.39, BOX_A[0][1], 0.01), X, Z),  # box A front (-y)
    (range(52, 62), (280.0, 230.0), (BOX_A[1][0], -0.09, 0.01), Y, Z),  # box A right (+x)
    (range(62, 72), (380.0, 230.0), (-0.01, BOX_A[1][1], 0.01), -X, Z),  # box A back (+y)
    (range(72, 82), (280.0, 230.0), (0.13, -0.27, BOX_B[1][2]), X, Y),  # box B top
]
# uncoded light dots on bare faces: (centre, normal)
UNCODED = ([((x, y, 0.0), Z) for x in (-0.53, -0.47) for y in (-0.25, -0.1, 0.05, 0.2, 0.33)]
           + [((x, y, 0.0), Z) for x in (0.48, 0.54) for y in (-0.3, -0.15, 0.0, 0.15, 0.3)]
           + [((x, BOX_B[0][1], z), -Y) for x in (0.17, 0.27, 0.37) for z in (0.04, 0.085)]
           + [((BOX_A[0][0], y, z), -X) for y in (-0.05, 0.05, 0.15) for z in (0.07, 0.18)])


def cameras():
    """Twelve views: eight around at two heights, two low and oblique, two from above;
    some turned about their axis (for the self-calibration)."""
    aim = np.array([0.0, 0.0, 0.06])
    centres, Rs = [], []
    rolls = (0, 90, 0, -90, 0, 90, 0, -90)
    for k in range(8):
        az = np.radians(-100 + 45 * k + (5 if k % 2 else -4))
        low = k % 2 == 0
        r, h = (0.95, 0.55) if low else (0.78, 0.85)
        centres.append(np.array([r * np.cos(az), r * np.sin(az), h]))
        Rs.append(look_at(centres[-1], aim + [0.02 * (k % 3), -0.02 * (k % 2), 0.0], roll_deg=rolls[k]))
    for c, a, roll in (((-1.0, -0.45, 0.4), (-0.2, 0.0, 0.1), 0), ((1.05, 0.2, 0.32), (0.1, -0.05, 0.05), 0),
                       ((0.08, -0.12, 1.2), (0.0, 0.0, 0.0), 0), ((-0.12, 0.16, 1.1), (0.0, 0.0, 0.0), 90)):
        centres.append(np.array(c))
        Rs.append(look_at(centres[-1], np.array(a), up=(0, 1, 0) if c[2] > 1 else (0, 0, 1), roll_deg=roll))
    return np.array(centres), np.array(Rs)


# -- the sheets as meshes --------------------------------------------------------------------------------
def _sheet_meshes(ids, page_mm, tmp):
    """The sheet's page as meshes (paper, ink) in page coordinates (metres, x right,
    y up, lower-left corner at 0), imported from the SVG that targets-sheet writes;
    and the target centres in the same coordinates."""
    path = os.path.join(tmp, f"sheet_{min(ids)}.svg")
    written = sheet.write_sheet(path, list(ids), DOT_DIAMETER_MM, f"{page_mm[0]}x{page_mm[1]}", MARGIN_MM)
    if len(written) != 1:
        raise RuntimeError(f"sheet of ids {min(ids)}-{max(ids)} does not fit on its page {page_mm}")
    lay = sheet.layout(list(ids), DOT_DIAMETER_MM, page_mm, MARGIN_MM)
    before = set(bpy.data.objects)
    bpy.ops.import_curve.svg(filepath=path)
    new = [o for o in bpy.data.objects if o not in before]
    dg = bpy.context.evaluated_depsgraph_get()
    paper, ink = [], []
    for o in new:
        o.data.resolution_u = 32  # circles within 1e-4 of their radius
    dg.update()
    for o in new:
        me = bpy.data.meshes.new_from_object(o.evaluated_get(dg))
        v = np.array([tuple(o.matrix_world @ x.co) for x in me.vertices])
        f = [tuple(p.vertices) for p in me.polygons]
        white = o.active_material is not None and min(o.active_material.diffuse_color[:3]) > 0.5
        (paper if white else ink).append((v, f))
        bpy.data.meshes.remove(me)
    for o in new:
        bpy.data.objects.remove(o)
    centres = np.array([(x / 1000.0, (page_mm[1] - y) / 1000.0) for _, x, y in lay.pages[0]])
    return paper, ink, centres


def _place(name, parts, origin, ex, ey, lift, mat):
    verts, faces = [], []
    n = np.cross(ex, ey)
    for v, f in parts:
        base = len(verts)
        verts += [tuple(origin + p[0] * ex + p[1] * ey + lift * n) for p in v]
        faces += [tuple(base + i for i in face) for face in f]
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts, [], faces)
    me.materials.append(mat)
    ob = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(ob)


def build_scene(tmp):
    """The scene; returns (point ids, centres (n, 3), normals (n, 3), radius)."""
    sc = ms.workbench_scene(render_aa="OFF")  # supersampled instead (SUPERSAMPLE)
    addon_utils.enable("io_curve_svg", default_set=True)
    ms._box("plate", *PLATE, ms._material("plate", GREY["plate"]))
    ms._box("box_a", *BOX_A, ms._material("box_a", GREY["box_a"]))
    ms._box("box_b", *BOX_B, ms._material("box_b", GREY["box_b"]))
    paper_m, ink_m, dot_m = ms._material("paper", PAPER), ms._material("ink", INK), ms._material("dot", DOT)
    names, xyz, nrm = [], [], []
    for ids, page, origin, ex, ey in SHEETS:
        paper, ink, centres = _sheet_meshes(ids, page, tmp)
        o = np.asarray(origin, float)
        _place(f"paper_{min(ids)}", paper, o, ex, ey, PAPER_LIFT, paper_m)
        _place(f"ink_{min(ids)}", ink, o, ex, ey, INK_LIFT, ink_m)
        n = np.cross(ex, ey)
        for i, (u, v) in zip(ids, centres):
            names.append(str(i))
            xyz.append(o + u * ex + v * ey + INK_LIFT * n)
            nrm.append(n)
    r = DOT_DIAMETER_MM / 2000.0
    for k, (c, n) in enumerate(UNCODED):
        c, n = np.asarray(c, float), np.asarray(n, float)
        ms._disc(f"dot_{k + 1}", c + INK_LIFT * n, n, r, dot_m, n=128)
        names.append(f"dot{k + 1}")
        xyz.append(c + INK_LIFT * n)
        nrm.append(n)
    ob = ms.camera_object(sc, TRUE, SUPERSAMPLE)
    return sc, ob, names, np.array(xyz), np.array(nrm), r


def _image_ellipses(cam, R, C, xyz, normals, r, n=32):
    """Per target: the smaller semi-axis of its dot's image (px) and how far its
    dot reaches from the centre, from the projected rim."""
    a = 2 * np.pi * np.arange(n) / n
    u = np.cross(normals, np.where(np.abs(normals[:, 2:3]) < 0.9, [[0, 0, 1.0]], [[1.0, 0, 0]]))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(normals, u)
    rim = xyz[:, None] + r * (np.cos(a)[None, :, None] * u[:, None] + np.sin(a)[None, :, None] * v[:, None])
    px = cm.project_to_pixel(cam, R, C, rim.reshape(-1, 3)).reshape(len(xyz), n, 2)
    d = px - px.mean(axis=1, keepdims=True)
    cov = np.einsum("kni,knj->kij", d, d) / n  # an ellipse sampled evenly in its parameter: A A^T / 2
    semi = np.sqrt(2 * np.linalg.eigvalsh(cov)[:, 0])
    return semi, np.linalg.norm(d, axis=2).max(axis=1)


def main(argv=None):
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=os.path.join(REPO, "sample_coded"), help="the project folder to write")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(20251217)
    out = os.path.abspath(args.out)
    os.makedirs(os.path.join(out, "photos"), exist_ok=True)
    tmp = tempfile.mkdtemp(prefix="crp-coded-sample-")
    params = cm.param_vector(TRUE)
    cam = Camera("cam", WIDTH, HEIGHT, PIXEL_MM, params, ESTIMATE)
    try:
        scene, cam_ob, names, xyz, normals, r = build_scene(tmp)
        centres, Rs = cameras()
        photos, views = [], {}
        for i, (C, R) in enumerate(zip(centres, Rs)):
            pid = f"IMG_{i + 1:02d}"
            M = np.eye(4)
            M[:3, :3], M[:3, 3] = R.T, C
            cam_ob.matrix_world = mathutils.Matrix(M.tolist())
            render_path = os.path.join(tmp, pid + ".png")
            scene.render.filepath = render_path
            bpy.ops.render.render(write_still=True)
            blur = float(rng.uniform(*BLUR_PX))
            big = ms._load_grey(render_path)
            area = big.reshape(big.shape[0] // SUPERSAMPLE, SUPERSAMPLE, big.shape[1] // SUPERSAMPLE,
                               SUPERSAMPLE).mean(axis=(1, 3))
            ideal = ndimage.gaussian_filter(area, blur, mode="nearest")
            photo = ms.distort_render(ideal, params, rng)
            rel = f"photos/{pid}.jpg"
            ms._save_jpeg(scene, photo, os.path.join(out, rel))
            photos.append(Photo(pid, 0, rel))
            true_px = cm.project_to_pixel(cam, R, C, xyz)
            semi, reach = _image_ellipses(cam, R, C, xyz, normals, r)
            inside = ((true_px[:, 0] > reach) & (true_px[:, 0] < WIDTH - reach)
                      & (true_px[:, 1] > reach) & (true_px[:, 1] < HEIGHT - reach) & (semi >= MIN_SEMI_AXIS_PX))
            seen = [j for j in range(len(xyz)) if inside[j] and ms.visible(scene, C, xyz[j], normals[j], r, 0.0,
                                                                           MAX_INCIDENCE_DEG)]
            views[pid] = {"blur_px": round(blur, 3), "center": C.tolist(), "R": R.tolist(),
                          "visible": {names[j]: [round(float(v), 4) for v in true_px[j]] for j in seen}}
            print(f"{pid}: {len(seen)} targets visible, blur {blur:.2f} px", flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    idx = {n: j for j, n in enumerate(names)}
    control = ["1", "12", "13", "24"]
    checks = ["32", "76"]
    nominal = cm.param_vector({"c": NOMINAL_FOCAL_MM})
    project = make_project([Camera("cam", WIDTH, HEIGHT, PIXEL_MM, nominal, ESTIMATE)], photos, [],
                           control_rows=[(p, *xyz[idx[p]], 0.0, 0.0, 0.0) for p in control],
                           checkpoint_rows=[(p, *xyz[idx[p]]) for p in checks])
    write_project(project, out)
    os.remove(os.path.join(out, "marks.csv"))  # no marks: detection makes them
    truth = {
        "about": "the true camera, orientations and targets of the coded sample (scripts/make_coded_sample.py);"
                 " object frame in metres, R turns object vectors into the camera frame (solver/project.py);"
                 " photos.<id>.visible: the targets a person would mark there, with their true image positions",
        "camera": {"camera": "cam", "width_px": WIDTH, "height_px": HEIGHT, "pixel_mm": PIXEL_MM,
                   **{k: float(params[i]) for i, k in enumerate(PARAM_KEYS)}},
        "dot_diameter_mm": DOT_DIAMETER_MM,
        "points": {n: {"xyz": [round(float(v), 7) for v in xyz[j]], "normal": normals[j].tolist(),
                       "coded": not n.startswith("dot")} for j, n in enumerate(names)},
        "photos": views,
        "control": control,
        "checkpoints": checks,
    }
    with open(os.path.join(out, "truth.json"), "w", encoding="utf-8") as f:
        json.dump(truth, f, indent=1)
        f.write("\n")
    n_vis = sum(len(v["visible"]) for v in views.values())
    print(f"{len(photos)} photos, {len(names)} targets ({sum(1 for n in names if not n.startswith('dot'))} coded),"
          f" {n_vis} visible target images -> {out}")


if __name__ == "__main__":
    main()
