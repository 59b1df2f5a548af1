"""Predictions and epipolar curves (solver.geometry.epipolar) on noise-free synthetic
networks with known truth: they must pass through the true marks."""
import numpy as np
import pytest

from solver.geometry import epipolar
from solver import simulate
from solver.result import Result


def truth_result(project, truth):
    m, n = project.n_photos, project.n_points
    return Result(project=project, camera_params=np.asarray(truth["camera_params"], float),
                  R=np.asarray(truth["R"], float), X0=np.asarray(truth["X0"], float),
                  xyz=np.asarray(truth["xyz"], float), photo_ok=np.ones(m, bool), point_ok=np.ones(n, bool))


@pytest.fixture(scope="module")
def ring():
    # distortion k1 = -2e-4 mm^-2 etc.: the epipolar curves are visibly bent
    project, truth = simulate.ring_network(n_photos=8, n_points=40, sigma_px=0.0, rng=3)
    return project, truth, truth_result(project, truth)


def test_predictions_equal_noise_free_marks(ring):
    project, truth, res = ring
    M = project.marks
    for i in range(project.n_photos):
        j, xy = epipolar.predictions(res, i, include_marked=True)
        on = M.photo == i
        want = dict(zip(M.point[on], M.xy_px[on]))
        assert set(want) <= set(j)  # every marked point is predicted (visible)
        got = dict(zip(j, xy))
        err = max(np.hypot(*(got[k] - want[k])) for k in want)
        assert err < 1e-6


def test_predictions_leave_out_marked_points(ring):
    project, truth, res = ring
    M = project.marks
    # drop half the marks of photo 0: exactly those points come back as predictions
    on = np.flatnonzero(M.photo == 0)
    drop = on[::2]
    keep = np.ones(len(M), bool)
    keep[drop] = False
    p2 = project.with_marks(M.subset(keep))
    res2 = truth_result(p2, truth)
    j, xy = epipolar.predictions(res2, 0)
    assert set(j) >= set(M.point[drop])
    assert not set(j) & set(p2.marks.point[p2.marks.photo == 0])
    for t in drop:
        k = list(j).index(M.point[t])
        assert np.hypot(*(xy[k] - M.xy_px[t])) < 1e-6


def test_prediction_behind_camera_is_not_visible():
    cam = simulate.default_camera()
    R = np.eye(3)  # looking along -z from the origin
    xy, vis = epipolar.predict_px(cam, R, np.zeros(3), [[0, 0, -10.0], [0, 0, 10.0], [100, 0, -1.0]])
    assert vis.tolist() == [True, False, False]  # in front; behind; in front but off the image
    assert np.allclose(xy[0], (cam.width_px / 2, cam.height_px / 2))
    assert np.all(np.isnan(xy[1]))


def test_epipolar_curve_passes_through_the_true_mark(ring):
    project, truth, res = ring
    M = project.marks
    worst, n = 0.0, 0
    for t in np.flatnonzero(M.photo == 0)[:15]:
        j = M.point[t]
        for b in range(1, project.n_photos):
            hit = np.flatnonzero((M.photo == b) & (M.point == j))
            if len(hit) == 0:
                continue
            curves = epipolar.epipolar_of_mark(res, t, b, samples=256)
            assert curves, f"no epipolar curve of mark {t} on photo {b}"
            worst = max(worst, epipolar.line_distance_px(curves, M.xy_px[hit[0]]))
            n += 1
    assert n > 30
    assert worst < 0.02  # chords of a 256-sample curve through the distorted image


def test_epipolar_curve_is_bent_by_distortion_and_straight_without(ring):
    project, truth, res = ring
    t = int(np.flatnonzero(project.marks.photo == 0)[0])

    def sag(res_):
        curves = epipolar.epipolar_of_mark(res_, t, 3)
        pts = np.concatenate(curves)
        a, b = pts[0], pts[-1]
        n = np.array([a[1] - b[1], b[0] - a[0]]) / np.linalg.norm(b - a)
        return np.max(np.abs((pts - a) @ n))

    assert sag(res) > 1.0  # k1 bends it by pixels
    straight = truth_result(project, {**truth, "camera_params": truth["camera_params"] * [1, 0, 0, 0, 0, 0, 0, 0,
                                                                                          0, 0]})
    assert sag(straight) < 1e-6


def test_epipolar_depth_range_limits_the_curve(ring):
    project, truth, res = ring
    M = project.marks
    t = int(np.flatnonzero(M.photo == 0)[0])
    j = M.point[t]
    b = int(next(i for i in range(1, project.n_photos) if np.any((M.photo == i) & (M.point == j))))
    depth = np.linalg.norm(truth["xyz"][j] - truth["X0"][0])
    full = np.concatenate(epipolar.epipolar_of_mark(res, t, b))
    short = epipolar.epipolar_of_mark(res, t, b, depth_range=(0.9 * depth, 1.1 * depth))
    mark_b = M.xy_px[(M.photo == b) & (M.point == j)][0]
    assert epipolar.line_distance_px(short, mark_b) < 0.02
    pts = np.concatenate(short)
    extent = lambda p: np.max(np.linalg.norm(p - p[0], axis=1))  # noqa: E731
    assert extent(pts) < 0.5 * extent(full)


def test_ray_points_at_the_object_point(ring):
    project, truth, res = ring
    M = project.marks
    t = 5
    i, j = M.photo[t], M.point[t]
    cam = project.cameras[project.photos[i].camera]
    o, d = epipolar.ray(cam, truth["R"][i], truth["X0"][i], M.xy_px[t], truth["camera_params"][0])
    v = truth["xyz"][j] - o
    assert np.linalg.norm(np.cross(d, v / np.linalg.norm(v))) < 1e-9
    assert d @ v > 0
