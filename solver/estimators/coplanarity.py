"""Relative orientation of a photo pair by the linear coplanarity condition
(Hattori & Myint 1995), made robust where the paper stops.

The model of a pair (the paper's equation 1)
--------------------------------------------
Image vectors ``x1 = (x1, y1, -c)``, ``x2 = (x2, y2, -c)`` (ideal coordinates
relative to the principal point) are turned into the model frame by the
rotation matrices ``M`` (photo 1) and ``N`` (photo 2); photo 1 is at the
origin, photo 2 at ``(B, 0, 0)``, ``B = +-1``.  With ``Xp1 = M x1`` and
``Xp2 = N x2`` the coplanarity condition of the base and the two rays is

    Yp1 Zp2 - Zp1 Yp2 = 0                                           (2)

which is bilinear in the image vectors: ``x1^T A x2 = 0`` with the 3 x 3
matrix ``A = m2 n3^T - m3 n2^T`` (``m2, m3, n2, n3``: the 2nd and 3rd rows of
M and N as column vectors).  The paper's vector ``a = (p1 p2 p3 q1 q2 q3 r1
r2 r3)`` is A read row by row; because A has singular values (1, 1, 0),
``a^T a = 2``.  Each pair of marks gives one row ``kron(x1, x2)`` of the
design matrix X, and ``X a = v`` is solved by minimising ``v^T v`` under
``a^T a = 2``: a is an eigenvector of ``X^T X`` and its eigenvalue is
``u = v^T v / 2`` (equation 7).

Here the image vectors are reduced by c, ``(x/c, y/c, -1)``, which keeps the
design matrix well conditioned and the eigenvalue threshold independent of
the camera: a y-parallax Dy (mm) contributes about ``(Dy/c)^2`` to ``v^T v``,
so the threshold of the paper, ``Th_u = n Th_Dy^2 / (2 c^2)``, becomes
``n (Th_Dy/c)^2 / 2`` in these units.

Rotation matrices from a (the unique decomposition)
---------------------------------------------------
The paper fixes ``M = Ry(phi1) Rz(kappa1)`` (so ``m23 = 0``) and
``N = Rx(omega2) Ry(phi2) Rz(kappa2)``.  Then the third row of A is
``r = -m33 n2`` (equation 9), so ``m33 = |r|`` (a diapositive: ``m33 > 0``,
equation 10), ``n2 = -r / m33`` (11) and ``m31 = -p.n2``, ``m32 = -q.n2``
(12).  What is left, ``A + m3 n2^T = m2 n3^T``, is of rank one; its
factorisation gives ``m2`` and ``n3`` up to a common sign (the paper's four
candidates of kappa1 and the test with equation 13 come to the same thing, but
the factorisation by SVD is stable for every kappa1).  Together with the sign
of the eigenvector this gives the four solutions of the paper's Figure 2;
the sign of the base B and the solution with the points in front of both
photos are found by intersecting the rays.

Where the paper stops
---------------------
* Near-planar objects (a calibration sheet, a facade, flat terrain) and pairs
  with almost no base make X^T X nearly rank-deficient: two or three
  eigenvalues are near zero and any vector of their span satisfies the
  condition.  The span is searched for vectors that are true essential
  matrices (singular values 1, 1, 0); each is a candidate.
* Pairs taken from (almost) one spot are recognised: a pure rotation maps the
  rays of one photo onto the other.  They are not used as models.
* Every candidate is refined by the strict (non-linear) relative orientation
  (solver.relative) and judged by its robust residual; the best one wins, and
  candidates of nearly equal residual are returned too (the two-fold
  ambiguity of a planar scene), so that a third photo can decide.
* Marks clicked on the wrong spot bend the linear solution, which sees every
  point: when the best solution leaves more than a tenth of the points out,
  starts fitted to samples of ten points (random sample consensus, the two
  smallest eigenvectors of each) are refined too, and the one most points
  agree with wins.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..geometry import rotation

#: an eigenvector whose essential residual (of a^T a = 2) is below this is taken as it is
ESSENTIAL_TOL = 0.03
#: the model base for B = +1
BASE = np.array([1.0, 0.0, 0.0])
#: a pair whose best solution leaves more than this share of its points out (marks clicked on
#: the wrong spot bend the linear solution, which sees every point) is tried again from starts
#: fitted to samples of its points (random sample consensus), from at least twice SAMPLE_SIZE points
SAMPLE_BELOW_SHARE = 0.9
#: points of a sample; samples at most, and the confidence that one was free of wrong marks
SAMPLE_SIZE = 10
SAMPLE_TRIALS = 320
SAMPLE_CONFIDENCE = 0.999
#: samples solved and judged together
SAMPLE_BATCH = 32
#: distinct starts (the most points agreeing) refined by the strict relative orientation
SAMPLE_STARTS = 3


# -- image vectors ------------------------------------------------------------
def reduced_vectors(ideal_mm: np.ndarray, c: float) -> np.ndarray:
    """Ideal image coordinates (mm, relative to the principal point) -> image
    vectors reduced by c, ``(x/c, y/c, -1)``: the direction of the ray in the
    camera frame (camera looks along -z)."""
    ideal_mm = np.asarray(ideal_mm, float)
    return np.column_stack([ideal_mm[:, 0] / c, ideal_mm[:, 1] / c, -np.ones(len(ideal_mm))])


# -- the linear solution --------------------------------------------------------
def design_matrix(d1: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """Rows ``kron(x1, x2)`` of the coplanarity condition (3) for the reduced
    image vectors of n common points: shape (n, 9), columns p1 p2 p3 q1 q2 q3 r1 r2 r3."""
    return (d1[:, :, None] * d2[:, None, :]).reshape(len(d1), 9)


def eigen_solutions(d1, d2):
    """Eigenvalues u (ascending) and eigenvectors a (columns, ``a^T a = 2``) of
    X^T X (equation 7)."""
    X = design_matrix(d1, d2)
    u, V = np.linalg.eigh(X.T @ X)
    return u, V * np.sqrt(2.0)


def parallax_threshold(n: int, th_dy_mm: float, c: float) -> float:
    """The eigenvalue threshold Th_u from the y-parallax threshold Th_Dy (mm),
    for image vectors reduced by c."""
    return 0.5 * n * (th_dy_mm / c) ** 2


def essential_residual(a: np.ndarray) -> np.ndarray:
    """How far matrices ``A`` (..., 9) are from an essential matrix with
    ``a^T a = 2``: the cubic condition ``2 A A^T A - tr(A A^T) A = 0``, scaled
    to the same norm; shape (..., 9)."""
    A = np.asarray(a, float).reshape(-1, 3, 3)
    AAt = A @ np.swapaxes(A, -1, -2)
    tr = np.trace(AAt, axis1=-2, axis2=-1)[:, None, None]
    return (2 * AAt @ A - tr * A).reshape(np.shape(a))


def null_space_search(V: np.ndarray, k: int, n_start: int = 400, n_refine: int = 4) -> list:
    """Search the span of the k eigenvectors (columns of V, each with a^T a = 2)
    of the smallest eigenvalues for vectors that are essential matrices.

    Returns the distinct local minima of the essential residual as vectors a
    (``a^T a = 2``), best first."""
    B = V[:, :k] / np.sqrt(2.0)  # orthonormal basis of the near-null space
    # directions on the (k-1)-sphere (one hemisphere: a and -a are equivalent)
    g = np.random.default_rng(12345)
    alpha = g.normal(size=(n_start, k))
    alpha /= np.linalg.norm(alpha, axis=1, keepdims=True)
    a = np.sqrt(2.0) * alpha @ B.T
    cost = np.sum(essential_residual(a) ** 2, axis=1)
    order = np.argsort(cost)
    found = []

    al_all = _minimise_essential(B, alpha[order[:n_refine]])
    for al in al_all:
        av = np.sqrt(2.0) * B @ al
        if np.sum(essential_residual(av) ** 2) > 1e-6:
            continue
        if any(abs(float(av @ f)) > 1.98 for f in found):
            continue
        found.append(av)
    return found


def _minimise_essential(B, alpha, iterations: int = 100, h: float = 1e-8):
    """Levenberg-Marquardt, all starts at once: the unit vectors alpha (s, k)
    that locally minimise the essential residual of ``sqrt(2) B alpha``
    (forward-difference Jacobian).  Returns the unit vectors (s, k)."""
    s, k = alpha.shape
    al = alpha / np.linalg.norm(alpha, axis=1, keepdims=True)

    def res(a):  # (..., k) -> (..., 9)
        a = a / np.linalg.norm(a, axis=-1, keepdims=True)
        return essential_residual((np.sqrt(2.0) * a @ B.T).reshape(-1, 9)).reshape(a.shape[:-1] + (9,))

    r = res(al)
    cost = np.sum(r * r, 1)
    lam = np.full(s, 1e-3)
    live = np.ones(s, bool)
    eye = np.eye(k)
    for _ in range(iterations):
        if not live.any():
            break
        ix = np.flatnonzero(live)
        pert = al[ix, None, :] + h * eye[None]  # (s', k, k)
        J = (res(pert) - r[ix, None, :]).transpose(0, 2, 1) / h  # (s', 9, k)
        H = np.swapaxes(J, 1, 2) @ J
        g = np.einsum("sji,sj->si", J, r[ix])
        dH = np.einsum("sii->si", H)
        step = -np.linalg.solve(H + (lam[ix, None] * (dH + 1e-12))[:, :, None] * eye, g[:, :, None])[:, :, 0]
        new = al[ix] + step
        new /= np.linalg.norm(new, axis=1, keepdims=True)
        rn = res(new)
        cn = np.sum(rn * rn, 1)
        better = cn < cost[ix]
        acc = ix[better]
        small = np.linalg.norm(step, axis=1) < 1e-12
        al[acc], r[acc] = new[better], rn[better]
        done = better & ((cost[ix] - cn) <= 1e-12 * np.maximum(cost[ix], 1e-300)) | small | (cn < 1e-26)
        cost[acc] = cn[better]
        lam[ix] = np.where(better, np.maximum(lam[ix] / 3, 1e-12), lam[ix] * 4)
        live[ix[done | (lam[ix] > 1e12)]] = False
    return al


# -- rotation matrices from a -----------------------------------------------------
def rotations_from_a(a: np.ndarray) -> list:
    """The candidate pairs (M, N) of rotation matrices (image -> model) that
    reproduce a (up to its sign), by the unique decomposition of the paper
    (equations 9-12) and the rank-one factorisation for m2 and n3.

    Returns up to four (M, N) pairs (both signs of a, both signs of m2, n3)."""
    M, N, _ = decompositions(np.asarray(a, float)[None])
    return list(zip(M, N))


def decompositions(a: np.ndarray):
    """rotations_from_a for many coplanarity vectors a (k, 9) at once:
    (M (K, 3, 3), N (K, 3, 3), the index into a of each), in the order of
    a, then the sign of a, then the signs of m2 and n3."""
    A = (np.asarray(a, float).reshape(-1, 1, 3, 3) * np.array([1.0, -1.0])[None, :, None, None]).reshape(-1, 3, 3)
    src = np.repeat(np.arange(len(a)), 2)
    p, q, r = A[:, 0], A[:, 1], A[:, 2]
    m33 = np.linalg.norm(r, axis=1)
    ok = m33 >= 1e-6  # else photo 1 looks along the base: the form M = Ry Rz is singular
    A, src, p, q, r, m33 = A[ok], src[ok], p[ok], q[ok], r[ok], m33[ok]
    n2 = -r / m33[:, None]  # (11)
    m3 = np.stack([-np.sum(p * n2, 1), -np.sum(q * n2, 1), m33], 1)  # (12-1), (12-2)
    m3 /= np.linalg.norm(m3, axis=1, keepdims=True)
    # A + m3 n2^T = m2 n3^T (rank one); m2 = (-sin k1, cos k1, 0) is orthogonal to m3
    U, _, Vt = np.linalg.svd(A + m3[:, :, None] * n2[:, None, :])
    s2 = np.array([1.0, -1.0])[None, :, None]
    m2 = (s2 * U[:, None, :, 0]).reshape(-1, 3)
    n3 = (s2 * Vt[:, None, 0, :]).reshape(-1, 3)
    m3, n2, src = np.repeat(m3, 2, 0), np.repeat(n2, 2, 0), np.repeat(src, 2)
    m2 = m2 - np.sum(m2 * m3, 1, keepdims=True) * m3
    n3 = n3 - np.sum(n3 * n2, 1, keepdims=True) * n2
    l2, l3 = np.linalg.norm(m2, axis=1), np.linalg.norm(n3, axis=1)
    ok = (l2 >= 1e-9) & (l3 >= 1e-9)
    m2, n3, m3, n2, src = m2[ok] / l2[ok, None], n3[ok] / l3[ok, None], m3[ok], n2[ok], src[ok]
    M = rotation.orthonormalise(np.stack([np.cross(m2, m3), m2, m3], 1))
    N = rotation.orthonormalise(np.stack([np.cross(n2, n3), n2, n3], 1))
    # the unique decomposition: M = Ry(phi1) Rz(kappa1) exactly (rows as in decompose_m)
    phi1 = np.arctan2(-M[:, 0, 2], M[:, 2, 2])
    kappa1 = np.arctan2(-M[:, 1, 0], M[:, 1, 1])
    c1, s1, ck, sk = np.cos(phi1), np.sin(phi1), np.cos(kappa1), np.sin(kappa1)
    zero = np.zeros_like(c1)
    M = np.stack([np.stack([c1 * ck, c1 * sk, -s1], 1), np.stack([-sk, ck, zero], 1),
                  np.stack([s1 * ck, s1 * sk, c1], 1)], 1)
    return M, N, src


def decompose_m(M: np.ndarray):
    """phi1, kappa1 of ``M = Ry(phi1) Rz(kappa1)`` (rows (c1 ck, c1 sk, -s1),
    (-sk, ck, 0), (s1 ck, s1 sk, c1)); the rotation about the base is left out."""
    phi1 = np.arctan2(-M[0, 2], M[2, 2])
    kappa1 = np.arctan2(-M[1, 0], M[1, 1])
    return float(phi1), float(kappa1)


def decompose_n(N: np.ndarray):
    """omega2, phi2, kappa2 of ``N = Rx(omega2) Ry(phi2) Rz(kappa2)``
    (equations 14-17): ``n13 = -sin phi2``, ``(n23, n33) = cos phi2 (sin omega2, cos omega2)``,
    ``(n11, n12) = cos phi2 (cos kappa2, sin kappa2)``."""
    cphi = np.hypot(N[1, 2], N[2, 2])
    phi2 = np.arctan2(-N[0, 2], cphi)
    omega2 = np.arctan2(N[1, 2], N[2, 2])
    kappa2 = np.arctan2(N[0, 1], N[0, 0])
    return float(omega2), float(phi2), float(kappa2)


def to_paper_form(M, N):
    """Turn the model about the base (its X axis) so that ``m23 = 0`` and
    ``m33 > 0``: the form ``M = Ry(phi1) Rz(kappa1)`` of the paper."""
    th = np.arctan2(-M[1, 2], M[2, 2])
    Rx = rotation.rx(-th)  # frame rotation by -th = active rotation by th about X
    M2, N2 = Rx @ M, Rx @ N
    if abs(M2[1, 2]) > 1e-9 or M2[2, 2] < 0:
        Rx = rotation.rx(th)
        M2, N2 = Rx @ M, Rx @ N
    return M2, N2


def pair_from_angles(phi1, kappa1, omega2, phi2, kappa2):
    """(M, N) from the five angles of relative orientation."""
    return (rotation.ry(phi1) @ rotation.rz(kappa1),
            rotation.rx(omega2) @ rotation.ry(phi2) @ rotation.rz(kappa2))


# -- geometry of a candidate ---------------------------------------------------------
def _depths(r1, r2, b):
    """The depths (l1, l2) minimising |l1 r1 - l2 r2 - b|^2 for rays r1, r2 (..., 3)
    (any leading axes: points, or candidates and points) and the cosine of their
    angle: per point the 2x2 normal equations, solved in closed form."""
    a11 = np.sum(r1 * r1, -1)
    a22 = np.sum(r2 * r2, -1)
    a12 = -np.sum(r1 * r2, -1)
    b1 = r1 @ b
    b2 = -(r2 @ b)
    det = a11 * a22 - a12 * a12
    with np.errstate(divide="ignore", invalid="ignore"):
        l1 = (a22 * b1 - a12 * b2) / det
        l2 = (a11 * b2 - a12 * b1) / det
        cosang = -a12 / np.sqrt(a11 * a22)
    return l1, l2, cosang


def ray_depths(M, N, B, d1, d2):
    """Intersect the rays of a pair in the model: returns (l1, l2, angle) with
    the model points ``l1 M d1 = B + l2 N d2`` (least squares), the depths l1,
    l2 (positive: in front of the photo) and the angle of intersection (rad)."""
    l1, l2, cosang = _depths(d1 @ M.T, d2 @ N.T, np.asarray(B, float))
    return l1, l2, np.arccos(np.clip(cosang, -1, 1))


def model_points(M, N, B, d1, d2):
    """Model coordinates of the points of a pair: midpoints of the two rays."""
    l1, l2, _ = ray_depths(M, N, B, d1, d2)
    r1 = d1 @ M.T
    r2 = d2 @ N.T
    return 0.5 * (l1[:, None] * r1 + (np.asarray(B) + l2[:, None] * r2))


def choose_base_sign(M, N, d1, d2):
    """The sign of the base (and the share of points then in front of both
    photos): the paper puts B = +1 when the model points lie below the
    photos; intersecting the rays gives the same answer for any attitude."""
    l1, l2, _ = ray_depths(M, N, BASE, d1, d2)
    pos = np.mean((l1 > 0) & (l2 > 0))
    neg = np.mean((l1 < 0) & (l2 < 0))  # flipping B flips both depths
    return (1.0, float(pos)) if pos >= neg else (-1.0, float(neg))


def base_signs(Ms, Ns, d1, d2):
    """choose_base_sign for K candidates (Ms, Ns (K, 3, 3)) at once: the signs
    (K,) and the shares of points then in front of both photos (K,)."""
    l1, l2, _ = _depths(np.einsum("nj,kij->kni", d1, Ms), np.einsum("nj,kij->kni", d2, Ns), BASE)
    pos = np.mean((l1 > 0) & (l2 > 0), 1)
    neg = np.mean((l1 < 0) & (l2 < 0), 1)  # flipping B flips both depths
    return np.where(pos >= neg, 1.0, -1.0), np.maximum(pos, neg)


def sampson_residuals(M, N, B, d1, d2) -> np.ndarray:
    """Coplanarity residuals as image distances (units of the reduced
    coordinates, i.e. mm / c): the first-order (Sampson) distance of the two
    marks from satisfying ``x1^T E x2 = 0``."""
    E = M.T @ rotation.skew(np.asarray(B, float)) @ N  # x1^T E x2 = det[b, M x1, N x2]... up to sign
    e = np.einsum("ni,ij,nj->n", d1, E, d2)
    g1 = d2 @ E.T  # d/d(x1)
    g2 = d1 @ E  # d/d(x2)
    den = np.sqrt(g1[:, 0] ** 2 + g1[:, 1] ** 2 + g2[:, 0] ** 2 + g2[:, 1] ** 2)
    return e / np.maximum(den, 1e-15)


def rotation_only(d1, d2):
    """Best pure rotation between the rays of a pair (a pair from one spot):
    returns (Rrel, angles) with Rrel mapping photo-1 rays onto photo-2 rays
    and the angle (rad) left between each pair of rays."""
    u1 = d1 / np.linalg.norm(d1, axis=1, keepdims=True)
    u2 = d2 / np.linalg.norm(d2, axis=1, keepdims=True)
    H = u1.T @ u2
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))])
    Rrel = Vt.T @ D @ U.T
    cos = np.sum((u1 @ Rrel.T) * u2, 1)
    return Rrel, np.arccos(np.clip(cos, -1, 1))


# -- the whole linear relative orientation --------------------------------------------
@dataclass
class PairSolution:
    """One solution of the relative orientation of a pair (photo 1 -> photo 2)."""

    M: np.ndarray  # image -> model rotation of photo 1 (Ry Rz)
    N: np.ndarray  # image -> model rotation of photo 2
    B: np.ndarray  # model base vector (+-1, 0, 0)
    angles: tuple  # phi1, kappa1, omega2, phi2, kappa2 (rad)
    rms: float  # robust rms of the coplanarity residuals (reduced units)
    front: float  # share of points in front of both photos
    angle: float  # median angle of intersection (rad)
    eigenvalue: float = np.nan  # u of the eigenvector it came from (nan: from the null-space search)
    source: str = ""
    inliers: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))


@dataclass
class PairReport:
    solutions: list  # PairSolution, best first (several when ambiguous)
    eigenvalues: np.ndarray
    threshold: float
    near_planar: bool
    short_base: bool
    message: str = ""


def relative_orientation(d1: np.ndarray, d2: np.ndarray, *, th_dy: float = 0.01, max_candidates: int = 4,
                         strict: bool = True) -> PairReport:
    """Relative orientation of a pair from reduced image vectors (n, 3) of n
    common points (n >= 8).

    th_dy: the y-parallax threshold in reduced units (mm / c), generous by
        default (unknown distortion, wrong marks).
    Returns a PairReport whose ``solutions`` are refined by the strict
    relative orientation (when ``strict``), best first; empty when the pair
    gives no model (``message`` says why).
    """
    from .relative import sampson_many, strict_relative_orientation

    d1 = np.asarray(d1, float)
    d2 = np.asarray(d2, float)
    n = len(d1)
    if n < 8:
        return PairReport([], np.zeros(0), np.nan, False, False, f"only {n} common points (8 needed)")
    u, V = eigen_solutions(d1, d2)
    th = parallax_threshold(n, th_dy, 1.0)
    small = np.flatnonzero(u <= th)
    # the near-null space: eigenvalues small compared with the well-determined ones
    scale = max(u[-1], 1e-300)
    n_null = int(np.sum(u < 1e-4 * scale)) if u[0] < 1e-4 * scale else 1
    near_planar = max(len(small), n_null) >= 2 and n_null >= 2

    # short base: a pure rotation explains the rays as well as a model would
    Rrel, rot_res = rotation_only(d1, d2)
    rot_rms = float(np.sqrt(np.median(rot_res ** 2)))

    candidates = []  # (a, eigenvalue, source)
    for k in range(min(max(1, len(small)), max_candidates)):
        candidates.append((V[:, k], float(u[k]), f"eigenvector {k + 1}"))
    # the null space is searched when no small eigenvector is itself (nearly)
    # an essential matrix, or when more than one eigenvalue is tiny
    ess = min(float(np.linalg.norm(essential_residual(V[:, k]))) for k in range(min(2, len(small) or 1)))
    if ess > ESSENTIAL_TOL or u[1] < 1e-3 * u[3]:
        k = min(max(2, n_null, len(small)), 4)
        for a in null_space_search(V, k):
            candidates.append((a, np.nan, f"null-space search ({k} small eigenvalues)"))

    # every decomposition of every candidate, judged first by its linear residuals (all at once)
    Ms, Ns, which = decompositions(np.array([a for a, _, _ in candidates]))
    signs, fronts = base_signs(Ms, Ns, d1, d2)
    on = np.flatnonzero(fronts >= 0.5)
    lin = []
    if len(on):
        Bs = signs[on, None] * BASE
        Es = np.einsum("kji,kjl,klm->kim", Ms[on], rotation.skew(Bs), Ns[on])  # M^T [B]x N
        rms = np.sqrt(np.median(sampson_many(Es, d1, d2) ** 2, axis=1)) * 1.4826
        for k, o in enumerate(on):
            _, ev, src = candidates[which[o]]
            lin.append((float(rms[k]) / fronts[o], Ms[o], Ns[o], Bs[k], ev, src))
    lin.sort(key=lambda t: t[0])
    # the model turned by 180 degrees about its base is the same relative orientation
    # (the same E, the same residuals): refined once
    top = []
    for t in lin[:max_candidates]:
        if not any(_same_pose(t[1], t[2], t[3], u[1], u[2], u[3], tol=1e-9) for u in top):
            top.append(t)
    sols = []

    def add(M, N, B, ev, src):
        # a start that is already a refined solution (to 1e-2) would only converge to it again
        if strict and any(_same_pose(M, N, B, s_.M, s_.N, s_.B) for s_ in sols):
            return
        sol = _solution(M, N, B, d1, d2, th_dy, strict, ev, src)
        if sol is not None and not any(_same(sol, s_) for s_ in sols):
            sols.append(sol)

    for _, M, N, B, ev, src in top:
        add(M, N, B, ev, src)
    # best: most points in front, then the smallest residual
    sols.sort(key=lambda s: (-(s.front > 0.9), s.rms / max(s.front, 1e-3)))
    agreeing = int(np.count_nonzero(sols[0].inliers)) if sols else 0
    if strict and n >= 2 * SAMPLE_SIZE and agreeing < SAMPLE_BELOW_SHARE * n:
        # wrong marks may have bent the linear solution: starts from samples of the points; one
        # that more points agree with goes first (its wrong marks may lie behind the photos)
        for M, N, B in sampled_starts(d1, d2, th_dy):
            add(M, N, B, np.nan, f"sample consensus of {SAMPLE_SIZE} points")
        if sols:
            # the points agreeing at the precision of the best solution (three of its robust sigmas:
            # at the generous threshold a bent solution may count wrong marks near its epipolar lines)
            tight = 3.0 * min(s_.rms for s_ in sols)
            counts = [np.count_nonzero(_agreeing(s_, d1, d2, tight)) for s_ in sols]
            sols.insert(0, sols.pop(int(np.argmax(counts))))
    if not sols:
        return PairReport([], u, th, near_planar, False, "no decomposition of the coplanarity vector puts the "
                          "points in front of both photos")
    best = sols[0]
    kept = [best]
    for s in sols[1:]:
        if s.front > 0.9 and s.rms < 2.0 * best.rms + 1e-9 and not any(_same(s, k) for k in kept):
            kept.append(s)
    pts = model_points(best.M, best.N, best.B, d1[best.inliers], d2[best.inliers])
    pts = pts[np.all(np.isfinite(pts), axis=1)]  # identical rays (a photo listed twice) meet nowhere
    if len(pts) >= 4:
        sv = np.linalg.svd(pts - pts.mean(0), compute_uv=False)
        near_planar = bool(sv[2] < 0.05 * sv[0])
    short = bool(rot_rms < 3.0 * best.rms + 1e-6 or best.angle < np.radians(0.5))
    msg = ""
    if short:
        msg = (f"the photos were taken from (almost) one spot: a pure rotation fits the rays to "
               f"{rot_rms:.2g} (coplanarity {best.rms:.2g}), median intersection angle "
               f"{np.degrees(best.angle):.2f} deg")
    return PairReport(kept, u, th, near_planar, short, msg)


def _solution(M, N, B, d1, d2, th_dy: float, strict: bool, ev: float, src: str) -> Optional[PairSolution]:
    """The solution from the start (M, N, B): refined by the strict relative
    orientation (when ``strict``; None when that fails), judged by its robust
    residual, the points in front of both photos and those that agree (in front
    and within three robust sigmas or ``th_dy``)."""
    from .relative import strict_relative_orientation

    if strict:
        M, N, B, ok = strict_relative_orientation(M, N, B, d1, d2, th=th_dy)
        if not ok:
            return None
        M, N = to_paper_form(M, N)
        sign2, _ = choose_base_sign(M, N, d1, d2)
        B = sign2 * BASE
    res = sampson_residuals(M, N, B, d1, d2)
    rms = float(np.sqrt(np.median(res ** 2)) * 1.4826)
    l1, l2, ang = ray_depths(M, N, B, d1, d2)
    infront = (l1 > 0) & (l2 > 0)
    front = float(np.mean(infront))
    inl = infront & (np.abs(res) < max(3 * rms, th_dy))
    return PairSolution(M, N, B, decompose_m(M) + decompose_n(N), rms, front,
                        float(np.median(ang[infront])) if infront.any() else 0.0, ev, src, inl)


def _agreeing(sol: PairSolution, d1: np.ndarray, d2: np.ndarray, th: float) -> np.ndarray:
    """The points in front of both photos within ``th`` (reduced units) of the coplanarity of ``sol``."""
    l1, l2, _ = ray_depths(sol.M, sol.N, sol.B, d1, d2)
    return (l1 > 0) & (l2 > 0) & (np.abs(sampson_residuals(sol.M, sol.N, sol.B, d1, d2)) < th)


def sampled_starts(d1: np.ndarray, d2: np.ndarray, th: float, seed: int = 0) -> list:
    """Starts (M, N, B) of a pair's relative orientation by random sample
    consensus: the linear solution (the two smallest eigenvectors, for samples
    of a near-planar object) of SAMPLE_SIZE points drawn at a time, judged by the
    points of the pair in front of both photos within ``th`` (reduced units) of
    their coplanarity; samples are drawn (SAMPLE_BATCH at once, all solved and
    judged together) until one free of wrong marks was drawn with
    SAMPLE_CONFIDENCE (from the share agreeing so far), at most SAMPLE_TRIALS.
    Returns up to SAMPLE_STARTS distinct starts, most agreeing first
    (deterministic: ``seed``)."""
    from .relative import sampson_many

    n = len(d1)
    g = np.random.default_rng(seed)
    found = []  # (agreeing, M, N, B)
    trials, t = SAMPLE_TRIALS, 0
    while t < trials:
        b = min(SAMPLE_BATCH, trials - t)
        t += b
        sub = np.argsort(g.random((b, n)), axis=1)[:, :SAMPLE_SIZE]  # (b, SAMPLE_SIZE) distinct points
        X = (d1[sub][:, :, :, None] * d2[sub][:, :, None, :]).reshape(b, SAMPLE_SIZE, 9)
        _, V = np.linalg.eigh(np.einsum("bsi,bsj->bij", X, X))
        Ms, Ns, _ = decompositions(np.sqrt(2.0) * V[:, :, :2].transpose(0, 2, 1).reshape(-1, 9))
        if not len(Ms):
            continue
        l1, l2, _ = _depths(np.matmul(d1, Ms.transpose(0, 2, 1)), np.matmul(d2, Ns.transpose(0, 2, 1)), BASE)
        pos, neg = (l1 > 0) & (l2 > 0), (l1 < 0) & (l2 < 0)  # (flipping B flips both depths)
        flip = np.count_nonzero(neg, axis=1) > np.count_nonzero(pos, axis=1)
        Bs = np.where(flip, -1.0, 1.0)[:, None] * BASE
        front = np.where(flip[:, None], neg, pos)
        Es = np.matmul(np.matmul(Ms.transpose(0, 2, 1), rotation.skew(Bs)), Ns)
        count = np.count_nonzero(front & (np.abs(sampson_many(Es, d1, d2)) < th), axis=1)
        for k in np.argsort(-count, kind="stable"):
            c = int(count[k])
            if c < SAMPLE_SIZE or (len(found) == SAMPLE_STARTS and c <= found[-1][0]):
                break
            if any(_same_pose(Ms[k], Ns[k], Bs[k], f[1], f[2], f[3]) for f in found):
                continue
            found.append((c, Ms[k], Ns[k], Bs[k]))
            found.sort(key=lambda f: -f[0])
            found = found[:SAMPLE_STARTS]
        if found:
            clean = (found[0][0] / n) ** SAMPLE_SIZE
            if clean >= 1.0:
                break
            trials = min(SAMPLE_TRIALS, int(np.ceil(np.log(1.0 - SAMPLE_CONFIDENCE) / np.log1p(-clean))))
    return [(M, N, B) for _, M, N, B in found]


def _same(s1: PairSolution, s2: PairSolution) -> bool:
    """Same relative orientation: same rotation photo 1 -> photo 2 and same base in photo 1."""
    return _same_pose(s1.M, s1.N, s1.B, s2.M, s2.N, s2.B)


def _same_pose(M1, N1, B1, M2, N2, B2, tol: float = 1e-2) -> bool:
    """Same rotation photo 1 -> photo 2 (to tol) and same base in photo 1."""
    r1, r2 = N1.T @ M1, N2.T @ M2
    b1, b2 = M1.T @ B1, M2.T @ B2
    return np.linalg.norm(r1 - r2) < tol and float(b1 @ b2) > 1 - max(tol ** 2, 1e-12)
