# SPDX-License-Identifier: GPL-3.0-or-later
"""The guided flow: what the user should do next, and why, with the numbers
(no bpy here: plain data in, text out; addon/panels.py shows it).

:func:`next_step` looks at a :class:`Network` summary (photos, their marks,
which are oriented, the last result) and returns a :class:`Step`: a title
that says what to do, a why that gives the reason with the numbers, and the
operator that does it.  The rules follow what the solver needs
(solver/live.py: MIN_PAIR_POINTS common points for the first pair,
MIN_PHOTO_MARKS marks of positioned points for each further photo).

Also here, because they read the network the same way:

* :func:`auto_estimate`: the camera parameters to estimate for an
  uncalibrated camera, by what the network can carry;
* :func:`distortion_hint`: a hint when the residuals show a radial pattern
  the camera model does not correct;
* :func:`follow_name`: the name a click next to nothing gets (the next
  point of the previous photo not yet marked here).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: what an uncalibrated camera estimates once the network carries it
FULL_SET = ("c", "x0", "y0", "k1", "k2")
#: oriented photos of one camera before FULL_SET is estimated
AUTO_MIN_PHOTOS = 3
#: points seen on AUTO_MIN_PHOTOS or more of those photos before FULL_SET is estimated
AUTO_MIN_POINTS = 8
#: the first pair: points beyond the minimum we suggest (redundancy for a check of the marks)
PAIR_MARGIN = 2
#: the distortion hint: radial residual at the corner (px) and t-value of the radial term
HINT_MIN_PX = 0.5
HINT_MIN_T = 5.0
HINT_RMS_FACTOR = 2.0


@dataclass
class Step:
    """One step of the guided flow."""
    title: str  # what to do, e.g. "Mark 3 more points on photo IMG_02"
    why: str  # why, with the numbers
    operator: str = ""  # the operator that does it ("" = none)
    label: str = ""  # the button's text
    kind: str = "todo"  # todo / wait / review / done / problem
    photo: str = ""  # the photo concerned, if any


@dataclass
class Network:
    """What the guide needs to know about a project (built from scene.crp by the add-on)."""
    photos: list = field(default_factory=list)  # photo names, in the list's order
    marks: dict = field(default_factory=dict)  # photo -> list of marked point names (in marking order)
    oriented: set = field(default_factory=set)  # photos oriented by the last result
    solved: set = field(default_factory=set)  # points positioned by the last result
    guessed_cameras: list = field(default_factory=list)  # (camera, photos' EXIF text) without a sensor size
    reasons: dict = field(default_factory=dict)  # photo -> why it is not oriented
    result: str = ""  # "" none, "live", "full"
    converged: bool = True
    message: str = ""
    excluded: int = 0  # flagged marks left out
    flagged_kept: int = 0  # flagged marks kept in (put back)
    sigma0: float = float("nan")
    rms_px: float = float("nan")
    hint: str = ""
    busy: str = ""  # a job running ("solving", "undistorting 3/6")
    min_pair: int = 8
    min_photo: int = 5


def common(marks: dict, a: str, b: str) -> int:
    return len(set(marks.get(a, ())) & set(marks.get(b, ())))


def best_pair(net: Network):
    """(a, b, common points) of the two photos sharing the most points."""
    best = (None, None, -1)
    names = [p for p in net.photos if net.marks.get(p)]
    for i, a in enumerate(names):
        sa = set(net.marks[a])
        for b in names[i + 1:]:
            k = len(sa & set(net.marks[b]))
            if k > best[2]:
                best = (a, b, k)
    return best


def _names(seq, n=4):
    seq = list(seq)
    return ", ".join(seq[:n]) + (" ..." if len(seq) > n else "")


def next_step(net: Network) -> Step:
    """The next thing to do (see the module docstring)."""
    if not net.photos:
        return Step("Add photos", "The project has no photos yet: add the photos of your object (several at"
                    " once), or load the sample project to try the add-on first.", "crp.import_photos",
                    "Add Photos", "todo")
    if net.busy:
        return Step(net.busy, "Blender stays usable meanwhile; Esc cancels.", "", "", "wait")
    if net.guessed_cameras:
        cam, exif = net.guessed_cameras[0]
        return Step(f"Pick the sensor of camera {cam}",
                    f"Its photos give no sensor size ({exif or 'no EXIF'}), so the pixel size is a guess and"
                    " the focal length cannot be checked: pick the camera body or the sensor format.",
                    "crp.camera_set_sensor", "Pick Sensor", "todo")
    marked = [p for p in net.photos if net.marks.get(p)]
    need_pair = net.min_pair + PAIR_MARGIN
    if not net.oriented:
        if not marked:
            first = net.photos[0]
            return Step(f"Mark points on photo {first}",
                        f"Click targets or features you can also find on a second photo: the first pair of"
                        f" photos needs at least {net.min_pair} points in common ({need_pair} or more leave a"
                        " check of the marks). Spread them over the whole object.", "crp.open_marking",
                        "Mark Points", "todo", first)
        if len(marked) == 1 or len(net.photos) > 1 and best_pair(net)[2] <= 0:
            a = marked[0]
            b = next((p for p in net.photos if p != a), None)
            if b is None:
                return Step("Add a second photo", f"Photo {a} has {len(net.marks[a])} marks, but a solve needs"
                            " at least two photos of the same points.", "crp.import_photos", "Add Photos",
                            "todo")
            return Step(f"Mark the same points on photo {b}",
                        f"Photo {a} has {len(net.marks[a])} marks. Click the same points on {b} in the same"
                        f" order: each click takes the next name of {a} ({_names(net.marks[a])}). The pair"
                        f" needs at least {net.min_pair} in common.", "crp.open_marking", "Mark Points",
                        "todo", b)
        a, b, k = best_pair(net)
        if k < net.min_pair:
            todo = [p for p in net.marks[a] if p not in set(net.marks[b])]
            return Step(f"Mark {net.min_pair - k} more of photo {a}'s points on photo {b}",
                        f"Photos {a} and {b} share {k} points; the first pair needs at least {net.min_pair}"
                        f" ({need_pair} leave a check). Not yet on {b}: {_names(todo)}.", "crp.open_marking",
                        "Mark Points", "todo", b)
        if net.result and not net.converged or net.message:
            return Step(f"Photos {a} and {b} could not be solved yet",
                        (net.message or "the solve did not converge") + f". They share {k} points: marking"
                        " more of them, spread over the photos, helps.", "crp.open_marking", "Mark Points",
                        "problem", b)
        return Step("Solving the first pair...", f"Photos {a} and {b} share {k} points (at least"
                    f" {net.min_pair} needed): the live solve orients them.", "crp.solve", "Solve", "wait")
    # some photos are oriented: the next photo to orient
    todo = [p for p in net.photos if p not in net.oriented]
    if todo:
        def solved_marks(p):
            return sum(1 for q in net.marks.get(p, ()) if q in net.solved)
        p = max(todo, key=lambda q: (solved_marks(q), len(net.marks.get(q, ()))))
        j = solved_marks(p)
        if j < net.min_photo:
            hint = [q for q in _recent_solved(net) if q not in set(net.marks.get(p, ()))]
            return Step(f"Mark {net.min_photo - j} more solved points on photo {p}",
                        f"{len(net.oriented)} of {len(net.photos)} photos are oriented. Photo {p} has {j} marks"
                        f" of solved points; it needs {net.min_photo} to be oriented, then the other points are"
                        f" predicted on it. Solved, not yet on {p}: {_names(hint)}.", "crp.open_marking",
                        "Mark Points", "todo", p)
        why = net.reasons.get(p, "")
        return Step(f"Photo {p} could not be oriented", (why or "its marks do not fit the solution") +
                    f". It has {j} marks of solved points: check them (the residuals show which) or mark"
                    " more.", "crp.open_marking", "Mark Points", "problem", p)
    if net.result and not net.converged:
        return Step("The solve did not converge", (net.message or "") + ": check the flagged marks and the"
                    " camera, then Solve again.", "crp.solve", "Solve", "problem")
    if net.hint:
        return Step("Estimate the lens distortion", net.hint, "", "", "problem")
    if net.result == "live":
        return Step("Solve for the precision and the blunder check",
                    f"All {len(net.photos)} photos are oriented (live: σ0 {net.sigma0:.2f}, RMS"
                    f" {net.rms_px:.2f} px). The live solve has no standard deviations and no blunder check:"
                    " Solve gives both and builds the scene.", "crp.solve", "Solve", "todo")
    if net.excluded:
        one = net.excluded == 1
        return Step(f"Review the {net.excluded} flagged mark{'' if one else 's'}",
                    f"{'It was' if one else 'They were'} left out of the solution: "
                    f"{'its' if one else 'each'} residual is more than 4 times its standard deviation. Show"
                    f" {'it' if one else 'each one'}: move it onto its target, or Use Again if it is right.",
                    "", "", "review")
    return Step("Solved", f"All {len(net.photos)} photos oriented, {len(net.solved)} points; σ0 {net.sigma0:.2f},"
                f" RMS {net.rms_px:.2f} px" + (f", {net.flagged_kept} flagged marks kept in" if net.flagged_kept
                                                else "") + ". Look Through a photo, or export the results.",
                "crp.look_through", "Look Through", "done")


def _recent_solved(net: Network):
    """Solved points in the order they were marked on the oriented photos."""
    seen, out = set(), []
    for p in net.photos:
        if p in net.oriented:
            for q in net.marks.get(p, ()):
                if q in net.solved and q not in seen:
                    seen.add(q)
                    out.append(q)
    return out


# -- what to estimate ------------------------------------------------------------------------------
def auto_estimate(n_photos: int, n_points: int) -> tuple:
    """Parameters an uncalibrated camera estimates: FULL_SET once ``n_photos`` (its photos
    that can be oriented) reach AUTO_MIN_PHOTOS and ``n_points`` (points seen on that many)
    AUTO_MIN_POINTS, else none (the EXIF values are held: two photos cannot separate c
    from the distance, nor the distortion from the orientation)."""
    return FULL_SET if n_photos >= AUTO_MIN_PHOTOS and n_points >= AUTO_MIN_POINTS else ()


# -- residuals that show uncorrected distortion --------------------------------------------------------
def distortion_hint(xy_px, residuals_px, size, camera: str = "", estimated=()) -> str:
    """A hint when the residuals (n, 2; measured minus computed, px) of a camera's
    marks grow radially toward the corners, which a radial distortion left out of
    the model does: the radial component is fitted as a + b r + c r^3 (r from the
    image centre, in half diagonals) and a hint is given when c is significant and
    its effect at the corner exceeds both HINT_MIN_PX and HINT_RMS_FACTOR times the
    RMS of the rest.  Empty when k1 is estimated already or nothing shows."""
    if "k1" in estimated:
        return ""
    xy = np.asarray(xy_px, float).reshape(-1, 2)
    v = np.asarray(residuals_px, float).reshape(-1, 2)
    ok = np.all(np.isfinite(xy), axis=1) & np.all(np.isfinite(v), axis=1)
    xy, v = xy[ok], v[ok]
    if len(xy) < 12:
        return ""
    w, h = size
    half_diag = 0.5 * float(np.hypot(w, h))
    d = xy - np.array([w / 2.0, h / 2.0])
    r = np.hypot(d[:, 0], d[:, 1]) / half_diag
    with np.errstate(invalid="ignore", divide="ignore"):
        u = d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
    e = np.sum(v * u, axis=1)  # radial component, outward positive
    A = np.column_stack([np.ones_like(r), r, r ** 3])
    coef, *_ = np.linalg.lstsq(A, e, rcond=None)
    fit = A @ coef
    dof = max(len(e) - 3, 1)
    s2 = float(np.sum((e - fit) ** 2) / dof)
    try:
        cov = s2 * np.linalg.inv(A.T @ A)
    except np.linalg.LinAlgError:
        return ""
    t = abs(coef[2]) / np.sqrt(max(cov[2, 2], 1e-300))
    corner = abs(float(np.array([1.0, 1.0, 1.0]) @ coef - coef[0]))  # a + b + c at r = 1, less the offset
    rest = float(np.sqrt(np.mean(np.sum((v - (fit - coef[0])[:, None] * u) ** 2, axis=1) / 2)))
    if t < HINT_MIN_T or corner < max(HINT_MIN_PX, HINT_RMS_FACTOR * rest):
        return ""
    who = f"camera {camera}" if camera else "the camera"
    return (f"The residuals grow toward the corners of the photos (radially, about {corner:.1f} px at the"
            f" corners against {rest:.2f} px RMS otherwise): the lens distortion of {who} is not corrected."
            " Estimate k1 and k2 (tick them, or Automatic) and Solve again.")


# -- naming that follows the user ----------------------------------------------------------------------
def follow_name(previous_order, marked_here, last_here: str = "") -> str:
    """The next point of the previous photo not yet marked here: after ``last_here``
    (the last point marked on this photo) in the previous photo's marking order,
    else the first not marked here; "" when there is none."""
    order = list(previous_order)
    here = set(marked_here)
    start = order.index(last_here) + 1 if last_here in order else 0
    for name in order[start:] + order[:start]:
        if name not in here:
            return name
    return ""
