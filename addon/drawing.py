# SPDX-License-Identifier: GPL-3.0-or-later
"""Overlays in the Image Editor (gpu + blf): marks, predictions, epipolar lines, residuals,
the magnifier and the status lines.

Drawn in region pixels ('POST_PIXEL') over every Image Editor showing a photo
of ``scene.crp``:

* marks: a cross in a circle with the point's name; the active point is
  highlighted (on every photo), the photo's active mark is drawn thicker,
  flagged marks get a red ring, marks left out of the solution (by the solve
  or by hand) are grey and struck through;
* predictions (once the photo is oriented): every solved point not yet marked
  on this photo, where the solution says it is (a small diamond with its name
  in blue), except those hidden behind a surface (:func:`occluded`: the
  user's meshes, the marked points nearer to the camera around them, or a
  surface facing away);
* epipolar lines: for a point marked on exactly one other oriented photo and
  not here, the image of that mark's ray, through the distortion of the
  solved camera: the active point's and the next click's (all of them with
  Display > All epipolar lines);
* residual vectors after a solve, from the mark toward the adjusted position,
  coloured by size relative to the mark's sigma (green < 2, yellow < 4, red
  above), exaggerated so that the largest is about 60 screen pixels long at
  any zoom (or by ``settings.residual_scale``);
* the magnifier: the photo around the cursor at ``magnifier_zoom`` screen
  pixels per photo pixel, beside the cursor (``HOVER`` is set by the tool's
  mouse-move key and while dragging a mark);
* status lines: the photo, the residual scale, the name the next click takes
  and why, the live solve.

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
    out["hidden"] = []
    if names:
        xyz = np.array([doubles(crp.points[n], "xyz") for n in names], float)
        xy, vis = epi.predict_px(model, R, X0, xyz)
        if crp.settings.hide_occluded and vis.any():
            hid = np.zeros(len(names), bool)
            hid[vis] = occluded(crp, photo, model, X0, xy[vis], xyz[vis], [n for n, v in zip(names, vis) if v])
            out["hidden"] = [n for n, h in zip(names, hid) if h]
            vis &= ~hid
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


# -- occluded predictions -----------------------------------------------------------------------------
_occ_cache = {}


def _seen_from(crp, point):
    """Centres of the oriented photos that marked ``point`` (used marks)."""
    return np.array([doubles(ph, "center") for ph in crp.photos if ph.oriented and ph.find_mark(point) >= 0
                     and ph.marks[ph.find_mark(point)].use], float).reshape(-1, 3)


def occluded(crp, photo, model, X0, pred_xy, pred_xyz, pred_names=()):
    """Which predictions are behind a surface: the user's visible meshes (ray cast), or
    the solved points marked on this photo nearer to the camera around them
    (viewmath.occluded_by_marked).  Cached until the photo, the points or the meshes change."""
    pairs = [(m, crp.points.get(m.point)) for m in photo.marks if m.use and not m.excluded]
    pairs = [(m, p) for m, p in pairs if p is not None and p.solved]
    seen_xy = np.array([m.xy() for m, _p in pairs], float).reshape(-1, 2)
    seen_xyz = np.array([doubles(p, "xyz") for _m, p in pairs], float).reshape(-1, 3)
    meshes = [o for o in _user_meshes() if _can_hide(o, X0, pred_xyz, seen_xyz)]
    key = (photo.name, tuple(np.round(X0, 9)), np.asarray(pred_xyz).tobytes(), seen_xy.tobytes(),
           tuple((o.name, tuple(map(tuple, o.matrix_world))) for o in meshes))
    hit = _occ_cache.get(photo.name)
    if hit is not None and hit[0] == key:
        return hit[1]
    d_pred = np.linalg.norm(np.asarray(pred_xyz) - X0, axis=1)
    d_seen = np.linalg.norm(seen_xyz - X0, axis=1)
    hidden = viewmath.occluded_by_marked(pred_xy, d_pred, seen_xy, d_seen,
                                         float(np.hypot(model.width_px, model.height_px)))
    hidden |= viewmath.facing_away(X0, pred_xyz, [_seen_from(crp, n) for n in pred_names])
    if meshes:
        hidden |= _behind_meshes(meshes, X0, np.asarray(pred_xyz))
    if len(_occ_cache) > 64:
        _occ_cache.clear()
    _occ_cache[photo.name] = (key, hidden)
    return hidden


def _user_meshes():
    """Visible mesh objects that are not the add-on's (the user's model of the scene)."""
    ctx = bpy.context
    vl = getattr(ctx, "view_layer", None)
    if vl is None:
        return []
    out = []
    for o in vl.objects:
        if o is not None and o.type == 'MESH' and not any(k in o for k in ("crp_photo", "crp_point", "crp_ellipsoid", "crp_role")) \
                and o.visible_get() and not any(c.get("crp_role") for c in o.users_collection):
            out.append(o)
    return out


def _can_hide(obj, X0, pred_xyz, seen_xyz) -> bool:
    """A mesh hides points as a surface in front of them: not when the camera is inside its
    bounding box, nor when it holds most of the points inside it (the default cube round a
    small object is not a model of it)."""
    inv = np.array(obj.matrix_world.inverted())
    box = np.array([tuple(v) for v in obj.bound_box], float)
    lo, hi = box.min(axis=0), box.max(axis=0)

    def inside(P):
        P = np.asarray(P, float).reshape(-1, 3)
        L = P @ inv[:3, :3].T + inv[:3, 3]
        return np.all((L >= lo) & (L <= hi), axis=1)
    pts = np.concatenate([np.asarray(pred_xyz, float).reshape(-1, 3), np.asarray(seen_xyz, float).reshape(-1, 3)])
    return not inside(X0)[0] and not (len(pts) and inside(pts).mean() > 0.5)


def _behind_meshes(meshes, X0, xyz, tolerance=0.02):
    """(n,) bool: a mesh is hit on the way from the camera centre to the point (before the
    last ``tolerance`` of the distance, so a point on the surface is not hidden by it)."""
    from mathutils import Vector
    from mathutils.bvhtree import BVHTree
    depsgraph = bpy.context.evaluated_depsgraph_get()
    out = np.zeros(len(xyz), bool)
    for o in meshes:
        try:
            bvh = BVHTree.FromObject(o, depsgraph)
        except (ValueError, RuntimeError):
            continue
        inv = o.matrix_world.inverted()
        a = inv @ Vector(tuple(X0))
        for j, X in enumerate(xyz):
            if out[j]:
                continue
            b = inv @ Vector(tuple(X))
            d = b - a
            dist = d.length
            if dist > 0 and bvh.ray_cast(a, d.normalized(), dist * (1.0 - tolerance))[0] is not None:
                out[j] = True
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
    info = {}

    # epipolar lines first (under everything): the active point's and the next click's, or all
    if geo and st.show_epipolar and geo["epipolar"]:
        from . import marking
        try:
            upcoming = marking.suggest_name(crp, photo, ms=getattr(scene, "crp_marking", None))[0]
        except (AttributeError, ValueError, RuntimeError):
            upcoming = ""
        lit = {active, upcoming}
        for bright in (False, True):
            segs = [viewmath.polyline_segments([vm.px_to_region(pl) for pl in curves])
                    for name, curves in geo["epipolar"].items() if (name in lit) == bright
                    and (bright or st.epipolar_all)]
            segs = [s for s in segs if len(s)]
            if segs:
                coords = np.concatenate(segs)
                _lines(coords, _rep(COL_EPI_ACTIVE if bright else COL_EPI, len(coords)),
                       2.0 * ui if bright else 1.0 * ui, viewport)
        for name in lit:
            if name in geo["epipolar"]:
                pl = vm.px_to_region(geo["epipolar"][name][0])
                mid = pl[len(pl) // 2]
                _text(mid[0] + 6, mid[1] + 6, f"{name} (epipolar)", COL_EPI_ACTIVE, font_size)

    marks = list(photo.marks)
    xy = np.array([m.xy() for m in marks], float).reshape(-1, 2)
    reg = vm.px_to_region(xy) if len(marks) else np.zeros((0, 2))

    # residual vectors
    if st.show_residuals and len(marks):
        idx = [k for k, m in enumerate(marks) if m.has_residual]
        if idx:
            v = np.array([doubles(marks[k], "residual") for k in idx], float)
            sig = np.array([double(marks[k], "sigma_px") for k in idx], float)
            used = np.array([marks[k].use and not marks[k].excluded for k in idx], bool)
            scale = viewmath.auto_residual_scale(v[used] if used.any() else v, vm.px_per_region_px()) \
                if st.residual_auto else st.residual_scale
            info["residual_scale"] = scale
            info["residual_max"] = float(np.max(np.hypot(v[:, 0], v[:, 1]))) if len(v) else 0.0
            a, b = viewmath.residual_segments(xy[idx], v, scale)
            b = viewmath.clip_segments(a, b, viewmath.MAX_RESIDUAL_SCREEN_PX * vm.px_per_region_px())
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
            elif not m.use or m.excluded:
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
        flagged = [k for k, m in enumerate(marks) if m.flagged or m.excluded]
        if flagged:
            coords = _circle_segments(reg[flagged], 1.5 * r)
            _lines(coords, _rep(COL_FLAG, len(coords)), 2.0 * ui, viewport)
        out = [k for k, m in enumerate(marks) if m.excluded or not m.use]
        if out:  # left out of the solution: struck through
            c = reg[out]
            d = np.array([1.1 * r, 1.1 * r])
            coords = np.stack([c - d, c + d], axis=1).reshape(-1, 2)
            _lines(coords, _rep(COL_FLAG, len(coords)), 1.5 * ui, viewport)
        if 0 <= act_mark < len(marks):
            coords = _circle_segments(reg[[act_mark]], 1.25 * r)
            _lines(coords, _rep(COL_SELECTED, len(coords)), 1.5 * ui, viewport)
        if st.show_names:
            for k, m in enumerate(marks):
                x, y = reg[k]
                if -50 <= x <= region.width + 50 and -50 <= y <= region.height + 50:
                    col = COL_ACTIVE if (m.point == active and active) else (
                        COL_UNUSED if not m.use or m.excluded else COL_MARK)
                    label = (m.point or "?") + (" (left out)" if m.excluded else " (off)" if not m.use else "")
                    _text(x + r + 3, y + r + 1, label, col, font_size)

    # the magnifier under the cursor
    if st.show_magnifier and HOVER.get("area") == context.area.as_pointer():
        draw_magnifier(context, crp, photo, space.image, vm, HOVER["xy"], st, ui)

    # status lines: which photo, what the next click does, the live solve
    for k, (line, col) in enumerate(status_lines(context, crp, photo, geo, info)):
        _text(12 * ui, region.height - (24 + 18 * k) * ui, line, col, int(13 * ui))
    gpu.state.blend_set('NONE')


def status_lines(context, crp, photo, geo, info):
    """The lines at the top of the Image Editor: [(text, colour)]."""
    from . import marking
    marks = photo.marks
    n_pred = len(geo["pred_names"]) if geo else 0
    n_hid = len(geo.get("hidden", ())) if geo else 0
    state = "oriented" if photo.oriented else "not oriented"
    rms = f", RMS {photo.rms_px:.2f} px" if photo.oriented and photo.rms_px > 0 else ""
    line = f"{photo.name}: {len(marks)} marks, {state}{rms}"
    if n_pred:
        line += f", {n_pred} predicted" + (f" ({n_hid} hidden)" if n_hid else "")
    out = [(line, (1, 1, 1, 0.95))]
    if "residual_scale" in info:
        out.append((f"Residuals x {info['residual_scale']:.3g} (largest {info['residual_max']:.3g} px)",
                    (0.8, 0.8, 0.8, 0.9)))
    ms = getattr(context.scene, "crp_marking", None)
    try:
        name, why = marking.suggest_name(crp, photo, ms=ms)
        out.append((f"Next click: {name} ({why})", COL_PRED))
    except (AttributeError, ValueError, RuntimeError):
        pass
    if crp.live.enabled and crp.live.state:
        out.append((f"Live: {crp.live.state}", (0.8, 0.8, 0.8, 0.9)))
    return out


# -- the magnifier -----------------------------------------------------------------------------------------
#: the area and region position of the cursor (set by crp.mark_hover and the mark drag)
HOVER = {}
MAGNIFIER_PX = 200.0
MAGNIFIER_OFFSET = 40.0


def draw_magnifier(context, crp, photo, image, vm, cursor, st, ui):
    """A square beside the cursor showing the photo around it at ``st.magnifier_zoom``
    screen pixels per photo pixel, with a cross-hair and the marks in it."""
    region = context.region
    if image is None or not (0 <= cursor[0] <= region.width and 0 <= cursor[1] <= region.height):
        return
    try:
        tex = gpu.texture.from_image(image)
    except (ValueError, RuntimeError, AttributeError):
        return
    box = MAGNIFIER_PX * ui
    zoom = st.magnifier_zoom * ui
    x0, y0 = viewmath.magnifier_box(cursor, (region.width, region.height), box, MAGNIFIER_OFFSET * ui)
    size = vm.size
    centre_px = vm.region_to_px(np.array(cursor, float))
    u0, v0, u1, v1 = viewmath.magnifier_uv(viewmath.px_to_uv(centre_px, size), box, zoom, size)
    shader = gpu.shader.from_builtin('IMAGE')
    quad = ((x0, y0), (x0 + box, y0), (x0 + box, y0 + box), (x0, y0 + box))
    uvs = ((u0, v0), (u1, v0), (u1, v1), (u0, v1))
    batch = batch_for_shader(shader, 'TRI_FAN', {"pos": quad, "texCoord": uvs})
    shader.bind()
    shader.uniform_sampler("image", tex)
    batch.draw(shader)
    viewport = (region.width, region.height)
    # frame and cross-hair
    c = (x0 + box / 2, y0 + box / 2)
    frame = np.array([quad[0], quad[1], quad[1], quad[2], quad[2], quad[3], quad[3], quad[0]], float)
    _lines(frame, _rep((1, 1, 1, 0.9), len(frame)), 1.5 * ui, viewport)
    _lines(_cross_segments(np.array([c]), 14 * ui, 4 * ui), _rep((0.3, 1.0, 0.3, 0.9), 8), 1.0 * ui, viewport)
    # the marks inside, at the magnifier's scale
    if len(photo.marks):
        xy = np.array([m.xy() for m in photo.marks], float)
        inner = np.column_stack([c[0] + (xy[:, 0] - centre_px[0]) * zoom, c[1] - (xy[:, 1] - centre_px[1]) * zoom])
        inside = (np.abs(inner[:, 0] - c[0]) < box / 2) & (np.abs(inner[:, 1] - c[1]) < box / 2)
        if inside.any():
            coords = _circle_segments(inner[inside], 0.8 * st.point_size * ui)
            _lines(coords, _rep(COL_MARK, len(coords)), 1.5 * ui, viewport)
    _text(x0 + 6 * ui, y0 + 6 * ui, f"x {st.magnifier_zoom:g}  ({centre_px[0]:.1f}, {centre_px[1]:.1f}) px",
          (1, 1, 1, 0.95), int(11 * ui))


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
