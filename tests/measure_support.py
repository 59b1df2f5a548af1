"""Shared by the measurement tests (solver and add-on): the sample's marks as the
true cameras see the true points, for noise redraws."""
from __future__ import annotations

import numpy as np

from solver.project import PARAM_KEYS
from solver.sensor import camera as cm


def true_marks(project, truth):
    """(ideal marks (n_marks, 2) px: the true points through the true cameras, true xyz (n_points, 3))."""
    cam = project.cameras[0]
    tp = np.array([truth["camera"][k] for k in PARAM_KEYS])
    txyz = np.array([truth["points"][p]["xyz"] for p in project.point_ids])
    m = project.marks
    ideal = np.zeros_like(m.xy_px)
    for i, ph in enumerate(project.photos):
        k = m.photo == i
        t = truth["photos"][ph.id]
        ideal[k] = cm.project_to_pixel(cam, np.array(t["R"]), np.array(t["center"]), txyz[m.point[k]], params=tp)
    return ideal, txyz
