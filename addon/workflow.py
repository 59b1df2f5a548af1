# SPDX-License-Identifier: GPL-3.0-or-later
"""Operators of the guided flow: the buttons the panels' next step points at.

* ``crp.open_marking`` -- a photo in an Image Editor (one is opened beside the
  3D View when there is none) with the Mark Points tool and the sidebar;
* ``crp.camera_set_sensor`` -- pick a camera body or sensor format from a
  searchable list (addon/sensors.py, Blender's camera presets): the pixel
  size follows, nobody types it;
* ``crp.flag_step`` -- the next or previous flagged mark, shown zoomed in;
* ``crp.show_hidden_objects`` / ``crp.frame_result`` -- the scene;
* ``crp.explain`` -- a text button whose tooltip explains a column or a
  number (the UI lists' column heads), shown in full on a click.
"""
from __future__ import annotations

import bpy
from bpy.props import EnumProperty, IntProperty, StringProperty
from bpy.types import Operator

from . import drawing, framing, marking, sensors

#: the explanations of the panels' column heads and figures (crp.explain)
EXPLAIN = {
    "photo_marks": "Marks on this photo (points measured on it)",
    "photo_rms": "RMS of this photo's mark residuals in the last solve, in pixels (measured minus computed)",
    "photo_state": "Oriented by the last solve (tick), or why not (warning: hover the photo's details)",
    "point_rays": "Photos whose marks of this point the last solve used (rays); 2 is the least to position it",
    "point_sigma": "Spatial standard deviation of the solved point, sqrt(sx² + sy² + sz²), in object units"
                   " (scene units, usually m)",
    "mark_xy": "Mark position in pixels: x from the left edge, y from the top edge",
    "mark_v": "Residual of the mark in the last solve, |measured - computed|, in pixels",
    "flag_photo": "Photo and point of the flagged mark (a click shows it, zoomed in)",
    "flag_v": "|v|: the mark's residual against the solution without it, in pixels (how far it is off)",
    "flag_w": "w: the normalised residual, the residual divided by its standard deviation (which depends on"
              " the mark's sigma and on how well the other marks check it). Above 4 the mark is flagged as a"
              " blunder: at most 1 in 15 000 good marks gets there by chance",
    "flag_state": "Left out of the solution (struck out), or kept in because you put it back",
    "sigma0": "σ0: the a-posteriori standard deviation of unit weight. 1 means the residuals are as large as"
              " the marks' sigmas say; 2 means twice as large (the marks are less precise than stated)",
    "rms": "RMS of all mark residuals, in pixels",
    "redundancy": "Redundancy: observations minus unknowns; the larger, the better the solve checks itself",
    "wait": "The time you waited from pressing Solve until the result was on the screen; the backgrounds"
            " are undistorted afterwards in the background",
    "live": "Live solve: after every mark, move or delete the solution is updated from the last one in the"
            " background (milliseconds), without precision and blunder check; Solve does both",
}


class CRP_OT_explain(Operator):
    """Explains a figure of the panel"""
    bl_idname = "crp.explain"
    bl_label = "Explain"
    bl_options = {'INTERNAL'}

    topic: StringProperty()

    @classmethod
    def description(cls, context, props):
        return EXPLAIN.get(props.topic, props.topic)

    def execute(self, context):
        self.report({'INFO'}, EXPLAIN.get(self.topic, self.topic))
        return {'FINISHED'}


def head(layout, text, topic, align='LEFT'):
    """A column head: its tooltip explains the column (crp.explain)."""
    row = layout.row()
    row.alignment = align
    row.operator("crp.explain", text=text, emboss=False).topic = topic
    return row


class CRP_OT_open_marking(Operator):
    """Show a photo in the Image Editor, ready for marking (an Image Editor opens beside the 3D View if there is
    none; the Mark Points tool is picked)"""
    bl_idname = "crp.open_marking"
    bl_label = "Mark Points"
    bl_options = {'REGISTER'}

    photo: StringProperty(name="Photo", description="Empty: the photo the next step names, else the active one")

    @classmethod
    def poll(cls, context):
        crp = getattr(context.scene, "crp", None)
        return crp is not None and len(crp.photos) > 0 and context.window is not None

    def execute(self, context):
        crp = context.scene.crp
        photo = crp.photos.get(self.photo) if self.photo else None
        if photo is None:
            from . import panels
            step = panels.next_step(context)
            photo = crp.photos.get(step.photo) if step.photo else crp.active_photo
        photo = photo or crp.photos[0]
        area = marking.find_image_editor(context, create=True)
        if area is None:
            self.report({'ERROR'}, "no room for an Image Editor in this window")
            return {'CANCELLED'}
        marking.prepare_image_editor(context, area)
        marking.show_photo(context, area, crp, photo)
        crp.active_photo_index = list(crp.photos).index(photo)
        return {'FINISHED'}


def _sensor_items(self, context):
    folders = bpy.utils.preset_paths("camera") if hasattr(bpy.utils, "preset_paths") else []
    items = _sensor_items.cache.get("items")
    if items is None:
        items = [(str(k), name, f"{w:g} x {h:g} mm") for k, (name, w, h) in enumerate(sensors.all_sensors(folders))]
        _sensor_items.cache["items"] = items
        _sensor_items.cache["sizes"] = [(name, w, h) for name, w, h in sensors.all_sensors(folders)]
    return items


_sensor_items.cache = {}


class CRP_OT_camera_set_sensor(Operator):
    """Pick the camera body or the sensor format: the pixel size follows from its size and the image size"""
    bl_idname = "crp.camera_set_sensor"
    bl_label = "Pick Sensor"
    bl_options = {'REGISTER', 'UNDO'}
    bl_property = "sensor"

    camera: StringProperty(name="Camera", description="Empty: the first camera without a sensor, else the active")
    sensor: EnumProperty(name="Sensor", items=_sensor_items)

    @classmethod
    def poll(cls, context):
        crp = getattr(context.scene, "crp", None)
        return crp is not None and len(crp.cameras) > 0

    def invoke(self, context, event):
        context.window_manager.invoke_search_popup(self)
        return {'RUNNING_MODAL'}

    def execute(self, context):
        crp = context.scene.crp
        cam = crp.cameras.get(self.camera) if self.camera else None
        if cam is None:
            cam = next((c for c in crp.cameras if c.get("crp_first_guess") == "guess"), None) or (
                crp.cameras[crp.active_camera_index] if 0 <= crp.active_camera_index < len(crp.cameras)
                else crp.cameras[0])
        _sensor_items(self, context)
        name, w, h = _sensor_items.cache["sizes"][int(self.sensor)]
        set_sensor(cam, name, w, h)
        self.report({'INFO'}, f"camera {cam.name}: {name}, pixel {cam.pixel_mm * 1000:.3f} µm, c {cam.c:.2f} mm")
        from . import live
        live.notify(context)
        return {'FINISHED'}


def set_sensor(cam, name, w_mm, h_mm):
    """A sensor for a crp camera: the pixel pitch; c from the EXIF focal length when known."""
    cam.sensor = name
    cam.pixel_mm = sensors.pixel_mm(w_mm, h_mm, cam.width_px, cam.height_px)
    if cam.exif_focal_mm > 0:
        cam.c = cam.exif_focal_mm
    cam["crp_first_guess"] = "sensor picked"


class CRP_OT_flag_step(Operator):
    """Show the next (or previous) flagged mark, zoomed in"""
    bl_idname = "crp.flag_step"
    bl_label = "Next Flagged Mark"
    bl_options = {'REGISTER'}

    step: IntProperty(default=1)

    @classmethod
    def poll(cls, context):
        crp = getattr(context.scene, "crp", None)
        return crp is not None and len(crp.result.flagged) > 0

    def execute(self, context):
        r = context.scene.crp.result
        r.active_flag_index = (r.active_flag_index + self.step) % len(r.flagged)
        fl = r.flagged[r.active_flag_index]
        return bpy.ops.crp.show_mark(photo=fl.photo, point=fl.point, zoom=4.0)


class CRP_OT_show_hidden_objects(Operator):
    """Show again the objects the add-on hid because they hid the result"""
    bl_idname = "crp.show_hidden_objects"
    bl_label = "Show Hidden Objects"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        crp = getattr(context.scene, "crp", None)
        return crp is not None and len(crp.live.hidden_objects) > 0

    def execute(self, context):
        n = framing.show_hidden(context, context.scene.crp)
        self.report({'INFO'}, f"{n} object(s) shown again")
        return {'FINISHED'}


class CRP_OT_frame_result(Operator):
    """Turn the 3D View to hold the solved points and cameras"""
    bl_idname = "crp.frame_result"
    bl_label = "Frame Result"
    bl_options = {'REGISTER'}

    @classmethod
    def poll(cls, context):
        crp = getattr(context.scene, "crp", None)
        return crp is not None and any(ph.oriented for ph in crp.photos)

    def execute(self, context):
        n = framing.frame_views(context, context.scene.crp)
        drawing.tag_redraw_image_editors(context)
        return {'FINISHED'} if n else {'CANCELLED'}


classes = (CRP_OT_explain, CRP_OT_open_marking, CRP_OT_camera_set_sensor, CRP_OT_flag_step,
           CRP_OT_show_hidden_objects, CRP_OT_frame_result)


register, unregister = bpy.utils.register_classes_factory(classes)
