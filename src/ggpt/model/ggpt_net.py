"""The GGPT network: point embedding (eq. 7, 8), PTv3 backbone, prediction head (eq. 10).

Embedding of a point x (unit-cube chunk coordinates)::

    guidance x_s:              [PE(x_s), e_guidance, 0,          0        ]
    dense x_d with a link:     [PE(x_d), e_dense,    PE(x_{d->s}), Δ_{d->s}]
    dense x_d without a link:  [PE(x_d), e_dense,    0,          0        ]

PE is the sinusoidal encoding with ``pe_frequencies`` bands (sin and cos of
2^k π x, k < 4, per coordinate: 24 values), e a learnable 16-d type token, and
Δ_{d->s} = x_{d->s} - x_d the offset to the linked guidance point (the paper's
eq. 8 writes x_s, meaning the dense point's own position). Width 24 + 16 + 24 + 3 = 67.

Head: concat(backbone feature, embedding) -> Linear 256 -> ReLU -> Linear 256 ->
ReLU -> Linear 4 = [δ, c̃]; x̂ = x + δ, c = exp(c̃) + 1. The last layer starts at
zero, so an untrained network returns its input with confidence 2.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import torch
from torch import Tensor, nn

from ggpt.model.ptv3 import PTv3, PTv3Config, maybe_checkpoint, ptv3_config
from ggpt.types import ValidationError


@dataclass
class GGPTConfig:
    """GGPT network hyper-parameters; defaults are the paper's."""

    backbone: PTv3Config = field(default_factory=PTv3Config)
    pe_frequencies: int = 4  # "frequency of 4": bands 2^0 .. 2^3
    type_dim: int = 16  # e_type
    head_hidden: int = 256  # h_psi: 256-256-4
    # x̂ = x + offset_scale δ; 1.0 is the paper's. A smaller scale keeps Adam's first steps on a
    # zero-initialised head in proportion to small errors (docs/decisions.md#offset-scale)
    offset_scale: float = 1.0

    @property
    def embed_dim(self) -> int:
        pe = 6 * self.pe_frequencies
        return pe + self.type_dim + pe + 3

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> GGPTConfig:
        data = dict(data)
        return cls(backbone=PTv3Config(**data.pop("backbone")), **data)


def ggpt_config(name: str) -> GGPTConfig:
    """GGPT configuration with a registered backbone ("base": the paper's, "tiny": for CPU)."""
    return GGPTConfig(backbone=ptv3_config(name))


def positional_encoding(x: Tensor, num_frequencies: int) -> Tensor:
    """Sinusoidal encoding of coordinates.

    Args:
        x: (P, 3) coordinates.
        num_frequencies: F bands with angular frequencies 2^k π, k < F.
    Returns:
        (P, 6 F) ``[sin(2^k π x_j) for k, j] + [cos(...)]``.
    """
    freqs = math.pi * 2.0 ** torch.arange(num_frequencies, device=x.device, dtype=x.dtype)
    angles = (x[:, :, None] * freqs).flatten(1)
    return torch.cat([torch.sin(angles), torch.cos(angles)], dim=1)


class GGPTNet(nn.Module):
    """Refines dense points under the guidance of sparse accurate points.

    Args:
        config: ``GGPTConfig`` or a registered name ("base", "tiny").
        activation_checkpointing: in training, recompute every backbone block and the head in the
            backward pass instead of storing their activations (same outputs and gradients, a
            fraction of the memory, about a third more forward work); no effect in eval or under
            ``torch.no_grad()``. Not part of the checkpoint; set ``net.activation_checkpointing`` to change it.
    """

    DENSE, GUIDANCE = 0, 1
    HEAD_ROWS = 8192  # the per-point head runs on slices of this many points (bounds its 2 x 256 activations)

    def __init__(self, config: GGPTConfig | str = "base", activation_checkpointing: bool = True) -> None:
        super().__init__()
        cfg = ggpt_config(config) if isinstance(config, str) else config
        self.config = cfg
        self.type_tokens = nn.Embedding(2, cfg.type_dim)
        self.backbone = PTv3(cfg.backbone, cfg.embed_dim, activation_checkpointing)
        h = cfg.head_hidden
        self.head = nn.Sequential(nn.Linear(self.backbone.out_channels + cfg.embed_dim, h), nn.ReLU(inplace=True),
                                  nn.Linear(h, h), nn.ReLU(inplace=True), nn.Linear(h, 4))
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)

    def embed(self, coords: Tensor, is_guidance: Tensor, link: Tensor, has_link: Tensor) -> Tensor:
        """Input embeddings z^(0) of eq. 7 and 8.

        Args:
            coords: (P, 3) point coordinates in the unit cube.
            is_guidance: (P,) bool, True for points of X_s.
            link: (P, 3) linked guidance position x_{d->s}; read only where ``has_link``.
            has_link: (P,) bool, dense points with a guidance point at the same pixel.
        Returns:
            (P, embed_dim) embeddings.
        """
        f = self.config.pe_frequencies
        link = torch.where(has_link[:, None], link, coords)
        linked = torch.cat([positional_encoding(link, f), link - coords], dim=1) * has_link[:, None]
        token = self.type_tokens(is_guidance.long())
        return torch.cat([positional_encoding(coords, f), token, linked], dim=1)

    def forward(self, coords: Tensor, is_guidance: Tensor, link: Tensor, has_link: Tensor,
                offsets: Tensor) -> tuple[Tensor, Tensor]:
        """Refine a batch of chunks.

        Args:
            coords: (P, 3) float coordinates in [0, 1]^3, chunks stored one after another.
            is_guidance: (P,) bool, True for guidance points (X_s), False for dense (X_d).
            link: (P, 3) float x_{d->s}, any value where ``has_link`` is False.
            has_link: (P,) bool; must be False for guidance points.
            offsets: (B,) int64 cumulative point counts per chunk.
        Returns:
            x_hat: (P, 3) refined coordinates x + δ.
            conf: (P,) confidence exp(c̃) + 1 >= 1.
        """
        self._check_inputs(coords, is_guidance, link, has_link)
        z = self.embed(coords, is_guidance, link, has_link)
        feat = self.backbone(coords, z, offsets)
        rows = self.HEAD_ROWS
        out = torch.cat([maybe_checkpoint(self.activation_checkpointing, self.head, self._head, feat[a:a + rows],
                                          z[a:a + rows]) for a in range(0, feat.shape[0], rows)])
        return coords + self.config.offset_scale * out[:, :3], torch.exp(out[:, 3]) + 1.0

    @property
    def activation_checkpointing(self) -> bool:
        return self.backbone.activation_checkpointing

    @activation_checkpointing.setter
    def activation_checkpointing(self, value: bool) -> None:
        self.backbone.activation_checkpointing = bool(value)

    def _head(self, feat: Tensor, z: Tensor) -> Tensor:
        """(P, V) backbone features and (P, embed_dim) embeddings -> (P, 4) [δ, c̃]."""
        return self.head(torch.cat([feat, z], dim=1))

    @staticmethod
    def _check_inputs(coords: Tensor, is_guidance: Tensor, link: Tensor, has_link: Tensor) -> None:
        p = coords.shape[0]
        if coords.shape != (p, 3) or link.shape != (p, 3):
            raise ValidationError(f"GGPTNet: coords and link must be (P, 3), got {tuple(coords.shape)} and "
                                  f"{tuple(link.shape)}")
        for name, t in (("is_guidance", is_guidance), ("has_link", has_link)):
            if t.shape != (p,) or t.dtype != torch.bool:
                raise ValidationError(f"GGPTNet: {name} must be a ({p},) bool tensor, got {tuple(t.shape)} {t.dtype}")
        if bool((has_link & is_guidance).any()):
            raise ValidationError("GGPTNet: has_link must be False for guidance points (links go dense -> guidance)")
        if not torch.isfinite(link[has_link]).all():
            raise ValidationError("GGPTNet: link has non-finite values at linked points")
