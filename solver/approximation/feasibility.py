"""Feasibility before arithmetic: what the marks allow to orient, said in words
with the numbers, before any geometry is computed.

The rules are those of the approximation itself (counts of marks, no geometry):

* a camera is an image of at least MIN_IMAGE_PX pixels each way, with a
  positive pixel size and principal distance;
* the start is either two or more photos that each see
  ``control.MIN_CONTROL_MARKS`` (6) full control points, or the *first pair*:
  two photos with at least ``models.MIN_PAIR`` (8) common points;
* a further photo joins when it sees ``growth.MIN_RESECT`` (5) points already
  positioned (each seen on two joined photos) - space resection - or shares
  ``models.MIN_PAIR`` points, one of them positioned, with a joined photo -
  model connection.

Growing the start by these rules over the sparse co-visibility (no geometry)
gives the most the approximation could orient: a *block*.  Photos outside
it form other blocks or none.  The approximation is started in one block:
the one that holds the control (its positioned points carry at least
MIN_CONTROL_COORDINATES controlled coordinates), else the largest; the
others are named, with the numbers that join them short, and a warning says
whether the control lies in the solved block.  A project in which nothing
can be oriented raises ProjectError with the reason.

After the approximation, :func:`check_agreement` refuses a network whose
marks mostly had to be screened out (random marks, a wrong camera): such a
"solution" is no solution.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ..project import Project, ProjectError
from .control import MIN_CONTROL_MARKS, full_control
from .growth import MIN_RESECT
from .models import MIN_PAIR
from .observations import Observations

#: the smallest and the largest image (px, each way) that can be a photo
MIN_IMAGE_PX = 16
MAX_IMAGE_PX = 1_000_000
#: the pixel size (mm) a camera may have: from a tenth of the smallest sensor pixels to a
#: metre (1 = the trick of working in pixels: pixel_mm 1 and c in pixels)
MIN_PIXEL_MM, MAX_PIXEL_MM = 1e-5, 1e3
#: the principal distance as a multiple of the image diagonal: from a fish-eye (0.05, an
#: angle of view of 170 deg) to a telescope (1000, 0.06 deg)
MIN_C_PER_DIAGONAL, MAX_C_PER_DIAGONAL = 0.05, 1000.0
#: the a-priori standard deviation of a mark (px): above a ten-thousandth of a pixel (a
#: smaller one overflows the weights), at most the image's larger side
MIN_SIGMA_PX = 1e-4
#: coordinates and lengths (object units) at most this large in magnitude (ECEF metres are
#: 6.4e6, in mm 6.4e9), and standard deviations of control and scale bars, when not 0
#: (fixed), from MIN_SIGMA to MAX_COORDINATE
MAX_COORDINATE = 1e10
MIN_SIGMA = 1e-9
#: controlled coordinates a block's positioned points need for the control to fix its frame
MIN_CONTROL_COORDINATES = 7
#: blocks looked for at most (the rest of the photos are reported as not joined to any)
MAX_BLOCKS = 8
#: the approximation is refused when more than this share of the marks on its oriented
#: photos had to be screened out as wrong
MAX_SCREENED_SHARE = 0.5
#: photos and points named in one message at most
NAMED = 6


def names(ids, limit: int = NAMED) -> str:
    ids = list(ids)
    return ", ".join(ids[:limit]) + (f" and {len(ids) - limit} more" if len(ids) > limit else "")


@dataclass
class Block:
    photos: np.ndarray  # (m,) bool
    points: np.ndarray  # (n,) bool: points positioned by the block (seen on two of its photos)
    start: str  # how it starts, in words
    control_coordinates: int = 0  # controlled coordinates among its points


@dataclass
class Feasibility:
    """What can be oriented: the block the approximation starts in and why the
    other photos are out of reach."""

    allowed: np.ndarray  # (m,) bool: photos of the chosen block(s)
    blocks: list = field(default_factory=list)  # Block, the chosen one first
    reasons: dict = field(default_factory=dict)  # photo index -> why it cannot be joined
    warnings: list = field(default_factory=list)


def camera_problem(width_px, height_px, pixel_mm, c_mm, params=None) -> str:
    """What makes these values impossible for a camera, in words ("" when nothing
    does): the image size, the pixel size, the principal distance against the
    image diagonal, and the other parameters finite."""
    w, h, pix, c = float(width_px), float(height_px), float(pixel_mm), float(c_mm)
    if not (np.isfinite(w) and np.isfinite(h)) or min(w, h) < MIN_IMAGE_PX:
        return f"the image is {w:g} x {h:g} px; a photo needs at least {MIN_IMAGE_PX} px each way (is the size in pixels?)"
    if max(w, h) > MAX_IMAGE_PX:
        return f"the image is {w:g} x {h:g} px; at most {MAX_IMAGE_PX} px each way (is the size in pixels?)"
    if not (np.isfinite(pix) and pix > 0):
        return f"the pixel size must be a positive number of mm, not {pix:g}"
    if not MIN_PIXEL_MM <= pix <= MAX_PIXEL_MM:
        return (f"a pixel of {pix:g} mm is not a camera's (between {MIN_PIXEL_MM:g} and {MAX_PIXEL_MM:g} mm; "
                "is it in mm?)")
    if not (np.isfinite(c) and c > 0):
        return f"the principal distance c must be a positive number of mm, not {c:g}"
    diag = float(np.hypot(w, h)) * pix
    if not MIN_C_PER_DIAGONAL * diag <= c <= MAX_C_PER_DIAGONAL * diag:
        fov = float(np.degrees(2 * np.arctan2(diag / 2, c)))
        return (f"the principal distance c = {c:g} mm is {c / diag:.3g} times the image diagonal ({diag:.4g} mm): "
                f"an angle of view of {fov:.3g} deg; a lens has between {MIN_C_PER_DIAGONAL:g} and "
                f"{MAX_C_PER_DIAGONAL:g} times (are c and the pixel size both in mm?)")
    if params is not None:
        from ..project import PARAM_NAMES
        bad = [nm for nm, v in zip(PARAM_NAMES, np.asarray(params, float)) if not np.isfinite(v)]
        if bad:
            return f"the parameter(s) {' '.join(bad)} are not finite numbers"
    return ""


def check_cameras(project: Project) -> None:
    """Raise ProjectError for a camera that cannot be a camera (camera_problem)."""
    if not project.cameras:
        raise ProjectError("the project has no camera")
    for cam in project.cameras:
        why = camera_problem(cam.width_px, cam.height_px, cam.pixel_mm, cam.params[0], cam.params)
        if why:
            raise ProjectError(f"camera {cam.id}: {why}")


def value_problem(value, *, sigma: bool = False, sigma_px: bool = False, image_px: float = np.inf,
                  length: bool = False) -> str:
    """What is wrong with a number of the project ("" when nothing): a
    coordinate (default), a length (positive), a standard deviation of control
    or a scale bar (0 = fixed, else MIN_SIGMA .. MAX_COORDINATE) or of a mark
    (sigma_px: MIN_SIGMA_PX .. the image's larger side ``image_px``)."""
    v = float(value)
    if not np.isfinite(v):
        return f"{v!r} is not a finite number"
    if sigma_px:
        if not v > 0:
            return f"a mark's standard deviation must be positive, not {v:g} px"
        if v < MIN_SIGMA_PX:
            return (f"a mark's standard deviation of {v:g} px is below {MIN_SIGMA_PX:g} px (no measurement is that "
                    "precise; its weight would overflow)")
        if v > image_px:
            return f"a mark's standard deviation of {v:g} px is larger than the image ({image_px:g} px)"
        return ""
    if sigma:
        if v < 0:
            return f"a standard deviation must not be negative ({v:g})"
        if v != 0 and not MIN_SIGMA <= v <= MAX_COORDINATE:
            return (f"a standard deviation of {v:g} is outside {MIN_SIGMA:g} .. {MAX_COORDINATE:g} object units "
                    "(0 holds the value fixed)")
        return ""
    if length and not v > 0:
        return f"a length must be positive, not {v:g}"
    if length and v < MIN_SIGMA:
        return f"a length of {v:g} is below {MIN_SIGMA:g} object units"
    if abs(v) > MAX_COORDINATE:
        return f"{v:g} is larger than any coordinate ({MAX_COORDINATE:g} object units at most)"
    return ""


def check_values(project: Project) -> None:
    """Raise ProjectError, naming the photo and point, for a number of the project
    out of range (value_problem): marks' standard deviations, control
    coordinates and standard deviations, scale bars, check points.  The
    readers check the same with the file and line; this is for projects built
    by other means (the add-on, a script)."""
    P = project
    ids = P.point_ids
    mk = P.marks
    if len(mk):
        size = np.array([max(c.width_px, c.height_px) for c in P.cameras], float)
        lim = size[np.array([ph.camera for ph in P.photos], int)][mk.photo] if P.photos else np.zeros(0)
        s = mk.sigma_px
        bad = ~(np.isfinite(s) & (s >= MIN_SIGMA_PX) & (s <= lim))
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise ProjectError(f"photo {P.photos[mk.photo[k]].id}, point {ids[mk.point[k]]}: "
                               + value_problem(s[k], sigma_px=True, image_px=float(lim[k]))
                               + (f" ({int(bad.sum())} marks like it)" if bad.sum() > 1 else ""))
    ct = P.control
    for i in range(len(ct)):
        for k, ax in enumerate("XYZ"):
            x, sg = ct.xyz[i, k], ct.sigma[i, k]
            why = (value_problem(x) if np.isfinite(x) else "") or \
                (value_problem(sg, sigma=True) if np.isfinite(x) else "")
            if why:
                raise ProjectError(f"control point {ids[ct.point[i]]}, {ax}: {why}")
    sb = P.scalebars
    for i in range(len(sb)):
        why = value_problem(sb.distance[i], length=True) or value_problem(sb.sigma[i], sigma=True)
        if sb.a[i] == sb.b[i]:
            why = "a scale bar needs two different points"
        if why:
            raise ProjectError(f"scale bar {ids[sb.a[i]]}-{ids[sb.b[i]]}: {why}")
    ck = P.checkpoints
    for i in range(len(ck)):
        for k, ax in enumerate("XYZ"):
            why = value_problem(ck.xyz[i, k])
            if why:
                raise ProjectError(f"check point {ids[ck.point[i]]}, {ax}: {why}")


def count_reasons(reasons, cut=(",", " (")) -> str:
    """Reasons counted, the most frequent first: 'outside the image: 12; ...' (each
    sentence up to the first of ``cut``)."""
    counts: dict = {}
    for why in reasons:
        key = why
        for c in cut:
            key = key.split(c)[0]
        counts[key] = counts.get(key, 0) + 1
    return "; ".join(f"{k}: {v}" for k, v in sorted(counts.items(), key=lambda kv: -kv[1]))


def _mark_summary(obs: Observations) -> str:
    """Why the marks are unusable, counted: 'outside the image: 12; ...'."""
    return count_reasons(obs.reason.values())


def grow_block(A: sp.csr_matrix, C: sp.csr_matrix, joined: np.ndarray, known: np.ndarray,
               candidates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The photos (of ``candidates``) the rules join to the photos ``joined``,
    and the points positioned then: (photos (m,) bool, points (n,) bool).

    A: photos x points incidence of the usable marks; C: common points of photo pairs;
    known: points positioned at the start (the first pair's common points, the control)."""
    joined = joined.copy()
    known = known.copy()
    AT = A.T.tocsr()
    Cc = C.tocsr()
    while True:
        known |= np.asarray(AT @ joined.astype(np.int32)).ravel() >= 2
        cnt = np.asarray(A @ known.astype(np.int32)).ravel()
        open_ = candidates & ~joined
        by_resection = open_ & (cnt >= MIN_RESECT)
        rest = np.flatnonzero(open_ & ~by_resection & (cnt >= 1))
        by_model = np.zeros_like(joined)
        if len(rest):
            sub = Cc[rest][:, np.flatnonzero(joined)]
            best = np.asarray(sub.max(axis=1).todense()).ravel() if sub.shape[1] else np.zeros(len(rest))
            by_model[rest[best >= MIN_PAIR]] = True
        new = by_resection | by_model
        if not new.any():
            return joined, known
        joined |= new


def _best_pair(C: sp.csr_matrix, allowed: np.ndarray):
    """(i, j, common points) of the allowed pair with most common points, or None."""
    U = sp.triu(C, k=1).tocoo()
    ok = allowed[U.row] & allowed[U.col]
    if not ok.any():
        return None
    k = int(np.argmax(np.where(ok, U.data, -1)))
    return int(U.row[k]), int(U.col[k]), int(U.data[k])


def check(project: Project, obs: Observations, use: np.ndarray, A: sp.csr_matrix, C: sp.csr_matrix) -> Feasibility:
    """What the marks allow to orient (module docstring).  Raises ProjectError
    when nothing can be oriented, with the reason and the numbers."""
    P = project
    m, n = P.n_photos, P.n_points
    if m == 0:
        raise ProjectError("the project has no photos")
    ids = [ph.id for ph in P.photos]
    nm = np.bincount(obs.photo[use], minlength=m)
    if not use.any():
        why = f" ({_mark_summary(obs)})" if obs.reason else ""
        raise ProjectError(f"no usable marks: the project has {len(obs.photo)} marks on {m} photos{why}; "
                           f"mark at least {MIN_PAIR} common points on two photos")
    with_marks = nm > 0
    if with_marks.sum() < 2:
        i = int(np.flatnonzero(with_marks)[0])
        raise ProjectError(f"only photo {ids[i]} has usable marks ({nm[i]}): a network needs two photos or "
                           f"more with at least {MIN_PAIR} common points (one photo with control points: "
                           f"python -m solver calibrate-photo)")
    A = (A > 0).astype(np.int32).tocsr()
    got = full_control(P)
    ctrl_known = np.zeros(n, bool)
    ctrl_photos = np.zeros(m, bool)
    if got is not None:
        _, has, _ = got
        ctrl_known = has
        ctrl_photos = np.asarray(A @ has.astype(np.int32)).ravel() >= MIN_CONTROL_MARKS
    coords = np.zeros(n, int)
    if len(P.control):
        np.add.at(coords, P.control.point, np.isfinite(P.control.xyz).sum(1))

    blocks: list = []
    remaining = with_marks.copy()
    if ctrl_photos.sum() >= 2:  # the start from the control: all photos oriented from it at once
        ph, pts = grow_block(A, C, ctrl_photos, ctrl_known, with_marks)
        blocks.append(Block(ph, pts, f"{int(ctrl_photos.sum())} photos that see {MIN_CONTROL_MARKS} or more "
                                     f"control points", int(coords[pts].sum())))
        remaining &= ~ph
    while remaining.sum() >= 2 and len(blocks) < MAX_BLOCKS:
        best = _best_pair(C, remaining)
        if best is None or best[2] < MIN_PAIR:
            break
        i, j, k = best
        seed = np.zeros(m, bool)
        seed[[i, j]] = True
        common = np.asarray((A[i].multiply(A[j])).todense()).ravel() > 0
        ph, pts = grow_block(A, C, seed, common, remaining)
        blocks.append(Block(ph, pts, f"the pair {ids[i]} and {ids[j]} ({k} common points)",
                            int(coords[pts].sum())))
        remaining &= ~ph
    if not blocks:
        best = _best_pair(C, with_marks)
        if best is None:
            raise ProjectError(f"no two photos share a point: the first pair needs at least {MIN_PAIR} common "
                               f"points ({int(with_marks.sum())} photos with marks)")
        i, j, k = best
        raise ProjectError(f"the first pair needs at least {MIN_PAIR} common points; the best pair, {ids[i]} and "
                           f"{ids[j]}, shares {k}" + ("" if got is None else
                                                      f", and fewer than two photos see {MIN_CONTROL_MARKS} full "
                                                      f"control points"))
    # the block to solve: the one that holds the control, else the largest
    has_control = [b.control_coordinates >= MIN_CONTROL_COORDINATES for b in blocks]
    order = sorted(range(len(blocks)), key=lambda b: (not has_control[b], -int(blocks[b].photos.sum()),
                                                       -int(nm[blocks[b].photos].sum())))
    blocks = [blocks[b] for b in order]
    chosen = blocks[0]
    feas = Feasibility(chosen.photos.copy(), blocks)
    _explain_out_of_reach(feas, P, A, C, nm, with_marks, ids)
    if len(blocks) > 1 or (~chosen.photos & with_marks).any():
        feas.warnings.append(_blocks_sentence(blocks, chosen, with_marks, ids, len(P.control) > 0))
    return feas


def _explain_out_of_reach(feas: Feasibility, P: Project, A, C, nm, with_marks, ids) -> None:
    """The reason for every photo outside the chosen block, with its numbers."""
    chosen = feas.blocks[0]
    m = P.n_photos
    out = np.flatnonzero(~chosen.photos & with_marks)
    if not len(out):
        return
    seen = np.asarray(A[out] @ chosen.points.astype(np.int32)).ravel()
    sub = C.tocsr()[out][:, np.flatnonzero(chosen.photos)]
    most = np.asarray(sub.max(axis=1).todense()).ravel() if sub.shape[1] else np.zeros(len(out))
    block_of = np.full(m, -1)
    for b, blk in enumerate(feas.blocks[1:], 1):
        block_of[blk.photos] = b
    for i, s, c in zip(out, seen, most):
        b = block_of[i]
        where = (f"in block {b + 1} ({int(feas.blocks[b].photos.sum())} photos, started from "
                 f"{feas.blocks[b].start}), not joined to the solved block" if b > 0
                 else "not joined to the solved block, nor to any other")
        feas.reasons[int(i)] = (f"{where}: it sees {int(s)} of the solved block's positioned points "
                                f"({MIN_RESECT} needed) and shares at most {int(c)} points with one of its photos "
                                f"({MIN_PAIR} needed for a model)")


def _blocks_sentence(blocks, chosen: Block, with_marks, ids, any_control: bool) -> str:
    m_out = np.flatnonzero(~chosen.photos & with_marks)
    loose = int((with_marks & ~np.any([b.photos for b in blocks], axis=0)).sum())
    parts = [f"the photos form {len(blocks)} blocks that the marks do not join" if len(blocks) > 1
             else "the photos form one block"]
    if loose:
        parts[0] += f", and {loose} photo(s) join no block"
    what = ("with the control" if chosen.control_coordinates >= MIN_CONTROL_COORDINATES
            else ("without enough control to fix its frame" if any_control else "the largest"))
    parts.append(f"solved: block 1, {int(chosen.photos.sum())} photos ({names(np.array(ids)[chosen.photos])}) "
                 f"started from {chosen.start}, {what}")
    for b, blk in enumerate(blocks[1:], 2):
        ctl = (f"it holds {blk.control_coordinates} controlled coordinates, unused"
               if blk.control_coordinates else "no control")
        parts.append(f"not solved: block {b}, {int(blk.photos.sum())} photos ({names(np.array(ids)[blk.photos])}), "
                     f"{ctl}")
    if any_control and chosen.control_coordinates < MIN_CONTROL_COORDINATES:
        parts.append("no block holds enough control to fix its frame")
    parts.append(f"{len(m_out)} photo(s) left out; solve the blocks separately, or mark points that join them")
    return "; ".join(parts)


def screened_count(obs: Observations, oriented: np.ndarray, use_before: np.ndarray, screened: dict) -> tuple:
    """(marks screened out, marks) among the marks ``use_before`` of the photos ``oriented``."""
    on = use_before & oriented[obs.photo]
    return sum(1 for k in screened if 0 <= k < len(on) and on[k]), int(on.sum())


def check_agreement(obs: Observations, oriented: np.ndarray, use_before: np.ndarray, screened: dict) -> None:
    """Refuse an approximation whose marks mostly had to be screened out as
    wrong (ProjectError): random marks, or a camera of the wrong size."""
    n_scr, total = screened_count(obs, oriented, use_before, screened)
    if total == 0:
        return
    if n_scr > MAX_SCREENED_SHARE * total:
        ids = [ph.id for ph in obs.P.photos]
        raise ProjectError(f"the marks do not fit one geometry: {n_scr} of the {total} marks on the "
                           f"{int(oriented.sum())} photos that could be oriented "
                           f"({names(np.array(ids)[oriented])}) disagree with every orientation "
                           f"({100 * n_scr / total:.0f} %, at most {100 * MAX_SCREENED_SHARE:.0f} % can be "
                           f"screened as wrong marks): are the point ids, the photos and the camera's image size "
                           f"right?")
