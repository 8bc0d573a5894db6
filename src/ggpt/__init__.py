"""ggpt: Geometry-Grounded Point Transformer.

Feed-forward point maps grounded by dense matching, sparse bundle adjustment and
batched DLT, then refined by a point transformer.
"""

__version__ = "0.1.0"
