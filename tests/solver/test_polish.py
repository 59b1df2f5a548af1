"""The approximation's fast kernels against straightforward references: the
polish's reduced camera system against the full normal equations, the batched
resection against the truth, the closed-form 3x3 eigenvalue and solve of the
intersection against LAPACK."""
import numpy as np
import pytest

from solver.approximation import polish
from solver.estimators import resection
from solver.geometry import intersection, rotation


def _network(rng, mc=7, npt=40, max_rays=6):
    """Random marks (photo, point) with every point on 2..max_rays photos, shuffled."""
    ci, pj = [], []
    for j in range(npt):
        ph = rng.choice(mc, rng.integers(2, min(max_rays, mc) + 1), replace=False)
        ci += list(ph)
        pj += [j] * len(ph)
    perm = rng.permutation(len(ci))
    return np.array(ci)[perm], np.array(pj)[perm]


def _full_normal_equations(Jc, Jx, wt, r, ci, pj, mc, npt, lam, Ji=None, prior_w=None, prior_off=None):
    """The damped normal equations (N, g) of all unknowns at once (no elimination)."""
    n = len(wt)
    Q = 0 if Ji is None else Ji.shape[2]
    J = np.zeros((2 * n, 6 * mc + 3 * npt + Q))
    for k in range(n):
        J[2 * k:2 * k + 2, 6 * ci[k]:6 * ci[k] + 6] = Jc[k]
        J[2 * k:2 * k + 2, 6 * mc + 3 * pj[k]:6 * mc + 3 * pj[k] + 3] = Jx[k]
        if Q:
            J[2 * k:2 * k + 2, 6 * mc + 3 * npt:] = Ji[k]
    W = np.repeat(wt, 2)
    N = J.T @ (J * W[:, None])
    g = J.T @ (W * r.ravel())
    N += np.diag(lam * np.diag(N))
    if Q:
        N[-Q:, -Q:] += np.diag(prior_w)
        g[-Q:] -= prior_w * prior_off
    return N, g


@pytest.mark.parametrize("interior", [False, True])
@pytest.mark.parametrize("dense,product", [(True, True), (True, False), (False, False)])
@pytest.mark.parametrize("blas_run", [1, 8, 10 ** 9])
def test_reduced_camera_system_solves_the_full_normal_equations(monkeypatch, interior, dense, product, blas_run):
    monkeypatch.setattr(resection, "BLAS_RUN", blas_run)  # both ways of summing the blocks
    # one product over the photo x point incidence, or per photo and per pair of photos
    monkeypatch.setattr(polish, "PRODUCT_MAX_CELLS", 10 ** 9 if product else 0)
    monkeypatch.setattr(polish, "PAIR_COST", 10 ** 9)
    rng = np.random.default_rng(0)
    mc, npt = 7, 40
    ci, pj = _network(rng, mc, npt)
    n = len(ci)
    Jc, Jx = rng.normal(size=(n, 2, 6)), rng.normal(size=(n, 2, 3))
    wt, r = rng.random(n), rng.normal(size=(n, 2))
    wt[:5] = 0.0  # marks that lost their weight stay in the system
    kw = {}
    if interior:
        Q = 3
        kw = dict(Ji=rng.normal(size=(n, 2, Q)), prior_w=rng.random(Q), prior_off=rng.normal(size=Q))
    system = polish.ReducedCameraSystem(Jc, Jx, wt, r, ci, pj, mc, npt, **kw)
    assert system.product == product
    system.dense = dense
    lam = 0.1
    dc, dx, di = system.solve(lam)
    N, g = _full_normal_equations(Jc, Jx, wt, r, ci, pj, mc, npt, lam, **kw)
    ref = np.linalg.solve(N, g)
    got = np.concatenate([dc.ravel(), dx.ravel(), di])
    assert np.abs(got - ref).max() < 1e-9 * np.abs(ref).max()
    if interior:  # the interior terms' cofactors: the undamped inverse at their block
        Q = len(di)
        N0, _ = _full_normal_equations(Jc, Jx, wt, r, ci, pj, mc, npt, 0.0, **kw)
        ref_cof = np.linalg.inv(N0)[-Q:, -Q:]
        assert np.abs(system.interior_cofactors() - ref_cof).max() < 1e-8 * np.abs(ref_cof).max()


def test_reduced_camera_system_layout_is_reused_across_iterations():
    rng = np.random.default_rng(1)
    ci, pj = _network(rng, 5, 30)
    n = len(ci)
    layout = polish.Layout(ci, pj, 5, 30)
    for _ in range(2):  # new Jacobians and weights, the same arrangement
        Jc, Jx, wt, r = rng.normal(size=(n, 2, 6)), rng.normal(size=(n, 2, 3)), rng.random(n), rng.normal(size=(n, 2))
        a = polish.ReducedCameraSystem(Jc, Jx, wt, r, ci, pj, 5, 30, layout=layout).solve(1e-3)
        b = polish.ReducedCameraSystem(Jc, Jx, wt, r, ci, pj, 5, 30).solve(1e-3)
        assert all(np.allclose(u, v, rtol=1e-12, atol=1e-14) for u, v in zip(a, b))


def test_point_pairs_are_every_pair_of_marks_of_a_point_once():
    rng = np.random.default_rng(2)
    ci, pj = _network(rng, 6, 25)
    a, b, bounds, ka, kb = polish.point_pairs(ci, pj)
    assert np.all(pj[a] == pj[b]) and np.all(ci[a] < ci[b])
    rays = np.bincount(pj)
    assert len(a) == int(np.sum(rays * (rays - 1) // 2)) == len(set(zip(a.tolist(), b.tolist())))
    for r_ in range(len(ka)):  # each run holds one photo pair
        s_ = slice(bounds[r_], bounds[r_ + 1])
        assert np.all(ci[a[s_]] == ka[r_]) and np.all(ci[b[s_]] == kb[r_])


def _photos(rng, m, outliers=0.2):
    Xs, ds, truth, bad = [], [], [], []
    for i in range(m):
        n = int(rng.integers(30, 400))
        X = rng.normal(size=(n, 3)) * [10, 10, 2]
        R = rotation.exp_so3(rng.normal(size=3) * 0.3)
        X0 = np.array([0, 0, 30.0]) + rng.normal(size=3)
        p = (X - X0) @ R.T
        d = np.c_[-p[:, :2] / p[:, 2:3], -np.ones(n)]
        seen = (p[:, 2] < 0) & np.all(np.abs(d[:, :2]) < 0.8, 1)  # in front, in the field of view
        X, d, n = X[seen], d[seen], int(seen.sum())
        d[:, :2] += rng.normal(size=(n, 2)) * 1e-4
        b = rng.random(n) < outliers
        d[b, :2] += rng.choice([-1, 1], size=(b.sum(), 2)) * rng.uniform(0.02, 0.1, (b.sum(), 2))
        Xs.append(X), ds.append(d), truth.append((R, X0)), bad.append(b)
    return Xs, ds, truth, bad


def test_resect_many_orients_every_photo_and_finds_its_wrong_marks():
    rng = np.random.default_rng(5)
    m = 25
    Xs, ds, truth, bad = _photos(rng, m)
    photo = np.concatenate([np.full(len(x), i) for i, x in enumerate(Xs)])
    perm = rng.permutation(len(photo))  # marks of all photos mixed
    X, d = np.concatenate(Xs)[perm], np.concatenate(ds)[perm]
    out = resection.resect_many(X, d, photo[perm], np.full(m, 1e-3), min_points=4)
    offs = np.r_[0, np.cumsum([len(x) for x in Xs])]
    for i, (res, (R, X0)) in enumerate(zip(out, truth)):
        assert res.ok, res.message
        assert np.linalg.norm(rotation.log_so3(res.R @ R.T)) < 1e-3
        assert np.linalg.norm(res.X0 - X0) < 0.05
        mine = np.flatnonzero(photo[perm] == i)  # the photo's marks, in the given order
        given = np.zeros(len(Xs[i]), bool)
        given[perm[mine] - offs[i]] = res.inliers
        assert np.all(given == ~bad[i])
        one = resection.resect(Xs[i], ds[i], th=1e-3, min_points=4)  # a photo alone: the same answer
        assert np.all(one.inliers == ~bad[i])


def test_resect_many_says_why_a_photo_fails():
    rng = np.random.default_rng(6)
    Xs, ds, _, _ = _photos(rng, 2, outliers=0.0)
    X = np.concatenate([Xs[0][:3], Xs[1]])
    d = np.concatenate([ds[0][:3], rng.normal(size=ds[1].shape) * [0.3, 0.3, 0] + [0, 0, -1]])
    photo = np.r_[np.zeros(3, int), np.ones(len(Xs[1]), int)]
    few, noise = resection.resect_many(X, d, photo, np.full(2, 1e-3), min_points=4)
    assert not few.ok and "only 3 marks" in few.message
    assert not noise.ok and "agree with any orientation" in noise.message


def test_sample_triples_are_distinct_and_cover_the_set():
    g = np.random.default_rng(0)
    n = np.array([3, 4, 10, 1000])
    s = resection.sample_triples(n, 5000, g)
    assert np.all(s >= 0) and np.all(s < n[:, None, None])
    assert np.all((s[..., 0] != s[..., 1]) & (s[..., 0] != s[..., 2]) & (s[..., 1] != s[..., 2]))
    counts = np.bincount(s[2].ravel(), minlength=10)  # uniform over the ten elements
    assert counts.min() > 0.8 * counts.mean() and counts.max() < 1.2 * counts.mean()


def test_closed_form_eigenvalue_and_solve_of_symmetric_3x3():
    g = np.random.default_rng(3)
    B = g.normal(size=(2000, 3, 3))
    A = B @ B.transpose(0, 2, 1)
    A[:5] = np.eye(3) * 2.0  # repeated eigenvalues
    A[5:10] = np.diag([1.0, 1.0, 1e-6])  # nearly singular (rays at a narrow angle)
    el = (A[:, 0, 0], A[:, 1, 1], A[:, 2, 2], A[:, 0, 1], A[:, 0, 2], A[:, 1, 2])
    lmin = intersection.smallest_eigenvalue(*el)
    ref = np.linalg.eigvalsh(A)[:, 0]
    assert np.abs(lmin - ref).max() < 1e-12 * np.abs(A).max()
    b = g.normal(size=(2000, 3))
    x = intersection.solve_symmetric(*el, b)
    assert np.abs(x - np.linalg.solve(A, b[..., None])[..., 0]).max() < 1e-8 * np.abs(x).max()
