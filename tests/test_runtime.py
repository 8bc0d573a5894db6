"""Thread policy: processes x threads never exceed the free cores; explicit requests are obeyed."""

import pytest
import torch

from ggpt import runtime
from ggpt.runtime import configure_threads, plan_threads


def test_plan_threads_never_oversubscribes():
    for cores in (1, 2, 4, 16):
        for processes in (1, 2, 3, 8):
            for load in (0.0, 0.7, 1.0, 3.5, 40.0):
                n = plan_threads(cores, processes, load=load)
                assert n >= 1
                if processes <= max(1, cores - int(load)):
                    assert processes * n <= max(1, cores - int(load))
    assert plan_threads(2, 1) == 2  # idle 2-core machine: both cores (1.7x faster than one)
    assert plan_threads(2, 1, load=1.2) == 1  # another job busy on one core: one thread (two ran 3x slower)
    assert plan_threads(16, 3) == 5 and plan_threads(2, 2) == 1


def test_explicit_requests_win_and_bad_values_fail():
    assert plan_threads(2, 2, requested=4, load=9.0) == 4
    with pytest.raises(ValueError, match="positive"):
        plan_threads(2, 0)
    with pytest.raises(ValueError, match="positive"):
        plan_threads(2, 1, requested=0)


def test_configure_threads_sets_torch(monkeypatch):
    monkeypatch.setattr(runtime, "available_cores", lambda: 2)
    monkeypatch.setattr(runtime.os, "getloadavg", lambda: (0.0, 0.0, 0.0))
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert configure_threads(processes=2) == 1 == torch.get_num_threads()
    assert configure_threads() == 2 == torch.get_num_threads()
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert configure_threads() == 1
    assert configure_threads(threads=2) == 2  # an explicit --threads beats the environment
    monkeypatch.setattr(runtime.os, "getloadavg", lambda: (1.5, 1.0, 1.0))
    monkeypatch.setenv("OMP_NUM_THREADS", "")
    assert configure_threads() == 1
