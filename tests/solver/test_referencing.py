"""The referencing loop and its geometry (solver.referencing) on simulated
detections: a network whose targets are detected (with noise, misses and
stray blobs) on every photo, some of them coded.  Every target image must end
up as a mark of the right point, with new points for the uncoded ones, no
stray blob referenced, blunders dropped, and photos that cannot be oriented
left out with a reason."""
from dataclasses import replace

import numpy as np
import pytest

from solver.project import Camera, Photo, ProjectError, make_project
from solver.referencing import matching
from solver.referencing.loop import CODED, EPIPOLAR, PREDICTED, SEED, reference
from solver.sensor import camera as cm
from solver.sensor import detect
from solver.simulate import look_at

CAM = Camera("cam", 2000, 1500, 0.006, cm.param_vector({"c": 12.0, "k1": -2e-4}), ("c", "k1"))


def _network(n_photos=10, n_points=90, rng=0):
    g = np.random.default_rng(rng)
    xyz = np.column_stack([g.uniform(-1, 1, n_points), g.uniform(-0.7, 0.7, n_points), g.uniform(0, 0.6, n_points)])
    R, X0 = [], []
    for k in range(n_photos):
        az = 2 * np.pi * k / n_photos
        c = np.array([2.6 * np.cos(az), 2.2 * np.sin(az), 1.8 + 0.5 * (k % 2)])
        R.append(look_at(c, [0, 0, 0.2], roll_deg=(0, 90, 0, -90)[k % 4]))
        X0.append(c)
    return xyz, np.array(R), np.array(X0)


def _targets(xy, code, radius=6.0):
    """Targets (solver.sensor.detect.Targets) at the given positions (no edges: no eccentricity)."""
    n = len(xy)
    t = detect.empty_targets()
    return replace(t, xy_px=np.asarray(xy, float).reshape(n, 2), axes_px=np.full((n, 2), radius), angle=np.zeros(n),
                   conic=np.zeros((n, 6)), dark=np.ones(n, bool), level_in=np.full(n, 0.1),
                   level_out=np.full(n, 0.9), rms_px=np.full(n, 0.03), sigma_px=np.full(n, 0.05),
                   quality=np.full(n, 0.9), code=np.asarray(code, int), code_state=np.where(np.asarray(code) > 0, 1, 0),
                   edges_px=np.full((n, detect.RAYS, 2), np.nan))


def _simulate(coded, noise=0.05, stray=15, miss=0.03, rng=1):
    """The project (cameras and photos, no marks), per photo its targets, and the truth
    (per photo: target index -> point index, -1 for stray blobs)."""
    xyz, R, X0 = _network()
    g = np.random.default_rng(rng)
    photos = [Photo(f"P{k}", 0) for k in range(len(R))]
    project = make_project([CAM], photos, [])
    targets, truth = [], []
    for i in range(len(R)):
        xy = cm.project_to_pixel(CAM, R[i], X0[i], xyz)
        ok = np.all((xy > 20) & (xy < (CAM.width_px - 20, CAM.height_px - 20)), axis=1) & (g.random(len(xyz)) > miss)
        j = np.flatnonzero(ok)
        pts = xy[j] + g.normal(0, noise, (len(j), 2))
        extra = g.uniform((30, 30), (CAM.width_px - 30, CAM.height_px - 30), (stray, 2))
        code = np.concatenate([np.where(np.isin(j, coded), j + 1, 0), np.zeros(stray, int)])
        targets.append(_targets(np.vstack([pts, extra]), code))
        truth.append(np.concatenate([j, np.full(stray, -1)]))
    return project, targets, truth, (xyz, R, X0)


def _check(ref, truth, coded, n_points):
    """(referenced fraction of the true target images, number of wrong marks, marks of stray blobs)."""
    P = ref.project
    ours = {}
    for t in range(len(P.marks)):
        k = ref.target[t]
        if k < 0:
            continue
        ours.setdefault(P.point_ids[P.marks.point[t]], []).append(truth[P.marks.photo[t]][k])
    wrong, stray = 0, 0
    for name, js in ours.items():
        js = np.array(js)
        stray += int(np.sum(js < 0))
        real = js[js >= 0]
        if len(real) == 0:
            continue
        want = int(name) - 1 if name.isdigit() else np.bincount(real).argmax()
        wrong += int(np.sum(real != want))
    total = sum(int(np.sum(t >= 0)) for t in truth)
    found = sum(len(v) for v in ours.values()) - stray
    return found / total, wrong, stray


def test_coded_targets_orient_and_the_rest_are_referenced():
    coded = np.arange(0, 90, 3)  # a third of the targets are coded
    project, targets, truth, _ = _simulate(coded)
    ref = reference(project, targets, eccentricity=False)
    R = ref.result
    assert np.all(R.photo_ok) and R.converged
    recall, wrong, stray = _check(ref, truth, coded, 90)
    assert recall > 0.99 and wrong == 0 and stray == 0
    src = ref.source
    assert np.sum(src == CODED) > 200 and np.sum((src == PREDICTED) | (src == EPIPOLAR)) > 400
    assert abs(R.camera_params[0, 0] - 12.0) < 0.01 and abs(R.camera_params[0, 3] / -2e-4 - 1) < 0.02
    names = set(ref.project.point_ids[j] for j in ref.project.marks.point)
    assert {str(j + 1) for j in coded} <= names  # coded targets named by their ids
    assert all(n.isdigit() or n.startswith("T") for n in names)


def test_seed_marks_without_codes_and_a_seed_seen_once():
    project, targets, truth, (xyz, R, X0) = _simulate(coded=np.array([], int), stray=5)
    # seeds: ten points marked by hand on every photo, a few pixels off, and one more on a single photo
    rows = []
    for i in range(project.n_photos):
        for j in range(10):
            hit = np.flatnonzero(truth[i] == j)
            if len(hit):
                rows.append((f"P{i}", f"S{j}", *(targets[i].xy_px[hit[0]] + (1.5, -1.0)), 0.5))
    once = np.flatnonzero(truth[0] == 50)[0]
    rows.append(("P0", "lonely", *targets[0].xy_px[once], 0.5))
    seeded = make_project([CAM], project.photos, rows)
    ref = reference(seeded, targets, eccentricity=False)
    assert np.all(ref.result.photo_ok)
    recall, wrong, stray = _check(ref, truth, [], 90)
    assert recall > 0.99 and wrong == 0 and stray == 0
    P = ref.project
    lonely = P.point_ids.index("lonely")
    assert np.sum(P.marks.point == lonely) >= 5  # the point marked on one photo is found on the others
    seeds = ref.source == SEED
    assert np.sum(seeds) == len(rows)  # every seed took the target under it ...
    assert np.allclose(P.marks.xy_px[seeds], [targets[i].xy_px[k] for i, k in zip(P.marks.photo[seeds],
                                                                                  ref.target[seeds])])


def test_a_wrong_code_is_dropped_as_a_blunder():
    coded = np.arange(0, 90, 2)
    project, targets, truth, _ = _simulate(coded, stray=0)
    t = targets[3]
    k = np.flatnonzero(t.code > 0)[:2]
    t.code[k] = t.code[k[::-1]]  # two codes swapped on one photo (as if misread)
    ref = reference(project, targets, eccentricity=False)
    assert any(d["photo"] == "P3" for d in ref.dropped)
    P = ref.project
    on3 = (P.marks.photo == 3) & (ref.target >= 0)
    for m in np.flatnonzero(on3):  # what stays on that photo is right
        name = P.point_ids[P.marks.point[m]]
        if name.isdigit():
            assert int(name) - 1 == truth[3][ref.target[m]]


def test_photos_that_cannot_be_oriented_are_left_out_with_the_reason():
    coded = np.arange(0, 90, 3)
    project, targets, truth, _ = _simulate(coded, stray=0)
    # photo 4: only three coded targets, nothing else
    t = targets[4]
    keep = np.flatnonzero(t.code > 0)[:3]
    targets[4] = t.subset(keep)
    truth[4] = truth[4][keep]
    ref = reference(project, targets, eccentricity=False)
    assert "P4" in ref.left_out and "3 targets" in ref.left_out["P4"]
    assert not ref.result.photo_ok[4] and np.sum(ref.result.photo_ok) == 9


def test_without_codes_or_seeds_it_says_what_to_do():
    project, targets, _, _ = _simulate(coded=np.array([], int))
    with pytest.raises(ProjectError, match="seed marks"):
        reference(project, targets)
    with pytest.raises(ProjectError, match="targets were given for 2 photos"):
        reference(project, targets[:2])


def test_match_predictions_takes_only_unambiguous_pairs():
    det = np.array([[100.0, 100], [130, 100], [400, 400], [600, 100], [607, 100]])
    pred = np.array([[101.0, 100.5], [129, 99], [404, 400], [603.5, 100], [900, 900]])
    a, b = matching.match_predictions(pred, det, np.full(len(det), 6.0), gate_px=5.0)
    # 0 and 1 clear; 2 within the gate and radius; 3 halfway between two targets: ambiguous; 4 has nothing
    assert list(zip(a, b)) == [(0, 0), (1, 1), (2, 2)]
    a, b = matching.match_predictions(pred, det, np.full(len(det), 3.0), gate_px=5.0)
    assert list(zip(a, b)) == [(0, 0), (1, 1)]  # 4 px is more than a 3 px target's radius


def test_epipolar_points_from_three_views_and_no_ghosts():
    xyz, R, X0 = _network(n_photos=6, n_points=60, rng=3)
    views = []
    for i in range(6):
        xy = cm.project_to_pixel(CAM, R[i], X0[i], xyz)
        views.append(matching.View(CAM, CAM.params, R[i], X0[i], xy, 1.0))
    got, members = matching.epipolar_points(views)
    assert len(got) == 60
    # every new point is one true point, its targets the same index on every view
    for row, X in zip(members, got):
        js = row[row >= 0]
        assert np.all(js == js[0]) and len(js) >= 3
        assert np.linalg.norm(X - xyz[js[0]]) < 1e-6
    # two views only: nothing can be verified, nothing is made
    assert len(matching.epipolar_points(views[:2])[0]) == 0


def test_point_normals_pick_the_common_plane():
    g = np.random.default_rng(0)
    n_true = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    cand = []
    point = []
    for j in range(2):
        for _ in range(5):  # every image: the true normal and a random false one, in either order
            false = g.normal(size=3)
            false /= np.linalg.norm(false)
            pair = [n_true[j] * g.choice([-1, 1]), false]
            cand.append(pair if g.random() < 0.5 else pair[::-1])
            point.append(j)
    out = matching.point_normals(np.array(point), np.array(cand), 3)
    assert np.allclose(np.abs(np.sum(out[:2] * n_true, axis=1)), 1.0, atol=1e-2)
    assert np.all(np.isnan(out[2]))
