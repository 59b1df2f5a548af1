"""Shared helpers of the add-on tests: a synthetic project with images, a Result from its truth."""
from __future__ import annotations

import os
import sys

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO not in sys.path:
    sys.path.insert(0, REPO)

from solver.sensor import camera as cm  # noqa: E402
from solver.geometry import rotation
from solver import simulate  # noqa: E402
from solver.project import Camera  # noqa: E402
from solver.result import empty_result  # noqa: E402


def synthetic_project(rng=1, sigma_px=0.0):
    """Eight photos of 60 points in a 2 x 1.5 x 0.5 m volume from two cameras with
    distortion (a landscape 640 x 480 and a portrait 360 x 480 one)."""
    g = np.random.default_rng(rng)
    xyz = np.column_stack([g.uniform(-1, 1, 60), g.uniform(-0.75, 0.75, 60), g.uniform(0, 0.5, 60)])
    p1 = cm.param_vector({"c": 4.8, "x0": 0.06, "y0": -0.04, "k1": -4e-3, "k2": 5e-5, "p1": 2e-4, "p2": -1e-4,
                          "b1": 1e-3, "b2": 5e-4})
    p2 = cm.param_vector({"c": 5.5, "x0": -0.05, "y0": 0.07, "k1": 3e-3, "p1": -1e-4})
    cams = [Camera("landscape", 640, 480, 0.01, p1, ("c", "x0", "y0", "k1")),
            Camera("portrait", 360, 480, 0.012, p2, ())]
    R, X0, pc = [], [], []
    for k in range(8):
        az = 2 * np.pi * k / 8
        pos = np.array([3.0 * np.cos(az), 2.6 * np.sin(az), 2.0 + 0.4 * (k % 2)])
        X0.append(pos)
        R.append(simulate.look_at(pos, g.normal(0, 0.1, 3) + [0, 0, 0.25], roll_deg=(0, 90, 180, 270)[k % 4]
                                  if k % 3 else 7.0))
        pc.append(k % 2)
    project, truth = simulate.build(cams, pc, np.array(R), np.array(X0), xyz, sigma_px=sigma_px, rng=g,
                                    control=[0, 1, 2, 3, 4], checkpoints=[5], scalebars=[(6, 7)])
    for ph in project.photos:
        ph.path = f"photos/{ph.id}.png"
    return project, truth


def truth_result(project, truth):
    """A Result holding the true orientation (stands in for a solve)."""
    r = empty_result(project)
    r.R, r.X0, r.xyz = truth["R"].copy(), truth["X0"].copy(), truth["xyz"].copy()
    r.camera_params = truth["camera_params"].copy()
    r.photo_ok[:] = True
    r.point_ok[:] = True
    r.method = ["truth"] * project.n_photos
    r.stage, r.converged, r.sigma0, r.rms_px, r.datum = "adjustment", True, 1.0, 0.0, "control"
    r.xyz_std = np.full((project.n_points, 3), 1e-3)
    m = project.marks
    res = np.zeros((len(m), 2))
    for i in range(project.n_photos):
        k = m.photo == i
        cam = project.cameras[project.photos[i].camera]
        res[k] = m.xy_px[k] - cm.project_to_pixel(cam, r.R[i], r.X0[i], r.xyz[m.point[k]])
    r.residuals_px = res
    r.used_marks = np.ones(len(m), bool)
    return r


def write_images(project, folder, value=0.5):
    """Grey PNG files at every photo's path (made with Blender's image API)."""
    import bpy
    for ph in project.photos:
        cam = project.cameras[ph.camera]
        path = os.path.join(folder, ph.path)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        img = bpy.data.images.new("tmp", cam.width_px, cam.height_px)
        px = np.full((cam.height_px, cam.width_px, 4), value, np.float32)
        # a checker so that undistortion is visible
        yy, xx = np.mgrid[0:cam.height_px, 0:cam.width_px]
        px[((yy // 40 + xx // 40) % 2) == 0, :3] = 0.2
        px[..., 3] = 1.0
        img.pixels.foreach_set(px.ravel())
        img.filepath_raw = path
        img.file_format = 'PNG'
        img.save()
        bpy.data.images.remove(img)
