"""Refinement of the prior's dense point maps under the guidance of the SfM cloud X_s.

``refine(prior, sfm, method="baseline" | "ggpt" | "ggpt_baseline" | "prior", checkpoint=...,
config=...)`` is the stage. Rooms: ``patches`` (chunking and unit-cube normalisation), ``align`` (trimmed Umeyama of
X_d to X_s), ``baseline`` (the classical refiner), ``ggpt_refiner`` (network inference over
patches, training samples), ``upsample`` (edge-aware upsampling), ``synthetic_sfm`` (a labelled
stand-in for X_s from ground truth), ``bench`` (``ggpt bench refine``).
"""

from ggpt.refine.api import METHODS, refine
from ggpt.refine.baseline import BaselineConfig, refine_baseline
from ggpt.refine.ggpt_refiner import GGPTRefineConfig, TrainingSample, make_training_sample, refine_ggpt
from ggpt.refine.patches import Chunk, ChunkInput, PatchConfig, inference_chunks, training_chunk

__all__ = [
    "METHODS", "refine", "BaselineConfig", "refine_baseline", "GGPTRefineConfig", "TrainingSample",
    "make_training_sample", "refine_ggpt", "Chunk", "ChunkInput", "PatchConfig", "inference_chunks", "training_chunk",
]
