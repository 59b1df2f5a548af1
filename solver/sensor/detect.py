"""Circular targets in whole photos: detection, sub-pixel centres, quality, codes.

:func:`detect` finds the dark-on-light and light-on-dark (retro-reflective)
circular targets of a photo, vectorised over the whole image and then over
all targets at once (no per-target Python loop):

1. *Candidates.*  A local threshold: the photo (binned 2 x 2 above
   ``BIN_ABOVE_PX``) is cut into blocks of ``BLOCK`` pixels; for dark targets
   the light ground around each block is the grey closing of the block maxima
   over the largest target radius (it follows the illumination, and fills in
   anything dark smaller than a target), and the threshold lies halfway
   between it and the darkest value around; light targets the other way
   round.  Pixels darker (lighter) than the threshold where the contrast is
   high enough form the dark (light) regions; connected regions of a target's
   size whose second moments make a filled ellipse (area / (pi a b) near 1)
   are candidates.
2. *Edges.*  From each candidate's moment ellipse, rays along the ellipse's
   parametric directions sample the full-resolution image (bilinear); the
   edge point of a ray is where its profile (lightly smoothed along the ray)
   first crosses the level halfway between the target's inside and its
   surroundings, found to a fraction of a sample by linear interpolation.
3. *Ellipse.*  An algebraic conic fit (Fitzgibbon / Halir & Flusser, batched
   over targets) to the edge points; points further than 3 robust standard
   deviations from it are dropped and the fit repeated; then the rays are
   cast again from the fitted ellipse (symmetric about the centre) and fitted
   once more.  The centre of the ellipse is the target's sub-pixel centre.
4. *Acceptance and quality.*  A target needs edge points on ``MIN_COVERAGE``
   of its rays and an RMS distance of the edge points from the ellipse below
   ``RMS_LIMIT_PX + RMS_LIMIT_REL * radius`` (arcs, squares and blobs of
   texture fail it).  ``sigma_px`` is the centre's standard deviation from
   the fit, ``rms * sqrt(2 / EFFECTIVE_EDGES)`` (the edge points' errors are
   correlated along the edge), combined with a floor ``SIGMA_FLOOR_PX`` for
   what the fit cannot see (pixel response, compression); ``quality`` is
   ``coverage * (1 - rms / limit)``, 1 for a clean ellipse seen all round.
5. *Codes.*  The ring around each dot is read by :mod:`solver.sensor.codes`;
   the marks of a read code ring are dropped from the candidates.

Under perspective the centre of the imaged ellipse is not the image of the
circle's centre (the eccentricity error, growing with the square of the
target's size over its distance).  :func:`circle_normals` finds the two
possible planes of a circle from its ellipse when the camera is known, and
:func:`corrected_centres` moves each centre to the image of the circle's
centre: the pole of the plane's vanishing line with respect to the ellipse,
computed on the edge points freed of lens distortion.

Frames: the pixel frame of ``solver.project`` (x right, y down, centre of the
top-left pixel at (0.5, 0.5)); images are 2-D grey arrays (or colour arrays,
averaged) indexed ``[row, column]``.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, fields

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from ..project import Camera
from . import camera as cm
from . import codes as codes_

# -- candidates ------------------------------------------------------------------------------
#: photos larger than this (pixels) are binned 2 x 2 to find candidates (centres use full resolution)
BIN_ABOVE_PX = 10_000_000
#: block size (pixels of the binned image) of the local threshold
BLOCK = 8
#: the local contrast must exceed this fraction of the photo's grey range, and NOISE_FACTOR times its noise
MIN_CONTRAST_FRACTION = 0.08
NOISE_FACTOR = 6.0
#: a candidate's area over the area of its moment ellipse
FILL_RANGE = (0.72, 1.2)
#: smallest ratio of minor to major axis (a target seen at about 80 degrees incidence)
MIN_AXIS_RATIO = 0.2

# -- edges and fit ------------------------------------------------------------------------------
#: rays of the final fit
RAYS = 64
#: first (coarse) pass: rays, and samples along each ray from RHO_FIRST[0] to RHO_FIRST[1] (in units of
#: the moment ellipse); candidates far from an ellipse stop here
RAYS_FIRST, RHO_FIRST, STEPS_FIRST = 16, (0.3, 1.8), 16
#: second pass: around the fitted ellipse
RHO_SECOND, STEPS_SECOND = (0.7, 1.3), 25
#: where the inside and the surroundings are measured (units of the ellipse); the second pass takes the
#: surroundings' level per ray, averaged over GROUND_RAYS neighbouring rays
INSIDE_RHO, OUTSIDE_RHO = 0.45, (1.5, 1.8)
GROUND_RAYS = 5
#: edge points further than this many robust standard deviations (or RESIDUAL_FLOOR_PX) are dropped
OUTLIER_SIGMAS, RESIDUAL_FLOOR_PX = 3.0, 0.15
MIN_COVERAGE = 0.75
RMS_LIMIT_PX, RMS_LIMIT_REL = 0.15, 0.012
#: the first pass keeps candidates within this factor of the final limits
FIRST_PASS_SLACK = 2.5
SIGMA_FLOOR_PX = 0.05
#: two targets overlap when one's centre lies within this multiple of the other's ellipse
OVERLAP = 1.2
#: the edge points' deviations from the ellipse are correlated along the edge (a blurred, sampled,
#: compressed edge is wrong in stretches): they count as this many independent ones for the centre's
#: precision (rendered targets with known centres: errors 0.5 x the edge RMS beyond the floor)
EFFECTIVE_EDGES = 8


@dataclass
class Targets:
    """The targets found on one photo (arrays of the same length)."""

    xy_px: np.ndarray  # (n, 2) sub-pixel centres (pixel frame)
    axes_px: np.ndarray  # (n, 2) semi-axes a >= b of the fitted ellipse
    angle: np.ndarray  # (n,) direction of the major axis, radians from +x toward +y (down)
    conic: np.ndarray  # (n, 6) A, B, C, D, E, F: A x^2 + B x y + C y^2 + D x + E y + F = 0 (pixels)
    dark: np.ndarray  # (n,) bool: darker than its surroundings
    level_in: np.ndarray  # (n,) grey level inside
    level_out: np.ndarray  # (n,) grey level around
    rms_px: np.ndarray  # (n,) RMS distance of the edge points from the ellipse
    sigma_px: np.ndarray  # (n,) standard deviation of each centre coordinate
    quality: np.ndarray  # (n,) 0..1
    code: np.ndarray  # (n,) int: the coded target's id, 0 for none
    code_state: np.ndarray  # (n,) int: codes.NO_RING, DECODED or UNREAD
    edges_px: np.ndarray  # (n, RAYS, 2) the edge points used in the fit, nan where none

    def __len__(self) -> int:
        return int(self.xy_px.shape[0])

    def subset(self, keep) -> "Targets":
        return Targets(**{f.name: getattr(self, f.name)[keep] for f in fields(self)})

    @property
    def radius_px(self) -> np.ndarray:
        """Mean radius sqrt(a b)."""
        return np.sqrt(self.axes_px[:, 0] * self.axes_px[:, 1])

    @property
    def contrast(self) -> np.ndarray:
        return np.abs(self.level_in - self.level_out)


def empty_targets() -> Targets:
    z = np.zeros(0)
    return Targets(np.zeros((0, 2)), np.zeros((0, 2)), z, np.zeros((0, 6)), np.zeros(0, bool), z, z, z, z, z,
                   np.zeros(0, int), np.zeros(0, int), np.zeros((0, RAYS, 2)))


# -- image ------------------------------------------------------------------------------------------
def as_grey(image: np.ndarray) -> np.ndarray:
    """(h, w) or (h, w, channels) of any numeric type -> (h, w) float32 grey
    (the mean of the colour channels; alpha ignored)."""
    a = np.asarray(image)
    if a.ndim == 3:
        a = a[..., :3].mean(axis=-1, dtype=np.float32) if a.shape[-1] >= 3 else a[..., 0]
    if a.ndim != 2:
        raise ValueError(f"an image is (height, width[, channels]), not an array of shape {a.shape}")
    return np.ascontiguousarray(a, np.float32)


def _bin2(g: np.ndarray) -> np.ndarray:
    h, w = g.shape[0] // 2 * 2, g.shape[1] // 2 * 2
    v = g[:h:2, :w:2] + g[1:h:2, :w:2]
    v += g[:h:2, 1:w:2]
    v += g[1:h:2, 1:w:2]
    v *= 0.25
    return v


def _noise_and_range(g: np.ndarray):
    """Robust noise standard deviation (from differences of neighbours) and grey range of an image."""
    sub = g[:: max(1, g.shape[0] // 256)]
    d = np.diff(sub, axis=1)[:, ::2].ravel()
    sub = sub[:, ::4]
    sigma = 1.4826 * float(np.median(np.abs(d - np.median(d)))) / np.sqrt(2.0)
    lo, hi = np.percentile(sub, (0.5, 99.5))
    return sigma, float(hi - lo)


def _local_threshold(g: np.ndarray, reach_px: float, min_contrast: float):
    """Blockwise thresholds for dark and for light targets, as arrays of blocks
    (hb, 1, wb, 1) to compare with ``_blocks(g)``; nan where the contrast is too low.

    The light ground of dark targets is the grey closing of the block maxima
    (a maximum then a minimum filter over ``reach_px``): it removes anything
    dark and smaller than the reach and follows the illumination (a ramp comes
    through a closing unchanged).  The threshold lies halfway between it and
    the darkest value within reach.  Light targets the same way round."""
    p = _blocks(g)
    bmin, bmax = p.min(axis=(1, 3)), p.max(axis=(1, 3))
    size = 2 * int(np.ceil(reach_px / BLOCK)) + 1
    lo = ndimage.minimum_filter(bmin, size, mode="nearest")
    hi = ndimage.maximum_filter(bmax, size, mode="nearest")
    light_ground = ndimage.minimum_filter(hi, size, mode="nearest")
    dark_ground = ndimage.maximum_filter(lo, size, mode="nearest")
    out = []
    for ground, extreme in ((light_ground, lo), (dark_ground, hi)):
        thr = 0.5 * (ground + extreme)
        thr[np.abs(ground - extreme) < min_contrast] = np.nan  # no target here: compares false
        out.append(thr[:, None, :, None])
    return out


def _blocks(g: np.ndarray) -> np.ndarray:
    """The image as (hb, BLOCK, wb, BLOCK) blocks (a view; the last partial rows and
    columns, less than a block, are left out: a target there is cut by the border)."""
    hb, wb = g.shape[0] // BLOCK, g.shape[1] // BLOCK
    return g[:hb * BLOCK, :wb * BLOCK].reshape(hb, BLOCK, wb, BLOCK)


def _moments(mask: np.ndarray, min_area: float, max_area: float):
    """Centroid (x, y in the pixel frame of ``mask``), moment-ellipse semi-axes
    and angle, and area of the connected regions of ``mask`` with an area in
    range (arrays over regions)."""
    lab, n = ndimage.label(mask)
    if n == 0:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0)
    area = np.bincount(lab.ravel(), minlength=n + 1)
    keep = (area >= min_area) & (area <= max_area)
    keep[0] = False
    compact = np.cumsum(keep) - 1
    sel = np.flatnonzero(keep[lab.ravel()])
    k = compact[lab.ravel()[sel]]
    m = int(keep.sum())
    r, c = np.divmod(sel, mask.shape[1])
    cnt = np.bincount(k, minlength=m).astype(float)
    mx = np.bincount(k, c, m) / cnt
    my = np.bincount(k, r, m) / cnt
    dx, dy = c - mx[k], r - my[k]
    sxx = np.bincount(k, dx * dx, m) / cnt + 1 / 12
    syy = np.bincount(k, dy * dy, m) / cnt + 1 / 12
    sxy = np.bincount(k, dx * dy, m) / cnt
    tr, det = sxx + syy, sxx * syy - sxy * sxy
    disc = np.sqrt(np.maximum(0.25 * tr * tr - det, 0))
    l1, l2 = 0.5 * tr + disc, np.maximum(0.5 * tr - disc, 1e-12)
    axes = 2 * np.sqrt(np.column_stack([l1, l2]))
    angle = 0.5 * np.arctan2(2 * sxy, sxx - syy)
    return np.column_stack([mx + 0.5, my + 0.5]), axes, angle, cnt


def _affine(axes: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(n, 2, 2): the map from the unit circle to the ellipse (semi-axes, angle)."""
    ca, sa = np.cos(angle), np.sin(angle)
    return np.stack([np.stack([axes[:, 0] * ca, -axes[:, 1] * sa], -1),
                     np.stack([axes[:, 0] * sa, axes[:, 1] * ca], -1)], -2)


def candidates(grey: np.ndarray, *, polarity: str = "both", min_radius_px: float = 2.5,
               max_radius_px: float | None = None, min_contrast: float | None = None):
    """Candidate blobs: ``(centre (n,2), affine (n,2,2), dark (n,) bool, min_contrast)``
    in full-resolution pixels (see the module docstring, step 1)."""
    h, w = grey.shape
    if max_radius_px is None:
        max_radius_px = max(8.0, min(h, w) / 16.0)
    f = 2 if grey.size > BIN_ABOVE_PX and min_radius_px >= 2.0 else 1
    g = _bin2(grey) if f == 2 else grey
    noise, grey_range = _noise_and_range(g)
    if min_contrast is None:
        min_contrast = max(MIN_CONTRAST_FRACTION * grey_range, NOISE_FACTOR * noise)
    rmin, rmax = min_radius_px / f, max_radius_px / f
    thr_dark, thr_light = _local_threshold(g, 1.25 * rmax + 2, min_contrast)
    blocks = _blocks(g)
    out = []
    for dark in ((True, False) if polarity == "both" else (polarity == "dark",)):
        with np.errstate(invalid="ignore"):
            mask = (blocks < thr_dark if dark else blocks > thr_light).reshape(blocks.shape[0] * BLOCK, -1)
        xy, axes, angle, area = _moments(mask, max(3.0, 0.5 * np.pi * rmin ** 2), 1.3 * np.pi * rmax ** 2)
        fill = area / (np.pi * axes[:, 0] * axes[:, 1])
        ok = ((fill >= FILL_RANGE[0]) & (fill <= FILL_RANGE[1]) & (axes[:, 1] >= 0.6 * rmin)
              & (axes[:, 0] <= 1.2 * rmax) & (axes[:, 1] >= MIN_AXIS_RATIO * axes[:, 0]))
        out.append((xy[ok] * f, axes[ok] * f, angle[ok], np.full(int(ok.sum()), dark)))
    xy = np.concatenate([o[0] for o in out])
    return xy, _affine(np.concatenate([o[1] for o in out]), np.concatenate([o[2] for o in out])), \
        np.concatenate([o[3] for o in out]), min_contrast


# -- ellipse fit, batched -------------------------------------------------------------------------
def fit_conics(xy: np.ndarray, weight: np.ndarray):
    """Algebraic ellipse fits (Halir & Flusser's form of Fitzgibbon's fit) of
    many point sets at once: xy (n, k, 2), weight (n, k) (0 = not used).
    Returns (conic (n, 6), ok (n,)); conic A..F in the coordinates of xy."""
    w = np.where(np.isfinite(xy).all(-1), weight, 0.0)
    xy = np.nan_to_num(xy)
    sw = w.sum(1)
    ok = sw >= 6
    sw = np.where(ok, sw, 1.0)
    m = (w[..., None] * xy).sum(1) / sw[:, None]
    d = xy - m[:, None, :]
    s = np.sqrt((w * (d ** 2).sum(-1)).sum(1) / sw)
    s = np.where(s > 0, s, 1.0)
    x, y = d[..., 0] / s[:, None], d[..., 1] / s[:, None]
    Dm = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], -1)  # (n, k, 6)
    S = np.matmul(np.swapaxes(Dm * w[..., None], 1, 2), Dm)
    S1, S2, S3 = S[:, :3, :3], S[:, :3, 3:], S[:, 3:, 3:]
    S3 = S3 + np.eye(3) * np.where(ok, 0.0, 1.0)[:, None, None]
    det3 = np.linalg.det(S3)
    ok &= np.abs(det3) > 1e-12
    S3 = np.where(ok[:, None, None], S3, np.eye(3))
    T = -np.linalg.solve(S3, np.swapaxes(S2, 1, 2))
    M = S1 + S2 @ T
    M = np.stack([M[:, 2] / 2, -M[:, 1], M[:, 0] / 2], 1)
    M = np.where(np.isfinite(M), M, 0.0)
    _, V = np.linalg.eig(M)
    V = np.real(V)
    cond = 4 * V[:, 0, :] * V[:, 2, :] - V[:, 1, :] ** 2  # (n, 3) per eigenvector
    has = cond > 0
    ok &= has.any(1)
    pick = np.argmax(np.where(has, cond, -np.inf), axis=1)
    a1 = np.take_along_axis(V, pick[:, None, None].repeat(3, 1), axis=2)[..., 0]
    a2 = np.einsum("nij,nj->ni", T, a1)
    A, B, C = a1.T
    D, E, F = a2.T
    # undo x' = (x - m)/s
    mx, my = m.T
    A2, B2, C2 = A / s ** 2, B / s ** 2, C / s ** 2
    D2 = D / s - 2 * A2 * mx - B2 * my
    E2 = E / s - 2 * C2 * my - B2 * mx
    F2 = F + A2 * mx * mx + B2 * mx * my + C2 * my * my - (D / s) * mx - (E / s) * my
    conic = np.stack([A2, B2, C2, D2, E2, F2], -1)
    norm = np.linalg.norm(conic, axis=1)
    conic = conic / np.where(norm > 0, norm, 1.0)[:, None]
    return conic, ok & np.isfinite(conic).all(1)


def conic_geometry(conic: np.ndarray):
    """Centres (n, 2), semi-axes (n, 2) a >= b, major-axis angles (n,) and the
    unit-circle-to-ellipse maps (n, 2, 2) of conics (n, 6); nan where a conic
    is not a real ellipse."""
    A, B, C, D, E, F = conic.T
    det = 4 * A * C - B * B
    with np.errstate(divide="ignore", invalid="ignore"):
        x = (B * E - 2 * C * D) / det
        y = (B * D - 2 * A * E) / det
        f0 = A * x * x + B * x * y + C * y * y + D * x + E * y + F
        Q = np.stack([np.stack([A, B / 2], -1), np.stack([B / 2, C], -1)], -2)
        Q = np.where(np.isfinite(Q), Q, 0.0)
        lam, V = np.linalg.eigh(Q)
        s = np.sqrt(-f0[:, None] / lam)  # semi-axis along each eigenvector
    big = np.argmax(np.nan_to_num(s, nan=-1.0), axis=1)
    a = np.take_along_axis(s, big[:, None], 1)[:, 0]
    b = np.take_along_axis(s, 1 - big[:, None], 1)[:, 0]
    va = np.take_along_axis(V, big[:, None, None].repeat(2, 1), 2)[..., 0]
    angle = np.arctan2(va[:, 1], va[:, 0])
    affine = V * s[:, None, :]
    return np.column_stack([x, y]), np.column_stack([a, b]), angle, affine


def conic_distance(conic: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """First-order geometric distance Q(p) / |grad Q(p)| of points xy (n, k, 2) from conics (n, 6)."""
    A, B, C, D, E, F = (conic[:, i, None] for i in range(6))
    x, y = xy[..., 0], xy[..., 1]
    q = A * x * x + B * x * y + C * y * y + D * x + E * y + F
    gx, gy = 2 * A * x + B * y + D, B * x + 2 * C * y + E
    with np.errstate(divide="ignore", invalid="ignore"):
        return q / np.hypot(gx, gy)


# -- edges along rays --------------------------------------------------------------------------------
def _nanmedian(a: np.ndarray, axis: int) -> np.ndarray:
    """Median ignoring nan; nan (quietly) where a row has no number."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(a, axis=axis)


def _ray_dirs(rays: int) -> np.ndarray:
    t = 2 * np.pi * np.arange(rays) / rays
    return np.stack([np.cos(t), np.sin(t)], -1)


def sample(grey: np.ndarray, xy_px: np.ndarray) -> np.ndarray:
    """Grey values of a float32 image at pixel-frame positions (..., 2), bilinear
    between pixel centres, nan outside: :func:`solver.sensor.targets.sample_bilinear`
    in single precision with flat-index gathers (the hot loop of the detector)."""
    return sample_xy(grey, xy_px[..., 0], xy_px[..., 1])


def sample_xy(grey: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """:func:`sample` with the coordinates as two arrays."""
    h, w = grey.shape
    x = x - 0.5  # array coordinates of the pixel centres
    y = y - 0.5
    ix = x.astype(np.int32)  # truncation: wrong only below 0, which is outside anyway
    iy = y.astype(np.int32)
    fx = (x - ix).astype(np.float32)
    fy = (y - iy).astype(np.float32)
    bad = (x < 0) | (ix >= w - 1) | (y < 0) | (iy >= h - 1)
    idx = iy * np.int64(w) + ix
    np.putmask(idx, bad, 0)
    flat = grey.ravel()
    v00, v01 = flat.take(idx), flat.take(idx + 1)
    top = v00 + fx * (v01 - v00)
    idx += w
    v10, v11 = flat.take(idx), flat.take(idx + 1)
    v = top + fy * (v10 + fx * (v11 - v10) - top)
    v[bad] = np.nan
    return v


def _profiles(grey, centre, affine, rho, rays=RAYS):
    d = np.einsum("nij,kj->nki", affine, _ray_dirs(rays))  # (n, K, 2) px per unit of rho
    x = centre[:, 0, None, None] + rho[None, None, :] * d[:, :, None, 0]
    y = centre[:, 1, None, None] + rho[None, None, :] * d[:, :, None, 1]
    return sample_xy(grey, x, y), d


def _levels(grey, centre, affine):
    """Grey levels inside (rho < INSIDE_RHO) and around (OUTSIDE_RHO) each candidate."""
    rho_in = np.linspace(0.0, INSIDE_RHO, 3)
    rho_out = np.linspace(*OUTSIDE_RHO, 3)
    p_in, _ = _profiles(grey, centre, affine, rho_in, RAYS_FIRST)
    p_out, _ = _profiles(grey, centre, affine, rho_out, RAYS_FIRST)
    n = len(centre)
    return _nanmedian(p_in.reshape(n, -1), 1), _nanmedian(p_out.reshape(n, -1), 1)


def _ground_per_ray(grey, centre, affine, level_out):
    """The surroundings' level (n, RAYS) along each ray (median over OUTSIDE_RHO,
    averaged over GROUND_RAYS neighbouring rays): a shading across the target
    moves its half-level contour evenly instead of toward the dark side."""
    p, _ = _profiles(grey, centre, affine, np.linspace(*OUTSIDE_RHO, 4), RAYS)
    g = _nanmedian(p, 2)
    g = np.where(np.isfinite(g), g, level_out[:, None])
    h = GROUND_RAYS // 2
    return sum(np.roll(g, k, axis=1) for k in range(-h, h + 1)) / (2 * h + 1)


def _edges(grey, centre, affine, level_in, level_out, rho_range, steps, rays):
    """Edge points (n, rays, 2) (nan where a ray has none): the first crossing of
    the half level going out along each ray."""
    rho = np.linspace(*rho_range, steps)
    prof, d = _profiles(grey, centre, affine, rho, rays)
    prof[:, :, 1:-1] = 0.25 * prof[:, :, :-2] + 0.5 * prof[:, :, 1:-1] + 0.25 * prof[:, :, 2:]
    level_out = np.asarray(level_out, float)
    out = level_out[:, None] if level_out.ndim == 1 else level_out  # (n, 1) or per ray (n, rays)
    sign = np.sign(level_in - _nanmedian(out, 1))
    q = sign[:, None, None] * (prof - 0.5 * (level_in[:, None] + out)[:, :, None])
    inside = q > 0  # nan (outside the image) counts as outside
    cross = inside[..., :-1] & ~inside[..., 1:]
    i = np.argmax(cross, axis=-1)
    found = np.take_along_axis(cross, i[..., None], -1)[..., 0] & inside[..., 0]
    q0 = np.take_along_axis(q, i[..., None], -1)[..., 0]
    q1 = np.take_along_axis(q, (i + 1)[..., None], -1)[..., 0]
    found &= np.isfinite(q1)
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.clip(q0 / (q0 - q1), 0.0, 1.0)
    r = rho[i] + frac * (rho[1] - rho[0])
    pts = centre[:, None, :] + r[..., None] * d
    pts[~found] = np.nan
    return pts


def _fit(edges):
    """Robust conic fit of edge points: returns (conic, ok, weight (n,K), residual (n,K))."""
    weight = np.isfinite(edges).all(-1).astype(float)
    conic, ok = fit_conics(edges, weight)
    res = conic_distance(conic, edges)
    a = np.abs(np.where(weight > 0, res, np.nan))
    scale = 1.4826 * _nanmedian(a, 1)
    with np.errstate(over="ignore", invalid="ignore"):  # a degenerate fit has huge residuals: all dropped
        limit = np.maximum(OUTLIER_SIGMAS * np.nan_to_num(scale), RESIDUAL_FLOOR_PX)
    weight = np.where(np.nan_to_num(a, nan=np.inf) <= limit[:, None], weight, 0.0)
    conic, ok2 = fit_conics(edges, weight)
    res = conic_distance(conic, edges)
    return conic, ok & ok2, weight, res


def _rms(weight, res):
    n_used = weight.sum(1)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        return np.sqrt(np.nansum(weight * np.nan_to_num(res) ** 2, axis=1) / n_used), n_used


def rms_limit(radius_px):
    """The largest RMS distance (px) of the edge points from the ellipse for a target of this radius."""
    return RMS_LIMIT_PX + RMS_LIMIT_REL * np.asarray(radius_px)


def _targets(xy, axes, angle, conic, dark, level_in, level_out, rms, coverage, edges, rays) -> Targets:
    """Targets from fits: sigma and quality from the edge RMS and coverage (module docstring, step 4)."""
    radius = np.sqrt(np.abs(axes[:, 0] * axes[:, 1]))
    limit = rms_limit(radius)
    n_used = coverage * rays
    with np.errstate(invalid="ignore", divide="ignore"):
        sigma = np.sqrt(rms ** 2 * 2.0 / np.minimum(n_used, EFFECTIVE_EDGES) + SIGMA_FLOOR_PX ** 2)
        quality = np.clip(coverage * (1.0 - rms / limit), 0.0, 1.0)
    n = len(xy)
    return Targets(xy, axes, angle, conic, dark, level_in, level_out, rms, sigma, np.nan_to_num(quality),
                   np.zeros(n, int), np.zeros(n, int), edges)


def first_fit(grey: np.ndarray, centre: np.ndarray, affine: np.ndarray, dark: np.ndarray,
              min_contrast: float = 0.0) -> Targets:
    """The coarse ellipses of candidates (RAYS_FIRST rays from the moment
    ellipse); only those within FIRST_PASS_SLACK of the final limits."""
    level_in, level_out = _levels(grey, centre, affine)
    edges = _edges(grey, centre, affine, level_in, level_out, RHO_FIRST, STEPS_FIRST, RAYS_FIRST)
    conic, fit_ok, weight, res = _fit(edges)
    xy, axes, angle, aff = conic_geometry(conic)
    rms, n_used = _rms(weight, res)
    radius = np.sqrt(np.abs(np.linalg.det(affine)))
    ok = ((np.abs(level_in - level_out) >= 0.5 * min_contrast) & fit_ok & np.isfinite(xy).all(1)
          & np.isfinite(aff).all((1, 2)) & (np.linalg.norm(xy - centre, axis=1) < 0.5 * radius + 1.0)
          & (n_used >= MIN_COVERAGE * RAYS_FIRST / FIRST_PASS_SLACK ** 0.5)
          & (rms <= FIRST_PASS_SLACK * rms_limit(radius)))
    k = np.flatnonzero(ok)
    return _targets(xy[k], axes[k], angle[k], conic[k], dark[k], level_in[k], level_out[k], rms[k],
                    n_used[k] / RAYS_FIRST, np.where(weight[k, :, None] > 0, edges[k], np.nan), RAYS_FIRST)


def second_fit(grey: np.ndarray, first: Targets) -> tuple:
    """The final ellipses (RAYS rays from the first fit, the surroundings' level per
    ray); returns (targets, ok) with the first fit's codes carried over."""
    aff = _affine(first.axes_px, first.angle)
    edges = _edges(grey, first.xy_px, aff, first.level_in, _ground_per_ray(grey, first.xy_px, aff, first.level_out),
                   RHO_SECOND, STEPS_SECOND, RAYS)
    conic, ok, weight, res = _fit(edges)
    xy, axes, angle, _ = conic_geometry(conic)
    rms, n_used = _rms(weight, res)
    ok &= (np.isfinite(xy).all(1) & np.isfinite(axes).all(1)
           & (np.linalg.norm(xy - first.xy_px, axis=1) < 0.25 * first.radius_px + 0.5))
    t = _targets(xy, axes, angle, conic, first.dark, first.level_in, first.level_out, rms, n_used / RAYS,
                 np.where(weight[..., None] > 0, edges, np.nan), RAYS)
    t.code, t.code_state = first.code.copy(), first.code_state.copy()
    return t, ok


# -- the whole photo ---------------------------------------------------------------------------------
def detect(image: np.ndarray, *, polarity: str = "both", min_radius_px: float = 2.5,
           max_radius_px: float | None = None, min_contrast: float | None = None,
           codes: bool = True) -> Targets:
    """All circular targets of a photo (see the module docstring).

    image: (h, w) grey or (h, w, channels) colour, any numeric type.
    polarity: "dark" (dark targets on a light ground), "bright" (light or
        retro-reflective targets on a dark ground) or "both".
    min_radius_px, max_radius_px: the targets' radii (semi-axes) in pixels;
        the default largest is a sixteenth of the shorter image side.
    min_contrast: the smallest grey difference between a target and its
        surroundings (default: from the photo's grey range and noise).
    codes: read coded targets (solver.sensor.codes).
    """
    if polarity not in ("dark", "bright", "both"):
        raise ValueError(f"polarity must be 'dark', 'bright' or 'both', not {polarity!r}")
    grey = as_grey(image)
    xy, aff, dark, cmin = candidates(grey, polarity=polarity, min_radius_px=min_radius_px,
                                     max_radius_px=max_radius_px, min_contrast=min_contrast)
    if len(xy) == 0:
        return empty_targets()
    t = first_fit(grey, xy, aff, dark, cmin)
    if codes and len(t):  # read on the first ellipses, so that the rings' parts need no second fit
        band, clear = codes_.ring_samples(t.xy_px, _affine(t.axes_px, t.angle))
        t.code, t.code_state, _ = codes_.read_rings(sample(grey, band), sample(grey, clear), t.level_in, t.level_out)
        t = _drop_code_marks(t)
    t, ok = second_fit(grey, t)
    ok &= ((t.quality > 0) & (np.isfinite(t.edges_px).all(-1).mean(1) >= MIN_COVERAGE)
           & (t.rms_px <= rms_limit(t.radius_px)) & (t.radius_px >= 0.8 * min_radius_px)
           & (t.axes_px[:, 1] >= MIN_AXIS_RATIO * t.axes_px[:, 0]))
    if max_radius_px is not None:
        ok &= t.axes_px[:, 0] <= max_radius_px
    return _unique(t.subset(ok))


def _unique(t: Targets) -> Targets:
    """No two targets overlap: of two whose centres lie within the other's
    ellipse (OVERLAP times it), e.g. a foreshortened dot merged with part of its
    ring beside the dot itself, the one of better quality stays."""
    if len(t) < 2:
        return t
    tree = cKDTree(t.xy_px)
    pairs = tree.query_pairs(OVERLAP * float(np.max(t.axes_px[:, 0])), output_type="ndarray")
    if len(pairs) == 0:
        return t
    inv = np.linalg.inv(_affine(t.axes_px, t.angle))
    a, b = pairs[:, 0], pairs[:, 1]
    d = t.xy_px[b] - t.xy_px[a]
    rho_ab = np.linalg.norm(np.einsum("nij,nj->ni", inv[a], d), axis=1)  # b's centre in a's ellipse
    rho_ba = np.linalg.norm(np.einsum("nij,nj->ni", inv[b], d), axis=1)
    clash = (rho_ab < OVERLAP) | (rho_ba < OVERLAP)
    a, b = a[clash], b[clash]
    keep = np.ones(len(t), bool)
    for i in np.argsort(-np.minimum(t.quality[a], t.quality[b]), kind="stable"):  # the clearest decisions first
        if keep[a[i]] and keep[b[i]]:
            keep[b[i] if t.quality[a[i]] >= t.quality[b[i]] else a[i]] = False
    return t.subset(keep)


def _drop_code_marks(t: Targets) -> Targets:
    """Drop the targets that are parts of a coded target's ring: between its
    clear ring and the edge of its quiet zone, which a read code keeps clear of
    anything else; around a dot with marks that read as no code, only those
    smaller than the dot and of no better quality (neighbouring dots stay, and
    a piece of ring foreshortened into an ellipse does not drop a dot beside it)."""
    ringed = np.flatnonzero(t.code_state != codes_.NO_RING)
    if len(ringed) == 0 or len(t) < 2:
        return t
    pairs = cKDTree(t.xy_px[ringed]).query_ball_tree(cKDTree(t.xy_px), codes_.QUIET_RADIUS * float(
        np.max(t.axes_px[ringed, 0])))
    a = np.repeat(ringed, [len(p) for p in pairs])  # the ringed target
    b = np.fromiter((j for p in pairs for j in p), int, len(a))  # a target near it
    keep_pair = a != b
    a, b = a[keep_pair], b[keep_pair]
    inv = np.linalg.inv(_affine(t.axes_px[a], t.angle[a]))
    rho = np.linalg.norm(np.einsum("nij,nj->ni", inv, t.xy_px[b] - t.xy_px[a]), axis=1)
    part = (rho > codes_.CLEAR_INNER) & (rho < codes_.QUIET_RADIUS) & (t.code[b] == 0)
    unread = t.code[a] == 0  # marks around a dot, not read: perhaps neighbouring dots, keep those
    part &= ~unread | ((t.radius_px[b] < 0.8 * t.radius_px[a]) & (t.quality[b] <= t.quality[a]))
    keep = np.ones(len(t), bool)
    keep[b[part]] = False
    return t.subset(keep)


# -- eccentricity ------------------------------------------------------------------------------------------
def _ideal_conics(edges_px: np.ndarray, camera: Camera, params: np.ndarray):
    """Conics (n, 6) fitted to the edge points freed of lens distortion, in
    ideal image coordinates (mm, relative to the principal point, y up)."""
    ideal = cm.undistort(cm.pixel_to_image(edges_px, camera), params)
    return fit_conics(ideal, np.isfinite(ideal).all(-1).astype(float))


def _cone(conic: np.ndarray, c: float) -> np.ndarray:
    """The cone (n, 3, 3) of rays through the ellipse: ``d^T Q d = 0`` for camera-frame
    directions d = (x, y, -c) of the ideal image points (x, y)."""
    A, B, C, D, E, F = conic.T
    M = np.stack([np.stack([A, B / 2, D / 2], -1), np.stack([B / 2, C, E / 2], -1),
                  np.stack([D / 2, E / 2, F], -1)], -2)
    K = np.diag([1.0, 1.0, -1.0 / c])  # (x, y, 1) = K d
    return K.T @ M @ K


def circle_normals(edges_px: np.ndarray, camera: Camera, params: np.ndarray) -> np.ndarray:
    """The two possible normals (n, 2, 3) (camera frame, unit, toward the
    camera) of the circles whose images have these edge points."""
    conic, ok = _ideal_conics(edges_px, camera, params)
    Q = _cone(conic, params[cm.C])
    Q = np.where(np.isfinite(Q), Q, 0.0)
    lam, V = np.linalg.eigh(Q)
    # make two eigenvalues positive and one negative
    flip = (lam > 0).sum(1) == 1
    lam = np.where(flip[:, None], -lam[:, ::-1], lam)
    V = np.where(flip[:, None, None], V[:, :, ::-1], V)
    # lam ascending: l3 < 0 < l2 <= l1 (columns 0, 1, 2 hold l3, l2, l1)
    l3, l2, l1 = lam[:, 0], lam[:, 1], lam[:, 2]
    e3, e1 = V[:, :, 0], V[:, :, 2]
    with np.errstate(invalid="ignore"):
        g1 = np.sqrt(np.clip((l1 - l2) / (l1 - l3), 0, None))
        g3 = np.sqrt(np.clip((l2 - l3) / (l1 - l3), 0, None))
    out = np.stack([g1[:, None] * e1 + g3[:, None] * e3, -g1[:, None] * e1 + g3[:, None] * e3], 1)
    out = np.where((out[..., 2:3] < 0), -out, out)  # toward the camera: +z (the camera looks along -z)
    out[~ok] = np.nan
    return out


def corrected_centres(edges_px: np.ndarray, camera: Camera, params: np.ndarray, normals_cam: np.ndarray):
    """Image positions (n, 2) (pixel frame) of the centres of the circles with
    these edge points and plane normals ``normals_cam`` (n, 3, camera frame):
    the pole of the plane's vanishing line with respect to the imaged circle."""
    conic, ok = _ideal_conics(edges_px, camera, params)
    A, B, C, D, E, F = conic.T
    M = np.stack([np.stack([A, B / 2, D / 2], -1), np.stack([B / 2, C, E / 2], -1),
                  np.stack([D / 2, E / 2, F], -1)], -2)
    n = np.asarray(normals_cam, float)
    c = params[cm.C]
    # plane directions d (n . d = 0) seen at (x, y) = -c (d_x, d_y) / d_z: line n_x x + n_y y - c n_z = 0
    line = np.stack([n[:, 0], n[:, 1], -c * n[:, 2]], -1)
    M = np.where(np.isfinite(M), M, np.eye(3))
    p = np.linalg.solve(M, line[..., None])[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        ideal = p[:, :2] / p[:, 2:3]
    px = cm.image_to_pixel(cm.distort(ideal, params), camera)
    px[~ok | ~np.isfinite(px).all(1)] = np.nan
    return px
