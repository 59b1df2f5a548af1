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


# -- residual vectors that show whatever their size ---------------------------------------------------
#: the longest residual vector drawn with the automatic exaggeration, in screen pixels
AUTO_RESIDUAL_SCREEN_PX = 60.0
#: no residual vector is drawn longer than this (screen pixels): a blunder's stays on the screen
MAX_RESIDUAL_SCREEN_PX = 150.0


def clip_segments(a, b, max_len):
    """End points ``b`` moved toward ``a`` so that no segment is longer than ``max_len``."""
    a = np.asarray(a, float).reshape(-1, 2)
    b = np.asarray(b, float).reshape(-1, 2)
    d = b - a
    L = np.hypot(d[:, 0], d[:, 1])
    f = np.where(L > max_len, max_len / np.maximum(L, 1e-300), 1.0)
    return a + d * f[:, None]


def auto_residual_scale(v_px, px_per_screen_px: float, target_screen_px: float = AUTO_RESIDUAL_SCREEN_PX,
                        quantile: float = 0.95) -> float:
    """The exaggeration that draws the residuals (n, 2, photo pixels) so that the
    ``quantile`` largest is ``target_screen_px`` long on screen at the present zoom
    (``px_per_screen_px`` photo pixels per screen pixel); 1 when there are none."""
    v = np.asarray(v_px, float).reshape(-1, 2)
    n = np.hypot(v[:, 0], v[:, 1])
    n = n[np.isfinite(n) & (n > 0)]
    if not len(n):
        return 1.0
    ref = float(np.quantile(n, quantile))
    return target_screen_px * px_per_screen_px / max(ref, 1e-12)


# -- predictions behind a surface ---------------------------------------------------------------------
#: neighbours (marks on the photo, nearest in the image) a prediction is compared with
OCCLUSION_NEIGHBOURS = 8
#: within this fraction of the image diagonal
OCCLUSION_RADIUS = 0.08
#: a prediction behind every neighbour by this fraction of their distance is hidden by them
OCCLUSION_DEPTH = 0.10
#: ... when at least this many neighbours surround it (in three of the four quadrants)
OCCLUSION_MIN_NEIGHBOURS = 3
#: a point seen from photos all at more than this angle from this photo's ray faces away from it
FACING_AWAY_DEG = 100.0


def occluded_by_marked(pred_xy, pred_depth, seen_xy, seen_depth, diagonal_px: float):
    """Which predictions (k, 2 px, depth k) lie behind the surface the marked (seen) points
    of the photo (n, 2 px, depth n) trace: they are surrounded in the image (three of four
    quadrants, within OCCLUSION_RADIUS of the diagonal, at least OCCLUSION_MIN_NEIGHBOURS
    of the OCCLUSION_NEIGHBOURS nearest) by marked points that are all nearer to the
    camera by more than OCCLUSION_DEPTH of their distance.  (k,) bool.  Conservative: a
    cloud of points at mixed depths hides nothing."""
    p = np.asarray(pred_xy, float).reshape(-1, 2)
    s = np.asarray(seen_xy, float).reshape(-1, 2)
    out = np.zeros(len(p), bool)
    if len(p) == 0 or len(s) < OCCLUSION_MIN_NEIGHBOURS:
        return out
    dp = np.asarray(pred_depth, float).reshape(-1)
    ds = np.asarray(seen_depth, float).reshape(-1)
    dx = s[None, :, 0] - p[:, None, 0]
    dy = s[None, :, 1] - p[:, None, 1]
    d = np.hypot(dx, dy)  # (k, n)
    k = min(OCCLUSION_NEIGHBOURS, len(s))
    nn = np.argsort(d, axis=1)[:, :k]
    near = np.take_along_axis(d, nn, axis=1) <= OCCLUSION_RADIUS * diagonal_px
    quad = (np.take_along_axis(dx, nn, axis=1) >= 0).astype(int) * 2 + (np.take_along_axis(dy, nn, axis=1) >= 0)
    quadrants = np.zeros((len(p), 4), bool)
    rows = np.repeat(np.arange(len(p))[:, None], k, axis=1)
    quadrants[rows[near], quad[near]] = True
    behind = ds[nn] * (1.0 + OCCLUSION_DEPTH) < dp[:, None]
    count = near.sum(axis=1)
    all_behind = np.all(behind | ~near, axis=1)
    return (count >= OCCLUSION_MIN_NEIGHBOURS) & (quadrants.sum(axis=1) >= 3) & all_behind


def facing_away(centre, points, seen_from, limit_deg: float = FACING_AWAY_DEG):
    """Which points (k, 3) are seen, by every photo that marked them, from directions more than
    ``limit_deg`` away from the direction of a camera at ``centre`` (3,): the surface they lie on
    faces away from it (a box side seen from behind).  ``seen_from``: per point an (m, 3) array
    of the centres of the photos that marked it.  (k,) bool."""
    pts = np.asarray(points, float).reshape(-1, 3)
    out = np.zeros(len(pts), bool)
    c = np.asarray(centre, float)
    cos_lim = np.cos(np.radians(limit_deg))
    for j, (X, C) in enumerate(zip(pts, seen_from)):
        C = np.asarray(C, float).reshape(-1, 3)
        if not len(C):
            continue
        a = c - X
        b = C - X
        cosang = (b @ a) / np.maximum(np.linalg.norm(b, axis=1) * np.linalg.norm(a), 1e-300)
        out[j] = bool(np.all(cosang < cos_lim))
    return out


# -- the magnifier ----------------------------------------------------------------------------------------
def magnifier_box(cursor, region_size, box_px: float, offset_px: float):
    """Lower-left corner (x, y) of the magnifier square beside the cursor, kept inside the
    region: up and to the right of the cursor, flipped to the other side near an edge."""
    cx, cy = cursor
    w, h = region_size
    x = cx + offset_px if cx + offset_px + box_px <= w else cx - offset_px - box_px
    y = cy + offset_px if cy + offset_px + box_px <= h else cy - offset_px - box_px
    return max(0.0, min(x, w - box_px)), max(0.0, min(y, h - box_px))


def magnifier_uv(cursor_uv, box_px: float, zoom: float, size):
    """(u0, v0, u1, v1): the part of the image (view/UV units) shown in a magnifier of
    ``box_px`` screen pixels at ``zoom`` screen pixels per photo pixel (photo ``size``)."""
    hu = 0.5 * box_px / (zoom * size[0])
    hv = 0.5 * box_px / (zoom * size[1])
    u, v = cursor_uv
    return u - hu, v - hv, u + hu, v + hv
