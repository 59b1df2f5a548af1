"""The one result object of a solve (approximation or adjustment).

Like scipy's ``OptimizeResult``: a single object carrying the estimates, the
statistics and the diagnostics, with ``to_dict()`` giving the JSON of the
project-tables contract (docs: project-tables.md, "The result of a solve").
Arrays are indexed like the Project's photos, points, cameras and marks;
nan marks what is not determined.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from .project import PARAM_KEYS, Project
from .geometry import rotation


@dataclass
class Result:
    project: Project
    camera_params: np.ndarray  # (ncam, 10)
    R: np.ndarray  # (m, 3, 3)
    X0: np.ndarray  # (m, 3)
    xyz: np.ndarray  # (n, 3)
    photo_ok: np.ndarray  # (m,) bool
    point_ok: np.ndarray  # (n,) bool
    method: list = field(default_factory=list)  # per photo: which method oriented it
    unoriented: dict = field(default_factory=dict)  # photo id -> reason
    unpositioned: dict = field(default_factory=dict)  # point id -> reason
    stage: str = "approximation"  # or "adjustment"
    converged: bool = False
    iterations: int = 0
    message: str = ""
    datum: str = ""
    sigma0: float = float("nan")
    redundancy: int = 0
    rms_px: float = float("nan")
    camera_std: Optional[np.ndarray] = None  # (ncam, 10)
    camera_corr: dict = field(default_factory=dict)  # camera index -> (names, matrix)
    X0_std: Optional[np.ndarray] = None  # (m, 3)
    angle_std: Optional[np.ndarray] = None  # (m, 3) radians, rotation-vector components
    xyz_std: Optional[np.ndarray] = None  # (n, 3)
    xyz_cov: Optional[np.ndarray] = None  # (n, 3, 3) covariance of each point (nan if unknown)
    residuals_px: Optional[np.ndarray] = None  # (nmarks, 2) measured - computed, nan if unused
    used_marks: Optional[np.ndarray] = None  # (nmarks,) bool
    #: flagged marks, dicts: photo, point, mark (index), residual_px, w, reason, excluded
    flagged: list = field(default_factory=list)
    screened: list = field(default_factory=list)  # marks rejected while approximating
    warnings: list = field(default_factory=list)
    timing: dict = field(default_factory=dict)
    #: scale bars: "<a>-<b>" -> {"length", "std", "given"} (adjusted length, its standard deviation)
    scalebars: dict = field(default_factory=dict)
    #: why the adjustment stopped: an ``solver.numerics.lm.Termination`` value (0 converged); None: not adjusted
    status: Optional[int] = None
    #: (nmarks, 2) redundancy numbers of the marks' coordinates (nan if unused or not computed)
    redundancy_numbers: Optional[np.ndarray] = None
    #: the adjustment's problem, final iteration and covariance (solver.adjustment.bundle.AdjustmentState),
    #: for diagnostics and tests; not part of the JSON
    adjustment: Any = field(default=None, repr=False, compare=False)

    # -- derived figures -------------------------------------------------------
    def photo_rms_px(self) -> np.ndarray:
        m = self.project.n_photos
        out = np.full(m, np.nan)
        if self.residuals_px is None:
            return out
        r2 = np.sum(self.residuals_px ** 2, axis=1)
        ok = np.isfinite(r2)
        ph = self.project.marks.photo[ok]
        s = np.bincount(ph, r2[ok], minlength=m)
        n = np.bincount(ph, minlength=m)
        with np.errstate(invalid="ignore", divide="ignore"):
            out = np.sqrt(s / (2 * n))
        out[n == 0] = np.nan
        return out

    def point_rays(self) -> np.ndarray:
        used = self.used_marks if self.used_marks is not None else np.ones(len(self.project.marks), bool)
        ok = used & self.photo_ok[self.project.marks.photo]
        return np.bincount(self.project.marks.point[ok], minlength=self.project.n_points)

    def brief_report(self) -> str:
        """One line: how the solve ended and its main figures (:func:`brief_report`)."""
        return brief_report(self.to_dict(), self.project.n_photos)

    # -- the contract JSON ---------------------------------------------------------
    def to_dict(self) -> dict:
        P = self.project
        f = _num
        cams = {}
        for k, cam in enumerate(P.cameras):
            d = {key: f(self.camera_params[k, i]) for i, key in enumerate(PARAM_KEYS)}
            if self.camera_std is not None:
                d["std"] = {key: f(self.camera_std[k, i]) for i, key in enumerate(PARAM_KEYS)
                            if np.isfinite(self.camera_std[k, i])}
            if k in self.camera_corr:
                names, corr = self.camera_corr[k]
                d["correlation"] = {"parameters": list(names), "matrix": _list(corr)}
            cams[cam.id] = d
        rms = self.photo_rms_px()
        photos = {}
        for i, ph in enumerate(P.photos):
            if not self.photo_ok[i]:
                continue
            d = {"center": _list(self.X0[i]), "R": _list(self.R[i]),
                 "angles_deg": {k: f(v) if k != "order" else v for k, v in rotation.angles(self.R[i]).items()},
                 "method": self.method[i] if i < len(self.method) else "", "rms_px": f(rms[i]),
                 "camera": P.cameras[ph.camera].id}
            if self.X0_std is not None:
                d["std_center"] = _list(self.X0_std[i])
            photos[ph.id] = d
        rays = self.point_rays()
        points = {}
        ok = np.flatnonzero(self.point_ok)
        xyz, ray_l = _list(self.xyz[ok]), rays[ok].tolist()  # whole arrays at once (large projects)
        std = _list(self.xyz_std[ok]) if self.xyz_std is not None else None
        ids = P.point_ids
        for t, j in enumerate(ok.tolist()):
            d = {"xyz": xyz[t], "rays": ray_l[t]}
            if std is not None:
                d["std"] = std[t]
            points[ids[j]] = d
        checks = {}
        for q in range(len(P.checkpoints)):
            j = P.checkpoints.point[q]
            if self.point_ok[j]:
                checks[P.point_ids[j]] = {"diff": _list(self.xyz[j] - P.checkpoints.xyz[q])}
        return {
            "stage": self.stage,
            "converged": bool(self.converged),
            "iterations": int(self.iterations),
            "message": self.message,
            "datum": self.datum,
            "sigma0": f(self.sigma0),
            "redundancy": int(self.redundancy),
            "rms_px": f(self.rms_px),
            "cameras": cams,
            "photos": photos,
            "unoriented": dict(self.unoriented),
            "points": points,
            "unpositioned": dict(self.unpositioned),
            "checkpoints": checks,
            "flagged": [{k: _json_value(v) for k, v in fl.items()} for fl in self.flagged],
            "scalebars": {k: {kk: _json_value(vv) for kk, vv in v.items()} for k, v in self.scalebars.items()},
            "screened": list(self.screened),
            "warnings": list(self.warnings),
            "timing_s": {k: f(v) for k, v in self.timing.items()},
        }


def brief_report(d: dict, n_photos: Optional[int] = None) -> str:
    """The one-line summary of a solve, from its result JSON (``Result.to_dict()``,
    or the same read back), like Ceres' ``Summary::BriefReport``: the command line
    and the add-on both print it.  ``n_photos``: how many photos the project has."""
    stage = d.get("stage") or "result"
    if stage == "adjustment":
        head = (f"adjustment {'converged' if d.get('converged') else 'NOT converged'} after "
                f"{int(d.get('iterations') or 0)} iterations")
    else:
        head = stage
    figures = []
    if d.get("sigma0") is not None:
        figures.append(f"sigma0 {d['sigma0']:.4f}")
    if d.get("rms_px") is not None:
        figures.append(f"RMS {d['rms_px']:.3f} px")
    n_ph = len(d.get("photos") or {})
    figures.append(f"{n_ph}/{n_photos} photos" if n_photos is not None else f"{n_ph} photos")
    figures.append(f"{len(d.get('points') or {})} points")
    if stage == "adjustment":
        figures.append(f"redundancy {int(d.get('redundancy') or 0)}")
    flagged = d.get("flagged") or []
    if flagged:
        n_out = sum(1 for f in flagged if f.get("excluded"))
        figures.append(f"{len(flagged)} marks flagged" + (f" ({n_out} excluded)" if n_out else ""))
    return f"{head}: {', '.join(figures)}"


#: dicts and lists of the result JSON with at most this many entries are written one entry a line
JSON_LINES_MAX = 2000


def to_json(d: dict) -> str:
    """The result JSON as text: strict (NaN or infinity raise ValueError: to_dict
    writes them as null), one line per top-level key and, up to JSON_LINES_MAX
    entries, per entry of the photos, points, flagged marks... (readable,
    diff-able), all of it written by json's C encoder (indentation would make json
    use its slow Python encoder; a large table is one line)."""
    import json

    enc = json.JSONEncoder(allow_nan=False, separators=(", ", ": "))
    lines = []
    for key, value in d.items():
        head = f" {enc.encode(key)}: "
        if isinstance(value, dict) and 0 < len(value) <= JSON_LINES_MAX and key != "timing_s":
            items = [f"  {enc.encode(k)}: {enc.encode(v)}" for k, v in value.items()]
            lines.append(head + "{\n" + ",\n".join(items) + "}")
        elif isinstance(value, list) and 0 < len(value) <= JSON_LINES_MAX:
            lines.append(head + "[\n" + ",\n".join(f"  {enc.encode(v)}" for v in value) + "]")
        else:
            lines.append(head + enc.encode(value))
    return "{\n" + ",\n".join(lines) + "\n}\n"


def _json_value(v):
    """A value of the result JSON: numbers finite or None (strict JSON), arrays as lists."""
    if isinstance(v, (bool, np.bool_, str)) or v is None:
        return bool(v) if isinstance(v, np.bool_) else v
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return _num(v)
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_json_value(x) for x in v]
    if isinstance(v, dict):
        return {k: _json_value(x) for k, x in v.items()}
    return v


def _num(v):
    v = float(v)
    return v if np.isfinite(v) else None


def _list(a):
    """Nested lists of floats, None where not finite (strict JSON)."""
    a = np.asarray(a, float)
    if np.all(np.isfinite(a)):
        return a.tolist()
    return [_list(x) for x in a] if a.ndim > 1 else [_num(x) for x in a]


def empty_result(project: Project) -> Result:
    m, n = project.n_photos, project.n_points
    return Result(project=project,
                  camera_params=np.array([c.params for c in project.cameras], float).reshape(-1, 10),
                  R=np.full((m, 3, 3), np.nan), X0=np.full((m, 3), np.nan), xyz=np.full((n, 3), np.nan),
                  photo_ok=np.zeros(m, bool), point_ok=np.zeros(n, bool), method=[""] * m)


# -- the inverse of Result.to_dict ---------------------------------------------------------------
def _result_from_dict(cls, data: dict, project: Project, *, residuals_px: Optional[np.ndarray] = None,
                      used_marks: Optional[np.ndarray] = None) -> "Result":
    """The Result of a contract JSON (``to_dict``) for its project: the inverse
    of :meth:`Result.to_dict`, so that ``Result.from_dict(r.to_dict(), P,
    residuals_px=r.residuals_px, used_marks=r.used_marks).to_dict() ==
    r.to_dict()``.  The JSON holds no per-mark residuals (the photos' RMS and
    the points' rays follow from them): pass them when you have them (the
    add-on keeps them on its marks).  null becomes nan; photos and points the
    JSON does not list are not oriented / positioned; ids the project does
    not have are ignored."""
    r = empty_result(project)
    num = lambda v: np.nan if v is None else float(v)  # noqa: E731
    vec = lambda vs: np.array([num(v) for v in vs], float)  # noqa: E731
    ncam, m, n = len(project.cameras), project.n_photos, project.n_points
    cams = data.get("cameras") or {}
    if any("std" in d for d in cams.values()):
        r.camera_std = np.full((ncam, len(PARAM_KEYS)), np.nan)
    for k, cam in enumerate(project.cameras):
        d = cams.get(cam.id)
        if d is None:
            continue
        r.camera_params[k] = [num(d.get(key)) for key in PARAM_KEYS]
        if "std" in d:
            r.camera_std[k] = [num(d["std"].get(key)) for key in PARAM_KEYS]
        if "correlation" in d:
            c = d["correlation"]
            r.camera_corr[k] = (list(c["parameters"]), np.array([vec(row) for row in c["matrix"]], float))
    photos = data.get("photos") or {}
    if any("std_center" in d for d in photos.values()):
        r.X0_std = np.full((m, 3), np.nan)
    for i, ph in enumerate(project.photos):
        d = photos.get(ph.id)
        if d is None:
            continue
        r.photo_ok[i] = True
        r.R[i] = [vec(row) for row in d["R"]]
        r.X0[i] = vec(d["center"])
        r.method[i] = d.get("method", "")
        if "std_center" in d:
            r.X0_std[i] = vec(d["std_center"])
    points = data.get("points") or {}
    if any("std" in d for d in points.values()):
        r.xyz_std = np.full((n, 3), np.nan)
    for j, pid in enumerate(project.point_ids):
        d = points.get(pid)
        if d is None:
            continue
        r.point_ok[j] = True
        r.xyz[j] = vec(d["xyz"])
        if "std" in d:
            r.xyz_std[j] = vec(d["std"])
    r.residuals_px = None if residuals_px is None else np.array(residuals_px, float).reshape(-1, 2)
    r.used_marks = None if used_marks is None else np.array(used_marks, bool)
    r.flagged = [{k: (np.array([num(x) for x in v], float) if k == "residual_px" else v) for k, v in fl.items()}
                 for fl in data.get("flagged") or []]
    r.stage = data.get("stage", r.stage)
    r.converged = bool(data.get("converged", False))
    r.iterations = int(data.get("iterations") or 0)
    r.message, r.datum = str(data.get("message") or ""), str(data.get("datum") or "")
    r.sigma0, r.rms_px = num(data.get("sigma0")), num(data.get("rms_px"))
    r.redundancy = int(data.get("redundancy") or 0)
    r.unoriented, r.unpositioned = dict(data.get("unoriented") or {}), dict(data.get("unpositioned") or {})
    r.screened, r.warnings = list(data.get("screened") or []), list(data.get("warnings") or [])
    r.timing = {k: num(v) for k, v in (data.get("timing_s") or {}).items()}
    r.scalebars = {k: {kk: num(vv) for kk, vv in v.items()} for k, v in (data.get("scalebars") or {}).items()}
    return r


Result.from_dict = classmethod(_result_from_dict)
