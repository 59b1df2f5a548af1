# SPDX-License-Identifier: GPL-3.0-or-later
"""Float properties in double precision (no bpy here: the bridge uses it too).

Blender float properties hold 32 bits.  The add-on keeps the values that must
not lose precision (properties.DOUBLES) as 64-bit IDProperties under the
property's own name; Blender's RNA accepts a double IDProperty for a float
property, so the UI still shows and edits it (at float precision).  These four
functions read and write all 64 bits; ``item.name`` is the float32 view.
"""
from __future__ import annotations


def double(item, name: str) -> float:
    """The 64-bit value of float property ``name`` of ``item``."""
    v = item.get(name)
    return float(getattr(item, name) if v is None else v)


def doubles(item, name: str) -> list:
    """The 64-bit values of float vector property ``name`` of ``item``."""
    v = item.get(name)
    return [float(x) for x in (getattr(item, name) if v is None else v)]


def set_double(item, name: str, value) -> None:
    item[name] = float(value)


def set_doubles(item, name: str, values) -> None:
    values = [float(x) for x in values]
    size = len(getattr(item, name))
    if len(values) != size:
        raise ValueError(f"{name} takes {size} values, not {len(values)}")
    item[name] = values
