"""Measurements with standard deviations from the joint covariance (solver/measure.py)
on the bundled sample: the joint blocks against the adjustment's own point blocks and
against the dense formula, the distance's standard deviation against the spread of 30
noise redraws of the marks, and the `measure` command line on a solve's result JSON."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from solver import measure
from solver.adjustment.bundle import adjust
from solver.io.tables import read_project
from solver.pipeline import solve
from measure_support import true_marks
from solver.project import Marks, ProjectError

#: neighbouring tie points (box top; plate) whose errors are strongly correlated
NEAR_PAIRS = (("30", "31"), ("2", "3"))
REDRAWS = 30
SEED = 7


@pytest.fixture(scope="module", params=[False, True], ids=["control", "free"])
def solved(request, sample_dir):
    P = read_project(sample_dir)
    return solve(P, no_control=request.param)


def test_joint_blocks_are_the_adjustments_point_blocks(solved):
    """The diagonal 3x3 blocks of the joint covariance of every point are the
    adjustment's own (precision.py, independent code), in the control datum and
    after the S-transformation of the free network."""
    r = solved
    pts = np.flatnonzero(r.point_ok)
    C = measure.precision_of(r).covariance_of(pts)
    D = np.array([C[3 * a:3 * a + 3, 3 * a:3 * a + 3] for a in range(len(pts))])
    scale = np.nanmax(np.abs(r.xyz_cov[pts]))
    assert np.nanmax(np.abs(D - r.xyz_cov[pts])) < 1e-9 * scale
    assert ("inner" in r.datum) == measure.precision_of(r).problem.datum.inner


def test_cross_blocks_match_the_dense_formula(solved):
    """Q_jk = U_j^-1 delta_jk + Y_j^T Q_rr Y_k, from the dense Y of the elimination
    (minimal datum, before any S-transformation)."""
    pr = measure.precision_of(solved)
    prob, cov, st = pr.problem, pr.covariance, pr.problem.st
    e = prob.e_points
    Yd = st.dense_points(cov.Yp, cov.Yc)
    Q = Yd.T @ cov.Q1 @ Yd
    for a in range(len(e)):
        Q[3 * a:3 * a + 3, 3 * a:3 * a + 3] += cov.Uinv[a]
    fx = prob.pt_fixed_e.reshape(-1)
    Q[fx], Q[:, fx] = 0.0, 0.0
    H = np.zeros((prob.project.n_points, 3, 3 * len(e)))
    for a, j in enumerate(e):
        H[j, :, 3 * a:3 * a + 3] = np.eye(3)
    Z = pr._solve(H)[e].reshape(Q.shape)
    assert np.max(np.abs(Z - Q)) < 1e-9 * np.max(np.abs(Q))


def test_distance_std_agrees_with_the_spread_of_noise_redraws(sample_dir, sample_truth):
    """30 redraws of the marks (true projections + N(0, sigma_px)): the spread of
    a distance between neighbouring points about its true value agrees with its
    standard deviation within 15 %, and ignoring the correlation would not."""
    P = read_project(sample_dir)
    ideal, txyz = true_marks(P, sample_truth)
    g = np.random.default_rng(SEED)
    m = P.marks
    start = solve(P.with_marks(Marks(m.photo, m.point, ideal, m.sigma_px)), blunders=False)
    d = {p: [] for p in NEAR_PAIRS}
    pred = {p: [] for p in NEAR_PAIRS}
    for _ in range(REDRAWS):
        Pn = P.with_marks(Marks(m.photo, m.point, ideal + g.normal(0.0, 1.0, ideal.shape) * m.sigma_px[:, None],
                                m.sigma_px))
        r = adjust(Pn, start, blunders=False)
        assert r.converged
        M = measure.Measurer.of_result(r)
        for p in NEAR_PAIRS:
            me = M.distance(*p)
            d[p].append(me.value)
            # the a-priori scale (sigma0 = 1: the noise is what sigma_px says)
            pred[p].append((me.std / r.sigma0, me.std_uncorrelated / r.sigma0))
    for p in NEAR_PAIRS:
        true = np.linalg.norm(txyz[P.point_index(p[0])] - txyz[P.point_index(p[1])])
        spread = np.sqrt(np.mean((np.array(d[p]) - true) ** 2))
        joint, naive = np.mean(pred[p], axis=0)
        assert spread == pytest.approx(joint, rel=0.15), p
        assert naive > 1.3 * joint, p  # the correlation matters


def test_angle_and_plane_distance(solved, sample_truth):
    M = measure.Measurer.of_result(solved)
    if "inner" not in solved.datum:  # the corners are fixed control: exact
        a = M.angle("1", "7", "29")
        assert a.value == pytest.approx(90.0, abs=1e-9) and a.std == pytest.approx(0.0, abs=1e-9)
    a = M.angle("2", "9", "10")  # tie points of the plate: a right angle
    assert a.value == pytest.approx(90.0, abs=4 * a.std + 1e-3) and a.std > 0
    pd = M.plane_distance("15", ("2", "3", "9", "10", "24"))
    assert abs(pd.value) < 4 * pd.std and pd.std > 0  # 15 lies on the plate
    box = M.plane_distance("34", ("2", "3", "9", "10", "24"))  # the top of box A, 0.12 m above the plate
    assert box.value == pytest.approx(0.12, abs=4 * box.std + 2e-4)
    with pytest.raises(ProjectError, match="not in the project"):
        M.distance("1", "nope")
    with pytest.raises(ProjectError, match="needs at least 4"):
        M.plane_distance("1", ("2", "3"))
    with pytest.raises(ProjectError, match="twice"):
        M.distance("2", "2")


def _run(*args, cwd):
    return subprocess.run([sys.executable, "-m", "solver", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=300)


def test_command_line_rebuilds_the_covariance_from_the_result_json(tmp_path, sample_dir, repo):
    proj = tmp_path / "sample"
    shutil.copytree(sample_dir, proj, ignore=shutil.ignore_patterns("photos"))
    out = tmp_path / "r.json"
    p = _run("solve", str(proj), "-o", str(out), cwd=repo)
    assert p.returncode == 0, p.stderr
    data = json.loads(out.read_text())
    assert data["measure"]["project_dir"] == str(proj) and data["measure"]["control"] is True
    p = _run("measure", str(out), "--distance", "30", "31", "--angle", "2", "9", "10",
             "--plane-distance", "34", "2", "3", "9", "10", "--json", cwd=repo)
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout)["measurements"]
    live = measure.Measurer.of_result(solve(read_project(proj)))
    want = [live.distance("30", "31"), live.angle("2", "9", "10"), live.plane_distance("34", ("2", "3", "9", "10"))]
    for g_, w in zip(got, want):
        assert g_["value"] == pytest.approx(w.value, rel=1e-9, abs=1e-12)
        assert g_["std"] == pytest.approx(w.std, rel=1e-6)
    p = _run("measure", str(out), "--distance", "30", "31", cwd=repo)
    assert p.returncode == 0 and p.stdout.startswith("distance 30-31: 0.1099")
    # bad input: exit 2 with a message naming what is wrong
    p = _run("measure", str(out), "--distance", "30", "nope", cwd=repo)
    assert p.returncode == 2 and "'nope'" in p.stderr
    marks = (proj / "marks.csv").read_text().splitlines()
    x = marks[5].split(",")
    x[2] = str(float(x[2]) + 0.5)
    (proj / "marks.csv").write_text("\n".join(marks[:5] + [",".join(x)] + marks[6:]) + "\n")
    p = _run("measure", str(out), "--distance", "30", "31", cwd=repo)
    assert p.returncode == 2 and "changed since" in p.stderr
    approx = tmp_path / "a.json"
    assert _run("solve", str(proj), "--approx-only", "-o", str(approx), cwd=repo).returncode == 0
    p = _run("measure", str(approx), "--distance", "30", "31", cwd=repo)
    assert p.returncode == 2 and "not the result of a bundle adjustment" in p.stderr
