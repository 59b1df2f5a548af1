"""Detect Targets in the add-on (addon/targets.py): photos with coded and plain
targets rendered with known geometry; the operator adds marks named by the
codes and by the referencing, flags them as detected with a quality, never
touches a mark the user placed, and accept / delete work on the flags; a
cancelled job changes nothing."""
from __future__ import annotations

import numpy as np
import pytest

from addon_support import REPO  # noqa: F401  (puts the repo on sys.path)
from solver.project import Camera
from solver.sensor import camera as cm
from targets_support import grid, look_at_plane, render, true_centres

pytestmark = pytest.mark.usefixtures("registered_addon")

CAM = Camera("cam", 640, 480, 0.01, cm.param_vector({"c": 9.0}))
TARGETS = grid(5, 4, 50.0, 4.5, code_ids=np.arange(1, 21))
TARGETS[[3, 8, 14], 3] = 0  # three plain dots among the codes
VIEWS = [(620.0, 0.0, 0.0, 0.0), (640.0, 28.0, 20.0, 90.0), (650.0, 30.0, 140.0, 0.0), (630.0, 25.0, 250.0, -90.0),
         (660.0, 33.0, 320.0, 0.0), (640.0, 20.0, 200.0, 180.0)]


@pytest.fixture(scope="module")
def photos():
    """(grey images, true centres) of the six views."""
    out = []
    for k, (dist, tilt, az, roll) in enumerate(VIEWS):
        R, X0 = look_at_plane(dist, tilt, az, roll)
        img = render(CAM, R, X0, TARGETS, ss=4, blur_px=0.6, noise=0.008, rng=k)
        out.append((img, true_centres(CAM, R, X0, TARGETS)))
    return out


def _scene(scene, photos):
    import bpy
    crp = scene.crp
    cam = crp.cameras.add()
    cam.name = "cam"
    cam.width_px, cam.height_px, cam.pixel_mm, cam.c = CAM.width_px, CAM.height_px, CAM.pixel_mm, 8.5
    cam.est_c = True
    for k, (img, _) in enumerate(photos):
        im = bpy.data.images.new(f"view{k}", CAM.width_px, CAM.height_px, alpha=False, float_buffer=True)
        rgba = np.ones((CAM.height_px, CAM.width_px, 4), np.float32)
        rgba[..., :3] = np.clip(img, 0, 1)[::-1, :, None]
        im.pixels.foreach_set(rgba.ravel())
        ph = crp.photos.add()
        ph.name, ph.camera, ph.image = f"view{k}", "cam", im
    return crp


def test_detect_targets_marks_codes_and_never_touches_the_users_marks(scene, photos):
    import bpy
    crp = _scene(scene, photos)
    # the user marked point "7" on view0, a few pixels off its target, and named a plain dot "corner"
    tr0 = photos[0][1]
    user = crp.photos[0].marks.add()
    user.point, user.x_px, user.y_px, user.sigma_px = "7", tr0[6, 0] + 2.5, tr0[6, 1] - 1.0, 0.5
    dot = crp.photos[1].marks.add()
    dot.point, dot.x_px, dot.y_px, dot.sigma_px = "corner", *photos[1][1][3], 0.5
    assert bpy.ops.crp.detect_targets.poll()
    assert bpy.ops.crp.detect_targets('EXEC_DEFAULT', scope='ALL') == {'FINISHED'}
    # the user's marks are as they were, and point 7 has no second mark on view0
    m0 = crp.photos[0].marks
    seven = [m for m in m0 if m.point == "7"]
    assert len(seven) == 1 and seven[0].x_px == pytest.approx(tr0[6, 0] + 2.5) and not seven[0].detected
    assert crp.photos[1].marks[0].point == "corner" and not crp.photos[1].marks[0].detected
    names = {m.point for ph in crp.photos for m in ph.marks}
    want = {str(i) for i in TARGETS[:, 3].astype(int) if i}
    assert want <= names
    for k, ph in enumerate(crp.photos):
        for m in ph.marks:
            if not m.detected:
                continue
            assert 0.0 < m.quality <= 1.0 and m.sigma_px > 0
            if m.point.isdigit():  # a coded target: it is at that target's true position
                j = int(np.flatnonzero(TARGETS[:, 3] == int(m.point))[0])
                assert np.hypot(m.x_px - photos[k][1][j, 0], m.y_px - photos[k][1][j, 1]) < 0.15
            elif m.point == "corner":  # the plain dot the user named, found on the other photos
                assert np.hypot(m.x_px - photos[k][1][3, 0], m.y_px - photos[k][1][3, 1]) < 0.15
    assert sum(1 for ph in crp.photos for m in ph.marks if m.point == "corner") >= 4
    assert {p.name for p in crp.points} >= names  # every marked point is in the points list
    # review: accept one photo's, delete the rest
    n1 = sum(m.detected for m in crp.photos[1].marks)
    assert n1 > 10
    assert bpy.ops.crp.detected_accept(photo="view1") == {'FINISHED'}
    assert not any(m.detected for m in crp.photos[1].marks) and len(crp.photos[1].marks) == n1 + 1
    assert bpy.ops.crp.detected_delete() == {'FINISHED'}
    assert all(not m.detected for ph in crp.photos for m in ph.marks)
    assert len(crp.photos[1].marks) == n1 + 1 and [m.point for m in crp.photos[0].marks] == ["7"]
    assert not bpy.ops.crp.detected_accept.poll()


def test_active_photo_only_uses_the_others_marks(scene, photos):
    import bpy
    crp = _scene(scene, photos)
    assert bpy.ops.crp.detect_targets('EXEC_DEFAULT', scope='ALL') == {'FINISHED'}
    bpy.ops.crp.detected_accept()
    crp.photos[2].marks.clear()
    crp.active_photo_index = 2
    before = [[(m.point, m.x_px) for m in ph.marks] for ph in crp.photos]
    assert bpy.ops.crp.detect_targets('EXEC_DEFAULT', scope='ACTIVE') == {'FINISHED'}
    after = [[(m.point, m.x_px) for m in ph.marks] for ph in crp.photos]
    assert [a for k, a in enumerate(after) if k != 2] == [b for k, b in enumerate(before) if k != 2]
    assert len(crp.photos[2].marks) >= len(TARGETS) - 2 and all(m.detected for m in crp.photos[2].marks)


def test_a_cancelled_detection_changes_nothing(scene, photos):
    from addon import targets
    crp = _scene(scene, photos)
    project, where = targets.project_for_detection(crp)
    job = targets._Job(project, where, range(len(crp.photos)), {"detect": {}, "reference": {}})
    job.queue.put((0, photos[0][0].astype(np.float32)))
    job.stop = True
    job.queue.put(None)
    job.run()
    assert job.result is None and job.error is None
    assert all(len(ph.marks) == 0 for ph in crp.photos)


def test_poll_needs_photos(scene):
    import bpy
    assert not bpy.ops.crp.detect_targets.poll()


def test_coded_sample_load_detect_solve(scene, repo):
    """The add-on's own demonstration: Load Coded Sample (no marks), Detect Targets, Solve."""
    import bpy
    from addon import operators
    assert bpy.ops.crp.load_coded_sample() == {'FINISHED'}
    crp = scene.crp
    assert len(crp.photos) == 12 and all(ph.image is not None for ph in crp.photos)
    assert sum(len(ph.marks) for ph in crp.photos) == 0
    assert bpy.ops.crp.detect_targets('EXEC_DEFAULT') == {'FINISHED'}
    assert sum(len(ph.marks) for ph in crp.photos) > 700
    result = operators.solve_scene(scene, backgrounds=False)
    assert np.all(result.photo_ok) and result.converged
    assert abs(result.camera_params[0, 0] - 16.4) < 0.005
