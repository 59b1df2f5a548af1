"""The guided, live GUI of issue 14, headless (bpy module): live solving after
each mark, flagged marks left out and put back, the camera from EXIF and the
sensor table, the guided flow's steps, Follow naming, occluded predictions,
the scene framed and occluders hidden, background jobs.

What needs a window (clicks, the magnifier, the side-by-side view, Esc) is
driven in the real Blender by tests/gui/*.py.
"""
from __future__ import annotations

import os
import struct

import numpy as np
import pytest

bpy = pytest.importorskip("bpy", reason="needs the bpy module (pip install bpy) or Blender")

from addon_support import REPO  # noqa: E402

from addon import bridge, drawing, exif, framing, guide, jobs, live, operators, sensors, viewmath  # noqa: E402
from solver.io import tables  # noqa: E402
from solver import simulate  # noqa: E402

SAMPLE = os.path.join(REPO, "sample")
pytestmark = pytest.mark.usefixtures("registered_addon")  # tests/conftest.py


@pytest.fixture
def crp():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene.crp


def sample(crp):
    operators.import_tables(crp, SAMPLE)
    return tables.read_project(SAMPLE)


def marks_of(crp):
    return {(ph.name, m.point): (m.x_px, m.y_px) for ph in crp.photos for m in ph.marks}


# -- live solving -----------------------------------------------------------------------------------
def test_live_solve_after_a_mark_is_warm_and_predicts_it(crp):
    """A full solve, one mark removed and put back with crp.mark_add: the live solve
    starts warm from the last solution and the prediction of the removed point lands
    within 0.5 px of where its mark was (the sample's marks have 0.07 px noise)."""
    sample(crp)
    crp.live.enabled = True
    assert bpy.ops.crp.solve() == {'FINISHED'}
    ph = crp.photos["IMG_05"]
    m = ph.marks[3]
    name, xy = m.point, (m.x_px, m.y_px)
    ph.marks.remove(3)
    live.notify()
    live.run_sync(bpy.context.scene)
    assert crp.live.start == "warm" and crp.result.live
    geo = drawing.overlay_geometry(crp, ph, want_epipolar=False)
    assert name in geo["pred_names"]
    pred = geo["pred_xy"][geo["pred_names"].index(name)]
    assert np.hypot(*(pred - xy)) < 0.5
    assert bpy.ops.crp.mark_add(photo="IMG_05", point=name, x_px=xy[0], y_px=xy[1]) == {'FINISHED'}
    live.run_sync(bpy.context.scene)
    assert crp.live.start == "warm" and crp.live.last_ms < 2000
    k = ph.find_mark(name)
    assert ph.marks[k].has_residual and np.hypot(*ph.marks[k].residual) < 0.5
    assert "warm solve" in crp.live.state and crp.result.n_oriented == 12


def test_live_solve_waits_for_the_first_pair_and_says_why(crp):
    """Two photos sharing 6 points: no solve, and the state says how many are missing."""
    P, truth = simulate.hattori_convergent(sigma_px=0.2, rng=1)
    keep = np.isin(P.marks.photo, [0, 1]) & (P.marks.point < 6)
    bridge.scene_from_project(crp, P.with_marks(P.marks.subset(keep)))
    crp.live.enabled = True
    live.notify()
    live.run_sync(bpy.context.scene)
    assert not crp.result.valid
    assert "share 6 points; the first pair needs 8" in crp.live.state
    step = guide.next_step(_net(crp))
    assert "Mark 2 more" in step.title and "share 6 points" in step.why and "at least 8" in step.why


def _net(crp):
    from addon import panels
    return panels.network(bpy.context)


# -- flagged marks left out, put back ----------------------------------------------------------------------
def test_flagged_mark_is_left_out_then_put_back(crp):
    """A mark moved by 60 px: the full solve flags it, leaves it out (the solution is the
    clean one: sigma0 as without it) and explains w; Use Again puts it back in."""
    sample(crp)
    crp.live.enabled = False
    assert bpy.ops.crp.solve() == {'FINISHED'}
    clean = crp.result.sigma0
    ph = crp.photos["IMG_03"]
    m = ph.marks[5]
    m.x_px += 60.0
    assert bpy.ops.crp.solve() == {'FINISHED'}
    r = crp.result
    fl = [f for f in r.flagged if f.photo == "IMG_03" and f.point == m.point]
    assert fl and fl[0].excluded and m.excluded and m.w > 4.0
    assert "normalised residual w" in fl[0].reason and "left out" in fl[0].reason
    assert abs(fl[0].size - 60.0) < 2.0  # its residual against the clean solution: the 60 px it was moved
    assert r.sigma0 == pytest.approx(clean, rel=0.05)
    # put back: used and kept, flagged but not left out
    assert bpy.ops.crp.mark_use(photo="IMG_03", point=m.point, action='PUT_BACK') == {'FINISHED'}
    assert m.keep and not m.excluded
    assert bpy.ops.crp.solve() == {'FINISHED'}
    fl = [f for f in crp.result.flagged if f.photo == "IMG_03" and f.point == m.point]
    assert fl and not fl[0].excluded and "kept in" in fl[0].reason
    assert crp.result.sigma0 > 3 * clean  # the blunder is in the solution now
    # a mark left out by hand is not in the project
    assert bpy.ops.crp.mark_use(photo="IMG_03", point=m.point, action='DISABLE') == {'FINISHED'}
    P, index = bridge.project_from_scene(crp)
    assert ("IMG_03", m.point) not in {(P.photos[i].id, P.point_ids[j]) for i, j in zip(P.marks.photo,
                                                                                       P.marks.point)}


def test_live_solve_keeps_left_out_marks_out(crp):
    sample(crp)
    crp.live.enabled = True
    ph = crp.photos["IMG_03"]
    ph.marks[5].x_px += 60.0
    assert bpy.ops.crp.solve() == {'FINISHED'}
    n_flags = len(crp.result.flagged)
    sigma0 = crp.result.sigma0
    bpy.ops.crp.mark_delete(photo="IMG_07", point=crp.photos["IMG_07"].marks[0].point)
    live.run_sync(bpy.context.scene)
    assert crp.result.live and len(crp.result.flagged) == n_flags and ph.marks[5].excluded
    assert crp.result.sigma0 == pytest.approx(sigma0, rel=0.1)


# -- camera set-up ---------------------------------------------------------------------------------------
def exif_jpeg(path, make, model, focal):
    """A tiny JPEG whose EXIF names make, model and focal length (made with Blender's image API)."""
    img = bpy.data.images.new("e", 32, 24)
    img.filepath_raw = str(path)
    img.file_format = 'JPEG'
    img.save()
    bpy.data.images.remove(img)
    jpeg = open(path, "rb").read()
    entries = []
    data = b""
    base = 8 + 2 + 12 * 3 + 4

    def ascii_entry(tag, text):
        nonlocal data
        raw = text.encode() + b"\0"
        off = base + len(data)
        data += raw
        return struct.pack("<HHII", tag, 2, len(raw), off)
    entries.append(ascii_entry(0x010F, make))
    entries.append(ascii_entry(0x0110, model))
    off = base + len(data)
    data += struct.pack("<II", int(focal * 10), 10)
    entries.append(struct.pack("<HHII", 0x920A, 5, 1, off))
    tiff = b"II*\0" + struct.pack("<I", 8) + struct.pack("<H", 3) + b"".join(entries) + b"\0\0\0\0" + data
    seg = b"Exif\0\0" + tiff
    app1 = b"\xff\xe1" + struct.pack(">H", len(seg) + 2) + seg
    open(path, "wb").write(jpeg[:2] + app1 + jpeg[2:])


def test_camera_from_exif_body_table(crp, tmp_path):
    """camcal's Olympus C4040Z: 7.3 mm from EXIF, the 7.25 mm wide sensor from the table (no
    pixel size typed); the real camcal JPEG gives the pixel pitch of camcal's cameras.csv."""
    p = tmp_path / "oly.jpg"
    exif_jpeg(p, "OLYMPUS OPTICAL CO.,LTD", "C4040Z", 7.3)
    g = exif.first_camera(exif.read_exif(str(p)), 2272, 1704)
    assert g["source"] == "camera table" and g["c"] == pytest.approx(7.3)
    assert g["pixel_mm"] == pytest.approx(0.0031911033, rel=1e-3)  # camcal/cameras.csv
    assert "C-4040" in g["sensor"]
    added, cams, _ = operators.add_photos(crp, [str(p)])
    cam = crp.cameras[cams[0]]
    assert cam.auto_estimate and cam.sensor and cam.exif_focal_mm == pytest.approx(7.3)
    # an unknown body: a guess, and the guide asks for the sensor
    q = tmp_path / "unknown.jpg"
    exif_jpeg(q, "Nobody", "X-1", 12.0)
    assert exif.first_camera(exif.read_exif(str(q)), 32, 24)["source"] == "guess"


def test_sensor_table_and_blender_presets(tmp_path):
    assert sensors.match_body("NIKON CORPORATION", "NIKON D7500")[1:] == (23.5, 15.6)
    assert sensors.match_body("NIKON CORPORATION", "NIKON D750")[1:] == (35.9, 23.9)
    assert sensors.match_body("Canon", "Canon EOS 80D")[1:] == (22.3, 14.9)
    assert sensors.match_body("DJI", "FC6310")[1:] == (13.2, 8.8)
    assert sensors.match_body("Apple", "iPhone 12") is None
    assert sensors.pixel_mm(36.0, 24.0, 6000, 4000) == pytest.approx(0.006)
    assert sensors.pixel_mm(36.0, 24.0, 4000, 6000) == pytest.approx(0.006)  # a portrait photo
    (tmp_path / "My_Cam.py").write_text("import bpy\nbpy.context.camera.sensor_width = 12.8\n"
                                        "bpy.context.camera.sensor_height = 9.6\n")
    names = sensors.all_sensors([str(tmp_path)])
    assert ("My Cam (12.8 x 9.6 mm)", 12.8, 9.6) in names
    assert any(n.startswith("Full frame") for n, _w, _h in names)


def test_pick_sensor_sets_pixel_size(crp):
    bpy.ops.crp.camera_add()
    cam = crp.cameras[0]
    assert cam.pixel_mm == pytest.approx(36.0 / cam.width_px)  # a guess: a 36 mm wide sensor
    step = guide.next_step(_net_with_photo(crp))
    assert step.operator == "crp.camera_set_sensor" and "Pick the sensor" in step.title
    from addon import workflow
    workflow._sensor_items(None, bpy.context)
    k = next(i for i, (n, w, h) in enumerate(workflow._sensor_items.cache["sizes"]) if n.startswith("Full frame"))
    assert bpy.ops.crp.camera_set_sensor(camera=cam.name, sensor=str(k)) == {'FINISHED'}
    assert cam.pixel_mm == pytest.approx(36.0 / cam.width_px) and cam.sensor.startswith("Full frame")
    assert guide.next_step(_net_with_photo(crp)).operator != "crp.camera_set_sensor"


def _net_with_photo(crp):
    if not len(crp.photos):
        ph = crp.photos.add()
        ph.name, ph.camera = "p1", crp.cameras[0].name
    return _net(crp)


def test_automatic_parameters_follow_the_network(crp):
    cam = crp.cameras.add()
    cam.name, cam.auto_estimate = "c", True
    for i in range(3):
        ph = crp.photos.add()
        ph.name, ph.camera = f"p{i}", "c"
        for j in range(8 if i < 2 else 4):
            m = ph.marks.add()
            m.point = str(j)
    assert live.sync_auto_estimates(crp)["c"] == ()  # the third photo has 4 marks: two photos carry nothing
    for j in range(4, 8):
        crp.photos["p2"].marks.add().point = str(j)
    assert live.sync_auto_estimates(crp)["c"] == ("c", "x0", "y0", "k1", "k2")
    assert cam.est_k2 and not cam.est_k3


def test_distortion_hint_on_uncorrected_radial_residuals():
    g = np.random.default_rng(0)
    xy = np.column_stack([g.uniform(0, 4000, 300), g.uniform(0, 3000, 300)])
    d = (xy - [2000, 1500]) / 2500.0
    r = np.hypot(d[:, 0], d[:, 1])
    clean = g.normal(0, 0.2, (300, 2))
    radial = clean + d * (3.0 * r ** 2)[:, None]  # ~3 px at the corners
    hint = guide.distortion_hint(xy, radial, (4000, 3000), "cam")
    assert "grow toward the corners" in hint and "k1 and k2" in hint
    assert guide.distortion_hint(xy, clean, (4000, 3000), "cam") == ""
    assert guide.distortion_hint(xy, radial, (4000, 3000), "cam", estimated=("c", "k1")) == ""


# -- the guided flow ----------------------------------------------------------------------------------------
def test_guide_steps_in_order():
    n = guide.Network()
    assert guide.next_step(n).operator == "crp.import_photos"
    n.photos = ["A", "B", "C"]
    assert guide.next_step(n).title == "Mark points on photo A"
    n.marks = {"A": [str(k) for k in range(10)]}
    s = guide.next_step(n)
    assert s.title == "Mark the same points on photo B" and "0, 1, 2, 3 ..." in s.why
    n.marks["B"] = ["0", "1", "2", "3", "4"]
    s = guide.next_step(n)
    assert s.title == "Mark 3 more of photo A's points on photo B" and "share 5 points" in s.why
    assert "5, 6, 7, 8 ..." in s.why
    n.marks["B"] = [str(k) for k in range(10)]
    n.oriented, n.solved = {"A", "B"}, {str(k) for k in range(10)}
    n.marks["C"] = ["0", "1"]
    s = guide.next_step(n)
    assert s.title == "Mark 3 more solved points on photo C" and "has 2 marks" in s.why and "needs 5" in s.why
    n.oriented.add("C")
    n.result, n.sigma0, n.rms_px = "live", 1.1, 0.3
    assert "Solve" in guide.next_step(n).title
    n.result, n.excluded = "full", 2
    assert guide.next_step(n).title == "Review the 2 flagged marks"  # plural; one: "mark"
    n.excluded = 0
    assert guide.next_step(n).kind == "done"


def test_follow_name_takes_the_previous_photos_order():
    prev = ["1", "2", "3", "4", "5"]
    assert guide.follow_name(prev, [], "") == "1"
    assert guide.follow_name(prev, ["1", "2"], "2") == "3"
    assert guide.follow_name(prev, ["1", "2", "4"], "2") == "3"
    assert guide.follow_name(prev, ["1", "3"], "3") == "4"  # a point skipped (not visible): on after it
    assert guide.follow_name(prev, ["3", "4", "5"], "5") == "1"  # wraps to the ones left out
    assert guide.follow_name(prev, prev, "5") == ""


def test_click_names_follow_the_previous_photo(crp):
    """Marks on p2 made with crp.mark_add without names take p1's points in order."""
    c = crp.cameras.add()
    c.name, c.width_px, c.height_px = "cam", 400, 300
    for n in ("p1", "p2"):
        ph = crp.photos.add()
        ph.name, ph.camera = n, "cam"
    for k in range(4):
        bpy.ops.crp.mark_add(photo="p1", x_px=10.0 + k, y_px=10.0)
    assert [m.point for m in crp.photos["p1"].marks] == ["1", "2", "3", "4"]
    for k in range(3):
        bpy.ops.crp.mark_add(photo="p2", x_px=20.0 + k, y_px=20.0)
    assert [m.point for m in crp.photos["p2"].marks] == ["1", "2", "3"]
    # a point picked in the list wins
    crp.active_point_index = crp.points.find("1")
    crp.live.auto_point = ""
    crp.photos["p2"].marks.remove(0)
    bpy.ops.crp.mark_add(photo="p2", x_px=30.0, y_px=30.0)
    assert crp.photos["p2"].marks[-1].point == "1"


# -- predictions ---------------------------------------------------------------------------------------------
def _boxes():
    """The sample's boxes (scripts/make_sample.py) as (lo, hi)."""
    return (((-0.25, -0.04, 0.0), (-0.06, 0.16, 0.12)), ((0.03, -0.19, 0.0), (0.27, 0.01, 0.08)),
            ((0.03, -0.19, 0.08), (0.14, 0.01, 0.18)))


def _behind_box(C, X, tolerance=0.02):
    """The segment C -> X enters a box (slab test) before the last ``tolerance`` of its length
    (the rule of drawing._behind_meshes)."""
    d = X - C
    for lo, hi in _boxes():
        lo, hi = np.array(lo), np.array(hi)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - C) / d, (hi - C) / d
        tmin = np.nanmax(np.minimum(t1, t2))
        tmax = np.nanmin(np.maximum(t1, t2))
        if tmax >= max(tmin, 0) and 0 <= tmin < 1 - tolerance:
            return True
    return False


def test_predictions_hidden_by_the_users_mesh(crp):
    """The sample with its boxes modelled by the user (meshes): every prediction whose ray
    passes through a box is hidden, none of the others is hidden by the meshes."""
    sample(crp)
    crp.live.enabled = False
    assert bpy.ops.crp.solve() == {'FINISHED'}
    for lo, hi in _boxes():
        lo, hi = np.array(lo), np.array(hi)
        bpy.ops.mesh.primitive_cube_add(location=tuple((lo + hi) / 2), scale=tuple((hi - lo) / 2))
    crp.settings.hide_occluded = True
    n_behind = n_hidden_ok = wrong = 0
    for ph in crp.photos:
        drawing._occ_cache.clear()
        C = np.array(ph.center)
        meshes = drawing._user_meshes()
        names = [p.name for p in crp.points if p.solved and ph.find_mark(p.name) < 0]
        xyz = np.array([tuple(crp.points[n].xyz) for n in names]).reshape(-1, 3)
        by_mesh = drawing._behind_meshes(meshes, C, xyz)
        for n, X, hid in zip(names, xyz, by_mesh):
            truth = _behind_box(C, X)
            n_behind += truth
            n_hidden_ok += truth and hid
            wrong += hid and not truth
    assert n_behind > 20 and n_hidden_ok == n_behind and wrong == 0


def test_points_behind_marked_ones_are_not_predicted():
    """A wall of marked points at 5 m in front of a point at 8 m: hidden; a random cloud of
    points at mixed depths hides nothing (the rule is conservative)."""
    g = np.random.default_rng(1)
    wall = np.column_stack([g.uniform(0, 1000, 60), g.uniform(0, 1000, 60)])
    hidden = viewmath.occluded_by_marked([[500, 500], [50, 500]], [8.0, 5.02], wall, np.full(60, 5.0), 1414.0)
    assert list(hidden) == [True, False]
    cloud_xy = g.uniform(0, 1000, (200, 2))
    cloud_d = g.uniform(4.0, 4.6, 200)
    assert not viewmath.occluded_by_marked(cloud_xy[:50], cloud_d[:50], cloud_xy[50:], cloud_d[50:], 1414).any()
    # a point seen only from the other side of the object
    assert viewmath.facing_away([0, 0, 5], [[0, 0, 0]], [np.array([[0, 0, -5.0], [1, 0, -5]])])[0]
    assert not viewmath.facing_away([0, 0, 5], [[0, 0, 0]], [np.array([[3, 0, 4.0]])])[0]


def test_automatic_residual_scale_shows_small_residuals():
    v = np.array([[0.03, 0.04], [0.01, 0.0], [0.0, 0.05]])  # 0.05 px at most
    scale = viewmath.auto_residual_scale(v, px_per_screen_px=2.0)  # a fitted 2:1 view
    longest = np.max(np.hypot(*v.T)) * scale / 2.0  # screen pixels
    assert 50 <= longest <= 70
    assert viewmath.auto_residual_scale(np.zeros((0, 2)), 1.0) == 1.0


def test_magnifier_stays_inside_the_region():
    assert viewmath.magnifier_box((100, 100), (800, 600), 200, 40) == (140, 140)
    x, y = viewmath.magnifier_box((790, 590), (800, 600), 200, 40)
    assert x + 200 <= 800 and y + 200 <= 600 and x < 790 and y < 590
    u0, v0, u1, v1 = viewmath.magnifier_uv((0.5, 0.5), 200, 5.0, (1000, 1000))
    assert (u1 - u0) * 1000 * 5.0 == pytest.approx(200)


# -- the scene ---------------------------------------------------------------------------------------------
def test_default_cube_is_hidden_not_deleted(crp):
    """The factory cube (2 m at the origin) encloses the sample's target field and hides
    its points from the photos: after the solve it is hidden (not deleted), listed, and
    shown again on request."""
    bpy.ops.mesh.primitive_cube_add(size=2.0)
    cube = bpy.context.active_object
    sample(crp)
    crp.live.enabled = False
    assert bpy.ops.crp.solve() == {'FINISHED'}
    assert cube.name in bpy.data.objects and cube.hide_get()
    assert [t.name for t in crp.live.hidden_objects] == [cube.name]
    assert bpy.ops.crp.show_hidden_objects() == {'FINISHED'}
    assert not cube.hide_get() and not len(crp.live.hidden_objects)


def test_an_object_beside_the_result_stays(crp):
    bpy.ops.mesh.primitive_cube_add(size=0.1, location=(5.0, 5.0, 0.0))
    far = bpy.context.active_object
    sample(crp)
    crp.live.enabled = False
    assert bpy.ops.crp.solve() == {'FINISHED'}
    assert not far.hide_get()


def test_jobs_run_in_order_and_report_errors():
    seen = []

    def work(data, progress, stop):
        progress("half", 0.5)
        return data * 2

    def boom(data, progress, stop):
        raise ValueError("bad pixels")
    t1 = jobs.Task("one", work=work, prepare=lambda: 2, finish=seen.append)
    t2 = jobs.Task("two", work=boom, prepare=lambda: 1, finish=seen.append)
    t3 = jobs.Task("three", work=work, prepare=lambda: 5, finish=seen.append)
    ended = []
    job = jobs.start(jobs.Job("test", [t1, t2, t3], on_end=ended.append))
    assert seen == [4, 10] and ended == [job] and job.errors == ["two: bad pixels"] and not jobs.busy()
    # cancelled: no task finishes
    seen.clear()
    job = jobs.Job("cancelled", [t1, t3])
    job.cancelled = True
    jobs.start(job)
    assert seen == []


def test_solve_reports_the_time_waited(crp):
    sample(crp)
    crp.live.enabled = False
    assert bpy.ops.crp.solve() == {'FINISHED'}
    r = crp.result
    assert 0 < r.time_s <= r.wait_s and r.build_s >= 0 and not r.live


def test_the_solver_process_gives_the_same_result_and_stops(tmp_path):
    """addon/worker.py: solver.live.solve in its own process returns the in-process
    result (the same sigma0 and points, pickled in double precision), reports
    progress, and a stop request ends it with a cancelled solve."""
    from addon import worker
    P, _truth = simulate.ring_network(10, 30, sigma_px=0.3, rng=2, estimate=("c", "x0", "y0", "k1"))
    here = bridge.live.solve(P)
    stages = []
    there = worker.call(bridge.solver_package(), "solve", progress=lambda s, f: stages.append(s), project=P)
    assert type(there).__name__ == "Result" and there.sigma0 == pytest.approx(here.sigma0, rel=1e-9)
    assert np.array_equal(there.xyz, here.xyz) and "adjustment" in stages
    stopped = worker.call(bridge.solver_package(), "solve", should_stop=lambda: True, project=P)
    assert "cancelled" in stopped.message or not stopped.converged
    worker.stop()


def test_mark_the_predicted_points_refined_on_the_targets(crp):
    """The sample solved, IMG_05's marks of six points removed: Mark the Predicted Points
    puts them back, refined on the photo's targets, within 0.3 px of the measured marks."""
    sample(crp)
    crp.live.enabled = False
    assert bpy.ops.crp.solve() == {'FINISHED'}
    ph = crp.photos["IMG_05"]
    ph.image = bpy.data.images.load(os.path.join(SAMPLE, "photos", "IMG_05.jpg"), check_existing=True)
    gone = {}
    for k in (0, 2, 4, 6, 8, 10):
        m = ph.marks[k]
        gone[m.point] = (m.x_px, m.y_px)
    for name in gone:
        ph.marks.remove(ph.find_mark(name))
    assert bpy.ops.crp.accept_predictions(photo="IMG_05", kind='BRIGHT', radius=10.0) == {'FINISHED'}
    back = {m.point: (m.x_px, m.y_px) for m in ph.marks if m.point in gone}
    assert set(back) == set(gone)
    assert max(np.hypot(back[n][0] - gone[n][0], back[n][1] - gone[n][1]) for n in gone) < 0.3
