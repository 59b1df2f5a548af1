# SPDX-License-Identifier: GPL-3.0-or-later
"""Add-on preferences: a small library of calibrated cameras, kept across files.

``bl_idname`` is the extension's root package (``addon`` is a subpackage of
it); from a source checkout, where ``addon`` is top level, it is ``addon``
and the preferences exist only as a registered class (``prefs()`` is None).
"""
import bpy
from bpy.props import CollectionProperty, FloatProperty, IntProperty, StringProperty
from bpy.types import AddonPreferences, PropertyGroup

from .precision import double, set_double
from .properties import PARAM_NAMES

ROOT_PACKAGE = __package__.rpartition(".")[0] or __package__


class CRP_LibraryCamera(PropertyGroup):
    """A named, calibrated camera (name = the entry's name)."""
    __annotations__ = {
        "width_px": IntProperty(name="Width", default=4000, min=1),
        "height_px": IntProperty(name="Height", default=3000, min=1),
        "pixel_mm": FloatProperty(name="Pixel size (mm)", default=0.005, min=1e-6, precision=6),
        **{n: FloatProperty(name=n, default=0.0, precision=6 if n in ("c", "x0", "y0") else 9)
           for n in PARAM_NAMES},
        "note": StringProperty(name="Note", description="Where the calibration came from"),
    }

    def params(self):
        """The calibration (doubles) in PARAM_NAMES order."""
        return [double(self, n) for n in PARAM_NAMES]

    def copy_to(self, cam):
        """Copy this calibration into a scene camera (crp.cameras item), all fixed."""
        cam.width_px, cam.height_px = self.width_px, self.height_px
        set_double(cam, "pixel_mm", double(self, "pixel_mm"))
        cam.set_values(self.params())
        for n in PARAM_NAMES:
            setattr(cam, "est_" + n, False)

    def copy_from(self, cam, use_solved=True):
        """Take a scene camera's calibration (its solved values if any)."""
        self.width_px, self.height_px = cam.width_px, cam.height_px
        set_double(self, "pixel_mm", cam.pixel_size())
        vals = cam.best_params() if use_solved else cam.values()
        for n, v in zip(PARAM_NAMES, vals):
            set_double(self, n, v)


class CRP_Preferences(AddonPreferences):
    bl_idname = ROOT_PACKAGE

    cameras: CollectionProperty(type=CRP_LibraryCamera)
    active_camera_index: IntProperty(default=-1)

    def draw(self, context):
        layout = self.layout
        layout.label(text="Camera library (calibrated cameras)")
        if not self.cameras:
            layout.label(text="Empty: save a solved camera from the Photogrammetry panel", icon='INFO')
        for cam in self.cameras:
            row = layout.row()
            row.label(text=cam.name)
            row.label(text=f"{cam.width_px} x {cam.height_px} px, {cam.pixel_mm:g} mm, c = {cam.c:.4f} mm")


def prefs(context=None):
    """The preferences of the installed extension, or None (source checkout)."""
    context = context or bpy.context
    addon = context.preferences.addons.get(ROOT_PACKAGE)
    return addon.preferences if addon is not None else None


classes = (CRP_LibraryCamera, CRP_Preferences)


register, unregister = bpy.utils.register_classes_factory(classes)
