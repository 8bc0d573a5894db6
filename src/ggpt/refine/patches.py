"""Patch-based processing (paper sec. 3.2 and supp. C.2): cubic chunks of X_d ∪ X_s in a unit cube.

The scene radius is R = 3 std(X_s), where std(X) is the root-mean-square distance of the points
to their centroid, ``sqrt(mean_i ||x_i - mean(X)||^2)`` (the square root of the summed per-axis
variances; invariant to rotation and translation). A chunk is the axis-aligned cube
[c - r, c + r]^3 around an anchor c taken from X_s, with half-width r = 0.2 R, shrunk by x0.9
while it holds more than 400k points (dense + guidance). Chunks with fewer than 100 guidance points
are skipped. Inside a chunk every position (dense points, guidance points, links x_{d->s}) is mapped
to the unit cube by u = (x - (c - r)) / (2 r); offsets Δ = x_{d->s} - x_d scale by 1 / (2 r).

Training crops one chunk around a random X_s anchor; inference picks anchors among the X_s points
not yet covered until every X_s point lies in some chunk (the chunks overlap: a chunk takes every
point in its cube, covered or not).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass
class PatchConfig:
    """Chunking parameters; defaults are the paper's (supp. C.2)."""

    radius_std: float = 3.0  # R = 3 std(X_s)
    half_width_frac: float = 0.2  # r = 0.2 R
    max_points: int = 400_000  # dense + guidance points per chunk
    shrink: float = 0.9  # r <- 0.9 r while a chunk holds more than max_points
    min_guidance: int = 100  # chunks with fewer guidance points are skipped
    max_tries: int = 50  # training: anchors tried before giving up on a scene

    def __post_init__(self) -> None:
        if not 0 < self.shrink < 1:
            raise ValueError(f"PatchConfig.shrink must be in (0, 1), got {self.shrink}")
        if self.max_points <= 0 or self.half_width_frac <= 0 or self.radius_std <= 0:
            raise ValueError(f"PatchConfig: sizes must be positive, got {self}")


@dataclass
class Chunk:
    """One cubic chunk [center - half_width, center + half_width]^3.

    Attributes:
        center: (3,) cube centre (an X_s anchor).
        half_width: r after any shrinking.
        dense_idx: (Pd,) long, sorted indices of the dense points inside.
        guide_idx: (Pg,) long, sorted indices of the guidance points inside.
        anchor: index of the anchor in X_s.
    """

    center: Tensor
    half_width: float
    dense_idx: Tensor
    guide_idx: Tensor
    anchor: int

    @property
    def num_points(self) -> int:
        return int(self.dense_idx.numel() + self.guide_idx.numel())


def scene_std(points: Tensor, block: int = 1 << 20) -> float:
    """RMS distance to the centroid, sqrt(mean ||x - mean||^2), of (M, 3) points.

    Accumulated in float64 over blocks of ``block`` points (two passes), so it holds 72 bytes per
    point of one block, not of all M; one block (M <= block) is the plain formula.
    """
    if points.ndim != 2 or points.shape[-1] != 3 or points.shape[0] == 0:
        raise ValueError(f"scene_std: expected (M, 3) points with M > 0, got {tuple(points.shape)}")
    m = points.shape[0]
    if m <= block:
        p = points.double()
        return float((p - p.mean(0)).pow(2).sum(-1).mean().sqrt())
    mean = sum(points[a:a + block].double().sum(0) for a in range(0, m, block)) / m
    ss = sum(float((points[a:a + block].double() - mean).pow(2).sum()) for a in range(0, m, block))
    return (ss / m) ** 0.5


def chunk_half_width(guide: Tensor, config: PatchConfig = PatchConfig()) -> float:
    """r = half_width_frac * R with R = radius_std * std(X_s)."""
    return config.half_width_frac * config.radius_std * scene_std(guide)


def in_cube(points: Tensor, center: Tensor, half_width: float) -> Tensor:
    """(P,) bool, points (P, 3) with ||x - center||_inf <= half_width."""
    return (points - center.to(points)).abs().amax(dim=-1) <= half_width


class SortedPoints:
    """Points sorted along x, so a cube test only looks at the slab |x - c_x| <= r."""

    def __init__(self, points: Tensor) -> None:
        self.points = points
        self.x, self.order = torch.sort(points[:, 0].contiguous())

    def in_cube(self, center: Tensor, half_width: float) -> Tensor:
        """Sorted long indices of the points inside the cube (same set as ``in_cube``)."""
        c = center.to(self.points)
        lo = int(torch.searchsorted(self.x, c[0] - half_width, side="left"))
        hi = int(torch.searchsorted(self.x, c[0] + half_width, side="right"))
        cand = self.order[lo:hi]
        keep = in_cube(self.points[cand], c, half_width)
        return torch.sort(cand[keep]).values

    def shrink(self, idx: Tensor, center: Tensor, half_width: float) -> Tensor:
        """``in_cube(center, half_width)`` for a smaller cube, looking only at ``idx`` (the sorted
        indices inside a larger cube around the same centre): the same slab and cube tests."""
        c = center.to(self.points)
        x = self.points[idx, 0]
        keep = (x >= c[0] - half_width) & (x <= c[0] + half_width) & in_cube(self.points[idx], c, half_width)
        return idx[keep]


def crop_chunk(dense: SortedPoints, guide: SortedPoints, anchor: int, half_width: float,
               config: PatchConfig = PatchConfig()) -> Chunk | None:
    """The chunk around guidance point ``anchor``, shrunk until it fits; None if too few guidance points.

    Each shrink step tests only the points of the previous cube (the cubes are nested), not the slab.
    """
    center = guide.points[anchor]
    r = half_width
    gi = guide.in_cube(center, r)
    di = None
    while True:
        if gi.numel() < config.min_guidance:
            return None
        di = dense.in_cube(center, r) if di is None else dense.shrink(di, center, r)
        if di.numel() + gi.numel() <= config.max_points:
            return Chunk(center.clone(), float(r), di, gi, anchor)
        r *= config.shrink
        gi = guide.shrink(gi, center, r)


def training_chunk(dense: Tensor, guide: Tensor, config: PatchConfig = PatchConfig(),
                   generator: torch.Generator | None = None) -> Chunk | None:
    """One chunk around a random X_s anchor (retried up to ``max_tries``); None if none qualifies.

    Args:
        dense: (P, 3) dense points X_d (aligned to X_s's frame).
        guide: (M, 3) guidance points X_s.
    """
    _check_inputs(dense, guide)
    r = chunk_half_width(guide, config)
    sd, sg = SortedPoints(dense), SortedPoints(guide)
    for _ in range(config.max_tries):
        anchor = int(torch.randint(guide.shape[0], (1,), generator=generator))
        chunk = crop_chunk(sd, sg, anchor, r, config)
        if chunk is not None:
            return chunk
    return None


def inference_chunks(dense: Tensor, guide: Tensor, config: PatchConfig = PatchConfig(),
                     generator: torch.Generator | None = None) -> tuple[list[Chunk], Tensor]:
    """Chunks that together cover every X_s point (all of ``iter_inference_chunks``, held at once).

    Args:
        dense: (P, 3) dense points X_d (aligned to X_s's frame).
        guide: (M, 3) guidance points X_s.
    Returns:
        the chunks, and (M,) bool: guidance points inside at least one returned chunk.
    """
    covered = torch.zeros(guide.shape[0] if guide.ndim == 2 else 0, dtype=torch.bool)
    chunks = list(iter_inference_chunks(dense, guide, config, generator, covered))
    return chunks, covered


def iter_inference_chunks(dense: Tensor, guide: Tensor, config: PatchConfig = PatchConfig(),
                          generator: torch.Generator | None = None,
                          covered: Tensor | None = None) -> Iterator[Chunk]:
    """Chunks that together cover every X_s point, made one at a time as they are consumed.

    Anchors are drawn at random among the X_s points not yet visited. A chunk takes every point
    in its cube. If an anchor's cube has too few guidance points, its chunk is skipped and the
    guidance points in that (unshrunk) cube are marked visited, so the loop always ends. The
    generator is used only here, so consuming the chunks lazily draws the same anchors.

    Memory: besides the inputs, the points sorted along x (12 bytes per dense and per guidance
    point), the (M,) visited flags, and the chunk being made (8 bytes per point inside it); a
    consumer that drops each chunk after use never holds more than its batch.

    Args:
        dense: (P, 3) dense points X_d (aligned to X_s's frame).
        guide: (M, 3) guidance points X_s.
        covered: optional (M,) bool filled in place: guidance points inside some yielded chunk.
    """
    _check_inputs(dense, guide)
    m = guide.shape[0]
    if m < config.min_guidance:
        return
    r = chunk_half_width(guide, config)
    sd, sg = SortedPoints(dense), SortedPoints(guide)
    visited = torch.zeros(m, dtype=torch.bool)
    while not bool(visited.all()):
        todo = (~visited).nonzero()[:, 0]
        anchor = int(todo[torch.randint(todo.numel(), (1,), generator=generator)])
        del todo
        chunk = crop_chunk(sd, sg, anchor, r, config)
        if chunk is None:
            visited[sg.in_cube(guide[anchor], r)] = True
            visited[anchor] = True
            continue
        if covered is not None:
            covered[chunk.guide_idx] = True
        visited[chunk.guide_idx] = True
        yield chunk


def normalize(x: Tensor, chunk: Chunk) -> Tensor:
    """(..., 3) positions into the chunk's unit cube: [c - r, c + r]^3 -> [0, 1]^3."""
    lower = chunk.center.to(x) - chunk.half_width
    return (x - lower) / (2 * chunk.half_width)


def denormalize(u: Tensor, chunk: Chunk) -> Tensor:
    """Inverse of ``normalize``."""
    lower = chunk.center.to(u) - chunk.half_width
    return u * (2 * chunk.half_width) + lower


@dataclass
class ChunkInput:
    """Network input for a batch of B chunks, each laid out as its dense points then its guidance points.

    Attributes:
        coords: (P, 3) positions in each chunk's unit cube.
        is_guidance: (P,) bool.
        link: (P, 3) normalised x_{d->s} of linked dense points, zero elsewhere.
        has_link: (P,) bool.
        offsets: (B,) long cumulative point counts.
    """

    coords: Tensor
    is_guidance: Tensor
    link: Tensor
    has_link: Tensor
    offsets: Tensor


def chunk_input(chunks: list[Chunk], dense: Tensor, links: Tensor, has_link: Tensor, guide: Tensor) -> ChunkInput:
    """Gather and normalise the points of several chunks into one batch.

    Args:
        dense: (P, 3) dense points; links: (P, 3) their x_{d->s}; has_link: (P,) bool.
        guide: (M, 3) guidance points.
    """
    coords, is_g, link, has = [], [], [], []
    for ch in chunks:
        hl = has_link[ch.dense_idx]
        coords += [normalize(dense[ch.dense_idx], ch), normalize(guide[ch.guide_idx], ch)]
        link += [torch.where(hl[:, None], normalize(links[ch.dense_idx], ch), 0.0),
                 torch.zeros(ch.guide_idx.numel(), 3)]
        is_g += [torch.zeros(ch.dense_idx.numel(), dtype=torch.bool), torch.ones(ch.guide_idx.numel(), dtype=torch.bool)]
        has += [hl, torch.zeros(ch.guide_idx.numel(), dtype=torch.bool)]
    offsets = torch.tensor([ch.num_points for ch in chunks], dtype=torch.long).cumsum(0)
    return ChunkInput(torch.cat(coords).float(), torch.cat(is_g), torch.cat(link).float(), torch.cat(has), offsets)


def _check_inputs(dense: Tensor, guide: Tensor) -> None:
    for name, t in (("dense", dense), ("guide", guide)):
        if t.ndim != 2 or t.shape[-1] != 3:
            raise ValueError(f"patches: {name} points must be (P, 3), got {tuple(t.shape)}")
    if guide.shape[0] == 0:
        raise ValueError("patches: no guidance points X_s (M = 0); cannot make chunks")
