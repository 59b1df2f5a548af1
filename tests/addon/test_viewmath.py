"""The Image Editor <-> pixel frame conversions and marking logic (addon.viewmath,
no bpy): a View2D is emulated by a per-axis scale and offset."""
import numpy as np

from addon import viewmath as vm


def fake_view2d(zoom, pan, region_size, size):
    """region_to_view of an Image Editor showing an image of ``size`` at ``zoom``
    (screen px per image px), its centre ``pan`` (image px from the image centre)
    in the middle of the region."""
    w, h = size
    rw, rh = region_size

    def region_to_view(x, y):
        # region centre shows image point (w/2 + pan_x, h/2 + pan_y) in bottom-up image px
        ix = w / 2 + pan[0] + (x - rw / 2) / zoom
        iy = h / 2 + pan[1] + (y - rh / 2) / zoom
        return ix / w, iy / h
    return region_to_view


def test_uv_pixel_frame_corners():
    size = (4000, 3000)
    # the image's bottom-left corner in UV is the pixel frame's (0, 3000): y points down
    assert np.allclose(vm.uv_to_px([0, 0], size), [0, 3000])
    assert np.allclose(vm.uv_to_px([1, 1], size), [4000, 0])
    # the centre of the top-left pixel
    assert np.allclose(vm.px_to_uv([0.5, 0.5], size), [0.5 / 4000, 1 - 0.5 / 3000])
    xy = np.random.default_rng(0).uniform(0, 4000, (10, 2))
    assert np.allclose(vm.uv_to_px(vm.px_to_uv(xy, size), size), xy)


def test_view_map_round_trip_and_subpixel_at_high_zoom():
    size = (6000, 4000)
    r2v = fake_view2d(zoom=16.0, pan=(123.4, -56.7), region_size=(1200, 900), size=size)
    m = vm.ViewMap(r2v, size)
    # the region centre shows (w/2 + pan_x, h/2 - pan_y) in the pixel frame (y down)
    assert np.allclose(m.region_to_px([600, 450]), [3000 + 123.4, 2000 + 56.7])
    # one screen pixel is 1/16 image pixel: clicks resolve 0.0625 px
    d = m.region_to_px([601, 451]) - m.region_to_px([600, 450])
    assert np.allclose(d, [1 / 16, -1 / 16])
    assert np.isclose(m.px_per_region_px(), 1 / 16)
    pts = np.random.default_rng(1).uniform(0, 1000, (20, 2))
    assert np.allclose(m.px_to_region(m.region_to_px(pts)), pts)


def test_view_map_zoomed_out():
    size = (6000, 4000)
    r2v = fake_view2d(zoom=0.125, pan=(0, 0), region_size=(1000, 800), size=size)
    m = vm.ViewMap(r2v, size)
    # the image's top-left corner appears left of and above the region centre
    tl = m.px_to_region([0, 0])
    assert np.allclose(tl, [500 - 3000 * 0.125, 400 + 2000 * 0.125])


def test_nearest_within_radius():
    pts = np.array([[10, 10], [50, 50], [np.nan, np.nan]])
    assert vm.nearest(pts, (12, 11), 5) == 0
    assert vm.nearest(pts, (30, 30), 5) == -1
    assert vm.nearest(pts, (49, 52), 5) == 1
    assert vm.nearest(np.zeros((0, 2)), (0, 0), 5) == -1


def test_choose_point_name():
    assert vm.choose_point_name("AUTO", "7", ["1", "2"], "3") == "7"
    assert vm.choose_point_name("AUTO", "2", ["1", "2"], "3") == "3"  # already marked here
    assert vm.choose_point_name("AUTO", "", ["1"], "2") == "2"
    assert vm.choose_point_name("NEXT", "7", [], "3") == "3"
    assert vm.choose_point_name("ACTIVE", "2", ["2"], "3") == "2"


def test_residual_classes_and_segments():
    v = np.array([[0.3, 0.0], [0.0, 1.5], [3.0, 4.0]])
    assert vm.residual_class(v, 0.5).tolist() == [0, 1, 2]  # 0.6, 3 and 10 sigma
    a, b = vm.residual_segments([[100, 100]] * 3, v, 10.0)
    assert np.allclose(b[2], [70, 60])  # toward the computed position mark - v, ten times longer


def test_polyline_segments():
    seg = vm.polyline_segments([np.array([[0, 0], [1, 0], [2, 1]]), np.array([[5, 5]])])
    assert seg.tolist() == [[0, 0], [1, 0], [1, 0], [2, 1]]
    assert vm.polyline_segments([]).shape == (0, 2)
