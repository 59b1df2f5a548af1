"""Helpers shared by the tests of the readers (solver/io): copies of the shared
data that a test may edit."""
from __future__ import annotations

import shutil
from pathlib import Path


def writable_copy(src: Path, dst: Path, ignore=None) -> Path:
    """Copy a (read-only) folder of ../shared so that a test can edit its files."""
    shutil.copytree(src, dst, ignore=ignore)
    for p in Path(dst).rglob("*"):
        p.chmod(0o644 if p.is_file() else 0o755)
    return Path(dst)
