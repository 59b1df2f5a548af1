# SPDX-License-Identifier: GPL-3.0-or-later
"""The Image Editor's coordinates and the photo's pixel frame (no bpy here).

Three frames meet in the Image Editor:

* region: screen pixels of the editor's main region, origin bottom-left, y up;
* view (UV): what ``region.view2d.region_to_view`` returns: the image spans
  0..1 in both axes, origin at its bottom-left corner, y up;
* pixel: the solver's frame (solver/project.py): origin at the top-left
  corner of the image, x right, y down, the centre of the top-left pixel at
  (0.5, 0.5), in pixels of the camera (``width_px`` x ``height_px``).

So ``x_px = u * width``, ``y_px = (1 - v) * height``.  The region -> view map
of View2D is affine per axis (zoom and pan only), so :class:`ViewMap` samples
it once per redraw and maps whole arrays with numpy; sub-pixel precision comes
from the float region coordinates (at high zoom one screen pixel is a fraction
of an image pixel).
"""
from __future__ import annotations

import numpy as np


def uv_to_px(uv, size):
    """(..., 2) view/UV coordinates -> pixel frame, for an image of ``size`` = (w, h)."""
    uv = np.asarray(uv, float)
    w, h = size
    return np.stack([uv[..., 0] * w, (1.0 - uv[..., 1]) * h], axis=-1)


def px_to_uv(xy, size):
    xy = np.asarray(xy, float)
    w, h = size
    return np.stack([xy[..., 0] / w, 1.0 - xy[..., 1] / h], axis=-1)


class ViewMap:
    """region <-> pixel frame for one Image Editor region and one image size.

    Built from two samples of ``region_to_view`` (any callable (x, y) -> (u, v)),
    which is exact because View2D is a per-axis scale and offset."""

    def __init__(self, region_to_view, size, span: float = 1000.0):
        u0, v0 = region_to_view(0.0, 0.0)
        u1, v1 = region_to_view(span, span)
        self.origin = np.array([u0, v0], float)
        self.scale = np.array([(u1 - u0) / span, (v1 - v0) / span], float)  # view units per region pixel
        self.size = (float(size[0]), float(size[1]))

    @classmethod
    def from_affine(cls, origin, scale, size):
        m = cls.__new__(cls)
        m.origin = np.asarray(origin, float)
        m.scale = np.asarray(scale, float)
        m.size = (float(size[0]), float(size[1]))
        return m

    def region_to_px(self, xy_region):
        uv = self.origin + np.asarray(xy_region, float) * self.scale
        return uv_to_px(uv, self.size)

    def px_to_region(self, xy_px):
        uv = px_to_uv(xy_px, self.size)
        return (uv - self.origin) / self.scale

    def px_per_region_px(self) -> float:
        """Image pixels per screen pixel (the inverse of the zoom)."""
        return float(abs(self.scale[0]) * self.size[0])


def nearest(points_region, cursor, radius: float) -> int:
    """Index of the point (n, 2) nearest the cursor within ``radius`` (region px), or -1."""
    p = np.asarray(points_region, float).reshape(-1, 2)
    if len(p) == 0:
        return -1
    d = np.hypot(p[:, 0] - cursor[0], p[:, 1] - cursor[1])
    d[~np.isfinite(d)] = np.inf
    k = int(np.argmin(d))
    return k if d[k] <= radius else -1


def choose_point_name(mode: str, active: str, marked_here, next_free: str) -> str:
    """The point name a new mark gets.

    mode "NEXT": always the next free name; "ACTIVE": the active point (the one
    picked in the points list) even when it is already marked here (the caller
    then moves that mark); "AUTO": the active point when it is not yet marked on
    this photo, else the next free name.
    """
    if mode == "NEXT" or not active:
        return next_free
    if mode == "ACTIVE":
        return active
    return next_free if active in set(marked_here) else active


#: residual colours: green, yellow, red, by |v| / sigma of the mark
RESIDUAL_COLOURS = ((0.2, 0.9, 0.2, 1.0), (1.0, 0.85, 0.1, 1.0), (1.0, 0.15, 0.1, 1.0))


def residual_class(v_px, sigma_px, limits=(2.0, 4.0)):
    """0 (green), 1 (yellow) or 2 (red) per residual (n, 2), normalised by the
    mark's a-priori sigma: below 2 sigma, below 4 sigma, above."""
    v = np.asarray(v_px, float).reshape(-1, 2)
    s = np.broadcast_to(np.asarray(sigma_px, float), (len(v),))
    r = np.hypot(v[:, 0], v[:, 1]) / np.where(s > 0, s, 1.0)
    return np.digitize(r, limits)


def residual_segments(xy_px, v_px, scale: float):
    """Start and end points (pixel frame) of residual vectors exaggerated by ``scale``.

    The residual is measured minus computed, so the computed (adjusted)
    position is ``mark - v``; the vector is drawn from the mark toward it."""
    a = np.asarray(xy_px, float).reshape(-1, 2)
    return a, a - scale * np.asarray(v_px, float).reshape(-1, 2)


def polyline_segments(polylines):
    """A list of (k, 2) polylines -> (2m, 2) line-list vertices for a LINES batch."""
    out = [np.repeat(p, 2, axis=0)[1:-1] for p in polylines if len(p) >= 2]
    return np.concatenate(out) if out else np.zeros((0, 2))
