"""Which dense matches are trusted: cycle consistency and confidence (paper Sec. 3.1, Eq. 3-4)."""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from ggpt.types import Matches


@dataclass
class MaskConfig:
    """Thresholds on the dense matches; defaults are the paper's."""

    cycle_px: float = 4.0  # ε, cycle-consistency threshold in pixels
    conf_ba: float = 0.6  # ε_BA, certainty for bundle-adjustment tracks
    conf_dlt: float = 0.1  # ε_DLT, certainty for triangulation tracks


def cycle_mask(matches: Matches, config: MaskConfig = MaskConfig()) -> Tensor:
    """M: matches that are cycle-consistent and land inside the target image.

    Returns:
        (P, H, W) bool, one map per matched pair (``matches.pairs``).
    """
    h, w = matches.height, matches.width
    x, y = matches.warp[..., 0], matches.warp[..., 1]
    inside = (x >= -0.5) & (x <= w - 0.5) & (y >= -0.5) & (y <= h - 0.5)  # False for NaN
    return (matches.cycle_error < config.cycle_px) & inside


def match_masks(matches: Matches, config: MaskConfig = MaskConfig()) -> tuple[Tensor, Tensor]:
    """M_BA = [C > ε_BA] ⊙ M and M_DLT = [C > ε_DLT] ⊙ M.

    Returns:
        (M_BA, M_DLT), each (P, H, W) bool (1 byte a pixel and matched pair).
    """
    if config.conf_ba < config.conf_dlt:
        raise ValueError(f"MaskConfig: expected conf_ba >= conf_dlt, got {config.conf_ba} < {config.conf_dlt}")
    m = cycle_mask(matches, config)
    return m & (matches.certainty > config.conf_ba), m & (matches.certainty > config.conf_dlt)
