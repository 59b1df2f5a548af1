# SPDX-License-Identifier: GPL-3.0-or-later
"""File > Import / Export entries for other programs' files and the camera library.

Import: PhotoModeler's table exports, DBAT script projects, JAICOV / AICON
projects, camera calibration files (what an importer assumed is reported).  Export: a COLMAP model with undistorted photos, the points with their
precisions as CSV, a camera calibration file, the HTML report.  Everything
goes through the bridge to ``solver.io.text`` and ``solver.io.report``; a bad file
is reported with its name, line and column and changes nothing.
"""
from __future__ import annotations

import glob
import os

import bpy
import numpy as np
from bpy.props import BoolProperty, CollectionProperty, EnumProperty, FloatProperty, IntProperty, StringProperty
from bpy.types import Operator, OperatorFileListElement

from . import bridge
from .operators import FileBrowserOperator, attach_images, user_message

try:
    from .preferences import prefs
except ImportError:  # pragma: no cover - preferences not registered
    def prefs(context=None):
        return None


def _crp(context):
    return context.scene.crp


def _fmt(name):
    """A solver format module (solver.io), through the bridge."""
    return getattr(bridge, name)


def _replace_project(op, context, project, what):
    crp = _crp(context)
    bridge.scene_from_project(crp, project)
    attach_images(crp)
    for note in getattr(project, "notes", []):  # what the importer assumed where the files did not say
        op.report({'INFO'}, f"{what}: {note}")
    op.report({'INFO'}, f"Imported {what}: {len(project.cameras)} camera(s), {project.n_photos} photos, "
              f"{project.n_points} points, {len(project.marks)} marks, {len(project.control)} control points")


def _sibling(path, words):
    """A file beside ``path`` whose name contains one of ``words`` (PhotoModeler's naming)."""
    folder = os.path.dirname(path)
    stem = os.path.basename(path).lower()
    prefix = stem.split("2dpts")[0] if "2dpts" in stem else ""
    best = None
    for cand in sorted(glob.glob(os.path.join(folder, "*"))):
        low = os.path.basename(cand).lower()
        if cand == path or not any(w in low for w in words):
            continue
        if best is None or (prefix and low.startswith(prefix)):
            best = cand
    return best or ""


_ENUM_CACHE = {}  # Blender needs the strings of dynamic enum items to stay alive


def _library_items(self, context):
    p = prefs(context)
    items = [("", "(none)", "No library camera")]
    if p is not None:
        items += [(c.name, c.name, f"{c.width_px} x {c.height_px} px, c = {c.c:.4f} mm") for c in p.cameras]
    _ENUM_CACHE["library"] = items
    return items


def _library_camera(context, name, cam_id="1"):
    p = prefs(context)
    lib = p.cameras.get(name) if (p is not None and name) else None
    if lib is None:
        return None
    Camera = bridge.Camera
    return Camera(cam_id, lib.width_px, lib.height_px, lib.pixel_mm, np.array(lib.params(), float), ())


# -- import ----------------------------------------------------------------------------------------
class CRP_OT_import_photomodeler(FileBrowserOperator, Operator):
    """Import PhotoModeler's 2D (and 3D) point tables, control file and status report, replacing the current project"""
    bl_idname = "crp.import_photomodeler"
    bl_label = "Import PhotoModeler Tables"
    bl_options = {'REGISTER', 'UNDO'}

    filepath: StringProperty(subtype='FILE_PATH', description="PhotoModeler's 2D point table (one row per mark)")
    files: CollectionProperty(type=OperatorFileListElement, options={'HIDDEN', 'SKIP_SAVE'},
                              description="Several 2D tables of one project (e.g. SmartPoints and control marks)")
    directory: StringProperty(subtype='DIR_PATH', options={'HIDDEN', 'SKIP_SAVE'})
    filter_glob: StringProperty(default="*.txt;*.csv", options={'HIDDEN'})
    find_siblings: BoolProperty(name="Find the other files", default=True,
                                description="Look beside the 2D table for the 3D table (*3dpts*), the report"
                                " (*pmreport*) and the control file (ctrlpts*)")
    points3d: StringProperty(name="3D table", subtype='FILE_PATH', description="Control points from its Control rows")
    control: StringProperty(name="Control file", subtype='FILE_PATH',
                            description="id, name, X, Y, Z[, sX, sY, sZ]; overrides the 3D table's control")
    report_file: StringProperty(name="Status report", subtype='FILE_PATH',
                                description="Photo names, image size and (if listed) the calibration")
    camera_file: StringProperty(name="Camera file", subtype='FILE_PATH',
                                description="A camera calibration (.json) or PhotoModeler export through DBAT's"
                                " template (camera on its 4th line)")
    library_camera: EnumProperty(name="Library camera", items=_library_items,
                                 description="A calibrated camera from the add-on's camera library")
    width_px: IntProperty(name="Width (px)", default=0, min=0, description="Manual camera: 0 = not given")
    height_px: IntProperty(name="Height (px)", default=0, min=0)
    focal_mm: FloatProperty(name="Focal length (mm)", default=0.0, min=0.0, precision=4)
    format_w_mm: FloatProperty(name="Format width (mm)", default=0.0, min=0.0, precision=5)
    format_h_mm: FloatProperty(name="Format height (mm)", default=0.0, min=0.0, precision=5)
    sigma_px: FloatProperty(name="Mark sigma (px)", default=0.0, min=0.0, precision=3,
                            description="0 = from each mark's type: 0.1 px for PhotoModeler's sub-pixel markers,"
                            " 1 px for the others (Non-sub-pixel, manual, SmartPoints)")
    images_dir: StringProperty(name="Photos folder", subtype='DIR_PATH',
                               description="Where the photo files are (default: beside the tables)")

    def _camera(self, context, pm):
        if self.camera_file:
            path = bpy.path.abspath(self.camera_file)
            if path.lower().endswith(".json"):
                return _fmt("calibration").load_camera(path, "1")
            return pm.read_pm_export_camera(path)
        cam = _library_camera(context, self.library_camera)
        if cam is not None:
            return cam
        if self.focal_mm > 0 and self.width_px > 0 and self.height_px > 0 and (self.format_w_mm or self.format_h_mm):
            return pm.pm_camera(self.width_px, self.height_px, self.focal_mm, None,
                                (self.format_w_mm or None, self.format_h_mm or None))
        return None

    def execute(self, context):
        pm = _fmt("photomodeler")
        path = bpy.path.abspath(self.filepath)
        tables = [os.path.join(bpy.path.abspath(self.directory), f.name) for f in self.files if f.name]
        tables = tables if len(tables) > 1 else [path]
        p3, ctrl, rep = (bpy.path.abspath(p) if p else "" for p in (self.points3d, self.control, self.report_file))
        if self.find_siblings:
            p3 = p3 or _sibling(path, ("3dpts", "3d points", "3dpoints"))
            rep = rep or _sibling(path, ("pmreport", "report"))
            ctrl = ctrl or _sibling(path, ("ctrlpts", "control"))
        try:
            project = pm.read_photomodeler(tables, p3 or None, ctrl or None, rep or None, self._camera(context, pm),
                                           sigma_px=self.sigma_px or None,
                                           images_dir=bpy.path.abspath(self.images_dir) if self.images_dir else None)
        except Exception as e:  # noqa: BLE001 - reported, nothing was changed
            self.report({'ERROR'}, user_message(e))
            return {'CANCELLED'}
        _replace_project(self, context, project, os.path.basename(path))
        return {'FINISHED'}


class _ImportFile(FileBrowserOperator):
    """A file import: the file browser, then ``read(path)`` -> Project replaces the project
    whole, or the error is reported and nothing changes."""

    def execute(self, context):
        path = bpy.path.abspath(self.filepath)
        try:
            project = self.read(path)
        except Exception as e:  # noqa: BLE001 - reported, nothing was changed
            self.report({'ERROR'}, user_message(e))
            return {'CANCELLED'}
        _replace_project(self, context, project, os.path.basename(path))
        return {'FINISHED'}


class CRP_OT_import_dbat(_ImportFile, Operator):
    """Import a DBAT script project (XML with its mark, image and control lists), replacing the current project"""
    bl_idname = "crp.import_dbat"
    bl_label = "Import DBAT Script"
    bl_options = {'REGISTER', 'UNDO'}

    filepath: StringProperty(subtype='FILE_PATH')
    filter_glob: StringProperty(default="*.xml", options={'HIDDEN'})
    images_dir: StringProperty(name="Photos folder", subtype='DIR_PATH',
                               description="Where to look for photos that are not where the script says")
    dbat_dir: StringProperty(name="DBAT folder", subtype='DIR_PATH', description="For $DBAT in the script's paths")

    def read(self, path):
        return _fmt("dbat").read_dbat(path, dbat_dir=bpy.path.abspath(self.dbat_dir) if self.dbat_dir else None,
                                      images_dir=bpy.path.abspath(self.images_dir) if self.images_dir else None)


class CRP_OT_import_jaicov(_ImportFile, Operator):
    """Import a JAICOV / AICON 3D Studio project (.ior .eor .obc .phc .scale of one name), replacing the current
    project"""
    bl_idname = "crp.import_jaicov"
    bl_label = "Import JAICOV / AICON Project"
    bl_options = {'REGISTER', 'UNDO'}

    filepath: StringProperty(subtype='FILE_PATH')
    filter_glob: StringProperty(default="*.ior;*.eor;*.obc;*.phc;*.scale", options={'HIDDEN'})
    sigma_mm: FloatProperty(name="Mark sigma (mm)", default=0.0, min=0.0, precision=5,
                            description="0 = each mark's sqrt(sx sy) from the .phc, as JAICOV weighs them;"
                            " AICON's a-priori is 0.0005 mm")

    def read(self, path):
        return _fmt("jaicov").read_jaicov(path, sigma_mm=self.sigma_mm or None)


class CRP_OT_import_calibration(Operator):
    """Load a camera calibration file into a scene camera (all parameters fixed) or into the camera library"""
    bl_idname = "crp.import_calibration"
    bl_label = "Import Camera Calibration"
    bl_options = {'REGISTER', 'UNDO'}

    filepath: StringProperty(subtype='FILE_PATH')
    filter_glob: StringProperty(default="*.json", options={'HIDDEN'})
    target: EnumProperty(name="Into", items=(('CAMERA', "Active camera", "Set the active scene camera, all fixed"),
                                             ('NEW', "New camera", "Add a scene camera"),
                                             ('LIBRARY', "Camera library", "Add to the add-on's camera library")),
                         default='CAMERA')

    def invoke(self, context, event):
        if not len(_crp(context).cameras):
            self.target = 'NEW'
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def execute(self, context):
        calib = _fmt("calibration")
        path = bpy.path.abspath(self.filepath)
        try:
            data = calib.read_calibration(path)
        except Exception as e:  # noqa: BLE001 - reported, nothing was changed
            self.report({'ERROR'}, user_message(e))
            return {'CANCELLED'}
        cam = calib.camera_from_calibration(data)
        name = data["camera"].get("name") or os.path.splitext(os.path.basename(path))[0]
        values = dict(zip(bridge.PARAM_NAMES, (float(v) for v in cam.params)))
        if self.target == 'LIBRARY':
            p = prefs(context)
            if p is None:
                self.report({'ERROR'}, "The camera library needs the installed extension (its preferences)")
                return {'CANCELLED'}
            item = p.cameras.get(name) or p.cameras.add()
            item.name = name
            item.width_px, item.height_px = cam.width_px, cam.height_px
            bridge.set_double(item, "pixel_mm", cam.pixel_mm)
            for n, v in values.items():
                bridge.set_double(item, n, v)
            item.note = str(data.get("source", {}).get("note", os.path.basename(path)))
            self.report({'INFO'}, f"Camera {name!r} is in the library")
            return {'FINISHED'}
        crp = _crp(context)
        if self.target == 'NEW' or not (0 <= crp.active_camera_index < len(crp.cameras)):
            target = crp.cameras.add()
            target.name = name
            crp.active_camera_index = len(crp.cameras) - 1
        else:
            target = crp.cameras[crp.active_camera_index]
        if len(crp.photos) and (target.width_px, target.height_px) != (cam.width_px, cam.height_px) and \
                any(ph.camera == target.name for ph in crp.photos):
            self.report({'WARNING'}, f"{os.path.basename(path)} is for {cam.width_px} x {cam.height_px} px photos;"
                        f" camera {target.name!r} had {target.width_px} x {target.height_px} px")
        target.width_px, target.height_px = cam.width_px, cam.height_px
        bridge.set_double(target, "pixel_mm", cam.pixel_mm)
        for n, v in values.items():
            bridge.set_double(target, n, v)
            setattr(target, "est_" + n, False)
        target.solved = False
        self.report({'INFO'}, f"Camera {target.name!r} set from {os.path.basename(path)} (calibrated, all fixed)")
        return {'FINISHED'}


# -- export ----------------------------------------------------------------------------------------
def _has_result(context):
    crp = getattr(context.scene, "crp", None)
    return crp is not None and crp.result.valid


def _result(op, context):
    try:
        return bridge.result_from_scene(_crp(context))
    except bridge.ProjectError as e:
        op.report({'ERROR'}, str(e))
        return None


class _OfTheResult:
    """Mix-in of an export of the last solve: available once there is one."""

    @classmethod
    def poll(cls, context):
        return _has_result(context)


class _ExportFile:
    filepath: StringProperty(subtype='FILE_PATH')

    def invoke(self, context, event):
        if not self.filepath:
            blend = bpy.data.filepath
            base = os.path.splitext(blend)[0] if blend else os.path.join(os.path.expanduser("~"), "photogrammetry")
            self.filepath = base + self.suffix + self.ext
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def _path(self):
        path = bpy.path.abspath(self.filepath)
        return path if path.lower().endswith(self.ext) else path + self.ext


class _ExportResult(_OfTheResult, _ExportFile):
    """An export of the last solve into one file: ``write(result, path)`` writes it and returns
    what to report; a file that cannot be written is reported with its path."""

    def execute(self, context):
        r = _result(self, context)
        if r is None:
            return {'CANCELLED'}
        path = self._path()
        try:
            message = self.write(r, path)
        except OSError as e:
            self.report({'ERROR'}, f"{path}: {e.strerror}")
            return {'CANCELLED'}
        self.report({'INFO'}, message)
        return {'FINISHED'}


class CRP_OT_export_report(_ExportResult, Operator):
    """Write a readable HTML report of the last solve (summary, calibration, residual plots, ...)"""
    bl_idname = "crp.export_report"
    bl_label = "Export Report (HTML)"
    ext, suffix = ".html", "-report"
    filter_glob: StringProperty(default="*.html", options={'HIDDEN'})

    def write(self, r, path):
        bridge.write_report(r, path)
        return f"Wrote the report {os.path.basename(path)}"


class CRP_OT_export_points_csv(_ExportResult, Operator):
    """Write the solved points with their precisions as CSV"""
    bl_idname = "crp.export_points_csv"
    bl_label = "Export Points (CSV)"
    ext, suffix = ".csv", "-points"
    filter_glob: StringProperty(default="*.csv", options={'HIDDEN'})

    def write(self, r, path):
        n = _fmt("points_csv").write_points_csv(r, path)
        return f"Wrote {n} points to {os.path.basename(path)}"


def _camera_items(self, context):
    items = [(c.name, c.name, "") for c in _crp(context).cameras] or [("", "(no camera)", "")]
    _ENUM_CACHE["cameras"] = items
    return items


class CRP_OT_export_calibration(_ExportFile, Operator):
    """Write a camera's calibration (solved values, precisions, correlations) as a calibration file"""
    bl_idname = "crp.export_calibration"
    bl_label = "Export Camera Calibration"
    ext, suffix = ".json", "-camera"
    filter_glob: StringProperty(default="*.json", options={'HIDDEN'})
    camera: EnumProperty(name="Camera", items=_camera_items)
    add_to_library: BoolProperty(name="Also add to the camera library", default=False)

    @classmethod
    def poll(cls, context):
        return len(_crp(context).cameras) > 0

    def execute(self, context):
        crp = _crp(context)
        calib = _fmt("calibration")
        cam_props = crp.cameras.get(self.camera) or crp.cameras[max(0, crp.active_camera_index)]
        data = None
        if crp.result.valid:
            try:
                r = bridge.result_from_scene(crp)
                k = next((k for k, c in enumerate(r.project.cameras) if c.id == cam_props.name), None)
                if k is not None:
                    data = calib.calibration_from_result(r, k, name=cam_props.name)
            except bridge.ProjectError:
                data = None
        if data is None:  # no solve: the camera's values as they are
            data = calib.calibration_dict(bridge.camera_model(cam_props), name=cam_props.name,
                                          note="values entered or imported, not solved")
        path = self._path()
        try:
            calib.write_calibration(path, data)
        except OSError as e:
            self.report({'ERROR'}, f"{path}: {e.strerror}")
            return {'CANCELLED'}
        if self.add_to_library:
            p = prefs(context)
            if p is None:
                self.report({'WARNING'}, "The camera library needs the installed extension; not added")
            else:
                item = p.cameras.get(cam_props.name) or p.cameras.add()
                item.name = cam_props.name
                item.copy_from(cam_props)
                item.note = os.path.basename(path)
        self.report({'INFO'}, f"Wrote the calibration of {cam_props.name!r} to {os.path.basename(path)}")
        return {'FINISHED'}


def _blender_reader(path):
    """A photo as uint8 (h, w, 3) through Blender's image API (rows top-down)."""
    before = {i.name for i in bpy.data.images}
    try:
        img = bpy.data.images.load(path, check_existing=True)
    except RuntimeError as e:
        raise bridge.ProjectError(f"{os.path.basename(path)}: cannot be read ({e})") from None
    try:
        w, h = img.size
        ch = img.channels
        if w == 0 or h == 0:
            raise bridge.ProjectError(f"{os.path.basename(path)}: not an image Blender can read")
        px = np.empty(w * h * ch, np.float32)
        img.pixels.foreach_get(px)
        a = px.reshape(h, w, ch)[::-1, :, :min(3, ch)]
        return np.clip(a * 255.0 + 0.5, 0, 255).astype(np.uint8)
    finally:
        if img.name not in before:
            bpy.data.images.remove(img)


class CRP_OT_export_colmap(_OfTheResult, FileBrowserOperator, Operator):
    """Write a COLMAP text model (cameras, images, points) with the photos undistorted to pinhole,
    for COLMAP, OpenMVS, Gaussian splatting and NeRF tools"""
    bl_idname = "crp.export_colmap"
    bl_label = "Export COLMAP Model"

    directory: StringProperty(subtype='DIR_PATH')
    write_images: BoolProperty(name="Undistorted photos", default=True,
                               description="Write the photos undistorted to the pinhole cameras (images/*.png)")

    def execute(self, context):
        r = _result(self, context)
        if r is None:
            return {'CANCELLED'}
        folder = bpy.path.abspath(self.directory)
        wm = context.window_manager
        wm.progress_begin(0, 1)
        try:
            info = _fmt("colmap").write_colmap(r, folder, images=self.write_images, reader=_blender_reader,
                                               progress=lambda f: wm.progress_update(f))
        except (bridge.ProjectError, OSError) as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        finally:
            wm.progress_end()
        for pid, why in list(info["skipped"].items())[:5]:
            self.report({'WARNING'}, f"photo {pid}: {why}")
        self.report({'INFO'}, f"Wrote the COLMAP model ({info['cameras']} cameras, {info['points']} points,"
                    f" {info['images']} undistorted photos) to {folder}")
        return {'FINISHED'}


# -- menus -----------------------------------------------------------------------------------------
#: the File > Import and File > Export entries: (operator, menu text); the project tables' operators
#: live in operators.py and are left out when that module is not registered
IMPORT_ENTRIES = (("crp.import_tables", "Photogrammetry Project Tables (folder)"),
                  (CRP_OT_import_photomodeler.bl_idname, "PhotoModeler Tables (.txt)"),
                  (CRP_OT_import_dbat.bl_idname, "DBAT Script (.xml)"),
                  (CRP_OT_import_jaicov.bl_idname, "JAICOV / AICON Project (.ior .phc ...)"),
                  (CRP_OT_import_calibration.bl_idname, "Camera Calibration (.json)"))
EXPORT_ENTRIES = (("crp.export_tables", "Photogrammetry Project Tables (folder)"),
                  (CRP_OT_export_colmap.bl_idname, "COLMAP Model, Undistorted (folder)"),
                  (CRP_OT_export_points_csv.bl_idname, "Photogrammetry Points (.csv)"),
                  (CRP_OT_export_calibration.bl_idname, "Camera Calibration (.json)"),
                  (CRP_OT_export_report.bl_idname, "Photogrammetry Report (.html)"))


def _menu_entries(layout, entries):
    layout.separator()
    for idname, text in entries:
        if hasattr(bpy.types, idname.replace("crp.", "CRP_OT_", 1)):  # registered
            layout.operator(idname, text=text)


def menu_import(self, context):
    _menu_entries(self.layout, IMPORT_ENTRIES)


def menu_export(self, context):
    _menu_entries(self.layout, EXPORT_ENTRIES)


classes = (CRP_OT_import_photomodeler, CRP_OT_import_dbat, CRP_OT_import_jaicov, CRP_OT_import_calibration, CRP_OT_export_report,
           CRP_OT_export_points_csv, CRP_OT_export_calibration, CRP_OT_export_colmap)


def register():
    for c in classes:
        bpy.utils.register_class(c)
    bpy.types.TOPBAR_MT_file_import.append(menu_import)
    bpy.types.TOPBAR_MT_file_export.append(menu_export)


def unregister():
    bpy.types.TOPBAR_MT_file_export.remove(menu_export)
    bpy.types.TOPBAR_MT_file_import.remove(menu_import)
    for c in reversed(classes):
        bpy.utils.unregister_class(c)
