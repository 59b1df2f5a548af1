"""The coded sample (sample_coded/, scripts/make_coded_sample.py): twelve photos
rendered by Blender of an object carrying our own printed sheets of coded
targets and uncoded light dots, with blur, noise, JPEG and a strong lens
distortion, and no mark at all.  Detection and referencing alone must orient
every photo and calibrate the camera; every target a person would mark
(truth.json, photos.<id>.visible) must be found (98 %), under the right name,
at its true image position.

Reading the JPEGs needs Pillow or the bpy module (tests/conftest.py)."""
from collections import Counter, defaultdict

import numpy as np
import pytest

from targets_support import match


@pytest.fixture(scope="module")
def referenced(coded_sample):
    from solver.referencing.loop import reference
    project, truth, targets = coded_sample
    assert len(project.marks) == 0  # zero marks by hand
    return project, truth, reference(project, targets)


def _pairs(ref, truth):
    """(photo, true name, our name, our xy - true xy) of every visible target image we marked."""
    P = ref.project
    out = []
    for i, ph in enumerate(P.photos):
        vis = truth["photos"][ph.id]["visible"]
        names = list(vis)
        xy = np.array([vis[n] for n in names])
        q = np.flatnonzero(P.marks.photo == i)
        m = match(P.marks.xy_px[q], xy, 2.0)
        for j in np.flatnonzero(m >= 0):
            t = q[m[j]]
            out.append((ph.id, names[j], P.point_ids[P.marks.point[t]], P.marks.xy_px[t] - xy[j]))
    return out


def test_every_photo_oriented_and_the_camera_calibrated(referenced):
    project, truth, ref = referenced
    R = ref.result
    assert np.all(R.photo_ok) and R.converged and not ref.left_out
    cam, want = R.camera_params[0], truth["camera"]
    assert abs(cam[0] - want["c_mm"]) < 0.005  # from the nominal 16 mm
    assert abs(cam[1] - want["x0_mm"]) < 0.005 and abs(cam[2] - want["y0_mm"]) < 0.005
    assert abs(cam[3] / want["k1"] - 1) < 0.01 and abs(cam[4] / want["k2"] - 1) < 0.05
    for i, ph in enumerate(project.photos):
        T = truth["photos"][ph.id]
        assert np.linalg.norm(R.X0[i] - T["center"]) < 0.5e-3  # the control frame: within half a millimetre
        dR = R.R[i] @ np.array(T["R"]).T
        assert np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))) < 0.02
    for pid, d in R.to_dict()["checkpoints"].items():
        assert np.linalg.norm(d["diff"]) < 0.3e-3, pid


def test_every_visible_target_found_under_its_name_at_its_place(referenced):
    project, truth, ref = referenced
    pairs = _pairs(ref, truth)
    visible = sum(len(v["visible"]) for v in truth["photos"].values())
    assert len(pairs) >= 0.98 * visible  # recall
    coded = [p for p in pairs if truth["points"][p[1]]["coded"]]
    assert all(ours == name for _, name, ours, _ in coded)  # no wrong id
    votes = defaultdict(Counter)
    for _, name, ours, _ in pairs:
        votes[ours][name] += 1
    assert all(len(c) == 1 for c in votes.values())  # every point one target ...
    owner = Counter(c.most_common(1)[0][0] for c in votes.values())
    assert max(owner.values()) == 1  # ... and every target one point
    err = np.array([p[3] for p in pairs])
    assert np.sqrt(np.mean(err ** 2)) < 0.05  # found: 0.022 px
    assert np.mean(np.abs(err).max(axis=1) <= 0.1) >= 0.99  # found: all but one, a dot half behind a box's edge
    assert np.abs(err).max() < 0.25


def test_every_mark_is_on_a_target(referenced):
    """Besides the visible targets, the marks are targets beyond what a person
    would mark (more oblique, smaller): every mark lies on some target's true
    image, under that target's name where it is coded."""
    from solver.project import PARAM_KEYS, Camera
    from solver.sensor import camera as cm
    project, truth, ref = referenced
    tc = truth["camera"]
    cam = Camera("cam", tc["width_px"], tc["height_px"], tc["pixel_mm"],
                 np.array([tc[k] for k in PARAM_KEYS]))
    names = list(truth["points"])
    xyz = np.array([truth["points"][n]["xyz"] for n in names])
    P = ref.project
    for i, ph in enumerate(P.photos):
        T = truth["photos"][ph.id]
        xy = cm.project_to_pixel(cam, np.array(T["R"]), np.array(T["center"]), xyz)
        q = np.flatnonzero(P.marks.photo == i)
        d = np.linalg.norm(P.marks.xy_px[q][:, None] - xy[None], axis=2)
        assert d.min(axis=1).max() < 1.0, ph.id
        ours = [P.point_ids[j] for j in P.marks.point[q]]
        nearest = [names[j] for j in d.argmin(axis=1)]
        assert all(o == n for o, n in zip(ours, nearest) if not o.startswith("T"))
