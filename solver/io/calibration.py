"""A camera calibration file: one camera's interior orientation as JSON, for
a camera library and for loading a calibrated camera into another project.

::

    {"format": "cr_photogrammetry camera calibration", "version": 1,
     "units": {"length": "mm", "image": "px"},
     "model": "correction form of the Brown model with affinity ...",
     "camera": {"name": "...", "width_px": 2272, "height_px": 1704, "pixel_mm": 0.0031911,
                "params": {"c_mm": .., "x0_mm": .., "y0_mm": .., "k1": .., ..., "b2": ..},
                "std": {"c_mm": .., ...},                 # optional, a-posteriori
                "correlation": {"parameters": [..], "matrix": [[..]]}},   # optional
     "source": {"sigma0": .., "rms_px": .., "photos": 21, "points": 100, "date": "...", "note": "..."}}

The parameters are those of the project-tables camera model (image frame in
mm from the image centre, x right, y up; see solver.camera).  A reader
rejects a newer major version, another format or missing fields, naming the
file and the JSON line and column.
"""
from __future__ import annotations

import datetime as _dt
import json
import math
import os

import numpy as np

from ..project import PARAM_KEYS, PARAM_NAMES, Camera, ProjectError
from .outputs import Staging, staged
from .text import read_text

FORMAT = "cr_photogrammetry camera calibration"
VERSION = 1
MODEL = ("correction form of the Brown model with affinity and shear: ideal = measured + radial(k1 k2 k3) + "
         "decentring(p1 p2) + affinity(b1 b2), image frame in mm from the image centre, x right, y up "
         "(project-tables.md)")


def _num(v):
    v = float(v)
    return v if math.isfinite(v) else None


def calibration_dict(camera: Camera, params=None, std=None, correlation=None, *, name: str = "", note: str = "",
                     source: dict | None = None) -> dict:
    p = camera.params if params is None else np.asarray(params, float)
    cam = {"name": name or camera.id, "width_px": int(camera.width_px), "height_px": int(camera.height_px),
           "pixel_mm": float(camera.pixel_mm), "params": {k: float(v) for k, v in zip(PARAM_KEYS, p)}}
    if std is not None:
        cam["std"] = {k: float(v) for k, v in zip(PARAM_KEYS, std) if np.isfinite(v)}
    if correlation is not None:
        names, mat = correlation
        cam["correlation"] = {"parameters": list(names), "matrix": [[_num(v) for v in row] for row in np.asarray(mat)]}
    src = {"date": _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat(), **(source or {})}
    if note:
        src["note"] = note
    return {"format": FORMAT, "version": VERSION, "units": {"length": "mm", "image": "px"}, "model": MODEL,
            "camera": cam, "source": src}


def calibration_from_result(result, camera_index: int = 0, *, name: str = "", note: str = "") -> dict:
    """The calibration of one camera of a solve, with its precisions and correlations."""
    cam = result.project.cameras[camera_index]
    std = result.camera_std[camera_index] if result.camera_std is not None else None
    corr = result.camera_corr.get(camera_index)
    n_ph = int(sum(1 for i, ph in enumerate(result.project.photos) if ph.camera == camera_index and result.photo_ok[i]))
    src = {"sigma0": _num(result.sigma0), "rms_px": _num(result.rms_px), "photos": n_ph,
           "points": int(np.sum(result.point_ok)), "estimated": list(cam.estimate), "stage": result.stage,
           "datum": result.datum}
    return calibration_dict(cam, result.camera_params[camera_index], std, corr, name=name, note=note, source=src)


def write_calibration(path, data: dict, staging: Staging | None = None) -> None:
    """Write a calibration file (strict JSON; atomically, or into ``staging``)."""
    with staged(staging) as st:
        st.write_text(path, json.dumps(data, indent=1, allow_nan=False) + "\n")


def read_calibration(path) -> dict:
    """The checked calibration dict of a file (see the module)."""
    path = os.fspath(path)
    name = os.path.basename(path)
    text = read_text(path)
    if not text.strip():
        raise ProjectError(f"{name}: the file is empty")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise ProjectError(f"{name}, line {e.lineno}, column {e.colno}: not valid JSON ({e.msg})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ProjectError(f"{name}: not a camera calibration file (\"format\" is not {FORMAT!r})")
    v = data.get("version")
    if not isinstance(v, (int, float)) or int(v) > VERSION:
        raise ProjectError(f"{name}: calibration file version {v!r}; this version reads up to {VERSION}")
    units = data.get("units", {})
    if units.get("length", "mm") != "mm" or units.get("image", "px") != "px":
        raise ProjectError(f"{name}: units {units}; expected length mm and image px")
    cam = data.get("camera")
    if not isinstance(cam, dict):
        raise ProjectError(f"{name}: missing \"camera\"")
    for key, kind in (("width_px", int), ("height_px", int), ("pixel_mm", float)):
        val = cam.get(key)
        if not isinstance(val, (int, float)) or isinstance(val, bool) or not val > 0:
            raise ProjectError(f"{name}: camera.{key} must be a positive number, not {val!r}")
    params = cam.get("params")
    if not isinstance(params, dict) or "c_mm" not in params:
        raise ProjectError(f"{name}: camera.params must give at least c_mm")
    for k, val in params.items():
        if k not in PARAM_KEYS:
            raise ProjectError(f"{name}: unknown parameter camera.params.{k} (known: {', '.join(PARAM_KEYS)})")
        if not isinstance(val, (int, float)) or not math.isfinite(val):
            raise ProjectError(f"{name}: camera.params.{k} must be a number, not {val!r}")
    if not params["c_mm"] > 0:
        raise ProjectError(f"{name}: camera.params.c_mm must be positive")
    return data


def camera_from_calibration(data: dict, id: str | None = None, *, estimate=(), std_as_prior: bool = False) -> Camera:
    """A calibrated Camera (nothing estimated unless ``estimate``); with
    ``std_as_prior`` the file's standard deviations become a-priori sigmas."""
    cam = data["camera"]
    p = np.array([float(cam["params"].get(k, 0.0)) for k in PARAM_KEYS])
    prior = None
    if std_as_prior and cam.get("std"):
        prior = np.array([float(cam["std"].get(k, np.nan)) for k in PARAM_KEYS])
    bad = [e for e in estimate if e not in PARAM_NAMES]
    if bad:
        raise ProjectError(f"unknown parameter(s) {' '.join(bad)}")
    return Camera(id or str(cam.get("name") or "1"), int(cam["width_px"]), int(cam["height_px"]),
                  float(cam["pixel_mm"]), p, tuple(estimate), prior)


def load_camera(path, id: str | None = None, **kw) -> Camera:
    """read_calibration + camera_from_calibration."""
    return camera_from_calibration(read_calibration(path), id, **kw)
