# SPDX-License-Identifier: GPL-3.0-or-later
"""Everything the add-on keeps, saved in the .blend: ``bpy.types.Scene.crp``.

Ids are the ``name`` of each item (cameras, photos, points), so that
``crp.photos.get("IMG_0001")`` works and UI lists filter by name.  Marks and
scale bars refer to points by name (text); a mark may name a point that is not
(yet) in ``crp.points``: the bridge treats it as a tie point.

Units and frames are those of the solver (solver/project.py): pixels with the
origin at the top-left corner of the image, x right, y down (the centre of the
top-left pixel is (0.5, 0.5)); image mm from the image centre, y up; object
coordinates in object units.

Blender stores float properties in single precision, which is not enough for
map coordinates (5 000 000 m has a float32 step of 0.5 m).  Object
coordinates in ``crp`` (control, check, solved points, camera centres) are
therefore held *relative to* ``crp.offset`` (a whole-number shift, int32),
which the bridge adds back before solving (in float64) and which the scene
leaves out (the Blender scene is in the shifted frame, like any georeferenced
scene).  ``crp.offset`` is (0, 0, 0) unless the imported control is large.

Double precision.  Blender float properties hold 32 bits: near X 9000 m a
float32 step is 0.5 mm, on an 8000 px photo 0.0005 px.  Every value listed in
:data:`DOUBLES` is therefore kept as a 64-bit IDProperty under the property's
own name (``item["x_px"] = 1234.5678``): Blender's RNA accepts a double
IDProperty for a float property, so the UI shows and edits it as before (at
float precision: a value typed in the UI is rounded to float32), while
:func:`double` / :func:`doubles` read, and :func:`set_double` /
:func:`set_doubles` write, all 64 bits.  The doubles are saved in the .blend,
kept by undo and survive a reload.  Code that reads or writes these values for
computation must go through these four functions (or the methods built on
them: ``CRP_Mark.xy``, ``CRP_Camera.values`` ...); ``item.x_px`` is the float32
view.  Assigning through RNA (``item.x_px = v``) stores float32 precision.
"""
import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, FloatVectorProperty,
                       IntProperty, IntVectorProperty, PointerProperty, StringProperty)
from bpy.types import PropertyGroup

from .bridge import PARAM_NAMES  # the camera parameters, in the solver's order (solver.project.PARAM_NAMES)

from .precision import double, doubles, set_double, set_doubles  # noqa: F401  (re-exported)

PARAM_LABELS = {"c": "Principal distance c (mm)", "x0": "Principal point x0 (mm)",
                "y0": "Principal point y0 (mm)", "k1": "Radial k1", "k2": "Radial k2", "k3": "Radial k3",
                "p1": "Decentring p1", "p2": "Decentring p2", "b1": "Affinity b1", "b2": "Shear b2"}


class CRP_Text(PropertyGroup):
    """One line of text (warnings); the text is ``name``."""


# -- cameras ----------------------------------------------------------------------
def _param_props():
    ann = {}
    for n in PARAM_NAMES:
        ann[n] = FloatProperty(name=n, description=PARAM_LABELS[n] + ": the known value, or the first guess when"
                               " estimated", default=0.0, precision=6 if n in ("c", "x0", "y0") else 9)
        ann["est_" + n] = BoolProperty(name="Estimate " + n, description="Estimate " + PARAM_LABELS[n]
                                       + " in the adjustment (self-calibration)", default=False)
        ann["prior_" + n] = FloatProperty(name="Prior sigma " + n, description="A-priori standard deviation of "
                                          + n + " when estimated (0 = none)", default=0.0, min=0.0, precision=9)
    return ann


class CRP_Camera(PropertyGroup):
    """A camera body and lens shared by photos (interior orientation).  Id: ``name``."""
    __annotations__ = {
        "width_px": IntProperty(name="Width", description="Image width in pixels", default=4000, min=1),
        "height_px": IntProperty(name="Height", description="Image height in pixels", default=3000, min=1),
        "pixel_mm": FloatProperty(name="Pixel size (mm)", description="Pixel pitch in mm (square pixels)",
                                  default=0.005, min=1e-6, precision=6),
        **_param_props(),
        # what EXIF said (informative; the grouping key of imported photos)
        "make": StringProperty(name="Make"),
        "model": StringProperty(name="Model"),
        "lens": StringProperty(name="Lens"),
        "focal_35mm": FloatProperty(name="35 mm equivalent", description="EXIF FocalLengthIn35mmFilm", default=0.0),
        # the last solve
        "solved": BoolProperty(name="Solved", description="The values below come from the last solve",
                               default=False),
        "solved_params": FloatVectorProperty(name="Solved", size=len(PARAM_NAMES), precision=9,
                                             description="Solved " + " ".join(PARAM_NAMES)),
        "solved_std": FloatVectorProperty(name="Std", size=len(PARAM_NAMES), precision=9,
                                          description="Standard deviations of the solved parameters (0 = fixed)"),
    }

    def values(self):
        """The known / first values (doubles) as a list in PARAM_NAMES order."""
        return [double(self, n) for n in PARAM_NAMES]

    def set_values(self, values):
        for n, v in zip(PARAM_NAMES, values, strict=True):
            set_double(self, n, v)

    def priors(self):
        """A-priori standard deviations (doubles) in PARAM_NAMES order, 0 = none."""
        return [double(self, "prior_" + n) for n in PARAM_NAMES]

    def pixel_size(self) -> float:
        return double(self, "pixel_mm")

    def estimate(self):
        return tuple(n for n in PARAM_NAMES if getattr(self, "est_" + n))

    def best_params(self):
        """The solved values when there are any, else the known / first values (doubles)."""
        return doubles(self, "solved_params") if self.solved else self.values()


# -- photos and marks -----------------------------------------------------------------
class CRP_Mark(PropertyGroup):
    """A measurement of one point on one photo (pixel frame)."""
    point: StringProperty(name="Point", description="Name of the point this mark measures")
    x_px: FloatProperty(name="x", description="Column in pixels (0 = left edge)", precision=3)
    y_px: FloatProperty(name="y", description="Row in pixels (0 = top edge)", precision=3)
    sigma_px: FloatProperty(name="Sigma (px)", description="A-priori standard deviation of each coordinate",
                            default=1.0, min=1e-4, precision=3)
    use: BoolProperty(name="Use", description="Use this mark in the solve", default=True)
    # from the last solve
    residual: FloatVectorProperty(name="Residual (px)", size=2, precision=3,
                                  description="Measured minus computed position, in pixels")
    has_residual: BoolProperty(name="Has residual", default=False)
    flagged: BoolProperty(name="Flagged", description="The last solve flagged this mark as a likely blunder",
                          default=False)

    def xy(self):
        """(x, y) in pixels, doubles."""
        return double(self, "x_px"), double(self, "y_px")

    def set_xy(self, x, y):
        set_double(self, "x_px", x)
        set_double(self, "y_px", y)


class CRP_Photo(PropertyGroup):
    """A photo with its marks and its solved exterior orientation.  Id: ``name``."""
    camera: StringProperty(name="Camera", description="Name of the camera (in the camera list) that took it")
    image: PointerProperty(name="Image", type=bpy.types.Image)
    filepath: StringProperty(name="File", subtype='FILE_PATH')
    use: BoolProperty(name="Use", description="Use this photo in the solve", default=True)
    marks: CollectionProperty(type=CRP_Mark)
    active_mark_index: IntProperty(default=-1)
    # from the last solve
    oriented: BoolProperty(name="Oriented", default=False)
    method: StringProperty(name="Method", description="How the photo was first oriented")
    rms_px: FloatProperty(name="RMS (px)", precision=3)
    reason: StringProperty(name="Why not oriented")
    R: FloatVectorProperty(name="R", size=9, precision=9,
                           description="Rotation object -> camera frame, row by row")
    center: FloatVectorProperty(name="Centre", size=3, precision=4, subtype='XYZ',
                                description="Projection centre (relative to the offset)")
    center_std: FloatVectorProperty(name="Centre std", size=3, precision=5)
    angles_deg: FloatVectorProperty(name="Angles (deg)", size=3, precision=4,
                                    description="omega, phi, kappa in degrees")
    angle_std_deg: FloatVectorProperty(name="Angle std (deg)", size=3, precision=5)
    object: PointerProperty(name="Camera object", type=bpy.types.Object,
                            description="The Blender camera built for this photo")

    def find_mark(self, point):
        for i, m in enumerate(self.marks):
            if m.point == point:
                return i
        return -1


# -- points --------------------------------------------------------------------------
class CRP_Point(PropertyGroup):
    """An object point: tie, control or check.  Id: ``name``."""
    kind: EnumProperty(name="Kind", items=(
        ('TIE', "Tie", "A point measured on photos only"),
        ('CONTROL', "Control", "Known coordinates used in the solve"),
        ('CHECK', "Check", "Known coordinates never used, compared with the solved point")), default='TIE')
    control: FloatVectorProperty(name="Coordinates", size=3, precision=4, subtype='XYZ',
                                 description="Known X, Y, Z (relative to the offset)")
    control_use: EnumProperty(name="Use", items=(
        ('FULL', "XYZ", "All three coordinates are known"),
        ('XY', "Planimetric", "Only X and Y are known"),
        ('Z', "Height", "Only Z is known")), default='FULL')
    control_sigma: FloatVectorProperty(name="Sigma", size=3, precision=4, min=0.0,
                                       description="Standard deviations of X, Y, Z; 0 = held fixed")
    # from the last solve
    solved: BoolProperty(name="Solved", default=False)
    xyz: FloatVectorProperty(name="Solved", size=3, precision=4, subtype='XYZ',
                             description="Solved X, Y, Z (relative to the offset)")
    std: FloatVectorProperty(name="Std", size=3, precision=5)
    cov: FloatVectorProperty(name="Covariance", size=6, precision=9,
                             description="Covariance xx yy zz xy xz yz (when the solve gives it)")
    has_cov: BoolProperty(default=False)
    rays: IntProperty(name="Rays", description="Photos that measured it in the solve")
    check_diff: FloatVectorProperty(name="Check difference", size=3, precision=5,
                                    description="Solved minus known, for check points")
    reason: StringProperty(name="Why not solved")
    object: PointerProperty(name="Empty", type=bpy.types.Object)

    def used_axes(self):
        return {'FULL': (True, True, True), 'XY': (True, True, False), 'Z': (False, False, True)}[self.control_use]


class CRP_ScaleBar(PropertyGroup):
    a: StringProperty(name="Point A")
    b: StringProperty(name="Point B")
    distance: FloatProperty(name="Distance", min=0.0, precision=5, default=1.0)
    sigma: FloatProperty(name="Sigma", description="Standard deviation of the distance; 0 = fixed", min=0.0,
                         precision=5)


class CRP_Frame(PropertyGroup):
    """A frame without control: origin, a point on +X, a point in the XY plane (or on +Z)."""
    use: BoolProperty(name="Use a frame from points", default=False,
                      description="Without control: set the frame from an origin, an axis and a plane point")
    origin: StringProperty(name="Origin")
    x_axis: StringProperty(name="X axis point")
    plane: StringProperty(name="Plane point")
    plane_is_z: BoolProperty(name="Vertical", default=False,
                             description="The third point lies on +Z (a vertical line) instead of in the XY plane")
    distance_a: StringProperty(name="Distance from")
    distance_b: StringProperty(name="Distance to")
    distance: FloatProperty(name="Distance", min=0.0, precision=5, default=0.0,
                            description="Their distance in object units (0 = no scale)")


class CRP_Settings(PropertyGroup):
    no_control: BoolProperty(name="Ignore control", default=False,
                             description="Solve a free network (or in the frame from points)")
    drop_flagged: BoolProperty(name="Drop flagged marks", default=False,
                               description="After the adjustment, drop the flagged marks and solve again")
    approx_only: BoolProperty(name="Approximation only", default=False)
    default_sigma_px: FloatProperty(name="Mark sigma (px)", default=0.5, min=1e-4, precision=3)
    residual_scale: FloatProperty(name="Residual exaggeration", default=50.0, min=0.0, soft_max=1000.0)
    point_size: FloatProperty(name="Mark size (px)", default=8.0, min=1.0, soft_max=50.0)
    show_names: BoolProperty(name="Names", default=True)
    show_predictions: BoolProperty(name="Predictions", default=True)
    show_epipolar: BoolProperty(name="Epipolar lines", default=True)
    show_residuals: BoolProperty(name="Residuals", default=True)
    empty_size: FloatProperty(name="Point size", description="Size of the point empties (0 = automatic)",
                              default=0.0, min=0.0, precision=4)
    show_ellipsoids: BoolProperty(name="Precision ellipsoids", default=False)
    ellipsoid_scale: FloatProperty(name="Ellipsoid scale", description="Ellipsoid radii = std times this",
                                   default=100.0, min=0.0)
    undistort_backgrounds: BoolProperty(name="Undistorted backgrounds", default=True,
                                        description="Camera backgrounds show the photo undistorted by the"
                                        " solved distortion")


class CRP_Flag(PropertyGroup):
    """A flagged mark of the last solve (for a UI list)."""
    photo: StringProperty(name="Photo")
    point: StringProperty(name="Point")
    residual: FloatVectorProperty(name="Residual (px)", size=2, precision=3)
    size: FloatProperty(name="|v| (px)", precision=3)
    w: FloatProperty(name="Test value", precision=3)


class CRP_Result(PropertyGroup):
    """Summary of the last solve."""
    valid: BoolProperty(name="Has a result", default=False)
    stage: StringProperty(name="Stage")
    converged: BoolProperty(name="Converged")
    message: StringProperty(name="Message")
    sigma0: FloatProperty(name="Sigma0", precision=4)
    rms_px: FloatProperty(name="RMS (px)", precision=4)
    redundancy: IntProperty(name="Redundancy")
    iterations: IntProperty(name="Iterations")
    datum: StringProperty(name="Datum")
    n_oriented: IntProperty(name="Oriented photos")
    n_points: IntProperty(name="Solved points")
    time_s: FloatProperty(name="Time (s)", precision=2)
    warnings: CollectionProperty(type=CRP_Text)
    flagged: CollectionProperty(type=CRP_Flag)
    active_flag_index: IntProperty(default=-1)
    json: StringProperty(name="Result JSON", description="The full result of the last solve (contract JSON)")


class CRP_Scene(PropertyGroup):
    version: IntProperty(default=1)
    cameras: CollectionProperty(type=CRP_Camera)
    photos: CollectionProperty(type=CRP_Photo)
    points: CollectionProperty(type=CRP_Point)
    scalebars: CollectionProperty(type=CRP_ScaleBar)
    frame: PointerProperty(type=CRP_Frame)
    settings: PointerProperty(type=CRP_Settings)
    result: PointerProperty(type=CRP_Result)
    offset: IntVectorProperty(name="Offset", size=3,
                              description="Whole-number shift of the object frame: object coordinates in the"
                              " add-on and the scene are relative to it")
    active_camera_index: IntProperty(default=-1)
    active_photo_index: IntProperty(default=-1)
    active_point_index: IntProperty(default=-1)
    active_scalebar_index: IntProperty(default=-1)
    project_dir: StringProperty(name="Project folder", subtype='DIR_PATH',
                                description="Folder of the last imported/exported project tables")

    # -- small lookups shared by operators and UI -------------------------------
    @property
    def active_photo(self):
        i = self.active_photo_index
        return self.photos[i] if 0 <= i < len(self.photos) else None

    @property
    def active_point(self):
        i = self.active_point_index
        return self.points[i] if 0 <= i < len(self.points) else None

    def next_point_name(self):
        """The next free numeric point name."""
        used = {p.name for p in self.points}
        for ph in self.photos:
            used.update(m.point for m in ph.marks)
        k = 1
        nums = [int(n) for n in used if n.isdigit()]
        if nums:
            k = max(nums) + 1
        while str(k) in used:
            k += 1
        return str(k)


# -- the solution held in crp, for all-or-nothing updates ------------------------------------------
#: what a solve and a scene build change, per collection of crp
SOLUTION = {
    "cameras": ("solved", "solved_params", "solved_std"),
    "photos": ("method", "oriented", "reason", "rms_px", "R", "center", "center_std", "angles_deg",
               "angle_std_deg", "object", "image"),
    "points": ("reason", "solved", "xyz", "std", "cov", "has_cov", "rays", "check_diff", "object"),
}
MARK_SOLUTION = ("residual", "has_residual", "flagged")
RESULT_FIELDS = ("valid", "stage", "converged", "message", "sigma0", "rms_px", "redundancy", "iterations", "datum",
                 "n_oriented", "n_points", "time_s", "active_flag_index", "json")
FLAG_FIELDS = ("photo", "point", "residual", "size", "w")
_ABSENT = object()


def _raw(item, name):
    """A property's stored value exactly (64-bit floats, ID pointers), or _ABSENT if never set."""
    if item.bl_rna.properties[name].type == 'FLOAT':
        v = item.get(name, _ABSENT)
        return v.to_list() if hasattr(v, "to_list") else v
    return getattr(item, name)


def _put(item, name, value):
    if item.bl_rna.properties[name].type != 'FLOAT':
        setattr(item, name, value)
    elif value is _ABSENT:
        item.pop(name, None)
    else:
        item[name] = value


def snapshot_solution(crp) -> dict:
    """Everything a solve and a scene build change in ``crp`` (see :data:`SOLUTION`), exactly."""
    snap = {key: [[_raw(it, n) for n in names] for it in getattr(crp, key)] for key, names in SOLUTION.items()}
    snap["marks"] = [[[_raw(m, n) for n in MARK_SOLUTION] for m in ph.marks] for ph in crp.photos]
    r = crp.result
    snap["result"] = [_raw(r, n) for n in RESULT_FIELDS]
    snap["warnings"] = [w.name for w in r.warnings]
    snap["flagged"] = [[_raw(f, n) for n in FLAG_FIELDS] for f in r.flagged]
    return snap


def restore_solution(crp, snap) -> None:
    """Put ``crp`` back as :func:`snapshot_solution` found it (points added since are removed)."""
    while len(crp.points) > len(snap["points"]):
        crp.points.remove(len(crp.points) - 1)
    for key, names in SOLUTION.items():
        for it, values in zip(getattr(crp, key), snap[key]):
            for n, v in zip(names, values):
                _put(it, n, v)
    for ph, marks in zip(crp.photos, snap["marks"]):
        for m, values in zip(ph.marks, marks):
            for n, v in zip(MARK_SOLUTION, values):
                _put(m, n, v)
    r = crp.result
    r.warnings.clear()
    for w in snap["warnings"]:
        r.warnings.add().name = w
    r.flagged.clear()
    for values in snap["flagged"]:
        f = r.flagged.add()
        for n, v in zip(FLAG_FIELDS, values):
            _put(f, n, v)
    for n, v in zip(RESULT_FIELDS, snap["result"]):
        _put(r, n, v)


#: the float properties kept in double precision, per class (see the module docstring)
DOUBLES = {
    "CRP_Camera": ("pixel_mm", *PARAM_NAMES, *("prior_" + n for n in PARAM_NAMES), "solved_params", "solved_std"),
    "CRP_Mark": ("x_px", "y_px", "sigma_px", "residual"),
    "CRP_Photo": ("R", "center", "center_std", "angles_deg", "angle_std_deg", "rms_px"),
    "CRP_Point": ("control", "control_sigma", "xyz", "std", "cov", "check_diff"),
    "CRP_ScaleBar": ("distance", "sigma"),
    "CRP_Frame": ("distance",),
    "CRP_Flag": ("residual", "size", "w"),
    "CRP_Result": ("sigma0", "rms_px"),
}

classes = (CRP_Text, CRP_Camera, CRP_Mark, CRP_Photo, CRP_Point, CRP_ScaleBar, CRP_Frame, CRP_Settings,
           CRP_Flag, CRP_Result, CRP_Scene)


def register():
    for c in classes:
        bpy.utils.register_class(c)
    bpy.types.Scene.crp = PointerProperty(type=CRP_Scene)


def unregister():
    del bpy.types.Scene.crp
    for c in reversed(classes):
        bpy.utils.unregister_class(c)


# -- the guided, live GUI (issue 14): its own block, added to the classes above --------------------
# Kept apart so that merges with the blocks above stay easy: new properties are
# added to the existing PropertyGroups' annotations before they are registered.
class CRP_Live(PropertyGroup):
    """Live solving and what the GUI remembers between redraws (``scene.crp.live``)."""
    enabled: BoolProperty(name="Live solve", default=True,
                          description="Solve again in the background after every mark, move or delete, from the"
                          " last solution (fast: no precision and no blunder check until you press Solve)")
    state: StringProperty(name="Live state", description="What the live solve did last")
    last_ms: FloatProperty(name="Last live solve (ms)", precision=1,
                           description="How long the last live re-solve took, in milliseconds")
    start: StringProperty(name="Start", description="warm (from the last solution) or cold (from nothing)")
    framed: BoolProperty(name="Framed", default=False,
                         description="The 3D View has been framed on a result once (it is not framed again)")
    hidden_objects: CollectionProperty(type=CRP_Text, name="Hidden objects",
                                       description="Objects the add-on hid because they hid the points or"
                                       " the cameras (shown again by Show Hidden Objects)")
    last_photo: StringProperty(name="Last photo", description="The photo marked last")
    previous_photo: StringProperty(name="Previous photo", description="The photo marked before the last one"
                                   " (Follow naming takes its next point)")
    auto_point: StringProperty(name="Tool's point", description="The active point as the tool set it (a"
                               " different active point was picked by the user)")


CRP_Mark.__annotations__.update({
    "excluded": BoolProperty(name="Left out", default=False,
                             description="The last solve flagged this mark as a blunder and left it out of the"
                             " solution (put it back with Use Again)"),
    "keep": BoolProperty(name="Put back", default=False,
                         description="You put this mark back: the solve keeps it even when it is flagged"),
    "w": FloatProperty(name="w", precision=1, default=0.0,
                       description="Normalised residual of the last solve: the residual divided by its standard"
                       " deviation (above 4 flags a blunder)"),
})

CRP_Flag.__annotations__.update({
    "excluded": BoolProperty(name="Left out", default=True,
                             description="Left out of the solution (a click on Use Again puts it back)"),
    "reason": StringProperty(name="Why", description="Why the mark was flagged, with its normalised residual w"),
})

CRP_Camera.__annotations__.update({
    "sensor": StringProperty(name="Sensor", description="The camera body or sensor size the pixel size comes"
                             " from (pick one from the list)"),
    "auto_estimate": BoolProperty(name="Automatic", default=False,
                                  description="Let the add-on choose what to estimate from the network: c x0 y0"
                                  " k1 k2 once three photos of this camera have 5 marks or more of points seen"
                                  " on three photos, nothing before (new cameras from photos start so)"),
    "exif_focal_mm": FloatProperty(name="EXIF focal length (mm)", default=0.0, precision=2,
                                   description="The focal length the photos' EXIF gives (0 = none)"),
})

CRP_Result.__annotations__.update({
    "wait_s": FloatProperty(name="You waited (s)", precision=2,
                            description="Seconds from pressing Solve until the result was on the screen"),
    "build_s": FloatProperty(name="Scene (s)", precision=2, description="Seconds to build the scene"),
    "backgrounds_s": FloatProperty(name="Backgrounds (s)", precision=2,
                                   description="Seconds spent undistorting the camera backgrounds, in the"
                                   " background (you could work meanwhile)"),
    "live": BoolProperty(name="Live", default=False,
                         description="The result comes from a live re-solve (no precision, no blunder check)"),
    "hint": StringProperty(name="Hint", description="A hint from the residuals (e.g. uncorrected distortion)"),
})

CRP_Settings.__annotations__.update({
    "exclude_flagged": BoolProperty(name="Leave flagged marks out", default=True,
                                    description="The solution leaves out the marks the blunder detection flags"
                                    " (each can be put back); off: keep them in, only flagged"),
    "residual_auto": BoolProperty(name="Automatic exaggeration", default=True,
                                  description="Draw the residual vectors so that the largest is about 60 screen"
                                  " pixels long, whatever their size and the zoom (sub-0.1 px residuals show)"),
    "hide_occluded": BoolProperty(name="Hide occluded predictions", default=True,
                                  description="Do not predict points hidden behind a surface: your meshes, or"
                                  " the solved points nearer to the camera around them"),
    "epipolar_all": BoolProperty(name="All epipolar lines", default=False,
                                 description="Draw the epipolar line of every point marked on one other photo;"
                                 " off: only of the active point and of the point the next click takes"),
    "show_magnifier": BoolProperty(name="Magnifier", default=True,
                                   description="A zoomed view of the photo under the cursor while marking"),
    "magnifier_zoom": FloatProperty(name="Magnifier zoom", default=6.0, min=2.0, soft_max=20.0,
                                    description="Screen pixels per photo pixel in the magnifier"),
})

CRP_Scene.__annotations__["live"] = PointerProperty(type=CRP_Live)

classes = classes[:-1] + (CRP_Live,) + classes[-1:]
