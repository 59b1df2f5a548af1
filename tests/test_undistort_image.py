"""Resampling a photo into its ideal image (solver.undistort_image), against the camera model."""
import numpy as np
import pytest

from solver import camera as cm
from solver import simulate
from solver import undistort_image as U


def _camera(**params):
    return simulate.default_camera(width_px=600, height_px=400, pixel_mm=0.01, c=8.0, **params)


DISTORTED = dict(k1=-2e-3, k2=1e-5, p1=1e-4, p2=-5e-5, x0=0.05, y0=-0.03, b1=1e-3, b2=5e-4)


def _dots(centres, h, w, sigma=2.0):
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    img = np.zeros((h, w), np.float32)
    for sx, sy in centres:
        img += np.exp(-((xx - sx) ** 2 + (yy - sy) ** 2) / (2 * sigma ** 2))
    return img, xx, yy


def test_a_dot_moves_to_its_undistorted_position():
    cam = _camera(**DISTORTED)
    src = np.array([[560.3, 370.7], [40.2, 30.1], [300.0, 200.0], [120.5, 330.25]])
    img, xx, yy = _dots(src, 400, 600)
    out = U.undistort_image(img, cam)
    want = U.undistort_points_px(src, cam)
    assert np.max(np.linalg.norm(want - src, axis=1)) > 5  # the distortion is visible
    for ex, ey in want:
        m = (xx - ex) ** 2 + (yy - ey) ** 2 < 36
        wsum = out[m].sum()
        got = np.array([(out[m] * xx[m]).sum(), (out[m] * yy[m]).sum()]) / wsum
        assert np.hypot(*(got - (ex, ey))) < 0.05


def test_marks_round_trip_and_match_the_collinearity_model():
    cam = _camera(**DISTORTED)
    xy = np.random.default_rng(1).uniform((0, 0), (600, 400), (50, 2))
    und = U.undistort_points_px(xy, cam)
    assert np.max(np.abs(U.distort_points_px(und, cam) - xy)) < 1e-9
    # the undistorted pixel is the ideal image coordinate plus the principal point
    ideal = cm.undistort(cm.pixel_to_image(xy, cam), cam.params)
    assert np.allclose(cm.pixel_to_image(und, cam), ideal + cam.params[[1, 2]], atol=1e-12)


def test_without_distortion_the_photo_is_unchanged():
    cam = _camera(x0=0.05, y0=-0.03)  # a principal point alone moves no pixel
    assert not U.has_distortion(cam.params)
    img = np.random.default_rng(0).random((400, 600, 3)).astype(np.float32)
    out = U.undistort_image(img, cam)
    assert np.max(np.abs(out - img)) < 1e-5


def test_the_interpolated_map_is_the_exact_map():
    cam = simulate.default_camera(width_px=3000, height_px=2000, pixel_mm=0.008, c=16.0, k1=-4e-4, k2=1e-6,
                                  p1=1e-5, x0=0.05, y0=-0.03, b1=1e-4)
    grid = U._grid_positions(cam, cam.params, 8)
    for r0 in (0, 900, 1744):
        exact = U.source_positions(cam, cam.params, slice(r0, r0 + 256))
        assert np.max(np.abs(U._interpolate_grid(grid, 8, 3000, r0, r0 + 256) - exact)) < 0.005
    assert np.max(np.abs(exact - np.stack(np.meshgrid(np.arange(3000) + 0.5,
                                                       np.arange(1744, 2000) + 0.5), -1))) > 50


def test_size_mismatch_is_refused():
    with pytest.raises(ValueError, match="600 x 400"):
        U.undistort_image(np.zeros((10, 10)), _camera(**DISTORTED))
