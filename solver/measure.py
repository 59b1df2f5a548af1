"""Measurements between solved points, with standard deviations from the
JOINT covariance of the points involved.

A distance, an angle or a point's distance from a plane through other points
is a function f of the coordinates x of k points; its variance is
``g^T C g`` with g the gradient of f and C the (3k x 3k) covariance of those
points, off-diagonal blocks included: two neighbouring points seen on the same
photos share most of their errors, so their distance is much more precise than
their own standard deviations suggest (and the cross blocks are what says so).

The joint cofactors come from the adjustment's normal equations without ever
forming their inverse: for the unit vectors at the k points' coordinates (3k
right-hand sides) the reduced system is solved with the cofactors Q_rr of the
reduced unknowns and the points are back-substituted, which gives the columns
``N^-1 e`` (``Q_jk = U_j^-1 delta_jk + Y_j^T Q_rr Y_k``, as
solver/adjustment/precision.py computes the diagonal blocks).  A free network
(inner constraints) is S-transformed onto the minimum-trace datum like
``precision._inner_transform``: ``Q_ic = Q - G Z^T - Z G^T + G (T^T Z) G^T``
restricted to the k points, ``Z = Q T`` (d more right-hand sides).
Covariance = sigma0^2 x cofactors (the a-posteriori sigma0).

Where the adjustment comes from:

* a live solve: ``Result.adjustment`` (solver.adjustment.bundle.AdjustmentState),
  :func:`precision_of`;
* a result JSON written by ``python -m solver solve``: the JSON records the
  project folder, whether control was used, the datum option and the marks
  left out (key ``"measure"``, :func:`solve_record`); :func:`rebuild` sets up
  the same adjustment problem at the solved state and linearises it once (no
  iteration), and refuses when the recomputed sigma0 differs from the JSON's
  (the tables changed since the solve).  Storing the covariance itself would
  take 9 n^2 numbers for n points; the record is a few lines.

The command line: ``python -m solver measure RESULT.json --distance A B
--angle A B C --plane-distance P A B C [D ...]`` (:func:`add_parser`).
"""
from __future__ import annotations

import json
import math
import os
import sys
from dataclasses import dataclass
from typing import Callable, Optional, Sequence

import numpy as np

from .geometry import fitting
from .project import Project, ProjectError
from .result import Result

# The adjustment (and so scipy) is imported where it is used: the add-on's bridge
# imports this module when it loads, and the add-on must load fast.

#: a rebuilt adjustment's sigma0 may differ from the JSON's by this (relative) at most
SIGMA0_RTOL = 1e-6
#: the step of the numerical gradients, relative to the points' extent
GRADIENT_STEP = 1e-7
#: the key of the result JSON under which :func:`solve_record` is written
RECORD_KEY = "measure"


# -- the joint covariance ------------------------------------------------------------------------
@dataclass
class Precision:
    """An adjustment at its solved state, for the covariance of any set of points."""

    problem: "Problem"  # solver.adjustment.problem.Problem
    lin: object  # the adjustment.problem.Linearised of the solved state
    state: tuple  # (camera_params, R, X0, xyz)
    covariance: "Covariance"  # solver.adjustment.precision.Covariance
    sigma0: float

    def _solve(self, H: np.ndarray) -> np.ndarray:
        """The minimal-datum cofactors times right-hand sides on the point
        coordinates: H (n_points, 3, c) -> (n_points, 3, c) (zero at points not adjusted)."""
        prob, cov, st = self.problem, self.covariance, self.problem.st
        c = H.shape[2]
        he = np.where(prob.pt_fixed_e[:, :, None], 0.0, H[prob.e_points])
        rhs = np.zeros((st.n1, c))
        rp = np.flatnonzero(prob.red_pt)
        rcols = st.rpt_col[rp][:, None] + np.arange(3)
        if len(rp):
            rhs[rcols] = H[rp]
        if st.n_e:
            np.add.at(rhs, st.pidx[: st.n_e], -np.matmul(cov.Yp, he[st.mk_lp]))
        if len(st.uidx):
            np.add.at(rhs, st.uidx, -np.matmul(cov.Yc, he[st.unit_lp]))
        rhs = rhs[: st.n_red]
        if len(prob.red_fixed):
            rhs[prob.red_fixed] = 0.0
        zr = cov.Q @ rhs
        out = np.zeros_like(H, dtype=float)
        if len(prob.e_points):
            ze = np.stack([self.lin.normal.back_substitute(zr[:, k], cov.Uinv, he[:, :, k]) for k in range(c)],
                          axis=2)
            ze[prob.pt_fixed_e] = 0.0
            out[prob.e_points] = ze
        if len(rp):
            out[rp] = zr[rcols]
        return out

    def cofactors(self, points: Sequence[int]) -> np.ndarray:
        """(3k, 3k) joint cofactors of the points (indices into the project's points)."""
        prob = self.problem
        pts = np.asarray(points, int)
        bad = [prob.project.point_ids[j] for j in pts if not prob.adj_pt[j]]
        if bad:
            raise ProjectError(f"point(s) {', '.join(bad)} not in the adjustment: no covariance")
        k, n = len(pts), prob.project.n_points
        H = np.zeros((n, 3, 3 * k))
        for a, j in enumerate(pts):
            H[j, :, 3 * a:3 * a + 3] += np.eye(3)
        Q = self._solve(H)[pts].reshape(3 * k, 3 * k)
        if prob.datum.inner:
            Q = self._inner(Q, pts)
        return 0.5 * (Q + Q.T)

    def _inner(self, Q: np.ndarray, pts: np.ndarray) -> np.ndarray:
        """The S-transformation of the points' cofactors onto the inner-constraint datum."""
        from .adjustment import datum as dm

        prob = self.problem
        _, R, X0, xyz = self.state
        F = prob.datum.free
        d = F.shape[1]
        adj = np.flatnonzero(prob.adj_pt)
        Gp = dm.helmert(xyz[adj], X0[prob.ph_adj], R[prob.ph_adj])[0] @ F  # (n_adj, 3, d)
        Gpf = Gp.reshape(-1, d)
        T = np.zeros((prob.project.n_points, 3, d))
        T[adj] = (Gpf @ np.linalg.inv(Gpf.T @ Gpf)).reshape(len(adj), 3, d)
        Z = self._solve(T)
        TZ = np.einsum("nik,nil->kl", T, Z)
        pos = np.full(prob.project.n_points, -1)
        pos[adj] = np.arange(len(adj))
        GA = Gp[pos[pts]].reshape(-1, d)
        ZA = Z[pts].reshape(-1, d)
        return Q - GA @ ZA.T - ZA @ GA.T + GA @ TZ @ GA.T

    def covariance_of(self, points: Sequence[int]) -> np.ndarray:
        """(3k, 3k) joint covariance (sigma0^2 x cofactors)."""
        return self.sigma0 ** 2 * self.cofactors(points)


def precision_of(result: Result) -> Precision:
    """The Precision of a live solve (``result.adjustment``)."""
    from .adjustment import precision as prec

    adj = getattr(result, "adjustment", None)
    if adj is None or result.stage != "adjustment":
        raise ProjectError("the result is not a bundle adjustment: measurements need its covariance")
    if not result.converged:
        raise ProjectError("the adjustment did not converge: no covariance")
    cov = adj.covariance
    if cov is None:  # (Precision S-transforms the points it is asked for itself: no inner blocks)
        cov = prec.covariance(adj.problem, adj.run.lin, adj.run.state, adj.reduced, adj.factor, inner=False)
    s0 = result.sigma0 if np.isfinite(result.sigma0) else 1.0
    return Precision(adj.problem, adj.run.lin, adj.run.state, cov, float(s0))


def rebuild(project: Project, result: Result, *, datum: Optional[str] = None, datum_points=None,
            expected_sigma0: Optional[float] = None) -> Precision:
    """The adjustment of ``result`` (solved values, ``used_marks``) set up anew on
    ``project`` and linearised once at the solved state: no iteration.  Raises
    ProjectError when ``expected_sigma0`` is given and the recomputed one differs."""
    from .adjustment import precision as prec
    from .adjustment.options import AdjustOptions
    from .adjustment.problem import Problem

    opt = AdjustOptions(datum=datum, datum_points=None if datum_points is None else tuple(datum_points))
    prob = Problem(project, result, result.used_marks, opt.datum, opt.datum_points)
    ph = prob.ph_adj
    R, X0 = result.R.copy(), result.X0.copy()
    if not (np.all(np.isfinite(R[ph])) and np.all(np.isfinite(X0[ph]))):
        raise ProjectError("the result lacks the orientation of a photo of its adjustment")
    state = (result.camera_params.copy(), R, X0, prob.xyz0.copy())
    prob.evaluate(state)
    lin = prob.linearise(state)
    red = prob.redundancy
    s0 = float(np.sqrt(lin.cost / red)) if red > 0 else float("nan")
    if expected_sigma0 is not None and np.isfinite(expected_sigma0) and not (
            abs(s0 - expected_sigma0) <= SIGMA0_RTOL * max(abs(expected_sigma0), 1e-300)):
        raise ProjectError(f"the project does not give the solve's sigma0 ({s0:.6g} instead of "
                           f"{expected_sigma0:.6g}): its marks or control changed since; solve again")
    reduced = prob.reduced_system(lin, 0.0)
    cov = prec.covariance(prob, lin, state, reduced, inner=False)
    prob.forget()
    return Precision(prob, lin, state, cov, s0 if np.isfinite(s0) else 1.0)


# -- measurements --------------------------------------------------------------------------------
@dataclass
class Measurement:
    kind: str  # "distance", "angle", "plane distance"
    points: tuple  # the point ids, as given
    value: float  # object units; angles in degrees
    std: float  # from the joint covariance
    std_uncorrelated: float  # the same from the points' own 3x3 blocks only (what ignoring correlation gives)
    unit: str = ""

    def text(self, digits: int = 6) -> str:
        what = {"distance": "distance", "angle": "angle", "plane distance": "distance from plane"}[self.kind]
        ids = self.points
        if self.kind == "plane distance":
            name = f"{ids[0]} to plane {'-'.join(ids[1:])}"
        elif self.kind == "angle":
            name = f"{ids[0]}-{ids[1]}-{ids[2]} (at {ids[1]})"
        else:
            name = "-".join(ids)
        u = f" {self.unit}" if self.unit else ""
        return f"{what} {name}: {self.value:.{digits}f} ± {self.std:.{digits}f}{u}"

    def to_dict(self) -> dict:
        return {"kind": self.kind, "points": list(self.points), "value": self.value, "std": self.std,
                "std_uncorrelated": self.std_uncorrelated, "unit": self.unit}


def gradient(f: Callable[[np.ndarray], float], x: np.ndarray, step: float) -> np.ndarray:
    """Central-difference gradient of f at the flat coordinates x."""
    g = np.empty(len(x))
    for k in range(len(x)):
        dx = np.zeros_like(x)
        dx[k] = step
        g[k] = (f(x + dx) - f(x - dx)) / (2 * step)
    return g


def propagate(f: Callable[[np.ndarray], float], xyz: np.ndarray, C: np.ndarray) -> tuple[float, float, float]:
    """(f, its std from the joint covariance C (3k x 3k), its std from C's 3x3 diagonal blocks only)."""
    x = np.asarray(xyz, float).reshape(-1)
    extent = float(np.max(np.ptp(x.reshape(-1, 3), axis=0))) or 1.0
    g = gradient(f, x, GRADIENT_STEP * extent)
    var = float(g @ C @ g)
    blocks = np.zeros_like(C)
    for a in range(0, len(x), 3):
        blocks[a:a + 3, a:a + 3] = C[a:a + 3, a:a + 3]
    var0 = float(g @ blocks @ g)
    return float(f(x)), math.sqrt(max(var, 0.0)), math.sqrt(max(var0, 0.0))


def distance_of(x: np.ndarray) -> float:
    a, b = x.reshape(2, 3)
    return float(np.linalg.norm(a - b))


def angle_of(x: np.ndarray) -> float:
    """The angle at the middle point, degrees."""
    a, b, c = x.reshape(3, 3)
    u, v = a - b, c - b
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(u, v)), u @ v)))


def plane_distance_of(x: np.ndarray) -> float:
    """The signed distance of the first point from the plane fitted through the others."""
    pts = x.reshape(-1, 3)
    return float(fitting.fit_plane(pts[1:]).distance(pts[0]))


MEASURES = {"distance": (distance_of, 2, 2), "angle": (angle_of, 3, 3), "plane distance": (plane_distance_of, 4, None)}


class Measurer:
    """Measurements on solved points: ``Measurer(precision, point_ids, xyz)``
    (``xyz`` the solved coordinates (n, 3), indexed like ``point_ids``)."""

    def __init__(self, precision: Precision, point_ids: Sequence[str], xyz: np.ndarray, unit: str = ""):
        self.precision = precision
        self.point_ids = list(point_ids)
        self.index = {p: j for j, p in enumerate(self.point_ids)}
        self.xyz = np.asarray(xyz, float)
        self.unit = unit

    @classmethod
    def of_result(cls, result: Result, precision: Optional[Precision] = None) -> "Measurer":
        return cls(precision or precision_of(result), result.project.point_ids, result.xyz)

    def _points(self, ids: Sequence[str]) -> np.ndarray:
        out = []
        for p in ids:
            j = self.index.get(str(p))
            if j is None:
                raise ProjectError(f"point {p!r} is not in the project")
            if not np.all(np.isfinite(self.xyz[j])):
                raise ProjectError(f"point {p!r} is not solved")
            out.append(j)
        if len(set(out)) != len(out):
            raise ProjectError(f"a point is named twice in {', '.join(map(str, ids))}")
        return np.array(out, int)

    def measure(self, kind: str, ids: Sequence[str]) -> Measurement:
        f, lo, hi = MEASURES[kind]
        ids = tuple(str(p) for p in ids)
        if len(ids) < lo or (hi is not None and len(ids) > hi):
            need = f"{lo}" if hi == lo else f"at least {lo}"
            raise ProjectError(f"{kind}: needs {need} points ({len(ids)} given: {', '.join(ids)})")
        j = self._points(ids)
        C = self.precision.covariance_of(j)
        try:
            value, std, std0 = propagate(f, self.xyz[j], C)
        except fitting.FitError as e:
            raise ProjectError(f"{kind} {'-'.join(ids)}: {e}") from None
        return Measurement(kind, ids, value, std, std0, "deg" if kind == "angle" else self.unit)

    def distance(self, a: str, b: str) -> Measurement:
        return self.measure("distance", (a, b))

    def angle(self, a: str, b: str, c: str) -> Measurement:
        """The angle a-b-c at b."""
        return self.measure("angle", (a, b, c))

    def plane_distance(self, point: str, plane: Sequence[str]) -> Measurement:
        """The signed distance of ``point`` from the least-squares plane through ``plane`` (3 or more)."""
        return self.measure("plane distance", (point, *plane))


# -- the result JSON ---------------------------------------------------------------------------------
def solve_record(result: Result, project_dir: str) -> Optional[dict]:
    """What the result JSON must hold so that :func:`from_json` can rebuild the
    adjustment (None for a result that is not an adjustment)."""
    adj = getattr(result, "adjustment", None)
    if adj is None or result.used_marks is None:
        return None
    P = result.project
    unused = np.flatnonzero(~np.asarray(result.used_marks, bool))
    opt = adj.options
    dp = opt.datum_points
    return {"project_dir": os.path.abspath(project_dir), "control": bool(len(P.control)), "datum": opt.datum,
            "datum_points": None if dp is None else [P.point_ids[p] if isinstance(p, (int, np.integer)) else str(p)
                                                     for p in dp],
            "marks": len(P.marks),
            "unused_marks": [[P.photos[P.marks.photo[k]].id, P.point_ids[P.marks.point[k]]] for k in unused]}


def add_record(data: dict, result: Result, project_dir: str) -> dict:
    """``data`` (a result JSON) with the :func:`solve_record` of ``result`` under
    RECORD_KEY, when there is one."""
    rec = solve_record(result, project_dir)
    if rec is not None:
        data[RECORD_KEY] = rec
    return data


def from_json(data: dict, read_project: Callable[[str], Project], where: str = "the result JSON") -> Measurer:
    """The Measurer of a result JSON written by ``python -m solver solve``;
    ``read_project(folder)``: the tables reader (solver.io.tables.read_project,
    a layer above this module)."""
    rec = data.get(RECORD_KEY) if isinstance(data, dict) else None
    if not isinstance(rec, dict) or data.get("stage") != "adjustment":
        raise ProjectError(f"{where}: not the result of a bundle adjustment written by `python -m solver solve` "
                           f"(no {RECORD_KEY!r} record): solve again with this version")
    folder = rec.get("project_dir", "")
    if not os.path.isdir(folder):
        raise ProjectError(f"{where}: the project folder {folder!r} of the solve is not there")
    project = read_project(folder)
    if not rec.get("control", True):
        project = project.without_control()
    if len(project.marks) != rec.get("marks"):
        raise ProjectError(f"{where}: the project in {folder} has {len(project.marks)} marks, the solve had "
                           f"{rec.get('marks')}: it changed since; solve again")
    used = np.ones(len(project.marks), bool)
    key = {(project.photos[project.marks.photo[k]].id, project.point_ids[project.marks.point[k]]): k
           for k in range(len(project.marks))}
    for ph, pt in rec.get("unused_marks", []):
        if (ph, pt) not in key:
            raise ProjectError(f"{where}: the mark of point {pt} on photo {ph} is no longer in {folder}")
        used[key[(ph, pt)]] = False
    result = Result.from_dict(data, project, used_marks=used)
    prec_ = rebuild(project, result, datum=rec.get("datum"), datum_points=rec.get("datum_points"),
                    expected_sigma0=result.sigma0)
    return Measurer(prec_, project.point_ids, result.xyz)


# -- the command line ---------------------------------------------------------------------------------
def _measure(args, read_project) -> int:
    try:
        with open(args.result, encoding="utf-8") as f:
            data = json.load(f)
    except OSError as e:
        raise ProjectError(f"{args.result}: cannot be read ({e.strerror})") from None
    except json.JSONDecodeError as e:
        raise ProjectError(f"{args.result}: not JSON (line {e.lineno}: {e.msg})") from None
    asked = ([("distance", p) for p in args.distance or []] + [("angle", p) for p in args.angle or []]
             + [("plane distance", p) for p in args.plane_distance or []])
    if not asked:
        raise ProjectError("nothing to measure: give --distance A B, --angle A B C or --plane-distance P A B C ...")
    m = from_json(data, read_project, args.result)
    out = [m.measure(kind, ids) for kind, ids in asked]
    if args.json:
        sys.stdout.write(json.dumps({"sigma0": m.precision.sigma0, "measurements": [o.to_dict() for o in out]},
                                    indent=1) + "\n")
    else:
        for o in out:
            print(o.text(args.digits))
    return 0


def add_parser(sub, read_project: Callable[[str], Project]) -> None:
    """The ``measure`` sub-command of ``python -m solver`` (``read_project``: the
    tables reader, solver.io.tables.read_project)."""
    p = sub.add_parser("measure", help="distances, angles and distances from planes between solved points, "
                       "with standard deviations from their joint covariance",
                       description="Measure between the points of a result JSON written by `python -m solver "
                       "solve` (its project folder must still hold the same tables).")
    p.add_argument("result", help="the result JSON of `python -m solver solve`")
    p.add_argument("--distance", nargs=2, action="append", metavar=("A", "B"), help="distance A-B (repeatable)")
    p.add_argument("--angle", nargs=3, action="append", metavar=("A", "B", "C"),
                   help="angle A-B-C at B, degrees (repeatable)")
    p.add_argument("--plane-distance", nargs="+", action="append", metavar="P",
                   help="P A B C [D ...]: signed distance of P from the plane fitted through A B C ... (repeatable)")
    p.add_argument("--json", action="store_true", help="print JSON instead of lines of text")
    p.add_argument("--digits", type=int, default=6, help="decimals of the text output (default 6)")
    p.set_defaults(func=lambda args: _measure(args, read_project))

