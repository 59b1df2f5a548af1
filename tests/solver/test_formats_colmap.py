"""COLMAP export read back by our own parser: every point reprojects onto its
undistorted mark, and the undistorted photos show the points where the
pinhole cameras put them."""
import numpy as np
import pytest

from solver import simulate
from solver.io import colmap
from solver.io.images import read_image, write_png
from solver.result import empty_result

from colmap_support import parse_colmap, reproject  # noqa: E402


def small_network(rng=0):
    """Eight photos of 480 x 320 px with strong distortion around 40 points."""
    g = np.random.default_rng(rng)
    cam = simulate.default_camera(width_px=480, height_px=320, pixel_mm=0.02, c=8.0, k1=-2.5e-3, k2=4e-6,
                                  p1=2e-5, p2=-3e-5, x0=0.05, y0=-0.04, b1=2e-4)
    xyz = np.column_stack([g.uniform(0, 1, 40), g.uniform(0, 1, 40), g.uniform(0, 0.2, 40)])
    X0, R = [], []
    for k in range(8):
        az = 2 * np.pi * k / 8
        pos = np.array([0.5, 0.5, 0]) + 1.25 * np.array([np.cos(az) * 0.7, np.sin(az) * 0.7, 0.72])
        X0.append(pos)
        R.append(simulate.look_at(pos, [0.5, 0.5, 0.1], roll_deg=90.0 * (k % 4)))
    P, truth = simulate.build([cam], [0] * 8, np.array(R), np.array(X0), xyz, sigma_px=0.0, rng=g)
    res = empty_result(P)
    res.R, res.X0, res.xyz = truth["R"].copy(), truth["X0"].copy(), truth["xyz"].copy()
    res.photo_ok[:] = True
    res.point_ok[:] = True
    res.used_marks = np.ones(len(P.marks), bool)
    return P, res


def test_quaternion_round_trip():
    g = np.random.default_rng(1)
    for _ in range(50):
        R = cm_rot(g.normal(size=3) * 2)
        assert np.allclose(colmap.quaternion_matrix(colmap.quaternion(R)), R, atol=1e-12)
    for R in (np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])):
        assert np.allclose(colmap.quaternion_matrix(colmap.quaternion(R)), R)


def cm_rot(w):
    from solver.geometry.rotation import exp_so3
    return exp_so3(w)


def test_export_reprojects_onto_undistorted_marks(tmp_path):
    P, res = small_network()
    info = colmap.write_colmap(res, tmp_path, images=False)
    cams, images, points = parse_colmap(tmp_path)
    assert info["points"] == len(points) == P.n_points and len(images) == P.n_photos
    d = reproject(cams, images, points)
    assert len(d) == len(P.marks)
    assert d.max() < 0.3 and d.max() < 1e-6  # noise-free: exact up to the undistortion's iteration
    # the camera centre is where COLMAP puts it: -R^T t
    for iid, im in images.items():
        assert np.allclose(-im["R"].T @ im["t"], res.X0[iid - 1], atol=1e-9)
    # and the distortion was strong: marks moved by pixels
    und = np.concatenate([images[i]["xy"] for i in sorted(images)])
    order = np.lexsort((P.marks.point, P.marks.photo))
    assert np.abs(und - P.marks.xy_px[order]).max() > 5


def test_noisy_marks_keep_their_residuals(tmp_path):
    """With measured (noisy) marks the pinhole reprojection error is exactly the
    residual carried onto the undistorted photo."""
    from solver.sensor.undistort import undistort_points_px
    P, res = small_network()
    true_und = undistort_points_px(P.marks.xy_px, P.cameras[0])
    g = np.random.default_rng(5)
    P.marks.xy_px += g.normal(0, 0.1, P.marks.xy_px.shape)
    expect = np.linalg.norm(undistort_points_px(P.marks.xy_px, P.cameras[0]) - true_und, axis=1)
    colmap.write_colmap(res, tmp_path, images=False)
    cams, images, points = parse_colmap(tmp_path)
    d = reproject(cams, images, points)
    order = [np.flatnonzero((P.marks.photo == iid - 1) & (P.marks.point == pid - 1))[0]
             for pid, p in points.items() for iid, k in p["track"]]
    assert np.allclose(d, expect[order], atol=1e-6)
    assert 0.08 < np.sqrt(np.mean(d ** 2) / 2) < 0.13


def _blob_image(P, res, i, cam):
    """A photo with a Gaussian blob at each point's (distorted) image."""
    h, w = cam.height_px, cam.width_px
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    img = np.full((h, w), 20.0)
    sel = P.marks.photo == i
    for x, y in P.marks.xy_px[sel]:
        img += 220 * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * 1.6 ** 2))
    return np.clip(img, 0, 255).astype(np.uint8)


def test_undistorted_photos_show_points_at_pinhole_projections(tmp_path):
    P, res = small_network()
    cam = P.cameras[0]
    src = tmp_path / "src"
    src.mkdir()
    for i, ph in enumerate(P.photos):
        write_png(src / f"p{i}.png", np.stack([_blob_image(P, res, i, cam)] * 3, -1))
        ph.path = str(src / f"p{i}.png")
    out = tmp_path / "colmap"
    info = colmap.write_colmap(res, out)
    assert info["images"] == P.n_photos and not info["skipped"]
    cams, images, points = parse_colmap(out)
    errors = []
    for iid, im in images.items():
        pix = read_image(out / "images" / im["name"]).astype(float)[..., 0]
        assert pix.shape == (cam.height_px, cam.width_px)
        fx, fy, cx, cy = cams[im["cam"]]["K"]
        for k, pid in enumerate(im["pid"]):
            others = np.delete(im["xy"], k, axis=0)
            if len(others) and np.min(np.linalg.norm(others - im["xy"][k], axis=1)) < 12:
                continue  # blobs that overlap bias a centroid
            xc = im["R"] @ points[pid]["X"] + im["t"]
            u, v = fx * xc[0] / xc[2] + cx, fy * xc[1] / xc[2] + cy
            c, r = int(u), int(v)
            if not (5 <= c < cam.width_px - 5 and 5 <= r < cam.height_px - 5):
                continue
            win = pix[r - 4:r + 5, c - 4:c + 5] - 20.0
            if win.min() < -1:
                continue  # the window reaches beyond the photo (filled black)
            yy, xx = np.mgrid[r - 4:r + 5, c - 4:c + 5] + 0.5
            cen = np.array([(win * xx).sum(), (win * yy).sum()]) / win.sum()
            errors.append(np.linalg.norm(cen - (u, v)))
    assert len(errors) > 100
    worst = max(errors)
    assert worst < 0.3, worst
    # the points took the colour of their blobs
    assert np.mean([p["rgb"][0] for p in points.values()]) > 150


def test_unreadable_photo_is_skipped_not_fatal(tmp_path):
    P, res = small_network()
    P.photos[0].path = str(tmp_path / "missing.png")
    (tmp_path / "bad.jpg").write_bytes(b"\xff\xd8 not really")
    P.photos[1].path = str(tmp_path / "bad.jpg")
    info = colmap.write_colmap(res, tmp_path / "out")
    assert set(info["skipped"]) == {P.photos[i].id for i in range(P.n_photos)}
    assert "missing.png" in info["skipped"][P.photos[0].id]
    assert (tmp_path / "out" / "sparse" / "0" / "points3D.txt").exists()


CAMCAL = __import__("pathlib").Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "camcal"


@pytest.mark.skipif(not (CAMCAL / "marks.csv").exists(), reason=f"shared data not found at {CAMCAL}")
def test_camcal_export(tmp_path):
    """The real calibration: each mark's pinhole reprojection misses its undistorted
    mark by the adjustment's residual (0.16 px sigma0, 87 % of the marks within
    0.3 px); two JPEG photos undistorted through Blender's image reader."""
    from solver.pipeline import solve
    from solver.io.tables import read_project
    r = solve(read_project(CAMCAL))
    reader = None
    try:
        import bpy

        def reader(path):
            if not path.endswith(("21.JPG", "37.JPG")):
                raise ValueError("not read in this test (time)")
            img = bpy.data.images.load(path)
            w, h = img.size
            px = np.empty(w * h * img.channels, np.float32)
            img.pixels.foreach_get(px)
            bpy.data.images.remove(img)
            return (px.reshape(h, w, -1)[::-1, :, :3] * 255).astype(np.uint8)
    except ImportError:
        pass
    info = colmap.write_colmap(r, tmp_path, images=reader is not None, reader=reader)
    cams, images, points = parse_colmap(tmp_path)
    assert len(images) == 21 and len(points) == 100
    d = reproject(cams, images, points)
    v = np.linalg.norm(r.residuals_px[r.used_marks], axis=1)
    n_out = sum(1 for f in r.flagged if f["excluded"])  # the solution leaves its flagged marks out
    assert len(d) == len(v) == 2074 - n_out and n_out < 60
    assert abs(np.sqrt(np.mean(d ** 2)) - np.sqrt(np.mean(v ** 2))) < 0.005
    assert abs(d.max() - v.max()) < 0.02 and d.max() < 1.0
    assert np.mean(d < 0.3) > 0.85
    if reader is not None:
        assert info["images"] == 2
        pix = read_image(tmp_path / "images" / "P8250021.png")
        assert pix.shape == (1704, 2272, 3) and pix.mean() > 40
