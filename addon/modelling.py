# SPDX-License-Identifier: GPL-3.0-or-later
"""Modelling over the photos: from solved points to textured geometry and measurements.

* **The points mesh** ("Photogrammetry Points", in the Photogrammetry
  collection): a vertex per solved point, the point's id as a vertex group
  and as the integer attribute ``crp_point`` (an index into the mesh's id list
  ``mesh["crp_point_ids"]``).  :func:`sync` keeps it in step with the solve:
  the SAME object, its vertices moved to the solved points after every scene
  build (a vertex of a point that is no longer solved stays where it was), new
  points appended.  Faces are made on this mesh, so they follow the points.
* **Faces**: from picked points (ordered around their plane, facing the
  cameras), and "rectangle from three corners" (two corners and a point of the
  opposite side; the other two corners are derived vertices, recomputed from
  the three points on every sync).
* **Fits**: a plane or a cylinder through picked points (solver.geometry.fitting):
  sigma and the worst point reported, an object in the "Model" collection that
  is refitted on every sync.
* **Photo textures**: a photo projected onto faces (UVs from its solved camera
  onto the UNDISTORTED photo, a material showing it), or the best photo per face
  (the largest, most frontal view that sees the whole face unoccluded by other
  faces) with a seam-aware blend: where two photos meet, the faces on both sides
  mix them half and half at the shared vertices, fading to their own photo inside.
  The UVs are recomputed on every sync.
* **Measurements**: distance, angle, distance from a plane through points,
  with standard deviations from the joint covariance of the points
  (solver.measure), listed in the panel and copied to the clipboard.
* **Scene axes**: origin, X axis, plane and scale from points: the solver's
  user frame (``scene.crp.frame``), applied by solving again, so that the
  cameras, points, mesh, fits, textures and measurements all follow.

Points are named by an operator's ``points`` argument (ids separated by spaces
or commas), else taken from the selection: the selected vertices of the points
mesh in Edit Mode, else the selected point empties, else the "picked" list of
the Model panel (filled from the Points list).
"""
from __future__ import annotations

import json
import re

import bmesh
import bpy
import numpy as np
from bpy.props import BoolProperty, CollectionProperty, EnumProperty, FloatProperty, PointerProperty, StringProperty
from bpy.types import Operator, Panel, PropertyGroup
from mathutils import Vector
from mathutils.bvhtree import BVHTree

from . import bridge
from . import scene as crp_scene

MESH_NAME = "Photogrammetry Points"
MESH_ROLE = "points_mesh"
MODEL_ROLE = "model"  # the child collection of the fitted planes and cylinders
ATTR_POINT = "crp_point"  # INT vertex attribute: index into IDS_KEY (-1: a derived vertex)
IDS_KEY = "crp_point_ids"
DERIVED_KEY = "crp_derived"  # JSON {vertex index: [rule, point ids...]}
PHOTOS_KEY = "crp_photos"  # photo names the face attributes index
ATTR_PHOTO_A, ATTR_PHOTO_B = "crp_photo_a", "crp_photo_b"  # INT face attributes (-1: none)
ATTR_BLEND = "crp_blend"  # FLOAT corner attribute: the share of photo B
UV_A, UV_B = "crp_uv_a", "crp_uv_b"
FIT_KEY = "crp_fit"  # JSON on a fitted object: {"kind": "plane"|"cylinder", "points": [...]}
#: a fitted plane's quad reaches this far beyond the points (share of their extent)
PLANE_MARGIN = 0.05
CYLINDER_SEGMENTS = 32
#: face samples moved this share toward the centroid before the occlusion rays
SAMPLE_INSET = 0.1
#: a ray hitting another face closer than this share of its length before its target: occluded
OCCLUSION_RTOL = 1e-4
#: at a seam vertex the faces on both sides show this share of the other photo
SEAM_SHARE = 0.5
#: measurements kept in the panel's list
MEASUREMENTS_KEPT = 50


# -- properties of this module (saved in the .blend) --------------------------------------------
class CRP_PickedPoint(PropertyGroup):
    """A point picked for modelling; its id is ``name``."""


class CRP_Measurement(PropertyGroup):
    kind: StringProperty(name="Kind")
    points: StringProperty(name="Points")
    value: FloatProperty(name="Value", precision=6)
    std: FloatProperty(name="Std", precision=6)
    text: StringProperty(name="Text")


class CRP_Model(PropertyGroup):
    picked: CollectionProperty(type=CRP_PickedPoint)
    active_picked_index: bpy.props.IntProperty(default=-1)
    measurements: CollectionProperty(type=CRP_Measurement)
    active_measurement_index: bpy.props.IntProperty(default=-1)
    last_fit: StringProperty(name="Last fit", description="The last plane or cylinder fit and its figures")
    photo: StringProperty(name="Photo", description="The photo to project (empty: the best photo per face)")
    blend: BoolProperty(name="Blend seams", default=True,
                        description="Where two photos meet, blend them on the faces on both sides")
    frame_distance: FloatProperty(name="Distance", min=0.0, precision=5, default=1.0,
                                  description="The distance between the two scale points, in object units")


# -- points ---------------------------------------------------------------------------------------
def _ids(text: str) -> list:
    return [t for t in re.split(r"[\s,;]+", text.strip()) if t]


def solved_xyz(crp) -> dict:
    """{point id: (3,) float64} of the solved points (scene frame, like the empties)."""
    return {p.name: np.array(p.xyz, float) for p in crp.points if p.solved}


def points_object(scene, create=True):
    """The points mesh object (created in the Photogrammetry collection when missing)."""
    for obj in bpy.data.objects:
        if obj.get(crp_scene.ROLE) == MESH_ROLE and obj.type == 'MESH':
            return obj
    if not create:
        return None
    cols = crp_scene.collections(scene)
    me = bpy.data.meshes.new(MESH_NAME)
    me[IDS_KEY] = []
    obj = bpy.data.objects.new(MESH_NAME, me)
    obj[crp_scene.ROLE] = MESH_ROLE
    cols["root"].objects.link(obj)
    return obj


def _bmesh(obj):
    """(bmesh, in_edit_mode) of the object's mesh."""
    if obj.mode == 'EDIT':
        return bmesh.from_edit_mesh(obj.data), True
    bm = bmesh.new()
    bm.from_mesh(obj.data)
    return bm, False


def _write(obj, bm, edit):
    if edit:
        bmesh.update_edit_mesh(obj.data)
    else:
        bm.to_mesh(obj.data)
        bm.free()
        obj.data.update()


def _layers(bm):
    L = bm.verts.layers.int.get(ATTR_POINT) or bm.verts.layers.int.new(ATTR_POINT)
    fa = bm.faces.layers.int.get(ATTR_PHOTO_A) or bm.faces.layers.int.new(ATTR_PHOTO_A)
    fb = bm.faces.layers.int.get(ATTR_PHOTO_B) or bm.faces.layers.int.new(ATTR_PHOTO_B)
    bl = bm.loops.layers.float.get(ATTR_BLEND) or bm.loops.layers.float.new(ATTR_BLEND)
    ua = bm.loops.layers.uv.get(UV_A) or bm.loops.layers.uv.new(UV_A)
    ub = bm.loops.layers.uv.get(UV_B) or bm.loops.layers.uv.new(UV_B)
    return L, fa, fb, bl, ua, ub


def _vertex_of(bm, L, ids):
    """{point id: BMVert} of the point vertices."""
    bm.verts.ensure_lookup_table()
    return {ids[v[L]]: v for v in bm.verts if 0 <= v[L] < len(ids)}


def sync(scene) -> dict:
    """Keep the points mesh, the derived vertices, the fits and the textures in step
    with the solved points (called after every scene build).  Returns counts."""
    crp = scene.crp
    xyz = solved_xyz(crp)
    obj = points_object(scene, create=bool(xyz))
    out = {"points": 0, "added": 0, "stale": 0}
    if obj is None:
        return out
    me = obj.data
    ids = list(me.get(IDS_KEY, []))
    bm, edit = _bmesh(obj)
    L, fa, fb, bl, ua, ub = _layers(bm)
    have = _vertex_of(bm, L, ids)
    deform = bm.verts.layers.deform.verify()
    for pid in [p.name for p in crp.points if p.solved and p.name not in have]:
        v = bm.verts.new(xyz[pid])
        v[L] = len(ids)
        ids.append(pid)
        g = obj.vertex_groups.get(pid) or obj.vertex_groups.new(name=pid)
        v[deform][g.index] = 1.0
        have[pid] = v
        out["added"] += 1
    for pid, v in have.items():
        if pid in xyz:
            v.co = xyz[pid]
            out["points"] += 1
        else:
            out["stale"] += 1
    me[IDS_KEY] = ids
    _update_derived(bm, me, have, xyz)
    _write(obj, bm, edit)
    _update_textures(scene, obj)
    _refit(scene)
    return out


def _update_derived(bm, me, have, xyz):
    rules = json.loads(me.get(DERIVED_KEY, "{}"))
    bm.verts.ensure_lookup_table()
    for k, rule in rules.items():
        kind, pts, corner = rule[0], rule[1:4], rule[4]
        if kind != "rectangle" or not all(p in xyz for p in pts) or int(k) >= len(bm.verts):
            continue
        try:
            r = bridge.fitting.rectangle_from_corners(*(xyz[p] for p in pts))
        except bridge.fitting.FitError:
            continue
        bm.verts[int(k)].co = r[corner]


def selected_points(context, text: str = "") -> list:
    """The points an operator works on: ``text`` (ids), else the selected vertices of
    the points mesh in Edit Mode (in selection order), else the selected point empties,
    else the picked list."""
    if text.strip():
        return _ids(text)
    crp = context.scene.crp
    obj = points_object(context.scene, create=False)
    if obj is not None and obj.mode == 'EDIT':
        bm = bmesh.from_edit_mesh(obj.data)
        L = bm.verts.layers.int.get(ATTR_POINT)
        ids = list(obj.data.get(IDS_KEY, []))
        if L is not None:
            hist = [e for e in bm.select_history if isinstance(e, bmesh.types.BMVert)]
            rest = [v for v in bm.verts if v.select and v not in hist]
            out = [ids[v[L]] for v in hist + rest if 0 <= v[L] < len(ids)]
            if out:
                return out
    sel = [o.get("crp_point") for o in getattr(context, "selected_objects", []) or [] if o.get("crp_point")]
    if sel:
        act = context.active_object
        if act is not None and act.get("crp_point") in sel:  # the active one last, as Blender orders
            sel.remove(act.get("crp_point"))
            sel.append(act.get("crp_point"))
        return sel
    return [p.name for p in context.scene.crp_model.picked if crp.points.get(p.name) is not None]


def _solved(crp, ids, need: int):
    xyz = solved_xyz(crp)
    missing = [p for p in ids if p not in xyz]
    if missing:
        raise ValueError(f"point(s) {', '.join(missing)} not solved (or not in the project)")
    if len(ids) < need:
        raise ValueError(f"needs at least {need} points ({len(ids)} given)")
    if len(set(ids)) != len(ids):
        raise ValueError("a point is named twice")
    return np.array([xyz[p] for p in ids], float)


# -- faces ------------------------------------------------------------------------------------------
def _camera_side(crp, ids, centroid) -> np.ndarray:
    """Mean direction from the centroid toward the photos that mark these points (all oriented ones)."""
    idset = set(ids)
    cs = [np.array(ph.center, float) for ph in crp.photos if ph.oriented
          and any(m.point in idset for m in ph.marks)]
    if not cs:
        return np.zeros(3)
    d = np.array(cs) - centroid
    return np.sum(d / np.linalg.norm(d, axis=1)[:, None], axis=0)


def _order_face(crp, ids, X, order):
    """The corners in order around their plane, counter-clockwise seen from the cameras."""
    fit = bridge.fitting.fit_plane(X)
    side = _camera_side(crp, ids, fit.centroid)
    n = fit.normal if float(fit.normal @ side) >= 0 else -fit.normal
    if order == 'AUTO':
        u = fit.axes[0]
        w = np.cross(n, u)
        d = X - fit.centroid
        k = np.argsort(np.arctan2(d @ w, d @ u))
    else:
        k = np.arange(len(ids))
        newell = np.sum(np.cross(X - fit.centroid, np.roll(X, -1, axis=0) - fit.centroid), axis=0)
        if float(newell @ n) < 0:
            k = k[::-1]
    return [ids[i] for i in k]


def face_from_points(scene, ids, order='AUTO'):
    """A face of the points mesh through the points; returns its index."""
    crp = scene.crp
    X = _solved(crp, ids, 3)
    sync(scene)
    obj = points_object(scene)
    ordered = _order_face(crp, ids, X, order)
    bm, edit = _bmesh(obj)
    L = _layers(bm)[0]
    have = _vertex_of(bm, L, list(obj.data.get(IDS_KEY, [])))
    verts = [have[p] for p in ordered]
    if bm.faces.get(verts) is not None:
        if not edit:
            bm.free()
        raise ValueError(f"the face {' '.join(ordered)} exists")
    f = bm.faces.new(verts)
    _clear_face_photo(bm, f)
    bm.faces.index_update()
    index = f.index
    _write(obj, bm, edit)
    return index


def _clear_face_photo(bm, f):
    _, fa, fb, bl, _, _ = _layers(bm)
    f[fa] = f[fb] = -1
    for lp in f.loops:
        lp[bl] = 0.0


def rectangle_from_corners(scene, ids):
    """A rectangular face: corners a and b, the opposite side through c (two derived vertices)."""
    crp = scene.crp
    if len(ids) != 3:
        raise ValueError(f"a rectangle needs three points: two corners and a point of the opposite side "
                         f"({len(ids)} given)")
    X = _solved(crp, ids, 3)
    R = bridge.fitting.rectangle_from_corners(*X)
    sync(scene)
    obj = points_object(scene)
    me = obj.data
    bm, edit = _bmesh(obj)
    L = _layers(bm)[0]
    have = _vertex_of(bm, L, list(me.get(IDS_KEY, [])))
    vc, vd = bm.verts.new(R[2]), bm.verts.new(R[3])
    vc[L] = vd[L] = -1
    loop = [have[ids[0]], have[ids[1]], vc, vd]
    side = _camera_side(crp, ids, R.mean(axis=0))
    nrm = np.cross(R[1] - R[0], R[2] - R[1])
    if float(nrm @ side) < 0:
        loop = loop[::-1]
    f = bm.faces.new(loop)
    _clear_face_photo(bm, f)
    bm.verts.index_update()
    bm.faces.index_update()
    rules = json.loads(me.get(DERIVED_KEY, "{}"))
    rules[str(vc.index)] = ["rectangle", *ids, 2]
    rules[str(vd.index)] = ["rectangle", *ids, 3]
    me[DERIVED_KEY] = json.dumps(rules)
    index = f.index
    _write(obj, bm, edit)
    return index


# -- fits -----------------------------------------------------------------------------------------
def _model_collection(scene):
    cols = crp_scene.collections(scene)
    root = cols["root"]
    for c in root.children:
        if c.get(crp_scene.ROLE) == MODEL_ROLE:
            return c
    c = bpy.data.collections.new("Model")
    c[crp_scene.ROLE] = MODEL_ROLE
    root.children.link(c)
    return c


def _plane_mesh(me, fit, X):
    d = X - fit.centroid
    u, w = fit.axes[0], np.cross(fit.normal, fit.axes[0])
    (u0, u1), (w0, w1) = ((float(np.min(d @ a)), float(np.max(d @ a))) for a in (u, w))
    mu, mw = PLANE_MARGIN * (u1 - u0), PLANE_MARGIN * (w1 - w0)
    corners = [fit.centroid + a * u + b * w for a, b in ((u0 - mu, w0 - mw), (u1 + mu, w0 - mw),
                                                          (u1 + mu, w1 + mw), (u0 - mu, w1 + mw))]
    me.clear_geometry()
    me.from_pydata([tuple(c) for c in corners], [], [(0, 1, 2, 3)])
    me.update()


def _cylinder_mesh(me, fit):
    E = np.stack([np.cross(fit.axis, np.eye(3)[int(np.argmin(np.abs(fit.axis)))])])
    e1 = E[0] / np.linalg.norm(E[0])
    e2 = np.cross(fit.axis, e1)
    t = np.linspace(0, 2 * np.pi, CYLINDER_SEGMENTS, endpoint=False)
    ring = fit.radius * (np.outer(np.cos(t), e1) + np.outer(np.sin(t), e2))
    lo, hi = fit.point + fit.length[0] * fit.axis, fit.point + fit.length[1] * fit.axis
    verts = [tuple(v) for v in np.r_[lo + ring, hi + ring]]
    n = CYLINDER_SEGMENTS
    faces = [(k, (k + 1) % n, n + (k + 1) % n, n + k) for k in range(n)]
    me.clear_geometry()
    me.from_pydata(verts, [], faces)
    me.update()


def fit(scene, kind, ids, create_object=True):
    """Fit a plane or a cylinder through solved points; returns (fit, text, object or None)."""
    crp = scene.crp
    X = _solved(crp, ids, 3 if kind == "plane" else 5)
    f = bridge.fitting.fit_plane(X) if kind == "plane" else bridge.fitting.fit_cylinder(X)
    worst = ids[f.worst]
    if kind == "plane":
        head = f"plane through {len(ids)} points: normal ({f.normal[0]:.4f}, {f.normal[1]:.4f}, {f.normal[2]:.4f})"
    else:
        head = f"cylinder through {len(ids)} points: radius {f.radius:.6g} ± {f.radius_std:.2g}"
    text = (f"{head}; sigma {f.sigma:.3g}; worst point {worst} ({f.residuals[f.worst]:+.3g})"
            if np.isfinite(f.sigma) else f"{head} (exact: no redundancy)")
    obj = None
    if create_object:
        name = f"{kind.capitalize()} fit {' '.join(ids[:6])}" + (" ..." if len(ids) > 6 else "")
        me = bpy.data.meshes.new(name)
        obj = bpy.data.objects.new(name, me)
        obj[FIT_KEY] = json.dumps({"kind": kind, "points": list(ids)})
        _fit_figures(obj, f, ids)
        _model_collection(scene).objects.link(obj)
        _plane_mesh(me, f, X) if kind == "plane" else _cylinder_mesh(me, f)
    scene.crp_model.last_fit = text
    return f, text, obj


def _fit_figures(obj, f, ids):
    obj["crp_sigma"] = float(f.sigma) if np.isfinite(f.sigma) else -1.0
    obj["crp_worst"] = ids[f.worst]
    if hasattr(f, "normal"):
        obj["crp_normal"] = [float(v) for v in f.normal]
        obj["crp_offset"] = float(f.offset)
    else:
        obj["crp_radius"] = float(f.radius)
        obj["crp_axis"] = [float(v) for v in f.axis]


def _refit(scene):
    """Refit the fitted objects after a solve (their points moved)."""
    xyz = solved_xyz(scene.crp)
    for obj in bpy.data.objects:
        spec = obj.get(FIT_KEY)
        if not spec or obj.type != 'MESH':
            continue
        spec = json.loads(spec)
        ids = spec["points"]
        if not all(p in xyz for p in ids):
            continue
        X = np.array([xyz[p] for p in ids], float)
        try:
            if spec["kind"] == "plane":
                f = bridge.fitting.fit_plane(X)
                _plane_mesh(obj.data, f, X)
            else:
                f = bridge.fitting.fit_cylinder(X, axis=obj.get("crp_axis"))
                _cylinder_mesh(obj.data, f)
        except bridge.fitting.FitError:
            continue
        _fit_figures(obj, f, ids)


# -- photo textures -------------------------------------------------------------------------------
def undistorted_px(crp, photo, xyz) -> np.ndarray:
    """Where object points (n, 3) (scene frame) lie on the photo's UNDISTORTED image (pixels),
    and whether they are in front of the camera: ((n, 2), (n,) bool)."""
    cam_props = crp.cameras[photo.camera]
    cam = bridge.camera_model(cam_props)
    R = np.array(photo.R, float).reshape(3, 3)
    X0 = np.array(photo.center, float)
    X = np.asarray(xyz, float).reshape(-1, 3)
    sc = bridge.sensor_camera
    uvw = sc.camera_coordinates(np.broadcast_to(R, (len(X), 3, 3)), X0, X)
    ideal = sc.project_ideal(np.broadcast_to(R, (len(X), 3, 3)), X0, X, cam.params[0])
    px = sc.image_to_pixel(ideal + cam.params[1:3], cam)
    return px, uvw[:, 2] < 0


def _face_uv(crp, photo, X):
    cam = crp.cameras[photo.camera]
    px, front = undistorted_px(crp, photo, X)
    uv = np.column_stack([px[:, 0] / cam.width_px, 1.0 - px[:, 1] / cam.height_px])
    inside = front & np.all((uv >= 0) & (uv <= 1), axis=1)
    return uv, inside


def _photo_image(crp, photo):
    cam = crp.cameras.get(photo.camera)
    try:
        return crp_scene.undistorted_image(photo, cam)
    except (ValueError, RuntimeError, OSError):
        return None


def _material(crp, a: str, b: str = ""):
    """The material showing photo a (blended toward photo b by the corner attribute crp_blend)."""
    name = f"CRP Photo {a}" + (f" + {b}" if b else "")
    mat = bpy.data.materials.get(name)
    if mat is not None and mat.get("crp_photos") == f"{a}|{b}":
        return mat
    mat = mat or bpy.data.materials.new(name)
    mat["crp_photos"] = f"{a}|{b}"
    if bpy.app.version < (5, 0, 0):  # node materials are the only kind from 5.0 on
        mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    out.location = (600, 0)
    bsdf = nt.nodes.new("ShaderNodeBsdfPrincipled")
    bsdf.location = (350, 0)
    nt.links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    if "Roughness" in bsdf.inputs:
        bsdf.inputs["Roughness"].default_value = 1.0

    def tex(photo_name, uv_name, y):
        uvn = nt.nodes.new("ShaderNodeUVMap")
        uvn.uv_map = uv_name
        uvn.location = (-500, y)
        t = nt.nodes.new("ShaderNodeTexImage")
        t.location = (-250, y)
        t.extension = 'EXTEND'
        ph = crp.photos.get(photo_name)
        t.image = _photo_image(crp, ph) if ph is not None else None
        nt.links.new(uvn.outputs["UV"], t.inputs["Vector"])
        return t

    ta = tex(a, UV_A, 200)
    if b:
        tb = tex(b, UV_B, -150)
        att = nt.nodes.new("ShaderNodeAttribute")
        att.attribute_name = ATTR_BLEND
        att.location = (-250, 450)
        mix = nt.nodes.new("ShaderNodeMix")
        mix.data_type = 'RGBA'
        mix.location = (100, 100)
        nt.links.new(att.outputs["Fac"], mix.inputs["Factor"])
        nt.links.new(ta.outputs["Color"], mix.inputs[6])
        nt.links.new(tb.outputs["Color"], mix.inputs[7])
        nt.links.new(mix.outputs[2], bsdf.inputs["Base Color"])
    else:
        nt.links.new(ta.outputs["Color"], bsdf.inputs["Base Color"])
    nt.nodes.active = ta  # the Solid view's texture colour shows the active image
    return mat


def _photo_index(me, name: str) -> int:
    names = list(me.get(PHOTOS_KEY, []))
    if name not in names:
        names.append(name)
        me[PHOTOS_KEY] = names
    return names.index(name)


def _update_textures(scene, obj):
    """UVs of every textured face from its photos' solved cameras, and its material."""
    crp = scene.crp
    me = obj.data
    names = list(me.get(PHOTOS_KEY, []))
    if not names:
        return
    bm, edit = _bmesh(obj)
    _, fa, fb, bl, ua, ub = _layers(bm)
    mats = {}
    for f in bm.faces:
        a, b = f[fa], f[fb]
        if not 0 <= a < len(names):
            continue
        X = np.array([lp.vert.co for lp in f.loops], float)
        pa = crp.photos.get(names[a])
        pb = crp.photos.get(names[b]) if 0 <= b < len(names) else None
        if pa is None or not pa.oriented:
            continue
        uv, _ = _face_uv(crp, pa, X)
        for lp, t in zip(f.loops, uv):
            lp[ua].uv = tuple(t)
        key = (pa.name, pb.name if pb is not None and pb.oriented else "")
        if key[1]:
            uvb, _ = _face_uv(crp, pb, X)
            for lp, t in zip(f.loops, uvb):
                lp[ub].uv = tuple(t)
        if key not in mats:
            mat = _material(crp, *key)
            k = me.materials.find(mat.name)
            if k < 0:
                me.materials.append(mat)
                k = len(me.materials) - 1
            mats[key] = k
        f.material_index = mats[key]
    _write(obj, bm, edit)
    uvl = me.uv_layers.get(UV_A)
    if uvl is not None:
        me.uv_layers.active = uvl


def _target_faces(obj, which):
    bm, edit = _bmesh(obj)
    idx = [f.index for f in bm.faces if (which == 'ALL' or f.select)]
    if not edit:
        bm.free()
    return idx


def project_photo(scene, photo_name, faces):
    """Texture the faces (indices of the points mesh) with one photo; returns (done, outside)."""
    crp = scene.crp
    obj = points_object(scene, create=False)
    ph = crp.photos.get(photo_name)
    if ph is None or not ph.oriented:
        raise ValueError(f"photo {photo_name!r} is not an oriented photo of the project")
    if obj is None:
        raise ValueError("there is no points mesh: make faces first")
    k = _photo_index(obj.data, ph.name)
    bm, edit = _bmesh(obj)
    _, fa, fb, bl, _, _ = _layers(bm)
    bm.faces.ensure_lookup_table()
    done, outside = 0, []
    for i in faces:
        f = bm.faces[i]
        _, inside = _face_uv(crp, ph, np.array([lp.vert.co for lp in f.loops], float))
        if not inside.all():
            outside.append(i)
        f[fa], f[fb] = k, -1
        for lp in f.loops:
            lp[bl] = 0.0
        done += 1
    _write(obj, bm, edit)
    _update_textures(scene, obj)
    return done, outside


def _visibility(crp, photos, faces_xyz, normals, bvh):
    """(n_faces, n_photos) score: the face's projected area in pixels times the cosine of
    its view angle, 0 where the face is not wholly in the photo, turned away, or occluded."""
    S = np.zeros((len(faces_xyz), len(photos)))
    for j, ph in enumerate(photos):
        C = np.array(ph.center, float)
        for i, (X, n) in enumerate(zip(faces_xyz, normals)):
            c = X.mean(axis=0)
            view = C - c
            dist = float(np.linalg.norm(view))
            cos = float(n @ view) / max(dist, 1e-300)
            if cos <= 0:
                continue
            uv, inside = _face_uv(crp, ph, X)
            if not inside.all():
                continue
            cam = crp.cameras[ph.camera]
            p = uv * [cam.width_px, cam.height_px]
            area = 0.5 * abs(float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])))
            samples = np.r_[[c], X + SAMPLE_INSET * (c - X)]
            blocked = False
            for s in samples:
                d = s - C
                L = float(np.linalg.norm(d))
                hit = bvh.ray_cast(Vector(C), Vector(d / L), L * (1 - OCCLUSION_RTOL))
                if hit[0] is not None and hit[2] != i:
                    blocked = True
                    break
            if not blocked:
                S[i, j] = area * cos
    return S


def auto_texture(scene, faces, blend=True):
    """The best photo per face, with the seam blend; returns (textured, untextured)."""
    crp = scene.crp
    obj = points_object(scene, create=False)
    if obj is None or not len(obj.data.polygons):
        raise ValueError("there are no faces: make faces first")
    photos = [ph for ph in crp.photos if ph.oriented and crp.cameras.get(ph.camera) is not None]
    if not photos:
        raise ValueError("no oriented photo")
    bm, edit = _bmesh(obj)
    _, fa, fb, bl, _, _ = _layers(bm)
    bm.faces.ensure_lookup_table()
    bm.verts.ensure_lookup_table()
    allf = list(bm.faces)
    bvh = BVHTree.FromPolygons([tuple(v.co) for v in bm.verts], [[v.index for v in f.verts] for f in allf])
    fxyz = [np.array([v.co for v in f.verts], float) for f in allf]
    nrm = [np.array(f.normal, float) for f in allf]
    S = _visibility(crp, photos, fxyz, nrm, bvh)
    target = set(faces)
    best = {i: int(np.argmax(S[i])) for i in target if S[i].max() > 0}
    names_idx = {j: _photo_index(obj.data, photos[j].name) for j in set(best.values())}
    primary = {}
    for f in allf:  # the photos of faces outside the target stay
        if f.index in best:
            primary[f.index] = best[f.index]
    for f in allf:
        if f.index not in target:
            continue
        f[fb] = -1
        for lp in f.loops:
            lp[bl] = 0.0
        if f.index not in best:
            f[fa] = -1
            continue
        a = best[f.index]
        f[fa] = names_idx[a]
        if not blend:
            continue
        # the neighbours' photos across shared vertices, valid for this face too
        around = {}
        for v in f.verts:
            for g in v.link_faces:
                b = primary.get(g.index)
                if g.index != f.index and b is not None and b != a and S[f.index, b] > 0:
                    around.setdefault(b, set()).add(v.index)
        if not around:
            continue
        b = max(around, key=lambda k: len(around[k]))
        f[fb] = _photo_index(obj.data, photos[b].name)
        for lp in f.loops:
            lp[bl] = SEAM_SHARE if lp.vert.index in around[b] else 0.0
    _write(obj, bm, edit)
    _update_textures(scene, obj)
    return len(best), sorted(target - set(best))


# -- measurements ---------------------------------------------------------------------------------
_measurers = {}


def measurer(crp):
    """The solver's Measurer of the scene's last solve: the adjustment set up anew at
    the solved state (no iteration), cached per result."""
    r = crp.result
    if not r.valid or not r.json or r.stage != "adjustment":
        raise ValueError("measurements need a bundle adjustment: solve first")
    key = hash(r.json)
    if key in _measurers:
        return _measurers[key]
    project, index = bridge.project_from_scene(crp)
    used = np.array([crp.photos[pi].marks[mi].has_residual for pi, mi in index.marks], bool)
    data = json.loads(r.json)
    result = bridge.measure.Result.from_dict(data, project, used_marks=used)
    prec = bridge.measure.rebuild(project, result, expected_sigma0=result.sigma0)
    m = bridge.measure.Measurer(prec, project.point_ids, result.xyz)
    _measurers.clear()
    _measurers[key] = m
    return m


KINDS = (('DISTANCE', "Distance", "The distance between two points"),
         ('ANGLE', "Angle", "The angle A-B-C at B (three points)"),
         ('PLANE_DISTANCE', "Distance from Plane",
          "The distance of the first point from the plane fitted through the others (four or more)"))
KIND_NAMES = {'DISTANCE': "distance", 'ANGLE': "angle", 'PLANE_DISTANCE': "plane distance"}


def measure(scene, kind, ids):
    """One measurement (solver.measure.Measurement), added to the panel's list."""
    crp = scene.crp
    try:
        m = measurer(crp).measure(KIND_NAMES[kind], ids)
    except bridge.ProjectError as e:
        raise ValueError(str(e)) from None
    model = scene.crp_model
    item = model.measurements.add()
    item.kind, item.points = m.kind, " ".join(m.points)
    item.value, item.std, item.text = m.value, m.std, m.text()
    while len(model.measurements) > MEASUREMENTS_KEPT:
        model.measurements.remove(0)
    model.active_measurement_index = len(model.measurements) - 1
    return m


# -- scene axes: the solver's user frame ------------------------------------------------------------
def _control_in_use(crp):
    return not crp.settings.no_control and any(p.kind == 'CONTROL' for p in crp.points)


def set_frame(scene, **fields):
    """Set fields of the user frame (scene.crp.frame) and switch it on."""
    f = scene.crp.frame
    for k, v in fields.items():
        setattr(f, k, v)
    f.use = True
    return bool(f.origin and f.x_axis)


def _resolve(op, context):
    from .operators import solve_and_build
    try:
        result, _ = solve_and_build(context.scene)
    except (bridge.ProjectError, ValueError, RuntimeError, ArithmeticError) as e:
        op.report({'ERROR'}, f"Solve failed: {e}")
        return {'CANCELLED'}
    op.report({'INFO'}, f"Solved in the new frame: {result.datum}")
    return {'FINISHED'}


# -- operators ------------------------------------------------------------------------------------
POINTS_DOC = ("Point ids separated by spaces or commas (empty: the selected vertices of the points mesh, "
              "else the selected point empties, else the picked points)")


def _has_solved(context):
    crp = getattr(context.scene, "crp", None)
    return crp is not None and any(p.solved for p in crp.points)


class _PointsOp:
    points: StringProperty(name="Points", description=POINTS_DOC)

    @classmethod
    def poll(cls, context):
        if not _has_solved(context):
            cls.poll_message_set("Solve first")
            return False
        return True


class CRP_OT_points_to_mesh(Operator):
    """Make (or update) the points mesh: a vertex per solved point, named by vertex groups"""
    bl_idname = "crp.points_to_mesh"
    bl_label = "Points to Mesh"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return _has_solved(context)

    def execute(self, context):
        n = sync(context.scene)
        self.report({'INFO'}, f"Points mesh: {n['points']} points ({n['added']} new"
                    + (f", {n['stale']} not solved any more, left in place" if n['stale'] else "") + ")")
        return {'FINISHED'}


class CRP_OT_face_from_points(_PointsOp, Operator):
    """Make a face of the points mesh through points; it follows them on every solve"""
    bl_idname = "crp.face_from_points"
    bl_label = "Face from Points"
    bl_options = {'REGISTER', 'UNDO'}

    order: EnumProperty(name="Order", items=(
        ('AUTO', "Around", "Order the corners around their plane"),
        ('GIVEN', "As Given", "Keep the order of the points (their selection order)")), default='AUTO')

    def execute(self, context):
        ids = selected_points(context, self.points)
        try:
            i = face_from_points(context.scene, ids, self.order)
        except (ValueError, bridge.fitting.FitError) as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Face {i} through {' '.join(ids)}")
        return {'FINISHED'}


class CRP_OT_rectangle_from_points(_PointsOp, Operator):
    """Make a rectangular face from three points: two corners and a point of the opposite side"""
    bl_idname = "crp.rectangle_from_points"
    bl_label = "Rectangle from 3 Corners"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        ids = selected_points(context, self.points)
        try:
            i = rectangle_from_corners(context.scene, ids)
        except (ValueError, bridge.fitting.FitError) as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Rectangle {i} from {' '.join(ids)}")
        return {'FINISHED'}


class _FitOp(_PointsOp):
    create_object: BoolProperty(name="Create Object", default=True,
                                description="Add the fitted surface to the Model collection (refitted on every solve)")
    kind = "plane"

    def execute(self, context):
        ids = selected_points(context, self.points)
        try:
            _, text, _ = fit(context.scene, self.kind, ids, self.create_object)
        except (ValueError, bridge.fitting.FitError) as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        self.report({'INFO'}, text)
        return {'FINISHED'}


class CRP_OT_fit_plane(_FitOp, Operator):
    """Fit a plane through points by least squares: its sigma and the worst point"""
    bl_idname = "crp.fit_plane"
    bl_label = "Fit Plane"
    bl_options = {'REGISTER', 'UNDO'}
    kind = "plane"


class CRP_OT_fit_cylinder(_FitOp, Operator):
    """Fit a cylinder through points (five or more) by least squares: its radius, sigma and the worst point"""
    bl_idname = "crp.fit_cylinder"
    bl_label = "Fit Cylinder"
    bl_options = {'REGISTER', 'UNDO'}
    kind = "cylinder"


class CRP_OT_project_photo(Operator):
    """Texture faces of the points mesh from a photo (UVs from its solved camera onto the undistorted photo),
    or from the best photo per face"""
    bl_idname = "crp.project_photo"
    bl_label = "Project Photo"
    bl_options = {'REGISTER', 'UNDO'}

    photo: StringProperty(name="Photo", description="The photo's name (empty: the best photo per face)")
    faces: EnumProperty(name="Faces", items=(
        ('SELECTED', "Selected", "The selected faces of the points mesh (all when none is selected)"),
        ('ALL', "All", "Every face of the points mesh")), default='SELECTED')
    blend: BoolProperty(name="Blend Seams", default=True,
                        description="Best photo per face: blend two photos on the faces where they meet")

    @classmethod
    def poll(cls, context):
        obj = points_object(context.scene, create=False) if getattr(context.scene, "crp", None) else None
        if obj is None or not len(obj.data.polygons):
            cls.poll_message_set("Make faces from points first")
            return False
        return True

    def execute(self, context):
        scene = context.scene
        obj = points_object(scene, create=False)
        faces = _target_faces(obj, self.faces) or _target_faces(obj, 'ALL')
        try:
            if self.photo:
                done, outside = project_photo(scene, self.photo, faces)
                msg = f"Photo {self.photo} on {done} face(s)"
                if outside:
                    self.report({'WARNING'}, f"faces {', '.join(map(str, outside[:10]))} reach outside photo "
                                f"{self.photo}: their texture is cut")
            else:
                done, none = auto_texture(scene, faces, self.blend)
                msg = f"Best photos on {done} face(s)"
                if none:
                    self.report({'WARNING'}, f"no photo sees faces {', '.join(map(str, none[:10]))} whole")
        except ValueError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        self.report({'INFO'}, msg)
        return {'FINISHED'}


class CRP_OT_measure(_PointsOp, Operator):
    """Measure between solved points, with the standard deviation from their joint covariance;
    the result is listed in the Model panel and copied to the clipboard"""
    bl_idname = "crp.measure"
    bl_label = "Measure"
    bl_options = {'REGISTER', 'UNDO'}

    kind: EnumProperty(name="Kind", items=KINDS, default='DISTANCE')
    copy: BoolProperty(name="Copy to Clipboard", default=True)

    def execute(self, context):
        ids = selected_points(context, self.points)
        try:
            m = measure(context.scene, self.kind, ids)
        except ValueError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        text = m.text()
        if self.copy:
            try:
                context.window_manager.clipboard = text
            except (AttributeError, RuntimeError):  # no window system (background)
                pass
        self.report({'INFO'}, text)
        return {'FINISHED'}


class CRP_OT_measure_clear(Operator):
    """Clear the list of measurements"""
    bl_idname = "crp.measure_clear"
    bl_label = "Clear Measurements"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        context.scene.crp_model.measurements.clear()
        return {'FINISHED'}


class CRP_OT_pick_point(Operator):
    """Add the active point of the Points list (or the named one) to the picked points"""
    bl_idname = "crp.pick_point"
    bl_label = "Pick Point"
    bl_options = {'REGISTER', 'UNDO'}

    point: StringProperty(name="Point", description="Point id (empty: the active point of the Points list)")

    def execute(self, context):
        crp = context.scene.crp
        name = self.point or (crp.active_point.name if crp.active_point is not None else "")
        if not name or crp.points.get(name) is None:
            self.report({'ERROR'}, f"no point {name!r}")
            return {'CANCELLED'}
        picked = context.scene.crp_model.picked
        if picked.get(name) is None:
            picked.add().name = name
        return {'FINISHED'}


class CRP_OT_pick_clear(Operator):
    """Clear the picked points"""
    bl_idname = "crp.pick_clear"
    bl_label = "Clear Picked Points"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        context.scene.crp_model.picked.clear()
        return {'FINISHED'}


class _FrameOp(_PointsOp):
    solve: BoolProperty(name="Solve", default=True, description="Solve again so that everything follows")

    @classmethod
    def poll(cls, context):
        crp = getattr(context.scene, "crp", None)
        if crp is None or not any(len(ph.marks) for ph in crp.photos):
            cls.poll_message_set("Mark points first")
            return False
        if _control_in_use(crp):
            cls.poll_message_set("The control points fix the frame (tick Ignore control to choose your own)")
            return False
        return True

    def _points(self, context, n):
        ids = selected_points(context, self.points)
        if len(ids) != n:
            raise ValueError(f"needs {n} point(s) ({len(ids)} given)")
        missing = [p for p in ids if context.scene.crp.points.get(p) is None]
        if missing:
            raise ValueError(f"no point {', '.join(missing)}")
        return ids

    def execute(self, context):
        try:
            complete = self.apply(context)
        except ValueError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        if not complete:
            self.report({'INFO'}, "Frame set; choose the X axis too (an axis through two points) to use it")
            return {'FINISHED'}
        return _resolve(self, context) if self.solve else {'FINISHED'}


class CRP_OT_set_origin(_FrameOp, Operator):
    """Put the scene's origin at a point (the solver's frame from points)"""
    bl_idname = "crp.set_origin"
    bl_label = "Origin at Point"
    bl_options = {'REGISTER', 'UNDO'}

    def apply(self, context):
        (o,) = self._points(context, 1)
        return set_frame(context.scene, origin=o)


class CRP_OT_set_axis(_FrameOp, Operator):
    """The +X axis from the first point through the second (the first becomes the origin)"""
    bl_idname = "crp.set_axis"
    bl_label = "X Axis through 2 Points"
    bl_options = {'REGISTER', 'UNDO'}

    def apply(self, context):
        a, b = self._points(context, 2)
        return set_frame(context.scene, origin=a, x_axis=b)


class CRP_OT_set_plane(_FrameOp, Operator):
    """Origin at the first point, +X through the second, the XY plane (or XZ, vertical) through the third"""
    bl_idname = "crp.set_plane"
    bl_label = "Plane through 3 Points"
    bl_options = {'REGISTER', 'UNDO'}

    vertical: BoolProperty(name="Vertical (XZ)", default=False,
                           description="The third point lies in the XZ plane (a wall) instead of the XY plane")

    def apply(self, context):
        a, b, c = self._points(context, 3)
        return set_frame(context.scene, origin=a, x_axis=b, plane=c, plane_is_z=self.vertical)


class CRP_OT_set_scale(_FrameOp, Operator):
    """The scene's scale from a known distance between two points"""
    bl_idname = "crp.set_scale"
    bl_label = "Scale from Distance"
    bl_options = {'REGISTER', 'UNDO'}

    distance: FloatProperty(name="Distance", min=0.0, precision=5, default=1.0,
                            description="Their distance in object units")

    def apply(self, context):
        a, b = self._points(context, 2)
        if self.distance <= 0:
            raise ValueError("the distance must be positive")
        return set_frame(context.scene, distance_a=a, distance_b=b, distance=self.distance)


# -- the panel (its own, beside panels.py's) --------------------------------------------------------
class CRP_PT_model(Panel):
    bl_label = "Model & Measure"
    bl_idname = "CRP_PT_model"
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Photogrammetry"

    @classmethod
    def poll(cls, context):
        return getattr(context.scene, "crp", None) is not None and hasattr(context.scene, "crp_model")

    def draw(self, context):
        scene = context.scene
        crp, model = scene.crp, scene.crp_model
        layout = self.layout
        layout.operator("crp.points_to_mesh", icon='MESH_DATA')
        box = layout.box()
        row = box.row(align=True)
        row.label(text=f"Picked: {' '.join(p.name for p in model.picked) or '-'}")
        row.operator("crp.pick_point", text="", icon='ADD')
        row.operator("crp.pick_clear", text="", icon='X')
        col = box.column(align=True)
        row = col.row(align=True)
        row.operator("crp.face_from_points", text="Face", icon='MESH_PLANE')
        row.operator("crp.rectangle_from_points", text="Rectangle", icon='MESH_GRID')
        row = col.row(align=True)
        row.operator("crp.fit_plane", text="Fit Plane", icon='MESH_PLANE')
        row.operator("crp.fit_cylinder", text="Fit Cylinder", icon='MESH_CYLINDER')
        if model.last_fit:
            box.label(text=model.last_fit[:120], icon='INFO')
        box = layout.box()
        box.label(text="Photo texture", icon='TEXTURE')
        row = box.row(align=True)
        row.prop_search(model, "photo", crp, "photos", text="")
        row.prop(model, "blend", text="", icon='MOD_SMOOTH')
        op = box.operator("crp.project_photo", text="Project " + (model.photo or "Best Photos"))
        op.photo, op.blend = model.photo, model.blend
        box = layout.box()
        box.label(text="Measure (± from the joint covariance)", icon='DRIVER_DISTANCE')
        row = box.row(align=True)
        for k, label, _ in KINDS:
            row.operator("crp.measure", text=label.replace("Distance from Plane", "To Plane")).kind = k
        for item in list(model.measurements)[-6:]:
            box.label(text=item.text)
        if len(model.measurements):
            box.operator("crp.measure_clear", icon='X')
        box = layout.box()
        box.label(text="Scene axes from points (no control)", icon='ORIENTATION_GLOBAL')
        col = box.column(align=True)
        row = col.row(align=True)
        row.operator("crp.set_origin", text="Origin")
        row.operator("crp.set_axis", text="X Axis")
        row.operator("crp.set_plane", text="Plane")
        row = col.row(align=True)
        row.prop(model, "frame_distance")
        row.operator("crp.set_scale", text="Scale").distance = model.frame_distance


classes = (CRP_PickedPoint, CRP_Measurement, CRP_Model, CRP_OT_points_to_mesh, CRP_OT_face_from_points,
           CRP_OT_rectangle_from_points, CRP_OT_fit_plane, CRP_OT_fit_cylinder, CRP_OT_project_photo,
           CRP_OT_measure, CRP_OT_measure_clear, CRP_OT_pick_point, CRP_OT_pick_clear, CRP_OT_set_origin,
           CRP_OT_set_axis, CRP_OT_set_plane, CRP_OT_set_scale, CRP_PT_model)


def register():
    for c in classes:
        bpy.utils.register_class(c)
    bpy.types.Scene.crp_model = PointerProperty(type=CRP_Model)


def unregister():
    del bpy.types.Scene.crp_model
    for c in reversed(classes):
        bpy.utils.unregister_class(c)
