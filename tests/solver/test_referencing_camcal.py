"""The real camcal photos (../shared/data/camcal: 21 JPEGs of PhotoModeler's
calibration sheet, DBAT's marks): the targets found on every photo, and the
automatic marks referenced from a handful of seed marks per photo (the four
control points and four others), against DBAT's 2074 marks and DBAT's
self-calibration (c 7.457 mm, residuals 0.153 px RMS with DBAT's marks).

Reading the JPEGs needs Pillow or the bpy module (tests/conftest.py)."""
from collections import Counter, defaultdict

import numpy as np
import pytest

import solver
from targets_support import match

SEEDS = ("1001", "1002", "1003", "1004", "59", "45", "96", "30")  # control corners, centre, mid-edges
DBAT_C_MM = 7.457


def test_the_targets_on_every_photo(camcal_targets):
    project, targets = camcal_targets
    found = 0
    err = []
    for i in range(project.n_photos):
        k = np.flatnonzero(project.marks.photo == i)
        m = match(targets[i].xy_px, project.marks.xy_px[k], 1.0)
        found += int(np.sum(m >= 0))
        err.append(targets[i].xy_px[m[m >= 0]] - project.marks.xy_px[k[m >= 0]])
        assert not np.any(targets[i].code > 0)  # PhotoModeler's coded targets are not read as ours
    err = np.concatenate(err)
    assert found >= 0.99 * len(project.marks)
    assert np.sqrt(np.mean(np.sum(err ** 2, axis=1))) < 0.3  # distance RMS from DBAT's (PhotoModeler's) marks


@pytest.fixture(scope="module")
def referenced(camcal_targets):
    from solver.referencing.loop import reference
    project, targets = camcal_targets
    seeds = np.isin(project.marks.point, [project.point_index(p) for p in SEEDS])
    return project, reference(project.with_marks(project.marks.subset(seeds)), targets)


def test_referenced_from_seed_marks_like_dbats(referenced):
    project, ref = referenced
    P, R = ref.project, ref.result
    assert np.all(R.photo_ok) and R.converged
    # our marks against DBAT's: the same target (within 2 px) on the same photo
    votes, pairs = defaultdict(Counter), []
    for i in range(project.n_photos):
        k = np.flatnonzero(project.marks.photo == i)
        q = np.flatnonzero(P.marks.photo == i)
        m = match(P.marks.xy_px[q], project.marks.xy_px[k], 2.0)
        for kk, mm in zip(k[m >= 0], q[m[m >= 0]]):
            pairs.append((kk, mm))
            votes[P.point_ids[P.marks.point[mm]]][project.point_ids[project.marks.point[kk]]] += 1
    name = {ours: c.most_common(1)[0][0] for ours, c in votes.items()}
    wrong = [(project.point_ids[project.marks.point[kk]], P.point_ids[P.marks.point[mm]]) for kk, mm in pairs
             if name[P.point_ids[P.marks.point[mm]]] != project.point_ids[project.marks.point[kk]]]
    assert len(pairs) >= 0.95 * len(project.marks)  # the figure; found: 99.7 %
    assert wrong == []  # the same point for every mark
    assert len(set(name.values())) == len(name)  # and no DBAT point split into two of ours
    for s in SEEDS:  # the seeds keep their names
        assert name.get(s) == s
    e = np.array([P.marks.xy_px[mm] - project.marks.xy_px[kk] for kk, mm in pairs])
    assert np.sqrt(np.mean(np.sum(e ** 2, axis=1))) < 0.3


def test_the_solve_on_the_automatic_marks_matches_dbats(referenced):
    """c within 0.01 mm of DBAT's 7.457 and residuals no larger than with DBAT's marks,
    the automatic marks with DBAT's a-priori sigma (0.1 px) for a like-for-like solve:
    by default (flagged marks left out) and as DBAT does (every mark in the least
    squares: DBAT's 0.153 px)."""
    project, ref = referenced
    P = ref.project
    auto_marks = P.with_marks(solver.Marks(P.marks.photo, P.marks.point, P.marks.xy_px, np.full(len(P.marks), 0.1)))
    for options in ({}, {"keep_flagged": True}):
        with_dbat_marks = solver.solve(project, **options)
        auto = solver.solve(auto_marks, **options)
        assert auto.converged and np.all(auto.photo_ok)
        assert abs(auto.camera_params[0, 0] - DBAT_C_MM) < 0.01, options
        assert auto.rms_px <= with_dbat_marks.rms_px, options
    assert abs(with_dbat_marks.rms_px - 0.153) < 0.001  # every mark: DBAT's figure
    # and the loop's own last solve (sigma from the fit) is the same camera
    assert abs(ref.result.camera_params[0, 0] - auto.camera_params[0, 0]) < 0.002
