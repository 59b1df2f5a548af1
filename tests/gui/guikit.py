"""Shared helpers of the GUI scripts (run inside a real Blender by blender-matrix).

    ../shared/tools/blender-matrix/run.sh -p /work/wt-gui gui tests/gui/SCRIPT.py /project/out.png 60

A script defines ``steps()``, a generator that yields the seconds to wait
before its next step (Blender keeps drawing and handling events meanwhile),
and ends with ``guikit.run(steps, "name")``.  Checks go to
``out/screens/<name>.json`` ("ok": true when every check passed); screenshots
of the X screen (``shot``) to out/screens/ and, reduced, to docs/screenshots/.
Real input goes through xdotool: ``click(x, y)`` and ``key("F2")`` in X screen
coordinates (``screen_xy`` converts a region's coordinates).
"""
from __future__ import annotations

import glob
import json
import os
import subprocess
import sys
import time
import traceback

import bpy

REPO = os.environ.get("CRP_REPO", "/project")
OUT = os.environ.get("CRP_SCREENS", os.path.join(REPO, "out", "screens"))
DOCS = os.path.join(REPO, "docs", "screenshots")
for p in (REPO, os.path.join(REPO, "tests"), os.path.join(REPO, "tests", "gui")):
    if p not in sys.path:
        sys.path.insert(0, p)
try:
    import numpy  # noqa: F401  (official Blender builds bundle numpy; the extension bundles scipy)
    import scipy  # noqa: F401
except ImportError:  # Debian's Blender in blender-matrix: borrow the bpy venv's packages (same Python)
    sys.path += glob.glob("/opt/bpy/lib/python3*/site-packages")
os.makedirs(OUT, exist_ok=True)

REPORT = {"blender": bpy.app.version_string, "checks": {}, "log": [], "actions": []}
_NAME = {"name": "gui"}


def log(*a):
    REPORT["log"].append(" ".join(str(x) for x in a))
    print(f"[{_NAME['name']}]", *a, flush=True)


def check(name, ok, detail=""):
    REPORT["checks"][name] = {"ok": bool(ok), "detail": str(detail)}
    log("CHECK", name, "ok" if ok else "FAILED", detail)
    return bool(ok)


# -- windows, areas, regions ---------------------------------------------------------------
def window():
    return bpy.context.window_manager.windows[0]


def areas(kind=None):
    return [a for a in window().screen.areas if kind is None or a.type == kind]


def area_of(kind):
    found = areas(kind)
    return max(found, key=lambda a: a.width * a.height) if found else None


def main_area():
    return max(areas(), key=lambda a: a.width * a.height)


def region_of(area, kind='WINDOW'):
    return next(r for r in area.regions if r.type == kind)


def override(area=None, region=None):
    area = area or main_area()
    return bpy.context.temp_override(window=window(), area=area, region=region or region_of(area))


def screen_xy(region, rx, ry):
    """Region coordinates (origin bottom-left, y up) -> X screen coordinates (y down): the
    pixel row r from the bottom is row height - 1 - r from the top."""
    return int(round(region.x + rx)), int(round(window().height - 1 - (region.y + ry)))


def region_centre(region):
    return screen_xy(region, region.width / 2, region.height / 2)


# -- real input --------------------------------------------------------------------------------
def xdo(*args):
    subprocess.run(["xdotool", *[str(a) for a in args]], check=False)


def move(x, y):
    xdo("mousemove", x, y)


def click(x, y, button=1, what="click", count=True, modifiers=()):
    """A real click at X screen coordinates (counted as one user action)."""
    xdo("mousemove", x, y)
    time.sleep(0.05)
    for m in modifiers:
        xdo("keydown", m)
    xdo("click", button)
    for m in reversed(modifiers):
        xdo("keyup", m)
    if count:
        REPORT["actions"].append(("click", what))


def key(name, what="key", count=True):
    xdo("key", name)
    if count:
        REPORT["actions"].append(("key", what or name))


def type_text(text, what="type"):
    """Typing a name or a path: counted as one action (one field filled)."""
    xdo("type", "--delay", "20", text)
    REPORT["actions"].append(("type", what))


def shot(name, crop=None, docs=True):
    """A screenshot of the X screen (bpy's screenshot reads black under Xvfb); a
    reduced copy (cropped ``WxH+X+Y``, 128 colours) goes to docs/screenshots."""
    path = os.path.join(OUT, name)
    subprocess.run(["import", "-window", "root", path], check=False)
    log("screenshot", path)
    if docs:
        os.makedirs(DOCS, exist_ok=True)
        args = ["convert", path] + (["-crop", crop, "+repage"] if crop else []) + [
            "-colors", "128", "-define", "png:compression-level=9", "PNG8:" + os.path.join(DOCS, name)]
        subprocess.run(args, check=False)
    return path


def sidebar(area, show=True, tab="Photogrammetry"):
    """Open an editor's sidebar on the add-on's tab."""
    area.spaces.active.show_region_ui = show
    area.tag_redraw()
    if tab:
        try:
            region_of(area, 'UI').active_panel_category = tab
        except (TypeError, AttributeError, StopIteration) as e:  # before its first draw
            log("tab:", e)


def register_addon():
    import addon
    addon.register()
    return addon


def wait_for(cond, timeout=30.0, step=0.1, on_step=None):
    """In a steps() generator: ``yield from wait_for(lambda: ...)``; returns True when met.
    ``on_step(seconds)`` gets the real length of every step (a freeze of Blender's
    thread delays the next one by its length)."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        if cond():
            return True
        t = time.perf_counter()
        yield step
        if on_step is not None:
            on_step(time.perf_counter() - t)
    return bool(cond())


# -- the runner ------------------------------------------------------------------------------------
def run(steps, name, min_checks=1, first=10.0):
    """Drive ``steps()`` from a persistent timer (it survives loading a .blend); at
    the end write the report and quit Blender."""
    _NAME["name"] = name
    state = {"gen": None}

    def finish():
        REPORT["ok"] = all(c["ok"] for c in REPORT["checks"].values()) and len(REPORT["checks"]) >= min_checks
        REPORT["n_actions"] = len(REPORT["actions"])
        with open(os.path.join(OUT, name + ".json"), "w") as f:
            json.dump(REPORT, f, indent=1)
        log("done", REPORT["ok"], f"{sum(c['ok'] for c in REPORT['checks'].values())}/{len(REPORT['checks'])}"
            " checks passed")
        bpy.ops.wm.quit_blender()

    def tick():
        try:
            if state["gen"] is None:
                state["gen"] = steps()
            return float(next(state["gen"]))
        except StopIteration:
            pass
        except Exception:  # noqa: BLE001
            log(traceback.format_exc())
            check("no_exception", False, traceback.format_exc().splitlines()[-1])
        finish()
        return None

    bpy.app.timers.register(tick, first_interval=first, persistent=True)


def open_tab(area, tab="Photogrammetry", step=18):
    """In a steps() generator: ``ok = yield from open_tab(area)``.  Clicks the sidebar's
    tab as a user does (Blender 4.3 cannot set it from Python): down the tab strip at
    the sidebar's right edge until ``tab`` is the active one.  Counted as one action."""
    ui = region_of(area, 'UI')
    if ui.active_panel_category == tab:
        return True
    x = ui.x + ui.width - 9
    top = ui.y + ui.height
    for dy in range(20, min(ui.height, 900), step):
        xdo("mousemove", int(x), int(window().height - (top - dy)))
        xdo("click", 1)
        yield 0.25
        ui = region_of(area, 'UI')
        if ui.active_panel_category == tab:
            REPORT["actions"].append(("click", f"sidebar tab {tab}"))
            return True
    return False



def open_sidebar(area, tab="Photogrammetry"):
    """In a steps() generator: ``ok = yield from open_sidebar(area)``: the editor's sidebar
    shown, a second for its first draw, then its tab clicked as a user does (``open_tab``)."""
    sidebar(area)
    yield 1.0
    return (yield from open_tab(area, tab))

# -- the add-on's scenes -------------------------------------------------------------------------------
def load_sample(area=None):
    """Load the bundled sample (an operator, as its button does)."""
    with override(area or area_of('VIEW_3D') or main_area()):
        bpy.ops.crp.load_sample('INVOKE_DEFAULT')


def solve(area=None, timeout=120.0):
    """In a steps() generator: ``yield from solve()``: the modal Solve, waited for."""
    from addon import operators
    with override(area or area_of('VIEW_3D') or main_area()):
        bpy.ops.crp.solve('INVOKE_DEFAULT')
    yield from wait_for(lambda: not operators.solve_running(), timeout)


def solved_sample():
    """In a steps() generator: ``area3d = yield from solved_sample()``: the add-on registered,
    the bundled sample loaded and solved in the 3D View, live solving off (the script drives)."""
    register_addon()
    area = area_of('VIEW_3D')
    load_sample(area)
    yield from solve(area)
    bpy.context.scene.crp.live.enabled = False
    return area


def photo_to_screen(area, photo, xy_px):
    """X screen coordinates of a photo pixel position in an Image Editor area."""
    from addon import drawing
    crp = bpy.context.scene.crp
    reg = region_of(area)
    vm = drawing.view_map(reg, drawing.photo_size(crp, photo, area.spaces.active.image))
    rx, ry = vm.px_to_region(xy_px)
    return screen_xy(reg, rx, ry)


def click_photo(area, photo, xy_px, what="mark", modifiers=()):
    """A real click on a photo pixel position in an Image Editor."""
    click(*photo_to_screen(area, photo, xy_px), what=what, modifiers=modifiers)


def show(area, photo_name, fit=True):
    """Show a photo in an Image Editor area (as the photo list's button does)."""
    from addon import marking
    crp = bpy.context.scene.crp
    with override(area):
        marking.show_photo(bpy.context, area, crp, crp.photos[photo_name], fit=fit)


def image_editor(create=True):
    """The Image Editor (the main area turned into one when there is none), ready for marking."""
    from addon import marking
    a = area_of('IMAGE_EDITOR')
    if a is None and create:
        a = main_area()
        a.type = 'IMAGE_EDITOR'
    with override(a):
        marking.prepare_image_editor(bpy.context, a)
    return a
