# SPDX-License-Identifier: GPL-3.0-or-later
"""Overlays in the Image Editor (gpu + blf): marks, predictions, epipolar lines, residuals.

Drawn in region pixels ('POST_PIXEL') over every Image Editor showing a photo
of ``scene.crp``:

* marks: a cross in a circle with the point's name; the active point is
  highlighted (on every photo), the photo's active mark is drawn thicker,
  flagged marks get a red ring, unused marks are grey;
* predictions (once the photo is oriented): every solved point not yet marked
  on this photo, where the solution says it is (a small diamond with its name
  in blue; one click with the marking tool accepts it);
* epipolar lines: for a point marked on exactly one other oriented photo and
  not here, the image of that mark's ray, through the distortion of the
  solved camera (the active point's line bright, others faint);
* residual vectors after a solve, from the mark toward the adjusted position,
  exaggerated by ``settings.residual_scale`` and coloured by size relative to
  the mark's sigma (green < 2, yellow < 4, red above).

The geometry (which points to predict, the epipolar curves) lives in
:func:`overlay_geometry` so the marking tool hits the same targets it sees.
"""
from __future__ import annotations


import bpy
import blf
import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader

from . import bridge, viewmath
from .precision import double, doubles

_handle = None

COL_MARK = (1.0, 0.62, 0.1, 1.0)
COL_ACTIVE = (1.0, 0.2, 0.9, 1.0)
COL_SELECTED = (1.0, 1.0, 1.0, 1.0)
COL_UNUSED = (0.6, 0.6, 0.6, 0.8)
COL_FLAG = (1.0, 0.1, 0.1, 1.0)
COL_PRED = (0.35, 0.75, 1.0, 0.95)
COL_EPI = (0.35, 0.75, 1.0, 0.45)
COL_EPI_ACTIVE = (0.3, 1.0, 1.0, 0.95)
COL_SHADOW = (0.0, 0.0, 0.0, 0.75)


# -- which photo, which frame ---------------------------------------------------------------
def photo_for_image(crp, image):
    """The crp photo shown by ``image`` (by datablock, else by file path), or None."""
    if image is None:
        return None
    for ph in crp.photos:
        if ph.image == image:
            return ph
    path = bpy.path.abspath(image.filepath) if image.filepath else ""
    if path:
        for ph in crp.photos:
            if ph.filepath and bpy.path.abspath(ph.filepath) == path:
                return ph
    return None


def photo_size(crp, photo, image=None):
    """The photo's pixel frame (w, h): its camera's, else the image's."""
    cam = crp.cameras.get(photo.camera) if photo is not None else None
    if cam is not None and cam.width_px > 0 and cam.height_px > 0:
        return (cam.width_px, cam.height_px)
    if image is not None and image.size[0] > 0:
        return (image.size[0], image.size[1])
    return (1, 1)


def view_map(region, size):
    return viewmath.ViewMap(region.view2d.region_to_view, size)


def active_point_name(crp) -> str:
    p = crp.active_point
    return p.name if p is not None else ""


# -- geometry shared with the marking tool -------------------------------------------------------
def _orientation(crp, photo):
    cam = crp.cameras.get(photo.camera)
    if cam is None or not photo.oriented:
        return None
    model = bridge.camera_model(cam)
    return model, np.array(doubles(photo, "R")).reshape(3, 3), np.array(doubles(photo, "center"))


def overlay_geometry(crp, photo, want_epipolar=True):
    """What the overlays show on ``photo`` beyond its marks.

    Returns a dict: ``pred_names`` (list), ``pred_xy`` (k, 2) pixel positions of
    the solved points not marked here and visible; ``epipolar``: {point name:
    list of (m, 2) polylines} for points marked on exactly one other oriented
    photo and not here.
    """
    out = {"pred_names": [], "pred_xy": np.zeros((0, 2)), "epipolar": {}}
    ori = _orientation(crp, photo)
    if ori is None:
        return out
    epi = bridge.epipolar
    model, R, X0 = ori
    marked = {m.point for m in photo.marks}
    names = [p.name for p in crp.points if p.solved and p.name not in marked]
    if names:
        xyz = np.array([doubles(crp.points[n], "xyz") for n in names], float)
        xy, vis = epi.predict_px(model, R, X0, xyz)
        out["pred_names"] = [n for n, v in zip(names, vis) if v]
        out["pred_xy"] = xy[vis]
    if not want_epipolar:
        return out
    # points seen on exactly one other (oriented) photo and not here
    seen = {}
    for other in crp.photos:
        if other == photo:
            continue
        for m in other.marks:
            if m.point and m.point not in marked:
                seen.setdefault(m.point, []).append((other, m))
    for name, obs in seen.items():
        if len(obs) != 1:
            continue
        other, m = obs[0]
        o = _orientation(crp, other)
        if o is None:
            continue
        curves = epi.epipolar_polyline(o[0], o[1], o[2], m.xy(), model, R, X0)
        if curves:
            out["epipolar"][name] = curves
        if len(out["epipolar"]) >= 200:  # enough to guide; keep the redraw fast
            break
    return out


# -- gpu helpers ---------------------------------------------------------------------------------
def _lines(coords, colors, width, viewport):
    """Draw a LINES list (2n, 2) with per-vertex colours (2n, 4)."""
    if len(coords) == 0:
        return
    shader = gpu.shader.from_builtin('POLYLINE_FLAT_COLOR')
    pos = np.zeros((len(coords), 3), np.float32)
    pos[:, :2] = coords
    batch = batch_for_shader(shader, 'LINES', {"pos": pos.tolist(),
                                               "color": np.asarray(colors, np.float32).tolist()})
    shader.bind()
    shader.uniform_float("viewportSize", viewport)
    shader.uniform_float("lineWidth", width)
    batch.draw(shader)


def _circle_segments(centres, radius, n=20):
    t = np.linspace(0, 2 * np.pi, n + 1)
    ring = np.column_stack([np.cos(t), np.sin(t)]) * radius  # (n+1, 2)
    seg = np.repeat(ring, 2, axis=0)[1:-1]  # (2n, 2)
    return (np.asarray(centres, float)[:, None, :] + seg[None, :, :]).reshape(-1, 2)


def _cross_segments(centres, r, gap=0.0):
    c = np.asarray(centres, float)
    out = []
    for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        d = np.array([dx, dy], float)
        out.append(np.stack([c + d * gap, c + d * r], axis=1))
    return np.concatenate(out, axis=0).reshape(-1, 2) if len(c) else np.zeros((0, 2))


def _diamond_segments(centres, r):
    c = np.asarray(centres, float)
    pts = np.array([[r, 0], [0, r], [-r, 0], [0, -r], [r, 0]], float)
    seg = np.repeat(pts, 2, axis=0)[1:-1]
    return (c[:, None, :] + seg[None, :, :]).reshape(-1, 2)


def _rep(color, n):
    return np.tile(np.asarray(color, np.float32), (n, 1))


def _text(x, y, s, color, size):
    font = 0
    blf.size(font, size)
    blf.enable(font, blf.SHADOW)
    blf.shadow(font, 3, *COL_SHADOW)
    blf.shadow_offset(font, 1, -1)
    blf.position(font, x, y, 0)
    blf.color(font, *color)
    blf.draw(font, s)
    blf.disable(font, blf.SHADOW)


# -- the draw callback ------------------------------------------------------------------------------
def draw_photo_overlay(context):
    space = context.space_data
    region = context.region
    scene = context.scene
    crp = getattr(scene, "crp", None)
    if crp is None or space is None or space.type != 'IMAGE_EDITOR' or region is None:
        return
    photo = photo_for_image(crp, space.image)
    if photo is None:
        return
    st = crp.settings
    size = photo_size(crp, photo, space.image)
    vm = view_map(region, size)
    ui = context.preferences.system.ui_scale
    viewport = (region.width, region.height)
    r = st.point_size * ui
    active = active_point_name(crp)
    font_size = int(12 * ui)
    gpu.state.blend_set('ALPHA')

    geo = overlay_geometry(crp, photo, want_epipolar=st.show_epipolar) \
        if (st.show_predictions or st.show_epipolar) else None

    # epipolar lines first (under everything)
    if geo and st.show_epipolar and geo["epipolar"]:
        for bright in (False, True):
            segs = [viewmath.polyline_segments([vm.px_to_region(pl) for pl in curves])
                    for name, curves in geo["epipolar"].items() if (name == active) == bright]
            segs = [s for s in segs if len(s)]
            if segs:
                coords = np.concatenate(segs)
                _lines(coords, _rep(COL_EPI_ACTIVE if bright else COL_EPI, len(coords)),
                       2.0 * ui if bright else 1.0 * ui, viewport)
        if active in geo["epipolar"]:
            pl = vm.px_to_region(geo["epipolar"][active][0])
            mid = pl[len(pl) // 2]
            _text(mid[0] + 6, mid[1] + 6, f"{active} (epipolar)", COL_EPI_ACTIVE, font_size)

    marks = list(photo.marks)
    xy = np.array([m.xy() for m in marks], float).reshape(-1, 2)
    reg = vm.px_to_region(xy) if len(marks) else np.zeros((0, 2))

    # residual vectors
    if st.show_residuals and len(marks):
        idx = [k for k, m in enumerate(marks) if m.has_residual]
        if idx:
            v = np.array([doubles(marks[k], "residual") for k in idx], float)
            sig = np.array([double(marks[k], "sigma_px") for k in idx], float)
            a, b = viewmath.residual_segments(xy[idx], v, st.residual_scale)
            ra, rb = vm.px_to_region(a), vm.px_to_region(b)
            coords = np.stack([ra, rb], axis=1).reshape(-1, 2)
            cls = viewmath.residual_class(v, sig)
            cols = np.repeat(np.array(viewmath.RESIDUAL_COLOURS, np.float32)[cls], 2, axis=0)
            _lines(coords, cols, 2.0 * ui, viewport)

    # predictions
    if geo and st.show_predictions and len(geo["pred_names"]):
        pr = vm.px_to_region(geo["pred_xy"])
        is_act = np.array([n == active for n in geo["pred_names"]])
        for sel, col, w in ((~is_act, COL_PRED, 1.5), (is_act, COL_ACTIVE, 2.5)):
            if sel.any():
                coords = _diamond_segments(pr[sel], 0.8 * r)
                _lines(coords, _rep(col, len(coords)), w * ui, viewport)
        if st.show_names:
            for (x, y), n, act in zip(pr, geo["pred_names"], is_act):
                if 0 <= x <= region.width and 0 <= y <= region.height:
                    _text(x + 0.8 * r + 2, y - 0.8 * r - font_size, n + "?", COL_ACTIVE if act else COL_PRED,
                          font_size)

    # marks
    if len(marks):
        act_mark = photo.active_mark_index
        groups = {}
        for k, m in enumerate(marks):
            if m.point == active and active:
                key = "active"
            elif not m.use:
                key = "unused"
            else:
                key = "mark"
            groups.setdefault(key, []).append(k)
        style = {"mark": (COL_MARK, 1.5), "unused": (COL_UNUSED, 1.0), "active": (COL_ACTIVE, 2.5)}
        for key in ("unused", "mark", "active"):
            ks = groups.get(key)
            if not ks:
                continue
            col, w = style[key]
            c = reg[ks]
            coords = np.concatenate([_circle_segments(c, r), _cross_segments(c, 1.6 * r, 0.35 * r)])
            _lines(coords, _rep(col, len(coords)), w * ui, viewport)
        flagged = [k for k, m in enumerate(marks) if m.flagged]
        if flagged:
            coords = _circle_segments(reg[flagged], 1.5 * r)
            _lines(coords, _rep(COL_FLAG, len(coords)), 2.0 * ui, viewport)
        if 0 <= act_mark < len(marks):
            coords = _circle_segments(reg[[act_mark]], 1.25 * r)
            _lines(coords, _rep(COL_SELECTED, len(coords)), 1.5 * ui, viewport)
        if st.show_names:
            for k, m in enumerate(marks):
                x, y = reg[k]
                if -50 <= x <= region.width + 50 and -50 <= y <= region.height + 50:
                    col = COL_ACTIVE if (m.point == active and active) else (
                        COL_UNUSED if not m.use else COL_MARK)
                    _text(x + r + 3, y + r + 1, m.point or "?", col, font_size)

    # a status line: which photo, what the tool does
    n_pred = len(geo["pred_names"]) if geo else 0
    state = "oriented" if photo.oriented else "not oriented"
    rms = f", RMS {photo.rms_px:.2f} px" if photo.oriented and photo.rms_px > 0 else ""
    line = f"Photo {photo.name}: {len(marks)} marks, {state}{rms}"
    if n_pred:
        line += f", {n_pred} predicted"
    if active:
        line += f"  |  active point {active}"
    _text(12 * ui, region.height - 24 * ui, line, (1, 1, 1, 0.95), int(13 * ui))
    gpu.state.blend_set('NONE')


_reported = set()


def _draw_callback():
    try:
        draw_photo_overlay(bpy.context)
    except Exception as e:  # never break the editor's redraw; say it once (no operator to report to)
        msg = f"{type(e).__name__}: {e}"
        if msg not in _reported:
            _reported.add(msg)
            print("Photogrammetry overlay:", msg)


def tag_redraw_image_editors(context=None):
    wm = (context or bpy.context).window_manager
    for win in wm.windows:
        for area in win.screen.areas:
            if area.type in ('IMAGE_EDITOR', 'VIEW_3D'):
                area.tag_redraw()


def register():
    global _handle
    if _handle is None:
        _handle = bpy.types.SpaceImageEditor.draw_handler_add(_draw_callback, (), 'WINDOW', 'POST_PIXEL')


def unregister():
    global _handle
    if _handle is not None:
        bpy.types.SpaceImageEditor.draw_handler_remove(_handle, 'WINDOW')
        _handle = None
