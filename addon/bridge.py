# SPDX-License-Identifier: GPL-3.0-or-later
"""THE bridge between the add-on's properties (``scene.crp``) and the solver.

The only module of the add-on that imports the solver.  Three directions:

* :func:`project_from_scene`: ``scene.crp`` -> ``solver.project.Project``
  (validated; bad input raises ``ProjectError`` naming the photo or point),
  plus an :class:`Index` that maps the project's arrays back to the properties.
* :func:`scene_from_project`: a Project (e.g. read from project tables) ->
  ``scene.crp`` (replacing its cameras, photos, points and scale bars).
* :func:`apply_result`: a solver ``Result`` -> ``scene.crp`` (solved values,
  residuals, flags, the summary and the result JSON).

Object coordinates in ``crp`` are relative to ``crp.offset`` (see
properties.py); the Project is in full coordinates (float64).
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field

import numpy as np

# The add-on's one door into the solver: every solver module it uses is imported here.
try:  # inside the installed extension (the solver is the add-on's sibling package)
    from ..solver import live, worker as solver_worker  # GUI: live re-solves, the solver's process
    from ..solver.sensor import targets, undistort as _undist
    from ..solver.geometry import epipolar, rotation as _rot
    from ..solver.io import calibration, colmap, dbat, jaicov, photomodeler, points_csv, report, tables as _tables
    from ..solver import pipeline, result as _result
    from ..solver import measure  # modelling: measurements with their joint covariance
    from ..solver.geometry import fitting  # modelling: planes, cylinders, rectangles
    from ..solver.sensor import camera as sensor_camera  # modelling: projection onto the undistorted photos
    from ..solver.project import PARAM_NAMES, Camera, Photo, Project, ProjectError, UserFrame, make_project
    from ..solver.approximation.feasibility import camera_problem, value_problem  # the solver's ranges
    from ..solver.referencing import commands as target_commands, loop as referencing  # addon/targets.py
except ImportError:  # a source checkout, with the repository root on sys.path
    from solver import live, worker as solver_worker  # GUI: live re-solves, the solver's process
    from solver.sensor import targets, undistort as _undist
    from solver.geometry import epipolar, rotation as _rot
    from solver.io import calibration, colmap, dbat, jaicov, photomodeler, points_csv, report, tables as _tables
    from solver import pipeline, result as _result
    from solver import measure  # modelling: measurements with their joint covariance
    from solver.geometry import fitting  # modelling: planes, cylinders, rectangles
    from solver.sensor import camera as sensor_camera  # modelling: projection onto the undistorted photos
    from solver.project import PARAM_NAMES, Camera, Photo, Project, ProjectError, UserFrame, make_project
    from solver.approximation.feasibility import camera_problem, value_problem  # the solver's ranges
    from solver.referencing import commands as target_commands, loop as referencing  # addon/targets.py

from .precision import double, doubles, set_double, set_doubles

__all__ = ["ProjectError", "Index", "project_from_scene", "scene_from_project", "apply_result",
           "solve", "read_tables", "write_tables", "write_report", "camera_model", "undistort_marks_px"]

#: control coordinates larger than this are shifted by a whole-number offset
_OFFSET_ABOVE = 1.0e4


# -- properties -> Project ----------------------------------------------------------------
@dataclass
class Index:
    """How the arrays of a Project map back onto ``scene.crp``."""
    photos: list = field(default_factory=list)  # per project photo: its index in crp.photos
    cameras: list = field(default_factory=list)  # per project camera: its index in crp.cameras
    marks: list = field(default_factory=list)  # per project mark: (crp photo index, mark index)
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    warnings: list = field(default_factory=list)


def camera_model(cam_props, solved=True) -> Camera:
    """A solver Camera from a crp camera (its solved values when ``solved`` and there are any)."""
    params = np.array(cam_props.best_params() if solved else cam_props.values(), float)
    prior = np.array(cam_props.priors(), float)
    prior[prior <= 0] = np.nan
    return Camera(cam_props.name, int(cam_props.width_px), int(cam_props.height_px), cam_props.pixel_size(),
                  params, cam_props.estimate(), None if np.all(np.isnan(prior)) else prior)


def _abspath(path):
    if not path:
        return ""
    try:
        import bpy
        return bpy.path.abspath(path)
    except ImportError:  # pragma: no cover - bridge used without Blender
        return path


def project_from_scene(crp, *, no_control=None) -> tuple:
    """Build the solver's Project from ``scene.crp``; returns (project, index).

    Photos and marks whose ``use`` is off are left out.  Raises ProjectError
    with a message naming the photo, point or camera at fault; nothing in
    ``crp`` is changed."""
    idx = Index(offset=np.array(crp.offset, float))
    if no_control is None:
        no_control = crp.settings.no_control
    cam_of = {}
    cameras = []
    names = set()
    for k, c in enumerate(crp.cameras):
        if not c.name:
            raise ProjectError(f"camera {k + 1} in the camera list has no name")
        if c.name in names:
            raise ProjectError(f"camera {c.name!r} is listed twice")
        names.add(c.name)
        if double(c, "c") <= 0:
            raise ProjectError(f"camera {c.name!r}: the principal distance c must be positive (type a first value)")
        why = camera_problem(c.width_px, c.height_px, double(c, "pixel_mm"), double(c, "c"))
        if why:
            raise ProjectError(f"camera {c.name!r}: {why}")
    photos, mark_rows = [], []
    used_cams = []
    for i, ph in enumerate(crp.photos):
        if not ph.use:
            continue
        cam = crp.cameras.get(ph.camera)
        if cam is None:
            raise ProjectError(f"photo {ph.name!r} names camera {ph.camera!r}, which is not in the camera list"
                               if ph.camera else f"photo {ph.name!r} has no camera")
        if ph.camera not in cam_of:
            cam_of[ph.camera] = len(cameras)
            cameras.append(camera_model(cam, solved=False))
            used_cams.append(list(crp.cameras).index(cam))
        w, h = cam.width_px, cam.height_px
        if ph.image is not None and tuple(ph.image.size) not in ((0, 0), (w, h)):
            raise ProjectError(f"photo {ph.name!r} is {ph.image.size[0]} x {ph.image.size[1]} px but its camera "
                               f"{cam.name!r} is {w} x {h} px")
        seen = set()
        for j, m in enumerate(ph.marks):
            if not m.use:
                continue
            if not m.point:
                raise ProjectError(f"photo {ph.name!r}: mark {j + 1} has no point name")
            if m.point in seen:
                raise ProjectError(f"photo {ph.name!r}: point {m.point!r} is marked twice")
            seen.add(m.point)
            x, y = m.xy()
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ProjectError(f"photo {ph.name!r}: the mark of point {m.point!r} is not a number")
            if not (0 <= x <= w and 0 <= y <= h):
                raise ProjectError(f"photo {ph.name!r}: the mark of point {m.point!r} at ({x:.1f}, "
                                   f"{y:.1f}) px is outside the {w} x {h} px image")
            s = double(m, "sigma_px")
            why = value_problem(s, sigma_px=True, image_px=max(w, h))
            if why:
                raise ProjectError(f"photo {ph.name!r}: the mark of point {m.point!r}: {why}")
            mark_rows.append((ph.name, m.point, x, y, s))
            idx.marks.append((i, j))
        photos.append(Photo(ph.name, cam_of[ph.camera], _abspath(ph.filepath)))
        idx.photos.append(i)
    idx.cameras = used_cams
    if not photos:
        raise ProjectError("there are no photos to solve")
    if not mark_rows:
        raise ProjectError("there are no marks: mark points on the photos first")
    marked = {r[1] for r in mark_rows}
    off = idx.offset
    control_rows, check_rows = [], []
    for p in crp.points:
        if p.kind == 'TIE':
            continue
        if p.name not in marked:
            idx.warnings.append(f"{p.kind.lower()} point {p.name!r} is not marked on any photo and is left out")
            continue
        xyz = np.array(doubles(p, "control")) + off
        if p.kind == 'CHECK':
            check_rows.append((p.name, *xyz))
            continue
        if no_control:
            continue
        use = np.array(p.used_axes())
        xyz[~use] = np.nan
        sig = np.array(doubles(p, "control_sigma"))
        if np.any(sig < 0):
            raise ProjectError(f"control point {p.name!r}: a standard deviation is negative")
        control_rows.append((p.name, *xyz, *sig))
    bars = []
    for s in crp.scalebars:
        if not s.a or not s.b or s.a == s.b:
            raise ProjectError(f"scale bar {s.a!r}-{s.b!r}: it needs two different points")
        distance = double(s, "distance")
        if distance <= 0:
            raise ProjectError(f"scale bar {s.a}-{s.b}: the distance must be positive")
        for q in (s.a, s.b):
            if q not in marked:
                raise ProjectError(f"scale bar {s.a}-{s.b}: point {q!r} is not marked on any photo")
        bars.append((s.a, s.b, distance, double(s, "sigma")))
    project = make_project(cameras, photos, mark_rows, control_rows, bars, check_rows)
    f = crp.frame
    if f.use:
        def pidx(name, what, required=True):
            if not name:
                if required:
                    raise ProjectError(f"frame from points: the {what} is not set")
                return None
            if name not in project.point_ids:
                raise ProjectError(f"frame from points: the {what} {name!r} is not marked on any photo")
            return project.point_index(name)
        project.frame = UserFrame(origin=pidx(f.origin, "origin"), x_axis=pidx(f.x_axis, "X axis point"),
                                  plane=pidx(f.plane, "plane point", False), plane_is_z=bool(f.plane_is_z),
                                  distance_a=pidx(f.distance_a, "distance point", False),
                                  distance_b=pidx(f.distance_b, "distance point", False),
                                  distance=double(f, "distance") if double(f, "distance") > 0 else None)
    return project, idx


# -- Project -> properties ------------------------------------------------------------------
def choose_offset(xyz: np.ndarray) -> np.ndarray:
    """A whole-number shift (per axis) that brings large coordinates near zero."""
    xyz = np.asarray(xyz, float).reshape(-1, 3)
    off = np.zeros(3)
    for a in range(3):
        v = xyz[:, a][np.isfinite(xyz[:, a])]
        if len(v) and np.max(np.abs(v)) > _OFFSET_ABOVE:
            off[a] = math.floor(float(np.median(v)) / 100.0) * 100.0
    return off


#: Blender keeps at most 63 bytes of an item's name (MAX_NAME): a longer id would be cut
_MAX_NAME_BYTES = 63


def _check_names(P: Project) -> None:
    for what, ids in (("camera", [c.id for c in P.cameras]), ("photo", [p.id for p in P.photos]),
                      ("point", list(P.point_ids))):
        for i in ids:
            if len(str(i).encode("utf-8")) > _MAX_NAME_BYTES:
                raise ProjectError(f"{what} {str(i)!r} has a name of {len(str(i).encode('utf-8'))} bytes; "
                                   f"Blender keeps at most {_MAX_NAME_BYTES}: shorten it")


def scene_from_project(crp, project: Project) -> None:
    """Replace the cameras, photos, points and scale bars of ``crp`` by a
    Project's (the result of an earlier solve is cleared)."""
    P = project
    _check_names(P)  # before anything is cleared: the import is all or nothing
    known = np.concatenate([P.control.xyz, P.checkpoints.xyz]) if len(P.control) + len(P.checkpoints) else \
        np.zeros((0, 3))
    off = choose_offset(known)
    crp.cameras.clear()
    crp.photos.clear()
    crp.points.clear()
    crp.scalebars.clear()
    clear_result(crp)
    crp.offset = [int(v) for v in off]
    for cam in P.cameras:
        c = crp.cameras.add()
        c.name = cam.id
        c.width_px, c.height_px = cam.width_px, cam.height_px
        set_double(c, "pixel_mm", cam.pixel_mm)
        c.set_values(cam.params)
        for k, n in enumerate(PARAM_NAMES):
            setattr(c, "est_" + n, n in cam.estimate)
            if cam.prior_sigma is not None and np.isfinite(cam.prior_sigma[k]):
                set_double(c, "prior_" + n, cam.prior_sigma[k])
    m = P.marks
    order = np.lexsort((m.point, m.photo))
    by_photo = {i: [] for i in range(P.n_photos)}
    for t in order:
        by_photo[int(m.photo[t])].append(t)
    for i, ph in enumerate(P.photos):
        p = crp.photos.add()
        p.name = ph.id
        p.camera = P.cameras[ph.camera].id
        if ph.path:
            path = ph.path if os.path.isabs(ph.path) else os.path.join(P.root or "", ph.path)
            p.filepath = os.path.abspath(path) if (P.root or os.path.isabs(path)) else ph.path
        for t in by_photo[i]:
            mk = p.marks.add()
            mk.point = P.point_ids[m.point[t]]
            mk.set_xy(m.xy_px[t, 0], m.xy_px[t, 1])
            set_double(mk, "sigma_px", m.sigma_px[t])
    kind = {}
    for q in range(len(P.control)):
        kind[int(P.control.point[q])] = ("CONTROL", q)
    for q in range(len(P.checkpoints)):
        kind.setdefault(int(P.checkpoints.point[q]), ("CHECK", q))
    for j, pid in enumerate(P.point_ids):
        pt = crp.points.add()
        pt.name = pid
        if j not in kind:
            continue
        k, q = kind[j]
        pt.kind = k
        if k == "CHECK":
            set_doubles(pt, "control", P.checkpoints.xyz[q] - off)
            continue
        xyz = P.control.xyz[q]
        have = np.isfinite(xyz)
        pt.control_use = 'FULL' if have.all() else ('Z' if have[2] and not have[0] else 'XY')
        set_doubles(pt, "control", np.where(have, xyz - off, 0.0))
        set_doubles(pt, "control_sigma", np.nan_to_num(P.control.sigma[q]))
    for b in range(len(P.scalebars)):
        s = crp.scalebars.add()
        s.a, s.b = P.point_ids[P.scalebars.a[b]], P.point_ids[P.scalebars.b[b]]
        set_double(s, "distance", P.scalebars.distance[b])
        set_double(s, "sigma", P.scalebars.sigma[b])
    crp.frame.use = P.frame is not None
    if P.frame is not None:
        f = crp.frame
        name = lambda j: P.point_ids[j] if j is not None else ""  # noqa: E731
        f.use = True
        f.origin, f.x_axis, f.plane = name(P.frame.origin), name(P.frame.x_axis), name(P.frame.plane)
        f.plane_is_z = P.frame.plane_is_z
        f.distance_a, f.distance_b = name(P.frame.distance_a), name(P.frame.distance_b)
        set_double(f, "distance", P.frame.distance or 0.0)
    crp.active_photo_index = 0 if len(crp.photos) else -1
    crp.active_point_index = 0 if len(crp.points) else -1
    crp.active_camera_index = 0 if len(crp.cameras) else -1


def ensure_points(crp) -> int:
    """Add a tie point to ``crp.points`` for every marked point not listed; returns how many."""
    have = {p.name for p in crp.points}
    added = 0
    for ph in crp.photos:
        for m in ph.marks:
            if m.point and m.point not in have:
                crp.points.add().name = m.point
                have.add(m.point)
                added += 1
    return added


# -- Result -> properties ------------------------------------------------------------------
def clear_result(crp) -> None:
    r = crp.result
    r.valid = False
    r.warnings.clear()
    r.flagged.clear()
    r.json = ""
    for c in crp.cameras:
        c.solved = False
    for ph in crp.photos:
        ph.oriented = False
        for m in ph.marks:
            m.has_residual = m.flagged = False
    for p in crp.points:
        p.solved = p.has_cov = False


def _f(v, default=0.0):
    v = float(v)
    return v if math.isfinite(v) else default


def apply_result(crp, result, index: Index) -> None:
    """Write a solver Result into ``crp``.  Everything of the previous result is replaced."""
    P = result.project
    off = index.offset
    ensure_points(crp)
    clear_result(crp)
    for k, ci in enumerate(index.cameras):
        c = crp.cameras[ci]
        c.solved = True
        set_doubles(c, "solved_params", [_f(v) for v in result.camera_params[k]])
        std = result.camera_std[k] if result.camera_std is not None else np.zeros(10)
        set_doubles(c, "solved_std", [_f(v) for v in std])
    rms = result.photo_rms_px()
    for i, pi in enumerate(index.photos):
        ph = crp.photos[pi]
        ph.method = result.method[i] if i < len(result.method) else ""
        ph.oriented = bool(result.photo_ok[i])
        ph.reason = str(result.unoriented.get(ph.name, ""))
        set_double(ph, "rms_px", _f(rms[i]))
        if not ph.oriented:
            continue
        R = result.R[i]
        set_doubles(ph, "R", R.ravel())
        set_doubles(ph, "center", result.X0[i] - off)
        set_doubles(ph, "angles_deg", np.degrees(_rot.to_opk(R)))
        set_doubles(ph, "center_std", np.nan_to_num(result.X0_std[i]) if result.X0_std is not None else (0, 0, 0))
        set_doubles(ph, "angle_std_deg", np.degrees(np.nan_to_num(result.angle_std[i]))
                    if result.angle_std is not None else (0, 0, 0))
    rays = result.point_rays()
    cov = getattr(result, "xyz_cov", None)
    check_of = {P.point_ids[P.checkpoints.point[q]]: q for q in range(len(P.checkpoints))}
    for j, pid in enumerate(P.point_ids):
        pt = crp.points.get(pid)
        if pt is None:
            continue
        pt.reason = str(result.unpositioned.get(pid, ""))
        if not result.point_ok[j]:
            continue
        pt.solved = True
        set_doubles(pt, "xyz", result.xyz[j] - off)
        set_doubles(pt, "std", np.nan_to_num(result.xyz_std[j]) if result.xyz_std is not None else (0, 0, 0))
        pt.rays = int(rays[j])
        if cov is not None and np.all(np.isfinite(cov[j])):
            C = cov[j]
            set_doubles(pt, "cov", (C[0, 0], C[1, 1], C[2, 2], C[0, 1], C[0, 2], C[1, 2]))
            pt.has_cov = True
        if pid in check_of:
            set_doubles(pt, "check_diff", result.xyz[j] - P.checkpoints.xyz[check_of[pid]])
    if result.residuals_px is not None:
        for t, (pi, mi) in enumerate(index.marks):
            v = result.residuals_px[t]
            m = crp.photos[pi].marks[mi]
            if np.all(np.isfinite(v)):
                set_doubles(m, "residual", v)
                m.has_residual = True
    r = crp.result
    for fl in result.flagged:
        t = fl.get("mark")
        if t is not None and 0 <= t < len(index.marks):
            pi, mi = index.marks[t]
            crp.photos[pi].marks[mi].flagged = True
        item = r.flagged.add()
        item.photo, item.point = str(fl.get("photo", "")), str(fl.get("point", ""))
        v = np.asarray(fl.get("residual_px", (0.0, 0.0)), float)
        set_doubles(item, "residual", np.nan_to_num(v))
        set_double(item, "size", _f(np.hypot(*v)))
        set_double(item, "w", _f(fl.get("w", 0.0)))
    r.valid = True
    r.stage = result.stage
    r.converged = bool(result.converged)
    r.message = str(result.message)[:1000]
    set_double(r, "sigma0", _f(result.sigma0))
    set_double(r, "rms_px", _f(result.rms_px))
    r.redundancy = int(result.redundancy)
    r.iterations = int(result.iterations)
    r.datum = str(result.datum)
    r.n_oriented = int(np.sum(result.photo_ok))
    r.n_points = int(np.sum(result.point_ok))
    r.time_s = _f(result.timing.get("total", 0.0))
    for w in list(index.warnings) + [str(w) for w in result.warnings]:
        r.warnings.add().name = w
    for pid, why in result.unoriented.items():
        r.warnings.add().name = f"photo {pid} not oriented: {why}"
    r.active_flag_index = 0 if len(r.flagged) else -1
    r.json = json.dumps(result.to_dict(), allow_nan=False, default=str)


def check_result(result) -> None:
    """Raise ValueError (the scene is then left alone) when a result has nothing usable."""
    ok = np.asarray(result.photo_ok, bool)
    if not ok.any():
        why = "; ".join(f"{k}: {v}" for k, v in list(result.unoriented.items())[:5])
        raise ValueError("no photo could be oriented" + (f" ({why})" if why else "")
                         + (f": {result.message}" if result.message else ""))
    bad = ~(np.all(np.isfinite(result.R[ok].reshape(-1, 9)), axis=1) & np.all(np.isfinite(result.X0[ok]), axis=1))
    if bad.any():
        raise ValueError("the solve returned non-finite orientations (it diverged)")


def result_summary(crp) -> str:
    """The solver's one-line brief report of the last result (solver.result.brief_report)."""
    r = crp.result
    if not r.valid or not r.json:
        return "no result"
    return _result.brief_report(json.loads(r.json), len(crp.photos))


# -- the solver's entry points -----------------------------------------------------------------
def solve(project: Project, settings=None, *, progress=None, should_stop=None, **options):
    """Run approximation and adjustment (solver.pipeline.solve)."""
    kw = {}
    if settings is not None:
        kw = dict(no_control=bool(settings.no_control), drop_flagged=bool(settings.drop_flagged),
                  approx_only=bool(settings.approx_only))
    kw.update(options)
    return pipeline.solve(project, progress=progress, should_stop=should_stop, **kw)


def read_tables(folder: str) -> Project:
    return _tables.read_project(folder)


def write_tables(project: Project, folder: str) -> None:
    """Write the project tables; photo paths relative to the folder (solver.io.tables.rebase_photo_paths)."""
    _tables.write_project(project, folder)


def write_report(result, path: str) -> bool:
    """The HTML report (solver.io.report); returns True once written."""
    report.write_report(result, path)
    return True


# -- image geometry for the scene ------------------------------------------------------------------
def undistort_marks_px(cam_props, xy_px) -> np.ndarray:
    """Where marks (pixels on the photo) lie on the undistorted photo."""
    return _undist.undistort_points_px(np.asarray(xy_px, float), camera_model(cam_props))


def has_distortion(cam_props) -> bool:
    return _undist.has_distortion(camera_model(cam_props).params)


def undistort_image(pixels: np.ndarray, cam_props) -> np.ndarray:
    """An image (rows top-down, (h, w, channels)) resampled to the ideal image of the camera."""
    return _undist.undistort_image(pixels, camera_model(cam_props))


# -- interchange ----------------------------------------------------------------------------------
def result_from_scene(crp):
    """The last solve of ``crp`` as a solver Result (for the exports and the report):
    the project rebuilt from the properties, the solved values from the result JSON
    (``Result.from_dict``), the residuals and flags from the marks (a flag keeps the
    JSON's w and reason).  Raises ProjectError without a result."""
    if not crp.result.valid or not crp.result.json:
        raise ProjectError("there is no solve result yet: solve first")
    project, index = project_from_scene(crp, no_control=False)
    n = len(project.marks)
    residuals, used, flags = np.full((n, 2), np.nan), np.zeros(n, bool), []
    for t, (pi, mi) in enumerate(index.marks):
        m = crp.photos[pi].marks[mi]
        if m.has_residual:
            residuals[t] = doubles(m, "residual")
            used[t] = True
        if m.flagged:
            flags.append((t, crp.photos[pi].name, m.point, np.array(doubles(m, "residual"), float)))
    r = _result.Result.from_dict(json.loads(crp.result.json), project, residuals_px=residuals, used_marks=used)
    known = {(fl.get("photo"), fl.get("point")): fl for fl in r.flagged}
    r.flagged = [{**known.get((photo, point), {}), "photo": photo, "point": point, "residual_px": v, "mark": t}
                 for t, photo, point, v in flags]
    return r


# -- the GUI's solves and background work (issue 14) ------------------------------------------------------
def solve_full(project: Project, **options):
    """The GUI's full solve: :func:`solve` (its first pass), then the flagged marks left
    out of the solution unless protected (solver.live.solve; options: mark_mask, protect,
    exclude_flagged, progress, should_stop, no_control, approx_only)."""
    return live.solve(project, first=lambda p, **kw: solve(p, None, **kw), **options)


def solver_package() -> str:
    """The name the solver package was imported by (``solver`` or the extension's)."""
    return live.__name__.rsplit(".", 1)[0]


_warm = {"thread": None}


def warm_up() -> None:
    """Import the solver's heavy parts (scipy) in a worker thread, once, so that the first
    solve does not wait for them (called when photos or marks arrive)."""
    import importlib
    import threading
    if _warm["thread"] is not None:
        return
    base = live.__name__.rsplit(".", 1)[0]

    def run():
        for mod in ("approximation.network", "adjustment.bundle", "adjustment.blunders", "adjustment.precision"):
            try:
                importlib.import_module(f"{base}.{mod}")
            except ImportError:  # reported by the solve itself
                return
    _warm["thread"] = threading.Thread(target=run, name="crp-warm-up", daemon=True)
    _warm["thread"].start()


# -- the GUI's background work (addon/jobs.py, issue 14) ------------------------------------------------
def undistort_with(pixels: np.ndarray, camera: Camera) -> np.ndarray:
    """:func:`undistort_image` with a solver Camera made beforehand (``camera_model``, on the
    main thread): safe to run in a worker thread, which must not read Blender data."""
    return _undist.undistort_image(pixels, camera)
