# SPDX-License-Identifier: GPL-3.0-or-later
"""The marking tool in the Image Editor, and the operators behind it.

The tool ("Mark Points", in the Image Editor's toolbar in View mode) binds
only what it needs; everything else (wheel and Ctrl+MMB zoom, MMB pan,
numpad zoom, Home) passes through to the editor as usual.

* click: on a mark: select it (its point becomes the active point; other
  Image Editors pan to the same point) and drag it (Shift while dragging: ten
  times finer); next to a predicted point: a mark of that point where the
  click is (refined if asked; Snap to the prediction puts it on the
  prediction); elsewhere: a new mark named by the tool's rule, by default
  Follow (:func:`suggest_name`): a point picked in the list, else the point
  whose epipolar line passes under the click, else the next point of the
  previous photo not yet marked here, else the next free name;
* Ctrl+click: a new mark with the next free name, whatever is under the cursor;
* X / Delete: delete the mark under the cursor (or the active mark);
* F2: rename the mark under the cursor (the name field opens in edit mode);
* R: refine the mark under the cursor on a circular target or a corner
  (solver.sensor.targets);
* D: leave the mark out of the solve, or use it again;
* Shift+A: mark every predicted point of the photo, refined on its target;
* Page Down / Page Up: the next / previous photo in this editor;
* mouse move: the magnifier follows the cursor.

Every change of the marks starts a live solve (addon/live.py).  Clicks are
converted from region to pixel coordinates in floating point
(addon/viewmath.py), so at high zoom a mark is placed to a fraction of a
pixel.  Operators that change marks take the photo and point by name and also
run from scripts and headless (``crp.mark_add``, ``crp.mark_delete``,
``crp.mark_rename``, ``crp.mark_refine``, ``crp.mark_use``,
``crp.accept_predictions``, ``crp.show_mark``).  Blender keeps the active
tool's name in a workspace but not its key map: the tool is picked again
after a file load, an undo and a workspace switch (:func:`reactivate_tool`).
"""
from __future__ import annotations


import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty, StringProperty
from bpy.types import Operator, PropertyGroup, WorkSpaceTool

from . import bridge, drawing, guide, live, viewmath
from .precision import double, doubles, set_double

TOOL_ID = "crp.mark_tool"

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
        ('FOLLOW', "Follow", "A point you picked in the list; else the point whose epipolar line passes under the"
         " click; else the next point of the previous photo not yet marked here (mark in the same order); else"
         " the next free name"),
        ('AUTO', "Active, else next", "The active point when it is not yet marked on this photo, else the next"
         " free name"),
        ('NEXT', "Next free", "Always a new point with the next free name"),
        ('ACTIVE', "Active point", "Always the active point (moves its mark when it is already on this photo)"),
    ), default='FOLLOW')
    refine: EnumProperty(name="Refine", description="Sub-pixel refinement of each new mark",
                         items=REFINE_ITEMS, default='NONE')
    refine_radius: FloatProperty(name="Search radius (px)", default=12.0, min=3.0, soft_max=100.0,
                                 description="Image pixels around the click searched by the refinement")
    pick_radius: FloatProperty(name="Pick radius (screen px)", default=10.0, min=2.0, soft_max=40.0,
                               description="Screen pixels within which a click picks a mark or a prediction")
    accept_predictions: BoolProperty(name="Name after predictions", default=True,
                                     description="A click next to a predicted point (within the pick radius)"
                                     " marks that point, where you clicked (refined if asked)")
    snap_to_prediction: BoolProperty(name="Snap to the prediction", default=False,
                                     description="Place a mark named after a prediction exactly at the"
                                     " prediction, not where you clicked")
    epipolar_radius: FloatProperty(name="Epipolar radius (screen px)", default=25.0, min=2.0, soft_max=100.0,
                                   description="A click this close to a point's epipolar line takes that"
                                   " point's name (Follow)")


# -- helpers -------------------------------------------------------------------------------------
def _photo(crp, name):
    ph = crp.photos.get(name) if name else None
    return ph if ph is not None else crp.active_photo


def _op_photo(op, crp):
    """The photo a mark operator names in ``op.photo`` (empty or unknown: the active photo);
    None, reported, when there is none."""
    photo = _photo(crp, op.photo)
    if photo is None:
        op.report({'ERROR'}, "no photo")
    return photo


def _op_mark(op, crp, missing: str):
    """(photo, index) of the mark a mark operator aims at: the mark of ``op.point`` on its photo,
    the photo's active mark when ``op.point`` is empty.  When there is no such mark the index is
    -1 and ``missing`` (``{photo}``: the photo's name) is reported as a warning."""
    photo = _op_photo(op, crp)
    if photo is None:
        return None, -1
    k = photo.find_mark(op.point) if op.point else photo.active_mark_index
    if not 0 <= k < len(photo.marks):
        op.report({'WARNING'}, missing.format(photo=photo.name))
        return photo, -1
    return photo, k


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
    reset_solved(m)
    photo.active_mark_index = k
    set_active_point(crp, point)
    remember_photo(crp, photo)
    crp.live.auto_point = point
    return k


def reset_solved(m):
    """A mark that moved (or was renamed): what the last solve said of it no longer holds."""
    m.has_residual = m.flagged = m.excluded = m.keep = False
    m.w = 0.0


def remember_photo(crp, photo):
    """The photo marked last, and the one before it (the "previous photo" of Follow naming)."""
    live = crp.live
    if live.last_photo != photo.name:
        if live.last_photo and crp.photos.get(live.last_photo) is not None:
            live.previous_photo = live.last_photo
        live.last_photo = photo.name


def _picked_point(crp) -> str:
    """The active point when the user picked it (in a list) rather than the tool."""
    act = crp.active_point
    return act.name if act is not None and act.name != crp.live.auto_point else ""


def suggest_name(crp, photo, xy_px=None, vm=None, ms=None):
    """(name, why) a new mark on ``photo`` gets by the tool's naming rule; with a click
    position (and the editor's ViewMap) Follow looks for an epipolar line under it."""
    mode = ms.naming if ms is not None else 'FOLLOW'
    marked = [m.point for m in photo.marks]
    if mode != 'FOLLOW':
        name = viewmath.choose_point_name(mode, drawing.active_point_name(crp), marked, crp.next_point_name())
        return name, {"NEXT": "the next free name", "ACTIVE": "the active point"}.get(mode, "the active point"
                                                                                    " or the next free name")
    here = set(marked)
    picked = _picked_point(crp)
    if picked and picked not in here:
        return picked, "the point picked in the list"
    if xy_px is not None and vm is not None and photo.oriented:
        geo = drawing.overlay_geometry(crp, photo, want_epipolar=True)
        radius = (ms.epipolar_radius if ms is not None else 25.0) * vm.px_per_region_px()
        best, best_d = "", radius
        for name, curves in geo["epipolar"].items():
            d = bridge.epipolar.line_distance_px(curves, np.asarray(xy_px, float))
            if d < best_d:
                best, best_d = name, d
        if best:
            return best, f"its epipolar line passes {best_d:.0f} px from the click"
    prev = _previous_photo(crp, photo)
    if prev is not None:
        last = photo.marks[photo.active_mark_index].point if 0 <= photo.active_mark_index < len(photo.marks) \
            else ""
        name = guide.follow_name([m.point for m in prev.marks], here, last)
        if name:
            return name, f"the next point of photo {prev.name} not yet marked here"
    return crp.next_point_name(), "a new point (the next free name)"


def _previous_photo(crp, photo):
    """The photo marked before this one (else the one with the most marks)."""
    live = crp.live
    for name in (live.last_photo, live.previous_photo):
        if name and name != photo.name:
            ph = crp.photos.get(name)
            if ph is not None and len(ph.marks):
                return ph
    others = [ph for ph in crp.photos if ph != photo and len(ph.marks)]
    return max(others, key=lambda ph: len(ph.marks)) if others else None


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


def aim_at_cursor(op, context, event) -> int:
    """An operator with ``photo`` and ``point`` aimed at the mark under the cursor in the
    Image Editor (``point`` left as it is when there is none); returns the mark's index or -1."""
    st = _editor_state(context)
    if st is None:
        return -1
    _crp_, photo, vm = st
    ms = _settings(context)
    k = _mark_under_cursor(photo, vm, (event.mouse_region_x, event.mouse_region_y),
                           (ms.pick_radius if ms else 10) * _ui_scale(context))
    op.photo = photo.name
    if k >= 0:
        op.point = photo.marks[k].point
    return k


def _redraw(context):
    drawing.tag_redraw_image_editors(context)


def _changed(context):
    """The marks changed: redraw, and solve again in the background (addon/live.py)."""
    _redraw(context)
    live.notify(context)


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
            point, _why = suggest_name(crp, photo, ms=_settings(context))
        x, y = self.x_px, self.y_px
        if self.refine != 'NONE':
            try:
                x, y = refine_position(crp, photo, (x, y), self.refine, self.refine_radius)
            except ValueError as e:
                self.report({'WARNING'}, f"{e}; kept the clicked position")
        add_mark(crp, photo, point, x, y)
        _set_active_photo(crp, photo)
        _changed(context)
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
        aim_at_cursor(self, context, event)
        return self.execute(context)

    def execute(self, context):
        photo, k = _op_mark(self, context.scene.crp, "no mark to delete on photo {photo}")
        if k < 0:
            return {'CANCELLED'}
        name = photo.marks[k].point
        photo.marks.remove(k)
        photo.active_mark_index = min(k, len(photo.marks) - 1)
        self.report({'INFO'}, f"deleted the mark of point {name} on photo {photo.name}")
        _changed(context)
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
            self.new_name = self.point or drawing.active_point_name(context.scene.crp)
        return context.window_manager.invoke_props_dialog(self, title=f"Rename the mark of {self.point}")

    def draw(self, context):
        layout = self.layout
        layout.activate_init = True  # the name field is in edit mode at once: type the new name, Enter
        layout.prop(self, "new_name", text="Point")

    def execute(self, context):
        crp = context.scene.crp
        new = self.new_name.strip()
        photo, k = _op_mark(self, crp, "no mark or no new name")
        if k < 0:
            return {'CANCELLED'}
        if not new:
            self.report({'WARNING'}, "no mark or no new name")
            return {'CANCELLED'}
        other = photo.find_mark(new)
        if other >= 0 and other != k:
            self.report({'ERROR'}, f"point {new} is already marked on photo {photo.name}: delete that mark first")
            return {'CANCELLED'}
        photo.marks[k].point = new
        reset_solved(photo.marks[k])
        photo.active_mark_index = k
        set_active_point(crp, new)
        crp.live.auto_point = new
        _changed(context)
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
        if self.all_marks:
            photo = _op_photo(self, crp)
            if photo is None:
                return {'CANCELLED'}
            ks = range(len(photo.marks))
        else:
            photo, k = _op_mark(self, crp, "no mark to refine on photo {photo}")
            if k < 0:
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
            reset_solved(m)
            moved += 1
        if failed:
            self.report({'WARNING'}, f"not refined: {'; '.join(failed[:5])}" + (" ..." if len(failed) > 5 else ""))
        if moved:
            self.report({'INFO'}, f"refined {moved} mark(s) on photo {photo.name}, moved up to {max(shift):.2f} px")
            _changed(context)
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
        area = find_image_editor(context, create=context.window is not None)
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


def find_image_editor(context, *, create=False):
    """The Image Editor area in the context, else the largest one in the window; with
    ``create``, when there is none, the largest area is split and its right half made
    an Image Editor with the Mark Points tool and the sidebar open."""
    if context.area is not None and context.area.type == 'IMAGE_EDITOR':
        return context.area
    best = None
    screen = context.window.screen if context.window else None
    for area in (screen.areas if screen else ()):
        if area.type == 'IMAGE_EDITOR' and (best is None or area.width * area.height > best.width * best.height):
            best = area
    if best is None and create and screen is not None:
        best = open_image_editor(context)
    return best


def open_image_editor(context, area=None, factor=0.5):
    """Split ``area`` (default: the largest of the window) side by side and make the new right
    half an Image Editor, ready for marking (tool, sidebar); returns it (None if it cannot)."""
    win = context.window
    screen = win.screen if win else None
    if screen is None:
        return None
    area = area or max(screen.areas, key=lambda a: a.width * a.height)
    before = set(a.as_pointer() for a in screen.areas)
    region = next((r for r in area.regions if r.type == 'WINDOW'), None)
    try:
        with context.temp_override(window=win, area=area, region=region):
            bpy.ops.screen.area_split(direction='VERTICAL', factor=factor)
    except RuntimeError:
        return None
    new = [a for a in screen.areas if a.as_pointer() not in before]
    if not new:
        return None
    ie = max(new + [area], key=lambda a: a.x)  # the right half
    ie.type = 'IMAGE_EDITOR'
    prepare_image_editor(context, ie)
    return ie


def prepare_image_editor(context, area, sidebar=True):
    """An Image Editor ready for marking: View mode, the Mark Points tool, the sidebar."""
    space = area.spaces.active
    space.mode = 'VIEW'
    space.show_region_ui = sidebar
    region = next((r for r in area.regions if r.type == 'WINDOW'), None)
    try:
        with context.temp_override(window=context.window, area=area, region=region):
            bpy.ops.wm.tool_set_by_id(name=TOOL_ID, space_type='IMAGE_EDITOR')
    except RuntimeError:
        pass
    if sidebar:
        ui = next((r for r in area.regions if r.type == 'UI'), None)
        try:  # writable from Blender 4.4 (our tab is first in the Image Editor anyway: panels.py)
            ui.active_panel_category = "Photogrammetry"
        except (AttributeError, TypeError):
            pass


def show_photo(context, area, crp, photo, fit=True):
    """Show ``photo`` in an Image Editor area (fitted to the view)."""
    space = area.spaces.active
    if photo.image is not None:
        space.image = photo.image
    if fit:
        region = next((r for r in area.regions if r.type == 'WINDOW'), None)
        with context.temp_override(window=context.window, area=area, region=region):
            bpy.ops.image.view_all(fit_view=True)
    area.tag_redraw()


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
                follow_in_other_editors(context, crp, m.point)
                _redraw(context)
                return {'RUNNING_MODAL'}
            if ms is None or ms.accept_predictions:
                geo = drawing.overlay_geometry(crp, photo, want_epipolar=False)
                if len(geo["pred_names"]):
                    j = viewmath.nearest(vm.px_to_region(geo["pred_xy"]), cursor, radius)
                    if j >= 0:  # named after the prediction, placed where the user clicked
                        x, y = geo["pred_xy"][j] if ms is not None and ms.snap_to_prediction else \
                            vm.region_to_px(cursor)
                        return self._place(context, crp, photo, geo["pred_names"][j], x, y, ms)
        x, y = vm.region_to_px(cursor)
        w, h = vm.size
        if not (0 <= x <= w and 0 <= y <= h):
            return {'PASS_THROUGH'}  # outside the image: leave the click to the editor
        if self.new_point:
            name = crp.next_point_name()
        else:
            name, _why = suggest_name(crp, photo, (x, y), vm, ms)
        return self._place(context, crp, photo, name, x, y, ms)

    def _place(self, context, crp, photo, name, x, y, ms):
        if ms is not None and ms.refine != 'NONE':
            try:
                x, y = refine_position(crp, photo, (x, y), ms.refine, ms.refine_radius)
            except ValueError as e:
                self.report({'WARNING'}, f"{e}; kept the clicked position")
        add_mark(crp, photo, name, float(x), float(y))
        _changed(context)
        follow_in_other_editors(context, crp, name)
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
            drawing.HOVER.update(area=context.area.as_pointer(), xy=now)  # the magnifier follows the drag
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
                reset_solved(m)
                _changed(context)
            return {'FINISHED'}
        if event.type in {'RIGHTMOUSE', 'ESC'}:
            m.set_xy(*self._orig)
            context.workspace.status_text_set(None)
            _redraw(context)
            return {'CANCELLED'}
        if event.type in {'WHEELUPMOUSE', 'WHEELDOWNMOUSE', 'MIDDLEMOUSE', 'TRACKPADPAN', 'TRACKPADZOOM'}:
            return {'PASS_THROUGH'}  # zoom and pan keep working while dragging
        return {'RUNNING_MODAL'}


class CRP_OT_mark_hover(Operator):
    """Follow the cursor for the magnifier (passes every event on)"""
    bl_idname = "crp.mark_hover"
    bl_label = "Magnifier"
    bl_options = {'INTERNAL'}

    @classmethod
    def poll(cls, context):
        return context.space_data is not None and context.space_data.type == 'IMAGE_EDITOR'

    def invoke(self, context, event):
        crp = getattr(context.scene, "crp", None)
        if crp is not None and crp.settings.show_magnifier and context.area is not None:
            drawing.HOVER.update(area=context.area.as_pointer(), xy=(event.mouse_region_x, event.mouse_region_y))
            context.area.tag_redraw()
        return {'PASS_THROUGH'}


class CRP_OT_mark_use(Operator):
    """Leave a mark out of the solve or use it again; put back a mark the solve left out (flagged)"""
    bl_idname = "crp.mark_use"
    bl_label = "Use Mark"
    bl_options = {'REGISTER', 'UNDO'}

    photo: StringProperty(name="Photo", description="Photo name (empty: the active photo)")
    point: StringProperty(name="Point", description="Point of the mark (empty: under the cursor, else the active"
                          " mark)")
    action: EnumProperty(name="Action", items=(
        ('TOGGLE', "Toggle", "Leave the mark out of the solve, or use it again"),
        ('DISABLE', "Leave Out", "Leave the mark out of the solve (by hand)"),
        ('ENABLE', "Use", "Use the mark in the solve again"),
        ('PUT_BACK', "Use Again", "Put back a mark the solve left out as a blunder: it is used and kept, even"
         " if it is flagged again"),
    ), default='TOGGLE')

    @classmethod
    def poll(cls, context):
        return getattr(context.scene, "crp", None) is not None

    @classmethod
    def description(cls, context, props):
        return {"TOGGLE": "Leave the mark out of the solve, or use it again (D in the Mark Points tool)",
                "DISABLE": "Leave this mark out of the solve (by hand)",
                "ENABLE": "Use this mark in the solve again",
                "PUT_BACK": "Put this flagged mark back into the solution: it is used and kept even if it is"
                " flagged again"}[props.action]

    def invoke(self, context, event):
        if not self.point:
            aim_at_cursor(self, context, event)
        return self.execute(context)

    def execute(self, context):
        crp = context.scene.crp
        photo = _photo(crp, self.photo)
        k = -1 if photo is None else (photo.find_mark(self.point) if self.point else photo.active_mark_index)
        if photo is None or not 0 <= k < len(photo.marks):
            self.report({'WARNING'}, f"no mark of point {self.point!r} on photo {self.photo!r}")
            return {'CANCELLED'}
        m = photo.marks[k]
        if self.action == 'PUT_BACK':
            m.use, m.keep, m.excluded = True, True, False
            what = "put back: it is used and kept even if it is flagged again"
        else:
            m.use = {'TOGGLE': not m.use, 'DISABLE': False, 'ENABLE': True}[self.action]
            if m.use:
                m.excluded = False
            what = "used in the solve" if m.use else "left out of the solve"
        for fl in crp.result.flagged:
            if fl.photo == photo.name and fl.point == m.point:
                fl.excluded = m.excluded or not m.use
        self.report({'INFO'}, f"mark of point {m.point} on photo {photo.name}: {what}")
        _changed(context)
        return {'FINISHED'}


#: a prediction from a young network (lens not calibrated yet) can be tens of pixels off: its target
#: is searched this many times the tool's refine radius around it (well inside a target grid's spacing)
PREDICTION_SEARCH_FACTOR = 2.5


class CRP_OT_accept_predictions(Operator):
    """Mark every predicted point of a photo where the solution predicts it, refined on the target under it (the
    tool's Refine); a prediction where no target is found is left alone"""
    bl_idname = "crp.accept_predictions"
    bl_label = "Mark the Predicted Points"
    bl_options = {'REGISTER', 'UNDO'}

    photo: StringProperty(name="Photo", description="Empty: the photo in the Image Editor, else the active photo")
    all_photos: BoolProperty(name="All photos", default=False, description="Every oriented photo")
    kind: EnumProperty(name="Refine", items=REFINE_ITEMS, default='BLOB')
    radius: FloatProperty(name="Search radius (px)", default=12.0, min=3.0)

    @classmethod
    def poll(cls, context):
        crp = getattr(context.scene, "crp", None)
        return crp is not None and any(ph.oriented for ph in crp.photos)

    def invoke(self, context, event):
        ms = _settings(context)
        if ms is not None:
            self.kind, self.radius = ms.refine, PREDICTION_SEARCH_FACTOR * ms.refine_radius
        st = _editor_state(context)
        if st is not None and not self.photo:
            self.photo = st[1].name
        return self.execute(context)

    def execute(self, context):
        crp = context.scene.crp
        photos = [ph for ph in crp.photos if ph.oriented] if self.all_photos else [_photo(crp, self.photo)]
        added, missed = 0, 0
        for photo in photos:
            if photo is None or not photo.oriented:
                continue
            geo = drawing.overlay_geometry(crp, photo, want_epipolar=False)
            w, h = drawing.photo_size(crp, photo)
            for name, (x, y) in zip(geo["pred_names"], geo["pred_xy"]):
                if not (self.radius <= x <= w - self.radius and self.radius <= y <= h - self.radius):
                    continue
                if self.kind != 'NONE':
                    try:
                        x, y = refine_position(crp, photo, (x, y), self.kind, self.radius)
                    except ValueError:
                        missed += 1
                        continue
                k = photo.find_mark(name)
                if k < 0:
                    m = photo.marks.add()
                    m.point = name
                    set_double(m, "sigma_px", crp.settings.default_sigma_px)
                    k = len(photo.marks) - 1
                m = photo.marks[k]
                m.set_xy(float(x), float(y))
                reset_solved(m)
                added += 1
        self.report({'INFO'}, f"marked {added} predicted point(s)" + (f"; no target found at {missed}" if missed
                                                                         else ""))
        if added:
            _changed(context)
        return {'FINISHED'} if added else {'CANCELLED'}


class CRP_OT_photo_step(Operator):
    """Show the next (or previous) photo in this Image Editor (Page Down / Page Up)"""
    bl_idname = "crp.photo_step"
    bl_label = "Next Photo"
    bl_options = {'REGISTER'}

    step: IntProperty(name="Step", default=1, description="+1 the next photo, -1 the previous one")

    @classmethod
    def poll(cls, context):
        crp = getattr(context.scene, "crp", None)
        return crp is not None and len(crp.photos) > 0

    def execute(self, context):
        crp = context.scene.crp
        area = find_image_editor(context, create=context.window is not None)
        shown = drawing.photo_for_image(crp, area.spaces.active.image) if area is not None else crp.active_photo
        i = list(crp.photos).index(shown) if shown is not None else -1
        ph = crp.photos[(i + self.step) % len(crp.photos)]
        _set_active_photo(crp, ph)
        if area is not None:
            show_photo(context, area, crp, ph)
        return {'FINISHED'}


class CRP_OT_side_by_side(Operator):
    """Two photos side by side for referencing: the photo shown and the one it shares most points with (or the
    previous one); the active point is highlighted on both"""
    bl_idname = "crp.side_by_side"
    bl_label = "Side by Side"
    bl_options = {'REGISTER'}

    left: StringProperty(name="Left photo", description="Empty: the photo sharing the most points with the right")
    right: StringProperty(name="Right photo", description="Empty: the active photo")

    @classmethod
    def poll(cls, context):
        crp = getattr(context.scene, "crp", None)
        return crp is not None and len(crp.photos) >= 2 and context.window is not None

    def execute(self, context):
        crp = context.scene.crp
        right = crp.photos.get(self.right) if self.right else crp.active_photo
        right = right or crp.photos[0]
        left = crp.photos.get(self.left) if self.left else reference_photo(crp, right)
        screen = context.window.screen
        editors = sorted((a for a in screen.areas if a.type == 'IMAGE_EDITOR'), key=lambda a: a.x)
        if len(editors) < 2:
            base = editors[0] if editors else find_image_editor(context, create=True)
            if base is None:
                self.report({'ERROR'}, "no room for an Image Editor in this window")
                return {'CANCELLED'}
            before = set(a.as_pointer() for a in screen.areas)
            with context.temp_override(window=context.window, area=base,
                                       region=next(r for r in base.regions if r.type == 'WINDOW')):
                bpy.ops.screen.area_split(direction='VERTICAL', factor=0.5)
            new = [a for a in screen.areas if a.as_pointer() not in before]
            if not new:
                self.report({'ERROR'}, "the Image Editor is too small to split")
                return {'CANCELLED'}
            new[0].type = 'IMAGE_EDITOR'
            prepare_image_editor(context, new[0], sidebar=False)
            editors = [new[0], base]  # the reference in the new half, the photo where it was
        show_photo(context, editors[0], crp, left)
        show_photo(context, editors[-1], crp, right)
        _set_active_photo(crp, right)
        self.report({'INFO'}, f"photo {left.name} beside photo {right.name} "
                    f"({common_points(left, right)} points in common)")
        return {'FINISHED'}


def common_points(a, b) -> int:
    return len({m.point for m in a.marks} & {m.point for m in b.marks})


def reference_photo(crp, photo):
    """The photo to mark ``photo`` beside: the one sharing the most points, else the previous one."""
    others = [ph for ph in crp.photos if ph != photo]
    best = max(others, key=lambda ph: (common_points(ph, photo), len(ph.marks)))
    return best


def follow_in_other_editors(context, crp, point):
    """Other Image Editors showing a photo where ``point`` is marked or predicted: pan to it
    when it is outside their view (referencing side by side)."""
    win = context.window
    if win is None or not point:
        return
    for area in win.screen.areas:
        if area.type != 'IMAGE_EDITOR' or area == context.area:
            continue
        photo = drawing.photo_for_image(crp, area.spaces.active.image)
        if photo is None:
            continue
        k = photo.find_mark(point)
        if k >= 0:
            xy = photo.marks[k].xy()
        else:
            geo = drawing.overlay_geometry(crp, photo, want_epipolar=False)
            if point not in geo["pred_names"]:
                continue
            xy = tuple(geo["pred_xy"][geo["pred_names"].index(point)])
        region = next((r for r in area.regions if r.type == 'WINDOW'), None)
        vm = drawing.view_map(region, drawing.photo_size(crp, photo, area.spaces.active.image))
        rx, ry = vm.px_to_region(np.array(xy, float))
        if not (0.1 * region.width <= rx <= 0.9 * region.width and 0.1 * region.height <= ry <= 0.9 * region.height):
            image = area.spaces.active.image
            iw, ih = image.size
            size = drawing.photo_size(crp, photo, image)
            zoom = max(1.0 / vm.px_per_region_px(), 1e-3) * iw / size[0]
            centre_view_on(context, area, crp, photo, xy, zoom)
        area.tag_redraw()


# -- the tool ----------------------------------------------------------------------------------------
class CRP_MarkTool(WorkSpaceTool):
    bl_space_type = 'IMAGE_EDITOR'
    bl_context_mode = 'VIEW'
    bl_idname = "crp.mark_tool"
    bl_label = "Mark Points"
    bl_description = ("Photogrammetry: click to mark a point (named after the prediction, the epipolar line or the"
                      " previous photo), click a mark to drag it; Ctrl+click a new point; X delete, F2 rename,"
                      " R refine, D leave out / use, Shift+A mark all predicted points, Page Up/Down the"
                      " previous/next photo")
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
        ("crp.mark_use", {"type": 'D', "value": 'PRESS'}, {"properties": [("action", 'TOGGLE')]}),
        ("crp.accept_predictions", {"type": 'A', "value": 'PRESS', "shift": True}, None),
        ("crp.photo_step", {"type": 'PAGE_DOWN', "value": 'PRESS'}, {"properties": [("step", 1)]}),
        ("crp.photo_step", {"type": 'PAGE_UP', "value": 'PRESS'}, {"properties": [("step", -1)]}),
        ("crp.mark_hover", {"type": 'MOUSEMOVE', "value": 'ANY'}, None),
    )

    def draw_settings(context, layout, tool):
        ms = _settings(context)
        if ms is None:
            return
        layout.prop(ms, "naming")
        layout.prop(ms, "refine")
        if ms.refine != 'NONE':
            layout.prop(ms, "refine_radius", text="Radius")


# -- the tool after a file load, an undo, a workspace switch ------------------------------------------
# Blender keeps the active tool's name in the workspace but not its key map
# (run-time data): after opening a .blend the toolbar shows Mark Points as
# active while its clicks do nothing until the tool is picked again.  So the
# tool is picked again, the way the toolbar does it, wherever it is active:
# after a file load, an undo or redo, and when a window switches workspace.
_REFRESH_DELAY_S = 0.05


def _tool_is_ours(workspace) -> bool:
    tools = getattr(workspace, "tools", None)
    tool = tools.from_space_image_mode('VIEW', create=False) if tools is not None else None
    return tool is not None and tool.idname == TOOL_ID


def reactivate_tool() -> int:
    """Pick the Mark Points tool again in every window whose workspace has it
    active and shows an Image Editor in View mode; returns how many windows."""
    wm = bpy.context.window_manager
    n = 0
    for win in (wm.windows if wm is not None else ()):
        if not _tool_is_ours(win.workspace):
            continue
        area = next((a for a in win.screen.areas if a.type == 'IMAGE_EDITOR'
                     and a.spaces.active.mode == 'VIEW'), None)
        if area is None:
            continue
        region = next((r for r in area.regions if r.type == 'WINDOW'), None)
        try:
            with bpy.context.temp_override(window=win, area=area, region=region):
                bpy.ops.wm.tool_set_by_id(name=TOOL_ID, space_type='IMAGE_EDITOR')
            n += 1
        except (RuntimeError, TypeError):  # no such tool (unregistered meanwhile)
            pass
    return n


def _refresh_later(*_args):
    if not bpy.app.background and not bpy.app.timers.is_registered(_refresh_now):
        bpy.app.timers.register(_refresh_now, first_interval=_REFRESH_DELAY_S)


def _refresh_now():
    reactivate_tool()
    return None


_MSGBUS_OWNER = object()


def _subscribe_workspace(*_args):
    """Re-pick the tool when a window switches workspace (subscriptions end with each file load)."""
    bpy.msgbus.clear_by_owner(_MSGBUS_OWNER)
    bpy.msgbus.subscribe_rna(key=(bpy.types.Window, "workspace"), owner=_MSGBUS_OWNER, args=(),
                             notify=_refresh_later, options={'PERSISTENT'})


@bpy.app.handlers.persistent
def _after_load(*_args):
    _subscribe_workspace()
    _refresh_later()


@bpy.app.handlers.persistent
def _after_undo(*_args):
    _refresh_later()


_HANDLERS = (("load_post", _clear_grey_cache), ("load_post", _after_load), ("undo_post", _after_undo),
             ("redo_post", _after_undo))


classes = (CRP_MarkingSettings, CRP_OT_mark_add, CRP_OT_mark_delete, CRP_OT_mark_rename, CRP_OT_mark_refine,
           CRP_OT_show_mark, CRP_OT_mark_click, CRP_OT_mark_hover, CRP_OT_mark_use, CRP_OT_accept_predictions,
           CRP_OT_photo_step, CRP_OT_side_by_side)

_tool_registered = False


def register():
    global _tool_registered
    for c in classes:
        bpy.utils.register_class(c)
    bpy.types.Scene.crp_marking = PointerProperty(type=CRP_MarkingSettings)
    for name, fn in _HANDLERS:
        getattr(bpy.app.handlers, name).append(fn)
    _subscribe_workspace()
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
    for name, fn in _HANDLERS:
        handlers = getattr(bpy.app.handlers, name)
        if fn in handlers:
            handlers.remove(fn)
    bpy.msgbus.clear_by_owner(_MSGBUS_OWNER)
    if bpy.app.timers.is_registered(_refresh_now):
        bpy.app.timers.unregister(_refresh_now)
    del bpy.types.Scene.crp_marking
    for c in reversed(classes):
        bpy.utils.unregister_class(c)
    _grey_cache.clear()
