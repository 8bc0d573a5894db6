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

    ``consistency_weighting``: False to use the certainty as given (learned matchers); True when the
    certainty is photometric only and ``match_views`` should multiply in the cycle and third-view
    evidence (the classical matchers; see ``MatchConfig``).
    """

    consistency_weighting: bool

    def match(self, image_i: Tensor, image_k: Tensor, init: Tensor | None = None) -> PairMatch:
        """Match view i to view k.

        Args:
            image_i, image_k: (H, W, 3) float RGB in [0, 1] at working resolution.
            init: optional (H, W, 2) initial warp i -> k in pixels of view k (from the prior).
        """
        ...


MatcherFactory = Callable[..., Matcher]
_REGISTRY: dict[str, MatcherFactory] = {}
COMPOSITES = {"default": ("dis", "farneback")}  # names that stand for an ensemble (run by match_views)


def register_matcher(name: str) -> Callable[[MatcherFactory], MatcherFactory]:
    """Decorator: make ``factory(config: MatchConfig) -> Matcher`` available as ``name``."""

    def wrap(factory: MatcherFactory) -> MatcherFactory:
        _REGISTRY[name] = factory
        return factory

    return wrap


def available_matchers() -> list[str]:
    return sorted([*_REGISTRY, *COMPOSITES])


def expand_matchers(name: str) -> tuple[str, ...]:
    """The registered matchers a name stands for (itself, or the members of a composite)."""
    if name not in _REGISTRY and name not in COMPOSITES:
        raise ValidationError(f"unknown matcher {name!r}; expected one of {available_matchers()}")
    return COMPOSITES.get(name, (name,))


def build_matcher(name: str, config) -> Matcher:
    """Instantiate the matcher registered as ``name`` with a ``MatchConfig``."""
    members = expand_matchers(name)
    if members != (name,):
        raise ValidationError(f"matcher {name!r} is the ensemble {members}; build its members, or use match_views")
    return _REGISTRY[name](config)
