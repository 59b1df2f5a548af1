# SPDX-License-Identifier: GPL-3.0-or-later
"""The user interface: the "Photogrammetry" tab of the sidebar (N) in the 3D
View and in the Image Editor.

Top to bottom, so that what matters is in view when it matters:

* **Photogrammetry**: the next step and why, with the numbers (addon/guide.py)
  and the button that does it; the work in progress (progress bar, Esc); Solve
  and Live; the result in one line, with the time you waited.
  * **Flagged Marks** (sub-panel, open when there are any): the marks the
    solve left out, with |v| and w explained, Show / Previous / Next, Use
    Again (or Leave Out);
  * **Solve Details** (sub-panel, closed): settings, statistics with units,
    datum, warnings.
* **Marking** (Image Editor): the tool, how clicks are named, the
  magnifier, side by side, the marks of the photo shown.
* Photos, Cameras (the sensor picked from a list), Points, Control & Scale
  Bars, Frame, Display, Scene.

Column heads of the lists are buttons whose tooltips explain the column
(``crp.explain``, addon/workflow.py); every number carries its unit.  The same
panel classes are made for both editors.
"""
from __future__ import annotations

import math

import bpy
from bpy.types import Panel, UIList

from . import bridge, drawing, guide, jobs
from .properties import PARAM_NAMES
from .workflow import head

CATEGORY = "Photogrammetry"
SPACES = (('VIEW_3D', "_3d"), ('IMAGE_EDITOR', "_ie"))
UNITS = {"c": "mm", "x0": "mm", "y0": "mm"}
KIND_ICON = {"todo": 'RIGHTARROW', "wait": 'SORTTIME', "review": 'ERROR', "done": 'CHECKMARK',
             "problem": 'ERROR'}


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


def length_unit(context) -> str:
    """The scene's length unit as shown after object coordinates."""
    us = context.scene.unit_settings
    if us.system == 'NONE':
        return "BU"
    if us.system == 'METRIC' and abs(us.scale_length - 1.0) < 1e-12:
        return "m"
    return "units"


def _wrap(layout, context, text, icon='NONE'):
    """Labels of ``text`` wrapped to the region's width (the sidebar is narrow)."""
    region = getattr(context, "region", None)
    ui = (context.preferences.system.ui_scale if context.preferences else 1.0) or 1.0
    width = max(16, int((region.width if region is not None and region.width > 1 else 300) / (7.2 * ui)) - 7)
    words, line, first = text.split(), "", True
    col = layout.column(align=True)
    rest = 'BLANK1' if icon != 'NONE' else 'NONE'
    for w in words:
        if line and len(line) + 1 + len(w) > width:
            col.label(text=line, icon=icon if first else rest)
            line, first = w, False
        else:
            line = f"{line} {w}" if line else w
    if line or first:
        col.label(text=line, icon=icon if first else rest)


# -- the guide -------------------------------------------------------------------------------------
def network(context) -> guide.Network:
    """What the guide needs, read from scene.crp."""
    from . import operators
    crp = _crp(context)
    net = guide.Network(min_pair=bridge.live.MIN_PAIR_POINTS, min_photo=bridge.live.MIN_PHOTO_MARKS)
    for ph in crp.photos:
        if not ph.use:
            continue
        net.photos.append(ph.name)
        net.marks[ph.name] = [m.point for m in ph.marks if m.use and not m.excluded]
        if ph.oriented:
            net.oriented.add(ph.name)
        elif ph.reason:
            net.reasons[ph.name] = ph.reason
    net.solved = {p.name for p in crp.points if p.solved}
    for cam in crp.cameras:
        guess_px = 36.0 / max(cam.width_px, cam.height_px, 1)  # exif.first_camera's guess: 36 mm wide
        guessed = cam.get("crp_first_guess") == "guess" and not cam.sensor and abs(
            cam.pixel_mm - guess_px) < 1e-6 * guess_px
        if guessed and any(ph.camera == cam.name for ph in crp.photos):
            exif = " ".join(v for v in (cam.make, cam.model) if v)
            if cam.exif_focal_mm > 0:
                exif += f", {cam.exif_focal_mm:g} mm"
            net.guessed_cameras.append((cam.name, exif.strip()))
    r = crp.result
    if r.valid:
        net.result = "live" if r.live else "full"
        net.converged = bool(r.converged) or r.stage != "adjustment"
        net.message = "" if net.converged else r.message
        net.sigma0, net.rms_px = r.sigma0, r.rms_px
        net.excluded = sum(1 for f in r.flagged if f.excluded)
        net.flagged_kept = len(r.flagged) - net.excluded
        net.hint = r.hint
    job = jobs.state()
    if operators.solve_running():
        w = getattr(operators._running["op"], "_work", None)
        net.busy = f"Solving: {w.stage} {100 * w.fraction:.0f} %" if w is not None else "Solving"
    elif job is not None and job.name != "Undistorting backgrounds":
        net.busy = job.status()
    return net


def next_step(context) -> guide.Step:
    return guide.next_step(network(context))


def draw_step(layout, context, step: guide.Step):
    box = layout.box()
    _wrap(box, context, step.title, icon=KIND_ICON.get(step.kind, 'INFO'))
    _wrap(box, context, step.why)
    if step.operator and step.kind != "wait":
        op_mod, op_name = step.operator.split(".")
        if hasattr(getattr(bpy.ops, op_mod), op_name):
            props = box.operator(step.operator, text=step.label or None, icon='PLAY')
            if step.operator == "crp.open_marking" and step.photo:
                props.photo = step.photo


def draw_progress(layout, context):
    """The work in progress: a bar, what it is doing, Esc."""
    from . import operators
    w = getattr(operators._running["op"], "_work", None)
    if w is not None:
        row = layout.row()
        row.progress(factor=min(max(w.fraction, 0.0), 1.0), type='BAR',
                     text=f"Solving: {w.stage} {100 * w.fraction:.0f} %  (Esc cancels)")
    job = jobs.state()
    if job is not None:
        row = layout.row()
        row.progress(factor=job.progress, type='BAR', text=job.status() + "  (Esc cancels)")


# -- lists ----------------------------------------------------------------------------------------
class CRP_UL_photos(UIList):
    """Photos: name, marks, RMS of the residuals (px), oriented"""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        row.prop(item, "use", text="")
        split = row.split(factor=0.5, align=True)
        split.label(text=item.name, icon='IMAGE_DATA')
        sub = split.row(align=True)
        sub.alignment = 'RIGHT'
        sub.label(text=f"{len(item.marks)}")
        if item.oriented:
            sub.label(text=f"{item.rms_px:.2f}", icon='CHECKMARK')
        else:
            sub.label(text="", icon='ERROR' if item.reason else 'BLANK1')


class CRP_UL_cameras(UIList):
    """Cameras: name, photos, principal distance c (mm)"""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        crp = data
        n = sum(1 for ph in crp.photos if ph.camera == item.name)
        split = layout.split(factor=0.55, align=True)
        split.prop(item, "name", text="", emboss=False, icon='CAMERA_DATA')
        c = item.solved_params[0] if item.solved else item.c
        split.label(text=f"{n} photos, c {c:.2f} mm", icon='CHECKMARK' if item.solved else 'NONE')


class CRP_UL_points(UIList):
    """Points: name, kind, rays, spatial standard deviation"""
    kind_icon = {'TIE': 'DOT', 'CONTROL': 'PIVOT_CURSOR', 'CHECK': 'CHECKBOX_HLT'}

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        split = layout.split(factor=0.45, align=True)
        split.label(text=item.name, icon=self.kind_icon.get(item.kind, 'DOT'))
        crp = data
        n = sum(1 for ph in crp.photos for m in ph.marks if m.point == item.name)
        if item.solved:
            s = math.sqrt(sum(v * v for v in item.std))
            split.label(text=f"{n}  ±{s:.2g} {length_unit(context)}" if s > 0 else f"{n}", icon='CHECKMARK')
        else:
            split.label(text=f"{n}", icon='ERROR' if item.reason else 'BLANK1')


class CRP_UL_control(UIList):
    """Control and check points only, with their coordinates."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        row.label(text=item.name, icon='PIVOT_CURSOR' if item.kind == 'CONTROL' else 'CHECKBOX_HLT')
        X, Y, Z = item.control
        u = length_unit(context)
        row.label(text=f"{X:.3f}  {Y:.3f}  {Z:.3f} {u}")
        if item.kind == 'CHECK' and item.solved:
            d = math.sqrt(sum(v * v for v in item.check_diff))
            row.label(text=f"Δ {d:.4f} {u}")

    def filter_items(self, context, data, propname):
        items = getattr(data, propname)
        flt = [self.bitflag_filter_item if it.kind in ('CONTROL', 'CHECK') else 0 for it in items]
        return flt, []


class CRP_UL_scalebars(UIList):
    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        row.label(text=f"{item.a} – {item.b}", icon='DRIVER_DISTANCE')
        u = length_unit(context)
        row.label(text=f"{item.distance:.4f} {u}" + (f" ± {item.sigma:.4f}" if item.sigma > 0 else " (fixed)"))


class CRP_UL_marks(UIList):
    """Marks of one photo: use, point, position (px), residual (px)"""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        row.prop(item, "use", text="")
        split = row.split(factor=0.3, align=True)
        icon = 'ERROR' if item.flagged or item.excluded else 'DOT'
        split.label(text=item.point + (" (out)" if item.excluded else ""), icon=icon)
        split = split.split(factor=0.62, align=True)
        split.label(text=f"{item.x_px:.1f}, {item.y_px:.1f}")
        split.label(text=f"{math.hypot(*item.residual):.2f} px" if item.has_residual else "")


class CRP_UL_flags(UIList):
    """Flagged marks: a click shows that photo centred on that mark"""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        split = layout.split(factor=0.58, align=True)
        op = split.operator("crp.show_mark", text=f"{item.photo} : {item.point}",
                            icon='HIDE_ON' if item.excluded else 'VIEWZOOM', emboss=False)
        op.photo, op.point, op.zoom = item.photo, item.point, 4.0
        sub = split.row(align=True)
        sub.alignment = 'RIGHT'
        sub.label(text=f"{item.size:.3g} px")
        sub.label(text=f"{item.w:.3g}" if item.w else "")


# -- panels (made for both editors) ---------------------------------------------------------------------
#: names of panels (base class names, e.g. "CRP_PT_photos") not to show: lets a
#: script (tests/gui/*.py) bring the lower panels into a screenshot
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
    bl_order = 0

    def draw(self, context):
        crp = _crp(context)
        layout = self.layout
        if not crp.photos:
            col = layout.column(align=True)
            col.scale_y = 1.3
            col.operator("crp.import_photos", icon='FILE_IMAGE')
            col.operator("crp.load_sample", icon='FILE_FOLDER')
            row = col.row(align=True)
            row.operator("crp.import_tables", text="Import Tables", icon='IMPORT')
        draw_step(layout, context, next_step(context))
        draw_progress(layout, context)
        row = layout.row(align=True)
        row.scale_y = 1.4
        row.operator("crp.solve", icon='PLAY')
        row.prop(crp.live, "enabled", text="Live", toggle=True, icon='REC' if crp.live.enabled else 'PAUSE')
        r = crp.result
        if crp.live.enabled and crp.live.state:
            _wrap(layout, context, f"Live: {crp.live.state}", icon='TIME')
        if r.valid:
            col = layout.column(align=True)
            kind = "live" if r.live else r.stage
            col.label(text=f"{kind.capitalize()}: σ0 {r.sigma0:.3f}, RMS {r.rms_px:.3f} px",
                      icon='CHECKMARK' if r.converged or r.stage != "adjustment" else 'ERROR')
            col.label(text=f"{r.n_oriented}/{len(crp.photos)} photos, {r.n_points} points, "
                      f"{len(r.flagged)} flagged")
            if not r.live and r.wait_s > 0:
                row = col.row()
                row.operator("crp.explain", text=f"You waited {r.wait_s:.2f} s", emboss=False,
                             icon='TIME').topic = "wait"
                col.label(text=f"(solve {r.time_s:.2f} s, scene {r.build_s:.2f} s)")
                if r.backgrounds_s > 0:
                    col.label(text=f"Backgrounds {r.backgrounds_s:.1f} s (in the background)")
            if r.hint:
                _wrap(layout.box(), context, r.hint, icon='ERROR')
        row = layout.row(align=True)
        row.operator("crp.import_photos", text="Add", icon='FILE_IMAGE')
        row.operator("crp.open_marking", text="Mark", icon='RESTRICT_SELECT_OFF')
        if len(crp.photos) >= 2 and context.window is not None:
            row.operator("crp.side_by_side", text="2 Photos", icon='SPLIT_HORIZONTAL')


class CRP_PT_flagged(_Base):
    bl_label = "Flagged Marks"
    bl_parent_id = "CRP_PT_project"

    @classmethod
    def poll(cls, context):
        crp = _crp(context)
        return crp is not None and crp.result.valid and _shown(cls)

    def draw_header(self, context):
        r = _crp(context).result
        n_out = sum(1 for f in r.flagged if f.excluded)
        self.layout.label(text=f"({n_out} left out, {len(r.flagged) - n_out} kept)" if len(r.flagged) else "(0)")

    def draw(self, context):
        r = _crp(context).result
        layout = self.layout
        if not len(r.flagged):
            layout.label(text="No mark flagged", icon='CHECKMARK')
            return
        heads = layout.split(factor=0.58, align=True)
        head(heads, "Photo : Point", "flag_photo")
        right = heads.row(align=True)
        right.alignment = 'RIGHT'
        head(right, "|v| (px)", "flag_v", 'RIGHT')
        head(right, "w", "flag_w", 'RIGHT')
        layout.template_list("CRP_UL_flags", "", r, "flagged", r, "active_flag_index", rows=4)
        i = r.active_flag_index
        if not 0 <= i < len(r.flagged):
            return
        fl = r.flagged[i]
        box = layout.box()
        _wrap(box, context, f"Photo {fl.photo}, point {fl.point}: " + ("left out" if fl.excluded else "kept in"),
              icon='HIDE_ON' if fl.excluded else 'HIDE_OFF')
        _wrap(box, context, (fl.reason or f"normalised residual w = {fl.w:.1f}") +
              f". Its residual is {fl.size:.2f} px (|v|, against the solution without it).")
        row = box.row(align=True)
        row.operator("crp.flag_step", text="", icon='TRIA_LEFT').step = -1
        op = row.operator("crp.show_mark", text="Show", icon='VIEWZOOM')
        op.photo, op.point, op.zoom = fl.photo, fl.point, 4.0
        row.operator("crp.flag_step", text="", icon='TRIA_RIGHT').step = 1
        if fl.excluded:
            op = row.operator("crp.mark_use", text="Use Again", icon='CHECKBOX_HLT')
            op.photo, op.point, op.action = fl.photo, fl.point, 'PUT_BACK'
        else:
            op = row.operator("crp.mark_use", text="Leave Out", icon='CHECKBOX_DEHLT')
            op.photo, op.point, op.action = fl.photo, fl.point, 'DISABLE'


class CRP_PT_solve(_Base):
    bl_label = "Solve Details"
    bl_parent_id = "CRP_PT_project"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        crp = _crp(context)
        st = crp.settings
        layout = self.layout
        col = layout.column(align=True)
        col.prop(st, "exclude_flagged")
        col.prop(st, "no_control")
        col.prop(st, "approx_only")
        col.prop(st, "default_sigma_px")
        row = layout.row(align=True)
        row.operator("crp.solve", text="Solve from Scratch", icon='LOOP_BACK').from_scratch = True
        row.operator("crp.build_scene", icon='FILE_REFRESH')
        r = crp.result
        if not r.valid:
            layout.label(text="No solution yet")
            return
        box = layout.box()
        ok = r.converged or r.stage != "adjustment"
        box.label(text=f"{'Live' if r.live else r.stage.capitalize()}: " + (
            "converged" if r.converged else "NOT converged") + f", {r.iterations} iterations",
            icon='CHECKMARK' if ok else 'ERROR')
        grid = box.grid_flow(columns=2, even_columns=True, align=True)
        grid.operator("crp.explain", text=f"σ0 {r.sigma0:.3f}", emboss=False).topic = "sigma0"
        grid.operator("crp.explain", text=f"RMS {r.rms_px:.3f} px", emboss=False).topic = "rms"
        grid.label(text=f"Photos {r.n_oriented}/{len(crp.photos)}")
        grid.label(text=f"Points {r.n_points}")
        grid.operator("crp.explain", text=f"Redundancy {r.redundancy}", emboss=False).topic = "redundancy"
        grid.label(text=f"Solve {r.time_s:.2f} s")
        if crp.live.last_ms > 0:
            grid.operator("crp.explain", text=f"Live {crp.live.last_ms:.0f} ms ({crp.live.start})",
                          emboss=False).topic = "live"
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


class CRP_PT_marking(_Base):
    bl_label = "Marking"
    bl_order = 1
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
            if ms.accept_predictions:
                col.prop(ms, "snap_to_prediction")
        st = crp.settings
        row = layout.row(align=True)
        row.prop(st, "show_magnifier")
        if st.show_magnifier:
            row.prop(st, "magnifier_zoom", text="x")
        row = layout.row(align=True)
        row.operator("crp.photo_step", text="", icon='TRIA_LEFT').step = -1
        row.operator("crp.side_by_side", text="Side by Side", icon='SPLIT_HORIZONTAL')
        row.operator("crp.photo_step", text="", icon='TRIA_RIGHT').step = 1
        if photo is None:
            layout.label(text="Show a photo of the project here", icon='INFO')
            return
        from . import marking
        if photo.oriented:
            row = layout.row(align=True)
            factor = marking.PREDICTION_SEARCH_FACTOR
            op = row.operator("crp.accept_predictions", text="Mark Predicted (Shift A)", icon='PIVOT_BOUNDBOX')
            op.photo = photo.name
            if ms is not None:
                op.kind, op.radius = ms.refine, factor * ms.refine_radius
            op = row.operator("crp.accept_predictions", text="All Photos")
            op.all_photos = True
            if ms is not None:
                op.kind, op.radius = ms.refine, factor * ms.refine_radius
        from . import marking
        name, why = marking.suggest_name(crp, photo, ms=ms)
        _wrap(layout, context, f"Next click: point {name} ({why})", icon='FORWARD')
        layout.label(text=f"Photo {photo.name}: {len(photo.marks)} marks", icon='IMAGE_DATA')
        heads = layout.split(factor=0.38, align=True)
        head(heads, "Point", "mark_xy")
        right = heads.split(factor=0.62, align=True)
        head(right, "x, y (px)", "mark_xy")
        head(right, "|v| (px)", "mark_v", 'RIGHT')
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
        op = row.operator("crp.mark_use", text="", icon='CHECKBOX_DEHLT')
        op.photo, op.action = photo.name, 'TOGGLE'
        row.operator("crp.mark_delete", text="", icon='X').photo = photo.name
        k = photo.active_mark_index
        if 0 <= k < len(photo.marks):
            m = photo.marks[k]
            col = layout.column(align=True)
            row = col.row(align=True)
            row.prop(m, "x_px", text="x (px)")
            row.prop(m, "y_px", text="y (px)")
            col.prop(m, "sigma_px")
            if m.excluded or m.flagged:
                op = col.operator("crp.mark_use", text="Use Again" if m.excluded else "Leave Out",
                                  icon='CHECKBOX_HLT' if m.excluded else 'CHECKBOX_DEHLT')
                op.photo, op.point, op.action = photo.name, m.point, 'PUT_BACK' if m.excluded else 'DISABLE'


class CRP_PT_photos(_Base):
    bl_label = "Photos"
    bl_order = 2

    def draw(self, context):
        crp = _crp(context)
        layout = self.layout
        heads = layout.split(factor=0.5, align=True)
        head(heads, "Photo", "photo_state")
        right = heads.row(align=True)
        right.alignment = 'RIGHT'
        head(right, "Marks", "photo_marks", 'RIGHT')
        head(right, "RMS (px)", "photo_rms", 'RIGHT')
        row = layout.row()
        row.template_list("CRP_UL_photos", "", crp, "photos", crp, "active_photo_index", rows=4)
        col = row.column(align=True)
        col.operator("crp.import_photos", text="", icon='ADD')
        col.operator("crp.remove_photo", text="", icon='REMOVE')
        ph = crp.active_photo
        if ph is None:
            return
        layout.label(text=ph.name, icon='IMAGE_DATA')  # the full name
        col = layout.column(align=True)
        col.prop_search(ph, "camera", crp, "cameras", icon='CAMERA_DATA')
        row = layout.row(align=True)
        op = row.operator("crp.show_mark", text="Show in Image Editor", icon='IMAGE')
        op.photo = ph.name
        row.operator("crp.look_through", text="Look Through", icon='VIEW_CAMERA').photo = ph.name
        u = length_unit(context)
        if ph.oriented:
            box = layout.box()
            box.label(text=f"Oriented, RMS {ph.rms_px:.3f} px", icon='CHECKMARK')
            if ph.method:
                _wrap(box, context, f"First by {ph.method}")
            col = box.column(align=True)
            c, s = ph.center, ph.center_std
            for i, axis in enumerate("XYZ"):
                col.label(text=f"{axis}0  {_fmt(c[i], s[i], 4)} {u}")
            a, sa = ph.angles_deg, ph.angle_std_deg
            for i, axis in enumerate(("ω", "φ", "κ")):
                col.label(text=f"{axis}  {_fmt(a[i], sa[i], 3)} °")
        elif ph.reason:
            _wrap(layout, context, f"Not oriented: {ph.reason}", icon='ERROR')


class CRP_PT_cameras(_Base):
    bl_label = "Cameras"
    bl_order = 3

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
        if cam.make or cam.model or cam.lens:
            _wrap(layout, context, "EXIF: " + " ".join(v for v in (cam.make, cam.model, cam.lens) if v) +
                  (f", {cam.exif_focal_mm:g} mm" if cam.exif_focal_mm > 0 else "") +
                  (f" (35 mm equivalent {cam.focal_35mm:g} mm)" if cam.focal_35mm > 0 else ""), icon='INFO')
        guessed = cam.get("crp_first_guess") == "guess" and not cam.sensor
        row = layout.row(align=True)
        row.label(text=cam.sensor or ("Sensor not known: pixel size guessed" if guessed else
                                      f"Sensor {cam.width_px * cam.pixel_mm:.2f} x {cam.height_px * cam.pixel_mm:.2f}"
                                      " mm"), icon='ERROR' if guessed else 'CHECKMARK')
        row.operator("crp.camera_set_sensor", text="Pick", icon='VIEWZOOM').camera = cam.name
        col = layout.column(align=True)
        row = col.row(align=True)
        row.prop(cam, "width_px", text="W (px)")
        row.prop(cam, "height_px", text="H (px)")
        col.prop(cam, "pixel_mm", text="Pixel (mm)")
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
        box.prop(cam, "auto_estimate", text="Automatic: c x0 y0 k1 k2 once 3 photos are oriented")
        box.label(text="Estimate  |  known value or first guess")
        col = box.column(align=True)
        col.enabled = not cam.auto_estimate
        for n in PARAM_NAMES:
            row = col.row(align=True)
            row.prop(cam, "est_" + n, text="")
            row.prop(cam, n, text=n + (f" ({UNITS[n]})" if n in UNITS else ""))


class CRP_PT_points(_Base):
    bl_label = "Points"
    bl_order = 4

    def draw(self, context):
        crp = _crp(context)
        layout = self.layout
        u = length_unit(context)
        heads = layout.split(factor=0.45, align=True)
        head(heads, "Point", "point_rays")
        head(heads, f"Rays  ±σ ({u})", "point_sigma")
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
                box.label(text=f"{axis} {_fmt(v, s, 4)} {u}")
            if p.kind == 'CHECK':
                box.label(text="Check Δ " + "  ".join(f"{d:.4f}" for d in p.check_diff) + f" {u}")
        elif p.reason:
            _wrap(layout, context, f"Not solved: {p.reason}", icon='ERROR')
        marked = [ph.name for ph in crp.photos if ph.find_mark(p.name) >= 0]
        _wrap(layout, context, f"Marked on {len(marked)}: {', '.join(marked[:6])}" + (" ..." if len(marked) > 6
                                                                                     else ""))


class CRP_PT_control(_Base):
    bl_label = "Control & Scale Bars"
    bl_options = {'DEFAULT_CLOSED'}
    bl_order = 5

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
    bl_order = 6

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


class CRP_PT_display(_Base):
    bl_label = "Display"
    bl_options = {'DEFAULT_CLOSED'}
    bl_order = 7

    def draw(self, context):
        st = _crp(context).settings
        layout = self.layout
        col = layout.column(align=True)
        col.prop(st, "show_names")
        col.prop(st, "show_predictions")
        col.prop(st, "hide_occluded")
        col.prop(st, "show_epipolar")
        if st.show_epipolar:
            col.prop(st, "epipolar_all")
        col.prop(st, "show_residuals")
        col.prop(st, "residual_auto")
        if not st.residual_auto:
            col.prop(st, "residual_scale")
        col.prop(st, "point_size")


class CRP_PT_scene(_Base):
    bl_label = "Scene"
    bl_options = {'DEFAULT_CLOSED'}
    bl_order = 8

    def draw(self, context):
        crp = _crp(context)
        st = crp.settings
        layout = self.layout
        layout.operator("crp.frame_result", icon='ZOOM_ALL')
        if len(crp.live.hidden_objects):
            box = layout.box()
            box.label(text="Hidden (they hid the result): " + ", ".join(t.name for t in crp.live.hidden_objects),
                      icon='HIDE_ON')
            box.operator("crp.show_hidden_objects", icon='HIDE_OFF')
        col = layout.column(align=True)
        col.prop(st, "empty_size")
        col.prop(st, "undistort_backgrounds")
        col.prop(st, "show_ellipsoids")
        if st.show_ellipsoids:
            col.prop(st, "ellipsoid_scale")


_BASES = (CRP_PT_project, CRP_PT_flagged, CRP_PT_solve, CRP_PT_marking, CRP_PT_photos, CRP_PT_cameras,
          CRP_PT_points, CRP_PT_control, CRP_PT_frame, CRP_PT_display, CRP_PT_scene)
_LISTS = (CRP_UL_photos, CRP_UL_cameras, CRP_UL_points, CRP_UL_control, CRP_UL_scalebars, CRP_UL_marks,
          CRP_UL_flags)


def _panel_classes():
    out = []
    for base in _BASES:
        for space, suffix in SPACES:
            if space not in getattr(base, "_spaces", (space,)):
                continue
            name = base.__name__ + suffix
            ns = {"bl_space_type": space, "bl_idname": name}
            parent = getattr(base, "bl_parent_id", None)
            if parent:
                ns["bl_parent_id"] = parent + suffix
            out.append(type(name, (base, Panel), ns))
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
