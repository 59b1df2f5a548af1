"""The precision (solver/adjustment/precision.py) against the inverse of the full
normal matrix formed densely from the Jacobians: with control the covariances of
points, photos and camera parameters are blocks of N^-1; in a free network the
inner-constraint covariance is the minimum-trace generalised inverse (the
Moore-Penrose pseudo-inverse of N S-transformed onto the points)."""
from __future__ import annotations

import numpy as np
import pytest

from solver import simulate
from solver.adjustment.bundle import adjust
from solver.project import replace

from adjustment_support import full_normal, helmert_columns, point_columns, truth_start


def _ring(**kw):
    P, T = simulate.ring_network(8, 40, sigma_px=0.3, rng=11, estimate=("c", "x0", "y0", "k1", "k2"), **kw)
    return P, T


def _blocks(r, prob, Q):
    """The result's covariances next to the same blocks of Q (times sigma0^2)."""
    s2 = r.sigma0 ** 2
    st = prob.st
    cols = point_columns(prob)
    out = []
    for j in np.flatnonzero(prob.adj_pt & ~np.any(prob.datum.fixed, axis=1)):
        c = cols[j]
        out.append((r.xyz_cov[j], s2 * Q[np.ix_(c, c)]))
    for i in prob.ph_adj:
        c = st.photo_col[i] + np.arange(6)
        sd = np.sqrt(s2 * np.diag(Q)[c])
        out.append((np.r_[r.angle_std[i], r.X0_std[i]], sd))
    ok = st.cam_cols[0] != prob.n_red
    cc = st.cam_cols[0][ok]
    out.append((r.camera_std[0, st.cam_sel[0][ok]], np.sqrt(s2 * np.diag(Q)[cc])))
    names, corr = r.camera_corr[0]
    sd = np.sqrt(np.diag(Q)[cc])
    out.append((corr, Q[np.ix_(cc, cc)] / np.outer(sd, sd)))
    return out


def _assert_blocks(pairs, rtol=1e-7):
    for a, b in pairs:
        scale = np.abs(b).max()
        assert np.abs(np.asarray(a) - b).max() <= rtol * scale, (a, b)


@pytest.mark.parametrize("sigma", [0.0, 0.003])
def test_covariances_with_control_are_blocks_of_the_inverse_normal_matrix(sigma):
    """Fixed (sigma 0) or weighted control on five points."""
    P, T = _ring()
    pts = np.array([0, 9, 17, 25, 33])
    g = np.random.default_rng(2)
    xyz = T["xyz"][pts] + (g.normal(0, sigma, (5, 3)) if sigma else 0.0)
    P = replace(P, control=type(P.control)(pts, xyz, np.full((5, 3), sigma)))
    r = adjust(P, truth_start(P, T), blunders=False)
    assert r.converged, r.message
    adj = r.adjustment
    prob, state = adj.problem, adj.run.state
    assert not prob.datum.inner
    N, _ = full_normal(prob, state)
    free = np.ones(len(N), bool)
    cols = point_columns(prob)
    free[cols[prob.fixed_all & (cols >= 0)]] = False
    Q = np.zeros_like(N)
    Q[np.ix_(free, free)] = np.linalg.inv(N[np.ix_(free, free)])
    _assert_blocks(_blocks(r, prob, Q))
    if sigma == 0:
        assert np.all(r.xyz_std[pts] == 0)


def _bordered_inverse(N, E):
    """The top-left block of [[N, E], [E^T, 0]]^-1 (Jacobi-scaled): the generalised
    inverse of N whose solutions satisfy E^T d = 0."""
    s = 1 / np.sqrt(np.diag(N))
    Ns = N * s[:, None] * s[None, :]
    Es = E * s[:, None]
    d = E.shape[1]
    M = np.block([[Ns, Es], [Es.T, np.zeros((d, d))]])
    Qs = np.linalg.inv(M)[: len(N), : len(N)]
    return Qs * s[:, None] * s[None, :]


def test_inner_constraint_covariance_is_the_minimum_trace_inverse():
    P, T = _ring()
    r = adjust(P, truth_start(P, T), datum="inner", blunders=False)
    assert r.converged, r.message
    adj = r.adjustment
    prob, state = adj.problem, adj.run.state
    assert prob.datum.inner and prob.datum.free.shape[1] == 7
    N, _ = full_normal(prob, state, fixed=np.zeros_like(prob.fixed_all))  # no coordinate held
    G = helmert_columns(prob, state)
    # the seven Helmert directions are the null space of N
    assert np.abs(N @ G).max() < 1e-9 * np.abs(N).max() * np.abs(G).max()
    # the Moore-Penrose pseudo-inverse: the generalised inverse with G^T Q = 0
    Qp = _bordered_inverse(N, G)
    s = 1 / np.sqrt(np.diag(N))
    Ns, Qs = N * s[:, None] * s[None, :], Qp / s[:, None] / s[None, :]
    assert np.abs(Ns @ Qs @ Ns - Ns).max() < 1e-8 and np.abs(Qs @ Ns @ Qs - Qs).max() < 1e-6 * np.abs(Qs).max()
    # minimum trace over the object points: E = G on the point rows only, and the
    # same as the pseudo-inverse S-transformed, S = I - G (E^T G)^-1 E^T
    E = np.zeros_like(G)
    cols = point_columns(prob)
    pc = cols[prob.adj_pt].ravel()
    E[pc] = G[pc]
    Q_ic = _bordered_inverse(N, E)
    S = np.eye(len(N)) - G @ np.linalg.solve(E.T @ G, E.T)
    assert np.abs(S @ Qp @ S.T - Q_ic).max() < 1e-7 * np.abs(Q_ic).max()
    assert np.abs(E.T @ Q_ic).max() < 1e-8 * np.abs(Q_ic).max() * np.abs(E).max()
    _assert_blocks(_blocks(r, prob, Q_ic), rtol=1e-6)
    # and no other datum gives the points a smaller total variance: the minimal datum's
    # covariance is another generalised inverse, S-transformed it is Q_ic again
    rm = adjust(P, truth_start(P, T), datum="minimal", blunders=False)
    tr_min = np.nansum(np.einsum("nii->n", rm.xyz_cov)) / rm.sigma0 ** 2
    tr_ic = np.trace(Q_ic[np.ix_(pc, pc)])
    assert tr_ic < tr_min
    assert np.einsum("nii->", r.xyz_cov[prob.adj_pt]) / r.sigma0 ** 2 == pytest.approx(tr_ic, rel=1e-6)



def test_the_clean_solution_of_a_free_network_has_its_inner_constraint_covariance():
    """The blunder detection forms its covariances without a free network's
    inner-constraint blocks (its tests do not depend on the datum); the solution
    it returns gets them: the same blocks as the clean marks adjusted afresh with
    the blunder detection off (the minimum-trace inverse of the test above)."""
    P, T = simulate.ring_network(12, 80, sigma_px=0.3, rng=4, blunder_fraction=0.03)
    r = adjust(P, truth_start(P, T), datum="inner")
    assert r.converged and r.flagged and r.adjustment.problem.datum.inner, r.message
    rc = adjust(P, r, mark_mask=r.used_marks, datum="inner", blunders=False)
    assert rc.converged and rc.used_marks.sum() == r.used_marks.sum()
    ok = rc.point_ok
    assert np.abs(r.xyz_cov[ok] - rc.xyz_cov[ok]).max() < 1e-6 * np.abs(rc.xyz_cov[ok]).max()
    assert np.nanmax(np.abs(r.X0_std - rc.X0_std)) < 1e-6 * np.nanmax(rc.X0_std)
    assert np.nanmax(np.abs(r.angle_std - rc.angle_std)) < 1e-6 * np.nanmax(rc.angle_std)
