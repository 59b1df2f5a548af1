"""From the global model into the object frame (Hattori & Myint,
"Transformation from the global model coordinate system to the object space
coordinate system").

In order of preference:

1. control points: three or more full points (Arun's SVD similarity), or a
   mix of planimetric and height points (the similarity fitted to the known
   coordinates only);
2. the user frame of the project (project.UserFrame): an origin point, a
   point on +X, a point in the XY plane (or on +Z: a vertical line), and a
   known distance (else the scale bars);
3. otherwise an arbitrary frame, stated in the result: origin at the centroid
   of the points, axes of the first photo of the datum model (for a planar
   object: Z normal to the plane, toward the photos), scale by the scale bars
   or else the datum base = 1 unit.

Every function returns the similarity (s, R, t) taking model coordinates to
the object frame (``X = s R x + t``) and a sentence for ``Result.datum``.
"""
from __future__ import annotations

import numpy as np

from ..geometry import rotation
from ..geometry.similarity import similarity_masked, similarity_transform
from ..project import ProjectError

#: the control fits the photos' geometry when the rms of its points after the similarity is
#: below this share of its extent (the rms distance of the points from their centroid); the
#: approximation's own error is some 0.1 % of it
CONTROL_FIT_SHARE = 0.01
#: a control point off by more than this share of the extent, and by WRONG_FACTOR times the
#: rms of the others, has wrong coordinates (or wrong marks): refused (judged on a clean model
#: of the photos only: network.CLEAN_SCREENED_SHARE)
CONTROL_WRONG_SHARE = 0.1
WRONG_FACTOR = 20.0
#: ... and a weighted one also by more than this many of its standard deviations
WRONG_SIGMAS = 10.0
#: a scale bar whose given length differs from what the frame makes of its ends by more than
#: this share is refused, by more than SCALE_WARN_SHARE said in a warning
SCALE_WRONG_SHARE = 0.25
SCALE_WARN_SHARE = 0.05
#: the control is a mirror image of the photos when a mirrored model fits it this much better
MIRROR_GAIN = 0.2
#: points named in one message at most
NAMED = 6


def _extent(X: np.ndarray) -> float:
    """The rms distance of points from their centroid."""
    return float(np.sqrt(np.mean(np.sum((X - X.mean(0)) ** 2, 1)))) if len(X) else 0.0


def _off(s, R, t, src, dst) -> np.ndarray:
    return np.linalg.norm(s * src @ R.T + t - dst, axis=1)


def _list(names, values, unit="") -> str:
    pairs = [f"{n} {v:.3g}{unit}" for n, v in zip(names, values)]
    return ", ".join(pairs[:NAMED]) + (f" and {len(pairs) - NAMED} more" if len(pairs) > NAMED else "")


def judge_control(names, src, dst, sigma, warnings: list, refuse_outliers: bool = True):
    """The similarity (s, R, t) of the full control points ``dst`` to their model
    positions ``src``, after judging whether they fit (ProjectError when they
    cannot be the control of these photos):

    * all at one spot: no scale nor orientation;
    * a mirror image of the photos' geometry (a reversed axis);
    * a few points far off where the photos and the other control points put
      them (a typing error, a wrong id): refused when gross (CONTROL_WRONG_SHARE
      of the extent and WRONG_FACTOR times the others' rms), else a warning;
      the similarity is then that of the others (with ``refuse_outliers`` False
      always a warning: the model may be bent by wrong marks, which the
      adjustment's blunder detection then finds);
    * no majority that fits: refused when gross, else a warning."""
    k = len(src)
    D = _extent(dst)
    scale_of_numbers = max(1.0, float(np.max(np.abs(dst))))
    if D <= 1e-12 * scale_of_numbers:
        raise ProjectError(f"the {k} control points ({', '.join(names[:NAMED])}) all have the same coordinates "
                           f"({', '.join(f'{v:g}' for v in dst[0])}): they cannot give the scale or the orientation")
    s, R, t = similarity_transform(src, dst)
    off = _off(s, R, t, src, dst)
    rms = float(np.sqrt(np.mean(off ** 2)))
    if rms <= CONTROL_FIT_SHARE * D:
        return s, R, t
    mirror = src * np.array([-1.0, 1.0, 1.0])
    sm, Rm, tm = similarity_transform(mirror, dst)
    rms_m = float(np.sqrt(np.mean(_off(sm, Rm, tm, mirror, dst) ** 2)))
    if rms > 3 * CONTROL_FIT_SHARE * D and (rms_m <= CONTROL_FIT_SHARE * D or rms_m < MIRROR_GAIN * rms):
        raise ProjectError(f"the control is a mirror image of the photos' geometry: the {k} control points "
                           f"({', '.join(names[:NAMED])}) fit the photos to {rms_m:.3g} when mirrored, but only to "
                           f"{rms:.3g} by a rotation ({100 * rms / D:.0f} % of their extent): is one axis of the "
                           "control reversed (a left-handed frame), or are the marks' y counted upward instead of "
                           "down from the top-left corner?")
    keep = np.ones(k, bool)
    fit = (s, R, t)
    while keep.sum() - 1 > k / 2 and keep.sum() > 3:
        idx = np.flatnonzero(keep)
        worst = idx[int(np.argmax(_off(*fit, src[idx], dst[idx])))]
        keep[worst] = False
        fit = similarity_transform(src[keep], dst[keep])
        rest = _off(*fit, src[keep], dst[keep])
        if np.sqrt(np.mean(rest ** 2)) <= CONTROL_FIT_SHARE * D:
            break
    rest = _off(*fit, src[keep], dst[keep])
    rms_good = float(np.sqrt(np.mean(rest ** 2))) if keep.any() else np.inf
    if (~keep).any() and rms_good <= CONTROL_FIT_SHARE * D:
        bad = np.flatnonzero(~keep)
        e = _off(*fit, src[bad], dst[bad])
        sig = np.linalg.norm(sigma[bad], axis=1)
        gross = (e > CONTROL_WRONG_SHARE * D) & (e > WRONG_FACTOR * rms_good) & ((sig == 0) | (e > WRONG_SIGMAS * sig))
        who = [names[i] for i in bad]
        if len(bad) == 1:
            text = f"control point {who[0]} is {e[0]:.3g} away from where the photos and the {int(keep.sum())} "
            its = "its"
        else:
            text = (f"control points {', '.join(f'{n} ({v:.3g} away)' for n, v in zip(who, e))} are far from "
                    f"where the photos and the {int(keep.sum())} ")
            its = "their"
        text += (f"other control points put {'it' if len(bad) == 1 else 'them'} (those agree to {rms_good:.3g}; "
                 f"the control spans {D:.3g})")
        if gross.any() and refuse_outliers:
            raise ProjectError(f"{text}: {its} coordinates or marks are wrong (correct them, or make the point a "
                               "check point)")
        warnings.append(f"{text}: check {its} coordinates and marks")
        return fit
    if rms > CONTROL_WRONG_SHARE * D:
        raise ProjectError(f"the control does not fit the photos' geometry: the {k} control points are off by "
                           f"{rms:.3g} rms after the best similarity ({100 * rms / D:.0f} % of their extent, "
                           f"{D:.3g}): {_list(names, off)}; are they of this project, in one frame and one unit, "
                           "each with its own id?")
    warnings.append(f"the control fits the photos' geometry only to {rms:.3g} rms ({100 * rms / D:.1f} % of its "
                    f"extent): {_list(names, off)}")
    return s, R, t


def from_control(project, xyz, point_ok, warnings: list | None = None, refuse_outliers: bool = True):
    """(s, R, t, sentence, rms) from the control points positioned in the model,
    or None when the control does not fix a similarity.  Control that cannot
    fit the photos is refused, control that fits badly said in ``warnings``
    (judge_control; ``refuse_outliers``: see there)."""
    C = project.control
    if len(C) == 0:
        return None
    ok = point_ok[C.point]
    known = np.isfinite(C.xyz) & ok[:, None]
    use = known.any(1)
    if known.sum() < 7:
        return None
    src = xyz[C.point[use]]
    dst = C.xyz[use]
    kn = known[use]
    full = kn.all(1)
    names = [project.point_ids[j] for j in C.point[use]]
    if full.sum() >= 3 and _spread(src[full]) > 1e-9 and full.sum() == len(kn):
        s, R, t = judge_control(names, src, dst, C.sigma[use], [] if warnings is None else warnings,
                                refuse_outliers)
        res = s * src @ R.T + t - dst
        rms = float(np.sqrt(np.mean(np.sum(res ** 2, 1))))
        return s, R, t, (f"object frame of the control: similarity (Arun's SVD) to {len(src)} full control "
                         f"points ({', '.join(names[:6])}{'...' if len(names) > 6 else ''}), rms {rms:.3g}"), rms
    try:
        s, R, t, rms = similarity_masked(src, dst, kn)
    except ValueError:
        return None
    n_pl = int(np.sum(kn[:, 0] & kn[:, 1] & ~kn[:, 2]))
    n_h = int(np.sum(kn[:, 2] & ~kn[:, 0] & ~kn[:, 1]))
    return s, R, t, (f"object frame of the control: similarity to {int(full.sum())} full, {n_pl} planimetric "
                     f"and {n_h} height control points (least squares on the known coordinates), "
                     f"rms {rms:.3g}"), rms


def fits_badly(project, xyz, point_ok) -> bool:
    """Whether the full control points positioned fit the network worse than
    3 CONTROL_FIT_SHARE of their extent after the best similarity."""
    C = project.control
    if not len(C):
        return False
    sel = point_ok[C.point] & np.all(np.isfinite(C.xyz), 1)
    if sel.sum() < 3:
        return False
    src, dst = xyz[C.point[sel]], C.xyz[sel]
    D = _extent(dst)
    if D == 0 or _spread(src) <= 1e-9:
        return D == 0
    s, R, t = similarity_transform(src, dst)
    return float(np.sqrt(np.mean(_off(s, R, t, src, dst) ** 2))) > 3 * CONTROL_FIT_SHARE * D


def _spread(X):
    if len(X) < 3:
        return 0.0
    sv = np.linalg.svd(X - X.mean(0), compute_uv=False)
    return float(sv[1] / max(sv[0], 1e-300))


def scale_from_bars(project, xyz, point_ok):
    """Scale factor from the scale bars whose both ends are positioned (median ratio), or None."""
    S = project.scalebars
    if len(S) == 0:
        return None, 0
    ok = point_ok[S.a] & point_ok[S.b] & np.isfinite(S.distance) & (S.distance > 0)
    if not ok.any():
        return None, 0
    d = np.linalg.norm(xyz[S.a[ok]] - xyz[S.b[ok]], axis=1)
    good = d > 0
    if not good.any():
        return None, 0
    return float(np.median(S.distance[ok][good] / d[good])), int(good.sum())


def from_user_frame(project, xyz, point_ok):
    """(s, R, t, sentence) from project.frame, or None when it is not usable."""
    F = project.frame
    if F is None:
        return None
    ids = project.point_ids

    def pos(j):
        return xyz[j] if (j is not None and 0 <= j < len(xyz) and point_ok[j]) else None

    o, x, p = pos(F.origin), pos(F.x_axis), pos(F.plane)
    parts = []
    R = None
    t_origin = None
    if o is not None and x is not None and p is not None:
        ex = x - o
        if np.linalg.norm(ex) > 0:
            ex /= np.linalg.norm(ex)
            v = p - o
            # +Z: toward the third point (a vertical line), or normal to the XY plane through it
            ez = v - (v @ ex) * ex if F.plane_is_z else np.cross(ex, v)
            if np.linalg.norm(ez) > 1e-12 * np.linalg.norm(v):
                ez /= np.linalg.norm(ez)
                ey = np.cross(ez, ex)
                R = np.array([ex, ey, ez])
                third = (f"+Z toward point {ids[F.plane]} (vertical line)" if F.plane_is_z
                         else f"point {ids[F.plane]} in the XY plane (+Y side)")
                parts.append(f"origin at point {ids[F.origin]}, +X toward point {ids[F.x_axis]}, {third}")
    if R is None and o is not None:
        parts.append(f"origin at point {ids[F.origin]}")
    if o is not None:
        t_origin = o
    s = None
    a, b = pos(F.distance_a), pos(F.distance_b)
    if a is not None and b is not None and F.distance and np.linalg.norm(a - b) > 0:
        s = float(F.distance) / float(np.linalg.norm(a - b))
        parts.append(f"scale by the distance {ids[F.distance_a]}-{ids[F.distance_b]} = {F.distance:g}")
    if not parts:
        return None
    if s is None:
        s_bar, nb = scale_from_bars(project, xyz, point_ok)
        if s_bar is not None:
            s = s_bar
            parts.append(f"scale by {nb} scale bar(s)")
    return (R, t_origin, s, "user frame: " + "; ".join(parts))


def arbitrary_frame(xyz, point_ok, R_first, X0_all, photo_ok, first_id, second_id, base):
    """An arbitrary but stated frame: (R, origin, sentence)."""
    pts = xyz[point_ok]
    o = pts.mean(0) if len(pts) else np.zeros(3)
    R = np.array(R_first, float)  # rows: camera axes of the first photo in the model
    planar = False
    if len(pts) >= 4:
        U, sv, Vt = np.linalg.svd(pts - o, full_matrices=False)
        if sv[2] < 0.02 * sv[0]:
            planar = True
            n = Vt[2]
            cams = X0_all[photo_ok] - o
            if len(cams) and np.mean(cams @ n) < 0:
                n = -n
            ex = R[0] - (R[0] @ n) * n
            if np.linalg.norm(ex) < 1e-6:
                ex = Vt[0]
            ex /= np.linalg.norm(ex)
            R = np.array([ex, np.cross(n, ex), n])
    what = (f"Z normal to the plane of the points (toward the photos), X along the x axis of photo {first_id}"
            if planar else f"axes of photo {first_id} (x right, y up, z toward the viewer)")
    return R, o, (f"arbitrary frame (no control, no user frame): origin at the centroid of the points, {what}, "
                  f"scale: distance of photos {first_id} and {second_id} = {base:g} unit")


def place(project, net, in_object_frame: bool, offset, datum, warnings: list) -> str:
    """Take the network (state.Network, in place) from its working frame into
    the object frame: the control, else the user frame, else the stated
    arbitrary frame (scale by the scale bars, else the datum base = 1 unit).

    in_object_frame: the network started from the control and is in the
        object frame shifted by ``offset``;
    datum: (i, j, report) of the datum pair when it started from a model.
    Returns the sentence for ``Result.datum``."""
    P = project
    by = "the other scale bars"
    if in_object_frame:
        net.X0 += offset
        net.xyz += offset
        s, Rf, t = 1.0, np.eye(3), np.zeros(3)
        got = from_control(P, net.xyz, net.known, warnings, refuse_outliers=False)
        if got is not None:
            s, Rf, t, sentence, rms = got
            sentence += "; start: photos oriented from the control"
        else:
            sentence = "object frame of the control (photos oriented from the control)"
        by = "the control"
    else:
        got = from_control(P, net.xyz, net.known, warnings, refuse_outliers=False)
        if got is not None:
            s, Rf, t, sentence, rms = got
            by = "the control"
        else:
            s, Rf, t, sentence = _frame_without_control(P, net, datum)
            if len(P.control):
                moved = onto_partial_control(P, net.xyz, net.known, s, Rf, t)
                warnings.append(f"the control ({len(P.control)} points) does not fix the frame: fewer than "
                                "seven controlled coordinates are positioned (e.g. three full points, or two "
                                "planimetric and three height points); the frame below is used instead"
                                + (f", {moved[3]}" if moved else ""))
                if moved:
                    s, Rf, t = moved[:3]
                    sentence += f"; {moved[3]}"
                    by = "the control"
    net.xyz = s * net.xyz @ Rf.T + t
    net.X0 = s * net.X0 @ Rf.T + t
    net.R = net.R @ Rf.T
    check_scalebars(P, net.xyz, net.known, by, warnings)
    return sentence


def onto_partial_control(project, xyz, point_ok, s, R, t):
    """The frame (s, R, t) moved onto control that is too little to fix it
    (one or two full points, a few single coordinates), so that the
    adjustment starts where its fixed coordinates are: (s, R, t, in words),
    or None when no control point is positioned.

    Two full points: their distance gives the scale and their line the
    direction (the rotation about it stays that of the frame); one point or
    single coordinates: a shift."""
    C = project.control
    ok = point_ok[C.point]
    known = np.isfinite(C.xyz) & ok[:, None]
    if not known.any():
        return None
    X = s * xyz[C.point] @ R.T + t  # the control points in the frame
    full = np.flatnonzero(known.all(1))
    ids = project.point_ids
    what = ""
    if len(full) >= 2:
        a, b = full[0], full[int(np.argmax(np.linalg.norm(C.xyz[full] - C.xyz[full[0]], axis=1)))]
        u, v = X[b] - X[a], C.xyz[b] - C.xyz[a]
        if np.linalg.norm(u) > 0 and np.linalg.norm(v) > 0:
            k = float(np.linalg.norm(v) / np.linalg.norm(u))
            Q = _turn(u / np.linalg.norm(u), v / np.linalg.norm(v))
            s, R = s * k, Q @ R
            t = C.xyz[a] - s * R @ xyz[C.point[a]]
            X = s * xyz[C.point] @ R.T + t
            what = (f"scaled and turned onto the control points {ids[C.point[a]]} and {ids[C.point[b]]} (the "
                    "rotation about their line stays arbitrary)")
    shift = np.array([np.mean((C.xyz - X)[known[:, k], k]) if known[:, k].any() else 0.0 for k in range(3)])
    if not what:
        axes = "".join(ax for ax, k in zip("XYZ", known.any(0)) if k)
        what = f"shifted onto the control ({axes})"
    return s, R, t + shift, what


def _turn(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The smallest rotation taking the unit vector u onto the unit vector v."""
    w = np.cross(u, v)
    sn, cs = float(np.linalg.norm(w)), float(u @ v)
    if sn < 1e-12:
        if cs > 0:
            return np.eye(3)
        axis = np.cross(u, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(u, [0.0, 1.0, 0.0])
        return rotation.exp_so3(np.pi * axis / np.linalg.norm(axis))
    return rotation.exp_so3(w / sn * np.arctan2(sn, cs))


def check_scalebars(project, xyz, point_ok, by: str, warnings: list) -> None:
    """Each scale bar against what the frame (the control, or the other bars)
    makes of its ends: refused when its length differs by more than
    SCALE_WRONG_SHARE (a distance in another unit, between other points), said
    in a warning beyond SCALE_WARN_SHARE."""
    S = project.scalebars
    if not len(S):
        return
    ok = np.flatnonzero(point_ok[S.a] & point_ok[S.b])
    if not len(ok) or (by != "the control" and len(ok) < 2):
        return
    d = np.linalg.norm(xyz[S.a[ok]] - xyz[S.b[ok]], axis=1)
    ratio = S.distance[ok] / np.where(d > 0, d, np.nan)
    ids = project.point_ids
    name = [f"scale bar {ids[S.a[i]]}-{ids[S.b[i]]}" for i in ok]
    if by != "the control" and len(ok) == 2:  # two bars: which one is wrong cannot be told
        f = ratio[0] / ratio[1]
        off = abs(np.log(f)) if np.isfinite(f) and f > 0 else np.inf
        said = (f"the scale bars disagree: {name[0]} ({S.distance[ok[0]]:g}) and {name[1]} "
                f"({S.distance[ok[1]]:g}) give scales that differ by a factor {f:.3g}")
        if off > np.log1p(SCALE_WRONG_SHARE):
            raise ProjectError(f"{said}; check their lengths (one unit?) and their points")
        if off > np.log1p(SCALE_WARN_SHARE):
            warnings.append(said)
        return
    k = int(np.argmax(np.abs(np.log(np.where(np.isfinite(ratio) & (ratio > 0), ratio, 1e300)))))
    i, r = ok[k], ratio[k]
    off = abs(r - 1) if np.isfinite(r) else np.inf
    said = (f"{name[k]} is {S.distance[i]:g} long, but {by} put{'s' if by == 'the control' else ''} its ends "
            f"{d[k]:.4g} apart (a factor {r:.3g})")
    if off > SCALE_WRONG_SHARE and abs(S.distance[i] - d[k]) > WRONG_SIGMAS * S.sigma[i]:
        raise ProjectError(f"{said}: is its length right (the unit, the points)?")
    if off > SCALE_WARN_SHARE:
        warnings.append(f"{said}: check its length and its points")


def _frame_without_control(P, net, datum):
    """(s, R, t, sentence) of the user frame, completed by the arbitrary frame
    where it leaves something open, or of the arbitrary frame."""
    uf = from_user_frame(P, net.xyz, net.known)
    i, j, _ = datum
    base = float(np.linalg.norm(net.X0[j] - net.X0[i])) or 1.0
    if uf is not None:
        Rf, o, s, sentence = uf
        if Rf is None or o is None:  # what the user frame leaves open comes from the arbitrary frame
            Ra, oa, _ = arbitrary_frame(net.xyz, net.known, net.R[i], net.X0, net.oriented,
                                        P.photos[i].id, P.photos[j].id, 1.0)
            if Rf is None:
                Rf = Ra
                sentence += (f"; axes arbitrary (those of photo {P.photos[i].id}, or Z normal to the "
                             "plane of a planar object)")
            if o is None:
                o = oa
                sentence += "; origin at the centroid of the points"
        if s is None:
            s = 1.0 / base
            sentence += f"; scale: distance of photos {P.photos[i].id}-{P.photos[j].id} = 1 unit"
    else:
        Rf, o, sentence = arbitrary_frame(net.xyz, net.known, net.R[i], net.X0, net.oriented,
                                          P.photos[i].id, P.photos[j].id, 1.0)
        s_bar, nb = scale_from_bars(P, net.xyz, net.known)
        if s_bar is not None:
            s = s_bar
            sentence = sentence.split("; scale:")[0].rsplit(", scale:", 1)[0] + f", scale by {nb} scale bar(s)"
        else:
            s = 1.0 / base
    return s, Rf, -s * Rf @ o, sentence
