# SPDX-License-Identifier: GPL-3.0-or-later
"""Build the installable extension zips (one per platform) into ``dist/``.

    python scripts/build_extension.py [--blender PATH] [--output-dir dist] [--no-download]

1. Downloads the scipy wheels the extension bundles (Windows x64, macOS arm64
   and x64, Linux x64; CPython 3.11 for Blender 4.2-5.0 and 3.13 for Blender
   5.1+) with ``pip download`` into ``wheels/``, unless they are there already.
2. Checks that ``blender_manifest.toml`` lists exactly those wheels.
3. Validates the manifest and builds with Blender's own extension tool,
   ``build --split-platforms``: either ``blender --command extension ...``
   (with ``--blender``) or the ``blender_ext.py`` that the bpy wheel ships,
   which runs with plain Python.

Any failure stops the build with a message and a non-zero exit status.
"""
from __future__ import annotations

import argparse
import glob
import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCIPY = "scipy==1.16.3"
#: (pip platform tag, Python version): one wheel each.  The macOS tags are the
#: oldest the scipy release supports (OpenBLAS builds), so that older macOS
#: releases that Blender 4.2 still supports can load them.
TARGETS = [
    (platform, py)
    for py in ("3.11", "3.13")
    for platform in ("win_amd64", "macosx_12_0_arm64", "macosx_10_14_x86_64", "manylinux_2_17_x86_64")
]


class BuildError(Exception):
    pass


def manifest_wheels(repo=REPO):
    """The ``wheels`` list of the manifest, as paths relative to the repository."""
    import tomllib

    path = os.path.join(repo, "blender_manifest.toml")
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise BuildError(f"blender_manifest.toml cannot be read: {e}") from None
    return [os.path.normpath(w) for w in data.get("wheels", [])]


def wheel_matches(filename, platform, py):
    """Does a scipy wheel file name fit a (pip platform tag, Python version) target?"""
    parts = filename[:-4].split("-")
    if len(parts) < 5 or not filename.endswith(".whl"):
        return False
    tag = "cp" + py.replace(".", "")
    if parts[-3] != tag or parts[-2] != tag:
        return False
    plats = parts[-1].split(".")
    if platform.startswith("manylinux"):
        return any(p.endswith("_x86_64") and "linux" in p for p in plats)
    if platform.startswith("macosx"):
        arch = platform.rsplit("_", 1)[1] if "arm64" in platform else "x86_64"
        return any(p.startswith("macosx") and p.endswith(arch) for p in plats)
    return platform in plats


def download_wheels(repo=REPO, download=True):
    """Make sure every target has its wheel in wheels/; return their relative paths."""
    listed = manifest_wheels(repo)
    wheel_dir = os.path.join(repo, "wheels")
    os.makedirs(wheel_dir, exist_ok=True)
    found = []
    for platform, py in TARGETS:
        have = [w for w in listed if wheel_matches(os.path.basename(w), platform, py)
                and os.path.isfile(os.path.join(repo, w))]
        if have:
            found.append(have[0])
            continue
        if not download:
            raise BuildError(f"no scipy wheel for {platform}, Python {py} in wheels/ (run without --no-download)")
        tmp = tempfile.mkdtemp(prefix="crp-wheel-", dir=wheel_dir)
        try:
            cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--only-binary=:all:", "--no-deps",
                   "--platform", platform, "--python-version", py, "--implementation", "cp", SCIPY, "-d", tmp]
            print(f"downloading {SCIPY} for {platform}, Python {py}", flush=True)
            if subprocess.run(cmd).returncode != 0:
                raise BuildError(f"pip could not download {SCIPY} for {platform}, Python {py}: " + " ".join(cmd))
            got = glob.glob(os.path.join(tmp, "*.whl"))
            if len(got) != 1:
                raise BuildError(f"pip download gave {len(got)} wheels for {platform}, Python {py}")
            name = os.path.basename(got[0])
            if not wheel_matches(name, platform, py):
                raise BuildError(f"pip chose {name} for {platform}, Python {py}")
            shutil.move(got[0], os.path.join(wheel_dir, name))
            found.append(os.path.join("wheels", name))
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return found


def check_manifest_lists(found, repo=REPO):
    listed = manifest_wheels(repo)
    missing = sorted(set(found) - set(listed))
    extra = sorted(set(listed) - set(found))
    if missing or extra or len(listed) != len(set(listed)):
        lines = ["blender_manifest.toml must list exactly the bundled wheels:"]
        lines += [f"  not listed: ./{w}" for w in missing]
        lines += [f"  listed but not one of the targets: ./{w}" for w in extra]
        if len(listed) != len(set(listed)):
            lines.append("  a wheel is listed twice")
        raise BuildError("\n".join(lines))


def find_blender_ext():
    """blender_ext.py of the bpy wheel: of this Python, else of the repository's .venv."""
    roots = []
    spec = importlib.util.find_spec("bpy")
    if spec and spec.submodule_search_locations:
        roots += list(spec.submodule_search_locations)
    roots += glob.glob(os.path.join(REPO, ".venv", "lib", "python3*", "site-packages", "bpy"))
    for root in roots:
        hits = sorted(glob.glob(os.path.join(root, "*", "scripts", "addons_core", "bl_pkg", "cli", "blender_ext.py")))
        if hits:
            return hits[-1]
    raise BuildError("Blender's extension tool was not found: install the bpy module (bash scripts/setup.sh),"
                     " or pass --blender /path/to/blender")


def run_tool(args, blender=None, blender_ext=None, cwd=REPO):
    if blender:
        cmd = [blender, "--factory-startup", "--command", "extension", *args]
    else:
        cmd = [sys.executable, blender_ext or find_blender_ext(), *args]
    print("$ " + " ".join(cmd), flush=True)
    proc = subprocess.run(cmd, cwd=cwd)
    if proc.returncode != 0:
        raise BuildError(f"Blender's extension tool failed ({proc.returncode}): {' '.join(args[:1])}")


def build(output_dir, *, blender=None, blender_ext=None, download=True, repo=REPO):
    found = download_wheels(repo, download)
    check_manifest_lists(found, repo)
    run_tool(["validate", repo], blender, blender_ext)
    os.makedirs(output_dir, exist_ok=True)
    for old in glob.glob(os.path.join(output_dir, "cr_photogrammetry-*.zip")):
        os.remove(old)
    run_tool(["build", "--split-platforms", "--source-dir", repo, "--output-dir", output_dir], blender, blender_ext)
    zips = sorted(glob.glob(os.path.join(output_dir, "cr_photogrammetry-*.zip")))
    if len(zips) != 4:
        raise BuildError(f"expected 4 platform zips in {output_dir}, found {len(zips)}")
    return zips


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--blender", metavar="PATH", help="use this Blender (blender --command extension ...)")
    ap.add_argument("--blender-ext", metavar="PATH", help="use this blender_ext.py instead of the bpy wheel's")
    ap.add_argument("--output-dir", default=os.path.join(REPO, "dist"))
    ap.add_argument("--no-download", action="store_true", help="fail instead of downloading missing wheels")
    args = ap.parse_args(argv)
    try:
        zips = build(os.path.abspath(args.output_dir), blender=args.blender, blender_ext=args.blender_ext,
                     download=not args.no_download)
    except BuildError as e:
        print(f"build failed: {e}", file=sys.stderr)
        return 1
    for z in zips:
        print(f"{z}  ({os.path.getsize(z) / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
