"""The marks as the approximation sees them: checked, then turned into rays.

Frames and units (project.py states them for the whole solver):

* a mark is measured in the pixel frame (origin top-left, y down);
* ``camera.pixel_to_image`` takes it to the image frame (mm, image centre,
  y up), ``camera.undistort`` to the ideal point relative to the principal
  point with the camera's *current* parameters (the camera table's values
  at first: c from the table or EXIF, unknown distortion 0);
* dividing by c gives the **reduced image vector** ``d = (x/c, y/c, -1)``,
  the ray in the camera frame (the camera looks along -z).  Everything the
  approximation measures (residuals, thresholds) is in these *reduced units*
  (mm / c, i.e. radians near the axis); ``px_to_red`` turns pixels into them.

Before any geometry each mark is checked (it refers to a photo and point
that exist, its coordinates are numbers, it lies on the image, it is not
marked twice on one photo); a mark that fails is left out and the reason
kept per mark (``reason``), to be reported with the result.
"""
from __future__ import annotations

import numpy as np

from ..estimators.coplanarity import reduced_vectors
from ..project import Project, ProjectError
from ..sensor import camera as cm

#: the least screening threshold, as a fraction of the image diagonal, for a
#: camera with known distortion and for one whose distortion is still unknown
KNOWN_DISTORTION_FLOOR = 0.001
UNKNOWN_DISTORTION_FLOOR = 0.01
#: the least screening threshold (px) of any mark
FLOOR_PX = 3.0
#: tolerance (px) of the image border: a mark this far outside still counts as on the image
BORDER_PX = 1.0
#: two marks of one point on one photo this close (px) are one mark given twice
SAME_PLACE_PX = 1.0
#: the marks' x and y are taken as swapped (check_transposed) when at least this share of them
#: (and TRANSPOSED_MIN_MARKS) lie outside their image, and at most TRANSPOSED_LEFT times as many
#: with x and y exchanged
TRANSPOSED_SHARE = 0.05
TRANSPOSED_MIN_MARKS = 5
TRANSPOSED_LEFT = 0.1


def refers(project: Project) -> np.ndarray:
    """Per mark: it refers to a photo and a point that exist."""
    photo = np.asarray(project.marks.photo, int)
    point = np.asarray(project.marks.point, int)
    return (photo >= 0) & (photo < project.n_photos) & (point >= 0) & (point < project.n_points)


def camera_of_marks(project: Project) -> np.ndarray:
    """Camera index of every mark (0 where the mark refers to nothing)."""
    photo = np.asarray(project.marks.photo, int)
    ok = refers(project)
    cam_of_photo = project.photo_camera() if project.n_photos else np.zeros(0, int)
    cam = np.zeros(len(photo), int)
    cam[ok] = cam_of_photo[photo[ok]]
    return cam


def outside_image(project: Project, xy: np.ndarray) -> np.ndarray:
    """Per mark: its pixel coordinates ``xy`` lie outside its photo's image (more than
    BORDER_PX beyond the frame); False for a mark that refers to nothing or is not a number."""
    P = project
    cam = camera_of_marks(P)
    W = np.array([c.width_px for c in P.cameras], float)[cam]
    H = np.array([c.height_px for c in P.cameras], float)[cam]
    b = BORDER_PX
    with np.errstate(invalid="ignore"):
        out = (xy[:, 0] < -b) | (xy[:, 1] < -b) | (xy[:, 0] > W + b) | (xy[:, 1] > H + b)
    return out & refers(P) & np.all(np.isfinite(xy), 1)


def check_transposed(project: Project) -> None:
    """Raise ProjectError when TRANSPOSED_SHARE of the marks or more (at least
    TRANSPOSED_MIN_MARKS) lie outside their image as given and nearly all of them
    inside with x and y exchanged: the marks' columns are swapped (or the photos are
    portrait and the camera's width and height exchanged).  One photo with x and y
    swapped does not count: the others' marks would leave the image."""
    P = project
    xy = np.asarray(P.marks.xy_px, float).reshape(-1, 2)
    given = outside_image(P, xy)
    n_given = int(np.count_nonzero(given))
    usable = int(np.count_nonzero(refers(P) & np.all(np.isfinite(xy), 1)))
    if n_given < max(TRANSPOSED_MIN_MARKS, TRANSPOSED_SHARE * usable):
        return
    n_swapped = int(np.count_nonzero(outside_image(P, xy[:, ::-1])))
    if n_swapped > TRANSPOSED_LEFT * n_given:
        return
    k = int(np.flatnonzero(given)[0])
    i = int(P.marks.photo[k])
    cam = P.cameras[P.photos[i].camera]
    raise ProjectError(
        f"{n_given} of the {usable} marks lie outside their image as given (photo {P.photos[i].id}, point "
        f"{P.point_ids[int(P.marks.point[k])]}: x {xy[k, 0]:.1f}, y {xy[k, 1]:.1f} px on a {cam.width_px} x "
        f"{cam.height_px} px image), {'all' if not n_swapped else f'all but {n_swapped}'} inside with x and y "
        f"exchanged: are the x and y columns of the marks swapped (x to the right, y down from the top-left "
        f"corner), or are the photos portrait and camera {cam.id}'s width and height exchanged?")


def check_marks(project: Project, xy: np.ndarray) -> tuple[np.ndarray, dict]:
    """(valid per mark, {mark index: why it was left out}) of the project's
    marks (their pixel coordinates ``xy``), before any geometry."""
    P = project
    photo = np.asarray(P.marks.photo, int)
    point = np.asarray(P.marks.point, int)
    reason: dict = {}
    valid = refers(P)
    for k in np.flatnonzero(~valid):
        reason[int(k)] = "refers to a photo or point that does not exist"
    fin = np.all(np.isfinite(xy), 1)
    for k in np.flatnonzero(valid & ~fin):
        reason[int(k)] = "coordinates are not numbers"
    valid &= fin
    out = valid & outside_image(P, xy)
    for k in np.flatnonzero(out):
        reason[int(k)] = "outside the image"
    valid &= ~out
    _check_marked_twice(photo, point, xy, max(P.n_points, 1), valid, reason)
    return valid, reason


def _check_marked_twice(photo, point, xy, n_points, valid, reason) -> None:
    """Marks of one point on one photo: one is kept when they lie at the same
    place, none when they disagree (in place on ``valid`` and ``reason``)."""
    v = np.flatnonzero(valid)
    key = photo[v].astype(np.int64) * n_points + point[v]
    order = np.argsort(key, kind="stable")
    ks = key[order]
    dup_start = np.flatnonzero(np.diff(ks) == 0)
    if not len(dup_start):
        return
    groups: dict = {}
    for a in dup_start:
        groups.setdefault(ks[a], set()).update((v[order[a]], v[order[a + 1]]))
    for _, idx in groups.items():
        idx = sorted(idx)
        spread = np.ptp(xy[idx], axis=0).max()
        if spread <= SAME_PLACE_PX:
            for k in idx[1:]:
                reason[int(k)] = "marked twice on the photo (the same place; one kept)"
                valid[k] = False
        else:
            for k in idx:
                reason[int(k)] = f"marked twice on the photo, {spread:.0f} px apart"
                valid[k] = False


class Observations:
    """The checked marks as reduced image vectors, with per-mark scales.

    Per mark (arrays of the project's mark count): ``photo``, ``point``,
    ``cam``, ``xy`` (px), ``valid``; through the current camera parameters
    ``xb`` (mm, relative to the principal point), ``ideal`` (mm, corrected),
    ``d`` (reduced vector), ``px_to_red`` (reduced units per pixel) and
    ``floor_red`` (the least screening threshold, reduced units)."""

    def __init__(self, project: Project, params: np.ndarray):
        P = project
        self.P = P
        self.photo = np.asarray(P.marks.photo, int)
        self.point = np.asarray(P.marks.point, int)
        self.xy = np.asarray(P.marks.xy_px, float).reshape(-1, 2)
        self.valid, self.reason = check_marks(P, self.xy)
        self.cam = camera_of_marks(P)
        self.diag_px = np.array([np.hypot(c.width_px, c.height_px) for c in P.cameras], float)
        # the marks of each photo (indices), for per-photo work without scanning all marks
        ph = np.where(self.valid, self.photo, -1)
        order = np.argsort(ph, kind="stable")
        bounds = np.searchsorted(ph[order], np.arange(P.n_photos + 1))
        self._of_photo = [order[bounds[i]:bounds[i + 1]] for i in range(P.n_photos)]
        #: all marks grouped by point (stably: by mark within a point)
        self.point_order = np.argsort(np.where(self.valid, self.point, -1), kind="stable")
        #: where each point's valid marks begin in point_order (n_points + 1 bounds)
        self.point_bounds = np.searchsorted(np.where(self.valid, self.point, -1)[self.point_order],
                                            np.arange(P.n_points + 1))
        # the valid marks of each camera, and their image coordinates (mm), which no parameter changes
        self._of_camera = [np.flatnonzero(self.valid & (self.cam == k)) for k in range(len(P.cameras))]
        self.mm = np.full((len(self.photo), 2), np.nan)
        for k, cam in enumerate(P.cameras):
            self.mm[self._of_camera[k]] = cm.pixel_to_image(self.xy[self._of_camera[k]], cam)
        self.set_params(params)

    def on(self, i: int, mask: np.ndarray | None = None) -> np.ndarray:
        """Indices of the (valid) marks of photo i, optionally where mask (per mark) holds."""
        idx = self._of_photo[i]
        return idx if mask is None else idx[mask[idx]]

    def of_points(self, points: np.ndarray) -> np.ndarray:
        """Indices of the valid marks of ``points`` (ascending, no repeats), grouped by
        point as in point_order: the marks of a few points without a scan of all marks."""
        lo, hi = self.point_bounds[points], self.point_bounds[np.asarray(points) + 1]
        count = hi - lo
        first = np.cumsum(count) - count
        return self.point_order[np.repeat(lo - first, count) + np.arange(int(count.sum()))]

    def set_params(self, params: np.ndarray, only: np.ndarray | None = None) -> None:
        """Reduced image vectors through the camera parameters (ncam, 10), of all
        marks or (``only``, mark indices) of some of them: the polish, trying
        new interior values on its thinned marks, updates those alone and all
        marks once it is done."""
        self.params = np.array(params, float)
        n = len(self.photo)
        if only is None:
            self.d = np.full((n, 3), np.nan)
            self.ideal = np.full((n, 2), np.nan)
            self.xb = np.full((n, 2), np.nan)
            self.px_to_red = np.zeros(n)
            sels = self._of_camera
        else:
            # the valid marks of ``only``, per camera (no mask over all marks: the polish calls this per step)
            sub = np.asarray(only)
            sub = sub[self.valid[sub]]
            ncam = len(self.P.cameras)
            sels = [sub] if ncam == 1 else [sub[self.cam[sub] == k] for k in range(ncam)]
        for k, cam in enumerate(self.P.cameras):
            sel = sels[k]
            if not len(sel):
                continue
            p = self.params[k]
            mm = self.mm[sel]
            self.xb[sel] = mm - p[1:3]
            ideal = cm.undistort(mm, p)
            self.ideal[sel] = ideal
            self.d[sel] = reduced_vectors(ideal, p[0])
            self.px_to_red[sel] = cam.pixel_mm / p[0]
        if only is not None:
            self.floor_red[sub] = self.floor_px[sub] * self.px_to_red[sub]
            return
        # the least threshold (reduced units): larger where the distortion is still unknown
        unknown = np.array([("k1" in c.estimate) and not np.any(self.params[k, 3:6])
                            for k, c in enumerate(self.P.cameras)], bool)
        frac = np.where(unknown, UNKNOWN_DISTORTION_FLOOR, KNOWN_DISTORTION_FLOOR)
        self.floor_px = np.maximum(FLOOR_PX, frac[self.cam] * self.diag_px[self.cam]) if len(self.cam) \
            else np.zeros(0)
        self.floor_red = self.floor_px * self.px_to_red

    def growth_threshold(self, fraction: float) -> np.ndarray:
        """A threshold per mark (reduced units): ``fraction`` of its image's diagonal."""
        return fraction * self.diag_px[self.cam] * self.px_to_red
