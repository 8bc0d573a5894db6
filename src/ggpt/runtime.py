"""Process-level runtime policy: how many torch threads a command may use.

OpenMP threads that share a busy core spin and wait on each other (docs/decisions.md#torch-threads),
so a command never runs more threads than there are cores free for it: processes x threads <= cores,
and cores that other jobs keep busy (the 1-minute load average) are not counted as free. An explicit
request (``--threads`` or ``OMP_NUM_THREADS``) is obeyed, with a warning when it oversubscribes.
"""

from __future__ import annotations

import logging
import math
import os

import torch

log = logging.getLogger(__name__)


def available_cores() -> int:
    """Cores this process may run on (``os.sched_getaffinity``; ``os.cpu_count`` where it is missing)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # macOS, Windows
        return max(1, os.cpu_count() or 1)


def plan_threads(cores: int, processes: int = 1, requested: int | None = None, load: float = 0.0) -> int:
    """Intra-op threads per process.

    Args:
        cores: cores available to the job.
        processes: processes of this job that run at the same time (e.g. torchrun's nproc_per_node).
        requested: an explicit thread count (``--threads`` / ``OMP_NUM_THREADS``); returned as is.
        load: runnable processes already on the machine (1-minute load average) that are not this job's.
    Returns:
        ``requested`` if given, else ``max(1, free // processes)`` with ``free = cores - floor(load)``
        (at least 1), so that processes x threads never exceeds the cores left free.
    """
    if cores < 1 or processes < 1:
        raise ValueError(f"runtime: cores and processes must be positive, got cores={cores}, processes={processes}")
    if requested is not None:
        if requested < 1:
            raise ValueError(f"runtime: threads must be positive, got {requested}")
        return requested
    free = max(1, cores - math.floor(max(load, 0.0)))
    return max(1, free // processes)


def _env_threads() -> int | None:
    value = os.environ.get("OMP_NUM_THREADS", "").strip()
    if not value:
        return None
    try:
        n = int(value)
    except ValueError:
        log.warning("runtime: ignoring OMP_NUM_THREADS=%r (not an integer)", value)
        return None
    return n if n >= 1 else None


def configure_threads(processes: int = 1, threads: int | None = None) -> int:
    """Set torch's intra-op thread count for this process and return it.

    Args:
        processes: processes of this job running at once on this machine.
        threads: explicit count (a command's ``--threads``); else ``OMP_NUM_THREADS`` if set; else
            ``plan_threads`` on the free cores (affinity minus the current 1-minute load average).
    Returns:
        The thread count now in effect (``torch.get_num_threads()``).
    """
    cores = available_cores()
    requested = threads if threads is not None else _env_threads()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0
    n = plan_threads(cores, processes, requested, load)
    if requested is not None and processes * n > cores:
        log.warning("runtime: %d processes x %d threads oversubscribe %d cores (slower, not faster)",
                    processes, n, cores)
    torch.set_num_threads(n)
    log.debug("runtime: %d torch threads (%d cores, %d processes, load %.2f, requested %s)",
              n, cores, processes, load, requested)
    return torch.get_num_threads()
