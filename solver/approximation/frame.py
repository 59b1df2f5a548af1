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

from ..geometry.similarity import similarity_masked, similarity_transform


def from_control(project, xyz, point_ok):
    """(s, R, t, sentence, rms) from the control points positioned in the model,
    or None when the control does not fix a similarity."""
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
        s, R, t = similarity_transform(src, dst)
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
    if in_object_frame:
        net.X0 += offset
        net.xyz += offset
        s, Rf, t = 1.0, np.eye(3), np.zeros(3)
        got = from_control(P, net.xyz, net.known)
        if got is not None:
            s, Rf, t, sentence, rms = got
            sentence += "; start: photos oriented from the control"
        else:
            sentence = "object frame of the control (photos oriented from the control)"
    else:
        got = from_control(P, net.xyz, net.known)
        if got is not None:
            s, Rf, t, sentence, rms = got
        else:
            if len(P.control):
                warnings.append(f"the control ({len(P.control)} points) does not fix the frame: fewer than "
                                "seven controlled coordinates are positioned (e.g. three full points, or two "
                                "planimetric and three height points); the frame below is used instead")
            s, Rf, t, sentence = _frame_without_control(P, net, datum)
    net.xyz = s * net.xyz @ Rf.T + t
    net.X0 = s * net.X0 @ Rf.T + t
    net.R = net.R @ Rf.T
    return sentence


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
