"""Sub-pixel refinement of a mark on an image: circular targets and corners.

Images are 2-D float arrays (grey values) indexed ``image[row, column]`` with
row 0 at the top, so pixel (column i, row j) covers ``[i, i+1] x [j, j+1]`` in
the pixel frame of ``solver.project`` (x right, y down, centre of the top-left
pixel at (0.5, 0.5)).  Every function takes and returns positions in that
frame.

Two refinements:

* :func:`refine_blob`: the centre of a bright or dark (elliptical) blob, e.g. a
  retro-reflective or printed circular target.  A threshold halfway between
  the blob and its background gives a weighted centroid (the first guess);
  rays from it find the sub-pixel edge points where the (lightly smoothed)
  image crosses the threshold, and an algebraic conic fit to those points gives
  the ellipse and its centre.  Note that under perspective the centre of the
  imaged ellipse is not exactly the image of the circle's centre (the
  eccentricity error, below 0.1 px for small targets).
* :func:`refine_corner`: the Förstner operator: the point that is closest, in
  the least-squares sense, to all the lines through each pixel along the edge
  direction (perpendicular to the gradient), weighted by the squared gradient.
  It finds L-corners, X-corners (checkerboards) and line crossings.

Both return a :class:`Refined` with the position and a success flag with a
reason, so a user interface can say why a refinement was refused.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Refined:
    xy_px: np.ndarray  # (2,) refined position (pixel frame); the input when not ok
    ok: bool
    message: str = ""
    #: blob: (a, b, angle_rad) semi-axes and orientation of the fitted ellipse;
    #: corner: (sx, sy, roundness) precision measures of the Förstner normal matrix
    shape: tuple = ()


# -- small image tools ----------------------------------------------------------
def _gauss_kernel(sigma: float) -> np.ndarray:
    r = max(1, int(np.ceil(3 * sigma)))
    t = np.arange(-r, r + 1, dtype=float)
    k = np.exp(-0.5 * (t / sigma) ** 2)
    return k / k.sum()


def _convolve_separable(image: np.ndarray, k_cols: np.ndarray, k_rows: np.ndarray) -> np.ndarray:
    """Correlate with ``k_cols`` along x (columns) and ``k_rows`` along y (rows),
    both odd-length and centred, with edge replication."""
    r = len(k_cols) // 2
    a = np.pad(np.asarray(image, float), r, mode="edge")
    a = sum(k_cols[i] * a[:, i:i + a.shape[1] - 2 * r] for i in range(len(k_cols)))
    a = sum(k_rows[i] * a[i:i + a.shape[0] - 2 * r, :] for i in range(len(k_rows)))
    return a


def smooth(image: np.ndarray, sigma: float) -> np.ndarray:
    """Separable Gaussian blur with edge replication."""
    if sigma <= 0:
        return np.asarray(image, float)
    k = _gauss_kernel(sigma)
    return _convolve_separable(image, k, k)


def gaussian_gradient(image: np.ndarray, sigma: float):
    """(gx, gy): derivatives along x (columns) and y (rows, downwards) of the
    Gaussian-smoothed image, by sampled derivative-of-Gaussian kernels.  Nearly
    isotropic, unlike central differences, whose direction is biased on edges
    that are not axis-aligned (which biases corners by tenths of a pixel)."""
    k = _gauss_kernel(sigma)
    r = len(k) // 2
    t = np.arange(-r, r + 1, dtype=float)
    dk = t / sigma ** 2 * k  # correlation kernel of d/dt (G * I)
    dk /= np.sum(t * dk)  # exact on linear ramps
    return _convolve_separable(image, dk, k), _convolve_separable(image, k, dk)


def sample_bilinear(image: np.ndarray, xy_px: np.ndarray) -> np.ndarray:
    """Grey values at pixel-frame positions (..., 2) by bilinear interpolation
    between pixel centres; nan outside the image."""
    xy = np.asarray(xy_px, float)
    h, w = image.shape
    c = xy[..., 0] - 0.5  # column coordinate of pixel centres
    r = xy[..., 1] - 0.5
    inside = (c >= 0) & (c <= w - 1) & (r >= 0) & (r <= h - 1)
    c0 = np.clip(np.floor(c).astype(int), 0, max(w - 2, 0))
    r0 = np.clip(np.floor(r).astype(int), 0, max(h - 2, 0))
    fc = np.clip(c - c0, 0, 1)
    fr = np.clip(r - r0, 0, 1)
    c1 = np.minimum(c0 + 1, w - 1)
    r1 = np.minimum(r0 + 1, h - 1)
    v = (image[r0, c0] * (1 - fc) * (1 - fr) + image[r0, c1] * fc * (1 - fr)
         + image[r1, c0] * (1 - fc) * fr + image[r1, c1] * fc * fr)
    return np.where(inside, v, np.nan)


def window(image: np.ndarray, xy_px, half: int):
    """The square window of ``2*half+1`` pixels around the pixel containing
    ``xy_px``, clipped to the image; returns (patch, (col0, row0))."""
    h, w = image.shape
    ci, ri = int(np.floor(xy_px[0])), int(np.floor(xy_px[1]))
    c0, c1 = max(0, ci - half), min(w, ci + half + 1)
    r0, r1 = max(0, ri - half), min(h, ri + half + 1)
    if c1 - c0 < 3 or r1 - r0 < 3:
        return None, (c0, r0)
    return np.asarray(image[r0:r1, c0:c1], float), (c0, r0)


# -- conics ---------------------------------------------------------------------------
def fit_conic(xy: np.ndarray) -> np.ndarray:
    """Algebraic ellipse fit (Fitzgibbon, Pilu & Fisher 1999, in the numerically
    stable form of Halir & Flusser 1998): the conic
    ``a x^2 + b xy + c y^2 + d x + e y + f = 0`` with ``4ac - b^2 = 1`` that
    minimises the algebraic distance.  Points are centred and scaled first."""
    xy = np.asarray(xy, float)
    m = xy.mean(axis=0)
    s = np.sqrt(np.mean(np.sum((xy - m) ** 2, axis=1))) or 1.0
    x, y = ((xy - m) / s).T
    D1 = np.column_stack([x * x, x * y, y * y])
    D2 = np.column_stack([x, y, np.ones_like(x)])
    S1, S2, S3 = D1.T @ D1, D1.T @ D2, D2.T @ D2
    T = -np.linalg.solve(S3, S2.T)
    M = S1 + S2 @ T
    M = np.array([M[2] / 2, -M[1], M[0] / 2])
    w, v = np.linalg.eig(M)
    v = np.real(v)
    cond = 4 * v[0] * v[2] - v[1] ** 2
    k = np.flatnonzero(cond > 0)
    if len(k) == 0:
        raise np.linalg.LinAlgError("no ellipse fits these points")
    a1 = v[:, k[0]]
    a = np.concatenate([a1, T @ a1])
    # undo the normalisation x' = (x - m)/s
    A, B, C, D, E, F = a
    mx, my = m
    A2, B2, C2 = A / s ** 2, B / s ** 2, C / s ** 2
    D2_ = D / s - 2 * A2 * mx - B2 * my
    E2_ = E / s - 2 * C2 * my - B2 * mx
    F2_ = (F + A2 * mx * mx + B2 * mx * my + C2 * my * my
           - (D / s) * mx - (E / s) * my)
    return np.array([A2, B2, C2, D2_, E2_, F2_])


def conic_centre(conic: np.ndarray) -> np.ndarray:
    A, B, C, D, E, _ = conic
    return np.linalg.solve([[2 * A, B], [B, 2 * C]], [-D, -E])


def conic_axes(conic: np.ndarray):
    """(a, b, angle): semi-axes (a >= b) and the angle of the major axis."""
    A, B, C, D, E, F = conic
    x0, y0 = conic_centre(conic)
    f0 = A * x0 * x0 + B * x0 * y0 + C * y0 * y0 + D * x0 + E * y0 + F
    ev, evec = np.linalg.eigh([[A, B / 2], [B / 2, C]])
    with np.errstate(invalid="ignore", divide="ignore"):
        axes = np.sqrt(-f0 / ev)
    i = int(np.argmax(axes))
    ang = float(np.arctan2(evec[1, i], evec[0, i]))
    return float(axes[i]), float(axes[1 - i]), ang


# -- blobs ------------------------------------------------------------------------------
def _otsu(values: np.ndarray) -> float:
    v = np.sort(values.ravel())
    n = len(v)
    cs = np.cumsum(v)
    k = np.arange(1, n)
    w0 = k / n
    m0 = cs[:-1] / k
    m1 = (cs[-1] - cs[:-1]) / (n - k)
    between = w0 * (1 - w0) * (m0 - m1) ** 2
    i = int(np.argmax(between))
    return 0.5 * (m0[i] + m1[i])  # halfway between the two class means


def _component(mask: np.ndarray, seed) -> np.ndarray:
    """The 4-connected component of ``mask`` containing ``seed`` (row, col)
    (or the nearest True pixel to it)."""
    if not mask.any():
        return mask
    r, c = seed
    if not mask[r, c]:
        rr, cc = np.nonzero(mask)
        k = int(np.argmin((rr - r) ** 2 + (cc - c) ** 2))
        r, c = rr[k], cc[k]
    out = np.zeros_like(mask)
    out[r, c] = True
    while True:  # grow by dilation restricted to the mask (windows are small)
        grown = out.copy()
        grown[1:, :] |= out[:-1, :]
        grown[:-1, :] |= out[1:, :]
        grown[:, 1:] |= out[:, :-1]
        grown[:, :-1] |= out[:, 1:]
        grown &= mask
        if (grown == out).all():
            return out
        out = grown


def refine_blob(image: np.ndarray, xy_px, radius_px: float = 12.0, polarity: str = "auto",
                n_rays: int = 72, smooth_sigma: float = 0.7) -> Refined:
    """Centre of the circular (elliptical) target nearest ``xy_px``.

    radius_px: the search radius; the target must fit inside it, with some
        background around (it is grown once when the blob touches the border).
    polarity: "bright", "dark" or "auto" (the class the start point falls in).
    """
    start = np.asarray(xy_px, float)
    half = int(np.ceil(radius_px))
    for _attempt in range(3):
        res = _refine_blob_once(image, start, half, polarity, n_rays, smooth_sigma)
        if res.ok or res.message not in (_TOUCHES, _NO_CONTRAST):
            return res
        half = int(half * 1.8)
    return res


_TOUCHES = "the blob touches the search window; make the window larger"
_NO_CONTRAST = "no contrast around the mark"


def _refine_blob_once(image, start, half, polarity, n_rays, smooth_sigma) -> Refined:
    patch, (c0, r0) = window(image, start, half)
    if patch is None:
        return Refined(start, False, "the mark is at the edge of the image")
    lo, hi = np.percentile(patch, [2, 98])
    if hi - lo <= 1e-6 * max(1.0, abs(hi)):
        return Refined(start, False, _NO_CONTRAST)
    thr = _otsu(patch)
    seed = (int(np.clip(np.floor(start[1]) - r0, 0, patch.shape[0] - 1)),
            int(np.clip(np.floor(start[0]) - c0, 0, patch.shape[1] - 1)))
    if polarity == "auto":
        # the target is the class the start point is in (look at a 3x3 neighbourhood)
        rs, cs = seed
        near = patch[max(0, rs - 1):rs + 2, max(0, cs - 1):cs + 2].mean()
        polarity = "bright" if near > thr else "dark"
    sign = 1.0 if polarity == "bright" else -1.0
    fg = sign * (patch - thr) > 0
    comp = _component(fg, seed)
    if comp.sum() < 3:
        return Refined(start, False, "no blob under the mark")
    if comp[0, :].any() or comp[-1, :].any() or comp[:, 0].any() or comp[:, -1].any():
        return Refined(start, False, _TOUCHES)
    rr, cc = np.nonzero(comp)
    wgt = sign * (patch[rr, cc] - thr)
    centroid = np.array([np.sum(wgt * (cc + 0.5)) / wgt.sum() + c0, np.sum(wgt * (rr + 0.5)) / wgt.sum() + r0])
    # edge points: threshold crossings along rays from the centroid, on the smoothed patch
    sm = smooth(patch, smooth_sigma)
    # the threshold halfway between the blob's and the background's levels
    inside_level = np.median(sm[comp]) if comp.sum() > 8 else sm[comp].max() * sign
    ring = ~_dilate(comp, 2)
    outside_level = np.median(sm[ring]) if ring.any() else thr
    t_edge = 0.5 * (inside_level + outside_level)
    local = centroid - (c0, r0)
    extent = np.sqrt(comp.sum() / np.pi)  # equivalent radius
    r_max = min(half * 1.0, 3.0 * extent + 3.0)
    steps = np.arange(0.0, r_max, 0.1)
    ang = np.linspace(0, 2 * np.pi, n_rays, endpoint=False)
    dirs = np.column_stack([np.cos(ang), np.sin(ang)])
    pts = local[None, None, :] + steps[None, :, None] * dirs[:, None, :]  # (rays, steps, 2)
    prof = sign * (sample_bilinear(sm, pts) - t_edge)  # > 0 inside
    edges = []
    for k in range(n_rays):
        p = prof[k]
        neg = np.flatnonzero(~(p > 0))  # first sample not inside (nan counts as outside)
        if len(neg) == 0 or neg[0] == 0 or not np.isfinite(p[neg[0]]):
            continue
        i = neg[0]
        f = p[i - 1] / (p[i - 1] - p[i])
        edges.append(pts[k, i - 1] + f * (pts[k, i] - pts[k, i - 1]))
    if len(edges) < max(8, n_rays // 2):
        return Refined(centroid, False, "the blob's edge was not found all around; kept the centroid")
    edges = np.array(edges)
    try:
        conic = fit_conic(edges)
        centre = conic_centre(conic)
        a, b, angle = conic_axes(conic)
    except np.linalg.LinAlgError:
        return Refined(centroid, False, "no ellipse fits the blob's edge; kept the centroid")
    if not (np.all(np.isfinite(centre)) and np.isfinite(a) and np.isfinite(b)):
        return Refined(centroid, False, "no ellipse fits the blob's edge; kept the centroid")
    if np.linalg.norm(centre - local) > max(1.0, 0.5 * extent):
        return Refined(centroid, False, "the ellipse fit disagrees with the centroid; kept the centroid")
    return Refined(centre + (c0, r0), True, "", (a, b, angle))


def _dilate(mask: np.ndarray, n: int) -> np.ndarray:
    out = mask.copy()
    for _ in range(n):
        g = out.copy()
        g[1:, :] |= out[:-1, :]
        g[:-1, :] |= out[1:, :]
        g[:, 1:] |= out[:, :-1]
        g[:, :-1] |= out[:, 1:]
        out = g
    return out


# -- corners -------------------------------------------------------------------------------
def refine_corner(image: np.ndarray, xy_px, radius_px: float = 9.0, smooth_sigma: float = 1.0,
                  iterations: int = 20) -> Refined:
    """The corner (or line crossing) nearest ``xy_px`` by the Förstner operator.

    Each pixel's gradient g (derivative-of-Gaussian, ``smooth_sigma``) at its
    centre p says the corner x lies on the line ``g . (x - p) = 0``; the
    least-squares point of all those lines is ``(sum w g g^T) x = sum w g g^T p``
    with Gaussian weights w of width ``radius_px / 2`` around the current
    estimate, re-centred until it moves less than 0.001 px.  The rounded tip
    of the corner (within about 4 sigma, where the smoothed gradient turns
    between the two edge directions and would pull along the bisector of an
    L-corner) is faded out by a soft hole.  Refused when the normal matrix is
    near singular (a straight edge or a flat area: no corner to find).
    """
    start = np.asarray(xy_px, float)
    half = int(np.ceil(1.5 * radius_px + 3 * smooth_sigma)) + 2
    patch, (c0, r0) = window(image, start, half)
    if patch is None:
        return Refined(start, False, "the mark is at the edge of the image")
    gx, gy = gaussian_gradient(patch, smooth_sigma)  # at pixel centres; rows grow downwards = +y
    rows, cols = np.mgrid[0:patch.shape[0], 0:patch.shape[1]]
    px = cols + 0.5 + c0
    py = rows + 0.5 + r0
    # stay clear of the patch border, where the filters saw replicated pixels
    inner = np.zeros(patch.shape)
    b = int(np.ceil(3 * smooth_sigma)) + 1
    inner[b:-b, b:-b] = 1.0
    gxx_p, gxy_p, gyy_p = gx * gx * inner, gx * gy * inner, gy * gy * inner
    x = start.copy()
    sig = radius_px / 2.0
    hole = min(4.0 * smooth_sigma, 0.6 * radius_px)
    N = None
    for _ in range(iterations):
        d2 = (px - x[0]) ** 2 + (py - x[1]) ** 2
        wgt = np.exp(-0.5 * d2 / sig ** 2) * (1.0 - np.exp(-(d2 / hole ** 2) ** 2))
        gxx, gxy, gyy = (wgt * gxx_p).sum(), (wgt * gxy_p).sum(), (wgt * gyy_p).sum()
        N = np.array([[gxx, gxy], [gxy, gyy]])
        rhs = np.array([(wgt * (gxx_p * px + gxy_p * py)).sum(), (wgt * (gxy_p * px + gyy_p * py)).sum()])
        tr = gxx + gyy
        det = gxx * gyy - gxy * gxy
        if not tr > 1e-12:
            return Refined(start, False, "no contrast around the mark")
        q = 4 * det / tr ** 2  # Förstner's roundness: 1 for a perfect corner, 0 for an edge
        if q < 0.1:
            return Refined(start, False, "no corner here (an edge or a flat area)")
        new = np.linalg.solve(N, rhs)
        if np.linalg.norm(new - start) > radius_px:
            return Refined(start, False, "the corner found is outside the search window")
        moved = np.linalg.norm(new - x)
        x = new
        if moved < 1e-3:
            break
    Ninv = np.linalg.inv(N)
    return Refined(x, True, "", (float(np.sqrt(Ninv[0, 0])), float(np.sqrt(Ninv[1, 1])), float(q)))


def refine(image: np.ndarray, xy_px, kind: str = "blob", **options) -> Refined:
    """Dispatch on ``kind``: "blob" (also "bright", "dark") or "corner"."""
    if kind == "corner":
        return refine_corner(image, xy_px, **options)
    if kind in ("bright", "dark"):
        return refine_blob(image, xy_px, polarity=kind, **options)
    return refine_blob(image, xy_px, **options)
