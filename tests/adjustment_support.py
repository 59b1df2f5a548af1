"""Helpers of the adjustment tests: a start near the truth of a synthetic
network, and the FULL normal equations of a problem formed densely from the
collinearity Jacobians (no elimination, no shortcut), to test the reduced
normal equations, the datum and the precision against."""
from __future__ import annotations

import numpy as np

from solver.adjustment import collinearity as col
from solver.geometry import rotation
from solver.result import empty_result


def truth_start(P, T, rng=0, rot=0.01, pos=0.02, pts=0.01, zero_distortion=True):
    """The truth perturbed: a start for synthetic tests."""
    g = np.random.default_rng(rng)
    r = empty_result(P)
    r.R[:] = [rotation.exp_so3(g.normal(0, rot, 3)) @ R for R in T["R"]]
    r.X0[:] = T["X0"] + g.normal(0, pos, T["X0"].shape)
    r.xyz[:] = T["xyz"] + g.normal(0, pts, T["xyz"].shape)
    r.photo_ok[:] = True
    r.point_ok[:] = True
    r.camera_params[:] = T["camera_params"]
    if zero_distortion:
        r.camera_params[:, 1:] = 0.0
    return r


def full_jacobian(prob, state):
    """The weighted Jacobian (2 n_marks, n_unknowns) and weighted residuals of every
    used mark, in the problem's column layout: the reduced unknowns (photos,
    reduced points, cameras: columns 0..n_red-1), then the eliminated points
    (3 each, in ``prob.e_points`` order).  No coordinate is held fixed here."""
    st = prob.st
    pp, Rm, X0m, Xm = prob.per_mark(*state)
    v, uvw, Jp, Jx, Jc = col.jacobians(prob.obs_mm, pp, Rm, X0m, Xm)
    n = len(st.mk_photo)
    n_red, npts = prob.n_red, st.n_e_points
    J = np.zeros((n, 2, n_red + 3 * npts + 1))  # the last column: the sink of unused camera slots
    t = np.arange(n)
    w = prob.wt[:, None]
    for k in range(6):
        J[t, :, st.pidx[:, k]] += Jp[:, :, k] * w
    Jsel = np.take_along_axis(Jc, st.cam_sel[st.mk_cam][:, None, :], axis=2)
    # a camera's unused slots point at the structure's sink (column n_red, here the first
    # eliminated point's): send them to this matrix's own sink, the last column
    ccol = np.where(st.cidx == st.n_red, J.shape[2] - 1, st.cidx)
    for k in range(st.K):
        J[t, :, ccol[:, k]] += Jsel[:, :, k] * w
    pcol = np.where(prob.red_pt[st.mk_point], st.rpt_col[st.mk_point], -1)
    pos = np.full(prob.project.n_points, -1)
    pos[prob.e_points] = np.arange(npts)
    elim = pcol < 0
    pcol[elim] = n_red + 3 * pos[st.mk_point[elim]]
    for k in range(3):
        J[t, :, pcol + k] += Jx[:, :, k] * w
    return J[:, :, :-1].reshape(2 * n, -1), (v * w).ravel()


def point_columns(prob):
    """(n_points, 3) the column of every coordinate of every point (-1: not an unknown)."""
    st = prob.st
    out = np.full((prob.project.n_points, 3), -1)
    out[prob.e_points] = prob.n_red + 3 * np.arange(st.n_e_points)[:, None] + np.arange(3)
    rp = np.flatnonzero(prob.red_pt)
    out[rp] = st.rpt_col[rp][:, None] + np.arange(3)
    return out


def full_normal(prob, state, fixed=None):
    """The full normal matrix N and right-hand side g (N d = g, g = -J^T e) of the
    problem at ``state``, the priors and scale bars included, the coordinates
    ``fixed`` (default: the problem's, temporary datum included) held by a unit
    row and column."""
    J, e = full_jacobian(prob, state)
    N = J.T @ J
    g = -J.T @ e
    cam_params, R, X0, xyz = state
    _, Sx, gx = prob.extra_terms(cam_params, xyz)
    n_red = prob.n_red
    if Sx is not None:
        N[:n_red, :n_red] += Sx
    g[:n_red] += gx
    cols = point_columns(prob)
    D = prob.datum
    pe = prob.e_points
    has = D.prior_w[pe] > 0
    dd = np.where(has, xyz[pe] - np.nan_to_num(D.prior_xyz[pe]), 0.0)
    c = cols[pe]
    N[c.ravel(), c.ravel()] += D.prior_w[pe].ravel()
    g[c.ravel()] -= (D.prior_w[pe] * dd).ravel()
    fx = prob.fixed_all if fixed is None else fixed
    fc = cols[fx & (cols >= 0)]
    N[fc, :] = 0.0
    N[:, fc] = 0.0
    N[fc, fc] = 1.0
    g[fc] = 0.0
    return N, g


def helmert_columns(prob, state):
    """The seven Helmert directions (n_unknowns, 7) in the problem's column layout:
    how every unknown changes under an infinitesimal similarity transformation."""
    from solver.adjustment import datum as dm
    cam_params, R, X0, xyz = state
    st = prob.st
    pts = np.flatnonzero(prob.adj_pt)
    ph = prob.ph_adj
    Gp, Gc, Gr = dm.helmert(xyz[pts], X0[ph], R[ph])
    G = np.zeros((prob.n_red + 3 * st.n_e_points, 7))
    for i, p in enumerate(ph):
        c0 = st.photo_col[p]
        G[c0:c0 + 3] = Gr[i]
        G[c0 + 3:c0 + 6] = Gc[i]
    cols = point_columns(prob)
    for i, j in enumerate(pts):
        G[cols[j]] = Gp[i]
    return G
