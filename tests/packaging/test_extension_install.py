# SPDX-License-Identifier: GPL-3.0-or-later
"""The built extension installs into Blender as a user installs it and does its
main job from the installed copy alone.

Two fresh Blender (bpy) processes with their own user folder
(BLENDER_USER_RESOURCES in a temporary directory), started in isolated mode
(``python -I``: no PYTHONPATH, no current folder) from a folder outside the
repository:

1. "Install from Disk": ``bpy.ops.extensions.package_install_files`` of the
   Linux zip into the user repository, enabled on install, preferences saved.
2. A restart: the saved preferences enable the add-on again (bpy 4.2: they
   list it, and it is enabled by name, see SOLVE); scipy may come
   *only* from the extension's own site-packages, where Blender installed the
   bundled wheel (a meta-path finder hides the development environment's
   scipy); the bundled sample is reconstructed headless through
   ``bl_ext.user_default.cr_photogrammetry`` and saved as a .blend.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile

import pytest

MODULE = "bl_ext.user_default.cr_photogrammetry"

INSTALL = r"""
import sys
import bpy

zip_path = sys.argv[1]
result = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
assert result == {"FINISHED"}, result
assert "bl_ext.user_default.cr_photogrammetry" in bpy.context.preferences.addons, "not enabled on install"
bpy.ops.wm.save_userpref()
"""

SOLVE = r"""
import importlib
import importlib.machinery
import json
import os
import sys

out_dir = sys.argv[1]
LOCAL = os.path.join(os.environ["BLENDER_USER_RESOURCES"], "extensions", ".local", "lib",
                     "python%d.%d" % sys.version_info[:2], "site-packages")


class OnlyBundledScipy:
    # scipy may be found only in the extension's site-packages (the bundled wheel).
    def find_spec(self, name, path=None, target=None):
        if name != "scipy":
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, [LOCAL])
        if spec is None:
            raise ImportError("scipy is not in the extension's site-packages " + LOCAL)
        return spec


sys.meta_path.insert(0, OnlyBundledScipy())
assert "scipy" not in sys.modules

import bpy

module = "bl_ext.user_default.cr_photogrammetry"
if bpy.app.version >= (4, 5, 0):  # (4.3 and 4.4 not tried)
    bpy.ops.wm.read_userpref()  # what a restart of Blender does: enable the saved add-ons
    enabled = module in bpy.context.preferences.addons
else:
    # bpy 4.2: read_userpref crashes without a GPU context (it reloads the icon
    # textures, UI_icons_reload_internal_textures); the saved preferences must
    # list the add-on, and it is enabled as Blender's start-up enables them
    import addon_utils
    with open(os.path.join(bpy.utils.resource_path("USER"), "config", "userpref.blend"), "rb") as f:
        enabled = module.encode() + b"\0" in f.read()
    addon_utils.enable(module, default_set=True)
ext = importlib.import_module(module)
headless = importlib.import_module(module + ".addon.headless")
for ob in list(bpy.data.objects):  # an empty scene
    bpy.data.objects.remove(ob)
sample = os.path.join(os.path.dirname(ext.__file__), "sample")
blend = os.path.join(out_dir, "sample.blend")
result = headless.reconstruct(sample, blend, report_path=os.path.join(out_dir, "sample-report.html"),
                              backgrounds=False)
import scipy
import scipy.sparse.linalg  # the compiled parts load too

data = result.to_dict()
print("CRP-RESULT " + json.dumps({
    "enabled": enabled,
    "crp": hasattr(bpy.types.Scene, "crp"),
    "ext_file": ext.__file__,
    "scipy_file": scipy.__file__,
    "local": LOCAL,
    "modules": sorted({getattr(m, "__file__", None) or "" for m in list(sys.modules.values())} - {""}),
    "top_level": sorted(n for n in sys.modules if n in ("solver", "addon")),
    "sys_path": sys.path,
    "cameras": sum(ob.type == "CAMERA" for ob in bpy.data.objects),
    "converged": data["converged"], "stage": data["stage"], "sigma0": data["sigma0"],
    "photos": len(data["photos"]), "points": len(data["points"]), "checkpoints": data["checkpoints"],
}))
"""


def _run(code, args, env, cwd, timeout=600):
    proc = subprocess.run([sys.executable, "-I", "-c", code, *args], env=env, cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    return proc.stdout


@pytest.fixture(scope="module")
def installed(extension_zip, tmp_path_factory, repo):
    root = tmp_path_factory.mktemp("blender-user")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "BLENDER"))}
    env.update(BLENDER_USER_RESOURCES=str(root / "user"), OMP_NUM_THREADS="1")
    work = root / "cwd"
    work.mkdir()
    assert repo not in work.parents
    _run(INSTALL, [str(extension_zip)], env, work)
    out = _run(SOLVE, [str(work)], env, work)
    line = next(ln for ln in out.splitlines() if ln.startswith("CRP-RESULT "))
    return json.loads(line[len("CRP-RESULT "):]), root / "user", work


def test_the_zip_holds_the_extension_and_nothing_else(extension_zip):
    names = zipfile.ZipFile(extension_zip).namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names and "LICENSE" in names
    assert any(n.startswith("solver/") for n in names) and any(n.startswith("addon/") for n in names)
    assert "sample/marks.csv" in names
    wheels = sorted(n for n in names if n.endswith(".whl"))
    assert len(wheels) == 2 and all("manylinux" in w and "scipy-1.16.3" in w for w in wheels)
    assert {w.split("-")[2] for w in wheels} == {"cp311", "cp313"}
    unwanted = (".venv/", ".git/", "tests/", "dist/", "scripts/", "benchmarks/", "__pycache__/", ".pytest_cache/",
                ".ci/", "out/")
    assert not [n for n in names if any(n.startswith(u) or "/" + u in n for u in unwanted)]
    assert not [n for n in names if n.endswith((".pyc", ".blend1"))]


def test_installed_and_enabled_after_a_restart(installed):
    info, user, _ = installed
    assert info["enabled"] and info["crp"]
    ext_dir = user / "extensions" / "user_default" / "cr_photogrammetry"
    assert os.path.samefile(os.path.dirname(info["ext_file"]), ext_dir)


def test_the_bundled_scipy_wheel_is_the_scipy_in_use(installed):
    info, user, _ = installed
    assert os.path.commonpath([info["scipy_file"], info["local"]]) == info["local"], info["scipy_file"]
    assert str(user) in info["local"]


def test_nothing_comes_from_the_source_checkout(installed, repo):
    info, _, _ = installed
    venv = repo / ".venv"
    files = [f for f in info["modules"] if os.path.isabs(f)]  # (bl_ext's namespaces have none)
    assert any("cr_photogrammetry" in f for f in files)
    from_repo = [f for f in files if f.startswith(str(repo) + os.sep) and not f.startswith(str(venv) + os.sep)]
    assert not from_repo, from_repo[:5]
    assert not info["top_level"], "the checkout's solver/addon packages were imported"
    assert not [p for p in info["sys_path"] if p in ("", ".", str(repo))]


def test_headless_solve_of_the_sample_through_the_installed_copy(installed, sample_project):
    info, _, work = installed
    assert info["stage"] == "adjustment" and info["converged"]
    assert info["photos"] == sample_project.n_photos
    assert info["points"] == sample_project.n_points
    assert info["cameras"] == sample_project.n_photos
    assert 0.02 < info["sigma0"] < 1.0
    for pid, ck in info["checkpoints"].items():  # the sample's check points, solved to a tenth of a mm
        assert max(abs(v) for v in ck["diff"]) < 1e-4, (pid, ck)
    assert (work / "sample.blend").stat().st_size > 10_000
    assert (work / "sample-report.html").stat().st_size > 1_000
