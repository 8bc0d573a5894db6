"""ggpt: Geometry-Grounded Point Transformer.

Feed-forward point maps grounded by dense matching, sparse bundle adjustment and
batched DLT, then refined by a point transformer.

``ggpt.reconstruct(INPUT, OUT, **options)`` runs the whole chain on a folder of photos and returns a
``ggpt.reconstruct.ReconstructResult`` (imported on first use).
"""

__version__ = "0.1.0"
__all__ = ["reconstruct"]


def __getattr__(name: str):
    if name == "reconstruct":  # the callable package ggpt.reconstruct (heavy imports only when used)
        import importlib

        return importlib.import_module("ggpt.reconstruct")
    raise AttributeError(f"module 'ggpt' has no attribute {name!r}")
