"""Where to look for a point on a photo: predictions and epipolar lines.

Two aids for marking, both in the pixel frame of ``solver.project`` and
through the full camera model (distortion included):

* :func:`predict_px`: the projection of solved object points into an oriented
  photo, with a flag for those in front of the camera and inside the image.
* :func:`epipolar_polyline`: the image, on photo b, of the ray through a mark
  on photo a: the locus where the same point must appear.  Without
  distortion it is a straight segment between the epipole (the image of
  photo a's centre) and the vanishing point of the ray; the distortion bends
  it, so it is sampled evenly along its ideal (straight) image and every
  sample is distorted.  Only the part in front of both cameras is returned,
  clipped to photo b.

:func:`predictions` and :func:`epipolar_of_mark` are the same for a solver
``Result``.
"""
from __future__ import annotations

import numpy as np

from ..sensor import camera as cm
from ..project import Camera


def _params(cam: Camera, params):
    return np.asarray(cam.params if params is None else params, float)


def predict_px(cam: Camera, R, X0, xyz, params=None, margin_px: float = 0.0):
    """Pixel positions of object points ``xyz`` (n,3) on a photo (R, X0) of
    camera ``cam``; returns ``(xy (n,2), visible (n,))`` with ``visible`` true
    for points in front of the camera, inside the image (less ``margin_px``)
    and finite; xy is nan where the point is behind the camera."""
    p = _params(cam, params)
    X = np.asarray(xyz, float).reshape(-1, 3)
    R = np.asarray(R, float)
    X0 = np.asarray(X0, float)
    uvw = cm.camera_coordinates(R, X0, X)
    front = uvw[:, 2] < 0
    xy = np.full((len(X), 2), np.nan)
    if front.any():
        ideal = -p[0] * uvw[front, :2] / uvw[front, 2:3]
        xy[front] = cm.image_to_pixel(cm.distort(ideal, p), cam)
    with np.errstate(invalid="ignore"):
        vis = (front & np.all(np.isfinite(xy), axis=1)
               & (xy[:, 0] >= margin_px) & (xy[:, 0] <= cam.width_px - margin_px)
               & (xy[:, 1] >= margin_px) & (xy[:, 1] <= cam.height_px - margin_px))
    return xy, vis


def ray(cam: Camera, R, X0, xy_px, params=None):
    """The ray of a mark: ``(origin (3,), unit direction (3,))`` in the object frame."""
    p = _params(cam, params)
    ideal = cm.undistort(cm.pixel_to_image(np.asarray(xy_px, float), cam), p)
    d_cam = np.array([ideal[0], ideal[1], -p[0]])
    d = np.asarray(R, float).T @ d_cam
    return np.asarray(X0, float), d / np.linalg.norm(d)


def epipolar_polyline(cam_a: Camera, R_a, X0_a, xy_px_a, cam_b: Camera, R_b, X0_b, *, params_a=None,
                      params_b=None, samples: int = 128, depth_range=(0.0, np.inf), margin: float = 0.25):
    """The epipolar curve on photo b of the mark ``xy_px_a`` on photo a.

    Returns a list of polylines (each (k, 2) in photo b's pixels, k >= 2);
    empty when the ray is not seen on photo b.  ``depth_range`` limits the
    distances along the ray from photo a's centre (e.g. to the depth of the
    scene); ``margin`` widens the sampled area beyond the image (as a fraction
    of its size) so that the distorted curve reaches the image border.
    """
    pb = _params(cam_b, params_b)
    origin, d = ray(cam_a, R_a, X0_a, xy_px_a, params_a)
    R_b = np.asarray(R_b, float)
    A = R_b @ (origin - np.asarray(X0_b, float))  # camera-b coordinates of the ray's origin
    B = R_b @ d  # ... and of its direction:  uvw(t) = A + t B
    c = pb[0]
    # ideal image of the ray: points q(t) = -c (A + tB)_uv / (A + tB)_w, a straight line
    t_lo, t_hi = float(depth_range[0]), float(depth_range[1])
    ends = []
    for t in (t_lo, t_hi):
        if np.isfinite(t):
            ends.append(A + t * B)
        else:
            ends.append(B)  # the vanishing point (t -> infinity)
    # the line through both ends in homogeneous ideal coordinates
    h0 = np.array([-c * ends[0][0], -c * ends[0][1], ends[0][2]])
    h1 = np.array([-c * ends[1][0], -c * ends[1][1], ends[1][2]])
    line = np.cross(h0, h1)  # l . (x, y, w) = 0
    if np.hypot(line[0], line[1]) < 1e-15 * max(1.0, abs(line[2])):
        return []  # the ray passes through photo b's centre: the whole line is one point
    # the sampled area: photo b's ideal image, widened
    W, H = cam_b.width_px * cam_b.pixel_mm, cam_b.height_px * cam_b.pixel_mm
    ex, ey = W * (0.5 + margin), H * (0.5 + margin)
    lo = np.array([-ex - pb[1], -ey - pb[2]])
    hi = np.array([ex - pb[1], ey - pb[2]])
    seg = _clip_line_to_box(line, lo, hi)
    if seg is None:
        return []
    s_par = list(np.linspace(0.0, 1.0, samples))
    forced = {}
    # the exact ends of the ray's image (the point at t_lo, e.g. the epipole, and
    # the vanishing point) when they are in the sampled area, so that the curve
    # ends where the ray does and not at the last sample before it
    d_seg = seg[1] - seg[0]
    for h in (h0, h1):
        if h[2] < 0 and abs(h[2]) > 1e-300:  # in front of photo b (w < 0)
            e = h[:2] / h[2]
            s_e = float((e - seg[0]) @ d_seg / (d_seg @ d_seg))
            if 0.0 <= s_e <= 1.0:
                forced[s_e] = True
    s_all = np.array(sorted(set(s_par) | set(forced)))
    q = seg[0][None, :] + s_all[:, None] * d_seg[None, :]
    # depth t of each sample: q = -c (A_uv + t B_uv) / (A_w + t B_w), solved on the better-conditioned axis
    k = 0 if abs(line[1]) > abs(line[0]) else 1  # the line runs more along x -> use x
    num = -(c * A[k] + q[:, k] * A[2])
    den = q[:, k] * B[2] + c * B[k]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = num / den
    w = A[2] + t * B[2]
    ok = np.isfinite(t) & (t > t_lo) & (t < t_hi) & (w < 0)
    ok |= np.isin(s_all, list(forced))
    xy = np.full((len(s_all), 2), np.nan)
    if ok.any():
        xy[ok] = cm.image_to_pixel(cm.distort(q[ok], pb), cam_b)
    with np.errstate(invalid="ignore"):
        ok &= np.all(np.isfinite(xy), axis=1)
        ok &= (xy[:, 0] >= 0) & (xy[:, 0] <= cam_b.width_px) & (xy[:, 1] >= 0) & (xy[:, 1] <= cam_b.height_px)
    return _runs(xy, ok)


def _clip_line_to_box(line, lo, hi):
    """The two points where the line l.(x, y, 1) = 0 crosses the box, or None."""
    a, b, cc = line
    pts = []
    for x in (lo[0], hi[0]):
        if abs(b) > 1e-300:
            y = -(a * x + cc) / b
            if lo[1] - 1e-12 <= y <= hi[1] + 1e-12:
                pts.append((x, y))
    for y in (lo[1], hi[1]):
        if abs(a) > 1e-300:
            x = -(b * y + cc) / a
            if lo[0] - 1e-12 <= x <= hi[0] + 1e-12:
                pts.append((x, y))
    if len(pts) < 2:
        return None
    pts = np.array(pts, float)
    # the two farthest apart (corners may appear twice)
    d = np.sum((pts[:, None, :] - pts[None, :, :]) ** 2, axis=-1)
    i, j = np.unravel_index(np.argmax(d), d.shape)
    if d[i, j] <= 0:
        return None
    return pts[i], pts[j]


def _runs(xy, ok):
    """Split sampled points into polylines of consecutive valid samples."""
    out = []
    start = None
    for i, good in enumerate(np.append(ok, False)):
        if good and start is None:
            start = i
        elif not good and start is not None:
            if i - start >= 2:
                out.append(xy[start:i])
            start = None
    return out


def line_distance_px(polylines, xy_px) -> float:
    """Distance (px) from a point to the nearest segment of the polylines (inf if none)."""
    p = np.asarray(xy_px, float)
    best = np.inf
    for pl in polylines:
        a, b = pl[:-1], pl[1:]
        ab = b - a
        L2 = np.sum(ab * ab, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.clip(np.sum((p - a) * ab, axis=1) / L2, 0, 1)
        s = np.where(L2 > 0, s, 0.0)
        d = np.linalg.norm(a + s[:, None] * ab - p, axis=1)
        best = min(best, float(d.min()))
    return best


# -- the same for a solver Result -----------------------------------------------------------
def predictions(result, photo: int, *, include_marked: bool = False, margin_px: float = 0.0):
    """Predicted pixel positions of the solved points on photo ``photo`` (index)
    of a Result: ``(point indices (k,), xy (k, 2))``, only the visible ones and,
    unless ``include_marked``, only points not yet marked on that photo."""
    P = result.project
    if not result.photo_ok[photo]:
        return np.zeros(0, int), np.zeros((0, 2))
    cam = P.cameras[P.photos[photo].camera]
    params = result.camera_params[P.photos[photo].camera]
    j = np.flatnonzero(result.point_ok)
    if not include_marked:
        marked = P.marks.point[P.marks.photo == photo]
        j = j[~np.isin(j, marked)]
    xy, vis = predict_px(cam, result.R[photo], result.X0[photo], result.xyz[j], params, margin_px)
    return j[vis], xy[vis]


def epipolar_of_mark(result, mark: int, photo_b: int, **options):
    """Epipolar polylines on photo ``photo_b`` of mark number ``mark`` of a Result."""
    P = result.project
    a = int(P.marks.photo[mark])
    if not (result.photo_ok[a] and result.photo_ok[photo_b]):
        return []
    ca, cb = P.photos[a].camera, P.photos[photo_b].camera
    return epipolar_polyline(P.cameras[ca], result.R[a], result.X0[a], P.marks.xy_px[mark],
                             P.cameras[cb], result.R[photo_b], result.X0[photo_b],
                             params_a=result.camera_params[ca], params_b=result.camera_params[cb], **options)
