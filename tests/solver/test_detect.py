"""Circular targets in whole photos (solver.sensor.detect) against rendered
photos with known centres: every target found, nothing else, centres to a few
hundredths of a pixel, the eccentricity correction to the image of the circle's
centre, dark and light targets, shading, blur, noise, and the binned path of
large photos."""
import numpy as np
import pytest

from solver.project import Camera
from solver.sensor import camera as cm
from solver.sensor import codes, detect
from targets_support import grid, look_at_plane, match, render, true_centres

CAM = Camera("c", 800, 600, 0.01, cm.param_vector({"c": 12.0}))
DOTS = grid(7, 5, 40.0, 5.0)  # plain dots, mm


def _found(img, T, R, X0, cam=CAM, tol=1.0, **options):
    t = detect.detect(img, **options)
    tr = true_centres(cam, R, X0, T)
    m = match(t.xy_px, tr, tol)
    return t, tr, m


def test_frontal_dots_every_one_found_to_a_few_hundredths():
    R, X0 = look_at_plane(700.0, 0.0, roll_deg=7)
    img = render(CAM, R, X0, DOTS, ss=6)
    t, tr, m = _found(img, DOTS, R, X0)
    assert np.all(m >= 0) and len(t) == len(DOTS)  # all, and nothing else
    err = t.xy_px[m] - tr
    assert np.abs(err).max() < 0.035 and np.sqrt(np.mean(err ** 2)) < 0.015  # sharp edges: pixel locking
    assert np.all(t.dark) and np.all(t.code == 0) and np.all(t.code_state == codes.NO_RING)
    r = 12.0 * 5.0 / 700.0 / 0.01  # the dots' radius in px
    assert np.allclose(t.radius_px, r, rtol=0.02)
    assert np.all((t.quality > 0.7) & (t.quality <= 1.0))
    assert np.all((t.sigma_px >= detect.SIGMA_FLOOR_PX) & (t.sigma_px < 0.06))


@pytest.mark.parametrize("tilt,blur,noise", [(35, 0.7, 0.01), (60, 1.2, 0.02)])
def test_oblique_blurred_noisy_dots_and_the_eccentricity_correction(tilt, blur, noise):
    R, X0 = look_at_plane(650.0, tilt, 30, 20)
    img = render(CAM, R, X0, DOTS, ss=5, blur_px=blur, noise=noise, rng=tilt)
    t, tr, m = _found(img, DOTS, R, X0)
    inside = (tr > 15).all(1) & (tr < (CAM.width_px - 15, CAM.height_px - 15)).all(1)
    assert np.all(m[inside] >= 0)
    assert len(t) == np.sum(m >= 0)  # nothing that is not a target
    assert np.abs(t.xy_px[m[inside]] - tr[inside]).max() < 0.1
    # the two possible planes of each circle: one of them is the true one
    normal = R @ np.array([0.0, 0.0, 1.0])
    cand = detect.circle_normals(t.edges_px[m[inside]], CAM, CAM.params)
    angle = np.degrees(np.arccos(np.clip(np.abs(cand @ normal), 0, 1))).min(axis=1)
    assert np.median(angle) < 1.0 and angle.max() < 4.0
    # with the plane known, the centre moves to the image of the circle's centre
    xy = detect.corrected_centres(t.edges_px[m[inside]], CAM, CAM.params, np.tile(normal, (inside.sum(), 1)))
    corrected = np.abs(xy - tr[inside])
    ellipse_rms = np.sqrt(np.mean((t.xy_px[m[inside]] - tr[inside]) ** 2))
    assert np.sqrt(np.mean(corrected ** 2)) < min(0.7 * ellipse_rms, 0.025)
    assert corrected.max() < 0.04 + 2 * noise


def test_corrected_centres_undo_the_lens_distortion_of_the_edges():
    cam = Camera("c", 800, 600, 0.01, cm.param_vector({"c": 12.0, "k1": -1.5e-3, "k2": 2e-5, "p1": 2e-5}))
    R, X0 = look_at_plane(650.0, 45, 200, 0)
    img = render(cam, R, X0, DOTS, ss=6)
    t, tr, m = _found(img, DOTS, R, X0, cam)
    inside = (tr > 15).all(1) & (tr < (cam.width_px - 15, cam.height_px - 15)).all(1)
    normal = np.tile(R @ np.array([0.0, 0.0, 1.0]), (inside.sum(), 1))
    xy = detect.corrected_centres(t.edges_px[m[inside]], cam, cam.params, normal)
    assert np.abs(xy - tr[inside]).max() < 0.03


def test_light_dots_on_a_dark_ground_and_polarity():
    R, X0 = look_at_plane(700.0, 20, 10)
    img = render(CAM, R, X0, DOTS, ss=6, light=0.08, dark=0.85, noise=0.01)  # "dark" is the dots' grey
    t, tr, m = _found(img, DOTS, R, X0)
    assert np.all(m >= 0) and not np.any(t.dark)
    assert np.abs(t.xy_px[m] - tr).max() < 0.05
    assert len(detect.detect(img, polarity="dark")) == 0
    assert len(detect.detect(img, polarity="bright")) == len(DOTS)


def test_small_saturated_retro_reflective_blobs():
    T = grid(9, 7, 30.0, 2.0)  # radius 3 px
    R, X0 = look_at_plane(800.0, 25, 40)
    img = np.clip(1.6 * render(CAM, R, X0, T, ss=6, light=0.05, dark=1.0, blur_px=0.9, noise=0.01), 0, 1)
    t, tr, m = _found(img, T, R, X0)
    assert np.mean(m >= 0) == 1.0
    assert np.sqrt(np.mean((t.xy_px[m] - tr) ** 2)) < 0.08


def test_shaded_ground_gives_no_false_region():
    """A strong illumination ramp: the paper at one end is darker than the middle
    between the dots and the paper at the other end (camcal's photo 5)."""
    R, X0 = look_at_plane(700.0, 0.0)
    img = render(CAM, R, X0, DOTS, ss=4, light=1.0, dark=0.0)
    ramp = np.linspace(0.35, 1.0, CAM.width_px)[None, :]
    img = 0.05 + img * ramp * 0.9
    t, tr, m = _found(img, DOTS, R, X0)
    assert np.all(m >= 0) and len(t) == len(DOTS)
    assert np.abs(t.xy_px[m] - tr).max() < 0.05


def test_squares_arcs_and_lines_are_not_targets():
    h, w = 300, 400
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    img = np.full((h, w), 0.9)
    img[40:60, 40:60] = 0.1  # a square
    img[40:52, 100:150] = 0.1  # a bar
    r = np.hypot(xx - 250, yy - 150)
    a = np.arctan2(yy - 150, xx - 250)
    img[(r > 30) & (r < 42) & (a > 0) & (a < 1.4)] = 0.1  # an arc
    img[200:203, 20:380] = 0.1  # a line
    img[(xx - 330) ** 2 + (yy - 60) ** 2 < 12 ** 2] = 0.1  # and one dot
    t = detect.detect(img)
    assert len(t) == 1 and np.allclose(t.xy_px[0], (330, 60), atol=0.1)


def test_nothing_on_flat_or_noisy_images():
    assert len(detect.detect(np.full((200, 300), 0.5))) == 0
    assert len(detect.detect(np.random.default_rng(0).normal(0.5, 0.05, (200, 300)))) == 0


def test_colour_and_integer_images():
    R, X0 = look_at_plane(700.0, 10)
    img = render(CAM, R, X0, DOTS, ss=4)
    rgb = np.clip(np.rint(np.stack([img, img, img, np.ones_like(img)], -1) * 255), 0, 255).astype(np.uint8)
    t, tr, m = _found(rgb, DOTS, R, X0)
    assert np.all(m >= 0) and np.abs(t.xy_px[m] - tr).max() < 0.05
    with pytest.raises(ValueError):
        detect.detect(img, polarity="grey")


def test_a_large_photo_is_binned_to_find_candidates_and_keeps_full_precision():
    """12 MP (above BIN_ABOVE_PX): candidates on the 2 x 2 binned photo, centres on the full one.
    Drawn by the coverage of each pixel (distance to the edge, clipped), not supersampled."""
    h, w = 3000, 4000
    assert h * w > detect.BIN_ABOVE_PX
    rng = np.random.default_rng(5)
    cx = rng.uniform(30, w - 30, 200)
    cy = rng.uniform(30, h - 30, 200)
    keep = np.ones(200, bool)
    for i in range(200):
        keep[i] = keep[i] and np.all(np.hypot(cx[:i] - cx[i], cy[:i] - cy[i])[keep[:i]] > 40)
    cx, cy = cx[keep], cy[keep]
    rad = rng.uniform(3.0, 9.0, len(cx))
    img = np.full((h, w), 0.85, np.float32)
    for x, y, r in zip(cx, cy, rad):
        x0, x1, y0, y1 = int(x - r - 2), int(x + r + 3), int(y - r - 2), int(y + r + 3)
        yy, xx = np.mgrid[y0:y1, x0:x1] + 0.5
        cover = np.clip(r - np.hypot(xx - x, yy - y) + 0.5, 0, 1)
        img[y0:y1, x0:x1] -= 0.75 * cover
    t = detect.detect(img)
    m = match(t.xy_px, np.column_stack([cx, cy]), 1.0)
    assert np.all(m >= 0) and len(t) == len(cx)
    assert np.abs(t.xy_px[m] - np.column_stack([cx, cy])).max() < 0.05
    assert np.allclose(t.radius_px[m], rad, atol=0.1)
