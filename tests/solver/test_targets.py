"""Sub-pixel target and corner refinement on synthetic, area-sampled images
with known sub-pixel centres (solver.sensor.targets)."""
import numpy as np
import pytest

from solver.sensor import targets

SS = 16  # supersampling per pixel side: the rendered grey value is the covered area


def render(inside, w=48, h=40, ss=SS, bright=0.9, dark=0.1):
    """Area-sampled image of the region ``inside(x, y)`` (pixel frame, y down)."""
    t = (np.arange(ss) + 0.5) / ss
    xs = (np.arange(w)[:, None] + t[None, :]).ravel()
    ys = (np.arange(h)[:, None] + t[None, :]).ravel()
    X, Y = np.meshgrid(xs, ys)
    cover = inside(X, Y).astype(float).reshape(h, ss, w, ss).mean(axis=(1, 3))
    return dark + (bright - dark) * cover


def ellipse(cx, cy, a, b, ang):
    ca, sa = np.cos(ang), np.sin(ang)

    def inside(x, y):
        u = (x - cx) * ca + (y - cy) * sa
        v = -(x - cx) * sa + (y - cy) * ca
        return (u / a) ** 2 + (v / b) ** 2 <= 1
    return inside


@pytest.mark.parametrize("cx,cy,r", [(20.3, 18.77, 5.0), (24.5, 20.5, 3.2), (21.91, 19.04, 8.4)])
def test_bright_disc_centre(cx, cy, r):
    img = render(ellipse(cx, cy, r, r, 0.0))
    res = targets.refine_blob(img, (cx + 1.6, cy - 1.2), radius_px=14)
    assert res.ok, res.message
    assert np.hypot(*(res.xy_px - (cx, cy))) < 0.05
    a, b, _ = res.shape
    assert abs(a - r) < 0.2 and abs(b - r) < 0.2


def test_dark_ellipse_on_bright_background_auto_polarity():
    cx, cy = 23.37, 19.62
    img = render(ellipse(cx, cy, 7.5, 4.0, np.radians(30)), bright=0.2, dark=0.85)  # blob dark
    res = targets.refine_blob(img, (cx - 1.0, cy + 0.8), radius_px=14)
    assert res.ok, res.message
    assert np.hypot(*(res.xy_px - (cx, cy))) < 0.05
    a, b, ang = res.shape
    assert abs(a - 7.5) < 0.2 and abs(b - 4.0) < 0.2
    assert abs(np.degrees(ang) % 180 - 30) < 2.0


def test_blob_larger_than_window_grows_it():
    cx, cy = 30.2, 30.7
    img = render(ellipse(cx, cy, 9.0, 9.0, 0), w=64, h=64)
    res = targets.refine_blob(img, (cx, cy), radius_px=6)
    assert res.ok, res.message
    assert np.hypot(*(res.xy_px - (cx, cy))) < 0.05


def test_blob_with_noise_is_still_close():
    rng = np.random.default_rng(1)
    cx, cy = 22.64, 21.18
    img = render(ellipse(cx, cy, 5.5, 5.5, 0)) + rng.normal(0, 0.03, (40, 48))
    res = targets.refine_blob(img, (cx + 2, cy + 1), radius_px=14)
    assert res.ok, res.message
    assert np.hypot(*(res.xy_px - (cx, cy))) < 0.1


def test_blob_refused_on_flat_image():
    res = targets.refine_blob(np.full((30, 30), 0.5), (15, 15))
    assert not res.ok and "contrast" in res.message
    assert np.allclose(res.xy_px, (15, 15))


def quadrant(cx, cy, ang):
    """An L-corner: the quarter plane between directions ang and ang + 90 deg."""
    ca, sa = np.cos(ang), np.sin(ang)

    def inside(x, y):
        u = (x - cx) * ca + (y - cy) * sa
        v = -(x - cx) * sa + (y - cy) * ca
        return (u >= 0) & (v >= 0)
    return inside


def checker(cx, cy, ang):
    ca, sa = np.cos(ang), np.sin(ang)

    def inside(x, y):
        u = (x - cx) * ca + (y - cy) * sa
        v = -(x - cx) * sa + (y - cy) * ca
        return (u >= 0) == (v >= 0)
    return inside


@pytest.mark.parametrize("cx,cy,deg", [(20.37, 19.81, 0.0), (24.5, 20.5, 17.0), (23.12, 18.66, 38.0)])
def test_x_corner(cx, cy, deg):
    img = render(checker(cx, cy, np.radians(deg)))
    res = targets.refine_corner(img, (cx + 1.7, cy - 1.4))
    assert res.ok, res.message
    assert np.hypot(*(res.xy_px - (cx, cy))) < 0.05


@pytest.mark.parametrize("cx,cy,deg", [(20.37, 19.81, 10.0), (24.73, 20.28, 55.0), (22.5, 20.0, 0.0),
                                       (21.08, 19.33, 80.0)])
def test_l_corner(cx, cy, deg):
    img = render(quadrant(cx, cy, np.radians(deg)))
    res = targets.refine_corner(img, (cx - 1.2, cy + 1.1))
    assert res.ok, res.message
    assert np.hypot(*(res.xy_px - (cx, cy))) < 0.05


def test_corner_refused_on_straight_edge():
    img = render(lambda x, y: x > 20.3)
    res = targets.refine_corner(img, (20.0, 20.0))
    assert not res.ok and "edge" in res.message


def test_conic_fit_recovers_ellipse():
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    a, b, ang, c = 30.0, 12.0, 0.4, np.array([1000.5, 700.25])
    pts = np.column_stack([a * np.cos(t), b * np.sin(t)]) @ np.array(
        [[np.cos(ang), np.sin(ang)], [-np.sin(ang), np.cos(ang)]]) + c
    conic = targets.fit_conic(pts)
    assert np.allclose(targets.conic_centre(conic), c, atol=1e-8)
    aa, bb, angle = targets.conic_axes(conic)
    assert np.allclose([aa, bb], [a, b], atol=1e-8)
    assert abs((angle - ang + np.pi / 2) % np.pi - np.pi / 2) < 1e-8


def test_sample_bilinear_pixel_centres():
    img = np.arange(12, dtype=float).reshape(3, 4)
    assert targets.sample_bilinear(img, np.array([0.5, 0.5])) == 0
    assert targets.sample_bilinear(img, np.array([3.5, 2.5])) == 11
    assert targets.sample_bilinear(img, np.array([1.0, 0.5])) == 0.5  # halfway along x
    assert targets.sample_bilinear(img, np.array([0.5, 1.5])) == 4  # one row down = +y
    assert np.isnan(targets.sample_bilinear(img, np.array([0.2, 0.5])))
