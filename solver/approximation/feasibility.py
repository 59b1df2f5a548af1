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

#: the smallest image (px, each way) that can be a photo
MIN_IMAGE_PX = 16
#: controlled coordinates a block's positioned points need for the control to fix its frame
MIN_CONTROL_COORDINATES = 7
#: blocks looked for at most (the rest of the photos are reported as not joined to any)
MAX_BLOCKS = 8
#: the approximation is refused when more than this share of the marks on its oriented
#: photos had to be screened out as wrong
MAX_SCREENED_SHARE = 0.5
#: photos and points named in one message at most
NAMED = 6


def _names(ids, limit: int = NAMED) -> str:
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


def check_cameras(project: Project) -> None:
    """Raise ProjectError for a camera that cannot be a camera."""
    if not project.cameras:
        raise ProjectError("the project has no camera")
    for cam in project.cameras:
        w, h, pix, c = float(cam.width_px), float(cam.height_px), float(cam.pixel_mm), float(cam.params[0])
        if not (np.isfinite(w) and np.isfinite(h)) or min(w, h) < MIN_IMAGE_PX:
            raise ProjectError(f"camera {cam.id}: the image is {w:g} x {h:g} px; a photo needs at least "
                               f"{MIN_IMAGE_PX} px each way (is the size in pixels?)")
        if not (np.isfinite(pix) and pix > 0):
            raise ProjectError(f"camera {cam.id}: the pixel size must be a positive number of mm, not {pix:g}")
        if not (np.isfinite(c) and c > 0):
            raise ProjectError(f"camera {cam.id}: the principal distance c must be a positive number of mm, "
                               f"not {c:g}")


def _mark_summary(obs: Observations) -> str:
    """Why the marks are unusable, counted: 'outside the image 12, ...'."""
    counts: dict = {}
    for why in obs.reason.values():
        key = why.split(",")[0].split(" (")[0]
        counts[key] = counts.get(key, 0) + 1
    return "; ".join(f"{k}: {v}" for k, v in sorted(counts.items(), key=lambda kv: -kv[1]))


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
    parts.append(f"solved: block 1, {int(chosen.photos.sum())} photos ({_names(np.array(ids)[chosen.photos])}) "
                 f"started from {chosen.start}, {what}")
    for b, blk in enumerate(blocks[1:], 2):
        ctl = (f"it holds {blk.control_coordinates} controlled coordinates, unused"
               if blk.control_coordinates else "no control")
        parts.append(f"not solved: block {b}, {int(blk.photos.sum())} photos ({_names(np.array(ids)[blk.photos])}), "
                     f"{ctl}")
    if any_control and chosen.control_coordinates < MIN_CONTROL_COORDINATES:
        parts.append("no block holds enough control to fix its frame")
    parts.append(f"{len(m_out)} photo(s) left out; solve the blocks separately, or mark points that join them")
    return "; ".join(parts)


def check_agreement(obs: Observations, oriented: np.ndarray, use_before: np.ndarray, screened: dict) -> None:
    """Refuse an approximation whose marks mostly had to be screened out as
    wrong (ProjectError): random marks, or a camera of the wrong size."""
    on = use_before & oriented[obs.photo]
    total = int(on.sum())
    if total == 0:
        return
    scr = np.array([k for k in screened if 0 <= k < len(obs.photo) and on[k]], int)
    if len(scr) > MAX_SCREENED_SHARE * total:
        ids = [ph.id for ph in obs.P.photos]
        raise ProjectError(f"the marks do not fit one geometry: {len(scr)} of the {total} marks on the "
                           f"{int(oriented.sum())} photos that could be oriented "
                           f"({_names(np.array(ids)[oriented])}) disagree with every orientation "
                           f"({100 * len(scr) / total:.0f} %, at most {100 * MAX_SCREENED_SHARE:.0f} % can be "
                           f"screened as wrong marks): are the point ids, the photos and the camera's image size "
                           f"right?")
