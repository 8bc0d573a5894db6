"""Prior backends, chosen by name: each is a module with ``predict(scene, **options) -> Prior``.

Modules are imported only when their backend is asked for (optional heavy dependencies). Every
backend accepts the keyword options ``device`` (``"cpu"``, ``"cuda"``...) and ``intrinsics`` (known
(N, 3, 3) or (3, 3) K at the scene's working resolution, or None) and may ignore them; the prior it
returns is at the scene's working resolution, world-to-camera, pixel centre (0, 0) top-left.
"""

from __future__ import annotations

import importlib
from typing import Callable

BACKENDS: dict[str, str] = {
    "simulated": "ggpt.prior.simulated",  # from ground truth (synthetic benchmarks only)
    "file": "ggpt.prior.file",  # a prior.npz or the official custom-eval layout
    "colmap": "ggpt.prior.colmap",  # weights-free default: pycolmap SfM + densified sparse depths
    "vggt": "ggpt.prior.vggt",
    "pi3": "ggpt.prior.pi3",
    "mapanything": "ggpt.prior.mapanything",
    "da3": "ggpt.prior.da3",
}


def get_backend(name: str) -> Callable:
    """The ``predict`` function of a prior backend."""
    if name not in BACKENDS:
        raise ValueError(f"unknown prior backend {name!r}; expected one of {sorted(BACKENDS)}")
    return importlib.import_module(BACKENDS[name]).predict
