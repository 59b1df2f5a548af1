"""Shared pytest fixtures."""
from pathlib import Path

import pytest

#: the shared read-only material, beside the repository (../shared)
SHARED = Path(__file__).resolve().parents[1] / ".." / "shared"


@pytest.fixture
def shared() -> Path:
    """Path of ../shared (resolved relative to the repository); skips when missing."""
    if not SHARED.is_dir():
        pytest.skip(f"shared material not found at {SHARED.resolve()} (expected ../shared beside the repository)")
    return SHARED
