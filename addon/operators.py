# SPDX-License-Identifier: GPL-3.0-or-later
"""Operators: import photos, project tables in and out, solve, build the scene,
look through a photo's camera, list editing.  Every operator that changes data
has undo and a poll; the solver is reached only through the bridge."""
from __future__ import annotations

import os
import threading
import time

import bpy
from bpy.props import BoolProperty, CollectionProperty, IntProperty, StringProperty
from bpy.types import Operator, OperatorFileListElement

from . import blas, bridge, exif, framing, jobs, live, properties, worker
from . import scene as crp_scene

IMAGE_EXT = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".exr", ".webp")


def _crp(context):
    return context.scene.crp


def user_message(e: BaseException) -> str:
    """What the add-on reports for an error: a ProjectError's message verbatim (what
    the command line prints after "error: "), a file error with its file, anything
    else by its type and message; never a traceback."""
    if isinstance(e, bridge.ProjectError):
        return str(e)
    if isinstance(e, OSError) and e.filename:
        return f"{e.filename}: {e.strerror or e}"
    return f"{type(e).__name__}: {e}" if str(e) else type(e).__name__


def _has_marks(crp):
    return any(len(ph.marks) for ph in crp.photos)


# -- photos -------------------------------------------------------------------------------
def add_photos(crp, paths, *, sigma_px=None):
    """Add image files as photos, grouped into cameras by EXIF (body, lens, focal
    length, size); returns (added photo names, new camera names, skipped messages)."""
    added, new_cams, skipped = [], [], []
    keys = {}
    for cam in crp.cameras:
        k = cam.get("crp_key")
        if k:
            keys[k] = cam.name
    for path in paths:
        path = os.path.abspath(path)
        try:
            img = bpy.data.images.load(path, check_existing=True)
        except RuntimeError as e:
            skipped.append(f"{os.path.basename(path)}: cannot be read ({e})")
            continue
        w, h = img.size
        if w == 0 or h == 0:
            skipped.append(f"{os.path.basename(path)}: not an image Blender can read")
            continue
        tags = exif.read_exif(path)
        key = repr(exif.camera_key(tags, w, h))
        cam_name = keys.get(key)
        if cam_name is None:
            guess = exif.first_camera(tags, w, h)
            label = " ".join(v for v in (tags.get("Make", ""), tags.get("Model", "")) if v).strip()
            f = tags.get("FocalLength")
            base = (label or "Camera") + (f" {f:.0f}mm" if isinstance(f, float) and f > 0 else "") + f" {w}x{h}"
            name, n = base, 2
            while crp.cameras.get(name) is not None:
                name, n = f"{base} ({n})", n + 1
            cam = crp.cameras.add()
            cam.name = name
            cam.width_px, cam.height_px = w, h
            cam.pixel_mm, cam.c = guess["pixel_mm"], guess["c"]
            cam.sensor, cam.exif_focal_mm = guess.get("sensor", ""), guess.get("focal_mm", 0.0)
            cam.auto_estimate = True  # c x0 y0 k1 k2 once the network carries them (addon/live.py)
            cam.make, cam.model, cam.lens = tags.get("Make", ""), tags.get("Model", ""), tags.get("LensModel", "")
            f35 = tags.get("FocalLengthIn35mmFilm")
            cam.focal_35mm = float(f35) if isinstance(f35, int) else 0.0
            cam["crp_key"] = key
            cam["crp_first_guess"] = guess["source"]
            keys[key] = cam_name = name
            new_cams.append(name)
        stem = os.path.splitext(os.path.basename(path))[0]
        name, n = stem, 2
        while crp.photos.get(name) is not None:
            if crp.photos.get(name).image == img:
                break
            name, n = f"{stem}.{n}", n + 1
        if crp.photos.get(name) is not None:
            skipped.append(f"{os.path.basename(path)}: already a photo ({name})")
            continue
        ph = crp.photos.add()
        ph.name = name
        ph.camera = cam_name
        ph.image = img
        ph.filepath = bpy.path.relpath(path) if bpy.data.filepath else path
        added.append(name)
    if added:
        crp.active_photo_index = len(crp.photos) - 1
    return added, new_cams, skipped


class FileBrowserOperator:
    """Mix-in of an operator that opens Blender's file browser first: the browser fills its
    ``filepath`` / ``directory`` / ``files`` properties, then runs its ``execute``."""

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}


class CRP_OT_import_photos(FileBrowserOperator, Operator):
    """Add photos (many at once); photos of the same camera body, lens and size share a camera"""
    bl_idname = "crp.import_photos"
    bl_label = "Add Photos"
    bl_options = {'REGISTER', 'UNDO'}

    directory: StringProperty(subtype='DIR_PATH')
    files: CollectionProperty(type=OperatorFileListElement)
    filepath: StringProperty(subtype='FILE_PATH')
    filter_image: BoolProperty(default=True, options={'HIDDEN'})
    filter_folder: BoolProperty(default=True, options={'HIDDEN'})

    def execute(self, context):
        names = [f.name for f in self.files if f.name]
        paths = [os.path.join(self.directory, n) for n in names] if names else [self.filepath]
        paths = [p for p in paths if p and os.path.isfile(p) and p.lower().endswith(IMAGE_EXT)]
        if not paths:
            self.report({'ERROR'}, "No image files selected")
            return {'CANCELLED'}
        added, cams, skipped = add_photos(_crp(context), paths)
        bridge.warm_up()
        for s in skipped:
            self.report({'WARNING'}, s)
        if not added:
            return {'CANCELLED'}
        self.report({'INFO'}, f"Added {len(added)} photo(s)" + (f", new camera(s): {', '.join(cams)}" if cams
                                                                 else ""))
        return {'FINISHED'}


class CRP_OT_remove_photo(Operator):
    """Remove a photo, its marks and its camera object"""
    bl_idname = "crp.remove_photo"
    bl_label = "Remove Photo"
    bl_options = {'REGISTER', 'UNDO'}

    index: IntProperty(default=-1, description="Photo index (-1 = the active photo)")

    @classmethod
    def poll(cls, context):
        return len(_crp(context).photos) > 0

    def execute(self, context):
        crp = _crp(context)
        i = self.index if self.index >= 0 else crp.active_photo_index
        if not 0 <= i < len(crp.photos):
            return {'CANCELLED'}
        ph = crp.photos[i]
        obj = ph.object
        if obj is not None and obj.get("crp_photo") is not None:
            crp_scene._remove_object(obj)
        name = ph.name
        crp.photos.remove(i)
        crp.active_photo_index = min(i, len(crp.photos) - 1)
        self.report({'INFO'}, f"Removed photo {name}")
        return {'FINISHED'}


class CRP_OT_look_through(Operator):
    """Look through a photo's camera, with that photo's render resolution"""
    bl_idname = "crp.look_through"
    bl_label = "Look Through Photo"
    bl_options = {'REGISTER', 'UNDO'}

    photo: StringProperty(description="Photo name (empty = the active photo)")

    @classmethod
    def poll(cls, context):
        return any(ph.object is not None for ph in _crp(context).photos)

    def execute(self, context):
        crp = _crp(context)
        ph = crp.photos.get(self.photo) if self.photo else crp.active_photo
        if ph is None:
            self.report({'ERROR'}, f"No photo {self.photo!r}")
            return {'CANCELLED'}
        try:
            crp_scene.look_through(context.scene, ph)
        except ValueError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        area = context.area
        if area is not None and area.type == 'VIEW_3D':
            area.spaces.active.region_3d.view_perspective = 'CAMERA'
        return {'FINISHED'}


# -- project tables -----------------------------------------------------------------------------
def import_tables(crp, folder):
    """Read project tables into crp (replacing its project); returns the Project."""
    project = bridge.read_tables(folder)
    bridge.scene_from_project(crp, project)
    crp.project_dir = folder
    attach_images(crp)
    return project


def attach_images(crp) -> None:
    """Each photo's image from its file where the file exists (one Blender cannot read stays
    without: the photo keeps its marks)."""
    for ph in crp.photos:
        if ph.filepath and os.path.exists(ph.filepath):
            try:
                ph.image = bpy.data.images.load(ph.filepath, check_existing=True)
            except RuntimeError:
                pass


class CRP_OT_import_tables(FileBrowserOperator, Operator):
    """Read a project-tables folder (cameras.csv, photos.csv, marks.csv, ...), replacing the current project"""
    bl_idname = "crp.import_tables"
    bl_label = "Import Project Tables"
    bl_options = {'REGISTER', 'UNDO'}

    directory: StringProperty(subtype='DIR_PATH')

    def execute(self, context):
        crp = _crp(context)
        try:
            P = import_tables(crp, bpy.path.abspath(self.directory))
        except Exception as e:  # noqa: BLE001 - reported, nothing was changed
            self.report({'ERROR'}, user_message(e))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Imported {len(P.cameras)} camera(s), {P.n_photos} photos, {P.n_points} points, "
                    f"{len(P.marks)} marks")
        return {'FINISHED'}


SAMPLE_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "sample")


class CRP_OT_load_sample(Operator):
    """Load the bundled sample project (12 rendered photos of a target field), replacing the current project"""
    bl_idname = "crp.load_sample"
    bl_label = "Load Sample Project"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return os.path.exists(os.path.join(SAMPLE_DIR, "marks.csv"))

    def execute(self, context):
        try:
            P = import_tables(_crp(context), SAMPLE_DIR)  # read only: nothing is written there
        except Exception as e:  # noqa: BLE001 - reported, nothing was changed
            self.report({'ERROR'}, user_message(e))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Sample: {P.n_photos} photos, {P.n_points} points; press Solve")
        return {'FINISHED'}


class CRP_OT_export_tables(FileBrowserOperator, Operator):
    """Write the project as project tables (CSV) into a folder"""
    bl_idname = "crp.export_tables"
    bl_label = "Export Project Tables"

    directory: StringProperty(subtype='DIR_PATH')

    @classmethod
    def poll(cls, context):
        return len(_crp(context).photos) > 0

    def execute(self, context):
        crp = _crp(context)
        try:
            project, _ = bridge.project_from_scene(crp, no_control=False)
            bridge.write_tables(project, bpy.path.abspath(self.directory))
        except Exception as e:  # noqa: BLE001 - reported
            self.report({'ERROR'}, user_message(e))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Wrote the project tables to {self.directory}")
        return {'FINISHED'}


# -- solve ----------------------------------------------------------------------------------
_running = {"op": None}


def apply_and_build(context_scene, result, index, *, backgrounds=True, cache=None):
    """After a successful solve: write the result into crp and update the scene, all
    or nothing: if either fails or is interrupted, crp's previous solution and the
    previous scene are left exactly as they were and the error propagates."""
    crp = context_scene.crp
    before = properties.snapshot_solution(crp)
    try:
        bridge.apply_result(crp, result, index)
        return crp_scene.build_scene(context_scene, backgrounds=backgrounds, cache=cache)
    except BaseException:
        properties.restore_solution(crp, before)
        raise


def solve_and_build(scene, *, backgrounds=True, cache=None, **options):
    """Solve synchronously (scripts, headless): returns the Result and what the
    scene build counted; the scene is changed only when the solve succeeds (else
    the exception propagates)."""
    crp = scene.crp
    project, index = bridge.project_from_scene(crp)
    result = bridge.solve(project, crp.settings, **options)
    bridge.check_result(result)
    built = apply_and_build(scene, result, index, backgrounds=backgrounds, cache=cache)
    return result, built


def solve_scene(scene, *, backgrounds=True, cache=None, **options):
    """:func:`solve_and_build`, the Result only."""
    return solve_and_build(scene, backgrounds=backgrounds, cache=cache, **options)[0]


def _report_result(op, crp, built=None):
    r = crp.result
    op.report({'INFO'}, bridge.result_summary(crp) + f"; you waited {r.wait_s:.1f} s")
    for w in list(r.warnings)[:5] + list((built or {}).get("warnings", []))[:5]:
        op.report({'WARNING'}, w if isinstance(w, str) else w.name)


#: seconds between two looks at the solve's worker
POLL_S = 0.2


def solve_running() -> bool:
    return _running["op"] is not None


def _solve_options(crp, scene=None, from_scratch=False) -> dict:
    st = crp.settings
    opts = dict(no_control=bool(st.no_control), approx_only=bool(st.approx_only),
                exclude_flagged=bool(st.exclude_flagged))
    if scene is not None and not from_scratch:
        opts["previous"] = live.remembered(scene)  # warm from the live solution (None: from nothing)
    return opts


def _finish_solve(context, result, index, *, backgrounds_job=True) -> dict:
    """After a successful full solve: the result and the scene (apply_and_build), what the
    GUI adds (flags left out, hint), the view framed and hidden occluders the first time,
    the undistorted backgrounds queued in the background.  Returns the build's counts."""
    scene = context.scene
    crp = scene.crp
    t = time.perf_counter()
    built = apply_and_build(scene, result, index, backgrounds=not backgrounds_job)
    live.apply_gui(crp, result, index, live=False)
    live.remember(scene, result, current=True)
    framing.after_solve(context)
    t3 = time.perf_counter()
    crp.result.build_s = t3 - t
    if backgrounds_job:
        framing.queue_backgrounds(context)
    return built


class SolveWork:
    """The state a solve's worker thread shares with the operator (plain Python)."""

    def __init__(self):
        self.stop = False
        self.stage, self.fraction = "starting", 0.0
        self.result = self.error = None


class CRP_OT_solve(Operator):
    """Orient the photos and position the points: approximation, bundle adjustment, precision and blunder check;
    flagged marks are left out of the solution (Esc cancels, Blender stays usable)"""
    bl_idname = "crp.solve"
    bl_label = "Solve"
    bl_options = {'REGISTER', 'UNDO'}

    from_scratch: BoolProperty(name="From scratch", default=False,
                               description="Approximate every photo and point anew instead of starting from the"
                               " live solution")

    @classmethod
    def poll(cls, context):
        crp = getattr(context.scene, "crp", None)
        if crp is None or _running["op"] is not None:
            return False
        if not _has_marks(crp):
            cls.poll_message_set("Mark points on the photos first")
            return False
        return True

    def execute(self, context):  # synchronous (scripts, redo)
        crp = _crp(context)
        t0 = time.perf_counter()
        why = live.ready(crp)
        if why:
            self.report({'ERROR'}, f"Cannot solve yet: {why}")
            return {'CANCELLED'}
        try:
            project, index, mask, protect = live.prepare(crp, full=True)
            with blas.single_threaded():
                result = bridge.solve_full(project, mark_mask=mask, protect=protect,
                                           **_solve_options(crp, context.scene, self.from_scratch))
            bridge.check_result(result)
            built = _finish_solve(context, result, index, backgrounds_job=False)
        except Exception as e:  # noqa: BLE001 - reported; the scene and the result are as they were
            self.report({'ERROR'}, user_message(e))
            return {'CANCELLED'}
        crp.result.wait_s = time.perf_counter() - t0
        _report_result(self, crp, built)
        return {'FINISHED'}

    def invoke(self, context, event):
        self._t0 = time.perf_counter()
        if not self._start(context):
            return {'CANCELLED'}
        self._shown = None
        jobs.begin_modal(self, context, POLL_S, _running)
        return {'RUNNING_MODAL'}

    def _start(self, context) -> bool:
        """Read the project (main thread) and start the solve in a worker thread."""
        crp = _crp(context)
        why = live.ready(crp)
        if why:
            self.report({'ERROR'}, f"Cannot solve yet: {why}")
            return False
        try:
            project, self._index, mask, protect = live.prepare(crp, full=True)
        except Exception as e:  # noqa: BLE001 - reported, nothing was changed
            self.report({'ERROR'}, user_message(e))
            return False
        self._marks = _marks_key(project)
        # what the worker shares with this operator: a plain object, never the operator itself (a Blender
        # struct: touching it from another thread stalls Blender's own thread for seconds)
        w = self._work = SolveWork()
        options = _solve_options(crp, context.scene, self.from_scratch)

        def progress(stage, fraction):
            w.stage, w.fraction = str(stage), float(fraction)

        def work():
            try:
                try:  # in the solver's own process: a solve in this one would stall Blender's thread
                    w.result = worker.call(bridge.solver_package(), "solve", progress=progress,
                                           should_stop=lambda: w.stop, project=project, mark_mask=mask,
                                           protect=protect, **options)
                except worker.WorkerUnavailable:
                    with blas.single_threaded():  # BLAS threads would take the CPU from Blender's thread
                        w.result = bridge.solve_full(project, mark_mask=mask, protect=protect, progress=progress,
                                                     should_stop=lambda: w.stop, **options)
            except Exception as e:  # noqa: BLE001 - reported to the user on the main thread
                w.error = e

        self._thread = threading.Thread(target=work, name="crp-solve", daemon=True)
        self._thread.start()
        return True

    def _finish(self, context):
        jobs.end_modal(self, context, _running)

    def modal(self, context, event):
        if event.type == 'ESC' and event.value == 'PRESS':
            self._work.stop = True
            return {'RUNNING_MODAL'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}  # Blender stays usable while it solves
        if self._thread.is_alive():
            w = self._work
            pct = int(100 * min(max(w.fraction, 0.0), 1.0))
            shown = (w.stop, w.stage, pct, int(time.perf_counter() - self._t0))
            if shown != self._shown:  # only what changed is redrawn: the solve needs the CPU
                self._shown = shown
                context.window_manager.progress_update(pct)
                if context.workspace is not None:
                    msg = "cancelling..." if w.stop else f"{w.stage} {pct} %"
                    context.workspace.status_text_set(f"Photogrammetry: solving, {msg} "
                                                      f"({shown[3]} s)  Esc: cancel")
                jobs.redraw_panels(context)  # the sidebars' progress bars, never the viewports
            return {'PASS_THROUGH'}
        return self._done(context)

    def _done(self, context):
        crp = _crp(context)
        if not self._work.stop and self._work.error is None:
            try:
                project, _index = bridge.project_from_scene(crp)
            except bridge.ProjectError:
                project = None
            if project is None or _marks_key(project) != self._marks:
                # the user marked meanwhile: solve the new marks (the time waited goes on)
                self.report({'INFO'}, "The marks changed while solving: solving again")
                if self._start(context):
                    return {'RUNNING_MODAL'}
        self._finish(context)
        if self._work.stop:
            self.report({'WARNING'}, "Solve cancelled: nothing was changed")
            return {'CANCELLED'}
        if self._work.error is not None:
            self.report({'ERROR'}, user_message(self._work.error))
            return {'CANCELLED'}
        try:
            bridge.check_result(self._work.result)
            built = _finish_solve(context, self._work.result, self._index)
        except Exception as e:  # noqa: BLE001 - reported; the scene and the result are as they were
            self.report({'ERROR'}, user_message(e))
            return {'CANCELLED'}
        crp.result.wait_s = time.perf_counter() - self._t0
        _report_result(self, crp, built)
        return {'FINISHED'}

    def cancel(self, context):
        self._work.stop = True
        self._finish(context)


def _marks_key(project) -> tuple:
    """What the marks of a project are, to tell whether they changed."""
    m = project.marks
    return (tuple(p.id for p in project.photos), tuple(project.point_ids), m.photo.tobytes(), m.point.tobytes(),
            m.xy_px.tobytes())


class CRP_OT_build_scene(Operator):
    """Create or update the Photogrammetry collection (cameras, point empties) from the last solve"""
    bl_idname = "crp.build_scene"
    bl_label = "Update Scene"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        crp = _crp(context)
        return any(ph.oriented for ph in crp.photos)

    def execute(self, context):
        try:
            n = crp_scene.build_scene(context.scene)
        except Exception as e:  # noqa: BLE001 - reported; the scene is as it was
            self.report({'ERROR'}, user_message(e))
            return {'CANCELLED'}
        self.report({'INFO'}, f"{n['cameras']} cameras, {n['points']} points")
        for w in n["warnings"][:5]:
            self.report({'WARNING'}, w)
        return {'FINISHED'}


# -- list editing --------------------------------------------------------------------------------
class CRP_OT_camera_add(Operator):
    """Add a camera (interior orientation)"""
    bl_idname = "crp.camera_add"
    bl_label = "Add Camera"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        crp = _crp(context)
        base, n, name = "Camera", 2, "Camera"
        while crp.cameras.get(name) is not None:
            name, n = f"{base} {n}", n + 1
        cam = crp.cameras.add()
        cam.name = name
        cam.c = 50.0
        cam.pixel_mm = 36.0 / cam.width_px
        cam.auto_estimate = True
        cam["crp_first_guess"] = "guess"  # the guide asks for the sensor
        crp.active_camera_index = len(crp.cameras) - 1
        return {'FINISHED'}


def _has_active(crp, collection: str, index: str) -> bool:
    return 0 <= getattr(crp, index) < len(getattr(crp, collection))


def _remove_active(crp, collection: str, index: str) -> None:
    """Remove the active item of one of scene.crp's lists and keep a valid active index."""
    items, i = getattr(crp, collection), getattr(crp, index)
    items.remove(i)
    setattr(crp, index, min(i, len(items) - 1))


class CRP_OT_camera_remove(Operator):
    """Remove the active camera (only when no photo uses it)"""
    bl_idname = "crp.camera_remove"
    bl_label = "Remove Camera"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return _has_active(_crp(context), "cameras", "active_camera_index")

    def execute(self, context):
        crp = _crp(context)
        cam = crp.cameras[crp.active_camera_index]
        users = [ph.name for ph in crp.photos if ph.camera == cam.name]
        if users:
            self.report({'ERROR'}, f"Camera {cam.name} is used by photo(s) {', '.join(users[:5])}")
            return {'CANCELLED'}
        _remove_active(crp, "cameras", "active_camera_index")
        return {'FINISHED'}


class CRP_OT_point_add(Operator):
    """Add a point with the next free name"""
    bl_idname = "crp.point_add"
    bl_label = "Add Point"
    bl_options = {'REGISTER', 'UNDO'}

    name: StringProperty(description="Name (empty = next free)")
    kind: StringProperty(default='TIE', options={'HIDDEN'})

    def execute(self, context):
        crp = _crp(context)
        name = self.name or crp.next_point_name()
        if crp.points.get(name) is not None:
            self.report({'ERROR'}, f"Point {name} exists")
            return {'CANCELLED'}
        p = crp.points.add()
        p.name = name
        if self.kind in ('TIE', 'CONTROL', 'CHECK'):
            p.kind = self.kind
        crp.active_point_index = len(crp.points) - 1
        return {'FINISHED'}


class CRP_OT_point_remove(Operator):
    """Remove the active point and all its marks"""
    bl_idname = "crp.point_remove"
    bl_label = "Remove Point"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return _crp(context).active_point is not None

    def execute(self, context):
        crp = _crp(context)
        i = crp.active_point_index
        pt = crp.points[i]
        name = pt.name
        n = 0
        for ph in crp.photos:
            for j in reversed(range(len(ph.marks))):
                if ph.marks[j].point == name:
                    ph.marks.remove(j)
                    n += 1
        if pt.object is not None and pt.object.get("crp_point") is not None:
            crp_scene._remove_object(pt.object)
        _remove_active(crp, "points", "active_point_index")
        self.report({'INFO'}, f"Removed point {name} and {n} mark(s)")
        return {'FINISHED'}


class CRP_OT_point_rename(Operator):
    """Rename a point and all its marks, scale bars and frame references"""
    bl_idname = "crp.point_rename"
    bl_label = "Rename Point"
    bl_options = {'REGISTER', 'UNDO'}

    old: StringProperty()
    new: StringProperty()

    def execute(self, context):
        crp = _crp(context)
        pt = crp.points.get(self.old)
        if not self.new or self.new == self.old:
            return {'CANCELLED'}
        if crp.points.get(self.new) is not None:
            self.report({'ERROR'}, f"Point {self.new} exists: remove it or pick another name")
            return {'CANCELLED'}
        if pt is not None:
            pt.name = self.new
        for ph in crp.photos:
            for m in ph.marks:
                if m.point == self.old:
                    m.point = self.new
        for s in crp.scalebars:
            s.a = self.new if s.a == self.old else s.a
            s.b = self.new if s.b == self.old else s.b
        f = crp.frame
        for k in ("origin", "x_axis", "plane", "distance_a", "distance_b"):
            if getattr(f, k) == self.old:
                setattr(f, k, self.new)
        return {'FINISHED'}


class CRP_OT_control_from_object(Operator):
    """Take the active point's known coordinates from the active object's location"""
    bl_idname = "crp.control_from_object"
    bl_label = "Coordinates from Object"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return _crp(context).active_point is not None and context.active_object is not None

    def execute(self, context):
        crp = _crp(context)
        pt = crp.active_point
        pt.control = context.active_object.matrix_world.translation
        if pt.kind == 'TIE':
            pt.kind = 'CONTROL'
        return {'FINISHED'}


class CRP_OT_scalebar_add(Operator):
    """Add a scale bar (a known distance between two points)"""
    bl_idname = "crp.scalebar_add"
    bl_label = "Add Scale Bar"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        crp = _crp(context)
        s = crp.scalebars.add()
        pts = [p.name for p in crp.points]
        if len(pts) >= 2:
            s.a, s.b = pts[0], pts[1]
        crp.active_scalebar_index = len(crp.scalebars) - 1
        return {'FINISHED'}


class CRP_OT_scalebar_remove(Operator):
    """Remove the active scale bar"""
    bl_idname = "crp.scalebar_remove"
    bl_label = "Remove Scale Bar"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return _has_active(_crp(context), "scalebars", "active_scalebar_index")

    def execute(self, context):
        _remove_active(_crp(context), "scalebars", "active_scalebar_index")
        return {'FINISHED'}


classes = (CRP_OT_import_photos, CRP_OT_remove_photo, CRP_OT_look_through, CRP_OT_import_tables,
           CRP_OT_load_sample, CRP_OT_export_tables, CRP_OT_solve, CRP_OT_build_scene, CRP_OT_camera_add, CRP_OT_camera_remove,
           CRP_OT_point_add, CRP_OT_point_remove, CRP_OT_point_rename, CRP_OT_control_from_object,
           CRP_OT_scalebar_add, CRP_OT_scalebar_remove)


register, unregister = bpy.utils.register_classes_factory(classes)
