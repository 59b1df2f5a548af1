"""Strict (non-linear) relative orientation of a photo pair.

Starts from the linear solution of solver.coplanarity and minimises the
coplanarity residuals (their first-order image distances, i.e. y-parallaxes
for a normal stereo pair) over the five elements of relative orientation:
the rotation of photo 1 about the model Y and Z axes (phi1, kappa1: the
rotation about the base X is the datum) and the full rotation of photo 2
(omega2, phi2, kappa2); the base stays (B, 0, 0).

The elements are updated as small rotations about the model axes, so the
solution is not singular for any attitude; the result is decomposed into the
paper's angles afterwards (coplanarity.decompose_m / decompose_n).  A robust
loss keeps a few wrong marks from pulling the solution.
"""
from __future__ import annotations

import numpy as np

from . import rotation
from .coplanarity import sampson_residuals


def _apply(M, N, x):
    Mx = rotation.exp_so3(np.array([0.0, x[0], x[1]])) @ M
    Nx = rotation.exp_so3(x[2:5]) @ N
    return Mx, Nx


def strict_relative_orientation(M, N, B, d1, d2, *, th: float = 0.01, max_nfev: int = 50):
    """Refine (M, N) of a pair with base B from the reduced image vectors d1, d2.

    th: residual (reduced units, mm / c) beyond which a point counts as
        doubtful (the scale of the robust loss is a fraction of it).
    Returns (M, N, B, ok)."""
    from scipy.optimize import least_squares

    d1 = np.asarray(d1, float)
    d2 = np.asarray(d2, float)
    B = np.asarray(B, float)
    r0 = sampson_residuals(M, N, B, d1, d2)
    scale = max(1.4826 * float(np.median(np.abs(r0))), 1e-6 * th, 1e-9)
    f_scale = min(max(2.0 * scale, 1e-7), th)

    def fun(x):
        Mx, Nx = _apply(M, N, x)
        return sampson_residuals(Mx, Nx, B, d1, d2)

    try:
        sol = least_squares(fun, np.zeros(5), loss="soft_l1", f_scale=f_scale, method="trf",
                            x_scale=1.0, max_nfev=max_nfev, xtol=1e-10, ftol=1e-10)
    except (ValueError, np.linalg.LinAlgError):
        return M, N, B, False
    if not np.all(np.isfinite(sol.x)):
        return M, N, B, False
    # a second pass with the scale of the refined residuals
    Mx, Nx = _apply(M, N, sol.x)
    r = sampson_residuals(Mx, Nx, B, d1, d2)
    scale = max(1.4826 * float(np.median(np.abs(r))), 1e-9)
    if scale < 0.5 * f_scale:
        M2, N2 = Mx, Nx

        def fun2(x):
            Mi, Ni = _apply(M2, N2, x)
            return sampson_residuals(Mi, Ni, B, d1, d2)

        sol = least_squares(fun2, np.zeros(5), loss="soft_l1", f_scale=max(2.0 * scale, 1e-9), method="trf",
                            max_nfev=max_nfev, xtol=1e-12, ftol=1e-12)
        Mx, Nx = _apply(M2, N2, sol.x)
    return rotation.orthonormalise(Mx), rotation.orthonormalise(Nx), B, True
