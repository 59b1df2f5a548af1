"""Modelling over the photos (addon/modelling.py) headless on the bundled sample:
the points mesh in step with the empties through re-solves (the same object), a
face from four plate points and its plane fit against the truth, a photo
projected on it (UVs onto the undistorted photo), measurements whose standard
deviation agrees with the spread of 30 noise redraws of the marks, and the scene
axes from points."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy", reason="needs the bpy module (pip install bpy) or Blender")

from addon_support import REPO  # noqa: E402

from addon import bridge, modelling, operators  # noqa: E402
from solver import measure as solver_measure  # noqa: E402
from solver.adjustment.bundle import adjust  # noqa: E402
from solver.project import Marks  # noqa: E402
from measure_support import true_marks  # noqa: E402

SAMPLE = os.path.join(REPO, "sample")
PLATE = ("2", "3", "10", "9")  # four tie points of the plate (z = 0.0004 m in the truth)
NEAR = ("30", "31")  # neighbours on the top of box A
REDRAWS = 30
SEED = 7

pytestmark = pytest.mark.usefixtures("registered_addon")  # tests/conftest.py


@pytest.fixture
def solved(scene, tmp_path):
    operators.import_tables(scene.crp, SAMPLE)
    operators.solve_scene(scene, backgrounds=False, cache=str(tmp_path))
    return scene


def mesh_vs_empties(scene):
    """The largest distance of a vertex of the points mesh from its point's empty, and the extent."""
    obj = modelling.points_object(scene, create=False)
    ids = list(obj.data[modelling.IDS_KEY])
    attr = obj.data.attributes[modelling.ATTR_POINT].data
    worst, pts = 0.0, []
    for v in obj.data.vertices:
        k = attr[v.index].value
        if k < 0:
            continue
        pt = scene.crp.points[ids[k]]
        assert obj.vertex_groups.get(ids[k]) is not None
        assert obj.vertex_groups[ids[k]].weight(v.index) == 1.0
        e = np.array(pt.object.matrix_world.translation)
        w = np.array(obj.matrix_world @ v.co)
        worst = max(worst, float(np.linalg.norm(w - e)))
        pts.append(e)
    return worst, float(np.max(np.ptp(np.array(pts), axis=0))), len(pts)


def test_points_mesh_follows_every_solve_and_is_the_same_object(solved):
    scene = solved
    obj = modelling.points_object(scene, create=False)
    assert obj is not None and obj.name in scene.collection.children_recursive[0].objects or \
        any(obj.name in c.objects for c in scene.collection.children_recursive)
    worst, extent, n = mesh_vs_empties(scene)
    assert n == sum(p.solved for p in scene.crp.points) == 48
    assert worst <= 1e-9 * extent
    bpy.ops.crp.face_from_points(points=" ".join(PLATE))
    before = {p.name: tuple(p.xyz) for p in scene.crp.points}
    # change the marks (a shift of 0.3 px on photo IMG_02, one mark off) and solve again
    ph = scene.crp.photos["IMG_02"]
    for m in ph.marks:
        m.x_px += 0.3
    scene.crp.photos["IMG_05"].marks[0].use = False
    pointer = obj.as_pointer()
    operators.solve_scene(scene, backgrounds=False)
    obj2 = modelling.points_object(scene, create=False)
    assert obj2.as_pointer() == pointer and sum(o.get("crp_role") == "points_mesh" for o in bpy.data.objects) == 1
    moved = max(np.linalg.norm(np.subtract(before[p.name], p.xyz)) for p in scene.crp.points if p.solved)
    assert moved > 1e-6  # the solve did move the points ...
    worst, extent, _ = mesh_vs_empties(scene)
    assert worst <= 1e-9 * extent  # ... and the mesh with them
    assert len(obj2.data.polygons) == 1  # the face kept, on the moved vertices
    ids = list(obj2.data[modelling.IDS_KEY])
    attr = obj2.data.attributes[modelling.ATTR_POINT].data
    corners = {ids[attr[i].value] for i in obj2.data.polygons[0].vertices}
    assert corners == set(PLATE)


def test_face_from_plate_points_and_its_plane_fit_against_the_truth(solved, sample_truth):
    scene = solved
    assert bpy.ops.crp.face_from_points(points=" ".join(PLATE)) == {'FINISHED'}
    obj = modelling.points_object(scene, create=False)
    face = obj.data.polygons[0]
    assert face.normal.z > 0.99  # facing the cameras (up)
    assert bpy.ops.crp.fit_plane(points=" ".join(PLATE)) == {'FINISHED'}
    fit_obj = next(o for o in bpy.data.objects if o.get(modelling.FIT_KEY))
    assert fit_obj.name in modelling._model_collection(scene).objects
    X = np.array([scene.crp.points[p].xyz for p in PLATE], float)
    fit = bridge.fitting.fit_plane(X)
    assert fit_obj["crp_sigma"] == pytest.approx(fit.sigma) and fit_obj["crp_worst"] in PLATE
    assert "sigma" in scene.crp_model.last_fit and "worst point" in scene.crp_model.last_fit
    # against the truth: the plate is the plane z = 0.0004; the fit passes within the points'
    # precision of it at every corner, and the points are flat within their precision
    z_std = np.array([scene.crp.points[p].std[2] for p in PLATE])
    truth_z = np.array([sample_truth["points"][p]["xyz"][2] for p in PLATE])
    assert np.ptp(truth_z) == 0.0
    tru = np.array([sample_truth["points"][p]["xyz"] for p in PLATE])
    on_fit = tru - np.outer(fit.distance(tru), fit.normal)  # the truth corners moved onto the fitted plane
    assert np.max(np.abs(on_fit[:, 2] - truth_z)) < 3 * np.max(z_std) + 2e-5
    assert fit.sigma < 3 * np.sqrt(np.mean(z_std ** 2))
    assert np.degrees(np.arccos(fit.normal[2])) < 0.05


def test_projected_photo_uvs_land_on_the_undistorted_marks(solved):
    scene = solved
    crp = scene.crp
    bpy.ops.crp.face_from_points(points=" ".join(PLATE))
    photo = next(ph for ph in crp.photos if all(ph.find_mark(p) >= 0 for p in PLATE))
    assert bpy.ops.crp.project_photo(photo=photo.name, faces='ALL') == {'FINISHED'}
    obj = modelling.points_object(scene, create=False)
    me = obj.data
    cam = crp.cameras[photo.camera]
    uv = me.uv_layers[modelling.UV_A].data
    ids = list(me[modelling.IDS_KEY])
    attr = me.attributes[modelling.ATTR_POINT].data
    face = me.polygons[0]
    errs = []
    for li in face.loop_indices:
        pid = ids[attr[me.loops[li].vertex_index].value]
        m = photo.marks[photo.find_mark(pid)]
        und = bridge.undistort_marks_px(cam, [(m.x_px, m.y_px)])[0]
        u, v = uv[li].uv
        errs.append(np.hypot(u * cam.width_px - und[0], (1 - v) * cam.height_px - und[1]))
    assert max(errs) < 0.5, errs
    # the material shows the undistorted photo
    mat = me.materials[face.material_index]
    imgs = [n.image for n in mat.node_tree.nodes if n.type == 'TEX_IMAGE']
    assert imgs and imgs[0] is not None and imgs[0].get("crp_undistorted_of") == photo.name
    assert tuple(imgs[0].size) == (cam.width_px, cam.height_px)


def test_best_photo_per_face_and_seam_blend(solved):
    scene = solved
    for f in (("1", "2", "9", "8"), PLATE, ("3", "4", "11", "10")):
        bpy.ops.crp.face_from_points(points=" ".join(f))
    assert bpy.ops.crp.project_photo(photo="", faces='ALL', blend=True) == {'FINISHED'}
    me = modelling.points_object(scene, create=False).data
    a = [d.value for d in me.attributes[modelling.ATTR_PHOTO_A].data]
    assert all(k >= 0 for k in a)
    names = list(me[modelling.PHOTOS_KEY])
    blend = np.array([d.value for d in me.attributes[modelling.ATTR_BLEND].data])
    if len(set(a)) > 1:  # two photos meet: the seam vertices are blended half and half
        assert np.any(blend == modelling.SEAM_SHARE)
    for k in set(a):
        assert scene.crp.photos[names[k]].oriented


def test_measured_distance_std_agrees_with_30_noise_redraws(solved, sample_truth):
    """crp.measure on 30 scenes solved from redrawn marks (true projections plus
    N(0, sigma_px)): the spread of the distance about its true value agrees with the
    operator's standard deviation within 15 %; the points' own sigmas would not."""
    scene = solved
    crp = scene.crp
    project, index = bridge.project_from_scene(crp)
    ideal, txyz = true_marks(project, sample_truth)
    m = project.marks
    start = adjust(project.with_marks(Marks(m.photo, m.point, ideal, m.sigma_px)), bridge.solve(project),
                   blunders=False)
    g = np.random.default_rng(SEED)
    values, stds, naive = [], [], []
    for _ in range(REDRAWS):
        xy = ideal + g.normal(0.0, 1.0, ideal.shape) * m.sigma_px[:, None]
        for t, (pi, mi) in enumerate(index.marks):
            crp.photos[pi].marks[mi].x_px, crp.photos[pi].marks[mi].y_px = xy[t]
        P, idx = bridge.project_from_scene(crp)  # the marks as the scene holds them
        r = adjust(P, start, blunders=False)
        operators.apply_and_build(scene, r, idx, backgrounds=False)
        assert bpy.ops.crp.measure(kind='DISTANCE', points=" ".join(NEAR)) == {'FINISHED'}
        item = scene.crp_model.measurements[-1]
        live = solver_measure.Measurer.of_result(r).distance(*NEAR)
        assert item.std == pytest.approx(live.std, rel=1e-5)  # rebuilt from the scene = the live solve
        values.append(live.value)
        stds.append(live.std / r.sigma0)  # the a-priori scale: the noise is what sigma_px says
        naive.append(live.std_uncorrelated / r.sigma0)
    true = np.linalg.norm(txyz[project.point_index(NEAR[0])] - txyz[project.point_index(NEAR[1])])
    spread = np.sqrt(np.mean((np.array(values) - true) ** 2))
    assert spread == pytest.approx(np.mean(stds), rel=0.15)
    assert np.mean(naive) > 1.3 * np.mean(stds)


def test_measure_operator_kinds_clipboard_and_errors(solved):
    scene = solved
    assert bpy.ops.crp.measure(kind='ANGLE', points="2 9 10") == {'FINISHED'}
    assert bpy.ops.crp.measure(kind='PLANE_DISTANCE', points="34 2 3 10 9") == {'FINISHED'}
    items = scene.crp_model.measurements
    assert items[0].kind == "angle" and items[0].value == pytest.approx(90.0, abs=0.05)
    assert items[1].value == pytest.approx(0.12, abs=1e-3) and items[1].std > 0
    assert "±" in items[1].text
    with pytest.raises(RuntimeError, match="nope"):
        bpy.ops.crp.measure(kind='DISTANCE', points="2 nope")


def test_rectangle_from_three_corners_follows_a_re_solve(solved):
    scene = solved
    assert bpy.ops.crp.rectangle_from_points(points="30 31 33") == {'FINISHED'}

    def corners():
        me = modelling.points_object(scene, create=False).data
        f = me.polygons[-1]
        return np.array([me.vertices[i].co for i in f.vertices], float)

    R = corners()
    sides = np.roll(R, -1, axis=0) - R
    assert all(abs(sides[k] @ sides[(k + 1) % 4]) < 1e-6 * np.linalg.norm(sides[k]) ** 2 for k in range(4))
    scene.crp.photos["IMG_02"].marks[0].x_px += 0.5
    operators.solve_scene(scene, backgrounds=False)
    X = {p: np.array(scene.crp.points[p].xyz, float) for p in ("30", "31", "33")}
    want = bridge.fitting.rectangle_from_corners(X["30"], X["31"], X["33"])
    got = corners()
    assert min(np.max(np.abs(np.roll(got, k, axis=0) - want)) for k in range(4)) < 1e-6 or \
        min(np.max(np.abs(np.roll(got[::-1], k, axis=0) - want)) for k in range(4)) < 1e-6


def test_scene_axes_from_points(solved):
    scene = solved
    crp = scene.crp
    crp.settings.no_control = True
    crp.settings.undistort_backgrounds = False  # (the re-solve builds the whole scene)
    assert bpy.ops.crp.set_plane(points="1 7 23", solve=False) == {'FINISHED'}
    assert bpy.ops.crp.set_scale(points="1 7", distance=0.9) == {'FINISHED'}  # with the scale bar 13-16
    p = {k: np.array(crp.points[k].xyz, float) for k in ("1", "7", "23")}
    assert np.allclose(p["1"], 0, atol=1e-9)
    assert p["7"][0] == pytest.approx(0.9, rel=1e-4) and np.allclose(p["7"][1:], 0, atol=1e-9)
    assert abs(p["23"][2]) < 1e-9
    worst, extent, _ = mesh_vs_empties(scene)
    assert worst <= 1e-9 * extent
    crp.settings.no_control = False
    assert not bpy.ops.crp.set_origin.poll()  # the control fixes the frame


def test_a_build_failing_in_the_model_sync_leaves_the_mesh_as_it_was(solved, monkeypatch):
    """The points mesh is part of the all-or-nothing scene build: a failure after its
    vertices were moved puts them (and the face) back."""
    scene = solved
    bpy.ops.crp.face_from_points(points=" ".join(PLATE))
    obj = modelling.points_object(scene, create=False)
    before = [tuple(v.co) for v in obj.data.vertices], len(obj.data.polygons)
    for m in scene.crp.photos["IMG_02"].marks:
        m.x_px += 0.5
    real = modelling._write

    def fail_after_moving(*args, **kwargs):  # the moved vertices are in the mesh, then it fails
        real(*args, **kwargs)
        raise RuntimeError("Boom: injected failure in the model sync")
    monkeypatch.setattr(modelling, "_write", fail_after_moving)
    with pytest.raises(RuntimeError, match="Boom"):
        operators.solve_scene(scene, backgrounds=False)
    obj = modelling.points_object(scene, create=False)
    assert ([tuple(v.co) for v in obj.data.vertices], len(obj.data.polygons)) == before
    assert sum(o.get("crp_role") == "points_mesh" for o in bpy.data.objects) == 1
