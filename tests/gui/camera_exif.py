"""Issue 14, point 4: the camera starts right.  Six camcal JPEGs added with Add
Photos: EXIF's 7.3 mm and the Olympus C4040Z's 7.25 mm sensor from the table give
c and the pixel pitch (nobody types it); the camera is in Automatic mode, so with
six photos c x0 y0 k1 k2 are estimated (c within 0.015 mm of DBAT's); with c only
(the old default) the fit is far worse (sigma0) and the residuals' radial
pattern makes the panel say that the distortion is not corrected.

    ../shared/tools/blender-matrix/run.sh -p /work/wt-gui gui tests/gui/camera_exif.py /project/out/screens/camera.png 150
"""
import csv
import os
import sys

import bpy

sys.path.insert(0, os.path.join(os.environ.get("CRP_REPO", "/project"), "tests", "gui"))
import guikit as g  # noqa: E402

CAMCAL = "/shared/data/camcal"
FILES = [f"P82500{k}.JPG" for k in range(21, 27)]  # camcal photos 1..6


def steps():
    g.register_addon()
    from addon import panels
    area = g.area_of('VIEW_3D')
    yield from g.open_sidebar(area)
    with g.override(area):
        bpy.ops.crp.import_photos(directory=os.path.join(CAMCAL, "images") + "/", files=[{"name": f} for f in FILES])
    crp = bpy.context.scene.crp
    crp.live.enabled = False
    cam = crp.cameras[0]
    g.check("one_camera_from_exif", len(crp.cameras) == 1 and len(crp.photos) == 6, cam.name)
    g.check("c_from_exif", abs(cam.c - 7.3) < 1e-6 and abs(cam.exif_focal_mm - 7.3) < 1e-6, f"c {cam.c} mm")
    g.check("pixel_from_the_sensor_table", abs(cam.pixel_mm - 0.0031911033) / 0.0031911033 < 1e-3 and "C-4040" in
            cam.sensor, f"pixel {cam.pixel_mm * 1000:.4f} um ({cam.sensor}); camcal's cameras.csv 3.1911 um")
    with g.override(area):
        s = panels.next_step(bpy.context)
    g.check("no_sensor_question", s.operator != "crp.camera_set_sensor", s.title)
    # the marks a user would click (camcal's marks.csv) on the six photos
    names = {f"{k - 20}": f"P82500{k}" for k in range(21, 27)}
    with open(os.path.join(CAMCAL, "marks.csv"), newline="") as f:
        for row in csv.DictReader(f):
            ph = crp.photos.get(names.get(row["photo"], ""))
            if ph is not None:
                m = ph.marks.add()
                m.point, m.x_px, m.y_px, m.sigma_px = row["point"], float(row["x_px"]), float(row["y_px"]), 0.5
    panels.HIDDEN.update({"CRP_PT_photos", "CRP_PT_points"})
    yield from g.solve(area)
    r = crp.result
    est = cam.estimate()
    n_marks = sum(len(ph.marks) for ph in crp.photos)
    auto_flags, auto_s0 = len(r.flagged), r.sigma0
    g.check("automatic_estimates_c_x0_y0_k1_k2", est == ("c", "x0", "y0", "k1", "k2") and r.valid and r.converged
            and abs(cam.solved_params[0] - 7.457) < 0.015 and auto_flags < 0.05 * n_marks,
            f"estimated {est}: c {cam.solved_params[0]:.4f} mm (DBAT, 21 photos: 7.457 mm), sigma0 {r.sigma0:.3f}, "
            f"{auto_flags} of {n_marks} marks flagged")
    yield 1.5
    g.shot("sidebar_camera_from_exif.png", crop="560x880+1040+60")
    # only c estimated (the old default): many more flags, and the residuals show the distortion
    cam.auto_estimate = False
    for n in ("x0", "y0", "k1", "k2"):
        setattr(cam, "est_" + n, False)
    with g.override(area):
        bpy.ops.crp.solve('INVOKE_DEFAULT', from_scratch=True)
    from addon import operators
    yield from g.wait_for(lambda: not operators.solve_running(), 120)
    g.check("distortion_hint", "grow toward the corners" in crp.result.hint and "k1 and k2" in crp.result.hint,
            crp.result.hint)
    g.check("c_only_fits_far_worse", crp.result.sigma0 > 5 * auto_s0,
            f"c only: sigma0 {crp.result.sigma0:.3f}, {len(crp.result.flagged)} flagged; automatic: sigma0 "
            f"{auto_s0:.3f}, {auto_flags} flagged")
    with g.override(area):
        s = panels.next_step(bpy.context)
    g.check("the_guide_says_it", s.title == "Estimate the lens distortion", s.title)
    yield 1.5
    g.shot("sidebar_distortion_hint.png", crop="560x880+1040+60")
    yield 0.5


g.run(steps, "camera_exif", min_checks=8)
