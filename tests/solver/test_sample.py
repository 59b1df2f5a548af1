# SPDX-License-Identifier: GPL-3.0-or-later
"""The bundled sample (sample/, made by scripts/make_sample.py) is what it claims:
real measurements in Blender-rendered photos, close to the true projections."""
from __future__ import annotations

import struct

import numpy as np
import pytest

from solver.sensor import camera as cm
from solver.project import PARAM_KEYS


def _true_params(truth):
    return np.array([truth["camera"][k] for k in PARAM_KEYS], float)


def _true_projections(project, truth):
    """The true image position of every mark of the project."""
    params = _true_params(truth)
    cam = project.cameras[0]
    m = project.marks
    out = np.empty((len(m), 2))
    for i, photo in enumerate(project.photos):
        sel = m.photo == i
        t = truth["photos"][photo.id]
        xyz = np.array([truth["points"][project.point_ids[j]]["xyz"] for j in m.point[sel]])
        out[sel] = cm.project_to_pixel(cam, np.array(t["R"]), np.array(t["center"]), xyz, params)
    return out


def _jpeg_size(path):
    """(width, height) from a JPEG's start-of-frame marker."""
    data = path.read_bytes()
    assert data[:2] == b"\xff\xd8", f"{path.name} is not a JPEG file"
    i = 2
    while i < len(data):
        marker, length = data[i + 1], struct.unpack(">H", data[i + 2:i + 4])[0]
        if 0xC0 <= marker <= 0xC3:
            h, w = struct.unpack(">HH", data[i + 5:i + 9])
            return w, h
        i += 2 + length
    raise AssertionError(f"{path.name}: no start-of-frame marker")


def test_sample_is_a_complete_project(sample_project, sample_dir):
    P = sample_project
    assert len(P.cameras) == 1 and P.cameras[0].estimate  # self-calibrating
    assert 8 <= P.n_photos <= 12
    assert 30 <= P.n_points <= 60
    rays = np.bincount(P.marks.point, minlength=P.n_points)
    assert rays.min() >= 3, [P.point_ids[j] for j in np.flatnonzero(rays < 3)]
    per_photo = np.bincount(P.marks.photo, minlength=P.n_photos)
    assert per_photo.min() >= 10  # enough for a resection with room to spare
    assert 4 <= len(P.control) <= 5 and np.all(P.control.sigma == 0)  # fixed control
    assert len(P.scalebars) >= 1 and len(P.checkpoints) >= 2
    total = 0
    for photo in P.photos:
        path = sample_dir / photo.path
        assert _jpeg_size(path) == (P.cameras[0].width_px, P.cameras[0].height_px)
        total += path.stat().st_size
    total += sum(f.stat().st_size for f in sample_dir.glob("*.*"))
    assert total < 4e6, f"the sample is {total / 1e6:.1f} MB; keep it under 4 MB"


def test_marks_match_the_true_projections(sample_project, sample_truth):
    """Blob centroids in the rendered, distorted JPEGs lie within a fraction of a
    pixel of the true projections through the true camera model."""
    d = sample_project.marks.xy_px - _true_projections(sample_project, sample_truth)
    rms = float(np.sqrt(np.mean(d ** 2)))
    assert rms < 0.12, f"rms {rms:.3f} px"
    assert np.abs(d).max() < 0.6, f"max {np.abs(d).max():.3f} px"
    assert np.all(np.abs(d.mean(axis=0)) < 0.08)  # no half-pixel or sign slip
    # real measurements, not the truth copied: they carry image noise
    assert rms > 0.01
    # and they match what make_sample.py said when it made them
    assert rms == pytest.approx(sample_truth["marks_vs_truth_px"]["rms"], abs=1e-3)


def test_marks_see_the_distortion(sample_project, sample_truth):
    """Ignoring the true lens distortion moves the far-off-centre marks by
    pixels: the sample gives self-calibration something to find."""
    P = sample_project
    params = _true_params(sample_truth)
    pinhole = params.copy()
    pinhole[3:] = 0.0
    truth_nodist = dict(sample_truth, camera=dict(sample_truth["camera"],
                                                  **{k: 0.0 for k in PARAM_KEYS[3:]}))
    d = P.marks.xy_px - _true_projections(P, truth_nodist)
    r = np.linalg.norm(cm.pixel_to_image(P.marks.xy_px, P.cameras[0]) - params[1:3], axis=1)
    assert np.abs(d[r > 12]).max() > 3.0
    assert P.cameras[0].params[0] != pytest.approx(params[0], abs=0.1)  # first guess is only nominal


def test_control_scalebar_and_checkpoints_are_the_truth(sample_project, sample_truth):
    P = sample_project
    pts = sample_truth["points"]
    for k, j in enumerate(P.control.point):
        np.testing.assert_allclose(P.control.xyz[k], pts[P.point_ids[j]]["xyz"], atol=1e-9)
    for k, j in enumerate(P.checkpoints.point):
        np.testing.assert_allclose(P.checkpoints.xyz[k], pts[P.point_ids[j]]["xyz"], atol=1e-9)
    s = P.scalebars
    for k in range(len(s)):
        a, b = (np.array(pts[P.point_ids[i]]["xyz"]) for i in (s.a[k], s.b[k]))
        assert s.distance[k] == pytest.approx(np.linalg.norm(a - b), abs=1e-6)
    ids_ctrl = {P.point_ids[j] for j in P.control.point}
    assert not ids_ctrl & {P.point_ids[j] for j in P.checkpoints.point}  # check points are independent
