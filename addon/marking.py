# SPDX-License-Identifier: GPL-3.0-or-later
"""The marking tool in the Image Editor, and the operators behind it.

The tool ("Mark Points", in the Image Editor's toolbar in View mode) binds
only what it needs; everything else (wheel and Ctrl+MMB zoom, MMB pan,
numpad zoom, Home) passes through to the editor as usual.

* click: on a mark: select it (its point becomes the active point) and drag
  it (Shift while dragging: ten times finer); on a predicted point: accept
  it (a mark of that point where it was predicted, refined if asked);
  elsewhere: a new mark, named by the tool's naming rule (the active point
  when it is not yet marked on this photo, else the next free name; or
  always the next free name; or always the active point);
* Ctrl+click: a new mark with the next free name, whatever is under the cursor;
* X / Delete: delete the mark under the cursor (or the active mark);
* F2: rename the mark under the cursor (or the active mark);
* R: refine the mark under the cursor (or the active mark) on a circular
  target or a corner (solver.sensor.targets).

Clicks are converted from region to pixel coordinates in floating point
(addon/viewmath.py), so at high zoom a mark is placed to a fraction of a pixel.
Operators that change marks take the photo and point by name and also run
from scripts and headless (``crp.mark_add``, ``crp.mark_delete``,
``crp.mark_rename``, ``crp.mark_refine``, ``crp.show_mark``).
"""
from __future__ import annotations


import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, FloatProperty, PointerProperty, StringProperty
from bpy.types import Operator, PropertyGroup, WorkSpaceTool

from . import bridge, drawing, viewmath
from .precision import set_double

REFINE_ITEMS = (
    ('NONE', "None", "Keep the mark where it was clicked"),
    ('BLOB', "Circular target", "Centre of the bright or dark circular target under the mark (ellipse fit)"),
    ('BRIGHT', "Bright target", "Centre of the bright circular target under the mark"),
    ('DARK', "Dark target", "Centre of the dark circular target under the mark"),
    ('CORNER', "Corner", "The corner or line crossing under the mark (Förstner operator)"),
)


class CRP_MarkingSettings(PropertyGroup):
    """Settings of the marking tool (``scene.crp_marking``)."""
    naming: EnumProperty(name="Name", description="Which point a new mark measures", items=(
        ('AUTO', "Active, else next", "The active point when it is not yet marked on this photo, else the next"
         " free name"),
        ('NEXT', "Next free", "Always a new point with the next free name"),
        ('ACTIVE', "Active point", "Always the active point (moves its mark when it is already on this photo)"),
    ), default='AUTO')
    refine: EnumProperty(name="Refine", description="Sub-pixel refinement of each new mark",
                         items=REFINE_ITEMS, default='NONE')
    refine_radius: FloatProperty(name="Search radius (px)", default=12.0, min=3.0, soft_max=100.0,
                                 description="Image pixels around the click searched by the refinement")
    pick_radius: FloatProperty(name="Pick radius", default=10.0, min=2.0, soft_max=40.0,
                               description="Screen pixels within which a click picks a mark or a prediction")
    accept_predictions: BoolProperty(name="Accept predictions", default=True,
                                     description="A click on a predicted point marks that point")


# -- helpers -------------------------------------------------------------------------------------
def _photo(crp, name):
    ph = crp.photos.get(name) if name else None
    return ph if ph is not None else crp.active_photo


def _set_active_photo(crp, photo):
    for i, p in enumerate(crp.photos):
        if p == photo:
            crp.active_photo_index = i
            return


def set_active_point(crp, name):
    """Make ``name`` the active point (adding it to the points list if needed)."""
    if not name:
        return
    k = crp.points.find(name)
    if k < 0:
        crp.points.add().name = name
        k = len(crp.points) - 1
    crp.active_point_index = k


def _settings(context):
    return getattr(context.scene, "crp_marking", None)


_grey_cache = {}


@bpy.app.handlers.persistent
def _clear_grey_cache(*_args):
    _grey_cache.clear()


def grey_image(image):
    """The image as a (h, w) float32 grey array, rows top-down (pixel frame), cached."""
    key = (image.as_pointer(), image.name, image.filepath, tuple(image.size), image.is_dirty)
    hit = _grey_cache.get(image.name)
    if hit is not None and hit[0] == key:
        return hit[1]
    w, h = image.size
    ch = image.channels
    if w == 0 or h == 0:
        raise ValueError(f"image {image.name!r} has no pixels (file not found?)")
    buf = np.empty(w * h * ch, np.float32)
    image.pixels.foreach_get(buf)
    a = buf.reshape(h, w, ch)[::-1]  # Blender's rows go bottom-up
    grey = a[..., :3].mean(axis=-1) if ch >= 3 else a[..., 0]
    _grey_cache.clear()  # one photo at a time: photos are big
    _grey_cache[image.name] = (key, np.ascontiguousarray(grey, np.float32))
    return _grey_cache[image.name][1]


def refine_position(crp, photo, xy_px, kind, radius_px):
    """Refined (x, y) in the photo's pixel frame, or raises ValueError with the reason."""
    image = photo.image
    if image is None:
        raise ValueError(f"photo {photo.name} has no image to refine on")
    grey = grey_image(image)
    size = drawing.photo_size(crp, photo)
    sx, sy = grey.shape[1] / size[0], grey.shape[0] / size[1]  # an image smaller than the camera frame
    kinds = {'BLOB': "blob", 'BRIGHT': "bright", 'DARK': "dark", 'CORNER': "corner"}
    res = bridge.targets.refine(grey, (xy_px[0] * sx, xy_px[1] * sy), kinds[kind], radius_px=radius_px * sx)
    if not res.ok:
        raise ValueError(f"photo {photo.name}: {res.message}")
    return float(res.xy_px[0] / sx), float(res.xy_px[1] / sy)


def add_mark(crp, photo, point, x, y, sigma=None):
    """Add (or move, when the point is already marked here) the mark of ``point``; returns its index."""
    k = photo.find_mark(point)
    if k < 0:
        m = photo.marks.add()
        m.point = point
        set_double(m, "sigma_px", sigma if sigma is not None else crp.settings.default_sigma_px)
        k = len(photo.marks) - 1
    m = photo.marks[k]
    m.set_xy(x, y)
    m.has_residual = False
    m.flagged = False
    photo.active_mark_index = k
    set_active_point(crp, point)
    return k


def _editor_state(context):
    """(crp, photo, ViewMap) for the Image Editor under the mouse, or None."""
    space = context.space_data
    crp = getattr(context.scene, "crp", None)
    if crp is None or space is None or space.type != 'IMAGE_EDITOR' or context.region is None:
        return None
    photo = drawing.photo_for_image(crp, space.image)
    if photo is None:
        return None
    vm = drawing.view_map(context.region, drawing.photo_size(crp, photo, space.image))
    return crp, photo, vm


def _mark_under_cursor(photo, vm, cursor, radius):
    if not len(photo.marks):
        return -1
    xy = np.array([m.xy() for m in photo.marks], float)
    return viewmath.nearest(vm.px_to_region(xy), cursor, radius)


def _ui_scale(context):
    return context.preferences.system.ui_scale


def _redraw(context):
    drawing.tag_redraw_image_editors(context)


# -- operators that run anywhere (also headless) ---------------------------------------------------
class CRP_OT_mark_add(Operator):
    """Mark a point on a photo at a pixel position (pixel frame: origin top-left, y down)"""
    bl_idname = "crp.mark_add"
    bl_label = "Add Mark"
    bl_options = {'REGISTER', 'UNDO'}

    photo: StringProperty(name="Photo", description="Photo name (empty: the active photo)")
    point: StringProperty(name="Point", description="Point name (empty: by the marking tool's naming rule)")
    x_px: FloatProperty(name="x (px)", precision=3)
    y_px: FloatProperty(name="y (px)", precision=3)
    refine: EnumProperty(name="Refine", items=REFINE_ITEMS, default='NONE')
    refine_radius: FloatProperty(name="Search radius (px)", default=12.0, min=3.0)

    @classmethod
    def poll(cls, context):
        crp = getattr(context.scene, "crp", None)
        return crp is not None and len(crp.photos) > 0

    def execute(self, context):
        crp = context.scene.crp
        photo = _photo(crp, self.photo)
        if photo is None:
            self.report({'ERROR'}, f"no photo {self.photo!r}")
            return {'CANCELLED'}
        w, h = drawing.photo_size(crp, photo)
        if not (0 <= self.x_px <= w and 0 <= self.y_px <= h):
            self.report({'ERROR'}, f"({self.x_px:.1f}, {self.y_px:.1f}) is outside photo {photo.name} ({w} x {h})")
            return {'CANCELLED'}
        point = self.point.strip()
        if not point:
            ms = _settings(context)
            point = viewmath.choose_point_name(ms.naming if ms else 'AUTO', drawing.active_point_name(crp),
                                               [m.point for m in photo.marks], crp.next_point_name())
        x, y = self.x_px, self.y_px
        if self.refine != 'NONE':
            try:
                x, y = refine_position(crp, photo, (x, y), self.refine, self.refine_radius)
            except ValueError as e:
                self.report({'WARNING'}, f"{e}; kept the clicked position")
        add_mark(crp, photo, point, x, y)
        _set_active_photo(crp, photo)
        _redraw(context)
        return {'FINISHED'}


class CRP_OT_mark_delete(Operator):
    """Delete a mark (the one under the cursor, or the active mark of the photo)"""
    bl_idname = "crp.mark_delete"
    bl_label = "Delete Mark"
    bl_options = {'REGISTER', 'UNDO'}

    photo: StringProperty(name="Photo")
    point: StringProperty(name="Point", description="Point whose mark to delete (empty: the active mark)")

    @classmethod
    def poll(cls, context):
        return getattr(context.scene, "crp", None) is not None

    def invoke(self, context, event):
        st = _editor_state(context)
        if st is not None:
            crp, photo, vm = st
            ms = _settings(context)
            k = _mark_under_cursor(photo, vm, (event.mouse_region_x, event.mouse_region_y),
                                   (ms.pick_radius if ms else 10) * _ui_scale(context))
            self.photo = photo.name
            if k >= 0:
                self.point = photo.marks[k].point
        return self.execute(context)

    def execute(self, context):
        crp = context.scene.crp
        photo = _photo(crp, self.photo)
        if photo is None:
            self.report({'ERROR'}, "no photo")
            return {'CANCELLED'}
        k = photo.find_mark(self.point) if self.point else photo.active_mark_index
        if not 0 <= k < len(photo.marks):
            self.report({'WARNING'}, f"no mark to delete on photo {photo.name}")
            return {'CANCELLED'}
        name = photo.marks[k].point
        photo.marks.remove(k)
        photo.active_mark_index = min(k, len(photo.marks) - 1)
        self.report({'INFO'}, f"deleted the mark of point {name} on photo {photo.name}")
        _redraw(context)
        return {'FINISHED'}


class CRP_OT_mark_rename(Operator):
    """Give a mark another point name (e.g. the point picked in the list)"""
    bl_idname = "crp.mark_rename"
    bl_label = "Rename Mark"
    bl_options = {'REGISTER', 'UNDO'}

    photo: StringProperty(name="Photo")
    point: StringProperty(name="Mark of point", description="Current point name (empty: the active mark)")
    new_name: StringProperty(name="New point name")

    @classmethod
    def poll(cls, context):
        return getattr(context.scene, "crp", None) is not None

    def invoke(self, context, event):
        st = _editor_state(context)
        if st is not None:
            crp, photo, vm = st
            ms = _settings(context)
            k = _mark_under_cursor(photo, vm, (event.mouse_region_x, event.mouse_region_y),
                                   (ms.pick_radius if ms else 10) * _ui_scale(context))
            self.photo = photo.name
            if k < 0:
                k = photo.active_mark_index
            if 0 <= k < len(photo.marks):
                self.point = photo.marks[k].point
        if not self.new_name:
            self.new_name = drawing.active_point_name(context.scene.crp) or self.point
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        crp = context.scene.crp
        photo = _photo(crp, self.photo)
        if photo is None:
            self.report({'ERROR'}, "no photo")
            return {'CANCELLED'}
        k = photo.find_mark(self.point) if self.point else photo.active_mark_index
        new = self.new_name.strip()
        if not 0 <= k < len(photo.marks) or not new:
            self.report({'WARNING'}, "no mark or no new name")
            return {'CANCELLED'}
        other = photo.find_mark(new)
        if other >= 0 and other != k:
            self.report({'ERROR'}, f"point {new} is already marked on photo {photo.name}: delete that mark first")
            return {'CANCELLED'}
        photo.marks[k].point = new
        photo.marks[k].has_residual = photo.marks[k].flagged = False
        photo.active_mark_index = k
        set_active_point(crp, new)
        _redraw(context)
        return {'FINISHED'}


class CRP_OT_mark_refine(Operator):
    """Move a mark to the sub-pixel centre of the circular target or the corner under it"""
    bl_idname = "crp.mark_refine"
    bl_label = "Refine Mark"
    bl_options = {'REGISTER', 'UNDO'}

    photo: StringProperty(name="Photo")
    point: StringProperty(name="Point", description="Mark to refine (empty: the active mark)")
    all_marks: BoolProperty(name="All marks of the photo", default=False)
    kind: EnumProperty(name="Target", items=REFINE_ITEMS[1:], default='BLOB')
    radius: FloatProperty(name="Search radius (px)", default=12.0, min=3.0)

    @classmethod
    def poll(cls, context):
        return getattr(context.scene, "crp", None) is not None

    def invoke(self, context, event):
        ms = _settings(context)
        if ms is not None:
            if ms.refine != 'NONE':
                self.kind = ms.refine
            self.radius = ms.refine_radius
        st = _editor_state(context)
        if st is not None and not self.all_marks:
            crp, photo, vm = st
            k = _mark_under_cursor(photo, vm, (event.mouse_region_x, event.mouse_region_y),
                                   (ms.pick_radius if ms else 10) * _ui_scale(context))
            self.photo = photo.name
            if k >= 0:
                self.point = photo.marks[k].point
        return self.execute(context)

    def execute(self, context):
        crp = context.scene.crp
        photo = _photo(crp, self.photo)
        if photo is None:
            self.report({'ERROR'}, "no photo")
            return {'CANCELLED'}
        if self.all_marks:
            ks = range(len(photo.marks))
        else:
            k = photo.find_mark(self.point) if self.point else photo.active_mark_index
            if not 0 <= k < len(photo.marks):
                self.report({'WARNING'}, f"no mark to refine on photo {photo.name}")
                return {'CANCELLED'}
            ks = [k]
        moved, failed, shift = 0, [], []
        for k in ks:
            m = photo.marks[k]
            try:
                x, y = refine_position(crp, photo, m.xy(), self.kind, self.radius)
            except ValueError as e:
                failed.append(f"{m.point} ({e})")
                continue
            shift.append(np.hypot(x - m.xy()[0], y - m.xy()[1]))
            m.set_xy(x, y)
            m.has_residual = m.flagged = False
            moved += 1
        if failed:
            self.report({'WARNING'}, f"not refined: {'; '.join(failed[:5])}" + (" ..." if len(failed) > 5 else ""))
        if moved:
            self.report({'INFO'}, f"refined {moved} mark(s) on photo {photo.name}, moved up to {max(shift):.2f} px")
        _redraw(context)
        return {'FINISHED'} if moved else {'CANCELLED'}


class CRP_OT_show_mark(Operator):
    """Show the photo in the Image Editor, centred on the mark of the point"""
    bl_idname = "crp.show_mark"
    bl_label = "Show Mark"
    bl_options = {'REGISTER'}

    photo: StringProperty(name="Photo")
    point: StringProperty(name="Point")
    zoom: FloatProperty(name="Zoom", default=2.0, min=0.01, description="Screen pixels per image pixel")

    @classmethod
    def poll(cls, context):
        return getattr(context.scene, "crp", None) is not None

    def execute(self, context):
        crp = context.scene.crp
        photo = crp.photos.get(self.photo)
        if photo is None:
            self.report({'ERROR'}, f"no photo {self.photo!r}")
            return {'CANCELLED'}
        _set_active_photo(crp, photo)
        k = photo.find_mark(self.point)
        if k >= 0:
            photo.active_mark_index = k
        if self.point:
            set_active_point(crp, self.point)
        area = find_image_editor(context)
        if area is None:
            self.report({'WARNING'}, "no Image Editor open to show the photo in")
            return {'FINISHED'}
        space = area.spaces.active
        if photo.image is not None:
            space.image = photo.image
        if k >= 0:
            centre_view_on(context, area, crp, photo, photo.marks[k].xy(), self.zoom)
        _redraw(context)
        return {'FINISHED'}


def find_image_editor(context):
    """The Image Editor area in the context, else the largest one in the window."""
    if context.area is not None and context.area.type == 'IMAGE_EDITOR':
        return context.area
    best = None
    screen = context.window.screen if context.window else None
    for area in (screen.areas if screen else ()):
        if area.type == 'IMAGE_EDITOR' and (best is None or area.width * area.height > best.width * best.height):
            best = area
    return best


def centre_view_on(context, area, crp, photo, xy_px, zoom):
    """Zoom the Image Editor to ``zoom`` (screen pixels per photo pixel) and
    centre it on a pixel-frame position.  (image.view_center_cursor would do
    the centring, but it polls only in UV editing.)  The Image Editor keeps
    its view as a zoom and an offset of the view centre from the image centre
    in image pixels (y up): View All resets the offset, view_pan adds to it."""
    space = area.spaces.active
    region = next((r for r in area.regions if r.type == 'WINDOW'), None)
    image = space.image
    if region is None or image is None or image.size[0] == 0:
        return
    size = drawing.photo_size(crp, photo, image)
    iw, ih = image.size
    x_img, y_img = xy_px[0] * iw / size[0], xy_px[1] * ih / size[1]
    u, v = viewmath.px_to_uv(np.array(xy_px, float), size)
    space.cursor_location = (float(u), float(v))  # the 2D cursor marks the spot too
    with context.temp_override(window=context.window, area=area, region=region):
        bpy.ops.image.view_all(fit_view=False)
        bpy.ops.image.view_zoom_ratio(ratio=zoom * size[0] / iw)  # relative to the image's own pixels
        bpy.ops.image.view_pan(offset=(x_img - iw / 2.0, ih / 2.0 - y_img))
    area.tag_redraw()


# -- the tool's click: select / drag / accept / place -------------------------------------------------
class CRP_OT_mark_click(Operator):
    """Place a mark, accept a predicted point, or pick and drag a mark"""
    bl_idname = "crp.mark_click"
    bl_label = "Mark Point"
    bl_options = {'REGISTER', 'UNDO'}

    new_point: BoolProperty(name="New point", default=False,
                            description="Always a new point with the next free name")

    @classmethod
    def poll(cls, context):
        return (getattr(context.scene, "crp", None) is not None and context.space_data is not None
                and context.space_data.type == 'IMAGE_EDITOR')

    def invoke(self, context, event):
        st = _editor_state(context)
        if st is None:
            if context.space_data.image is not None:
                self.report({'WARNING'}, "this image is not a photo of the project (import it as a photo first)")
            return {'PASS_THROUGH'}
        crp, photo, vm = st
        ms = _settings(context)
        radius = (ms.pick_radius if ms else 10.0) * _ui_scale(context)
        cursor = (float(event.mouse_region_x), float(event.mouse_region_y))
        _set_active_photo(crp, photo)
        if not self.new_point:
            k = _mark_under_cursor(photo, vm, cursor, radius)
            if k >= 0:  # pick and drag
                m = photo.marks[k]
                photo.active_mark_index = k
                set_active_point(crp, m.point)
                self._photo = photo.name
                self._k = k
                self._orig = m.xy()
                self._last = cursor
                self._moved = False
                context.window_manager.modal_handler_add(self)
                context.workspace.status_text_set(
                    f"Moving the mark of {m.point}: Shift = fine, right-click / Esc = cancel")
                _redraw(context)
                return {'RUNNING_MODAL'}
            if ms is None or ms.accept_predictions:
                geo = drawing.overlay_geometry(crp, photo, want_epipolar=False)
                if len(geo["pred_names"]):
                    j = viewmath.nearest(vm.px_to_region(geo["pred_xy"]), cursor, radius)
                    if j >= 0:
                        x, y = geo["pred_xy"][j]
                        return self._place(context, crp, photo, geo["pred_names"][j], x, y, ms)
        x, y = vm.region_to_px(cursor)
        w, h = vm.size
        if not (0 <= x <= w and 0 <= y <= h):
            return {'PASS_THROUGH'}  # outside the image: leave the click to the editor
        if self.new_point:
            name = crp.next_point_name()
        else:
            name = viewmath.choose_point_name(ms.naming if ms else 'AUTO', drawing.active_point_name(crp),
                                              [m.point for m in photo.marks], crp.next_point_name())
        return self._place(context, crp, photo, name, x, y, ms)

    def _place(self, context, crp, photo, name, x, y, ms):
        if ms is not None and ms.refine != 'NONE':
            try:
                x, y = refine_position(crp, photo, (x, y), ms.refine, ms.refine_radius)
            except ValueError as e:
                self.report({'WARNING'}, f"{e}; kept the clicked position")
        add_mark(crp, photo, name, float(x), float(y))
        _redraw(context)
        return {'FINISHED'}

    def modal(self, context, event):
        crp = context.scene.crp
        photo = crp.photos.get(self._photo)
        if photo is None or not 0 <= self._k < len(photo.marks):
            context.workspace.status_text_set(None)
            return {'CANCELLED'}
        m = photo.marks[self._k]
        if event.type == 'MOUSEMOVE':
            st = _editor_state(context)
            if st is None:
                return {'RUNNING_MODAL'}
            vm = st[2]
            now = (float(event.mouse_region_x), float(event.mouse_region_y))
            d = vm.region_to_px(now) - vm.region_to_px(self._last)
            f = 0.1 if event.shift else 1.0
            x, y = m.xy()
            m.set_xy(x + f * d[0], y + f * d[1])
            self._last = now
            self._moved = True
            _redraw(context)
            return {'RUNNING_MODAL'}
        if event.type == 'LEFTMOUSE' and event.value == 'RELEASE':
            context.workspace.status_text_set(None)
            if self._moved:
                m.has_residual = m.flagged = False
            return {'FINISHED'}
        if event.type in {'RIGHTMOUSE', 'ESC'}:
            m.set_xy(*self._orig)
            context.workspace.status_text_set(None)
            _redraw(context)
            return {'CANCELLED'}
        if event.type in {'WHEELUPMOUSE', 'WHEELDOWNMOUSE', 'MIDDLEMOUSE', 'TRACKPADPAN', 'TRACKPADZOOM'}:
            return {'PASS_THROUGH'}  # zoom and pan keep working while dragging
        return {'RUNNING_MODAL'}


# -- the tool ----------------------------------------------------------------------------------------
class CRP_MarkTool(WorkSpaceTool):
    bl_space_type = 'IMAGE_EDITOR'
    bl_context_mode = 'VIEW'
    bl_idname = "crp.mark_tool"
    bl_label = "Mark Points"
    bl_description = ("Photogrammetry: click to mark a point, click a mark to drag it, click a prediction to"
                      " accept it; Ctrl+click a new point; X delete, F2 rename, R refine")
    bl_icon = "ops.generic.cursor"
    bl_widget = None
    bl_keymap = (
        ("crp.mark_click", {"type": 'LEFTMOUSE', "value": 'PRESS'}, {"properties": [("new_point", False)]}),
        ("crp.mark_click", {"type": 'LEFTMOUSE', "value": 'PRESS', "ctrl": True},
         {"properties": [("new_point", True)]}),
        ("crp.mark_delete", {"type": 'X', "value": 'PRESS'}, None),
        ("crp.mark_delete", {"type": 'DEL', "value": 'PRESS'}, None),
        ("crp.mark_rename", {"type": 'F2', "value": 'PRESS'}, None),
        ("crp.mark_refine", {"type": 'R', "value": 'PRESS'}, None),
    )

    def draw_settings(context, layout, tool):
        ms = _settings(context)
        if ms is None:
            return
        layout.prop(ms, "naming")
        layout.prop(ms, "refine")
        if ms.refine != 'NONE':
            layout.prop(ms, "refine_radius", text="Radius")


classes = (CRP_MarkingSettings, CRP_OT_mark_add, CRP_OT_mark_delete, CRP_OT_mark_rename, CRP_OT_mark_refine,
           CRP_OT_show_mark, CRP_OT_mark_click)

_tool_registered = False


def register():
    global _tool_registered
    for c in classes:
        bpy.utils.register_class(c)
    bpy.types.Scene.crp_marking = PointerProperty(type=CRP_MarkingSettings)
    bpy.app.handlers.load_post.append(_clear_grey_cache)
    try:
        bpy.utils.register_tool(CRP_MarkTool, separator=True)
        _tool_registered = True
    except Exception as e:  # e.g. a Blender without the Image Editor's tool system (bpy module builds)
        print("Photogrammetry: the marking tool is not available:", e)


def unregister():
    global _tool_registered
    if _tool_registered:
        bpy.utils.unregister_tool(CRP_MarkTool)
        _tool_registered = False
    if _clear_grey_cache in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_clear_grey_cache)
    del bpy.types.Scene.crp_marking
    for c in reversed(classes):
        bpy.utils.unregister_class(c)
    _grey_cache.clear()
