"""Shared test fixtures."""

from pathlib import Path

import pytest
import torch

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
HOLOLENS = SHARED / "data" / "hololens-000"


@pytest.fixture(autouse=True)
def _seed_and_one_thread():
    """Seeded, single-threaded tests: the suite runs as two pytest-xdist workers on two cores, and
    two OpenMP threads per worker only wait on each other (the model tests ran 9x slower)."""
    torch.manual_seed(0)
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture
def hololens_dir() -> Path:
    """The real RGB-D sequence in ../shared/data (CI has a copy of shared/ beside the clone)."""
    if not HOLOLENS.exists():
        pytest.fail(f"expected the shared real-image data at {HOLOLENS}")
    return HOLOLENS
