# SPDX-License-Identifier: GPL-3.0-or-later
"""The user interface: the "Photogrammetry" tab of the sidebar (N) in the 3D
View and in the Image Editor.

Panels, top to bottom: Project (import/export), Marking (Image Editor only:
the tool's settings and the marks of the shown photo), Photos, Cameras,
Points, Control & Scale Bars, Frame, Solve (settings, the Solve button,
results), Flagged Marks (a click shows the photo centred on the mark),
Display (overlays), Scene.  The same panel classes are made for both editors.
"""
from __future__ import annotations

import math

import bpy
from bpy.types import Panel, UIList

from . import drawing
from .properties import PARAM_NAMES

CATEGORY = "Photogrammetry"
SPACES = (('VIEW_3D', "_3d"), ('IMAGE_EDITOR', "_ie"))
UNITS = {"c": "mm", "x0": "mm", "y0": "mm"}


def _crp(context):
    return getattr(context.scene, "crp", None)


def _fmt(v, std=None, digits=4):
    """A value with its standard deviation, in a compact form."""
    if not math.isfinite(v):
        return "-"
    if abs(v) != 0 and (abs(v) < 1e-3 or abs(v) >= 1e5):
        s = f"{v:.4e}"
        if std:
            s += f" ± {std:.1e}"
        return s
    s = f"{v:.{digits}f}"
    if std:
        s += f" ± {std:.{digits}f}" if std >= 10 ** -digits else f" ± {std:.1e}"
    return s


def _wrap(layout, context, text, icon='NONE'):
    """Labels of ``text`` wrapped to the region's width (the sidebar is narrow)."""
    region = getattr(context, "region", None)
    ui = (context.preferences.system.ui_scale if context.preferences else 1.0) or 1.0
    width = max(20, int((region.width if region is not None and region.width > 1 else 300) / (6.5 * ui)) - 4)
    words, line, first = text.split(), "", True
    col = layout.column(align=True)
    for w in words:
        if line and len(line) + 1 + len(w) > width:
            col.label(text=line, icon=icon if first else 'BLANK1')
            line, first = w, False
        else:
            line = f"{line} {w}" if line else w
    if line or first:
        col.label(text=line, icon=icon if first else ('BLANK1' if icon != 'NONE' else 'NONE'))


# -- lists ----------------------------------------------------------------------------------------
class CRP_UL_photos(UIList):
    """Photos: name, camera, marks, oriented, RMS."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        row.prop(item, "use", text="")
        row.label(text=item.name, icon='IMAGE_DATA')
        sub = row.row()
        sub.alignment = 'RIGHT'
        sub.label(text=f"{len(item.marks)}")
        if item.oriented:
            sub.label(text=f"{item.rms_px:.2f} px", icon='CHECKMARK')
        elif item.reason:
            sub.label(text="", icon='ERROR')
        else:
            sub.label(text="", icon='BLANK1')


class CRP_UL_cameras(UIList):
    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        crp = data
        n = sum(1 for ph in crp.photos if ph.camera == item.name)
        split = layout.split(factor=0.45, align=True)
        split.prop(item, "name", text="", emboss=False, icon='CAMERA_DATA')
        c = item.solved_params[0] if item.solved else item.c
        split.label(text=f"{n} ph, c {c:.2f}", icon='CHECKMARK' if item.solved else 'NONE')


class CRP_UL_points(UIList):
    """Points: name, kind, rays, solved precision."""
    kind_icon = {'TIE': 'DOT', 'CONTROL': 'PIVOT_CURSOR', 'CHECK': 'CHECKBOX_HLT'}

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        split = layout.split(factor=0.4, align=True)
        split.label(text=item.name, icon=self.kind_icon.get(item.kind, 'DOT'))
        crp = data
        n = sum(1 for ph in crp.photos for m in ph.marks if m.point == item.name)
        if item.solved:
            s = math.sqrt(sum(v * v for v in item.std))
            split.label(text=f"{n}  ±{s:.2g}" if s > 0 else f"{n}", icon='CHECKMARK')
        else:
            split.label(text=f"{n}", icon='ERROR' if item.reason else 'BLANK1')


class CRP_UL_control(UIList):
    """Control and check points only, with their coordinates."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        row.label(text=item.name, icon='PIVOT_CURSOR' if item.kind == 'CONTROL' else 'CHECKBOX_HLT')
        X, Y, Z = item.control
        row.label(text=f"{X:.3f}  {Y:.3f}  {Z:.3f}")
        if item.kind == 'CHECK' and item.solved:
            d = math.sqrt(sum(v * v for v in item.check_diff))
            row.label(text=f"Δ {d:.4f}")

    def filter_items(self, context, data, propname):
        items = getattr(data, propname)
        flt = [self.bitflag_filter_item if it.kind in ('CONTROL', 'CHECK') else 0 for it in items]
        return flt, []


class CRP_UL_scalebars(UIList):
    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        row.label(text=f"{item.a} – {item.b}", icon='DRIVER_DISTANCE')
        row.label(text=f"{item.distance:.4f}" + (f" ± {item.sigma:.4f}" if item.sigma > 0 else " (fixed)"))


class CRP_UL_marks(UIList):
    """Marks of one photo: point, position, residual."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        row.prop(item, "use", text="")
        split = row.split(factor=0.3, align=True)
        split.label(text=item.point, icon='ERROR' if item.flagged else 'DOT')
        split = split.split(factor=0.65, align=True)
        split.label(text=f"{item.x_px:.1f}, {item.y_px:.1f}")
        split.label(text=f"{math.hypot(*item.residual):.2f}" if item.has_residual else "")


class CRP_UL_flags(UIList):
    """Flagged marks: a click shows that photo centred on that mark."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        op = row.operator("crp.show_mark", text=f"{item.photo}: {item.point}", icon='VIEWZOOM', emboss=False)
        op.photo, op.point = item.photo, item.point
        sub = row.row()
        sub.alignment = 'RIGHT'
        sub.label(text=f"{item.size:.2f} px" + (f"  w {item.w:.1f}" if item.w else ""))


# -- panels (made for both editors) ---------------------------------------------------------------------
#: names of panels (base class names, e.g. "CRP_PT_photos") not to show: lets a
#: script (tests/gui/look.py) bring the lower panels into a screenshot
HIDDEN = set()


def _shown(cls):
    return not any(b.__name__ in HIDDEN for b in cls.__mro__)


class _Base:
    bl_region_type = 'UI'
    bl_category = CATEGORY

    @classmethod
    def poll(cls, context):
        return _crp(context) is not None and _shown(cls)


class CRP_PT_project(_Base):
    bl_label = "Photogrammetry"

    def draw(self, context):
        crp = _crp(context)
        layout = self.layout
        col = layout.column(align=True)
        col.operator("crp.import_photos", icon='FILE_IMAGE')
        row = col.row(align=True)
        row.operator("crp.import_tables", text="Import Tables", icon='IMPORT')
        row.operator("crp.export_tables", text="Export Tables", icon='EXPORT')
        n_marks = sum(len(ph.marks) for ph in crp.photos)
        layout.label(text=f"{len(crp.photos)} photos, {len(crp.points)} points, {n_marks} marks")
        if not crp.photos:  # a first try without photos of one's own
            layout.operator("crp.load_sample", icon='FILE_FOLDER')


class CRP_PT_marking(_Base):
    bl_label = "Marking"
    _spaces = ('IMAGE_EDITOR',)

    def draw(self, context):
        crp = _crp(context)
        layout = self.layout
        ms = getattr(context.scene, "crp_marking", None)
        space = context.space_data
        photo = drawing.photo_for_image(crp, getattr(space, "image", None))
        tool = context.workspace.tools.from_space_image_mode('VIEW', create=False) if context.workspace else None
        if tool is None or tool.idname != "crp.mark_tool":
            layout.operator("wm.tool_set_by_id", text="Use the Mark Points Tool", icon='RESTRICT_SELECT_OFF'
                            ).name = "crp.mark_tool"
        if ms is not None:
            col = layout.column(align=True)
            col.prop(ms, "naming")
            col.prop(ms, "refine")
            if ms.refine != 'NONE':
                col.prop(ms, "refine_radius")
            col.prop(ms, "accept_predictions")
        act = crp.active_point
        layout.label(text=f"Active point: {act.name if act else '-'}  (next free: {crp.next_point_name()})")
        if photo is None:
            layout.label(text="Show a photo of the project here", icon='INFO')
            return
        layout.label(text=f"Photo {photo.name}: {len(photo.marks)} marks", icon='IMAGE_DATA')
        layout.template_list("CRP_UL_marks", "", photo, "marks", photo, "active_mark_index", rows=4)
        row = layout.row(align=True)
        op = row.operator("crp.mark_refine", text="Refine", icon='PIVOT_BOUNDBOX')
        op.photo = photo.name
        if ms is not None and ms.refine != 'NONE':
            op.kind = ms.refine
        op = row.operator("crp.mark_refine", text="Refine All")
        op.photo, op.all_marks = photo.name, True
        if ms is not None and ms.refine != 'NONE':
            op.kind = ms.refine
        row.operator("crp.mark_delete", text="", icon='X').photo = photo.name
        k = photo.active_mark_index
        if 0 <= k < len(photo.marks):
            m = photo.marks[k]
            col = layout.column(align=True)
            row = col.row(align=True)
            row.prop(m, "x_px")
            row.prop(m, "y_px")
            col.prop(m, "sigma_px")


class CRP_PT_photos(_Base):
    bl_label = "Photos"

    def draw(self, context):
        crp = _crp(context)
        layout = self.layout
        row = layout.row()
        row.template_list("CRP_UL_photos", "", crp, "photos", crp, "active_photo_index", rows=4)
        col = row.column(align=True)
        col.operator("crp.import_photos", text="", icon='ADD')
        col.operator("crp.remove_photo", text="", icon='REMOVE')
        ph = crp.active_photo
        if ph is None:
            return
        col = layout.column(align=True)
        col.prop_search(ph, "camera", crp, "cameras", icon='CAMERA_DATA')
        row = layout.row(align=True)
        op = row.operator("crp.show_mark", text="Show in Image Editor", icon='IMAGE')
        op.photo = ph.name
        row.operator("crp.look_through", text="Look Through", icon='VIEW_CAMERA').photo = ph.name
        if ph.oriented:
            box = layout.box()
            box.label(text=f"Oriented, RMS {ph.rms_px:.3f} px", icon='CHECKMARK')
            if ph.method:
                _wrap(box, context, f"First by {ph.method}")
            col = box.column(align=True)
            c, s = ph.center, ph.center_std
            for i, axis in enumerate("XYZ"):
                col.label(text=f"{axis}0  {_fmt(c[i], s[i], 4)}")
            a, sa = ph.angles_deg, ph.angle_std_deg
            for i, axis in enumerate(("ω", "φ", "κ")):
                col.label(text=f"{axis}  {_fmt(a[i], sa[i], 3)} °")
        elif ph.reason:
            layout.label(text=f"Not oriented: {ph.reason}", icon='ERROR')


class CRP_PT_cameras(_Base):
    bl_label = "Cameras"

    def draw(self, context):
        crp = _crp(context)
        layout = self.layout
        row = layout.row()
        row.template_list("CRP_UL_cameras", "", crp, "cameras", crp, "active_camera_index", rows=2)
        col = row.column(align=True)
        col.operator("crp.camera_add", text="", icon='ADD')
        col.operator("crp.camera_remove", text="", icon='REMOVE')
        i = crp.active_camera_index
        if not 0 <= i < len(crp.cameras):
            return
        cam = crp.cameras[i]
        col = layout.column(align=True)
        row = col.row(align=True)
        row.prop(cam, "width_px")
        row.prop(cam, "height_px")
        col.prop(cam, "pixel_mm")
        if cam.make or cam.model or cam.lens:
            layout.label(text=" ".join(v for v in (cam.make, cam.model, cam.lens) if v), icon='INFO')
        if cam.solved:
            box = layout.box()
            box.label(text="Solved calibration (± std)", icon='CHECKMARK')
            col = box.column(align=True)
            for k, n in enumerate(PARAM_NAMES):
                est = getattr(cam, "est_" + n)
                v, sd = cam.solved_params[k], cam.solved_std[k]
                if est or v != 0.0:
                    split = col.split(factor=0.22, align=True)
                    split.label(text=n + (f" ({UNITS[n]})" if n in UNITS else ""))
                    split.label(text=_fmt(v, sd if est and sd > 0 else None, 4) + ("" if est else "  fixed"))
        box = layout.box()
        box.label(text="Estimate  |  known value or first guess")
        col = box.column(align=True)
        for n in PARAM_NAMES:
            row = col.row(align=True)
            row.prop(cam, "est_" + n, text="")
            row.prop(cam, n, text=n + (f" ({UNITS[n]})" if n in UNITS else ""))


class CRP_PT_points(_Base):
    bl_label = "Points"

    def draw(self, context):
        crp = _crp(context)
        layout = self.layout
        row = layout.row()
        row.template_list("CRP_UL_points", "", crp, "points", crp, "active_point_index", rows=4)
        col = row.column(align=True)
        col.operator("crp.point_add", text="", icon='ADD')
        col.operator("crp.point_remove", text="", icon='REMOVE')
        p = crp.active_point
        if p is None:
            return
        layout.prop(p, "kind", expand=True)
        if p.solved:
            box = layout.box()
            box.label(text=f"Solved, {p.rays} rays", icon='CHECKMARK')
            for axis, v, s in zip("XYZ", p.xyz, p.std):
                box.label(text=f"{axis} {_fmt(v, s, 4)}")
            if p.kind == 'CHECK':
                box.label(text="Check Δ " + "  ".join(f"{d:.4f}" for d in p.check_diff))
        elif p.reason:
            layout.label(text=f"Not solved: {p.reason}", icon='ERROR')
        marked = [ph.name for ph in crp.photos if ph.find_mark(p.name) >= 0]
        layout.label(text=f"Marked on {len(marked)}: {', '.join(marked[:6])}" + (" ..." if len(marked) > 6 else ""))


class CRP_PT_control(_Base):
    bl_label = "Control & Scale Bars"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        crp = _crp(context)
        layout = self.layout
        layout.label(text="Control and check points")
        row = layout.row()
        row.template_list("CRP_UL_control", "", crp, "points", crp, "active_point_index", rows=3)
        col = row.column(align=True)
        op = col.operator("crp.point_add", text="", icon='ADD')
        op.kind = 'CONTROL'
        p = crp.active_point
        if p is not None and p.kind in ('CONTROL', 'CHECK'):
            col = layout.column(align=True)
            col.prop(p, "control_use")
            col.prop(p, "control")
            if p.kind == 'CONTROL':
                col.prop(p, "control_sigma")
            layout.operator("crp.control_from_object", text="From Active Object", icon='OBJECT_ORIGIN')
        layout.separator()
        layout.label(text="Scale bars")
        row = layout.row()
        row.template_list("CRP_UL_scalebars", "", crp, "scalebars", crp, "active_scalebar_index", rows=2)
        col = row.column(align=True)
        col.operator("crp.scalebar_add", text="", icon='ADD')
        col.operator("crp.scalebar_remove", text="", icon='REMOVE')
        i = crp.active_scalebar_index
        if 0 <= i < len(crp.scalebars):
            s = crp.scalebars[i]
            col = layout.column(align=True)
            col.prop_search(s, "a", crp, "points")
            col.prop_search(s, "b", crp, "points")
            row = col.row(align=True)
            row.prop(s, "distance")
            row.prop(s, "sigma")


class CRP_PT_frame(_Base):
    bl_label = "Frame without Control"
    bl_options = {'DEFAULT_CLOSED'}

    def draw_header(self, context):
        self.layout.prop(_crp(context).frame, "use", text="")

    def draw(self, context):
        crp = _crp(context)
        f = crp.frame
        layout = self.layout
        layout.active = f.use
        col = layout.column(align=True)
        col.prop_search(f, "origin", crp, "points")
        col.prop_search(f, "x_axis", crp, "points")
        col.prop_search(f, "plane", crp, "points")
        col.prop(f, "plane_is_z")
        col = layout.column(align=True)
        col.prop_search(f, "distance_a", crp, "points")
        col.prop_search(f, "distance_b", crp, "points")
        col.prop(f, "distance")


class CRP_PT_solve(_Base):
    bl_label = "Solve"

    def draw(self, context):
        crp = _crp(context)
        st = crp.settings
        layout = self.layout
        col = layout.column(align=True)
        col.prop(st, "no_control")
        col.prop(st, "drop_flagged")
        col.prop(st, "approx_only")
        col.prop(st, "default_sigma_px")
        row = layout.row(align=True)
        row.scale_y = 1.4
        row.operator("crp.solve", icon='PLAY')
        row.operator("crp.build_scene", icon='FILE_REFRESH')
        r = crp.result
        if not r.valid:
            layout.label(text="No solution yet")
            return
        box = layout.box()
        ok = r.converged or r.stage != "adjustment"
        box.label(text=f"{r.stage.capitalize()}: " + ("converged" if r.converged else "NOT converged") +
                  f", {r.iterations} it.", icon='CHECKMARK' if ok else 'ERROR')
        grid = box.grid_flow(columns=2, even_columns=True, align=True)
        grid.label(text=f"σ0 {r.sigma0:.3f}")
        grid.label(text=f"RMS {r.rms_px:.3f} px")
        grid.label(text=f"Photos {r.n_oriented}/{len(crp.photos)}")
        grid.label(text=f"Points {r.n_points}")
        grid.label(text=f"Redundancy {r.redundancy}")
        grid.label(text=f"{r.time_s:.1f} s")
        if r.datum:
            _wrap(box, context, f"Datum: {r.datum}")
        if r.message:
            _wrap(box, context, r.message[:300])
        if len(r.warnings):
            wb = layout.box()
            for w in list(r.warnings)[:8]:
                _wrap(wb, context, w.name[:300], icon='ERROR')
            if len(r.warnings) > 8:
                wb.label(text=f"... and {len(r.warnings) - 8} more")


class CRP_PT_flagged(_Base):
    bl_label = "Flagged Marks"

    @classmethod
    def poll(cls, context):
        crp = _crp(context)
        return crp is not None and crp.result.valid and _shown(cls)

    def draw_header(self, context):
        self.layout.label(text=f"({len(_crp(context).result.flagged)})")

    def draw(self, context):
        r = _crp(context).result
        if not len(r.flagged):
            self.layout.label(text="No mark flagged", icon='CHECKMARK')
            return
        self.layout.template_list("CRP_UL_flags", "", r, "flagged", r, "active_flag_index", rows=4)
        self.layout.label(text="Click a row to see the mark", icon='INFO')


class CRP_PT_display(_Base):
    bl_label = "Display"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        st = _crp(context).settings
        layout = self.layout
        col = layout.column(align=True)
        col.prop(st, "show_names")
        col.prop(st, "show_predictions")
        col.prop(st, "show_epipolar")
        col.prop(st, "show_residuals")
        col.prop(st, "residual_scale")
        col.prop(st, "point_size")


class CRP_PT_scene(_Base):
    bl_label = "Scene"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        st = _crp(context).settings
        col = self.layout.column(align=True)
        col.prop(st, "empty_size")
        col.prop(st, "undistort_backgrounds")
        col.prop(st, "show_ellipsoids")
        if st.show_ellipsoids:
            col.prop(st, "ellipsoid_scale")


_BASES = (CRP_PT_project, CRP_PT_marking, CRP_PT_photos, CRP_PT_points, CRP_PT_control, CRP_PT_frame,
          CRP_PT_solve, CRP_PT_flagged, CRP_PT_cameras, CRP_PT_display, CRP_PT_scene)
_LISTS = (CRP_UL_photos, CRP_UL_cameras, CRP_UL_points, CRP_UL_control, CRP_UL_scalebars, CRP_UL_marks,
          CRP_UL_flags)


def _panel_classes():
    out = []
    for base in _BASES:
        for space, suffix in SPACES:
            if space not in getattr(base, "_spaces", (space,)):
                continue
            name = base.__name__ + suffix
            out.append(type(name, (base, Panel), {"bl_space_type": space, "bl_idname": name}))
    return out


_registered = []


def register():
    for c in _LISTS:
        bpy.utils.register_class(c)
    for c in _panel_classes():
        bpy.utils.register_class(c)
        _registered.append(c)


def unregister():
    while _registered:
        bpy.utils.unregister_class(_registered.pop())
    for c in reversed(_LISTS):
        bpy.utils.unregister_class(c)
