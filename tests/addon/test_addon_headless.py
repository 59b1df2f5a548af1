"""The add-on headless (bpy module): tables in, scene out; the scene lines up with the photos.

Runs on the synthetic network of tests/addon_support.py (two cameras with
distortion, one portrait) with its true orientation as the Result, and, when
the solver's approximation and adjustment exist, on a real solve of the
sample project (``sample/``) or of the synthetic one.
"""
from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys

import numpy as np
import pytest

bpy = pytest.importorskip("bpy", reason="needs the bpy module (pip install bpy) or Blender")

from addon_support import REPO, synthetic_project, truth_result, write_images  # noqa: E402

from bpy_extras.object_utils import world_to_camera_view  # noqa: E402
from mathutils import Vector  # noqa: E402

from addon import bridge, operators  # noqa: E402
from addon import scene as crp_scene  # noqa: E402
from solver.io import tables  # noqa: E402

SAMPLE = os.path.join(REPO, "sample")


pytestmark = pytest.mark.usefixtures("registered_addon")  # tests/conftest.py


@pytest.fixture(scope="module")
def project_dir(tmp_path_factory):
    """The synthetic project as tables with grey checker photos; and its truth."""
    d = str(tmp_path_factory.mktemp("synthetic"))
    P, truth = synthetic_project()
    tables.write_project(P, d)
    write_images(P, d)
    return d, truth


def load_with_truth(scene, project_dir, cache, backgrounds=False):
    """Import the tables and apply the true orientation as if solved."""
    d, truth = project_dir
    P0 = tables.read_project(d)
    operators.import_tables(scene.crp, d)
    P, index = bridge.project_from_scene(scene.crp)
    order = [P0.point_ids.index(p) for p in P.point_ids]
    r = truth_result(P, {**truth, "xyz": truth["xyz"][order]})
    operators.apply_and_build(scene, r, index, cache=cache, backgrounds=backgrounds)
    return r


def projection_errors(scene):
    """Per photo: |Blender projection - undistorted mark| (px) of every marked solved point,
    with the scene's resolution set to that photo's."""
    crp = scene.crp
    out = {}
    for ph in crp.photos:
        if ph.object is None:
            continue
        cam = crp.cameras[ph.camera]
        obj = crp_scene.look_through(scene, ph)
        assert (scene.render.resolution_x, scene.render.resolution_y) == (cam.width_px, cam.height_px)
        marks = [m for m in ph.marks if crp.points[m.point].solved]
        und = bridge.undistort_marks_px(cam, [(m.x_px, m.y_px) for m in marks])
        err = []
        for m, u in zip(marks, und):
            v = world_to_camera_view(scene, obj, Vector(crp.points[m.point].xyz))
            err.append(np.hypot(v.x * cam.width_px - u[0], (1 - v.y) * cam.height_px - u[1]))
        out[ph.name] = np.array(err)
    return out


def snapshot_marks(crp):
    return [(ph.name, m.point, round(m.x_px, 4), round(m.y_px, 4), round(m.sigma_px, 4), m.use)
            for ph in crp.photos for m in ph.marks]


# -- the scene from a known orientation ---------------------------------------------------------
def test_every_point_projects_onto_its_undistorted_mark(scene, project_dir, tmp_path):
    load_with_truth(scene, project_dir, str(tmp_path))
    crp = scene.crp
    assert crp.cameras["portrait"].height_px > crp.cameras["portrait"].width_px  # both sensor fits are used
    err = projection_errors(scene)
    assert len(err) == len(crp.photos) == 8
    worst = max(e.max() for e in err.values())
    assert sum(len(e) for e in err.values()) > 300
    # noise-free marks and the true orientation: only float32 storage separates them
    assert worst < 0.01, f"worst projection error {worst:.4f} px"
    # and the distortion is large enough that ignoring it would fail this test
    raw = max(np.hypot(*(np.array([(m.x_px, m.y_px) for m in ph.marks])
                         - bridge.undistort_marks_px(crp.cameras[ph.camera], [(m.x_px, m.y_px) for m in ph.marks])
                         ).T).max() for ph in crp.photos)
    assert raw > 1.0  # 100 times the tolerance


def test_scene_objects_and_collections(scene, project_dir, tmp_path):
    load_with_truth(scene, project_dir, str(tmp_path))
    crp = scene.crp
    root = bpy.data.collections["Photogrammetry"]
    assert root.name in scene.collection.children
    names = sorted(c.name for c in root.children)
    assert names == ["Cameras", "Points", "Precision"]
    cams = bpy.data.collections["Cameras"].objects
    assert sorted(o.name for o in cams) == sorted(crp_scene.camera_name(ph.name) for ph in crp.photos)
    pts = bpy.data.collections["Points"].objects
    assert len(pts) == len(crp.points)
    assert sorted(o.name for o in pts) == sorted(p.name for p in crp.points)  # no ".001" suffixes
    kinds = {crp.points[o["crp_point"]].kind: o.empty_display_type for o in pts}
    assert kinds["CONTROL"] != kinds["TIE"] != kinds["CHECK"] != kinds["CONTROL"]
    # lens and sensor from the camera
    ph = crp.photos[0]
    cam = crp.cameras[ph.camera]
    data = ph.object.data
    assert data.lens == pytest.approx(cam.solved_params[0], rel=1e-6)
    assert data.sensor_width == pytest.approx(cam.width_px * cam.pixel_mm, rel=1e-6)
    assert scene.render.pixel_aspect_x == scene.render.pixel_aspect_y == 1.0
    # empties are sized to the scene (about 1 % of its extent)
    size = pts[0].empty_display_size
    assert 0.001 * crp_scene.scene_extent(crp) < size < 0.05 * crp_scene.scene_extent(crp)


def test_background_is_the_undistorted_photo_made_once(scene, project_dir, tmp_path):
    load_with_truth(scene, project_dir, str(tmp_path), backgrounds=True)
    crp = scene.crp
    ph = crp.photos[0]
    cam = crp.cameras[ph.camera]
    bg = ph.object.data.background_images[0].image
    path = bpy.path.abspath(bg.filepath)
    assert os.path.dirname(path) == str(tmp_path)  # the cache folder, not the add-on folder
    assert not path.startswith(os.path.join(REPO, "addon"))
    # its pixels are the source resampled through the camera model
    w, h = cam.width_px, cam.height_px
    src = np.empty(w * h * 4, np.float32)
    ph.image.pixels.foreach_get(src)
    src = src.reshape(h, w, 4)[::-1]
    got = np.empty(w * h * 4, np.float32)
    bg.pixels.foreach_get(got)
    got = got.reshape(h, w, 4)[::-1]
    want = bridge.undistort_image(src, cam)
    inner = (slice(40, h - 40), slice(40, w - 40))
    assert np.mean(np.abs(got[inner][..., :3] - want[inner][..., :3])) < 2.0 / 255
    assert np.mean(np.abs(got[inner][..., :3] - src[inner][..., :3])) > 0.02  # it is not the photo itself
    # building again reuses the file
    mtime = os.path.getmtime(path)
    files = sorted(os.listdir(tmp_path))
    crp_scene.build_scene(scene, cache=str(tmp_path))
    assert sorted(os.listdir(tmp_path)) == files and os.path.getmtime(path) == mtime


_PROBE = """
import bpy
s = bpy.context.scene
s.render.engine = 'BLENDER_WORKBENCH'
s.render.resolution_x = s.render.resolution_y = 16
s.render.filepath = {path!r}
bpy.ops.render.render(write_still=True)
"""


@pytest.fixture(scope="module")
def can_render(tmp_path_factory):
    """Workbench needs a GPU context (EGL for the bpy module): probe it in a child
    process, since a missing libEGL aborts the process."""
    path = str(tmp_path_factory.mktemp("probe") / "probe.png")
    p = subprocess.run([sys.executable, "-c", _PROBE.format(path=path)], capture_output=True, text=True,
                       timeout=120)
    if p.returncode != 0 or not os.path.exists(path):
        why = [ln for ln in (p.stdout + p.stderr).splitlines() if "EGL" in ln or "GPU" in ln or "GL" in ln]
        pytest.skip("Workbench cannot render here (no GPU context): " + (why[-1] if why else f"exit {p.returncode}"))


def render_through(scene, ph, tmp_path, radius):
    """Workbench render (transparent film, 16x AA) through a photo's camera with a
    sphere of ``radius`` at every solved point; returns, for every mark standing
    alone in the photo, (distance of the sphere's centre of mass to the
    undistorted mark, to the projected point, the mark's residual), in photo px."""
    crp = scene.crp
    for o in [o for o in bpy.data.objects if o.get("crp_test_sphere")]:
        bpy.data.objects.remove(o)
    import bmesh
    mesh = bpy.data.meshes.new("test sphere")
    bm = bmesh.new()
    bmesh.ops.create_uvsphere(bm, u_segments=24, v_segments=12, radius=radius)
    bm.to_mesh(mesh)
    bm.free()
    for p in crp.points:
        if p.solved:
            o = bpy.data.objects.new("test sphere", mesh)
            o.location = p.xyz
            o["crp_test_sphere"] = True
            scene.collection.objects.link(o)
    cam = crp.cameras[ph.camera]
    obj = crp_scene.look_through(scene, ph)
    r = scene.render
    r.engine = 'BLENDER_WORKBENCH'
    r.film_transparent = True
    r.image_settings.file_format = 'PNG'
    r.image_settings.color_mode = 'RGBA'
    scene.display.render_aa = '16'
    r.filepath = str(tmp_path / f"render_{ph.name}.png")
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(r.filepath)
    w, h = img.size
    assert (w, h) == (cam.width_px, cam.height_px)
    a = np.empty(w * h * 4, np.float32)
    img.pixels.foreach_get(a)
    alpha = a.reshape(h, w, 4)[::-1, :, 3]
    marks = [m for m in ph.marks if crp.points[m.point].solved]
    und = bridge.undistort_marks_px(cam, [(m.x_px, m.y_px) for m in marks])
    proj = np.array([(v.x * w, (1 - v.y) * h) for v in
                     (world_to_camera_view(scene, obj, Vector(crp.points[m.point].xyz)) for m in marks)])
    # marks well inside and far from every other mark, so that their spheres stand alone
    gap = np.linalg.norm(und[:, None] - und[None, :], axis=2) + 1e9 * np.eye(len(und))
    alone = (gap.min(axis=1) > 12) & np.all((und > 10) & (und < (w - 10, h - 10)), axis=1)
    from scipy import ndimage
    lab, n = ndimage.label(alpha > 0.004)
    centres = np.array(ndimage.center_of_mass(alpha, lab, range(1, n + 1)))[:, ::-1] + 0.5  # (x, y)
    out = []
    for k in np.flatnonzero(alone):
        blob = lab[int(und[k, 1]), int(und[k, 0])]
        assert blob > 0, f"photo {ph.name}: no sphere at point {marks[k].point}"
        c = centres[blob - 1]
        out.append((np.hypot(*(c - und[k])), np.hypot(*(c - proj[k])), np.hypot(*marks[k].residual)))
    return np.array(out).reshape(-1, 3)


def test_workbench_render_puts_spheres_where_the_marks_are(scene, project_dir, tmp_path, can_render):
    load_with_truth(scene, project_dir, str(tmp_path))
    crp = scene.crp
    ext = crp_scene.scene_extent(crp)
    for ph in (crp.photos["1"], crp.photos["2"]):  # a landscape and a portrait photo
        e = render_through(scene, ph, tmp_path, 0.0025 * ext)
        assert len(e) >= 10
        assert e[:, 0].max() < 0.5, f"photo {ph.name}: sphere centres {e[:, 0].max():.2f} px from the marks"
        assert np.median(e[:, 0]) < 0.15


def test_save_reload_keeps_marks_and_result(scene, project_dir, tmp_path):
    load_with_truth(scene, project_dir, str(tmp_path), backgrounds=True)
    crp = scene.crp
    before = snapshot_marks(crp)
    solved = [tuple(round(v, 5) for v in p.xyz) for p in crp.points]
    sigma0, json_text = crp.result.sigma0, crp.result.json
    path = str(tmp_path / "saved.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert len(bpy.context.scene.crp.photos) == 0
    bpy.ops.wm.open_mainfile(filepath=path)
    crp = bpy.context.scene.crp
    assert snapshot_marks(crp) == before
    assert [tuple(round(v, 5) for v in p.xyz) for p in crp.points] == solved
    assert crp.result.sigma0 == sigma0 and crp.result.json == json_text
    assert all(ph.object is not None and ph.object.name == crp_scene.camera_name(ph.name) for ph in crp.photos)
    assert all(ph.image is not None for ph in crp.photos)
    # the reloaded scene still lines up
    assert max(e.max() for e in projection_errors(bpy.context.scene).values()) < 0.01


def test_solving_again_touches_only_our_collection(scene, project_dir, tmp_path):
    load_with_truth(scene, project_dir, str(tmp_path))
    crp = scene.crp
    user = bpy.data.objects.new("user empty", None)
    scene.collection.objects.link(user)
    user_cam = bpy.data.objects.new("Photo 1", bpy.data.cameras.new("user camera"))  # takes a photo's name
    scene.collection.objects.link(user_cam)
    user_name = user_cam.name
    ph = crp.photos["3"]
    ph.use = False  # a photo left out of the next solve
    P, index = bridge.project_from_scene(crp)
    d, truth = project_dir
    keep = [i for i, p in enumerate(tables.read_project(d).photos) if p.id != "3"]
    P0 = tables.read_project(d)
    order = [P0.point_ids.index(p) for p in P.point_ids]
    t = {**truth, "R": truth["R"][keep], "X0": truth["X0"][keep], "xyz": truth["xyz"][order]}
    operators.apply_and_build(scene, truth_result(P, t), index, cache=str(tmp_path))
    assert crp.photos["3"].object is None and "Photo 3" not in bpy.data.collections["Cameras"].objects
    assert bpy.data.objects["user empty"] == user and user.users_collection[0] == scene.collection
    assert user_cam.name == user_name and user_cam.data.name == "user camera"
    assert crp.photos["1"].object.name == "Photo 1"  # ours keeps its name, the user's object was renamed by Blender
    assert len(bpy.data.collections["Cameras"].objects) == 7
    # photos and points are both numbered here: every empty still bears its point's bare id
    assert sorted(o.name for o in bpy.data.collections["Points"].objects) == sorted(
        p.name for p in crp.points if p.solved)
    assert max(e.max() for e in projection_errors(scene).values()) < 0.01


def test_bad_input_names_the_photo_and_leaves_everything(scene, project_dir, tmp_path):
    load_with_truth(scene, project_dir, str(tmp_path))
    crp = scene.crp
    before = snapshot_marks(crp)
    objs = sorted(o.name for o in bpy.data.objects)
    m = crp.photos["2"].marks[0]
    m.x_px = 5000.0
    with pytest.raises(bridge.ProjectError, match=r"photo '2'.*outside"):
        bridge.project_from_scene(crp)
    m.x_px = before[[b[0] for b in before].index("2")][2]
    crp.photos["4"].camera = "nonexistent"
    with pytest.raises(RuntimeError, match="photo '4' names camera 'nonexistent'"):
        bpy.ops.crp.solve()
    assert sorted(o.name for o in bpy.data.objects) == objs
    crp.photos["4"].camera = "landscape"
    assert snapshot_marks(crp) == before


def test_failed_solve_leaves_the_scene_untouched(scene, project_dir, tmp_path, monkeypatch):
    load_with_truth(scene, project_dir, str(tmp_path))
    crp = scene.crp
    state = (snapshot_marks(crp), crp.result.json, sorted(o.name for o in bpy.data.objects),
             [tuple(o.matrix_world.translation) for o in bpy.data.objects])

    def diverging(project, settings=None, **kw):
        r = truth_result(project, {"R": np.full((project.n_photos, 3, 3), np.nan),
                                   "X0": np.full((project.n_photos, 3), np.nan),
                                   "xyz": np.zeros((project.n_points, 3)),
                                   "camera_params": np.array([c.params for c in project.cameras])})
        return r

    monkeypatch.setattr(bridge, "solve", diverging)
    with pytest.raises(RuntimeError, match="no photo could be oriented|diverged"):
        bpy.ops.crp.solve()
    assert state == (snapshot_marks(crp), crp.result.json, sorted(o.name for o in bpy.data.objects),
                     [tuple(o.matrix_world.translation) for o in bpy.data.objects])


def test_map_coordinates_keep_their_precision(scene, tmp_path):
    """Control in UTM-like coordinates: crp holds them relative to a whole-number offset."""
    P, truth = synthetic_project()
    shift = np.array([500000.0, 5000000.0, 300.0])
    P.control.xyz += shift
    P.checkpoints.xyz += shift
    d = str(tmp_path / "utm")
    tables.write_project(P, d)
    operators.import_tables(scene.crp, d)
    crp = scene.crp
    assert tuple(crp.offset)[:2] != (0, 0)
    Q, _ = bridge.project_from_scene(crp)
    # float32 alone would be off by up to 0.25 m at 5 000 000 m; with the offset, 0.1 mm at worst
    assert np.max(np.abs(Q.control.xyz - P.control.xyz)) < 1e-4
    assert np.max(np.abs(np.float32(P.control.xyz) - P.control.xyz)) > 0.01
    # a solve in map coordinates: the scene is built relative to the offset and lines up
    order = [P.point_ids.index(p) for p in Q.point_ids]
    t = {**truth, "X0": truth["X0"] + shift, "xyz": truth["xyz"][order] + shift}
    _, index = bridge.project_from_scene(crp)
    operators.apply_and_build(scene, truth_result(Q, t), index, backgrounds=False)
    assert max(e.max() for e in projection_errors(scene).values()) < 0.01
    assert np.max(np.abs(np.array(crp.photos[0].object.matrix_world.translation))) < 1000
    assert json.loads(crp.result.json)["points"][Q.point_ids[0]]["xyz"][1] > 4.9e6  # the report keeps them


# -- a real solve ---------------------------------------------------------------------------
def _sample_or_synthetic(project_dir):
    if os.path.exists(os.path.join(SAMPLE, "marks.csv")):
        return SAMPLE
    return project_dir[0]


@pytest.fixture(scope="module")
def solved_blend(project_dir, tmp_path_factory):
    """The sample solved by scripts/reconstruct.py with the bpy module: (blend path, stdout, project dir)."""
    d = _sample_or_synthetic(project_dir)
    out = tmp_path_factory.mktemp("reconstruct") / "out.blend"
    p = subprocess.run([sys.executable, os.path.join(REPO, "scripts", "reconstruct.py"), d, str(out)],
                       capture_output=True, text=True, timeout=300, cwd=REPO)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    return str(out), p.stdout, d


def test_reconstruct_script_writes_a_blend_that_lines_up(solved_blend):
    path, stdout, d = solved_blend
    assert "sigma0" in stdout
    bpy.ops.wm.open_mainfile(filepath=path)
    scene = bpy.context.scene
    crp = scene.crp
    P = tables.read_project(d)
    assert crp.result.valid and crp.result.converged and len(crp.photos) == P.n_photos
    assert len(bpy.data.collections["Cameras"].objects) == P.n_photos
    f = lambda v: round(float(np.float32(v)), 4)  # noqa: E731  (stored in single precision)
    assert sorted(snapshot_marks(crp)) == sorted(
        (P.photos[P.marks.photo[t]].id, P.point_ids[P.marks.point[t]], f(P.marks.xy_px[t, 0]),
         f(P.marks.xy_px[t, 1]), f(P.marks.sigma_px[t]), True) for t in range(len(P.marks)))
    # every camera has its (undistorted) background, saved beside the .blend
    for ph in crp.photos:
        bg = ph.object.data.background_images[0].image
        assert os.path.dirname(bpy.path.abspath(bg.filepath)) == \
            os.path.join(os.path.dirname(path), "crp_undistorted")
    err = projection_errors(scene)
    worst = max(e.max() for e in err.values())
    # marks carry noise: the projection is the undistorted mark minus its residual
    res = max(np.hypot(*m.residual) for ph in crp.photos for m in ph.marks if m.has_residual)
    assert worst < 0.3 + res, f"worst {worst:.3f} px (largest residual {res:.3f} px)"
    d_res = max(abs(e - np.hypot(*m.residual)) for ph in crp.photos
                for e, m in zip(err[ph.name], [m for m in ph.marks if crp.points[m.point].solved]))
    assert d_res < 0.3, f"|projection - mark| differs from the residual by {d_res:.3f} px"


def test_render_of_the_solved_sample_puts_spheres_on_the_marks(solved_blend, tmp_path, can_render):
    bpy.ops.wm.open_mainfile(filepath=solved_blend[0])
    scene = bpy.context.scene
    crp = scene.crp
    ph = max(crp.photos, key=lambda p: len(p.marks))
    e = render_through(scene, ph, tmp_path, 0.0025 * crp_scene.scene_extent(crp))
    assert len(e) >= 8
    # the sphere is where the solved point projects, and that is the mark within its residual
    assert e[:, 1].max() < 0.3, f"photo {ph.name}: sphere {e[:, 1].max():.2f} px from the projected point"
    assert np.max(e[:, 0] - e[:, 2]) < 0.3, f"photo {ph.name}: sphere {np.max(e[:, 0]):.2f} px from a mark"


def test_reconstruct_script_reports_bad_tables(tmp_path):
    (tmp_path / "cameras.csv").write_text("camera,width_px,height_px,pixel_mm,focal_mm\nA,100,100,0.01,-5\n")
    (tmp_path / "photos.csv").write_text("photo,camera\n1,A\n")
    (tmp_path / "marks.csv").write_text("photo,point,x_px,y_px\n")
    out = tmp_path / "out.blend"
    p = subprocess.run([sys.executable, os.path.join(REPO, "scripts", "reconstruct.py"), str(tmp_path), str(out)],
                       capture_output=True, text=True, timeout=120, cwd=REPO)
    assert p.returncode == 2 and "cameras.csv, line 2, column 5 (focal_mm)" in p.stderr
    assert not out.exists()


def test_precision_ellipsoids_follow_the_point_covariance(solved_blend):
    bpy.ops.wm.open_mainfile(filepath=solved_blend[0])
    scene = bpy.context.scene
    crp = scene.crp
    crp.settings.show_ellipsoids = True
    crp.settings.ellipsoid_scale = 100.0
    n = crp_scene.build_scene(scene, backgrounds=False)
    free = [p for p in crp.points if p.solved and p.has_cov and max(p.std) > 0]
    assert n["ellipsoids"] >= len(free) > 10
    objs = {o["crp_ellipsoid"]: o for o in bpy.data.collections["Precision"].objects}
    for p in free:
        A = np.array(objs[p.name].matrix_world)[:3, :3] / 100.0
        xx, yy, zz, xy, xz, yz = p.cov
        C = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
        assert np.allclose(A @ A.T, C, rtol=1e-3, atol=1e-6 * np.trace(C)), p.name
        assert np.allclose(np.sqrt(np.diag(C)), p.std, rtol=1e-3)
        assert np.allclose(objs[p.name].matrix_world.translation, p.xyz)
    assert all(o.hide_render for o in objs.values())
    # switched off again: the ellipsoids go, nothing else does
    crp.settings.show_ellipsoids = False
    before = sorted(o.name for o in bpy.data.objects if "crp_ellipsoid" not in o)
    crp_scene.build_scene(scene, backgrounds=False)
    assert len(bpy.data.collections["Precision"].objects) == 0
    assert sorted(o.name for o in bpy.data.objects) == before


def test_load_sample_and_export_tables_round_trip(scene, tmp_path):
    if not os.path.exists(os.path.join(SAMPLE, "marks.csv")):
        pytest.skip("no bundled sample")
    assert bpy.ops.crp.load_sample() == {'FINISHED'}
    crp = scene.crp
    P = tables.read_project(SAMPLE)
    assert len(crp.photos) == P.n_photos and all(ph.image is not None for ph in crp.photos)
    out = tmp_path / "exported"
    assert bpy.ops.crp.export_tables(directory=str(out)) == {'FINISHED'}
    Q = tables.read_project(str(out))
    assert [p.id for p in Q.photos] == [p.id for p in P.photos]
    assert len(Q.marks) == len(P.marks) and len(Q.control) == len(P.control)
    assert len(Q.scalebars) == len(P.scalebars) and len(Q.checkpoints) == len(P.checkpoints)
    # photo paths are relative to the exported folder and point at the same files
    for a, b in zip(Q.photos, P.photos):
        assert not os.path.isabs(a.path)
        assert os.path.samefile(os.path.join(str(out), a.path), os.path.join(SAMPLE, b.path))
    key = lambda M, R: sorted((R.photos[M.photo[t]].id, R.point_ids[M.point[t]]) for t in range(len(M)))  # noqa
    assert key(Q.marks, Q) == key(P.marks, P)
    ctl = lambda R: {R.point_ids[R.control.point[q]]: R.control.xyz[q] for q in range(len(R.control))}  # noqa
    cq, cp = ctl(Q), ctl(P)
    assert cq.keys() == cp.keys()
    assert all(np.allclose(cq[k], cp[k], atol=1e-6, equal_nan=True) for k in cp)
