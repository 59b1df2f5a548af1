"""The add-on's camera properties are PARAM_NAMES (value, estimate flag and prior
of each, solved vectors of its length), in the camera library too, and a camera
goes to the solver and back in that order."""
from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy", reason="needs the bpy module (pip install bpy) or Blender")

from solver.project import PARAM_NAMES  # noqa: E402

pytestmark = pytest.mark.usefixtures("registered_addon")  # tests/conftest.py


def test_camera_properties_are_the_parameters(scene):
    from addon import bridge, properties
    assert properties.PARAM_NAMES is bridge.PARAM_NAMES and tuple(bridge.PARAM_NAMES) == PARAM_NAMES
    cam = scene.crp.cameras.add()
    rna = cam.bl_rna.properties
    for n in PARAM_NAMES:
        for prefix in ("", "est_", "prior_"):
            assert prefix + n in rna, prefix + n
    assert rna["solved_params"].array_length == rna["solved_std"].array_length == len(PARAM_NAMES)
    cam.name, cam.width_px, cam.height_px, cam.pixel_mm = "a", 100, 80, 0.01
    for i, n in enumerate(PARAM_NAMES):
        setattr(cam, n, float(i + 1))
    cam.est_k2 = cam.est_b1 = True
    model = bridge.camera_model(cam, solved=False)
    assert np.array_equal(model.params, np.arange(1.0, 11.0, dtype=np.float32))
    assert model.estimate == ("k2", "b1")
