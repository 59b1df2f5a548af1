#!/usr/bin/env bash
# The whole test suite: bash scripts/test.sh [pytest arguments]
# Sets up .venv first (scripts/setup.sh --env-only) when it is missing.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
if ! { [[ -x .venv/bin/python ]] && .venv/bin/python -c 'import bpy, numpy, scipy, pytest' >/dev/null 2>&1; }; then
    bash scripts/setup.sh --env-only
fi
exec .venv/bin/python -m pytest "$@"
