#!/usr/bin/env bash
# The fresh-machine command: set everything up, then run the main job on the
# bundled sample.
#
#   bash scripts/setup.sh            # .venv + reconstruct sample/ into out/
#   bash scripts/setup.sh --env-only # only the .venv
#
# 1. creates .venv with Python 3.11 (what bpy 5.0.1 needs; set PYTHON=... to
#    choose the interpreter) and installs the pinned requirements-dev.txt
#    (bpy 5.0.1 from PyPI, numpy, scipy, pytest);
# 2. reconstructs the bundled sample headless with the bpy module and writes
#    out/sample.blend (the oriented cameras and the points) and
#    out/sample-report.html (the report of the solve).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
REPO="$(pwd)"

env_only=0
[[ "${1:-}" == "--env-only" ]] && env_only=1

find_python() {
    for candidate in "${PYTHON:-}" python3.11 python3 python; do
        [[ -z "$candidate" ]] && continue
        command -v "$candidate" >/dev/null 2>&1 || continue
        if "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then
            echo "$candidate"
            return 0
        fi
    done
    return 1
}

if [[ -x .venv/bin/python ]] && .venv/bin/python -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
    echo "setup: using the existing .venv ($(.venv/bin/python --version))"
else
    if ! PY="$(find_python)"; then
        echo "setup: Python 3.11 is needed (bpy 5.0.1 is built for it) and was not found;" >&2
        echo "       install it (e.g. apt install python3.11 python3.11-venv, or pyenv) or set PYTHON=/path/to/python3.11" >&2
        exit 1
    fi
    echo "setup: creating .venv with $PY ($("$PY" --version))"
    rm -rf .venv
    "$PY" -m venv .venv
fi

echo "setup: installing the pinned requirements (requirements-dev.txt)"
.venv/bin/python -m pip install --disable-pip-version-check --quiet -r requirements-dev.txt
.venv/bin/python -c 'import bpy, numpy, scipy, pytest; print("setup: bpy", bpy.app.version_string, "| numpy", numpy.__version__, "| scipy", scipy.__version__, "| pytest", pytest.__version__)'

[[ $env_only == 1 ]] && exit 0

echo "setup: reconstructing the bundled sample (sample/) headless"
mkdir -p out
start=$(date +%s)
OMP_NUM_THREADS="${OMP_NUM_THREADS:-2}" .venv/bin/python scripts/reconstruct.py sample out/sample.blend --report out/sample-report.html
echo "setup: the coded sample (sample_coded/, no marks): targets detected and referenced, then reconstructed"
OMP_NUM_THREADS="${OMP_NUM_THREADS:-2}" .venv/bin/python scripts/detect_targets.py sample_coded out/coded \
    --blend out/coded.blend --report out/coded-report.html
for f in out/sample.blend out/sample-report.html out/coded/marks.csv out/coded.blend out/coded-report.html; do
    [[ -s "$f" ]] || { echo "setup: $f was not written" >&2; exit 1; }
done
echo
echo "setup: done in $(( $(date +%s) - start )) s. Written:"
echo "  $REPO/out/sample.blend        the cameras and points (open it in Blender)"
echo "  $REPO/out/sample-report.html  the report of the solve (open it in a browser)"
echo "  $REPO/out/coded/              the coded sample's automatic marks (project tables, targets.csv)"
echo "  $REPO/out/coded.blend         ... reconstructed, and out/coded-report.html its report"
echo "  next: bash scripts/test.sh    (the whole test suite)"
