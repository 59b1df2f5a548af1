# SPDX-License-Identifier: GPL-3.0-or-later
"""The build script: the manifest's wheels are exactly the targets, and a wrong
manifest stops the build loudly (Blender's own validation)."""
from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys

import pytest


@pytest.fixture(scope="module")
def build(repo):
    spec = importlib.util.spec_from_file_location("build_extension", repo / "scripts" / "build_extension.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_manifest_lists_one_wheel_per_platform_and_python(build):
    listed = build.manifest_wheels()
    assert len(listed) == len(build.TARGETS) == 8
    for platform, py in build.TARGETS:
        hits = [w for w in listed if build.wheel_matches(os.path.basename(w), platform, py)]
        assert len(hits) == 1, (platform, py, hits)
    assert all(w.startswith("wheels" + os.sep) and "scipy-1.16.3-" in w for w in listed)
    build.check_manifest_lists(listed)  # exactly them: no error


def test_a_manifest_out_of_step_with_the_wheels_is_an_error(build):
    listed = build.manifest_wheels()
    with pytest.raises(build.BuildError, match="not listed"):
        build.check_manifest_lists(listed + [os.path.join("wheels", "scipy-1.16.3-cp312-cp312-win_amd64.whl")])
    with pytest.raises(build.BuildError, match="listed but not one of the targets"):
        build.check_manifest_lists(listed[1:])


def test_wheel_tags(build):
    assert build.wheel_matches("scipy-1.16.3-cp311-cp311-manylinux2014_x86_64.manylinux_2_17_x86_64.whl",
                               "manylinux_2_17_x86_64", "3.11")
    assert not build.wheel_matches("scipy-1.16.3-cp313-cp313-manylinux2014_x86_64.manylinux_2_17_x86_64.whl",
                                   "manylinux_2_17_x86_64", "3.11")
    assert not build.wheel_matches("scipy-1.16.3-cp311-cp311-macosx_12_0_arm64.whl", "macosx_10_14_x86_64", "3.11")
    assert build.wheel_matches("scipy-1.16.3-cp313-cp313-win_amd64.whl", "win_amd64", "3.13")


def test_blenders_validation_accepts_the_manifest(build, repo):
    build.run_tool(["validate", str(repo)])


@pytest.mark.parametrize("field, value", [
    ("tagline", '"Ends with a full stop."'),
    ("blender_version_min", '"4.2"'),
    ("id", '"cr-photogrammetry"'),
])
def test_a_wrong_manifest_fails_loudly(repo, tmp_path, field, value):
    """The script stops with a non-zero status and Blender's message naming the
    field, and builds nothing."""
    src = tmp_path / "src"
    (src / "scripts").mkdir(parents=True)
    (src / "wheels").mkdir()
    text = (repo / "blender_manifest.toml").read_text(encoding="utf-8")
    text, n = re.subn(rf"^{field} = .*$", f"{field} = {value}", text, flags=re.M)
    assert n == 1
    (src / "blender_manifest.toml").write_text(text, encoding="utf-8")
    shutil.copy(repo / "__init__.py", src / "__init__.py")
    shutil.copy(repo / "scripts" / "build_extension.py", src / "scripts" / "build_extension.py")
    for w in re.findall(r'"\./wheels/([^"]+)"', text):
        (src / "wheels" / w).write_bytes(b"")  # present, so nothing is downloaded
    dist = tmp_path / "dist"
    proc = subprocess.run([sys.executable, str(src / "scripts" / "build_extension.py"), "--no-download",
                           "--output-dir", str(dist)], capture_output=True, text=True, timeout=120)
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0, out
    assert "build failed" in out and field in out, out
    assert not list(dist.glob("*.zip"))
