"""Model tests run single-threaded: their tensors are small, and two OpenMP threads on a
shared 2-core machine wait on each other (the suite ran 9x slower with two threads under load)."""

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
