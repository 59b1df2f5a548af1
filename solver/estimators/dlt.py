"""The DLT family: single-photo orientation and calibration from control points.

Frames (those of ``solver.project``):

* image frame: mm, origin at the image centre, x right, y up; the marks
  ``xy_mm`` are *measured* coordinates in this frame;
* object frame: as given by the control (metres, or map coordinates of a
  million metres: everything below works in centred, scaled coordinates);
* exterior orientation ``(R, X0)``: ``R`` turns object vectors into the camera
  frame (x right, y up, camera looking along -z), ``X0`` the projection
  centre, a point is seen at ``(u, v, w) = R (X - X0)`` and lies in front of
  the camera when ``w < 0``.

The projection matrix
---------------------
The collinearity condition of ``solver.camera`` with the linear terms b1, b2
only, ``xb (1 + b1) + b2 yb = -c u/w``, ``yb = -c v/w``, is exactly the
homogeneous projection ``x ~ P (X, 1)`` with

    P = K [R | -R X0],   K = [[-c/(1+b1), b2 c/(1+b1), x0],
                              [0,          -c,          y0],
                              [0,           0,           1]].

``P`` has 11 independent ratios: the 11 DLT coefficients
``L = (L1 .. L11)`` of Abdel-Aziz & Karara, ``P / P[2, 3]`` read row by row
(Bopp & Krauss's b11..b33, Okamoto's A1..A11):

    x = (L1 X + L2 Y + L3 Z + L4) / (L9 X + L10 Y + L11 Z + 1)
    y = (L5 X + L6 Y + L7 Z + L8) / (L9 X + L10 Y + L11 Z + 1).

The unconstrained DLT is therefore a camera with principal distance, principal
point and the affinity/shear b1, b2 of the project's camera model (Okamoto's
"linear film deformation is absorbed by the 11 coefficients").  Writing the
rows of ``P``'s left 3x3 block as ``a, b, d`` (Bopp & Krauss eqs. 7-17):

    x0 = a.d / |d|^2,   y0 = b.d / |d|^2,   c^2 = |b|^2 / |d|^2 - y0^2,
    zero shear  (b2 = 0):  g1 = (a.b)|d|^2 - (a.d)(b.d) = 0,
    equal scale (b1 = 0):  g2 = (|a|^2 - |b|^2)|d|^2 - (a.d)^2 + (b.d)^2 = 0,

and with a known interior orientation three more,
``g3 = a.d - x0|d|^2``, ``g4 = b.d - y0|d|^2``, ``g5 = |b|^2 - (y0^2 + c^2)|d|^2``.
Bopp & Krauss's exact DLT adjusts the 11 coefficients by the linear-fractional
observation equations with these constraints as observations of very high
weight (their second way, after Koch & Pope).  The constraints are
homogeneous in ``a, b, d``, so a similarity of the object frame (centring,
scaling) leaves them unchanged and an isotropic scaling of the image changes
only x0, y0, c: the adjustment runs in normalised coordinates.

Okamoto's extension (his eq. 127, here in the correction form of
``solver.camera``): with the non-linear part ``(nx, ny)`` of the correction at
``xb = x - x0``,

    x + (nx - b2 ny)/(1 + b1) = DLT_x(X),   y + ny = DLT_y(X),

linear in the 11 coefficients and the distortion terms once the denominator
``D`` and ``x0, y0, b1, b2`` are taken from the previous step; iterated.

How many control points (not all on one plane) each case needs; the linear
start always needs 6:

* 11-parameter DLT (c x0 y0 b1 b2 + exterior orientation): 11 unknowns, 6 points;
* 10-parameter camera (zero shear, different x and y scales, b1 free): 5 in theory;
* exact DLT with 2 constraints (c x0 y0 + exterior orientation): 9 unknowns, 5 in theory;
* exact DLT with known interior (5 constraints): 6 unknowns, 3 in theory
  (use solver.resection for fewer than 6);
* Okamoto with n distortion terms: 11 + n unknowns, max(6, ceil((11 + n)/2))
  points: 6 for k1, 8 for k1 k2 k3 p1 p2;
* a planar object (the 11-parameter DLT is singular): the plane homography,
  8 unknowns, 4 points, with the interior known or c from the tilt of the plane.
"""
from __future__ import annotations

import math

import numpy as np

from ..sensor import camera as cm
from ..project import PARAM_INDEX, PARAM_NAMES, ProjectError

DISTORTION_NAMES = ("k1", "k2", "k3", "p1", "p2")
#: object points whose smallest principal extent is below this fraction of the largest are coplanar
PLANAR_FLATNESS = 1e-3
#: below this the DLT works but is weakly determined (a warning)
WEAK_FLATNESS = 2e-2


class DLTError(ProjectError):
    """The DLT cannot orient this photo (too few points, coplanar points, ...)."""


class CoplanarError(DLTError):
    """The control points lie on one plane: the 11-parameter DLT is singular."""


# ---------------------------------------------------------------------------
# normalisation (Hartley): centred, isotropically scaled coordinates
# ---------------------------------------------------------------------------
def normalisation_2d(xy: np.ndarray) -> np.ndarray:
    """T (3,3) with ``T (x, y, 1)`` centred and of rms distance sqrt(2)."""
    m = xy.mean(axis=0)
    d = np.sqrt(np.mean(np.sum((xy - m) ** 2, axis=1)))
    s = math.sqrt(2.0) / d if d > 0 else 1.0
    return np.array([[s, 0, -s * m[0]], [0, s, -s * m[1]], [0, 0, 1.0]])


def normalisation_3d(xyz: np.ndarray) -> np.ndarray:
    """U (4,4) with ``U (X, 1)`` centred and of rms distance sqrt(3)."""
    m = xyz.mean(axis=0)
    d = np.sqrt(np.mean(np.sum((xyz - m) ** 2, axis=1)))
    s = math.sqrt(3.0) / d if d > 0 else 1.0
    U = np.eye(4) * s
    U[3, 3] = 1.0
    U[:3, 3] = -s * m
    return U


def _apply(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ T[:-1, :-1].T + T[:-1, -1]


# ---------------------------------------------------------------------------
# P <-> coefficients <-> interior and exterior orientation
# ---------------------------------------------------------------------------
def coefficients(P: np.ndarray) -> np.ndarray:
    """The 11 DLT coefficients L1..L11 of a projection matrix (``P / P[2, 3]``).

    Only meaningful when the object origin is not in the plane through the
    projection centre parallel to the image (P[2, 3] != 0); use centred
    object coordinates with map coordinates."""
    P = np.asarray(P, float)
    return (P / P[2, 3]).ravel()[:11]


def matrix(L: np.ndarray) -> np.ndarray:
    """The 3x4 projection matrix of 11 DLT coefficients."""
    return np.append(np.asarray(L, float), 1.0).reshape(3, 4)


def compose(R, X0, c, x0=0.0, y0=0.0, b1=0.0, b2=0.0) -> np.ndarray:
    """P = K [R | -R X0] of an orientation (image mm, object units)."""
    R = np.asarray(R, float)
    X0 = np.asarray(X0, float)
    K = interior_matrix(c, x0, y0, b1, b2)
    return K @ np.column_stack([R, -R @ X0])


def interior_matrix(c, x0=0.0, y0=0.0, b1=0.0, b2=0.0) -> np.ndarray:
    s = c / (1.0 + b1)
    return np.array([[-s, b2 * s, x0], [0.0, -c, y0], [0.0, 0.0, 1.0]])


def decompose(P: np.ndarray) -> dict:
    """Interior and exterior orientation of a projection matrix.

    Returns ``R`` (rows: camera x, y, z axes in the object frame, det +1),
    ``X0``, ``c`` (> 0), ``x0``, ``y0``, ``b1``, ``b2`` (the affinity and shear
    the unconstrained DLT absorbs, in the model of solver.camera).  The sign of
    P is fixed by ``det P[:, :3] > 0`` (equivalent to c > 0 with a right-handed
    R); whether the points are in front (w < 0) is for the caller to check,
    see :func:`in_front`.
    """
    P = np.asarray(P, float)
    M = P[:, :3]
    X0 = -np.linalg.solve(M, P[:, 3])
    det = np.linalg.det(M)
    A = M / (np.sign(det) * np.linalg.norm(M[2]))  # = K R exactly
    r3 = A[2]
    y0 = A[1] @ r3
    t = A[1] - y0 * r3
    k11 = -np.linalg.norm(t)
    r2 = t / k11
    x0 = A[0] @ r3
    k01 = A[0] @ r2
    r1 = np.cross(r2, r3)
    k00 = (A[0] - k01 * r2 - x0 * r3) @ r1
    c = -k11
    b1 = -c / k00 - 1.0
    b2 = -k01 / k00
    return {"R": np.stack([r1, r2, r3]), "X0": X0, "c": float(c), "x0": float(x0), "y0": float(y0),
            "b1": float(b1), "b2": float(b2)}


def in_front(R, X0, xyz) -> np.ndarray:
    """True for points in front of the camera (w < 0)."""
    return cm.camera_coordinates(np.asarray(R, float), np.asarray(X0, float), xyz)[:, 2] < 0


def project(P: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """Image coordinates (mm) of object points through a projection matrix."""
    h = np.asarray(xyz, float) @ P[:, :3].T + P[:, 3]
    return h[:, :2] / h[:, 2:3]


# ---------------------------------------------------------------------------
# checks
# ---------------------------------------------------------------------------
def _who(photo) -> str:
    return f"photo {photo!r}: " if photo is not None else ""


def flatness(xyz: np.ndarray) -> float:
    """Smallest over largest principal extent of a point set (0 = coplanar)."""
    xyz = np.asarray(xyz, float)
    s = np.linalg.svd(xyz - xyz.mean(axis=0), compute_uv=False)
    return float(s[-1] / s[0]) if s[0] > 0 else 0.0


def check_points(xyz, xy, need: int = 6, photo=None, allow_planar: bool = False, what: str = "the DLT"):
    """Validate control for a DLT: shapes, finite values, count, geometry.

    Raises DLTError (naming the photo) for too few or bad points and
    CoplanarError for points on one plane (or a line) unless ``allow_planar``.
    Returns the flatness."""
    xyz = np.asarray(xyz, float)
    xy = np.asarray(xy, float)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or xy.shape != (xyz.shape[0], 2):
        raise DLTError(f"{_who(photo)}need object points (n, 3) and image points (n, 2), "
                       f"got {xyz.shape} and {xy.shape}")
    bad = ~(np.all(np.isfinite(xyz), axis=1) & np.all(np.isfinite(xy), axis=1))
    if bad.any():
        raise DLTError(f"{_who(photo)}{int(bad.sum())} control point(s) with missing or non-finite "
                       f"coordinates (rows {np.flatnonzero(bad)[:10].tolist()})")
    n = xyz.shape[0]
    if n < need:
        raise DLTError(f"{_who(photo)}{n} control point(s); {what} needs at least {need} "
                       + ("(not all on one plane)" if need >= 6 else ""))
    if n >= 2:
        gap = np.min(np.linalg.norm(xyz[:, None] - xyz[None], axis=2) + np.eye(n) * 1e300)
        if gap == 0.0:
            raise DLTError(f"{_who(photo)}two control points have the same object coordinates")
    f = flatness(xyz)
    if f < PLANAR_FLATNESS and not allow_planar:
        s = np.linalg.svd(xyz - xyz.mean(axis=0), compute_uv=False)
        shape = "on one line" if s[1] < PLANAR_FLATNESS * s[0] else "on one plane"
        raise CoplanarError(
            f"{_who(photo)}the {n} control points lie {shape} (flatness {f:.1e}): the 11-parameter DLT "
            "is singular; give the interior orientation (or a guess of c) to orient from the plane "
            "homography, or use control with depth")
    return f


# ---------------------------------------------------------------------------
# the linear start (Abdel-Aziz & Karara; Bopp & Krauss eq. 19), normalised
# ---------------------------------------------------------------------------
def _design(Xn: np.ndarray, xn: np.ndarray) -> np.ndarray:
    n = Xn.shape[0]
    Xh = np.column_stack([Xn, np.ones(n)])
    z = np.zeros((n, 4))
    A = np.empty((2 * n, 12))
    A[0::2] = np.hstack([Xh, z, -xn[:, :1] * Xh])
    A[1::2] = np.hstack([z, Xh, -xn[:, 1:2] * Xh])
    return A


def _linear_n(Xn, xn, photo=None) -> np.ndarray:
    """Homogeneous least squares for P (normalised frames), scaled to P[2,3] = 1."""
    A = _design(Xn, xn)
    _, s, Vt = np.linalg.svd(A, full_matrices=False)
    if s[-2] < 1e-10 * s[0]:
        raise DLTError(f"{_who(photo)}the DLT equations are degenerate (singular values "
                       f"{s[-2]:.1e} / {s[0]:.1e}): points coplanar or on a critical surface")
    P = Vt[-1].reshape(3, 4)
    if abs(P[2, 3]) < 1e-12 * np.linalg.norm(P[2, :3]):
        raise DLTError(f"{_who(photo)}the projection centre lies at the centroid of the control")
    return P / P[2, 3]


def linear_dlt(xyz, xy_mm, photo=None) -> np.ndarray:
    """The 11-parameter DLT from >= 6 non-coplanar points by the linear
    (algebraic) least squares in normalised coordinates; returns P (3,4) in
    image mm and object units."""
    xyz = np.asarray(xyz, float)
    xy = np.asarray(xy_mm, float)
    check_points(xyz, xy, 6, photo)
    T, U = normalisation_2d(xy), normalisation_3d(xyz)
    Pn = _linear_n(_apply(U, xyz), _apply(T, xy), photo)
    return np.linalg.inv(T) @ Pn @ U


# ---------------------------------------------------------------------------
# Bopp & Krauss: the exact DLT, constraints as observations of very high weight
# ---------------------------------------------------------------------------
def constraints(L: np.ndarray, kind: str = "calibration", interior=None):
    """Constraint values g and their Jacobian G (k, 11) at coefficients L.

    kind: "none" (k = 0), "skew" (g1: zero shear, the 10-parameter camera),
    "calibration" (g1, g2: zero shear and equal scale), "interior" (g1..g5
    with ``interior = (c, x0, y0)`` in the frame of L)."""
    L = np.asarray(L, float)
    a, b, d = L[0:3], L[4:7], L[8:11]
    ab, ad, bd, dd, aa, bb = a @ b, a @ d, b @ d, d @ d, a @ a, b @ b
    rows, vals = [], []

    def row(ga=None, gb=None, gd=None):
        r = np.zeros(11)
        if ga is not None:
            r[0:3] = ga
        if gb is not None:
            r[4:7] = gb
        if gd is not None:
            r[8:11] = gd
        rows.append(r)

    if kind in ("skew", "calibration", "interior"):
        vals.append(ab * dd - ad * bd)
        row(b * dd - bd * d, a * dd - ad * d, 2 * ab * d - bd * a - ad * b)
    if kind in ("calibration", "interior"):
        vals.append((aa - bb) * dd - ad ** 2 + bd ** 2)
        row(2 * a * dd - 2 * ad * d, -2 * b * dd + 2 * bd * d, 2 * (aa - bb) * d - 2 * ad * a + 2 * bd * b)
    if kind == "interior":
        c, x0, y0 = interior
        vals.append(ad - x0 * dd)
        row(d, None, a - 2 * x0 * d)
        vals.append(bd - y0 * dd)
        row(None, d, b - 2 * y0 * d)
        vals.append(bb - (y0 ** 2 + c ** 2) * dd)
        row(None, 2 * b, -2 * (y0 ** 2 + c ** 2) * d)
    elif kind not in ("none", "skew", "calibration"):
        raise ValueError(f"unknown constraint kind {kind!r}")
    return np.array(vals), np.array(rows).reshape(-1, 11)


def _residuals(L, Xn, xn):
    """Linear-fractional residuals (computed - observed, (2n,)) and Jacobian (2n, 11)."""
    n = Xn.shape[0]
    Xh = np.column_stack([Xn, np.ones(n)])
    Nx = Xh @ L[0:4]
    Ny = Xh @ L[4:8]
    D = Xn @ L[8:11] + 1.0
    px, py = Nx / D, Ny / D
    J = np.zeros((2 * n, 11))
    J[0::2, 0:4] = Xh / D[:, None]
    J[1::2, 4:8] = Xh / D[:, None]
    J[0::2, 8:11] = -(px / D)[:, None] * Xn
    J[1::2, 8:11] = -(py / D)[:, None] * Xn
    r = np.empty(2 * n)
    r[0::2] = px - xn[:, 0]
    r[1::2] = py - xn[:, 1]
    return r, J


def _adjust_n(L, Xn, xn, kind="calibration", interior=None, weight=1e12, iterations=50, tol=1e-10):
    """Gauss-Newton on the 11 coefficients (normalised frames) with the
    constraints as observations of weight ``weight`` relative to the image
    observations.  Returns (L, iterations, converged)."""
    L = np.array(L, float)
    sw = math.sqrt(weight)
    for it in range(1, iterations + 1):
        r, J = _residuals(L, Xn, xn)
        g, G = constraints(L, kind, interior)
        scale = np.linalg.norm(J) / max(np.linalg.norm(G), 1e-300) * sw if len(g) else 0.0
        A = np.vstack([J, scale * G])
        rhs = -np.concatenate([r, scale * g])
        cs = np.linalg.norm(A, axis=0)
        cs[cs == 0] = 1.0
        step = np.linalg.lstsq(A / cs, rhs, rcond=None)[0] / cs
        # Gauss-Newton steps are taken in full (the start lies on the constraint
        # surface); halving only guards against a step that runs away
        cost = r @ r
        lam = 1.0
        for _ in range(30):
            Lt = L + lam * step
            rt, _ = _residuals(Lt, Xn, xn)
            if (np.isfinite(rt).all() and rt @ rt <= 100.0 * cost + 1e-24) or lam < 1e-6:
                break
            lam *= 0.5
        L = Lt
        if np.linalg.norm(lam * step) < tol * max(1.0, np.linalg.norm(L)):
            return L, it, True
    return L, iterations, False


def _project_to_constraints(Pn, kind, interior_n):
    """A start on the constraint surface: decompose, drop b1 b2 (and impose a
    known interior), recompose."""
    if kind == "none":
        return Pn
    o = decompose(Pn)
    if kind == "skew":
        P = compose(o["R"], o["X0"], o["c"], o["x0"], o["y0"], o["b1"], 0.0)
    elif kind == "calibration":
        P = compose(o["R"], o["X0"], o["c"], o["x0"], o["y0"])
    else:
        c, x0, y0 = interior_n
        P = compose(o["R"], o["X0"], c, x0, y0)
    return P / P[2, 3]


def exact_dlt(xyz, xy_mm, *, kind="calibration", interior=None, photo=None, weight=1e12,
              iterations=50, start=None) -> dict:
    """Bopp & Krauss's exact DLT of one photo.

    kind: "calibration" (two constraints: zero shear and equal scale; the
    9-parameter camera c x0 y0 + exterior orientation), "interior" (five
    constraints, ``interior = (c, x0, y0)`` in mm known), "skew" (one
    constraint: the 10-parameter camera with different x and y scales) or
    "none" (the 11 coefficients adjusted without constraints).
    The linear start comes from :func:`linear_dlt` (or ``start``, a P).
    Returns a dict with ``P`` (mm, object units), ``L`` (11,), the
    decomposition (R, X0, c, x0, y0, b1, b2), ``iterations``, ``converged``,
    ``residuals_mm`` (n,2, computed - observed) and ``rms_mm``.
    """
    xyz = np.asarray(xyz, float)
    xy = np.asarray(xy_mm, float)
    check_points(xyz, xy, 6, photo)
    if kind == "interior" and (interior is None or len(interior) != 3):
        raise ValueError("kind='interior' needs interior=(c, x0, y0)")
    T, U = normalisation_2d(xy), normalisation_3d(xyz)
    Xn, xn = _apply(U, xyz), _apply(T, xy)
    Tinv = np.linalg.inv(T)
    if start is None:
        Pn = _linear_n(Xn, xn, photo)
    else:
        Pn = T @ np.asarray(start, float) @ np.linalg.inv(U)
        Pn = Pn / Pn[2, 3]
    interior_n = None
    if kind == "interior":
        c, x0, y0 = (float(v) for v in interior)
        s = T[0, 0]
        interior_n = (s * c, s * x0 + T[0, 2], s * y0 + T[1, 2])
    Pn = _project_to_constraints(Pn, kind, interior_n)
    L, its, ok = _adjust_n(coefficients(Pn), Xn, xn, kind, interior_n, weight, iterations)
    P = Tinv @ matrix(L) @ U
    out = decompose(P)
    res = project(P, xyz) - xy
    out.update(P=P, L=coefficients(P) if abs(P[2, 3]) > 0 else None, iterations=its, converged=ok,
               residuals_mm=res, rms_mm=float(np.sqrt(np.mean(res ** 2))))
    return out


# ---------------------------------------------------------------------------
# Okamoto: the DLT extended by lens distortion, iterated linear steps
# ---------------------------------------------------------------------------
def _distortion_columns(xb, yb, names):
    """Partials of the non-linear correction (nx, ny) by the named terms: (n, 2, k)."""
    J = cm.correction_partials(xb, yb)  # (n, 2, 7): k1 k2 k3 p1 p2 b1 b2
    idx = [("k1", "k2", "k3", "p1", "p2").index(nm) for nm in names]
    return J[:, :, idx]


def okamoto_dlt(xyz, xy_mm, distortion=DISTORTION_NAMES, *, photo=None, iterations=50, tol=1e-12) -> dict:
    """Okamoto's DLT with lens distortion: the 11 coefficients and the named
    distortion terms (of k1 k2 k3 p1 p2, in the correction form of
    solver.camera with xb = x - x0) by iterated linear least squares.

    Each step fixes the denominator D (rows weighted by 1/D, so the linear
    equations are image residuals), the principal point and b1, b2 from the
    previous coefficients; needs max(6, ceil((11 + k)/2)) points.
    Returns the decomposition, ``P``, ``distortion`` (dict), ``params`` (10,),
    ``iterations``, ``converged``, ``residuals_mm``, ``rms_mm``.
    """
    names = tuple(distortion)
    for nm in names:
        if nm not in DISTORTION_NAMES:
            raise ValueError(f"unknown distortion term {nm!r}; choose from {DISTORTION_NAMES}")
    xyz = np.asarray(xyz, float)
    xy = np.asarray(xy_mm, float)
    k = len(names)
    need = max(6, -(-(11 + k) // 2))
    check_points(xyz, xy, need, photo, what=f"the DLT with distortion {' '.join(names)}")
    T, U = normalisation_2d(xy), normalisation_3d(xyz)
    Tinv = np.linalg.inv(T)
    Xn, xn = _apply(U, xyz), _apply(T, xy)
    s = T[0, 0]
    n = len(xyz)
    Xh = np.column_stack([Xn, np.ones(n)])
    Pn = _linear_n(Xn, xn, photo)
    L = coefficients(Pn)
    kv = np.zeros(k)
    converged = False
    it = 0
    for it in range(1, iterations + 1):
        o = decompose(Tinv @ matrix(L) @ U)
        D = Xn @ L[8:11] + 1.0
        F = _distortion_columns(xy[:, 0] - o["x0"], xy[:, 1] - o["y0"], names)  # mm
        fx = (F[:, 0] - o["b2"] * F[:, 1]) / (1 + o["b1"])
        fy = F[:, 1]
        A = np.zeros((2 * n, 11 + k))
        A[0::2, 0:4] = Xh
        A[1::2, 4:8] = Xh
        A[0::2, 8:11] = -xn[:, :1] * Xn
        A[1::2, 8:11] = -xn[:, 1:2] * Xn
        A[0::2, 11:] = -(s * D)[:, None] * fx
        A[1::2, 11:] = -(s * D)[:, None] * fy
        rhs = xn.ravel()
        w = np.repeat(1.0 / D, 2)
        Aw = A * w[:, None]
        cs = np.linalg.norm(Aw, axis=0)
        cs[cs == 0] = 1.0
        sol, _, rank, _ = np.linalg.lstsq(Aw / cs, rhs * w, rcond=None)
        if rank < 11 + k:
            raise DLTError(f"{_who(photo)}the DLT with distortion {' '.join(names)} is not determined by "
                           f"these {n} points (rank {rank} of {11 + k})")
        sol = sol / cs
        dL = np.linalg.norm(sol[:11] - L) / np.linalg.norm(L)
        L, kv = sol[:11], sol[11:]
        if dL < tol:
            converged = True
            break
    P = Tinv @ matrix(L) @ U
    out = decompose(P)
    params = np.zeros(len(PARAM_NAMES))
    for nm in ("c", "x0", "y0", "b1", "b2"):
        params[PARAM_INDEX[nm]] = out[nm]
    for nm, v in zip(names, kv):
        params[PARAM_INDEX[nm]] = v
    res = _image_residuals(out["R"], out["X0"], params, xyz, xy)
    out.update(P=P, L=coefficients(P), distortion=dict(zip(names, kv.tolist())), params=params,
               iterations=it, converged=converged, residuals_mm=res, rms_mm=float(np.sqrt(np.mean(res ** 2))))
    return out


def _image_residuals(R, X0, params, xyz, xy):
    """Computed - measured image coordinates (mm) through the full camera model."""
    ideal = cm.project_ideal(R, X0, xyz, params[0])
    return cm.distort(ideal, params) - xy


# ---------------------------------------------------------------------------
# planar objects: the plane homography
# ---------------------------------------------------------------------------
def plane_frame(xyz: np.ndarray):
    """Origin (3,) and axes E (3,3; columns e1, e2 in the plane, e3 normal) of a point set."""
    o = xyz.mean(axis=0)
    _, _, Vt = np.linalg.svd(xyz - o)
    E = Vt.T.copy()
    if np.linalg.det(E) < 0:
        E[:, 2] *= -1
    return o, E


def homography(pq: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """H (3,3) with ``xy ~ H (p, q, 1)`` from >= 4 points (normalised DLT)."""
    T, S = normalisation_2d(xy), normalisation_2d(pq)
    a, b = _apply(S, pq), _apply(T, xy)
    n = len(a)
    ah = np.column_stack([a, np.ones(n)])
    z = np.zeros((n, 3))
    A = np.empty((2 * n, 9))
    A[0::2] = np.hstack([ah, z, -b[:, :1] * ah])
    A[1::2] = np.hstack([z, ah, -b[:, 1:2] * ah])
    _, sv, Vt = np.linalg.svd(A)
    if sv[-2] < 1e-10 * sv[0]:
        raise DLTError("the plane homography is degenerate (three of the points on a line?)")
    return np.linalg.inv(T) @ Vt[-1].reshape(3, 3) @ S


def focal_from_homography(H: np.ndarray) -> float:
    """c from one plane homography with the principal point at the origin of
    the image frame and no shear (Zhang's two constraints, least squares in
    1/c^2); nan when the plane is seen square-on (no tilt, c undetermined)."""
    h1, h2 = H[:, 0], H[:, 1]
    A = np.array([h1[0] * h2[0] + h1[1] * h2[1], h1[0] ** 2 + h1[1] ** 2 - h2[0] ** 2 - h2[1] ** 2])
    B = np.array([h1[2] * h2[2], h1[2] ** 2 - h2[2] ** 2])
    if not (A @ A > 0):
        return float("nan")
    w = -(A @ B) / (A @ A)
    if not w > 0:
        return float("nan")
    # the tilt terms relative to lambda^2 = |K^-1 h1|^2 are about sin^2(tilt): refuse
    # below about 4 degrees, where c is not determined by one photo
    lam2 = w * (h1[0] ** 2 + h1[1] ** 2) + h1[2] ** 2
    if np.linalg.norm(B) / lam2 < 5e-3:
        return float("nan")
    return float(1.0 / math.sqrt(w))


def pose_from_homography(H, c, x0=0.0, y0=0.0, origin=np.zeros(3), E=np.eye(3)):
    """(R, X0) of a camera of known interior from the homography of a plane
    with ``X = origin + E[:, 0] p + E[:, 1] q``; points in front (w < 0)."""
    Kinv = np.linalg.inv(interior_matrix(c, x0, y0))
    B = Kinv @ H
    lam = 1.0 / np.linalg.norm(B[:, 0])
    if B[2, 2] * lam > 0:  # t = R (origin - X0) must have w < 0
        lam = -lam
    B = B * lam
    r1 = B[:, 0]
    r2 = B[:, 1] / np.linalg.norm(B[:, 1])
    t = B[:, 2] * 2.0 / (1.0 + np.linalg.norm(B[:, 1]) / np.linalg.norm(B[:, 0]))
    Rp = np.column_stack([r1, r2, np.cross(r1, r2)])
    U_, _, Vt = np.linalg.svd(Rp)
    Rp = U_ @ Vt  # nearest rotation: columns R e1, R e2, R e3
    R = Rp @ E.T
    X0 = origin - R.T @ t
    return R, X0


def orient_planar(xyz, xy_mm, *, interior=None, c_guess=None, photo=None) -> dict:
    """Orientation from a planar object (>= 4 points) by the plane homography.

    interior: (c, x0, y0) known; else c is found from the tilt of the plane
    (principal point at the image centre) or taken from ``c_guess``."""
    xyz = np.asarray(xyz, float)
    xy = np.asarray(xy_mm, float)
    check_points(xyz, xy, 4, photo, allow_planar=True, what="the plane homography")
    if flatness(xyz) > WEAK_FLATNESS:
        raise DLTError(f"{_who(photo)}the control points are not on one plane")
    o, E = plane_frame(xyz)
    pq = (xyz - o) @ E[:, :2]
    H = homography(pq, xy)
    warnings = []
    if interior is not None:
        c, x0, y0 = (float(v) for v in interior[:3])
        how = "known interior"
    else:
        x0 = y0 = 0.0
        c = focal_from_homography(H)
        how = "c from the tilt of the plane, principal point at the image centre"
        if not np.isfinite(c):
            if c_guess is None:
                raise DLTError(f"{_who(photo)}the control plane is seen square-on: c cannot be found "
                               "from one photo of a plane; give the interior orientation or a guess of c")
            c = float(c_guess)
            how = "c guessed, principal point at the image centre"
            warnings.append("plane seen square-on: c not determined, the guess was used")
    R, X0 = pose_from_homography(H, c, x0, y0, o, E)
    params = np.zeros(len(PARAM_NAMES))
    params[:3] = c, x0, y0
    res = _image_residuals(R, X0, params, xyz, xy)
    return {"R": R, "X0": X0, "c": c, "x0": x0, "y0": y0, "H": H, "params": params,
            "residuals_mm": res, "rms_mm": float(np.sqrt(np.mean(res ** 2))),
            "method": f"plane homography ({how})", "warnings": warnings}


# ---------------------------------------------------------------------------
# object points by intersection from the projection matrices of several photos
# ---------------------------------------------------------------------------
def intersect(P, photo, point, xy_mm, n_points=None, iterations=5, min_angle_deg=0.5):
    """Object points from their marks on photos of known P (Bopp & Krauss eq. 20).

    P: (m, 3, 4) projection matrices (image mm, object units); photo, point
    (k,) indices of each mark into P and into the points; xy_mm (k, 2).
    The linear (3,3) systems give the start, Gauss-Newton on the
    linear-fractional equations the least-squares point.  Returns
    ``(xyz (n, 3), ok (n,) bool, rays (n,) int)``; a point with fewer than two
    rays, or rays closer than ``min_angle_deg`` to parallel, is nan and not ok.
    """
    P = np.asarray(P, float)
    photo = np.asarray(photo, int)
    point = np.asarray(point, int)
    xy = np.asarray(xy_mm, float)
    n = int(point.max()) + 1 if n_points is None else int(n_points)
    # marks on photos without a (finite) P are not used
    known = np.all(np.isfinite(P.reshape(len(P), -1)), axis=1)
    use = known[photo] & np.all(np.isfinite(xy), axis=1)
    photo, point, xy = photo[use], point[use], xy[use]
    P = np.where(known[:, None, None], P, np.eye(3, 4))
    # rescale each P so the denominator is a depth, and move the origin near the cameras
    P = P / np.linalg.norm(P[:, 2, :3], axis=1)[:, None, None]
    centres = np.array([-np.linalg.solve(Pi[:, :3], Pi[:, 3]) for Pi in P[known]])
    ref = centres.mean(axis=0) if len(centres) else np.zeros(3)
    P = P.copy()
    P[:, :, 3] = P[:, :, 3] + P[:, :, :3] @ ref
    Pm = P[photo]  # (k, 3, 4)
    rays = np.bincount(point, minlength=n)
    # linear start
    a1 = xy[:, 0:1] * Pm[:, 2] - Pm[:, 0]
    a2 = xy[:, 1:2] * Pm[:, 2] - Pm[:, 1]
    N = np.zeros((n, 3, 3))
    g = np.zeros((n, 3))
    for a in (a1, a2):
        np.add.at(N, point, a[:, :3, None] * a[:, None, :3])
        np.add.at(g, point, -a[:, :3] * a[:, 3:4])
    ok = rays >= 2
    # ray directions for the intersection angle
    M = Pm[:, :, :3]
    dirs = np.linalg.solve(M, np.column_stack([xy, np.ones(len(xy))])[..., None])[..., 0]
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    S = np.zeros((n, 3, 3))
    np.add.at(S, point, dirs[:, :, None] * dirs[:, None, :])
    ev = np.linalg.eigvalsh(S)  # spread of ray directions
    with np.errstate(invalid="ignore", divide="ignore"):
        spread = ev[:, 1] / np.maximum(rays, 1)
    ok &= spread > (math.sin(math.radians(min_angle_deg)) / 2) ** 2
    X = np.full((n, 3), np.nan)
    if ok.any():
        X[ok] = np.linalg.solve(N[ok], g[ok][..., None])[..., 0]
    for _ in range(iterations):
        Xm = X[point]
        h = np.einsum("kij,kj->ki", Pm[:, :, :3], Xm) + Pm[:, :, 3]
        pr = h[:, :2] / h[:, 2:3]
        r = pr - xy
        Jx = (Pm[:, 0, :3] - pr[:, 0:1] * Pm[:, 2, :3]) / h[:, 2:3]
        Jy = (Pm[:, 1, :3] - pr[:, 1:2] * Pm[:, 2, :3]) / h[:, 2:3]
        N[:] = 0
        g[:] = 0
        for Jr, rr in ((Jx, r[:, 0]), (Jy, r[:, 1])):
            np.add.at(N, point, Jr[:, :, None] * Jr[:, None, :])
            np.add.at(g, point, -Jr * rr[:, None])
        good = ok & np.all(np.isfinite(g), axis=1)
        dX = np.zeros((n, 3))
        dX[good] = np.linalg.solve(N[good], g[good][..., None])[..., 0]
        X = X + dX
        if np.nanmax(np.abs(dX[good]), initial=0.0) < 1e-12 * max(1.0, np.nanmax(np.abs(X[good]), initial=1.0)):
            break
    X = X + ref
    X[~ok] = np.nan
    return X, ok, rays


# ---------------------------------------------------------------------------
# the conveniences the approximation and the user interfaces call
# ---------------------------------------------------------------------------
_KIND_TEXT = {"none": "11 parameters, no constraints", "skew": "10 parameters, 1 constraint",
              "calibration": "2 constraints", "interior": "5 constraints, known interior"}


def orient_photo(xyz, xy_mm, *, interior=None, distortion=False, photo=None, constraints="calibration",
                 c_guess=None, robust=False) -> dict:
    """Orient (and, without ``interior``, calibrate) one photo from control points.

    xyz (n, 3) object coordinates of control points seen on the photo;
    xy_mm (n, 2) their measured image coordinates (image frame, mm).
    interior: None (estimate c, x0, y0), (c, x0, y0) known, or a full (10,)
        parameter vector in PARAM_NAMES order (known interior orientation and
        distortion: the marks are corrected first).
    distortion: False, True (Okamoto with k1 k2 k3 p1 p2) or a tuple of those
        names; ignored when ``interior`` is a full parameter vector.
    constraints: with interior None, "calibration" (Bopp & Krauss, 2
        constraints: the 9-parameter camera of the bundle), "skew" (the
        10-parameter camera, b1 free) or "none" (the 11-parameter DLT, b1 b2 free).
    photo: the photo's id, named in error messages.
    c_guess: for a planar object seen square-on, the c to use.
    robust: screen wrong marks (a wrong id, a swapped mark) by data snooping:
        the worst point beyond 4 robust standard deviations (from the median
        residual) is dropped and the photo oriented again, while enough remain;
        the dropped rows are listed under ``outliers``.

    A planar object (flatness < 1e-3) is oriented from the plane homography
    (c from its tilt when the interior is unknown, principal point at the image
    centre).  Raises DLTError / CoplanarError with the photo named.

    Returns a dict: R, X0, c, x0, y0, params (10,) in PARAM_NAMES order (the
    estimated terms filled in, the rest 0 or as given), rms_mm, residuals_mm
    (n, 2: computed - measured, through solver.camera), method (text),
    n_points, flatness, warnings (list), outliers (row indices), P (3, 4) and,
    where applicable, iterations and converged.
    """
    if robust:
        return _orient_robust(xyz, xy_mm, interior=interior, distortion=distortion, photo=photo,
                              constraints=constraints, c_guess=c_guess)
    xyz = np.asarray(xyz, float)
    xy = np.asarray(xy_mm, float)
    known = None
    full = None
    if interior is not None:
        iv = np.asarray(interior, float).ravel()
        if iv.size == len(PARAM_NAMES):
            full = iv.copy()
            known = tuple(iv[:3])
        elif iv.size == 3:
            known = tuple(iv)
        else:
            raise ValueError("interior must be (c, x0, y0) or a (10,) parameter vector")
        if not (np.all(np.isfinite(iv)) and known[0] > 0):
            raise DLTError(f"{_who(photo)}the given interior orientation is not valid: {iv.tolist()}")
    names = DISTORTION_NAMES if distortion is True else tuple(distortion or ())
    if full is not None:
        names = ()
    need = max(6, -(-(11 + len(names)) // 2))
    check_points(xyz, xy, 4, photo, allow_planar=True, what="an orientation from a plane")
    f = flatness(xyz)
    warnings = []
    if f < PLANAR_FLATNESS:
        xw = xy
        if full is not None:
            xw = cm.undistort(xy, full) + full[1:3]
        out = orient_planar(xyz, xw, interior=known, c_guess=c_guess, photo=photo)
        if full is not None:
            out["params"] = full
            out["residuals_mm"] = _image_residuals(out["R"], out["X0"], full, xyz, xy)
            out["rms_mm"] = float(np.sqrt(np.mean(out["residuals_mm"] ** 2)))
        if names:
            out["warnings"].append("distortion is not estimated from one photo of a plane")
        out.update(n_points=len(xyz), flatness=f, outliers=[], P=compose(out["R"], out["X0"], out["c"], out["x0"], out["y0"]))
        _check_front(out, xyz, photo)
        return out
    check_points(xyz, xy, need, photo,
                 what=f"the DLT with distortion {' '.join(names)}" if names else "the DLT")
    if f < WEAK_FLATNESS:
        warnings.append(f"control nearly planar (flatness {f:.1e}): the DLT is weakly determined")
    kind = "interior" if known is not None else constraints
    if kind not in _KIND_TEXT:
        raise ValueError(f"unknown constraints {constraints!r}")
    params = np.zeros(len(PARAM_NAMES))
    if full is not None:
        params = full.copy()
    elif known is not None:
        params[:3] = known
    if names:
        ok = okamoto_dlt(xyz, xy, names, photo=photo)
        params = ok["params"].copy()
        if not ok["converged"]:
            warnings.append("Okamoto's iteration did not converge")
        method = f"dlt (Okamoto, {' '.join(names)}"
        if kind == "none":
            out = ok
            method += ")"
        else:
            # correct the marks with the distortion found, then the exact DLT; repeat with its x0, y0
            params[PARAM_INDEX["b1"]] = params[PARAM_INDEX["b2"]] = 0.0
            if known is not None:
                params[:3] = known
            start = ok["P"]
            for _ in range(8):
                xw = cm.undistort(xy, params) + params[1:3]
                out = exact_dlt(xyz, xw, kind=kind, interior=known, photo=photo, start=start)
                moved = abs(out["x0"] - params[1]) + abs(out["y0"] - params[2])
                params[:3] = out["c"], out["x0"], out["y0"]
                if kind == "skew":
                    params[PARAM_INDEX["b1"]] = out["b1"]
                start = out["P"]
                if moved < 1e-12:
                    break
            method += f"; Bopp & Krauss, {_KIND_TEXT[kind]})"
    else:
        xw = xy if full is None else cm.undistort(xy, full) + full[1:3]
        out = exact_dlt(xyz, xw, kind=kind, interior=known, photo=photo)
        if known is None:
            params[:3] = out["c"], out["x0"], out["y0"]
            if kind in ("none", "skew"):
                params[PARAM_INDEX["b1"]] = out["b1"]
            if kind == "none":
                params[PARAM_INDEX["b2"]] = out["b2"]
        method = f"dlt (Bopp & Krauss, {_KIND_TEXT[kind]})"
    if "converged" in out and not out["converged"]:
        warnings.append("the exact DLT did not converge")
    res = _image_residuals(out["R"], out["X0"], params, xyz, xy)
    result = {"R": out["R"], "X0": out["X0"], "c": float(params[0]), "x0": float(params[1]),
              "y0": float(params[2]), "params": params, "rms_mm": float(np.sqrt(np.mean(res ** 2))),
              "residuals_mm": res, "method": method, "n_points": len(xyz), "flatness": f,
              "warnings": warnings, "outliers": [], "P": out["P"], "iterations": out.get("iterations"),
              "converged": out.get("converged")}
    _check_front(result, xyz, photo)
    return result


def _orient_robust(xyz, xy_mm, **kw) -> dict:
    xyz = np.asarray(xyz, float)
    xy = np.asarray(xy_mm, float)
    keep = np.ones(len(xyz), bool)
    out = orient_photo(xyz, xy, **kw)
    planar = out["method"].startswith("plane")
    names = DISTORTION_NAMES if kw.get("distortion") is True else tuple(kw.get("distortion") or ())
    need = 4 if planar else max(6, -(-(11 + len(names)) // 2))
    while keep.sum() > need + 1:
        e = np.linalg.norm(out["residuals_mm"], axis=1)
        sigma = max(np.median(e) / 1.1774, 1e-9)  # median of a 2-D normal radius is 1.1774 sigma
        worst = int(np.argmax(e))
        if e[worst] <= 4.0 * sigma:
            break
        idx = np.flatnonzero(keep)
        keep[idx[worst]] = False
        out = orient_photo(xyz[keep], xy[keep], **kw)
    full = out["params"]
    res = _image_residuals(out["R"], out["X0"], full, xyz, xy)
    out.update(residuals_mm=res, outliers=np.flatnonzero(~keep).tolist(), n_points=int(keep.sum()),
               rms_mm=float(np.sqrt(np.mean(res[keep] ** 2))))
    if not keep.all():
        out["warnings"] = out["warnings"] + [f"{int((~keep).sum())} control mark(s) screened out as wrong"]
    return out


def _check_front(out, xyz, photo):
    front = in_front(out["R"], out["X0"], xyz)
    if not front.all():
        if not front.any():
            raise DLTError(f"{_who(photo)}all control points come out behind the camera: the image is "
                           "mirrored (is the image y axis up?) or the object frame is left-handed")
        out["warnings"].append(f"{int((~front).sum())} control point(s) behind the camera")


def calibrate_single_photo(project, photo_index: int, *, distortion=None, constraints="calibration") -> dict:
    """Single-photo calibration (and orientation) from the control points marked on one photo.

    Uses the full control points (X, Y, Z all given) marked on the photo.
    distortion: None = the terms among k1 k2 k3 p1 p2 that the photo's camera
    estimates (dropped, with a warning, when there are too few points for
    them); or False / True / a tuple as in :func:`orient_photo`.
    Returns orient_photo's dict plus photo, camera (ids), points (ids used),
    residuals_px (n, 2; computed - measured, pixel frame).
    """
    P = project
    ph = P.photos[photo_index]
    cam = P.cameras[ph.camera]
    full = np.all(np.isfinite(P.control.xyz), axis=1)
    ctrl_xyz = {int(j): P.control.xyz[q] for q, j in enumerate(P.control.point) if full[q]}
    sel = np.flatnonzero((P.marks.photo == photo_index) & np.isin(P.marks.point, list(ctrl_xyz)))
    if len(sel) == 0:
        raise DLTError(f"photo {ph.id!r}: no control points (with X, Y and Z) are marked on it")
    pts = P.marks.point[sel]
    xyz = np.array([ctrl_xyz[int(j)] for j in pts])
    xy = cm.pixel_to_image(P.marks.xy_px[sel], cam)
    warnings = []
    if distortion is None:
        names = tuple(nm for nm in DISTORTION_NAMES if nm in cam.estimate)
        while names and len(sel) < max(6, -(-(11 + len(names)) // 2)) + 1:
            warnings.append(f"too few control points to estimate {names[-1]}; not estimated")
            names = names[:-1]
        distortion = names
    out = orient_photo(xyz, xy, distortion=distortion, photo=ph.id, constraints=constraints,
                       c_guess=cam.c)
    px = cm.image_to_pixel(xy + out["residuals_mm"], cam)
    out["residuals_px"] = px - P.marks.xy_px[sel]
    out["warnings"] = warnings + out["warnings"]
    out.update(photo=ph.id, camera=cam.id, points=[P.point_ids[int(j)] for j in pts])
    return out
