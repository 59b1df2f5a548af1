# SPDX-License-Identifier: GPL-3.0-or-later
"""The scene of a solve: the add-on's own collection "Photogrammetry" with a
Blender camera per oriented photo (child collection "Cameras") and an empty
per solved point (child collection "Points"), optional precision ellipsoids
("Precision").  Built from ``scene.crp`` (the solved values saved there), so it
can be rebuilt at any time; it touches no object outside these collections.

How a photo becomes a Blender camera (frames: solver/project.py)
-----------------------------------------------------------------
The solver's camera frame is the Blender camera's local frame (x right, y up,
looking along -z), and R turns object vectors into that frame, so the camera's
``matrix_world`` is ``[R^T | X0]``.  A Blender camera is a pinhole without
distortion: it matches the photo *undistorted* by the solved distortion (its
ideal image), which is what the background shows.  Lens = c; the sensor is the
photo's size in mm along its longer side (sensor fit horizontal or vertical);
the principal point (x0, y0) is the lens shift, in units of that side, with
the opposite sign (a positive Blender shift moves the frame, not the axis).
Affinity and shear (b1, b2) are part of the correction, so the ideal image has
square pixels and the render pixel aspect stays 1.
"""
from __future__ import annotations

import hashlib
import os
import re
import tempfile

import bpy
import numpy as np
from mathutils import Matrix, Vector

from . import bridge
from .precision import doubles

ROOT_NAME = "Photogrammetry"
ROLE = "crp_role"  # custom property on our collections: root / cameras / points / precision
CHILDREN = (("cameras", "Cameras"), ("points", "Points"), ("precision", "Precision"))
DISPLAY = {"TIE": 'PLAIN_AXES', "CONTROL": 'CUBE', "CHECK": 'SPHERE'}


# -- collections --------------------------------------------------------------------------
def _find_collection(role, parent=None):
    pool = parent.children if parent is not None else bpy.data.collections
    for c in pool:
        if c.get(ROLE) == role:
            return c
    return None


def collections(scene, create=True, tx=None) -> dict:
    """Our collections by role (root, cameras, points, precision), created and linked if missing
    (``tx``: a :class:`Transaction` that removes them again on rollback)."""
    root = _find_collection("root")
    if root is None:
        if not create:
            return {}
        root = bpy.data.collections.new(ROOT_NAME)
        root[ROLE] = "root"
        if tx is not None:
            tx.created(root)
    if create and root.name not in scene.collection.children and not _in_tree(scene.collection, root):
        scene.collection.children.link(root)
        if tx is not None:
            tx.on_rollback(lambda: root.name in scene.collection.children and scene.collection.children.unlink(root))
    out = {"root": root}
    for role, name in CHILDREN:
        c = _find_collection(role, root)
        if c is None and create:
            c = bpy.data.collections.new(name)
            c[ROLE] = role
            root.children.link(c)
            if tx is not None:
                tx.created(c)
        out[role] = c
    return out


def _in_tree(parent, coll):
    return any(c == coll or _in_tree(c, coll) for c in parent.children)


def _our_objects(coll, key):
    return {o.get(key): o for o in coll.objects if o.get(key) is not None}


def _remove_object(obj):
    data = obj.data
    bpy.data.objects.remove(obj, do_unlink=True)
    if data is not None and data.users == 0:
        if isinstance(data, bpy.types.Camera):
            bpy.data.cameras.remove(data)
        elif isinstance(data, bpy.types.Mesh) and data.get(ROLE) is None:
            bpy.data.meshes.remove(data)


# -- all or nothing ----------------------------------------------------------------------------
class Transaction:
    """The changes of one scene build, undone together when the build fails.

    Attributes are set through :meth:`set` (the old value is kept), new
    data-blocks are announced with :meth:`created` (removed on rollback),
    removals of our old objects wait in :meth:`remove` until :meth:`commit`,
    and anything else registers its own undo with :meth:`on_rollback`."""

    def __init__(self):
        self._undo = []  # callables, run in reverse order on rollback
        self._remove = []
        self._done = []  # callables, run on commit

    def set(self, target, attr, value):
        old = getattr(target, attr)
        if isinstance(old, (str, int, float, bool, type(None), bpy.types.ID)):
            pass
        elif isinstance(old, (Matrix, Vector)):  # views into the data: keep a copy
            old = old.copy()
        else:
            old = tuple(old)
        setattr(target, attr, value)
        self._undo.append(lambda: setattr(target, attr, old))

    def set_matrix(self, obj, matrix):
        """obj.matrix_world = matrix; undone through the transform channels it
        decomposes into (restoring a matrix would round the rotation)."""
        old = {a: getattr(obj, a).copy() for a in ("location", "rotation_euler", "rotation_quaternion", "scale")}
        old["rotation_axis_angle"] = tuple(obj.rotation_axis_angle)
        mode = obj.rotation_mode
        obj.matrix_world = matrix

        def undo():
            obj.rotation_mode = mode
            for a, v in old.items():
                setattr(obj, a, v)
        self._undo.append(undo)

    def set_item(self, target, key, value):
        had, old = key in target, target.get(key)
        target[key] = value
        self._undo.append(lambda: target.__setitem__(key, old) if had else target.pop(key, None))

    def created(self, datablock):
        self._undo.append(lambda: _remove_datablock(datablock))

    def on_rollback(self, undo):
        self._undo.append(undo)

    def on_commit(self, done):
        """``done()`` runs once the build has succeeded (e.g. to drop a kept copy)."""
        self._done.append(done)

    def remove(self, obj):
        self._remove.append(obj)

    def commit(self):
        for obj in self._remove:
            _remove_object(obj)
        for done in self._done:
            done()
        self._undo.clear()
        self._remove.clear()
        self._done.clear()

    def rollback(self):
        while self._undo:
            try:
                self._undo.pop()()
            except (ReferenceError, RuntimeError, KeyError):  # already gone
                pass
        self._remove.clear()
        self._done.clear()


def _remove_datablock(db):
    if isinstance(db, bpy.types.Object):
        _remove_object(db)
    elif isinstance(db, bpy.types.Collection):
        bpy.data.collections.remove(db)
    elif isinstance(db, bpy.types.Image):
        bpy.data.images.remove(db)
    elif isinstance(db, bpy.types.Camera):
        bpy.data.cameras.remove(db)
    elif isinstance(db, bpy.types.Mesh):
        bpy.data.meshes.remove(db)


def _save_backgrounds(tx, cam_data):
    """Undo for _set_background: the camera's background list as it was."""
    before = [(bg.source, bg.image, bg.frame_method, bg.alpha, bg.display_depth) for bg in cam_data.background_images]
    show = cam_data.show_background_images

    def undo():
        bgs = cam_data.background_images
        bgs.clear()
        for source, image, method, alpha, depth in before:
            bg = bgs.new()
            bg.source, bg.image, bg.frame_method, bg.alpha, bg.display_depth = source, image, method, alpha, depth
        cam_data.show_background_images = show
    tx.on_rollback(undo)


# -- camera geometry -------------------------------------------------------------------------
def camera_name(photo_id: str) -> str:
    """The camera object of a photo is "Photo <id>", so that it never takes the
    name of a point's empty (photos and points are often both numbered)."""
    return f"Photo {photo_id}"


def photo_matrix(photo) -> Matrix:
    """matrix_world of a photo's camera: rotation R^T (camera -> world), translation X0."""
    R = np.array(doubles(photo, "R")).reshape(3, 3)
    M = np.eye(4)
    M[:3, :3] = R.T
    M[:3, 3] = doubles(photo, "center")
    return Matrix(M.tolist())


def camera_data_values(cam_props) -> dict:
    """Lens, sensor and shift of a Blender camera from the crp camera's solved values
    (attribute name -> value, in the order to set them)."""
    p = cam_props.best_params()
    w_mm = cam_props.width_px * cam_props.pixel_size()
    h_mm = cam_props.height_px * cam_props.pixel_size()
    landscape = cam_props.width_px >= cam_props.height_px
    size = w_mm if landscape else h_mm
    return {"type": 'PERSP', "lens_unit": 'MILLIMETERS', "lens": p[0],
            "sensor_fit": 'HORIZONTAL' if landscape else 'VERTICAL', "sensor_width": w_mm, "sensor_height": h_mm,
            "shift_x": -p[1] / size, "shift_y": -p[2] / size}


def set_camera_data(cam_data, cam_props, tx=None):
    """Lens, sensor and shift of a Blender camera from the crp camera's solved values."""
    for attr, value in camera_data_values(cam_props).items():
        if tx is None:
            setattr(cam_data, attr, value)
        else:
            tx.set(cam_data, attr, value)


def look_through(scene, photo):
    """Make a photo's camera the scene camera, with the photo's render resolution."""
    crp = scene.crp
    cam = crp.cameras.get(photo.camera)
    obj = photo.object
    if cam is None or obj is None or obj.name not in scene.objects:
        raise ValueError(f"photo {photo.name!r} has no camera in the scene (solve and build the scene first)")
    r = scene.render
    r.resolution_x, r.resolution_y = cam.width_px, cam.height_px
    r.resolution_percentage = 100
    r.pixel_aspect_x = r.pixel_aspect_y = 1.0
    scene.camera = obj
    return obj


# -- undistorted backgrounds ---------------------------------------------------------------------
def cache_dir() -> str:
    """Where undistorted copies go: beside the .blend when saved, else the extension's
    user folder, else the temp folder.  Never inside the add-on."""
    if bpy.data.filepath:
        d = os.path.join(os.path.dirname(bpy.data.filepath), "crp_undistorted")
    else:
        d = None
        try:
            from .preferences import ROOT_PACKAGE
            d = bpy.utils.extension_path_user(ROOT_PACKAGE, path="undistorted", create=True)
        except (ValueError, AttributeError, RuntimeError, TypeError, OSError):
            d = None
        d = d or os.path.join(tempfile.gettempdir(), "crp_undistorted")
    os.makedirs(d, exist_ok=True)
    return d


def _load_image(path, tx=None):
    before = len(bpy.data.images)
    img = bpy.data.images.load(path, check_existing=True)
    if tx is not None and len(bpy.data.images) > before:
        tx.created(img)
    return img


def photo_image(photo, tx=None):
    """The photo's Blender image (loaded from its file if needed), or None."""
    img = photo.image
    if img is None and photo.filepath:
        path = bpy.path.abspath(photo.filepath)
        if os.path.exists(path):
            img = _load_image(path, tx)
            if tx is None:
                photo.image = img
            else:
                tx.set(photo, "image", img)
    return img


def _source_key(img) -> str:
    path = bpy.path.abspath(img.filepath) if img.filepath else ""
    if path and os.path.exists(path) and not img.packed_file:
        st = os.stat(path)
        return f"{os.path.abspath(path)}|{st.st_size}|{int(st.st_mtime)}"
    buf = np.empty(len(img.pixels), np.float32)
    img.pixels.foreach_get(buf)
    return hashlib.sha1(buf.tobytes()).hexdigest()


def undistorted_path(photo, cam_props, directory=None, tx=None):
    """(the photo's image, the file its undistorted copy is cached in): the path is
    None without distortion (the photo itself is the background) or without an image."""
    img = photo_image(photo, tx)
    if img is None or not bridge.has_distortion(cam_props):
        return img, None
    w, h = cam_props.width_px, cam_props.height_px
    params = ",".join(f"{v:.17g}" for v in cam_props.best_params())
    key = hashlib.sha1(f"{_source_key(img)}|{w}x{h}@{cam_props.pixel_size():.17g}|{params}".encode()).hexdigest()[:16]
    ext = ".jpg" if img.file_format == 'JPEG' else ".png"
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", photo.name)
    return img, os.path.join(directory or cache_dir(), f"{safe}_{key}{ext}")


def photo_pixels(photo, img, cam_props) -> np.ndarray:
    """The photo's colour pixels, rows top-down (h, w, <= 3 channels), float32."""
    w, h = cam_props.width_px, cam_props.height_px
    if tuple(img.size) != (w, h):
        raise ValueError(f"photo {photo.name!r} is {img.size[0]} x {img.size[1]} px, its camera "
                         f"{cam_props.name!r} {w} x {h} px")
    ch = img.channels
    buf = np.empty(w * h * ch, np.float32)
    img.pixels.foreach_get(buf)
    return buf.reshape(h, w, ch)[::-1, :, :min(ch, 3)]  # colour only: the copy is opaque


def write_undistorted(photo, img, path, und, tx=None):
    """Save undistorted pixels (rows top-down) as the cached copy at ``path``; returns it loaded."""
    h, w = und.shape[:2]
    out = np.ones((h, w, 4), np.float32)
    out[..., :3] = und[..., :1] if und.shape[2] == 1 else und[..., :3]
    tmp = bpy.data.images.new("crp-undistort-tmp", w, h, alpha=True)
    try:
        tmp.colorspace_settings.name = img.colorspace_settings.name
    except TypeError:
        pass
    tmp.pixels.foreach_set(np.ascontiguousarray(out[::-1]).ravel())
    tmp.filepath_raw = path
    tmp.file_format = 'JPEG' if path.endswith(".jpg") else 'PNG'
    tmp.save()
    bpy.data.images.remove(tmp)
    return load_undistorted(photo, path, tx)


def load_undistorted(photo, path, tx=None):
    """The cached undistorted copy of a photo, as a Blender image."""
    und = _load_image(path, tx)
    und["crp_undistorted_of"] = photo.name
    return und


def undistorted_image(photo, cam_props, directory=None, tx=None):
    """The photo undistorted by its camera's solved distortion, as a Blender image;
    made once per (photo, camera parameters) and cached on disk.  Without
    distortion, the photo itself.  ``tx``: a Transaction that removes the images
    this loads again on rollback.  (The GUI makes the copies in the background:
    addon/framing.py, with the pieces above.)"""
    img, path = undistorted_path(photo, cam_props, directory, tx)
    if path is None:
        return img
    if os.path.exists(path):
        return load_undistorted(photo, path, tx)
    return write_undistorted(photo, img, path, bridge.undistort_image(photo_pixels(photo, img, cam_props),
                                                                      cam_props), tx)


def _set_background(cam_data, image, tx=None):
    if tx is not None:
        _save_backgrounds(tx, cam_data)
    cam_data.show_background_images = image is not None
    bgs = cam_data.background_images
    while len(bgs) > 1:
        bgs.remove(bgs[-1])
    if image is None:
        if len(bgs):
            bgs.remove(bgs[0])
        return
    bg = bgs[0] if len(bgs) else bgs.new()
    bg.source = 'IMAGE'
    bg.image = image
    bg.frame_method = 'STRETCH'
    bg.alpha = 1.0
    bg.display_depth = 'BACK'


def set_background(cam_data, image):
    """A camera's background image (the GUI's background undistortion, outside a scene build)."""
    _set_background(cam_data, image)


# -- the whole scene -----------------------------------------------------------------------
def scene_extent(crp) -> float:
    pts = [doubles(p, "xyz") for p in crp.points if p.solved]
    pts += [doubles(ph, "center") for ph in crp.photos if ph.oriented]
    if len(pts) < 2:
        return 1.0
    a = np.array(pts, float)
    ext = float(np.max(np.ptp(a, axis=0)))
    return ext if ext > 0 else 1.0


def _unit_sphere(tx=None):
    for m in bpy.data.meshes:
        if m.get(ROLE) == "ellipsoid":
            return m
    import bmesh
    mesh = bpy.data.meshes.new("CRP ellipsoid")
    if tx is not None:
        tx.created(mesh)
    bm = bmesh.new()
    bmesh.ops.create_uvsphere(bm, u_segments=24, v_segments=12, radius=1.0)
    bm.to_mesh(mesh)
    bm.free()
    mesh[ROLE] = "ellipsoid"
    return mesh


def _ellipsoid_matrix(pt, scale) -> Matrix:
    if pt.has_cov:
        xx, yy, zz, xy, xz, yz = doubles(pt, "cov")
        C = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]], float)
        lam, V = np.linalg.eigh(C)
        if np.linalg.det(V) < 0:
            V[:, 0] = -V[:, 0]
        A = V @ np.diag(np.sqrt(np.clip(lam, 0, None)) * scale)
    else:
        A = np.diag(np.array(doubles(pt, "std")) * scale)
    M = np.eye(4)
    M[:3, :3] = A
    M[:3, 3] = doubles(pt, "xyz")
    return Matrix(M.tolist())


def build_scene(scene, *, backgrounds=None, cache=None) -> dict:
    """Create or update the "Photogrammetry" collection from ``scene.crp``, all or
    nothing: when anything fails (or the build is interrupted), every object,
    collection, image and pointer is as it was before and the error propagates.
    ``cache``: folder for the undistorted photos (default: :func:`cache_dir`).
    Returns counts {cameras, points, ellipsoids, removed} and warnings (list of text)."""
    tx = Transaction()
    try:
        counts = _build(scene, tx, True if backgrounds is None else backgrounds, cache)
    except BaseException:
        tx.rollback()
        raise
    tx.commit()
    _settle_names(scene)
    return counts


def _settle_names(scene):
    """Objects made while an old one of the same name still existed got a ".001"
    suffix: give them their names now that the old ones are gone."""
    cols = collections(scene, create=False)
    for role, key, name_of in (("cameras", "crp_photo", camera_name), ("points", "crp_point", str)):
        c = cols.get(role)
        for obj in (c.objects if c is not None else ()):
            want = name_of(obj.get(key, ""))
            if obj.get(key) is not None and obj.name != want and bpy.data.objects.get(want) is None:
                obj.name = want


def _build(scene, tx, backgrounds, cache) -> dict:
    crp = scene.crp
    st = crp.settings
    cols = collections(scene, tx=tx)
    ext = scene_extent(crp)
    counts = {"cameras": 0, "points": 0, "ellipsoids": 0, "removed": 0, "warnings": []}

    def new_object(name, data, key, value, coll):
        obj = bpy.data.objects.new(name, data)
        tx.created(obj)
        obj[key] = value
        coll.objects.link(obj)
        return obj

    def rename(obj, name):
        if obj.name != name and bpy.data.objects.get(name) is None:
            tx.set(obj, "name", name)

    def drop_unwanted(have, wanted, items=()):
        """Remove our objects whose names are no longer wanted; the items (photos, points)
        that pointed at one point at nothing."""
        for name, obj in have.items():
            if name not in wanted:
                tx.remove(obj)
                counts["removed"] += 1
        for item in items:
            if item.name not in wanted and item.object is not None:
                tx.set(item, "object", None)

    # cameras
    have = _our_objects(cols["cameras"], "crp_photo")
    wanted = set()
    for ph in crp.photos:
        cam_props = crp.cameras.get(ph.camera)
        if not ph.oriented or cam_props is None:
            continue
        wanted.add(ph.name)
        obj = have.get(ph.name)
        name = camera_name(ph.name)
        if obj is None or obj.type != 'CAMERA':
            if obj is not None:
                tx.remove(obj)
            data = bpy.data.cameras.new(name)
            tx.created(data)
            obj = new_object(name, data, "crp_photo", ph.name, cols["cameras"])
        else:
            rename(obj, name)
        set_camera_data(obj.data, cam_props, tx)
        tx.set(obj.data, "display_size", 0.05 * ext)
        tx.set(obj.data, "clip_start", min(0.1, 1e-3 * ext))
        tx.set(obj.data, "clip_end", max(100.0, 100.0 * ext))
        tx.set_matrix(obj, photo_matrix(ph))
        if backgrounds:
            try:
                img = undistorted_image(ph, cam_props, cache, tx) if st.undistort_backgrounds \
                    else photo_image(ph, tx)
            except (ValueError, RuntimeError, OSError) as e:  # a background never stops the scene
                counts["warnings"].append(f"photo {ph.name}: no undistorted background ({e})")
                img = photo_image(ph, tx) if not isinstance(e, ValueError) else None
            _set_background(obj.data, img, tx)
        tx.set(ph, "object", obj)
        counts["cameras"] += 1
    drop_unwanted(have, wanted, crp.photos)

    # points
    size = st.empty_size if st.empty_size > 0 else 0.01 * ext
    have = _our_objects(cols["points"], "crp_point")
    wanted = set()
    for pt in crp.points:
        if not pt.solved:
            continue
        wanted.add(pt.name)
        obj = have.get(pt.name)
        if obj is None or obj.type != 'EMPTY':
            if obj is not None:
                tx.remove(obj)
            obj = new_object(pt.name, None, "crp_point", pt.name, cols["points"])
        else:
            rename(obj, pt.name)
        tx.set(obj, "empty_display_type", DISPLAY[pt.kind])
        tx.set(obj, "empty_display_size", size)
        tx.set_item(obj, "crp_kind", pt.kind)
        tx.set_matrix(obj, Matrix.Translation(doubles(pt, "xyz")))
        tx.set(obj, "show_name", True)
        tx.set(pt, "object", obj)
        counts["points"] += 1
    drop_unwanted(have, wanted, crp.points)

    # precision ellipsoids
    have = _our_objects(cols["precision"], "crp_ellipsoid")
    wanted = set()
    if st.show_ellipsoids:
        mesh = _unit_sphere(tx)
        for pt in crp.points:
            if not pt.solved or not (pt.has_cov or any(s > 0 for s in doubles(pt, "std"))):
                continue
            wanted.add(pt.name)
            obj = have.get(pt.name)
            if obj is None:
                obj = new_object(pt.name + " precision", mesh, "crp_ellipsoid", pt.name, cols["precision"])
                obj.display_type = 'WIRE'
                obj.hide_render = True
            tx.set_matrix(obj, _ellipsoid_matrix(pt, st.ellipsoid_scale))
            counts["ellipsoids"] += 1
    drop_unwanted(have, wanted)
    _keep_model_meshes(cols, tx)
    from .modelling import sync as sync_model  # the points mesh, fits and textures follow the points
    counts["model"] = sync_model(scene)
    return counts


def _keep_model_meshes(cols, tx):
    """The modelling objects (the points mesh, fitted planes and cylinders) are changed
    in place by the modelling sync: keep a copy of each mesh and transform, put back if
    the build rolls back."""
    roles = {"crp_photo", "crp_point", "crp_ellipsoid"}
    root = cols.get("root")
    for obj in (root.all_objects if root is not None else ()):
        if obj.type != 'MESH' or roles & set(obj.keys()):
            continue
        mesh, copy, matrix = obj.data, obj.data.copy(), obj.matrix_world.copy()

        def undo(obj=obj, mesh=mesh, copy=copy, matrix=matrix):
            obj.data = copy
            copy.name = mesh.name
            obj.matrix_world = matrix
            if mesh.users == 0:
                bpy.data.meshes.remove(mesh)
        tx.on_rollback(undo)
        tx.on_commit(lambda copy=copy: bpy.data.meshes.remove(copy) if copy.users == 0 else None)
