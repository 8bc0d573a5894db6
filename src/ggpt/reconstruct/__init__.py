"""From a user's photos (a folder, a scene folder or a video) to a refined cloud, cameras, a COLMAP
model, a report and a viewer: ``ggpt.reconstruct(INPUT, OUT)`` and ``ggpt reconstruct INPUT --out DIR``.

The package is itself callable, so that ``ggpt.reconstruct(...)`` is the API call while
``ggpt.reconstruct.inputs`` and friends stay importable modules.
"""

import sys
import types

from ggpt.reconstruct.api import ReconstructConfig, ReconstructResult, reconstruct

__all__ = ["ReconstructConfig", "ReconstructResult", "reconstruct"]


class _CallablePackage(types.ModuleType):
    def __call__(self, *args, **kwargs) -> ReconstructResult:
        return reconstruct(*args, **kwargs)


sys.modules[__name__].__class__ = _CallablePackage
