"""Real Blender GUI: File > Import shows the interchange entries; a DBAT script
imports through the operator; the report exports.

    ../shared/tools/blender-matrix/run.sh gui tests/gui/interchange_menu.py /project/out/interchange.png 30
"""
import glob
import os
import sys
import traceback

import bpy

REPO = os.environ.get("CRP_REPO", "/project")
sys.path.insert(0, REPO)
try:
    import numpy  # noqa: F401
except ImportError:
    sys.path += glob.glob("/opt/bpy/lib/python3*/site-packages")
OUT = os.path.join(REPO, "out")
os.makedirs(OUT, exist_ok=True)


def log(*a):
    print("[interchange]", *a, flush=True)


def step1():
    try:
        import addon
        addon.register()
        xml = "/shared/data/camcal/dbat/camcaldemo.xml"
        log("import_dbat", bpy.ops.crp.import_dbat(filepath=xml))
        crp = bpy.context.scene.crp
        log("photos", len(crp.photos), "marks", sum(len(p.marks) for p in crp.photos))
        win = bpy.context.window_manager.windows[0]
        area = next(a for a in win.screen.areas if a.type == 'VIEW_3D')
        region = next(r for r in area.regions if r.type == 'WINDOW')
        with bpy.context.temp_override(window=win, area=area, region=region):
            bpy.ops.wm.call_menu(name="TOPBAR_MT_file_import")
    except Exception:
        traceback.print_exc()
    return None


bpy.app.timers.register(step1, first_interval=10.0)
