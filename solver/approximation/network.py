"""Automatic approximations of every photo and point, with or without control
(Hattori & Myint 1995, made robust and fast for large networks): the
procedure, step by step.  Each step lives in its own module of this package.

1. The marks are checked (non-finite, outside the image, marked twice) and
   turned into reduced image vectors ``(x/c, y/c, -1)`` through the camera's
   given parameters (c from the camera table; unknown distortion is 0):
   observations.py.  What the marks allow to orient is checked before any
   geometry: the first pair, the photos that can join it, the blocks, and
   whether the control lies in the block that is solved (feasibility.py).
2. A start:
   * with control, photos that see six or more control points are oriented
     directly in the object frame (Bopp & Krauss's exact DLT, Okamoto's DLT
     with distortion, or a robust resection from the control); two or more
     of them make the start: control.py;
   * otherwise the datum model: the photo pairs with most common points (from
     the sparse co-visibility matrix) are oriented by the linear coplanarity
     condition and the strict relative orientation; the one with most
     agreeing points and the widest intersection wins.  A planar scene leaves
     two solutions: each is grown by a few photos and the better one kept:
     seed.py, models.py.
3. Growth: the photos that see most of the points already intersected are
   oriented by robust space resection, their points intersected, until no
   photo is left that sees enough known points (growth.py,
   triangulation.py).  A photo that fails is connected through the
   independent model with an oriented partner (coplanarity + scale from the
   common points) when it can be (models.py).
4. Refinement: whenever the number of oriented photos has doubled, and at
   the end, a few Levenberg-Marquardt steps on all photos and points at once
   (interior fixed, Huber weights, the points eliminated: the reduced camera
   system, on a thinned set of points) remove the drift a chain of
   resections leaves in large blocks (polish.py); the working threshold
   follows the network's residuals (screening.py).  The radial distortion of
   cameras that estimate k1 but that the polish did not reach gets a first
   value from the residuals (lens.py); marks whose residuals stay far beyond the rest are screened
   out and reported, as are both marks of a two-ray point whose rays miss
   each other (screening.py).  A photo most of whose marks were screened, or
   whose marks fit one orientation with x and y exchanged, is left unoriented
   with that reason.  A network grown from a datum model that its marks
   disagree with (a quarter screened, a quarter of the photos not oriented, or
   residuals twenty times their sigma: a wrong mark or a mirrored photo in the
   pair) is grown again from the best model without either photo of the pair,
   and the better one kept.
5. The frame: control, else the user frame, else a stated arbitrary frame
   (frame.py); then the result with a reason for every photo and point left
   out (reasons.py).
"""
from __future__ import annotations

import time
from typing import Callable, NamedTuple, Optional

import numpy as np

from ..project import Project, ProjectError
from ..result import Result, empty_result
from . import feasibility, frame
from .control import control_start, orient_leftovers
from .growth import LAST_MAJORITY, grow, refine_poses
from .lens import fit_radial, radial_unfitted
from .models import common_counts, connect_by_models, covisibility
from .observations import Observations, check_transposed
from .polish import polish
from .feasibility import check_cameras, check_values
from .reasons import finish
from .screening import adaptive_threshold, disagreeing_pairs, far_marks, final_threshold, inliers, \
    xy_swapped_photos
from .seed import datum_model
from .state import Network
from .triangulation import triangulate

#: the photos' own model (no control) judges the control only when it screened at most this
#: share of the marks and oriented every photo
CLEAN_SCREENED_SHARE = 0.01
#: the generous residual threshold while growing, as a fraction of the image diagonal
GROW_FRACTION = 0.02
#: rounds of growth by resection and model connection
GROWTH_ROUNDS = 5
#: a network grown from a datum model is grown again from the best model without either of its
#: photos when more than this share of its marks had to be screened out ...
RETRY_SCREENED_SHARE = 0.25
#: ... or fewer than this share of the photos with marks could be oriented, or the median residual
#: of its marks exceeds this many times their stated sigma and this many pixels
RETRY_ORIENTED_SHARE = 0.75
RETRY_RESIDUAL_SIGMAS = 20.0
RETRY_RESIDUAL_PX = 2.0


def approximate(project: Project, *, progress: Optional[Callable[[str, float], None]] = None) -> Result:
    """Approximations of every photo and point of the project (see the module docstring).

    progress(stage, fraction): optional callback.
    Returns a Result with stage "approximation".  Raises ProjectError, saying
    what is missing with the numbers, when nothing can be oriented (feasibility.py)."""
    t_start = time.perf_counter()
    P = project
    res = empty_result(P)
    res.stage = "approximation"
    m, n = P.n_photos, P.n_points
    warnings: list = []
    if progress:
        progress("approximation", 0.0)
    check_cameras(P)
    check_values(P)
    check_transposed(P)
    params = np.array([c.params for c in P.cameras], float).reshape(-1, 10)
    obs = Observations(P, params)
    use = obs.valid.copy()
    A = covisibility(obs.photo[use], obs.point[use], m, n)
    C = common_counts(A)
    # -- what can be oriented, before any geometry (ProjectError when nothing can) -----------------
    feas = feasibility.check(P, obs, use, A, C)
    warnings += feas.warnings
    b = _build(P, params, C, feas.allowed, progress)
    quality = _quality(b) if b.datum is not None else None
    if quality is not None and quality[0]:
        # the datum model may hold wrong marks that bent it (two ids swapped on one of its photos):
        # the network grown from the best model without either of its photos, if one disagrees less
        for i in b.datum[:2]:
            allowed = feas.allowed.copy()
            allowed[i] = False
            try:
                alt = _build(P, params, C, allowed, progress)
            except ProjectError:
                continue
            q_alt = _quality(alt) if alt.datum is not None else None
            if q_alt is not None and q_alt < quality:
                b, quality = alt, q_alt
    net, obs, use, screened, offset, datum, th_fin = b.net, b.obs, b.use, b.screened, b.offset, b.datum, b.th_fin
    in_object_frame = offset is not None
    feasibility.check_agreement(obs, net.oriented, obs.valid, screened)
    if progress:
        progress("approximation", 0.9)

    # -- frame, leftovers, result ---------------------------------------------------------------
    refused = None
    try:
        res.datum = frame.place(P, net, in_object_frame, offset, datum, warnings)
    except ProjectError as e:
        if not in_object_frame:
            raise
        refused = e
    if in_object_frame and (refused is not None or frame.fits_badly(P, net.xyz, net.known)):
        # a start from control that fits badly may have bent the network to wrong control (a mirrored
        # frame, wrong points): judge the control against the photos' own geometry, which raises
        # ProjectError, saying what is wrong, when it cannot be this project's control
        free = approximate(P.without_control())
        # control points far off are refused only when the photos' own model is clean: marks the
        # free approximation had to screen (blunders, a photo with x and y swapped) can bend it
        # by a tenth of its extent, and the adjustment's blunder detection then finds them
        clean = len(free.screened) <= CLEAN_SCREENED_SHARE * len(P.marks) and not free.unoriented
        frame.from_control(P, free.xyz, free.point_ok, [], refuse_outliers=clean)
        if refused is not None:
            raise refused
    if len(P.control) and not net.oriented.all():
        orient_leftovers(net, obs, use, th_fin)
    finish(res, net, obs, use, screened, C, warnings, t_start, feas.reasons)
    if progress:
        progress("approximation", 1.0)
    return res


class _Built(NamedTuple):
    """A network grown from one start: its observations (the camera's first distortion
    values in them), the marks used and screened, the control offset (None: a datum
    model's frame), the datum model (i, j, report) it grew from and the final threshold."""

    net: Network
    obs: Observations
    use: np.ndarray
    screened: dict
    offset: Optional[np.ndarray]
    datum: Optional[tuple]
    th_fin: np.ndarray  # the final screening threshold (reduced units, per mark)


def _build(P: Project, params: np.ndarray, C, allowed: np.ndarray, progress) -> _Built:
    """Steps 2-4 of the module docstring: a start (control, else the datum model
    among the photos ``allowed``), growth, refinement and screening."""
    m, n = P.n_photos, P.n_points
    obs = Observations(P, params)
    screened = {k: why for k, why in obs.reason.items()}
    use = obs.valid.copy()
    # thresholds (reduced units): generous while growing
    th_grow = obs.growth_threshold(GROW_FRACTION)

    net = Network.empty(m, n)
    # -- start by control (DLT or resection from control points), else by a datum model ----------
    offset = control_start(net, obs, use, th_grow)
    in_object_frame = offset is not None
    if in_object_frame:
        triangulate(net, obs, use, th_grow)
    if progress:
        progress("approximation", 0.1)
    datum = None
    if not in_object_frame:
        net, datum, why = datum_model(net, obs, use, th_grow, C, allowed)
        if datum is None:
            raise ProjectError(why)
    if progress:
        progress("approximation", 0.2)

    # -- growth ---------------------------------------------------------------------------------
    polish(net, obs, use, th_grow, iterations=3)
    for _ in range(GROWTH_ROUNDS):
        grow(net, obs, use, th_grow, progress=progress, total=m)
        if net.oriented.all():
            break
        if not connect_by_models(net, obs, use, th_grow, C):
            break
    if progress:
        progress("approximation", 0.75)

    # -- refinement, distortion, screening -----------------------------------------------------
    th_work = adaptive_threshold(net, obs, use, th_grow)
    settled = polish(net, obs, use, th_work, iterations=6)
    th_work = adaptive_threshold(net, obs, use, th_grow)
    triangulate(net, obs, use, th_work)
    unfitted = radial_unfitted(net, obs)
    new_params, changed = fit_radial(net, obs, inliers(net, obs, use, th_work), unfitted) if unfitted \
        else (obs.params, False)
    if changed:
        obs.set_params(new_params)
        th_grow = obs.growth_threshold(GROW_FRACTION)
        th_work = adaptive_threshold(net, obs, use, th_grow)
        polish(net, obs, use, th_work, iterations=4)
        triangulate(net, obs, use, th_work)
        # the marks left out while growing may fit now
        grow(net, obs, use, th_grow)
        settled = False
    th_fin = final_threshold(net, obs, use, th_grow)
    if not settled:  # (a polish that converged, with the same interior and photos, would only repeat itself)
        triangulate(net, obs, use, th_fin)
        polish(net, obs, use, th_fin, iterations=2)
    # (else the resections of refine_poses, robust at th_fin, start from the points at th_work;
    # it intersects them all again at th_fin)
    refine_poses(net, obs, use, th_fin)
    far = far_marks(net, obs, use, th_fin)
    screened.update(far)
    if far:
        use = use.copy()
        use[list(far)] = False
        triangulate(net, obs, use, th_fin)
        polish(net, obs, use, th_fin, iterations=2)
        refine_poses(net, obs, use, th_fin)
    # points of two rays that miss each other: one of the two marks is wrong
    for k, why in disagreeing_pairs(net, obs, use, th_fin).items():
        screened[k] = why
        use[k] = False
    _unorient_disagreeing(net, obs, use, screened, th_fin)
    return _Built(net, obs, use, screened, offset, datum, th_fin)


def _unorient(net: Network, obs: Observations, use: np.ndarray, bad: np.ndarray, why: dict,
              th_fin: np.ndarray) -> None:
    """Photos ``bad`` are no longer oriented (``why``: photo -> the reason); the points
    they saw are intersected again without them."""
    on = obs.valid & net.known[obs.point] & bad[obs.photo]
    for i in np.flatnonzero(bad):
        net.oriented[i] = False
        net.method[i] = ""
        net.fail[int(i)] = (int(np.count_nonzero(on & (obs.photo == i))), why[int(i)])
    triangulate(net, obs, use, th_fin, points=np.unique(obs.point[on]))


def _unorient_disagreeing(net: Network, obs: Observations, use: np.ndarray, screened: dict,
                          th_fin: np.ndarray) -> None:
    """A photo most of whose marks of positioned points had to be screened out at the
    end is no longer oriented: a resection would not have accepted it (growth.py:
    a majority of its marks must agree), and its pose bends the points it shares;
    nor is a photo whose marks fit one orientation with x and y exchanged
    (screening.xy_swapped_photos); their points are intersected again without them."""
    m = obs.P.n_photos
    on = obs.valid & net.known[obs.point] & net.oriented[obs.photo]
    n_on = np.bincount(obs.photo[on], minlength=m)
    scr = np.array([k for k in screened if 0 <= k < len(on) and on[k]], int)
    n_scr = np.bincount(obs.photo[scr], minlength=m)
    bad = net.oriented & (n_on > 0) & (n_scr > (1.0 - LAST_MAJORITY) * n_on)
    why = {int(i): f"only {n_on[i] - n_scr[i]} of its {n_on[i]} marks of positioned points agree with its "
                   "orientation (the others screened out as wrong)" for i in np.flatnonzero(bad)}
    # a photo with x and y swapped over a flat scene: resected with most of its marks inside the image
    swapped = xy_swapped_photos(net, obs, screened, th_fin)
    why.update(swapped)
    bad[list(swapped)] = True
    if not bad.any() or np.count_nonzero(net.oriented & ~bad) < 2:
        return
    _unorient(net, obs, use, bad, why, th_fin)


def _disagreement(b: _Built) -> tuple:
    """How badly a network fits its marks: the share of the marks on its oriented
    photos that were screened out, then fewer photos oriented."""
    scr, total = feasibility.screened_count(b.obs, b.net.oriented, b.obs.valid, b.screened)
    return (scr / max(total, 1), -int(b.net.oriented.sum()))


def _failed(b: _Built, screened_share: float) -> bool:
    """A network that the datum model may have bent: more than RETRY_SCREENED_SHARE
    of its marks screened out (``screened_share``), fewer than RETRY_ORIENTED_SHARE
    of the photos that have marks oriented, or the median residual of its marks
    beyond RETRY_RESIDUAL_SIGMAS times their stated sigma and RETRY_RESIDUAL_PX (a
    photo with x and y swapped in the datum model: the network grew around its
    mirror image, c 3.6 times too long, every residual 10-25 px at 0.3 px noise)."""
    with_marks = np.bincount(b.obs.photo[b.obs.valid], minlength=len(b.net.oriented)) > 0
    if (screened_share > RETRY_SCREENED_SHARE
            or np.count_nonzero(b.net.oriented) < RETRY_ORIENTED_SHARE * np.count_nonzero(with_marks)):
        return True
    live = np.flatnonzero(b.net.live(b.obs, b.use))
    if not len(live):
        return True
    r, _ = b.net.residuals(b.obs, live)
    e_px = np.linalg.norm(r, axis=1) / b.obs.px_to_red[live]
    med = float(np.median(e_px))
    return med > max(RETRY_RESIDUAL_SIGMAS * float(np.median(b.obs.P.marks.sigma_px[live])), RETRY_RESIDUAL_PX)


def _quality(b: _Built) -> tuple:
    """The order of networks grown from different datum models (smaller is better):
    not failed first (the first element: whether it failed), then the least
    disagreement."""
    d = _disagreement(b)
    return (_failed(b, d[0]),) + d
