"""The datum of the adjustment: what fixes position, orientation and scale.

A bundle adjustment determines the shape of the network; its position,
orientation and scale (seven parameters of a similarity transformation) must
come from outside:

* **control**: control coordinates, fixed (sigma 0) or weighted, full,
  planimetric (X, Y) or height-only (Z); scale bars add scale.  If the control
  leaves some of the seven free (e.g. two control points leave the rotation
  about their line), those are fixed by inner constraints and the result says so.
* **inner** (free network, the default without control): minimum trace over
  the object points - the solution changes the points as little as possible in
  the least-squares sense, and their covariance is the minimum-trace one.
  Implemented by solving with a temporary minimal datum and an S-transformation
  of every step (and of the covariance) onto the inner-constraint datum.
* **minimal** (Hattori & Myint's calibration): seven coordinates held at their
  start values: Z of point a and X, Y, Z of points b and c (``datum_points =
  (a, b, c)``, chosen automatically when not given: b and c far apart, a far
  from their line).
* **user frame** (``project.frame``): origin, a point on +X, a point in the XY
  plane (or in the XZ plane with ``plane_is_z``): six coordinates; the scale
  from its distance.

Scale bars (and the user frame's distance) are weighted distance observations
between two points; a fixed one (sigma 0) gets a weight so high that it acts as
a constraint (sigma = 1e-8 of its length).  When scale bars give the scale, the
free-network datum has six parameters instead of seven.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

FIXED_SCALEBAR_REL_SIGMA = 1e-6
#: singular values of the control's datum rows below this times the largest: a direction left free
DATUM_RANK_RTOL = 1e-8
#: a Helmert parameter is named in a free direction when its share is above this
NAMED_SHARE = 0.3
#: the temporary minimal datum of inner constraints is placed on points with at least this
#: many rays, and among those on the better half (a point of two rays holds the datum softly
#: and loses it when one of its marks is flagged)
TEMP_DATUM_MIN_RAYS = 3
TEMP_DATUM_RAYS_QUANTILE = 0.5
HELMERT_NAMES = ("translation X", "translation Y", "translation Z", "rotation about X", "rotation about Y",
                 "rotation about Z", "scale")


@dataclass
class Datum:
    kind: str
    description: str
    fixed: np.ndarray  # (n, 3) bool coordinates held at their start value
    prior_xyz: np.ndarray  # (n, 3) observed coordinates (weighted control), nan = none
    prior_w: np.ndarray  # (n, 3) weights 1/sigma^2, 0 = none
    sb_a: np.ndarray  # scale bars: point indices, distances, sigmas (fixed ones already small)
    sb_b: np.ndarray
    sb_d: np.ndarray
    sb_s: np.ndarray
    free: np.ndarray  # (7, d) the datum directions left to inner constraints (d = 0: none)
    temp_fixed: np.ndarray  # (n, 3) bool: temporary minimal datum of the inner constraints
    warnings: list = field(default_factory=list)
    n_constraints: int = 0  # fixed scale bars counted as constraints
    sb_index: np.ndarray = field(default_factory=lambda: np.zeros(0, int))  # project scale bar (-1: user distance)

    @property
    def inner(self) -> bool:
        return self.free.shape[1] > 0


def helmert(X, X0=None, R=None, centre=None):
    """The null space of the bundle adjustment: the change of points (n,3,7),
    photo centres (m,3,7) and rotation increments (m,3,7) under an infinitesimal
    similarity transformation (translation, rotation, scale) about ``centre``."""
    c = np.mean(X, axis=0) if centre is None else centre
    scale_len = max(float(np.sqrt(np.mean(np.sum((X - c) ** 2, axis=1)))), 1e-12)

    def for_points(P):
        D = (P - c) / scale_len
        G = np.zeros((len(P), 3, 7))
        G[:, 0, 0] = G[:, 1, 1] = G[:, 2, 2] = 1.0
        # omega x D
        G[:, 0, 4], G[:, 0, 5] = D[:, 2], -D[:, 1]
        G[:, 1, 3], G[:, 1, 5] = -D[:, 2], D[:, 0]
        G[:, 2, 3], G[:, 2, 4] = D[:, 1], -D[:, 0]
        G[:, :, 6] = D
        return G

    Gp = for_points(X)
    if X0 is None:
        return Gp
    Gc = for_points(X0)
    Gr = np.zeros((len(X0), 3, 7))
    Gr[:, :, 3:6] = -R / scale_len  # d = -R omega (omega scaled like the points)
    return Gp, Gc, Gr


def plan(project, xyz, used_points, *, datum=None, datum_points=None, use_control=True, rays=None):
    """Decide the datum; returns a :class:`Datum`.  ``xyz`` are the start
    coordinates (changed in place: fixed control coordinates take their values).

    datum: None (automatic), "control", "inner" or "minimal".
    rays: (n,) rays per point (where the temporary datum of inner constraints goes).
    """
    n = project.n_points
    fixed = np.zeros((n, 3), bool)
    prior_xyz = np.full((n, 3), np.nan)
    prior_w = np.zeros((n, 3))
    warnings = []
    C = project.control if use_control else None
    if C is not None and len(C):
        has = np.isfinite(C.xyz)
        fx = has & ~(C.sigma > 0)
        wt = has & (C.sigma > 0)
        for k in range(len(C)):
            j = C.point[k]
            fixed[j] |= fx[k]
            xyz[j, fx[k]] = C.xyz[k, fx[k]]
            prior_xyz[j, wt[k]] = C.xyz[k, wt[k]]
            prior_w[j, wt[k]] = 1.0 / C.sigma[k, wt[k]] ** 2
    # scale bars and the user distance
    SB = project.scalebars
    a, b, d, s = list(SB.a), list(SB.b), list(SB.distance), list(SB.sigma)
    sbi = list(range(len(SB)))
    F = project.frame
    use_frame = F is not None and not (C is not None and len(C)) and datum in (None, "frame", "user frame")
    if use_frame and F.distance_a is not None and F.distance_b is not None and F.distance:
        a.append(F.distance_a), b.append(F.distance_b), d.append(float(F.distance)), s.append(0.0)
        sbi.append(-1)
    a, b, sbi = np.array(a, int), np.array(b, int), np.array(sbi, int)
    d, s = np.array(d, float), np.array(s, float)
    ok = used_points[a] & used_points[b] if len(a) else np.zeros(0, bool)
    if len(a) and not ok.all():
        for k in np.flatnonzero(~ok):
            warnings.append(f"scale bar {project.point_ids[a[k]]}-{project.point_ids[b[k]]} not used: "
                            "an end point is not in the adjustment")
        a, b, d, s, sbi = a[ok], b[ok], d[ok], s[ok], sbi[ok]
    n_constr = int(np.sum(~(s > 0)))
    s = np.where(s > 0, s, FIXED_SCALEBAR_REL_SIGMA * np.maximum(d, 1e-12))
    has_scale = len(a) > 0

    Gp = helmert(xyz[used_points]) if used_points.any() else np.zeros((0, 3, 7))
    # the datum rows the observations already give
    rows = []
    if (fixed | (prior_w > 0)).any():
        ctl = (fixed | (prior_w > 0))[used_points]
        rows.append(Gp[ctl])
    if has_scale:
        r = np.zeros((1, 7))
        r[0, 6] = 1.0
        rows.append(r)
    M = np.concatenate(rows) if rows else np.zeros((0, 7))
    if len(M):
        _, sv, Vt = np.linalg.svd(M, full_matrices=True)
        rank = int(np.sum(sv > DATUM_RANK_RTOL * max(sv[0], 1e-300)))
        free = Vt[rank:].T
    else:
        free = np.eye(7)
    temp = np.zeros((n, 3), bool)
    kind = "control"
    user_pts = np.flatnonzero(used_points)

    if datum == "minimal" or (use_frame and datum in (None, "frame", "user frame") and free.shape[1] > 0):
        if use_frame:
            kind = "user frame"
            o, xa, pl = F.origin, F.x_axis, F.plane
            names = project.point_ids
            fixed[o] = True
            fixed[xa, 1:] = True
            fixed[pl, 1 if F.plane_is_z else 2] = True
            desc = (f"user frame: origin {names[o]}, +X through {names[xa]}, "
                    f"{'XZ' if F.plane_is_z else 'XY'} plane through {names[pl]}")
            if not has_scale:
                fixed[xa, 0] = True
                desc += "; scale arbitrary (from the approximation)"
            else:
                desc += "; scale from " + ("the user distance" if len(SB) == 0 else "scale bars")
            free = np.zeros((7, 0))
        else:
            kind = "minimal"
            pa, pb, pc = _minimal_points(project, xyz, user_pts, datum_points)
            names = project.point_ids
            fixed[pa, 2] = True
            fixed[pb] = True
            fixed[pc] = True
            desc = (f"minimal constraints (Hattori & Myint): Z of {names[pa]}, X Y Z of {names[pb]} "
                    f"and {names[pc]} held at their start values")
            if has_scale:
                # the scale comes from the scale bars: release c's coordinate along b-c
                k = int(np.argmax(np.abs(xyz[pc] - xyz[pb])))
                fixed[pc, k] = False
                desc += f" (but {'XYZ'[k]} of {names[pc]}: scale from scale bars)"
            free = np.zeros((7, 0))
    elif free.shape[1] > 0:
        if free.shape[1] == 7 or (free.shape[1] == 6 and has_scale):
            kind = "inner"
            desc = "free network, inner constraints (minimum trace over the object points)"
            desc += "; scale from scale bars" if has_scale else "; scale arbitrary (from the approximation)"
        else:
            kind = "control+inner"
            what = _name_directions(free)
            desc = f"control, with inner constraints for what it leaves free ({what})"
            warnings.append(f"the control does not fix the datum: {what} left to inner constraints")
        temp = temporary_datum(Gp, free, fixed[used_points], None if rays is None else rays[used_points],
                               user_pts, n)
    else:
        what = []
        if fixed.any():
            what.append(f"{int(fixed.sum())} fixed control coordinates")
        if (prior_w > 0).any():
            what.append(f"{int((prior_w > 0).sum())} weighted control coordinates")
        if has_scale:
            what.append(f"{len(a)} scale distance(s)")
        desc = "control: " + ", ".join(what)
    return Datum(kind, desc, fixed, prior_xyz, prior_w, a, b, d, s, free, temp, warnings, n_constr, sbi)


def temporary_datum(Gp: np.ndarray, free: np.ndarray, fixed_used: np.ndarray, rays_used, points: np.ndarray,
                    n: int, exclude=None) -> np.ndarray:
    """(n, 3) bool: the coordinates of a temporary minimal datum for the free
    directions ``free`` (7, d): the d coordinates that pin them best (QR with
    column pivoting of their Helmert rows), among the free coordinates of the
    well-determined points (TEMP_DATUM_MIN_RAYS rays or more, the better half);
    ``Gp`` (len(points), 3, 7) the Helmert rows of the used ``points``,
    ``exclude`` (n,) points not to use."""
    d = free.shape[1]
    Gf = (Gp @ free).reshape(-1, d)  # (3 n_used, d)
    cand = ~fixed_used.copy()
    ok = np.ones(len(points), bool) if exclude is None else ~exclude[points]
    if rays_used is not None:
        r = np.asarray(rays_used)
        good = r >= max(TEMP_DATUM_MIN_RAYS, np.quantile(r[ok], TEMP_DATUM_RAYS_QUANTILE) if ok.any() else 0)
        if np.count_nonzero(good & ok) >= 3:
            ok &= good
    cand &= ok[:, None]
    idx = np.flatnonzero(cand.ravel())
    pick = idx[_pivot_columns(Gf[idx].T, d)]
    temp = np.zeros((n, 3), bool)
    flat = temp[points].reshape(-1)
    flat[pick] = True
    temp[points] = flat.reshape(-1, 3)
    return temp


def _pivot_columns(A: np.ndarray, k: int) -> np.ndarray:
    """The first ``k`` pivots of a QR factorisation of A with column pivoting
    (Businger-Golub: each time the column of largest norm after removing the
    directions of those chosen)."""
    A = np.array(A, float)
    norms = np.einsum("ij,ij->j", A, A)
    picked = []
    for _ in range(min(k, A.shape[1])):
        j = int(np.argmax(norms))
        picked.append(j)
        q = A[:, j] / max(np.sqrt(norms[j]), 1e-300)
        A -= np.outer(q, q @ A)
        norms = np.einsum("ij,ij->j", A, A)
        norms[picked] = -1.0
    return np.array(picked, int)


def _name_directions(free):
    names = []
    for k in range(free.shape[1]):
        v = free[:, k]
        names.append(" + ".join(HELMERT_NAMES[i] for i in np.flatnonzero(np.abs(v) > NAMED_SHARE * np.abs(v).max())))
    return "; ".join(names)


def _minimal_points(project, xyz, candidates, datum_points):
    if datum_points is not None:
        idx = [p if isinstance(p, (int, np.integer)) else project.point_index(str(p)) for p in datum_points]
        return tuple(int(i) for i in idx)
    P = xyz[candidates]
    c = P.mean(axis=0)
    b = int(np.argmax(np.sum((P - c) ** 2, axis=1)))
    cc = int(np.argmax(np.sum((P - P[b]) ** 2, axis=1)))
    e = (P[cc] - P[b]) / np.linalg.norm(P[cc] - P[b])
    # Z change of a point under a rotation about the line b-c: (e x (a - b))_z
    dz = np.abs(np.cross(e, P - P[b])[:, 2])
    a = int(np.argmax(dz))
    return int(candidates[a]), int(candidates[b]), int(candidates[cc])


# -- scale bars as observations ------------------------------------------------------
def scalebar_terms(datum, xyz):
    """Residuals (weighted) and Jacobians of the distance observations:
    e_k = (|Xa - Xb| - d) / s, de/dXa = u/s, de/dXb = -u/s."""
    a, b = datum.sb_a, datum.sb_b
    diff = xyz[a] - xyz[b]
    L = np.linalg.norm(diff, axis=1)
    u = diff / np.maximum(L, 1e-300)[:, None]
    e = (L - datum.sb_d) / datum.sb_s
    J = u / datum.sb_s[:, None]
    return e, J


def project_step(datum, Gp_used, Gc, Gr, dX_used, dX0, dR):
    """S-transformation of a step onto the inner-constraint datum: remove the
    part of the point increments along the free datum directions (least squares
    over all points) from points, photo centres and rotations."""
    F = datum.free
    Gpf = (Gp_used @ F).reshape(-1, F.shape[1])
    t, *_ = np.linalg.lstsq(Gpf, dX_used.reshape(-1), rcond=None)
    return (dX_used - (Gp_used @ F @ t)), (dX0 - Gc @ F @ t), (dR - Gr @ F @ t)
