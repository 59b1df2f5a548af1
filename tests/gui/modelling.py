"""The sample as a textured model in the real Blender GUI (docs/screenshots/model_*.png).

    ../shared/tools/blender-matrix/run.sh -p /work/wt-model gui tests/gui/modelling.py /project/out.png 90

Registers the add-on from /project, loads the bundled sample, solves it (the
points mesh appears), makes faces over the plate and the top of box A from the
points (crp.face_from_points, crp.rectangle_from_points), fits a plane through
plate points (crp.fit_plane), textures every face with its best photo and a
seam blend (crp.project_photo), measures (crp.measure), and takes screenshots:
the textured model in the Solid view and in Material Preview, and looking
through photo IMG_03 (the model over its photo).
"""
import os
import sys

import bpy

sys.path.insert(0, os.path.join(os.environ.get("CRP_REPO", "/project"), "tests", "gui"))
import look  # noqa: E402  (its helpers)
from look import REPO, log, main_area, override, shot, sidebar_tab  # noqa: E402

try:
    import scipy  # noqa: F401  (the solver needs it; the extension bundles it)
except ImportError:  # Debian's Blender in blender-matrix: the bpy venv's (same Python 3.13)
    import glob
    sys.path += glob.glob("/opt/bpy/lib/python3*/site-packages")
STATE = {}

#: faces of the plate (tie and control points) and the top of box A
PLATE_FACES = ("1 2 9 8", "2 3 10 9", "3 4 11 10", "8 9 14 13", "10 11 15 14", "13 14 18 17", "17 18 24 23",
               "18 19 26 24", "19 20 27 26", "20 21 28 27", "21 22 29 28", "4 5 6 7 12 11", "15 16 22 21 20 19")


def step_setup():
    import addon
    addon.register()
    from addon import operators
    scene = bpy.context.scene
    for name in ("Cube", "Light", "Camera"):
        obj = bpy.data.objects.get(name)
        if obj is not None:
            bpy.data.objects.remove(obj)
    operators.import_tables(scene.crp, os.path.join(REPO, "sample"))
    result = operators.solve_scene(scene)
    log("solve:", result.brief_report())
    for f in PLATE_FACES:
        log("face", f, bpy.ops.crp.face_from_points(points=f))
    log("rectangle", bpy.ops.crp.rectangle_from_points(points="30 31 33"))
    log("fit", bpy.ops.crp.fit_plane(points="2 3 10 9 14 18 24", create_object=False), scene.crp_model.last_fit)
    log("texture", bpy.ops.crp.project_photo(photo="", faces='ALL', blend=True))
    for kind, pts in (('DISTANCE', "30 31"), ('DISTANCE', "1 29"), ('ANGLE', "2 9 10"),
                      ('PLANE_DISTANCE', "34 2 3 10 9")):
        log("measure", bpy.ops.crp.measure(kind=kind, points=pts))
    for m in scene.crp_model.measurements:
        log("  ", m.text)
    scene.crp.frame.use = False
    area = main_area()
    STATE["area"] = area
    sp = area.spaces.active
    sp.shading.type = 'SOLID'  # first the Solid view's texture colour (each face's photo), then Material Preview
    sp.shading.color_type = 'TEXTURE'
    sp.shading.light = 'FLAT'
    sp.overlay.show_floor = False
    sp.overlay.show_axis_x = sp.overlay.show_axis_y = False
    for o in scene.objects:  # the empties' names clutter the model
        if o.get("crp_point") is not None:
            o.show_name = False
            o.hide_set(True)
    mesh = bpy.data.objects.get("Photogrammetry Points")
    r3d = sp.region_3d
    from mathutils import Euler, Vector
    r3d.view_perspective = 'PERSP'
    r3d.view_location = Vector((0.0, 0.0, 0.05))
    r3d.view_rotation = Euler((0.95, 0.0, 0.6)).to_quaternion()
    r3d.view_distance = 1.25
    sidebar_tab(area)
    if mesh is not None:
        bpy.context.view_layer.objects.active = mesh
    return 8.0


def step_solid_shot():
    shot("model_textured_solid.png", crop="1300x880+0+30")
    STATE["area"].spaces.active.shading.type = 'MATERIAL'  # the blend shows here (EEVEE compiles its shaders)
    return 150.0


def step_model_shot():
    shot("model_textured_material_preview.png", crop="1300x880+0+30")
    crp = bpy.context.scene.crp
    ph = crp.photos["IMG_03"]
    with override(STATE["area"]):
        bpy.ops.crp.look_through(photo=ph.name)
    return 20.0


def step_look_through_shot():
    shot("model_textured_look_through.png", crop="1300x880+0+30")
    return None


look.STEPS[:] = [step_setup, step_solid_shot, step_model_shot, step_look_through_shot]
# look.py's timer runs these steps (instead of its own) and quits Blender after the last
