"""Synthetic networks with known truth, for tests, benchmarks and planning.

Each generator returns ``(project, truth)``; ``truth`` is a dict with
``R (m,3,3)``, ``X0 (m,3)``, ``xyz (n,3)``, ``camera_params (ncam,10)`` and
``blunder`` (bool per mark).  Marks are the true projections through the full
camera model plus Gaussian noise of ``sigma_px``; marks off the image or
behind the camera are dropped.

The ``with_*`` functions make a user's wrong marks in a project: ids swapped,
x and y swapped on a photo, marks moved, random blunders.
"""
from __future__ import annotations

import numpy as np

from .sensor import camera as cm
from .geometry import rotation
from .geometry.similarity import similarity_transform
from .project import Camera, Photo, Project, make_project, replace


def look_at(center, target, up=(0.0, 0.0, 1.0), roll_deg=0.0) -> np.ndarray:
    """R of a camera at ``center`` looking at ``target`` (camera -z toward it),
    image y toward ``up``, then turned by ``roll_deg`` about its axis (kappa)."""
    center, target, up = (np.asarray(v, float) for v in (center, target, up))
    back = center - target
    z = back / np.linalg.norm(back)
    x = np.cross(up, z)
    if np.linalg.norm(x) < 1e-9:  # looking along up: pick any x
        x = np.cross((0.0, 1.0, 0.0), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])  # rows: camera axes in object frame
    return rotation.rz(np.radians(roll_deg)) @ R


def observe(project_cameras, photo_camera, R, X0, xyz, sigma_px=0.0, rng=None, margin_px=0.0):
    """Project all points into all photos; returns rows (photo_idx, point_idx, x, y)
    of the visible ones (in front, inside the image)."""
    rng = np.random.default_rng(rng)
    rows = []
    for i in range(len(R)):
        cam = project_cameras[photo_camera[i]]
        uvw = cm.camera_coordinates(R[i], X0[i], xyz)
        front = uvw[:, 2] < 0
        # only points whose pinhole image falls near the frame go through the (slow) distortion
        with np.errstate(divide="ignore", invalid="ignore"):
            ideal = -cam.c * uvw[:, :2] / uvw[:, 2:3]
        half = 0.75 * np.array(cam.sensor_mm)
        front &= np.all(np.abs(ideal) < half, axis=1)
        px = np.full((len(xyz), 2), np.nan)
        if front.any():
            px[front] = cm.project_to_pixel(cam, R[i], X0[i], xyz[front])
        px = px + rng.normal(0.0, sigma_px, px.shape) if sigma_px > 0 else px
        ok = front & np.all(np.isfinite(px), axis=1)
        ok &= (px[:, 0] > margin_px) & (px[:, 0] < cam.width_px - margin_px)
        ok &= (px[:, 1] > margin_px) & (px[:, 1] < cam.height_px - margin_px)
        for j in np.flatnonzero(ok):
            rows.append((i, j, px[j, 0], px[j, 1]))
    return rows


def build(cameras, photo_camera, R, X0, xyz, *, sigma_px=0.5, rng=0, blunder_fraction=0.0,
          blunder_px=(15.0, 40.0), control=None, control_sigma=0.0, scalebars=(), checkpoints=None,
          point_names=None, margin_px=0.0):
    """Make a Project from a true network.

    control: indices of points that become full control points (fixed when
    control_sigma is 0, else weighted, with that noise added).
    scalebars: (i, j) point index pairs, made into exact distances.
    """
    rng = np.random.default_rng(rng)
    R = np.asarray(R, float)
    X0 = np.asarray(X0, float)
    xyz = np.asarray(xyz, float)
    names = point_names or [str(j + 1) for j in range(len(xyz))]
    photos = [Photo(str(i + 1), int(photo_camera[i]), "") for i in range(len(R))]
    rows = observe(cameras, photo_camera, R, X0, xyz, sigma_px, rng, margin_px)
    blunder = np.zeros(len(rows), bool)
    if blunder_fraction > 0 and rows:
        k = max(1, int(round(blunder_fraction * len(rows))))
        idx = rng.choice(len(rows), k, replace=False)
        blunder[idx] = True
        for t in idx:
            i, j, x, y = rows[t]
            mag = rng.uniform(*blunder_px)
            ang = rng.uniform(0, 2 * np.pi)
            rows[t] = (i, j, x + mag * np.cos(ang), y + mag * np.sin(ang))
    # order marks by photo then point name, as a user's table would be
    marks = [(photos[i].id, names[j], x, y, max(sigma_px, 1e-3)) for i, j, x, y in rows]
    ctrl = []
    if control is not None:
        for j in control:
            noisy = xyz[j] + (rng.normal(0, control_sigma, 3) if control_sigma > 0 else 0)
            ctrl.append((names[j], *noisy, control_sigma, control_sigma, control_sigma))
    sb = [(names[a], names[b], float(np.linalg.norm(xyz[a] - xyz[b])), 0.0) for a, b in scalebars]
    ck = [(names[j], *xyz[j]) for j in (checkpoints or ())]
    project = make_project(cameras, photos, marks, ctrl, sb, ck)
    # truth re-indexed to the project's point order
    order = [names.index(pid) for pid in project.point_ids]
    truth = {"R": R, "X0": X0, "xyz": xyz[order], "camera_params": np.array([c.params for c in cameras]),
             "blunder": blunder}
    return project, truth


def default_camera(cid="1", width_px=4000, height_px=3000, pixel_mm=0.006, c=24.0, estimate=(), **params):
    p = cm.param_vector({"c": c, **params})
    return Camera(cid, width_px, height_px, pixel_mm, p, tuple(estimate))


# -- the networks of Hattori & Myint (1995) -----------------------------------------
def hattori_stereo(sigma_px=0.5, rng=0):
    """A 12-point stereo pair over a 5 x 5 x 0.5 m field, c = 45 mm, vertical photos
    from about 6.5 m with a 2 m base (the paper's first experiment)."""
    g = np.random.default_rng(rng)
    xyz = np.column_stack([g.uniform(0, 5, 12), g.uniform(0, 5, 12), g.uniform(0, 0.5, 12)])
    cam = default_camera(width_px=6000, height_px=6000, pixel_mm=0.01, c=45.0)
    centres = np.array([[1.5, 2.5, 6.5], [3.5, 2.5, 6.5]]) + g.normal(0, 0.05, (2, 3))
    R = np.array([rotation.from_opk(*np.radians(g.normal(0, 3, 3))) for _ in range(2)])
    return build([cam], [0, 0], R, centres, xyz, sigma_px=sigma_px, rng=g)


def hattori_convergent(sigma_px=0.5, rng=0, estimate=(), **camera_params):
    """Ten convergent photos around 63 points in a 5 x 4 x 2 m field, every second
    photo turned by 90 degrees in kappa (the paper's calibration experiment)."""
    g = np.random.default_rng(rng)
    xyz = np.column_stack([g.uniform(0, 5, 63), g.uniform(0, 4, 63), g.uniform(0, 2, 63)])
    cam = default_camera(width_px=5000, height_px=5000, pixel_mm=0.008, c=28.0, estimate=estimate, **camera_params)
    centre = np.array([2.5, 2.0, 1.0])
    X0, R = [], []
    for k in range(10):
        az = 2 * np.pi * k / 10
        pos = centre + np.array([7.0 * np.cos(az), 6.0 * np.sin(az), 3.0 + 1.0 * (k % 2)])
        X0.append(pos)
        R.append(look_at(pos, centre + g.normal(0, 0.2, 3), roll_deg=90.0 * (k % 2)))
    return build([cam], [0] * 10, np.array(R), np.array(X0), xyz, sigma_px=sigma_px, rng=g)


def ring_network(n_photos=20, n_points=100, *, planar=False, sigma_px=0.3, rng=0, radius=3.0,
                 estimate=("c", "x0", "y0", "k1", "k2", "p1", "p2"), blunder_fraction=0.0, **camera_params):
    """Photos on two rings around a 1 x 1 m target field (flat when ``planar``,
    else with 0.3 m relief), rolled by 0/90/180/270 degrees: a calibration network."""
    g = np.random.default_rng(rng)
    z = np.zeros(n_points) if planar else g.uniform(0, 0.3, n_points)
    xyz = np.column_stack([g.uniform(0, 1, n_points), g.uniform(0, 1, n_points), z])
    params = {"k1": -2e-4, "k2": 1e-7, "p1": 1e-5, "p2": -1e-5, "x0": 0.02, "y0": -0.03}
    params.update(camera_params)
    cam = default_camera(width_px=3000, height_px=2000, pixel_mm=0.005, c=12.0, estimate=estimate, **params)
    centre = np.array([0.5, 0.5, 0.0])
    X0, R = [], []
    for k in range(n_photos):
        az = 2 * np.pi * k / max(1, (n_photos + 1) // 2)
        elev = np.radians(45 if k % 2 == 0 else 65)
        pos = centre + radius * np.array([np.cos(az) * np.cos(elev), np.sin(az) * np.cos(elev), np.sin(elev)])
        X0.append(pos)
        R.append(look_at(pos, centre + g.normal(0, 0.05, 3), roll_deg=90.0 * (k % 4)))
    return build([cam], [0] * n_photos, np.array(R), np.array(X0), xyz, sigma_px=sigma_px, rng=g,
                 blunder_fraction=blunder_fraction)


def aerial_block(strips=4, per_strip=10, *, sigma_px=0.5, rng=0, origin=(500000.0, 5000000.0, 0.0),
                 points_per_photo=60, height=600.0, overlap=0.6, sidelap=0.3, blunder_fraction=0.0):
    """A vertical aerial block in map coordinates of a million metres (UTM-like):
    near-planar terrain with 20 m relief, c = 50 mm, 60 % / 30 % overlap."""
    g = np.random.default_rng(rng)
    cam = default_camera(width_px=6000, height_px=4000, pixel_mm=0.006, c=50.0)
    gw = height * cam.sensor_mm[0] / cam.c  # ground footprint across track... along x
    gh = height * cam.sensor_mm[1] / cam.c
    bx, by = gw * (1 - overlap), gh * (1 - sidelap)
    X0, R = [], []
    for s in range(strips):
        for k in range(per_strip):
            kk = k if s % 2 == 0 else per_strip - 1 - k
            X0.append(np.array(origin) + [kk * bx, s * by, height] + g.normal(0, 2, 3))
            R.append(rotation.rz(np.pi if s % 2 else 0.0) @ rotation.from_opk(*np.radians(g.normal(0, 1, 3))))
    X0 = np.array(X0)
    n = points_per_photo * strips * per_strip // 4
    lo = np.array(origin)[:2] - [gw / 2, gh / 2]
    hi = np.array(origin)[:2] + [(per_strip - 1) * bx + gw / 2, (strips - 1) * by + gh / 2]
    xy = g.uniform(lo, hi, (n, 2))
    xyz = np.column_stack([xy, origin[2] + 20 * g.random(n)])
    return build([cam], [0] * len(X0), np.array(R), X0, xyz, sigma_px=sigma_px, rng=g,
                 blunder_fraction=blunder_fraction)


def project_truth_errors(result, truth):
    """Angle (deg) and position errors of a result against the truth, after the
    best similarity transform of the projection centres (for free-network results)."""
    ok = result.photo_ok
    s, Rt, t = similarity_transform(result.X0[ok], truth["X0"][ok])
    X0 = s * result.X0[ok] @ Rt.T + t
    R = result.R[ok] @ Rt.T
    dang = np.array([angle_deg(R[i], truth["R"][ok][i]) for i in range(ok.sum())])
    dpos = np.linalg.norm(X0 - truth["X0"][ok], axis=1)
    return dang, dpos


def angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """The angle (deg) of the rotation between two rotation matrices."""
    return float(np.degrees(np.linalg.norm(rotation.log_so3(Ra @ Rb.T))))


def facade_network(n_positions=14, n_points=600, *, sigma_px=0.5, rng=0, distance=15.0, width=30.0,
                   height=15.0, estimate=("c", "x0", "y0", "k1", "k2", "p1", "p2"), c=20.0,
                   k1=-1.0e-4, k2=5e-8, blunder_fraction=0.0, **camera_params):
    """A building facade photographed from the street: a wall ``width`` x ``height`` m
    with 0.5 m of relief (recessed windows, balconies), ``2 n_positions`` photos
    from ``distance`` m in a row along it, two per position (one level, one
    tilted up and rolled by 90 degrees), each turned toward the part of the
    facade in front of it; a 7152 x 5368 px camera (36 x 27 mm, c = 20 mm)
    with strong radial distortion (about 170 px in the corners)."""
    g = np.random.default_rng(rng)
    x = g.uniform(0, width, n_points)
    zf = g.uniform(0, height, n_points)
    depth = np.where(g.random(n_points) < 0.3, -0.5 * g.random(n_points), 0.5 * g.random(n_points) ** 2)
    xyz = np.column_stack([x, depth, zf])  # facade in the x-z plane, the street at y = -distance
    params = {"k1": k1, "k2": k2, "p1": 0.0, "p2": 0.0, "x0": 0.05, "y0": -0.04}
    params.update(camera_params)
    cam = default_camera(width_px=7152, height_px=5368, pixel_mm=0.005, c=c, estimate=estimate, **params)
    X0, R = [], []
    for k in range(n_positions):
        px = width * (k + 0.5) / n_positions
        for tilt in (0, 1):
            pos = np.array([px + g.normal(0, 0.5), -distance + g.normal(0, 0.5), 1.6 + 4.0 * tilt])
            target = np.array([px + g.normal(0, 2.0) + (k - n_positions / 2) * 0.3, 0.0,
                               height * (0.35 + 0.3 * tilt) + g.normal(0, 0.5)])
            X0.append(pos)
            R.append(look_at(pos, target, roll_deg=90.0 * tilt))
    return build([cam], [0] * len(X0), np.array(R), np.array(X0), xyz, sigma_px=sigma_px, rng=g,
                 blunder_fraction=blunder_fraction)


# -- a user's wrong marks ----------------------------------------------------------------------------
def with_ids_swapped(project: Project, a: int, b: int) -> Project:
    """The project with the point ids of marks ``a`` and ``b`` swapped."""
    pt = project.marks.point.copy()
    pt[a], pt[b] = pt[b], pt[a]
    return project.with_marks(replace(project.marks, point=pt))


def with_xy_swapped(project: Project, photo: int) -> tuple[Project, np.ndarray]:
    """The project with x and y swapped on every mark of photo index ``photo``, and those marks."""
    sel = np.flatnonzero(project.marks.photo == photo)
    xy = project.marks.xy_px.copy()
    xy[sel] = xy[sel][:, ::-1]
    return project.with_marks(replace(project.marks, xy_px=xy)), sel


def with_marks_moved(project: Project, marks, d_px) -> Project:
    """The project with the marks ``marks`` moved by ``d_px`` (px, (2,) or one row per mark)."""
    xy = project.marks.xy_px.copy()
    xy[marks] += d_px
    return project.with_marks(replace(project.marks, xy_px=xy))


def with_random_blunders(project: Project, share: float, px=(5.0, 40.0), rng=0) -> tuple[Project, np.ndarray]:
    """The project with ``share`` of its marks (drawn by ``rng``) moved by ``px[0]``
    to ``px[1]`` pixels in a random direction, and which (bool per mark)."""
    g = np.random.default_rng(rng)
    n = len(project.marks.xy_px)
    m = int(round(share * n))
    idx = g.choice(n, m, replace=False)
    ang, mag = g.uniform(0, 2 * np.pi, m), g.uniform(px[0], px[1], m)
    moved = with_marks_moved(project, idx, np.column_stack([mag * np.cos(ang), mag * np.sin(ang)]))
    return moved, np.isin(np.arange(n), idx)


def with_marks_anywhere(project: Project, share: float, rng=0) -> tuple[Project, np.ndarray]:
    """The project with ``share`` of its marks (drawn by ``rng``) clicked anywhere in
    their image (uniform over it: a mark on the wrong spot, which stays inside the
    image), and which (bool per mark).  The same draws as the sweeps of issue 10."""
    g = np.random.default_rng(rng)
    mk = project.marks
    n = len(mk.xy_px)
    m = int(round(share * n))
    idx = g.choice(n, m, replace=False)
    cams = [project.cameras[project.photos[i].camera] for i in mk.photo[idx]]
    size = np.array([(c.width_px, c.height_px) for c in cams], float).reshape(-1, 2)
    u = np.column_stack([g.uniform(0, 1, m), g.uniform(0, 1, m)])
    return with_marks_moved(project, idx, u * size - mk.xy_px[idx]), np.isin(np.arange(n), idx)
