"""A small synthetic project for the GUI scripts and the headless GUI tests.

Six photos on a ring around a 1 x 1 m field of 30 circular targets (with
relief), camera 1500 x 1000 px with radial distortion, marks = true centres +
0.3 px noise.  The photos are rendered (area-sampled bright discs on a dark
gradient) as Blender images, so the marks, their refinement and the overlays
can be seen.  Then, to show every overlay:

* five points are not marked on photo "3" (predictions after the solve),
* one mark on photo "2" is moved by 12 px (a blunder: flagged, red residual),
* after the solve, a new point "N1" is marked on photo "1" only (its epipolar
  line appears on the other photos).

Run inside Blender (the add-on registered): ``build(scene)``.
"""
from __future__ import annotations

import numpy as np

SIZE = (1500, 1000)
PIXEL_MM = 0.01
CONTROL = ("1", "6", "10", "19", "22")
HIDDEN_ON_3 = ("3", "8", "14", "21", "27")
BLUNDER = ("2", "11", 12.0)  # photo, point, px


def network(seed=4):
    from solver.geometry import rotation
    from solver import simulate  # noqa: F401
    g = np.random.default_rng(seed)
    n = 30
    xyz = np.column_stack([g.uniform(0, 1, n), g.uniform(0, 1, n), g.uniform(0, 0.25, n)])
    cam = simulate.default_camera("cam", width_px=SIZE[0], height_px=SIZE[1], pixel_mm=PIXEL_MM, c=12.0,
                                  estimate=("c", "x0", "y0", "k1", "k2", "p1", "p2"), k1=-4e-4, x0=0.05,
                                  y0=-0.03)
    centre = np.array([0.5, 0.5, 0.1])
    X0, R = [], []
    for k in range(6):
        az = 2 * np.pi * k / 6 + 0.3
        elev = np.radians(50 if k % 2 == 0 else 62)
        pos = centre + 2.2 * np.array([np.cos(az) * np.cos(elev), np.sin(az) * np.cos(elev), np.sin(elev)])
        X0.append(pos)
        R.append(simulate.look_at(pos, centre + g.normal(0, 0.03, 3), roll_deg=[0, 90, 0, -90, 0, 180][k]))
    # a first guess of the camera that is not the truth
    project, truth = simulate.build([cam], [0] * 6, np.array(R), np.array(X0), xyz, sigma_px=0.3, rng=g,
                                    margin_px=20)
    project.cameras[0].params = project.cameras[0].params * 0 + np.array([12.3, 0, 0, 0, 0, 0, 0, 0, 0, 0])
    return project, truth


def render_photo(cam, R, X0, xyz, params, radius_px=6.0, seed=0):
    """(h, w, 4) float32 RGBA, rows top-down: bright discs at the projections."""
    from solver.sensor import camera as cm
    w, h = cam.width_px, cam.height_px
    yy, xx = np.mgrid[0:h, 0:w]
    img = 0.25 + 0.12 * (xx / w) + 0.08 * (yy / h)
    img = img + np.random.default_rng(seed).normal(0, 0.004, img.shape)
    uvw = cm.camera_coordinates(R, X0, xyz)
    front = uvw[:, 2] < 0
    px = cm.project_to_pixel(cam, R, X0, xyz[front], params)
    ss = 4
    t = (np.arange(ss) + 0.5) / ss
    r = int(radius_px) + 2
    for cx, cy in px:
        if not (r < cx < w - r and r < cy < h - r):
            continue
        c0, r0 = int(cx) - r, int(cy) - r
        gx = (np.arange(c0, c0 + 2 * r + 1)[:, None] + t[None, :]).ravel()
        gy = (np.arange(r0, r0 + 2 * r + 1)[:, None] + t[None, :]).ravel()
        X, Y = np.meshgrid(gx, gy)
        cover = ((X - cx) ** 2 + (Y - cy) ** 2 <= radius_px ** 2).reshape(2 * r + 1, ss, 2 * r + 1, ss)
        cover = cover.mean(axis=(1, 3))
        patch = img[r0:r0 + 2 * r + 1, c0:c0 + 2 * r + 1]
        img[r0:r0 + 2 * r + 1, c0:c0 + 2 * r + 1] = patch + (0.92 - patch) * cover
    rgba = np.empty((h, w, 4), np.float32)
    rgba[..., 0] = img
    rgba[..., 1] = img * 0.97
    rgba[..., 2] = img * 0.93
    rgba[..., 3] = 1.0
    return np.clip(rgba, 0, 1)


def make_image(name, rgba):
    import bpy
    h, w = rgba.shape[:2]
    img = bpy.data.images.get(name)
    if img is not None:
        bpy.data.images.remove(img)
    img = bpy.data.images.new(name, w, h, alpha=False)
    img.pixels.foreach_set(np.ascontiguousarray(rgba[::-1]).ravel())  # Blender's rows go bottom-up
    img.pack()
    return img


def build(scene, *, solve=True, images=True, undistort=False):
    """Fill ``scene.crp`` with the demo project (and its rendered photos), solve it,
    and add the overlays' cases.  Returns (project, truth)."""
    import bpy
    from addon import bridge
    project, truth = network()
    crp = scene.crp
    bridge.scene_from_project(crp, project)
    bridge.ensure_points(crp)
    if images:
        for i, ph in enumerate(crp.photos):
            rgba = render_photo(project.cameras[0], truth["R"][i], truth["X0"][i], truth["xyz"],
                                truth["camera_params"][0], seed=i)
            ph.image = make_image("photo " + ph.name, rgba)
    # five control points with their true coordinates (1 mm): the scene is in metres
    for name in CONTROL:
        j = project.point_ids.index(name)
        pt = crp.points[name]
        pt.kind = 'CONTROL'
        pt.control = truth["xyz"][j]
        pt.control_sigma = (0.001, 0.001, 0.001)
    p3 = crp.photos["3"]
    for name in HIDDEN_ON_3:
        k = p3.find_mark(name)
        if k >= 0:
            p3.marks.remove(k)
    ph, pt, d = BLUNDER
    k = crp.photos[ph].find_mark(pt)
    if k >= 0:
        crp.photos[ph].marks[k].x_px += d
    crp.settings.undistort_backgrounds = undistort
    if solve:
        res = bpy.ops.crp.solve()
        if res != {'FINISHED'}:
            raise RuntimeError(f"the demo solve failed: {res}")
    # a new point marked on photo 1 only: its epipolar line shows on the others
    j = 0
    from solver.sensor import camera as cm
    Xn = np.array([0.42, 0.55, 0.12])
    p1 = crp.photos["1"]
    xy = cm.project_to_pixel(project.cameras[0], truth["R"][j], truth["X0"][j], Xn[None], truth["camera_params"][0])
    m = p1.marks.add()
    m.point, m.x_px, m.y_px, m.sigma_px = "N1", float(xy[0, 0]), float(xy[0, 1]), 0.5
    if crp.points.get("N1") is None:
        crp.points.add().name = "N1"
    crp.active_point_index = crp.points.find("N1")
    return project, truth
