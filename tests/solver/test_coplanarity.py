"""Relative orientation by the linear coplanarity condition (Hattori & Myint 1995)."""
import numpy as np
import pytest

from solver.sensor import camera as cm
from solver.geometry import rotation
from solver import simulate
from solver.estimators.coplanarity import BASE, decompose_m, decompose_n, design_matrix, eigen_solutions, pair_from_angles, reduced_vectors, relative_orientation, rotations_from_a, to_paper_form


def _pair_vectors(project, i, j):
    mk = project.marks
    cam = project.cameras[0]
    d = reduced_vectors(cm.undistort(cm.pixel_to_image(mk.xy_px, cam), cam.params), cam.c)
    a = {p: k for k, p in zip(np.flatnonzero(mk.photo == i), mk.point[mk.photo == i])}
    b = {p: k for k, p in zip(np.flatnonzero(mk.photo == j), mk.point[mk.photo == j])}
    common = sorted(set(a) & set(b))
    return d[[a[p] for p in common]], d[[b[p] for p in common]]


def _errors(sol, truth, i, j):
    """Angle (deg) of the relative rotation error and of the base direction error."""
    R1, R2 = truth["R"][i], truth["R"][j]
    rel_true = R2 @ R1.T
    rel_est = sol.N.T @ sol.M  # photo i's camera = M^T, photo j's = N^T
    drot = simulate.angle_deg(rel_est, rel_true)
    bt = R1 @ (truth["X0"][j] - truth["X0"][i])
    bt /= np.linalg.norm(bt)
    be = sol.M.T @ sol.B
    dbase = np.degrees(np.arccos(np.clip(bt @ be, -1, 1)))
    return drot, dbase


def test_a_has_norm_two_and_decomposes_back_to_the_angles():
    g = np.random.default_rng(3)
    for _ in range(20):
        ang = g.uniform(-1.2, 1.2, 5)
        M, N = pair_from_angles(*ang)
        A = np.outer(M[1], N[2]) - np.outer(M[2], N[1])  # p, q, r rows of equation 4
        a = A.ravel()
        assert a @ a == pytest.approx(2.0)
        # one of the four candidates is the original pair
        cands = rotations_from_a(a)
        assert 1 <= len(cands) <= 4
        best = min(np.linalg.norm(Mc - M) + np.linalg.norm(Nc - N) for Mc, Nc in cands)
        assert best < 1e-9
        # the unique decomposition returns the five angles
        assert np.allclose(decompose_m(M) + decompose_n(N), ang, atol=1e-9)


def test_coplanarity_rows_vanish_for_exact_rays():
    M, N = pair_from_angles(0.1, -0.2, 0.05, 0.3, 0.4)
    g = np.random.default_rng(1)
    X = g.uniform(-1, 1, (20, 3)) + [0.5, 0, -4]
    d1 = (X @ M)  # image vectors up to scale: M^T X
    d2 = (X - BASE) @ N
    d1 = -d1 / d1[:, 2:3]
    d2 = -d2 / d2[:, 2:3]
    A = np.outer(M[1], N[2]) - np.outer(M[2], N[1])
    assert np.max(np.abs(design_matrix(d1, d2) @ A.ravel())) < 1e-12
    u, V = eigen_solutions(d1, d2)
    assert u[0] < 1e-12 * u[-1] and np.allclose(np.sum(V ** 2, 0), 2)


def test_to_paper_form_turns_the_model_about_the_base():
    M = rotation.from_opk(0.3, 0.2, -0.4)
    N = rotation.from_opk(-0.1, 0.5, 0.2)
    M2, N2 = to_paper_form(M, N)
    assert abs(M2[1, 2]) < 1e-12 and M2[2, 2] > 0
    # the relative rotation and the base (X axis, in photo 1) are unchanged
    assert np.allclose(N2.T @ M2, N.T @ M) and np.allclose(M2.T @ BASE, M.T @ BASE)


def test_hattori_stereo_pair_relative_orientation():
    """The paper's first experiment (12 points, 5 x 5 x 0.5 m, c = 45 mm): several
    small eigenvalues (near-planar), still the right solution, well under 1 degree."""
    project, truth = simulate.hattori_stereo()
    d1, d2 = _pair_vectors(project, 0, 1)
    assert len(d1) == 12
    rep = relative_orientation(d1, d2)
    assert not rep.short_base
    assert rep.eigenvalues[1] < 1e-3 * rep.eigenvalues[-1]  # more than one small eigenvalue
    sol = rep.solutions[0]
    drot, dbase = _errors(sol, truth, 0, 1)
    assert drot < 0.3 and dbase < 1.0
    assert sol.front == 1.0


@pytest.mark.parametrize("pair", [(2, 7), (2, 4), (0, 1), (7, 9)])
def test_convergent_pairs_rotated_90_in_kappa(pair):
    project, truth = simulate.hattori_convergent()
    d1, d2 = _pair_vectors(project, *pair)
    rep = relative_orientation(d1, d2)
    drot, dbase = _errors(rep.solutions[0], truth, *pair)
    assert drot < 0.3 and dbase < 0.5


def test_planar_object_found_by_the_null_space_search():
    project, truth = simulate.ring_network(planar=True)
    d1, d2 = _pair_vectors(project, 0, 2)
    rep = relative_orientation(d1, d2)
    assert rep.near_planar
    u = rep.eigenvalues
    assert u[2] < 1e-2 * u[3]  # three near-zero eigenvalues: no single eigenvector is the answer
    errs = [_errors(s, truth, 0, 2) for s in rep.solutions]
    assert min(e[0] for e in errs) < 0.5 and min(e[1] for e in errs) < 1.0


def test_pair_from_one_spot_is_recognised():
    g = np.random.default_rng(0)
    X = np.column_stack([g.uniform(-2, 2, 40), g.uniform(-2, 2, 40), g.uniform(-1, 1, 40) - 10])
    R1 = rotation.from_opk(0.0, 0.0, 0.0)
    R2 = rotation.from_opk(0.05, 0.2, 0.1)
    C = np.zeros(3)
    d = []
    for R in (R1, R2):
        p = (X - C) @ R.T
        v = np.column_stack([-p[:, 0] / p[:, 2], -p[:, 1] / p[:, 2], -np.ones(len(p))])
        v[:, :2] += g.normal(0, 2e-5, (len(p), 2))
        d.append(v)
    rep = relative_orientation(d[0], d[1])
    assert rep.short_base
    assert "one spot" in rep.message


def test_too_few_points():
    rep = relative_orientation(np.zeros((5, 3)) - [0, 0, 1], np.zeros((5, 3)) - [0, 0, 1])
    assert not rep.solutions and "8" in rep.message


@pytest.mark.parametrize("pair", [(0, 1), (0, 2), (3, 5)])
def test_a_quarter_of_the_marks_on_the_wrong_spot(pair, monkeypatch):
    """A quarter of one photo's marks clicked anywhere in the image: the linear
    solution, which sees every point, is bent (a wrong model, or none with the
    points in front); starts from samples of the points find the pair."""
    from solver.estimators import coplanarity as co

    project, truth = simulate.ring_network()
    d1, d2 = _pair_vectors(project, *pair)
    g = np.random.default_rng(5)
    bad = g.choice(len(d1), len(d1) // 4, replace=False)
    d2 = d2.copy()
    d2[bad, :2] = g.uniform(-0.4, 0.4, (len(bad), 2))
    sol = relative_orientation(d1, d2).solutions[0]
    drot, dbase = _errors(sol, truth, *pair)
    assert drot < 0.5 and dbase < 0.5, (drot, dbase)
    assert sol.source.startswith("sample consensus")
    # (a wrong mark near its epipolar line cannot be told by the pair: a few agree)
    assert np.count_nonzero(sol.inliers[bad]) <= 3 and np.count_nonzero(sol.inliers) >= 0.7 * len(d1)
    # the linear solution alone fails here
    monkeypatch.setattr(co, "SAMPLE_BELOW_SHARE", 0.0)
    rep = relative_orientation(d1, d2)
    assert not rep.solutions or max(_errors(rep.solutions[0], truth, *pair)) > 5
