# SPDX-License-Identifier: GPL-3.0-or-later
"""The result in view: the 3D View framed on the solved points and cameras,
objects that hide them put out of the way, the undistorted camera backgrounds
made in the background.

* :func:`frame_views` -- every 3D View (not looking through a camera) turned
  toward the result and zoomed to hold it; done once after the first solve
  (``crp.live.framed``) and by the Frame Result button.
* :func:`occluders` / :func:`hide_occluders` -- objects that are not the
  add-on's and hide the result: a camera of a photo inside them (Look Through
  would show their inside), or marked points behind them as seen from the
  photos that marked them (the default cube around the sample).  They are
  hidden in the view layer (Alt+H shows them), never deleted; their names are
  kept in ``crp.live.hidden_objects`` for Show Hidden Objects.
* :func:`queue_backgrounds` -- the photos undistorted by the solved lens, one
  job task per photo (addon/jobs.py): the pixels are read and the copy written
  on Blender's thread, the resampling runs in a worker; until it is done the
  camera shows the photo itself.
"""
from __future__ import annotations

import os
import time

import bpy
import numpy as np
from mathutils import Vector

from . import blas, bridge, jobs
from .precision import doubles
from . import scene as crp_scene

#: a point counts as hidden when a surface is hit before it by more than this fraction of its distance
OCCLUSION_TOLERANCE = 0.02
#: (photo, point) rays tested per object
OCCLUSION_SAMPLES = 400
#: an object is in the way when it hides at least this many of the sampled rays (and 2 %)
MIN_HIDDEN = 3
MIN_HIDDEN_FRACTION = 0.02
OBJECT_TYPES = {'MESH', 'CURVE', 'SURFACE', 'META', 'FONT', 'CURVES', 'POINTCLOUD', 'VOLUME'}


def _ours(obj, tree) -> bool:
    return any(k in obj for k in ("crp_photo", "crp_point", "crp_ellipsoid")) or any(
        c in tree for c in obj.users_collection)


def _our_collections(scene) -> set:
    cols = crp_scene.collections(scene, create=False)
    root = cols.get("root")
    if root is None:
        return set()
    out = {root}
    stack = [root]
    while stack:
        c = stack.pop()
        for ch in c.children:
            out.add(ch)
            stack.append(ch)
    return out


def result_points(crp):
    """(solved points (n, 3), camera centres (m, 3)) in the scene's frame."""
    pts = np.array([tuple(doubles(p, "xyz")) for p in crp.points if p.solved], float).reshape(-1, 3)
    cams = np.array([tuple(doubles(ph, "center")) for ph in crp.photos if ph.oriented], float).reshape(-1, 3)
    return pts, cams


def marked_rays(crp, limit=OCCLUSION_SAMPLES):
    """(origins, targets) of rays from oriented photos to the solved points they marked."""
    o, t = [], []
    for ph in crp.photos:
        if not ph.oriented:
            continue
        c = tuple(doubles(ph, "center"))
        for m in ph.marks:
            p = crp.points.get(m.point)
            if p is not None and p.solved and m.use:
                o.append(c)
                t.append(tuple(doubles(p, "xyz")))
    o, t = np.array(o, float).reshape(-1, 3), np.array(t, float).reshape(-1, 3)
    if len(o) > limit:
        k = np.linspace(0, len(o) - 1, limit).astype(int)
        o, t = o[k], t[k]
    return o, t


def occluders(context, crp) -> list:
    """[(object, why)] of the objects in the way of the result (see the module docstring)."""
    from mathutils.bvhtree import BVHTree
    scene = context.scene
    tree = _our_collections(scene)
    _pts, cams = result_points(crp)
    origins, targets = marked_rays(crp)
    depsgraph = context.evaluated_depsgraph_get()
    out = []
    for obj in context.view_layer.objects:
        if obj.type not in OBJECT_TYPES or _ours(obj, tree) or not obj.visible_get():
            continue
        inv = obj.matrix_world.inverted()
        box = np.array([tuple(v) for v in obj.bound_box], float)
        lo, hi = box.min(axis=0), box.max(axis=0)
        inside = []
        for ph in crp.photos:
            if ph.oriented:
                c = np.array(inv @ Vector(tuple(doubles(ph, "center"))))
                if np.all((lo <= c) & (c <= hi)):
                    inside.append(ph.name)
        if inside:
            out.append((obj, f"the camera of photo {inside[0]} is inside it" +
                        (f" (and {len(inside) - 1} more)" if len(inside) > 1 else "")))
            continue
        if not len(origins) or obj.type != 'MESH':
            continue
        try:
            bvh = BVHTree.FromObject(obj, depsgraph)
        except (ValueError, RuntimeError):
            continue
        hidden = 0
        for a, b in zip(origins, targets):
            la, lb = inv @ Vector(tuple(a)), inv @ Vector(tuple(b))
            d = lb - la
            dist = d.length
            if dist <= 0:
                continue
            hit = bvh.ray_cast(la, d.normalized(), dist * (1.0 - OCCLUSION_TOLERANCE))
            if hit[0] is not None:
                hidden += 1
        if hidden >= max(MIN_HIDDEN, MIN_HIDDEN_FRACTION * len(origins)):
            out.append((obj, f"it hides {hidden} of {len(origins)} marked points from their photos"))
    return out


def hide_occluders(context, crp) -> list:
    """Hide (never delete) the objects in the way; returns the messages."""
    msgs = []
    for obj, why in occluders(context, crp):
        obj.hide_set(True)
        if obj.name not in [t.name for t in crp.live.hidden_objects]:
            crp.live.hidden_objects.add().name = obj.name
        msgs.append(f"Hid {obj.name!r}: {why} (Show Hidden Objects, or Alt+H, shows it again)")
    return msgs


def show_hidden(context, crp) -> int:
    n = 0
    for t in crp.live.hidden_objects:
        obj = bpy.data.objects.get(t.name)
        if obj is not None and obj.name in context.view_layer.objects:
            obj.hide_set(False)
            n += 1
    crp.live.hidden_objects.clear()
    return n


def frame_views(context, crp) -> int:
    """Turn every 3D View (not in camera view) to hold the result, as View Selected does on
    the add-on's cameras and points (the selection is put back); returns how many."""
    objs = [ph.object for ph in crp.photos if ph.oriented and ph.object is not None]
    objs += [p.object for p in crp.points if p.solved and p.object is not None]
    vl = context.view_layer
    objs = [o for o in objs if o.name in vl.objects and o.visible_get()]
    if not objs or context.window_manager is None:
        return 0
    selected = [o for o in vl.objects if o.select_get()]
    active = vl.objects.active
    prefs = context.preferences.view
    smooth = prefs.smooth_view
    prefs.smooth_view = 0  # at once: an animated view change can be cut short by the undo step that follows
    n = 0
    try:
        for o in selected:
            o.select_set(False)
        for o in objs:
            o.select_set(True)
        vl.update()  # objects made by this solve: View Selected reads their evaluated positions
        for win in context.window_manager.windows:
            for area in win.screen.areas:
                if area.type != 'VIEW_3D' or area.spaces.active.region_3d.view_perspective == 'CAMERA':
                    continue
                region = next((r for r in area.regions if r.type == 'WINDOW'), None)
                with context.temp_override(window=win, area=area, region=region):
                    bpy.ops.view3d.view_selected(use_all_regions=False)
                space = area.spaces.active
                ext = crp_scene.scene_extent(crp)
                space.clip_start = min(space.clip_start, 1e-3 * ext)
                space.clip_end = max(space.clip_end, 100.0 * ext)
                n += 1
    finally:
        prefs.smooth_view = smooth
        for o in objs:
            o.select_set(False)
        for o in selected:
            o.select_set(True)
        vl.objects.active = active
    return n


def after_solve(context) -> list:
    """The first full solve frames the views; every full solve hides new occluders."""
    crp = context.scene.crp
    msgs = []
    if context.window_manager is not None and context.view_layer is not None:
        msgs = hide_occluders(context, crp)
        if not crp.live.framed and frame_views(context, crp):
            crp.live.framed = True
    return msgs


# -- undistorted backgrounds in the background ---------------------------------------------------------
def queue_backgrounds(context, cache=None):
    """Queue the undistorted backgrounds of the oriented photos (see the module docstring).
    The tasks find the scene by its name each time (an undo replaces Blender's data:
    a scene held from before it is gone; jobs.py cancels the job on undo anyway)."""
    scene = context.scene
    crp = scene.crp
    name = scene.name
    if not crp.settings.undistort_backgrounds:
        for ph in crp.photos:
            if ph.object is not None and ph.object.type == 'CAMERA':
                crp_scene.set_background(ph.object.data, crp_scene.photo_image(ph))
        return None
    tasks = []
    for ph in crp.photos:
        if ph.object is None or ph.object.type != 'CAMERA':
            continue
        tasks.append(_background_task(name, ph.name, cache))
    if not tasks:
        return None
    t0 = time.perf_counter()

    def on_end(job):
        sc = bpy.data.scenes.get(name)
        if sc is None or job.cancelled:
            return
        sc.crp.result.backgrounds_s = time.perf_counter() - t0
        if job.errors:
            sc.crp.result.warnings.add().name = "backgrounds: " + "; ".join(job.errors[:3])

    return jobs.start(jobs.Job("Undistorting backgrounds", tasks, on_end=on_end), context)


def _background_task(scene_name, name, cache):
    state = {}

    def photo():
        sc = bpy.data.scenes.get(scene_name)
        return (sc.crp, sc.crp.photos.get(name)) if sc is not None else (None, None)

    def prepare():
        crp, ph = photo()
        cam = crp.cameras.get(ph.camera) if ph is not None else None
        if ph is None or cam is None or ph.object is None:
            return None
        img, path = crp_scene.undistorted_path(ph, cam, cache)
        if path is None or img is None:
            crp_scene.set_background(ph.object.data, img)
            return None
        if os.path.exists(path):
            crp_scene.set_background(ph.object.data, crp_scene.load_undistorted(ph, path))
            return None
        pixels = crp_scene.photo_pixels(ph, img, cam)
        bgs = ph.object.data.background_images
        if not len(bgs) or bgs[0].image is None:
            crp_scene.set_background(ph.object.data, img)  # the photo itself until the copy is made
        state.update(path=path, img=img)
        return pixels, bridge.camera_model(cam)

    def work(data, progress, should_stop):
        if data is None:
            return None
        pixels, camera = data
        progress("", 0.1)
        with blas.single_threaded():
            return bridge.undistort_with(pixels, camera)

    def finish(und):
        if und is None:
            return
        crp, ph = photo()
        if ph is None or ph.object is None:
            return
        crp_scene.set_background(ph.object.data, crp_scene.write_undistorted(ph, state["img"], state["path"], und))

    return jobs.Task(f"photo {name}", work=work, prepare=prepare, finish=finish)

