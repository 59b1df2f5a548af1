"""Strict (non-linear) relative orientation of a photo pair.

Starts from the linear solution of solver.coplanarity and minimises the
coplanarity residuals (their first-order image distances, i.e. y-parallaxes
for a normal stereo pair) over the five elements of relative orientation:
the rotation of photo 1 about the model Y and Z axes (phi1, kappa1: the
rotation about the base X is the datum) and the full rotation of photo 2
(omega2, phi2, kappa2); the base stays (B, 0, 0).

The elements are updated as small rotations about the model axes, so the
solution is not singular for any attitude; the result is decomposed into the
paper's angles afterwards (coplanarity.decompose_m / decompose_n).  Huber
weights (iteratively reweighted Gauss-Newton) keep a few wrong marks from
pulling the solution.
"""
from __future__ import annotations

import numpy as np

from ..geometry import rotation


#: the iteration stops when no element changes by more than this (rad), or when no element's
#: Gauss-Newton step exceeds PRECISION_SHARE of its standard deviation: the datum model is
#: polished with the network after it (the weights follow the moving robust scale, so the
#: iteration converges only linearly: roma's pairs took 8-13 steps to 1e-9 rad, all but the
#: first three or four far below a tenth of a sigma)
STEP_TOL = 1e-9
PRECISION_SHARE = 0.1
#: [e_k]x of the three axes (3, 3, 3): the generators of the small rotations
_AXES_X = rotation.skew(np.eye(3))


def _essential(M, N, B):
    """The matrix E of ``d1^T E d2`` (as in coplanarity.sampson_residuals)."""
    b = B
    Bx = np.array([[0.0, -b[2], b[1]], [b[2], 0.0, -b[0]], [-b[1], b[0], 0.0]])
    return M.T @ Bx @ N


def sampson_many(E, d1, d2):
    """Sampson residuals (k, n) of the pairs for k matrices E (k, 3, 3) (as coplanarity.sampson_residuals)."""
    g1 = d2 @ E.transpose(0, 2, 1)  # d/d(x1)
    g2 = d1 @ E  # d/d(x2)
    e = np.sum(g1 * d1, 2)
    den = np.sqrt(g1[..., 0] ** 2 + g1[..., 1] ** 2 + g2[..., 0] ** 2 + g2[..., 1] ** 2)
    return e / np.maximum(den, 1e-15)


def _sampson_jacobian(M, N, B, d1, d2):
    """Sampson residuals r (n,) of the pair and their derivatives J (n, 5) by
    the five elements (small rotations of photo 1 about the model Y and Z
    axes, of photo 2 about all three), in closed form.

    With ``M' = exp([a]) M`` and ``N' = exp([b]) N`` the matrix
    ``E = M^T [B]x N`` changes by ``-M^T [e_k]x [B]x N`` and ``M^T [B]x [e_k]x N``;
    the residual ``e / den`` (e = d1^T E d2, den the length of the image
    gradient of e) then by ``(de - r dden) / den``."""
    Bx = rotation.skew(B)
    E = M.T @ Bx @ N
    ex = _AXES_X
    dE = np.concatenate([-(M.T @ ex[1:] @ Bx @ N), M.T @ Bx @ ex @ N])  # (5, 3, 3)
    g1 = d2 @ E.T  # (n, 3) d e / d x1
    g2 = d1 @ E  # d e / d x2
    e = np.sum(g1 * d1, 1)
    den = np.maximum(np.sqrt(g1[:, 0] ** 2 + g1[:, 1] ** 2 + g2[:, 0] ** 2 + g2[:, 1] ** 2), 1e-15)
    r = e / den
    G1 = d2 @ dE.transpose(0, 2, 1)  # (5, n, 3)
    G2 = d1 @ dE
    de = np.sum(G1 * d1, 2)
    dden = (g1[:, 0] * G1[..., 0] + g1[:, 1] * G1[..., 1] + g2[:, 0] * G2[..., 0] + g2[:, 1] * G2[..., 1]) / den
    return r, ((de - r * dden) / den).T


def _apply(M, N, x):
    return rotation.exp_so3(np.array([0.0, x[0], x[1]])) @ M, rotation.exp_so3(x[2:5]) @ N


def below_precision(dx: np.ndarray, A: np.ndarray, wrr: float, n_weighted: float, share: float) -> bool:
    """Whether every element of the step dx (5,) is below ``share`` times its
    standard deviation ``s0 sqrt((A^-1)_kk)``, A the weighted normal matrix and
    ``s0^2 = sum w r^2 / (n - 5)`` from the weighted squared residuals wrr of
    n_weighted (sum of the weights) marks."""
    try:
        cof = np.diag(np.linalg.inv(A))
    except np.linalg.LinAlgError:
        return False
    s0 = np.sqrt(wrr / max(n_weighted - 5.0, 1.0))
    return bool(np.all(np.abs(dx) < share * s0 * np.sqrt(np.maximum(cof, 0.0))))


def strict_relative_orientation(M, N, B, d1, d2, *, th: float = 0.01, iterations: int = 15,
                                precision: float = PRECISION_SHARE):
    """Refine (M, N) of a pair with base B from the reduced image vectors d1, d2.

    th: residual (reduced units, mm / c) beyond which a point is left out;
        the Huber constant follows the robust scale of the residuals.
    precision: stop once no element of the Gauss-Newton step exceeds this share
        of its standard deviation (0: only at STEP_TOL).
    Returns (M, N, B, ok)."""
    d1 = np.asarray(d1, float)
    d2 = np.asarray(d2, float)
    B = np.asarray(B, float)
    share = 1.0  # of the Gauss-Newton step tried first
    for it in range(iterations):
        r, J = _sampson_jacobian(M, N, B, d1, d2)
        a = np.abs(r)
        scale = max(1.4826 * float(np.median(a)), 1e-12)
        k = min(max(1.5 * scale, 1e-9), th)
        w = np.where(a <= k, 1.0, k / np.maximum(a, 1e-300))
        w[a > 3 * max(th, 3 * scale)] = 0.0
        Jw = J * w[:, None]
        A = Jw.T @ J
        g = Jw.T @ r
        try:
            dx = -np.linalg.solve(A + 1e-12 * np.trace(A) * np.eye(5), g)
        except np.linalg.LinAlgError:
            return M, N, B, False
        if not np.all(np.isfinite(dx)):
            return M, N, B, False
        settled = precision > 0 and below_precision(dx, A, float(np.sum(w * r * r)), float(np.sum(w)), precision)
        # step halving if the robust cost goes up, from twice the share of the step that went last
        # (far from the solution the Gauss-Newton step overshoots by a similar factor each time)
        cost0 = np.sum(w * r * r)
        step = share * dx
        for _ in range(6):
            M1, N1 = _apply(M, N, step)
            r1 = sampson_many(_essential(M1, N1, B)[None], d1, d2)[0]
            if np.sum(w * r1 * r1) <= cost0 * (1 + 1e-12):
                break
            step = step / 2
        M, N = M1, N1
        share = min(1.0, 2.0 * float(np.max(np.abs(step)) / max(np.max(np.abs(dx)), 1e-300)))
        if settled or np.max(np.abs(step)) < STEP_TOL:
            break
    return rotation.orthonormalise(M), rotation.orthonormalise(N), B, True
