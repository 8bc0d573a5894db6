"""Shared test fixtures."""

from pathlib import Path

import pytest
import torch

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
HOLOLENS = SHARED / "data" / "hololens-000"


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


@pytest.fixture
def hololens_dir() -> Path:
    """The real RGB-D sequence in ../shared/data (CI has a copy of shared/ beside the clone)."""
    if not HOLOLENS.exists():
        pytest.fail(f"expected the shared real-image data at {HOLOLENS}")
    return HOLOLENS
