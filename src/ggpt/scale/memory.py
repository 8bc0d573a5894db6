"""Peak resident memory of stages inside one process (Linux ``/proc``).

Linux keeps a high-water mark of the resident set size, ``VmHWM`` in ``/proc/self/status``. Writing
``5`` to ``/proc/self/clear_refs`` resets it to the current resident size, so a stage's peak is
measured by a reset at its start and a read at its end: it is the most memory the process held
at any moment of the stage, including what earlier stages left allocated (so it is the process
peak during the stage, not the stage's own increment). The whole-run peak is the largest of the
stage peaks and of the peak before the first reset (interpreter, imports). Elsewhere (no
``/proc``) the readings are None, never 0.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

STATUS = Path("/proc/self/status")
CLEAR_REFS = Path("/proc/self/clear_refs")


def read_status_kb(key: str) -> int | None:
    """A ``kB`` field of ``/proc/self/status`` (``VmHWM``, ``VmRSS``), None where unavailable."""
    try:
        for line in STATUS.read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def release_free_memory() -> None:
    """Hand freed heap pages back to the kernel (glibc ``malloc_trim``), so RSS counts live data only."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def reset_peak() -> bool:
    """Reset the process's peak RSS to its current RSS; False where the kernel does not allow it."""
    try:
        CLEAR_REFS.write_text("5")
        return True
    except OSError:
        return False


@dataclass
class StageMeter:
    """Wall time and peak RSS (GB) per named stage, and the whole-run peak.

    Use ``with meter.stage("name"): ...``; ``times[name]`` is seconds, ``peaks[name]`` GB or None.
    """

    times: dict[str, float] = field(default_factory=dict)
    peaks: dict[str, float | None] = field(default_factory=dict)
    startup_peak_gb: float | None = None
    resettable: bool = True

    def __post_init__(self) -> None:
        kb = read_status_kb("VmHWM")
        self.startup_peak_gb = kb / 1e6 if kb is not None else None

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        release_free_memory()
        self.resettable = reset_peak() and self.resettable
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.times[name] = time.perf_counter() - t0
            kb = read_status_kb("VmHWM")
            self.peaks[name] = kb / 1e6 if kb is not None and self.resettable else None

    def whole_peak_gb(self) -> float | None:
        """The process's peak RSS over the whole run (None if any reading is missing)."""
        vals = [self.startup_peak_gb, *self.peaks.values()]
        if any(v is None for v in vals):
            kb = read_status_kb("VmHWM")
            return kb / 1e6 if kb is not None and not self.resettable else None
        return max(vals)
