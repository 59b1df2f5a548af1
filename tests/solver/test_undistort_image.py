"""Resampling a photo into its ideal image (solver.sensor.undistort), against the camera model."""
import numpy as np
import pytest

from solver.sensor import camera as cm
from solver import simulate
from solver.sensor import undistort as U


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
    for r0 in (0, 900, 1744):
        exact = U.source_positions(cam, cam.params, slice(r0, r0 + 256))
        # what undistort_image samples with (float32 displacements on the 8 px grid)
        assert np.max(np.abs(U._map_rows(cam, cam.params, r0, r0 + 256) - exact)) < 0.005
        # and the exact map with step 1 (only float32 rounding of the displacements)
        assert np.max(np.abs(U._map_rows(cam, cam.params, r0, r0 + 256, step=1) - exact)) < 1e-4
    assert np.max(np.abs(exact - np.stack(np.meshgrid(np.arange(3000) + 0.5,
                                                       np.arange(1744, 2000) + 0.5), -1))) > 50


def test_a_strong_distortion_gets_a_finer_map_grid():
    """18 px of distortion on a 600 px photo bends the map too much for an 8 px grid."""
    cam = _camera(k1=-4e-3, k2=2e-5, p1=2e-4, p2=-1e-4, x0=0.05, y0=-0.03, b1=1e-3, b2=5e-4)
    exact = U.source_positions(cam, cam.params)
    coarse = U._interpolate_grid(U._grid_positions(cam, cam.params, 8), 8, 600, 0, 400)
    assert np.max(np.abs(coarse - exact)) > U.MAP_TOLERANCE_PX  # a fixed 8 px grid would fail
    assert U._DisplacementMap(cam, cam.params, 8).step < 8
    assert np.max(np.abs(U._map_rows(cam, cam.params, 0, 400) - exact)) < U.MAP_TOLERANCE_PX


@pytest.mark.parametrize("dtype", [np.float32, np.uint8])
@pytest.mark.parametrize("shape", [(400, 600, 3), (400, 600), (400, 600, 1)])
def test_the_resampled_photo_is_the_photo_sampled_on_the_exact_map(dtype, shape):
    """Blocks, borders and fill of the fast path against sample_bilinear on the exact map:
    corners sample outside the photo (fill), edges are clamped."""
    cam = _camera(k1=-4e-3, k2=2e-5, p1=2e-4, p2=-1e-4, x0=0.05, y0=-0.03, b1=1e-3, b2=5e-4)
    g = np.random.default_rng(2)
    img = (g.random(shape) * 255).astype(dtype)
    pos = U.source_positions(cam, cam.params)
    want = U.sample_bilinear(img, pos, fill=-7.0)
    assert np.mean(want == -7.0) > 0.005  # some pixels are outside the photo
    # pixels whose source is within the map's error (0.005 px) of the photo's border
    x, y = pos[..., 0], pos[..., 1]
    on_border = np.minimum(np.minimum(np.abs(x), np.abs(x - 600)), np.minimum(np.abs(y), np.abs(y - 400))) < 0.005
    for block_rows in (None, 37, 400):
        got = U.undistort_image(img, cam, fill=-7.0, block_rows=block_rows)
        assert got.dtype == np.float32 and got.shape == img.shape
        differ = (got == -7.0) != (want == -7.0)
        assert np.all(on_border[differ.reshape(400, 600, -1).any(-1)])
        both = (got != -7.0) & (want != -7.0)
        # 0.005 px of map error on a random image (gradients up to 255 / px in x and y)
        assert np.max(np.abs(got - want)[both]) < 255 * 0.005 * 2
        exact = U.undistort_image(img, cam, fill=-7.0, block_rows=block_rows, step=1)
        assert np.array_equal(exact == -7.0, want == -7.0)
        assert np.max(np.abs(exact - want)) < 0.01


def test_size_mismatch_is_refused():
    with pytest.raises(ValueError, match="600 x 400"):
        U.undistort_image(np.zeros((10, 10)), _camera(**DISTORTED))
