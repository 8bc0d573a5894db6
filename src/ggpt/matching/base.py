"""The matcher interface and the registry that picks a matcher by name.

A matcher takes an ordered pair of views (i, k) at working resolution and returns, for every
pixel of view i, a pixel (x, y) of view k and a certainty in [0, 1]. Matchers that can use an
initial guess (the prior's flow) receive it; learned matchers ignore it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol

from torch import Tensor

from ggpt.types import ValidationError


@dataclass
class PairMatch:
    """Dense matches of one ordered pair (i, k).

    Attributes:
        warp: (H, W, 2) pixel (x, y) in view k of every pixel of view i.
        certainty: (H, W) in [0, 1].
    """

    warp: Tensor
    certainty: Tensor

    def __post_init__(self) -> None:
        if self.warp.ndim != 3 or self.warp.shape[-1] != 2:
            raise ValidationError(f"PairMatch.warp: expected (H, W, 2), got {tuple(self.warp.shape)}")
        if self.certainty.shape != self.warp.shape[:2]:
            raise ValidationError(f"PairMatch.certainty: expected {tuple(self.warp.shape[:2])}, "
                                  f"got {tuple(self.certainty.shape)}")


class Matcher(Protocol):
    """Anything with ``match``; see ``PairMatch`` for the output.

    ``cycle_sigma_px``: None to use the certainty as given (learned matchers); a number sigma to
    have ``match_views`` multiply it by exp(-E^2 / 2 sigma^2), E the cycle error (the default matcher).
    """

    cycle_sigma_px: float | None

    def match(self, image_i: Tensor, image_k: Tensor, init: Tensor | None = None) -> PairMatch:
        """Match view i to view k.

        Args:
            image_i, image_k: (H, W, 3) float RGB in [0, 1] at working resolution.
            init: optional (H, W, 2) initial warp i -> k in pixels of view k (from the prior).
        """
        ...


MatcherFactory = Callable[..., Matcher]
_REGISTRY: dict[str, MatcherFactory] = {}


def register_matcher(name: str) -> Callable[[MatcherFactory], MatcherFactory]:
    """Decorator: make ``factory(config: MatchConfig) -> Matcher`` available as ``name``."""

    def wrap(factory: MatcherFactory) -> MatcherFactory:
        _REGISTRY[name] = factory
        return factory

    return wrap


def available_matchers() -> list[str]:
    return sorted(_REGISTRY)


def build_matcher(name: str, config) -> Matcher:
    """Instantiate the matcher registered as ``name`` with a ``MatchConfig``."""
    if name not in _REGISTRY:
        raise ValidationError(f"unknown matcher {name!r}; expected one of {available_matchers()}")
    return _REGISTRY[name](config)
