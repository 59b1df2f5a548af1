"""The reduced normal equations (solver/adjustment/normal.py) against the full
normal equations formed densely from the Jacobians: the Schur-reduced step is
the full step, and the two ways of eliminating the points (one dense product,
pair by pair) give the same reduced system."""
from __future__ import annotations

import numpy as np
import pytest

from solver import simulate
from solver.adjustment import normal
from solver.adjustment.problem import Problem
from solver.project import replace

from adjustment_support import full_normal, truth_start


def _network(scalebar=False, control=False, prior=False, two_cameras=False):
    P, T = simulate.ring_network(8, 40, sigma_px=0.3, rng=3, estimate=("c", "x0", "y0", "k1", "k2"))
    if two_cameras:  # every other photo by a second body estimating fewer parameters (padded slots)
        cam = P.cameras[0]
        second = replace(cam, id="second", estimate=("c", "k1"))
        photos = [replace(ph, camera=k % 2) for k, ph in enumerate(P.photos)]
        P = replace(P, cameras=[cam, second], photos=photos)
        T = dict(T, camera_params=np.vstack([T["camera_params"][0]] * 2))
    if scalebar:  # its ends become reduced unknowns, the bar a term of the reduced matrix
        P = replace(P, scalebars=type(P.scalebars)(np.array([2]), np.array([30]),
                                                   np.array([np.linalg.norm(T["xyz"][2] - T["xyz"][30])]),
                                                   np.array([0.0005])))
    if control:  # weighted control on eliminated points, fixed on another
        g = np.random.default_rng(1)
        pts = np.array([5, 6, 7, 8])
        sig = np.array([[0.002] * 3, [0.002] * 3, [0.002] * 3, [0.0] * 3])
        P = replace(P, control=type(P.control)(pts, T["xyz"][pts] + g.normal(0, 0.001, (4, 3)), sig))
    if prior:
        cam = P.cameras[0]
        ps = np.full(10, np.nan)
        ps[0] = 0.01
        P = replace(P, cameras=[replace(cam, params=T["camera_params"][0].copy(), prior_sigma=ps)])
    return P, T


CASES = {"free network, minimal datum": dict(datum="minimal"),
         "free network, inner constraints": dict(datum="inner"),
         "scale bar (reduced points)": dict(kind={"scalebar": True}, datum="inner"),
         "weighted and fixed control, camera prior": dict(kind={"control": True, "prior": True}),
         "two cameras estimating different parameters": dict(kind={"two_cameras": True}, datum="minimal")}


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("lam", [0.0, 1e-3])
def test_reduced_step_is_the_full_step(case, lam):
    spec = CASES[case]
    P, T = _network(**spec.get("kind", {}))
    st = truth_start(P, T, rng=2)
    prob = Problem(P, st, datum=spec.get("datum"))
    state = (st.camera_params.copy(), st.R.copy(), st.X0.copy(), prob.xyz0.copy())
    lin = prob.linearise(state)
    step = prob.damped_step(lin, lam)
    d_red, d_pt = step.increment
    N, g = full_normal(prob, state)
    D = np.maximum(np.diag(N), normal.DAMPING_DIAG_FLOOR)
    d = np.linalg.solve(N + lam * np.diag(D), g)
    n_red = prob.n_red
    scale = np.abs(d).max()
    assert np.abs(d_red - d[:n_red]).max() < 1e-8 * scale
    assert np.abs(d_pt.ravel() - d[n_red:]).max() < 1e-8 * scale
    # the right-hand side and cost of the linearisation are the full ones
    assert np.allclose(lin.g_red, g[:n_red], rtol=1e-10, atol=1e-10 * np.abs(g).max())
    # the predicted decrease of the linear model: d^T g + lam d^T D d
    pred = d @ g + lam * np.sum(D * d * d)
    assert step.predicted == pytest.approx(pred, rel=1e-8)


def test_dense_and_pairwise_elimination_give_the_same_reduced_system(monkeypatch):
    P, T = _network(scalebar=True)
    st = truth_start(P, T, rng=4)
    systems = {}
    for mode in ("dense", "pairs"):
        monkeypatch.setattr(normal, "DENSE_MAX_ELEMS", 2 ** 23 if mode == "dense" else 0)
        prob = Problem(P, st, datum="inner")
        assert prob.st.dense_schur == (mode == "dense")
        state = (st.camera_params.copy(), st.R.copy(), st.X0.copy(), prob.xyz0.copy())
        lin = prob.linearise(state)
        systems[mode] = [prob.reduced_system(lin, lam) for lam in (0.0, 0.1)]
    for a, b in zip(systems["dense"], systems["pairs"]):
        scale = np.abs(a.S).max()
        assert np.abs(a.S - b.S).max() < 1e-12 * scale
        assert np.abs(a.g - b.g).max() < 1e-12 * np.abs(a.g).max()
        assert np.array_equal(a.S, a.S.T) and np.array_equal(b.S, b.S.T)  # exactly symmetric
        assert np.allclose(a.Uinv, b.Uinv, rtol=1e-13)


def test_factor_solves_and_inverts_dense_and_sparse():
    g = np.random.default_rng(0)
    n = 3200  # above SPARSE_ABOVE: a sparse enough matrix takes the sparse factor
    A = np.zeros((n, n))
    i = np.arange(n)
    A[i, i] = 4.0 + g.random(n)
    A[i[:-1], i[:-1] + 1] = A[i[:-1] + 1, i[:-1]] = -1.0
    A[i[:-40], i[:-40] + 40] = A[i[:-40] + 40, i[:-40]] = 0.5
    b = g.normal(size=n)
    f = normal.Factor(A)
    assert f.sparse
    x = f.solve(b)
    assert np.abs(A @ x - b).max() < 1e-10
    small = A[:300, :300] * np.exp(g.normal(size=300))[:, None] * np.exp(g.normal(size=300))[None, :]
    small = small @ small.T  # badly scaled but positive definite: Jacobi scaling copes
    fs = normal.Factor(small)
    assert not fs.sparse
    Q = fs.inverse()
    assert np.abs(Q @ small - np.eye(300)).max() < 1e-8
    assert np.allclose(normal.Factor(A[:600, :600]).inverse(), np.linalg.inv(A[:600, :600]), atol=1e-12)
    with pytest.raises(np.linalg.LinAlgError):
        normal.Factor(np.array([[1.0, 2.0], [2.0, 1.0]]))


@pytest.mark.parametrize("kind", [{"two_cameras": True}, {"control": True}])
def test_a_few_marks_jacobian_rows_are_those_of_every_mark(kind):
    # Problem.jacobian_rows (the left-out marks' rows in the blunder detection) forms the same
    # rows as weighted_jacobians: unused camera slots and fixed coordinates zero, weighted
    P, T = _network(**kind)
    st = truth_start(P, T, rng=5)
    prob = Problem(P, st, datum=None if kind.get("control") else "minimal")
    state = (st.camera_params.copy(), st.R.copy(), st.X0.copy(), prob.xyz0.copy())
    wt = np.random.default_rng(0).uniform(0.5, 2.0, len(prob.wt))
    ACB = prob.weighted_jacobians(*state, wt=wt)[-1]
    marks = np.arange(0, len(wt), 7)
    assert np.array_equal(prob.jacobian_rows(state, marks, wt), ACB[marks])


@pytest.mark.parametrize("case", list(CASES))
def test_the_gradient_from_the_jacobian_rows_is_that_of_the_weighted_jacobians(case):
    # chord and deletion steps form the gradient from the unweighted rows (Problem.gradient,
    # Linearisation.gradient_rows): the same -J^T e as from the weighted Jacobians, at a
    # state other than the linearisation's, with the weights of a reweighting
    spec = CASES[case]
    P, T = _network(**spec.get("kind", {}))
    st = truth_start(P, T, rng=4)
    prob = Problem(P, st, datum=spec.get("datum"))
    state = (st.camera_params.copy(), st.R.copy(), st.X0.copy(), prob.xyz0.copy())
    N = prob.linearise(state).normal
    moved = (state[0] * 1.001, state[1], state[2] + 0.01, state[3] + 0.005)
    prob.wt = prob.wt * np.random.default_rng(1).uniform(0.5, 2.0, len(prob.wt))
    v, uvw, e, A, B, C, ACB = prob.weighted_jacobians(*moved)
    g_red, g_pt = N.gradient(e, prob._point_prior_gradient(moved[3]), ACB)
    e2, g2_red, g2_pt = prob.gradient(N, moved)
    assert np.array_equal(e2, e)
    scale = np.abs(g_red).max()
    assert scale > 0 and np.abs(g2_red - g_red).max() < 1e-12 * scale
    assert np.abs(g2_pt - g_pt).max() < 1e-12 * max(np.abs(g_pt).max(), 1.0)
    assert np.abs(g_pt).max() > 0
