"""The referencing loop: from the targets detected on every photo to a solved
project whose marks name their points.

1. *Start.*  Every seed mark (a mark given with the project, e.g. placed by
   hand) takes the detected target under it (within ``SNAP_PX`` or half the
   target's radius) and keeps its point's name; a seed with no target under
   it stays as it is (a hand mark).  Every coded target becomes a mark of the
   point named after its id (``code_prefix`` + id), or of the seed's point
   when a seed sits on that code on some photo.  A code read twice on one
   photo is not used there.
2. *Solve* (``solver.pipeline.solve``: the automatic approximation and the
   bundle adjustment, with the project's control and cameras).  A photo
   whose automatic marks are fewer than ``MIN_MARKS`` or lie near one line
   stays out of the solve (it would be oriented wrongly) and is reported in
   ``left_out``.
3. *Blunders.*  Flagged marks whose residual exceeds ``BLUNDER_MIN_PX`` (and
   ``BLUNDER_RMS`` times the RMS) are dropped, and their target is never
   given to that point again.  Seed and hand marks are never dropped (the
   result flags them).
4. *Eccentricity.*  With the photos oriented and the camera known, every
   target's centre is moved to the image of its circle's centre
   (solver.sensor.detect.corrected_centres), the circle's plane taken from
   its ellipses on all photos (matching.point_normals).
5. *Known points.*  On every oriented photo the solved points not marked
   there are predicted and matched to the free targets
   (matching.match_predictions), within a gate of ``GATE_RMS`` times the
   photo's RMS (at least ``GATE_MIN_PX``); when a round finds nothing new the
   gate is doubled, up to ``MAX_RELAX`` times, never beyond a target's radius.
6. *New points* from free targets that agree along epipolar lines on at
   least three photos (matching.epipolar_points), named ``new_prefix`` + a
   number; a target of a point marked on one photo only (a seed, say) takes
   part, and the new point through it is that point.
7. Repeat from 2 until a round changes nothing (no mark added or dropped, no
   centre moved by more than ``MOVE_TOL_PX``), at most ``MAX_ROUNDS`` times.

Only the public entry points of the solver are used (``pipeline.solve`` and
the Result's fields), so the loop follows whatever the pipeline does.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable, Optional

import numpy as np
from scipy.spatial import cKDTree

from ..geometry.epipolar import predict_px
from ..project import Marks, Project, ProjectError
from ..result import Result
from ..sensor import detect as det
from . import matching

#: where each mark came from
SOURCES = ("hand", "seed", "coded", "predicted", "epipolar")
HAND, SEED, CODED, PREDICTED, EPIPOLAR = range(len(SOURCES))

SNAP_PX = 3.0
#: a photo enters the solve with at least MIN_MARKS automatic marks not all on one line (the smaller
#: spread of their image positions at least MIN_SPREAD times the larger)
MIN_MARKS, MIN_SPREAD = 6, 0.08
GATE_MIN_PX, GATE_RMS, MAX_RELAX = 2.0, 8.0, 3
EPIPOLAR_TOL_MIN_PX, EPIPOLAR_TOL_RMS = 1.5, 5.0
BLUNDER_MIN_PX, BLUNDER_RMS = 1.0, 4.0
MOVE_TOL_PX = 0.005
MAX_ROUNDS = 12


@dataclass
class Referencing:
    """The outcome: the project with the automatic marks and its solution."""

    project: Project
    result: Result
    source: np.ndarray  # (n_marks,) index into SOURCES
    target: np.ndarray  # (n_marks,) the detected target of each mark on its photo (-1: a hand mark)
    quality: np.ndarray  # (n_marks,) the target's quality (nan for hand marks)
    rounds: list = field(default_factory=list)  # per round: counts of what it did
    dropped: list = field(default_factory=list)  # dicts: photo, point, residual_px, reason
    left_out: dict = field(default_factory=dict)  # photo id -> why its targets could not orient it
    cancelled: bool = False

    def source_names(self) -> list:
        return [SOURCES[s] for s in self.source]


class _State:
    """Who is who: for every photo, the point of each detected target (-1: free)."""

    def __init__(self, project: Project, targets: list):
        self.base = project
        self.targets = targets
        self.point_ids = list(project.point_ids)
        self.point_of = {p: j for j, p in enumerate(self.point_ids)}
        self.assign = [np.full(len(t), -1) for t in targets]
        self.src = [np.full(len(t), -1) for t in targets]
        self.xy = [t.xy_px.copy() for t in targets]
        self.rejected = set()  # (photo, target, point): never again
        self.no_new = set()  # (photo, target) once dropped: not for new points (no ghost after ghost)
        self.hand = project.marks.subset(np.zeros(len(project.marks), bool))
        self.dropped = []
        self.left_out = {}  # photo id -> why it is not in the solve

    def point(self, name: str) -> int:
        j = self.point_of.get(name)
        if j is None:
            j = self.point_of[name] = len(self.point_ids)
            self.point_ids.append(name)
        return j

    def marked_on(self, i: int) -> np.ndarray:
        """Point indices marked on photo i."""
        return np.concatenate([self.assign[i][self.assign[i] >= 0], self.hand.point[self.hand.photo == i]])

    def signature(self) -> int:
        """A hash of who is who (not of the positions)."""
        return hash(tuple(a.tobytes() for a in self.assign))

    def weak(self, i: int) -> str:
        """Why photo i cannot be oriented from its automatic marks ('' when it can):
        too few, or all near one line (a line of points leaves the photo free to turn about it)."""
        k = np.flatnonzero(self.assign[i] >= 0)
        if np.any(self.hand.photo == i) or np.any(self.src[i][k] == SEED):
            return ""  # the user's marks: their choice
        if len(k) < MIN_MARKS:
            return f"only {len(k)} targets are known on it (coded or referenced); {MIN_MARKS} are needed"
        xy = self.xy[i][k]
        sv = np.linalg.svd(xy - xy.mean(0), compute_uv=False)
        if sv[1] < MIN_SPREAD * sv[0]:
            return (f"its {len(k)} known targets lie on a line, which leaves the photo free to turn about it;"
                    " mark a few points off that line or add coded targets there")
        return ""

    def project(self):
        """The project of the current marks (photos too weak to be oriented left
        out, see :meth:`weak`), and per mark (target, source)."""
        ph = [self.hand.photo]
        pt = [self.hand.point]
        xy = [self.hand.xy_px]
        sg = [self.hand.sigma_px]
        tg = [np.full(len(self.hand), -1)]
        sc = [np.full(len(self.hand), HAND)]
        self.left_out = {}
        for i, t in enumerate(self.targets):
            why = self.weak(i)
            if why:
                self.left_out[self.base.photos[i].id] = why
                continue
            k = np.flatnonzero(self.assign[i] >= 0)
            ph.append(np.full(len(k), i))
            pt.append(self.assign[i][k])
            xy.append(self.xy[i][k])
            sg.append(t.sigma_px[k])
            tg.append(k)
            sc.append(self.src[i][k])
        marks = Marks(np.concatenate(ph).astype(int), np.concatenate(pt).astype(int),
                      np.concatenate(xy).reshape(-1, 2), np.concatenate(sg))
        return replace(self.base, point_ids=list(self.point_ids), marks=marks), np.concatenate(tg), \
            np.concatenate(sc)


def reference(project: Project, targets: list, *, code_prefix: str = "", new_prefix: str = "T",
              eccentricity: bool = True, solve: Optional[Callable] = None, progress=None, should_stop=None,
              **solve_options) -> Referencing:
    """Reference the detected targets of every photo (see the module docstring).

    project: cameras, photos, control, ...; its marks are the seeds.
    targets: per photo of the project, its :class:`solver.sensor.detect.Targets`.
    code_prefix: point names of coded targets are ``code_prefix + id``.
    new_prefix: new points (uncoded targets) are ``new_prefix + number``.
    eccentricity: correct the ellipse centres to the circles' centres once
        the photos are oriented (for circular targets).
    solve: the solve to use (default ``solver.pipeline.solve``), called as
        ``solve(project, **solve_options)``.
    progress(stage, fraction), should_stop(): as for ``solver.pipeline.solve``.
    """
    if len(targets) != project.n_photos:
        raise ProjectError(f"targets were given for {len(targets)} photos, the project has {project.n_photos}")
    if solve is None:
        from ..pipeline import solve
    st = _State(project, targets)
    _start(st, code_prefix)
    if not any((a >= 0).any() for a in st.assign) and len(st.hand) == 0:
        raise ProjectError("no coded target was read on any photo and there are no seed marks: give a few marks"
                           " by hand (seed marks) or use coded targets")
    rounds, relax = [], 1.0
    next_new = _first_free_number(st.point_ids, new_prefix)
    result, cancelled, changed = None, False, True
    seen = {st.signature()}
    for rnd in range(MAX_ROUNDS):
        if should_stop is not None and should_stop():
            cancelled = True
            break
        if progress is not None:
            progress("referencing", rnd / MAX_ROUNDS)
        P, tg, sc = st.project()
        result = solve(P, **solve_options)
        if not np.any(result.photo_ok):
            why = "; ".join(f"{k}: {v}" for k, v in list({**st.left_out, **result.unoriented}.items())[:3])
            raise ProjectError("the coded targets and seed marks orient no photo" + (f" ({why})" if why else ""))
        log = {"round": rnd + 1, "marks": len(P.marks), "photos_oriented": int(np.sum(result.photo_ok)),
               "photos_left_out": len(st.left_out), "rms_px": float(result.rms_px), "sigma0": float(result.sigma0)}
        log["dropped"] = _drop_blunders(st, P, result, tg, sc)
        log["moved"] = _correct_centres(st, P, result) if eccentricity else 0
        while True:
            log["predicted"] = _match_known(st, P, result, relax)
            log["new_points"], next_new = _new_points(st, P, result, new_prefix, next_new)
            if log["predicted"] or log["new_points"] or relax >= 2 ** MAX_RELAX:
                break
            relax *= 2.0  # nothing found: look a little further
        log["gate_relax"] = relax
        rounds.append(log)
        who = bool(log["dropped"] or log["predicted"] or log["new_points"])
        changed = who or bool(log["moved"])
        state = st.signature()
        if not changed or (who and state in seen):  # nothing new, or back to marks solved before
            break
        seen.add(state)
    if result is None:  # cancelled before the first solve
        from ..result import empty_result
        P, tg, sc = st.project()
        result = empty_result(P)
    elif changed and not cancelled:  # out of rounds: solve what the last round found
        P, tg, sc = st.project()
        result = solve(P, **solve_options)
    quality = np.full(len(tg), np.nan)
    for i, t in enumerate(st.targets):
        sel = (P.marks.photo == i) & (tg >= 0)
        quality[sel] = t.quality[tg[sel]]
    if progress is not None:
        progress("referencing", 1.0)
    return Referencing(P, result, sc, tg, quality, rounds, st.dropped, dict(st.left_out), cancelled)


def _first_free_number(names, prefix: str) -> int:
    used = [int(n[len(prefix):]) for n in names if n.startswith(prefix) and n[len(prefix):].isdigit()]
    return max(used, default=0) + 1


def _start(st: _State, code_prefix: str) -> None:
    """Seeds take the targets under them; coded targets name theirs."""
    seeds = st.base.marks
    hand = np.ones(len(seeds), bool)
    code_name = {}
    for i, t in enumerate(st.targets):
        k = np.flatnonzero(seeds.photo == i)
        if len(k) == 0 or len(t) == 0:
            continue
        d, j = cKDTree(t.xy_px).query(seeds.xy_px[k])
        ok = d <= np.maximum(SNAP_PX, 0.5 * t.radius_px[j])
        uniq, counts = np.unique(j[ok], return_counts=True)
        twice = set(uniq[counts > 1])
        for s, jj, good in zip(k, j, ok):
            if not good or jj in twice:
                continue
            st.assign[i][jj] = seeds.point[s]
            st.src[i][jj] = SEED
            hand[s] = False
            if t.code[jj] > 0:
                code_name.setdefault(int(t.code[jj]), st.point_ids[seeds.point[s]])
    st.hand = seeds.subset(hand)
    for i, t in enumerate(st.targets):
        coded = np.flatnonzero((t.code > 0) & (st.assign[i] < 0))
        ids, counts = np.unique(t.code[coded], return_counts=True)
        once = set(ids[counts == 1].tolist())
        marked = set(st.marked_on(i).tolist())
        for jj in coded:
            c = int(t.code[jj])
            if c not in once:
                continue
            j = st.point(code_name.get(c, f"{code_prefix}{c}"))
            if j in marked:
                continue
            st.assign[i][jj] = j
            st.src[i][jj] = CODED
            marked.add(j)


def _drop_blunders(st: _State, P: Project, result: Result, tg, sc) -> int:
    n = 0
    limit = max(BLUNDER_MIN_PX, BLUNDER_RMS * float(np.nan_to_num(result.rms_px)))
    for fl in result.flagged:
        t = fl.get("mark")
        if t is None or sc[t] in (HAND, SEED):  # the user's marks: flagged in the result, never dropped
            continue
        size = float(np.hypot(*np.asarray(fl.get("residual_px", (0.0, 0.0)), float)))
        if not size > limit:  # small, or unknown (its point is not determined without the flagged marks)
            continue
        i, k = int(P.marks.photo[t]), int(tg[t])
        j = int(P.marks.point[t])
        st.assign[i][k] = -1
        st.src[i][k] = -1
        st.rejected.add((i, k, j))
        st.no_new.add((i, k))
        st.dropped.append({"photo": P.photos[i].id, "point": P.point_ids[j], "residual_px": round(size, 3),
                           "reason": f"flagged as a blunder ({size:.2f} px)"})
        n += 1
    return n


def _correct_centres(st: _State, P: Project, result: Result) -> int:
    """Move the centres of the marked targets on oriented photos to the images of
    the circles' centres; returns how many moved by more than MOVE_TOL_PX."""
    rows, nrm = [], []
    for i, t in enumerate(st.targets):
        if not result.photo_ok[i]:
            continue
        k = np.flatnonzero(st.assign[i] >= 0)
        if len(k) == 0:
            continue
        cam_i = P.photos[i].camera
        n_cam = det.circle_normals(t.edges_px[k], P.cameras[cam_i], result.camera_params[cam_i])
        rows.append((i, k))
        nrm.append(np.einsum("ji,kcj->kci", result.R[i], n_cam))  # camera -> object frame: R^T n
    if not rows:
        return 0
    point = np.concatenate([st.assign[i][k] for i, k in rows])
    normals = matching.point_normals(point, np.concatenate(nrm), len(st.point_ids))
    moved = 0
    for i, k in rows:
        cam_i = P.photos[i].camera
        n_obj = normals[st.assign[i][k]]
        n_cam = n_obj @ result.R[i].T  # R n
        xy = det.corrected_centres(st.targets[i].edges_px[k], P.cameras[cam_i], result.camera_params[cam_i], n_cam)
        good = np.isfinite(xy).all(1) & (np.linalg.norm(xy - st.targets[i].xy_px[k], axis=1)
                                         < 0.25 * st.targets[i].radius_px[k])
        new = np.where(good[:, None], xy, st.targets[i].xy_px[k])
        moved += int(np.sum(np.linalg.norm(new - st.xy[i][k], axis=1) > MOVE_TOL_PX))
        st.xy[i][k] = new
    return moved


def _free(st: _State, i: int) -> np.ndarray:
    return np.flatnonzero(st.assign[i] < 0)


def _match_known(st: _State, P: Project, result: Result, relax: float) -> int:
    n = 0
    rms = result.photo_rms_px()
    solved = np.flatnonzero(result.point_ok)
    for i, t in enumerate(st.targets):
        if not result.photo_ok[i] or len(t) == 0:
            continue
        free = _free(st, i)
        todo = solved[~np.isin(solved, st.marked_on(i))]
        if len(free) == 0 or len(todo) == 0:
            continue
        cam_i = P.photos[i].camera
        xy, vis = predict_px(P.cameras[cam_i], result.R[i], result.X0[i], result.xyz[todo],
                             result.camera_params[cam_i])
        todo, xy = todo[vis], xy[vis]
        gate = relax * max(GATE_MIN_PX, GATE_RMS * float(np.nan_to_num(rms[i], nan=1.0)))
        a, b = matching.match_predictions(xy, st.xy[i][free], t.radius_px[free], gate)
        for j, k in zip(todo[a], free[b]):
            if (i, k, j) in st.rejected:
                continue
            st.assign[i][k] = j
            st.src[i][k] = PREDICTED
            n += 1
    return n


def _new_points(st: _State, P: Project, result: Result, prefix: str, next_new: int):
    """New points from free targets agreeing on three or more photos.  A target
    already given to a point that is not solved (marked on one photo only, e.g.
    a seed) takes part too: a new point through it is that point."""
    rms = result.photo_rms_px()
    unsolved = np.ones(len(st.point_ids), bool)
    unsolved[:len(result.point_ok)] = ~np.asarray(result.point_ok, bool)
    views, which, cand = [], [], []
    for i, t in enumerate(st.targets):
        if not result.photo_ok[i]:
            continue
        a = st.assign[i]
        f = np.flatnonzero((a < 0) | ((a >= 0) & unsolved[np.maximum(a, 0)]))
        f = f[[(i, k) not in st.no_new for k in f]] if st.no_new else f
        cam_i = P.photos[i].camera
        tol = max(EPIPOLAR_TOL_MIN_PX, EPIPOLAR_TOL_RMS * float(np.nan_to_num(rms[i], nan=1.0)))
        views.append(matching.View(P.cameras[cam_i], result.camera_params[cam_i], result.R[i], result.X0[i],
                                   st.xy[i][f], tol))
        which.append(i)
        cand.append(f)
    xyz, members = matching.epipolar_points(views)
    made = 0
    for row in members:
        vs = np.flatnonzero(row >= 0)
        ik = [(which[v], cand[v][row[v]]) for v in vs]
        named = {int(st.assign[i][k]) for i, k in ik if st.assign[i][k] >= 0}
        if len(named) > 1:
            continue  # it would join two points: leave it
        if named:
            j = named.pop()
            if any(j in st.marked_on(i) and st.assign[i][k] != j for i, k in ik):
                continue  # that point is marked elsewhere on one of these photos
        else:
            name = f"{prefix}{next_new}"
            while name in st.point_of:
                next_new += 1
                name = f"{prefix}{next_new}"
            j = st.point(name)
            next_new += 1
        for i, k in ik:
            if st.assign[i][k] < 0:
                st.assign[i][k] = j
                st.src[i][k] = EPIPOLAR
        made += 1
    return made, next_new
