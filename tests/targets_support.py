"""Synthetic photos of circular and coded targets with known centres, for the
detection, decoding and referencing tests.

A plane of targets (the object's Z = 0 plane, or any plane given by a point
and two axes) is seen by a camera of the solver's model (solver.sensor.camera,
distortion included): every pixel is supersampled, each sample's ray cut with
the plane, and the sample is dark where it falls on a dot or a dark sector of
a code ring (the geometry of solver.sensor.codes).  Then an optional Gaussian
blur and noise.  The true image of each target's centre is its projection by
the same camera model.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage

from solver.project import Camera
from solver.sensor import camera as cm
from solver.sensor import codes


def look_at_plane(distance, tilt_deg, azimuth_deg=0.0, roll_deg=0.0, target=(0.0, 0.0, 0.0)):
    """(R, X0) of a camera at ``distance`` from ``target`` whose axis makes
    ``tilt_deg`` with the plane's normal (+Z)."""
    from solver.simulate import look_at
    t, a = np.radians(tilt_deg), np.radians(azimuth_deg)
    X0 = np.asarray(target, float) + distance * np.array([np.sin(t) * np.cos(a), np.sin(t) * np.sin(a), np.cos(t)])
    up = (0.0, 1.0, 0.0) if tilt_deg < 1e-6 else (0.0, 0.0, 1.0)
    return look_at(X0, target, up=up, roll_deg=roll_deg), X0


def render(camera: Camera, R, X0, targets, *, ss=4, blur_px=0.0, noise=0.0, rng=0, light=0.9, dark=0.1,
           origin=(0.0, 0.0, 0.0), axes=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)), params=None):
    """A grey photo (h, w) float of ``targets``: rows (x, y, radius, code_id) in
    plane units (code_id 0: a plain dot); the plane through ``origin`` spanned
    by ``axes`` (orthonormal; the plane's x and y as printed).  Pixels that an
    edge passes through are supersampled ``ss`` x ``ss`` (the grey value is the
    area covered)."""
    from scipy.spatial import cKDTree
    p = camera.params if params is None else params
    h, w = camera.height_px, camera.width_px
    T = np.asarray(targets, float).reshape(-1, 4)
    ex, ey = (np.asarray(a, float) for a in axes)
    nrm = np.cross(ex, ey)
    o = np.asarray(origin, float)
    tree = cKDTree(T[:, :2])
    words = np.array([codes.codeword(int(c)) if c > 0 else 0 for c in T[:, 3]], np.int64)

    def shade(xy):  # (k, 2) pixel-frame positions -> dark (k,) bool, rho of the nearest target
        ideal = cm.undistort(cm.pixel_to_image(xy, camera), p)
        d = np.column_stack([ideal, np.full(len(ideal), -p[0])]) @ np.asarray(R)  # R^T d_cam
        s = ((o - X0) @ nrm) / (d @ nrm)
        P = X0 + s[:, None] * d - o
        u, v = P @ ex, P @ ey
        _, k = tree.query(np.column_stack([u, v]))
        du, dv = u - T[k, 0], v - T[k, 1]
        rho = np.hypot(du, dv) / T[k, 2]
        sector = np.clip((np.mod(np.arctan2(dv, du), 2 * np.pi) / (2 * np.pi / codes.BITS)).astype(int), 0,
                         codes.BITS - 1)
        bit = (words[k] >> sector) & 1
        inside = (rho <= 1.0) | ((rho >= codes.RING_INNER) & (rho <= codes.RING_OUTER) & (bit == 1))
        return inside & (s > 0), np.where(s > 0, rho, np.inf)

    # the classes at the pixel corners: a pixel whose four corners agree is taken as uniform
    # (every feature here is larger than a pixel), the others are supersampled
    yy, xx = np.mgrid[0:h + 1, 0:w + 1]
    corner = shade(np.column_stack([xx.ravel(), yy.ravel()]).astype(float))[0].reshape(h + 1, w + 1)
    c4 = corner[:-1, :-1].astype(int) + corner[1:, :-1] + corner[:-1, 1:] + corner[1:, 1:]
    out = np.where(c4 == 4, dark, light).ravel().astype(float)
    mixed = np.flatnonzero(((c4 > 0) & (c4 < 4)).ravel())
    centres = np.column_stack([mixed % w + 0.5, mixed // w + 0.5])
    t = (np.arange(ss) + 0.5) / ss - 0.5
    offs = np.stack(np.meshgrid(t, t), -1).reshape(-1, 2)
    for k0 in range(0, len(mixed), 65536):
        sub = (centres[k0:k0 + 65536][:, None, :] + offs[None]).reshape(-1, 2)
        cover = shade(sub)[0].reshape(-1, len(offs)).mean(axis=1)
        out[mixed[k0:k0 + 65536]] = light + (dark - light) * cover
    out = out.reshape(h, w)
    if blur_px > 0:
        out = ndimage.gaussian_filter(out, blur_px, mode="nearest")
    if noise > 0:
        out = out + np.random.default_rng(rng).normal(0.0, noise, out.shape)
    return out


def true_centres(camera: Camera, R, X0, targets, origin=(0.0, 0.0, 0.0),
                 axes=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)), params=None):
    T = np.asarray(targets, float).reshape(-1, 4)
    ex, ey = (np.asarray(a, float) for a in axes)
    X = np.asarray(origin, float) + T[:, :1] * ex + T[:, 1:2] * ey
    return cm.project_to_pixel(camera, np.asarray(R), np.asarray(X0), X, params)


def grid(nx, ny, spacing, radius, code_ids=None, x0=0.0, y0=0.0):
    """Targets on a grid centred on (x0, y0); code ids in row order (0 = plain) or all plain."""
    xs = (np.arange(nx) - (nx - 1) / 2) * spacing + x0
    ys = (np.arange(ny) - (ny - 1) / 2) * spacing + y0
    X, Y = np.meshgrid(xs, ys)
    n = X.size
    ids = np.zeros(n) if code_ids is None else np.asarray(code_ids, float)[:n]
    return np.column_stack([X.ravel(), Y.ravel(), np.full(n, radius), ids])


def match(found_xy, true_xy, tol=2.0):
    """For every true centre the index of the found target within ``tol`` px (-1: none)."""
    from scipy.spatial import cKDTree
    if len(found_xy) == 0:
        return np.full(len(true_xy), -1)
    d, k = cKDTree(found_xy).query(true_xy)
    return np.where(d <= tol, k, -1)
