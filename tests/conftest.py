# SPDX-License-Identifier: GPL-3.0-or-later
"""Fixtures shared by the whole test suite.

Sections are owned by different parts of the project; add yours in its own
section at the end and leave the others alone.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
TESTS = Path(__file__).resolve().parent
# the shared helpers (addon_support, camcal_pm) live beside this file
if str(TESTS) not in sys.path:
    sys.path.insert(0, str(TESTS))

#: the test folders and the marker each one's tests carry (``pytest -m solver`` etc.)
GROUPS = {"solver": "pure solver: numpy and scipy only, seconds",
          "addon": "the add-on in the bpy module (headless Blender)",
          "packaging": "the extension zip, its install into Blender, the repository layout"}


def pytest_configure(config):
    for name, what in GROUPS.items():
        config.addinivalue_line("markers", f"{name}: {what}")


def pytest_collection_modifyitems(config, items):
    for item in items:
        group = Path(str(item.fspath)).resolve().relative_to(TESTS).parts[0]
        if group in GROUPS:
            item.add_marker(group)


# -- foundation: the repository, the shared material, the bundled sample ----------
@pytest.fixture(scope="session")
def repo() -> Path:
    """The repository root (the extension's source folder)."""
    return REPO


@pytest.fixture(scope="session")
def shared() -> Path:
    """The shared read-only material beside the repository (``../shared``):
    papers, the project-tables contract and real data sets.  Tests that need it
    are skipped, with a message saying so, when it is not there."""
    path = (REPO / ".." / "shared").resolve()
    if not path.is_dir():
        pytest.skip(f"shared material not found at {path} (clone the repository beside it, as /work/<name>)")
    return path


@pytest.fixture(scope="session")
def sample_dir() -> Path:
    """The bundled sample project (made by scripts/make_sample.py)."""
    return REPO / "sample"


@pytest.fixture()
def sample_project(sample_dir):
    """The sample as a fresh ``solver.Project`` (safe to modify)."""
    from solver.io.tables import read_project

    return read_project(sample_dir)


@pytest.fixture(scope="session")
def sample_truth(sample_dir) -> dict:
    """The true cameras and points of the sample (``sample/truth.json``)."""
    return json.loads((sample_dir / "truth.json").read_text(encoding="utf-8"))


@pytest.fixture(scope="session")
def extension_zip(tmp_path_factory) -> Path:
    """The built Linux extension zip, as a user downloads it.

    Built once per test session by scripts/build_extension.py (which downloads
    the bundled scipy wheels into wheels/ the first time) into a temporary
    folder, so that concurrent runs never share an output; or the zip named by
    the environment variable CRP_EXTENSION_ZIP (a CI that built it already)."""
    given = os.environ.get("CRP_EXTENSION_ZIP")
    if given:
        return Path(given).resolve()
    out = tmp_path_factory.mktemp("dist")
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "build_extension.py"), "--output-dir", str(out)],
                          capture_output=True, text=True, timeout=900)
    if proc.returncode != 0:
        pytest.fail("scripts/build_extension.py failed:\n" + proc.stdout[-3000:] + proc.stderr[-3000:])
    (zip_path,) = out.glob("cr_photogrammetry-*-linux_x64.zip")
    return zip_path


# -- the add-on in the bpy module ---------------------------------------------------
# Test modules that drive the add-on mark themselves with
# ``pytestmark = pytest.mark.usefixtures("registered_addon")``.
@pytest.fixture(scope="module")
def registered_addon():
    """The add-on registered from the checkout in a factory-fresh bpy, once per module."""
    bpy = pytest.importorskip("bpy", reason="needs the bpy module (pip install bpy) or Blender")
    import addon

    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon.register()
    yield addon
    addon.unregister()


@pytest.fixture
def scene(registered_addon):
    """An empty scene of a factory-fresh file (the add-on's properties on it)."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


# -- automatic targets: photos read as arrays, the targets detected once per session ---------------
def read_photo_array(path):
    """A photo file as a (h, w) float32 grey array, rows top-down: PNG/PPM by the
    solver's own reader, anything else (JPEG) by Pillow when installed, else by
    Blender's image loading (the bpy module); skips the test when neither can."""
    import numpy as np

    from solver.io import images
    from solver.project import ProjectError
    from solver.sensor.detect import as_grey
    try:
        return as_grey(images.read_image(path)) / 255.0
    except ProjectError:
        pass
    bpy = pytest.importorskip("bpy", reason=f"reading {os.path.basename(path)} needs Pillow or the bpy module")
    img = bpy.data.images.load(str(path), check_existing=False)
    try:
        w, h = img.size
        buf = np.empty(w * h * img.channels, np.float32)
        img.pixels.foreach_get(buf)
        return as_grey(buf.reshape(h, w, img.channels)[::-1])
    finally:
        bpy.data.images.remove(img)


@pytest.fixture(scope="session")
def camcal_targets(shared):
    """camcal's project (its marks are DBAT's) and the targets detected on each of its 21 photos."""
    from solver.io.tables import read_project
    from solver.referencing.commands import detect_photos, photo_path

    project = read_project(shared / "data" / "camcal")
    return project, detect_photos(project, read=lambda i: read_photo_array(photo_path(project, i)))


@pytest.fixture(scope="session")
def coded_sample(repo):
    """The coded sample (no marks), its truth and the targets detected on its photos."""
    from solver.referencing.commands import detect_photos, photo_path, read_inputs

    folder = repo / "sample_coded"
    project = read_inputs(folder)
    truth = json.loads((folder / "truth.json").read_text(encoding="utf-8"))
    return project, truth, detect_photos(project, read=lambda i: read_photo_array(photo_path(project, i)))
