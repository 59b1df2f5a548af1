# SPDX-License-Identifier: GPL-3.0-or-later
"""Close-Range Photogrammetry: a Blender extension.

The extension's root package: Blender imports it and calls register().
The solver (``solver/``) is a plain numpy/scipy library beside the add-on.
"""
if __package__:  # imported as a package (Blender); not when a tool such as
    # pytest imports this file as a plain module from a folder whose name is
    # not a Python identifier (e.g. a checkout in "ci-check")
    from .addon import register, unregister  # noqa: F401
