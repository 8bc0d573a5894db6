"""Prior backends, chosen by name: each is a module with ``predict(scene, ...) -> Prior``.

Modules are imported only when their backend is asked for (optional heavy dependencies).
"""

from __future__ import annotations

import importlib
from typing import Callable

BACKENDS: dict[str, str] = {
    "simulated": "ggpt.prior.simulated",
}


def get_backend(name: str) -> Callable:
    """The ``predict`` function of a prior backend."""
    if name not in BACKENDS:
        raise ValueError(f"unknown prior backend {name!r}; expected one of {sorted(BACKENDS)}")
    return importlib.import_module(BACKENDS[name]).predict
