# SPDX-License-Identifier: GPL-3.0-or-later
"""Close-Range Photogrammetry: a Blender extension.

The extension's root package: Blender imports it and calls register().
The solver (``solver/``) is a plain numpy/scipy library beside the add-on.
"""
from .addon import register, unregister  # noqa: F401
