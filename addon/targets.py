# SPDX-License-Identifier: GPL-3.0-or-later
"""Detect Targets: marks of the circular and coded targets, found and referenced
automatically (solver.sensor.detect, solver.referencing through the bridge).

``crp.detect_targets`` (the Photos panel's "Detect Targets" sub-panel, or
F3) reads the photos' pixels on the main thread, one photo per timer tick,
then finds and references the targets in a background thread: the status
bar shows the progress, Esc cancels and nothing is changed.  The marks
already on the photos are the seeds: they are never moved, renamed or
deleted, and a point already marked on a photo gets no second mark there.
Every mark it adds is flagged ``detected`` with the target's ``quality``
(0..1, solver.sensor.detect) so that the marking tool can colour it, until the
user accepts it (``crp.detected_accept``) or deletes it
(``crp.detected_delete``).  Undo goes back to before the detection.

Mark properties added here (on ``CRP_Mark``, saved in the .blend):
``detected`` (bool) and ``quality`` (float).
"""
from __future__ import annotations

import math
import os
import queue
import threading
import time

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, StringProperty
from bpy.types import Operator, Panel

from . import bridge, jobs, properties
from .marking import grey_image
from .operators import attach_images

#: the mark properties this module adds to properties.CRP_Mark
MARK_PROPS = {
    "detected": BoolProperty(name="Detected", default=False,
                             description="Found by Detect Targets and not yet accepted"),
    "quality": FloatProperty(name="Quality", default=0.0, min=0.0, max=1.0, precision=2,
                             description="How clean the target's ellipse was (1: a clean ellipse seen all round)"),
}
SCOPES = (('ALL', "All Photos", "Every photo of the project"),
          ('ACTIVE', "Active Photo", "Only the active photo (the others' marks still orient the photos)"))
POLARITIES = (('BOTH', "Dark and Light", "Dark targets on a light ground and light ones on a dark ground"),
              ('DARK', "Dark", "Dark targets on a light ground (printed)"),
              ('BRIGHT', "Light", "Light or retro-reflective targets on a dark ground"))

_running = {"op": None}
#: seconds between two ticks of Detect Targets (each hands the worker thread one photo)
POLL_S = 0.05


def _crp(context):
    return getattr(context.scene, "crp", None)


def _photos(crp, scope):
    """The crp photos to detect on: used, with an image of its camera's size."""
    out, skipped = [], []
    chosen = [crp.active_photo] if scope == 'ACTIVE' else list(crp.photos)
    for ph in chosen:
        if ph is None or not ph.use:
            continue
        cam = crp.cameras.get(ph.camera)
        if ph.image is None or cam is None:
            skipped.append(f"photo {ph.name}: no image" if ph.image is None else f"photo {ph.name}: no camera")
        elif tuple(ph.image.size) != (cam.width_px, cam.height_px):
            skipped.append(f"photo {ph.name}: the image is {ph.image.size[0]} x {ph.image.size[1]} px, its camera"
                           f" {cam.width_px} x {cam.height_px} px")
        else:
            out.append(ph)
    return out, skipped


def project_for_detection(crp):
    """The project to reference into: the scene's (its marks are the seeds), or
    without any mark yet, its cameras and photos.  Returns (project, crp photo
    index of each project photo)."""
    if any(len(ph.marks) for ph in crp.photos):
        project, index = bridge.project_from_scene(crp)
        return project, list(index.photos)
    cameras, photos, where, cam_of = [], [], [], {}
    for i, ph in enumerate(crp.photos):
        cam = crp.cameras.get(ph.camera)
        if not ph.use or cam is None:
            continue
        if ph.camera not in cam_of:
            cam_of[ph.camera] = len(cameras)
            cameras.append(bridge.camera_model(cam, solved=False))
        photos.append(bridge.Photo(ph.name, cam_of[ph.camera], ""))
        where.append(i)
    if not photos:
        raise bridge.ProjectError("there are no photos with a camera to detect targets on")
    return bridge.make_project(cameras, photos, []), where


class _Job:
    """One detection: photos read on the main thread and handed over one by one
    (``feed``), the targets found and referenced in ``run`` (a background thread,
    or called directly); fields read by the operator."""

    def __init__(self, project, where, chosen, options):
        self.project, self.where, self.options = project, where, options
        self.chosen = set(chosen)  # crp photo indices to detect on
        self.queue = queue.Queue(maxsize=2)  # (project photo index, grey) at most two photos in memory
        self.stage, self.fraction = "reading photos", 0.0
        self.stop = False
        self.result = self.error = None

    def photos(self):
        """Project photo indices to read, in order."""
        return [i for i, w in enumerate(self.where) if w in self.chosen]

    def run(self):
        try:
            P, detect = self.project, bridge.target_commands.detect_photo
            todo = self.photos()
            targets = [detect(P, i, None) for i in range(P.n_photos)]  # none where nothing is read
            for n in range(len(todo)):
                item = self.queue.get()
                if item is None or self.stop:
                    return
                i, grey = item
                self.stage, self.fraction = "detecting targets", n / max(1, len(todo))
                targets[i] = detect(P, i, grey, **self.options["detect"])
                del item, grey

            def progress(stage, fraction):
                self.stage, self.fraction = stage, fraction

            self.result = (targets, bridge.referencing.reference(
                P, targets, progress=progress, should_stop=lambda: self.stop, **self.options["reference"]))
        except Exception as e:  # noqa: BLE001 - reported to the user on the main thread
            self.error = e


def apply_detection(crp, project, where, referencing) -> dict:
    """Add the automatic marks to the scene: never onto a point already marked
    on that photo; the user's own marks stay as they are.  Returns counts."""
    P = referencing.project
    src = referencing.source
    added, kept = 0, 0
    auto = {bridge.referencing.CODED, bridge.referencing.PREDICTED, bridge.referencing.EPIPOLAR}
    default_sigma = crp.settings.default_sigma_px
    for t in range(len(P.marks)):
        if src[t] not in auto:
            continue
        ph = crp.photos[where[int(P.marks.photo[t])]]
        name = P.point_ids[int(P.marks.point[t])]
        if ph.find_mark(name) >= 0:
            kept += 1
            continue
        m = ph.marks.add()
        m.point = name
        m.x_px, m.y_px = float(P.marks.xy_px[t, 0]), float(P.marks.xy_px[t, 1])
        m.sigma_px = float(P.marks.sigma_px[t]) if P.marks.sigma_px[t] > 0 else default_sigma
        m.detected = True
        q = float(referencing.quality[t])
        m.quality = q if math.isfinite(q) else 0.0
        added += 1
    bridge.ensure_points(crp)
    return {"added": added, "kept": kept, "left_out": dict(referencing.left_out)}


CODED_SAMPLE_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "sample_coded")


def load_photos_and_cameras(crp, folder):
    """A project-tables folder without marks (cameras.csv, photos.csv and, if
    there, control, scale bars, check points) into crp, replacing its project,
    with the photos' images attached; returns the Project."""
    project = bridge.target_commands.read_inputs(folder)
    bridge.scene_from_project(crp, project)
    crp.project_dir = folder
    attach_images(crp)
    return project


def _options(op) -> dict:
    return {"detect": {"polarity": op.polarity.lower(), "codes": op.codes},
            "reference": {"eccentricity": op.eccentricity}}


def _summary(counts, referencing) -> str:
    r = referencing.result
    oriented = int(sum(bool(v) for v in r.photo_ok))
    return (f"Detect Targets: {counts['added']} marks added ({counts['kept']} points already marked kept as they"
            f" were); {oriented}/{len(r.photo_ok)} photos oriented, RMS {r.rms_px:.3f} px")


class CRP_OT_detect_targets(Operator):
    """Find the circular and coded targets on the photos and mark them, referenced to points (Esc cancels)"""
    bl_idname = "crp.detect_targets"
    bl_label = "Detect Targets"
    bl_options = {'REGISTER', 'UNDO'}

    scope: EnumProperty(name="Photos", items=SCOPES, default='ALL')
    polarity: EnumProperty(name="Targets", items=POLARITIES, default='BOTH')
    codes: BoolProperty(name="Coded targets", default=True, description="Read coded targets (ids as point names)")
    eccentricity: BoolProperty(name="Eccentricity correction", default=True,
                               description="Move each centre to the image of its circle's centre once the photos"
                               " are oriented (circular targets)")

    @classmethod
    def poll(cls, context):
        crp = _crp(context)
        if crp is None or _running["op"] is not None:
            return False
        if not any(ph.image is not None for ph in crp.photos):
            cls.poll_message_set("Add photos first")
            return False
        return True

    def _prepare(self, context):
        crp = _crp(context)
        chosen, skipped = _photos(crp, self.scope)
        for s in skipped:
            self.report({'WARNING'}, s)
        if not chosen:
            raise bridge.ProjectError("no photo to detect targets on")
        project, where = project_for_detection(crp)
        index_of = {ph.name: i for i, ph in enumerate(crp.photos)}
        return _Job(project, where, [index_of[ph.name] for ph in chosen], _options(self))

    def _finish_job(self, context, job) -> set:
        if job.error is not None:
            self.report({'ERROR'}, f"Detect Targets failed: {job.error}")
            return {'CANCELLED'}
        if job.stop or job.result is None:
            self.report({'WARNING'}, "Detect Targets cancelled: nothing was changed")
            return {'CANCELLED'}
        targets, ref = job.result
        crp = _crp(context)
        counts = apply_detection(crp, job.project, job.where, ref)
        self.report({'INFO'}, _summary(counts, ref))
        for pid, why in list(counts["left_out"].items())[:5]:
            self.report({'WARNING'}, f"photo {pid}: {why}")
        return {'FINISHED'}

    def execute(self, context):  # synchronous (scripts, headless, redo)
        try:
            job = self._prepare(context)
        except bridge.ProjectError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        crp = _crp(context)
        worker = threading.Thread(target=job.run, name="crp-detect", daemon=True)
        worker.start()
        for i in job.photos():
            job.queue.put((i, grey_image(crp.photos[job.where[i]].image).copy()))
        worker.join()
        return self._finish_job(context, job)

    def invoke(self, context, event):
        try:
            self._job = self._prepare(context)
        except bridge.ProjectError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        self._todo = self._job.photos()
        self._thread = threading.Thread(target=self._job.run, name="crp-detect", daemon=True)
        self._thread.start()
        self._t0 = time.perf_counter()
        jobs.begin_modal(self, context, POLL_S, _running)
        return {'RUNNING_MODAL'}

    def _status(self, context):
        job = self._job
        context.window_manager.progress_update(int(100 * min(max(job.fraction, 0.0), 1.0)))
        if context.workspace is not None:
            msg = "cancelling..." if job.stop else f"{job.stage} {100 * job.fraction:.0f} %"
            context.workspace.status_text_set(f"Detect Targets: {msg} ({time.perf_counter() - self._t0:.0f} s)"
                                              "  Esc: cancel")

    def modal(self, context, event):
        job = self._job
        if event.type == 'ESC' and event.value == 'PRESS':
            job.stop = True
            if self._todo:  # the worker may be waiting for a photo
                self._todo = []
                job.queue.put(None)
        if event.type == 'TIMER' and self._todo and not job.queue.full():
            # photos are read here, one per tick (bpy data: main thread only), and detected in the thread
            i = self._todo.pop(0)
            try:
                grey = grey_image(_crp(context).photos[job.where[i]].image).copy()
            except ValueError as e:
                self.report({'WARNING'}, str(e))
                grey = None
            job.queue.put((i, grey))
        if self._thread.is_alive():
            if event.type == 'TIMER':
                self._status(context)
            return {'RUNNING_MODAL'}
        return self._done(context)

    def _done(self, context):
        jobs.end_modal(self, context, _running)
        return self._finish_job(context, self._job)

    def cancel(self, context):
        self._job.stop = True
        if self._todo:
            self._job.queue.put(None)
        self._thread.join()
        jobs.end_modal(self, context, _running)


class CRP_OT_load_coded_sample(Operator):
    """Load the coded-target sample (12 rendered photos, no marks), replacing the project; then Detect Targets"""
    bl_idname = "crp.load_coded_sample"
    bl_label = "Load Coded Sample"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return _crp(context) is not None and os.path.exists(os.path.join(CODED_SAMPLE_DIR, "photos.csv"))

    def execute(self, context):
        try:
            P = load_photos_and_cameras(_crp(context), CODED_SAMPLE_DIR)  # read only: nothing is written there
        except bridge.ProjectError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Coded sample: {P.n_photos} photos, no marks; press Detect Targets, then Solve")
        return {'FINISHED'}


def _detected_marks(crp, photo: str, point: str):
    """(photo, mark index) of the detected marks: of one photo (or all), of one point (or all)."""
    for ph in crp.photos:
        if photo and ph.name != photo:
            continue
        for k, m in enumerate(ph.marks):
            if getattr(m, "detected", False) and (not point or m.point == point):
                yield ph, k


class _DetectedMarksOperator:
    """Accept or delete the detected marks of one photo (all when none is named), of one point (all when none)."""
    bl_options = {'REGISTER', 'UNDO'}
    photo: StringProperty(name="Photo", description="Only this photo (empty: all photos)")
    point: StringProperty(name="Point", description="Only this point's marks (empty: all)")

    @classmethod
    def poll(cls, context):
        crp = _crp(context)
        return crp is not None and next(_detected_marks(crp, "", ""), None) is not None

    def execute(self, context):
        chosen = sorted(_detected_marks(_crp(context), self.photo, self.point), key=lambda pk: -pk[1])
        for ph, k in chosen:  # from the end: the indices stay valid when marks are removed
            self.apply(ph, k)
        self.report({'INFO'}, f"{len(chosen)} detected marks {self.done}")
        return {'FINISHED'}


class CRP_OT_detected_accept(_DetectedMarksOperator, Operator):
    """Accept detected marks: they become ordinary marks (of one photo, or of all photos when none is named)"""
    bl_idname = "crp.detected_accept"
    bl_label = "Accept Detected Marks"
    done = "accepted"

    @staticmethod
    def apply(ph, k):
        ph.marks[k].detected = False


class CRP_OT_detected_delete(_DetectedMarksOperator, Operator):
    """Delete detected marks not yet accepted (of one photo, or of all photos when none is named)"""
    bl_idname = "crp.detected_delete"
    bl_label = "Delete Detected Marks"
    done = "deleted"

    @staticmethod
    def apply(ph, k):
        ph.marks.remove(k)
        ph.active_mark_index = min(ph.active_mark_index, len(ph.marks) - 1)


class _TargetsPanel:
    bl_label = "Detect Targets"
    bl_region_type = 'UI'
    bl_category = "Photogrammetry"
    bl_options = {'DEFAULT_CLOSED'}

    @classmethod
    def poll(cls, context):
        return _crp(context) is not None

    def draw(self, context):
        crp = _crp(context)
        layout = self.layout
        row = layout.row(align=True)
        row.operator("crp.detect_targets", text="All Photos", icon='VIEWZOOM').scope = 'ALL'
        row.operator("crp.detect_targets", text="Active Photo").scope = 'ACTIVE'
        if not crp.photos:
            layout.operator("crp.load_coded_sample", icon='FILE_FOLDER')
        n = sum(1 for _ in _detected_marks(crp, "", ""))
        if n:
            layout.label(text=f"{n} detected marks to review")
            row = layout.row(align=True)
            row.operator("crp.detected_accept", text="Accept All", icon='CHECKMARK')
            row.operator("crp.detected_delete", text="Delete All", icon='X')


def _panels():
    """The sub-panel of the Photos panel in both editors (panels.SPACES)."""
    from . import panels
    return [type("CRP_PT_targets" + suffix, (_TargetsPanel, Panel),
                 {"bl_space_type": space, "bl_idname": "CRP_PT_targets" + suffix,
                  "bl_parent_id": "CRP_PT_photos" + suffix}) for space, suffix in panels.SPACES]


_classes = (CRP_OT_detect_targets, CRP_OT_detected_accept, CRP_OT_detected_delete, CRP_OT_load_coded_sample)
_registered = []


def register():
    for name, prop in MARK_PROPS.items():
        setattr(properties.CRP_Mark, name, prop)
    for c in _classes + tuple(_panels()):
        bpy.utils.register_class(c)
        _registered.append(c)


def unregister():
    while _registered:
        bpy.utils.unregister_class(_registered.pop())
    for name in MARK_PROPS:
        if hasattr(properties.CRP_Mark, name):
            delattr(properties.CRP_Mark, name)
