"""GGPT inference over patches, and the training sample of one chunk (paper sec. 3.2, supp. C.2).

Inference: align X_d to X_s (trimmed Umeyama over linked pixels), cover X_s with chunks, normalise
each chunk to the unit cube, run the network on batches of chunks, de-normalise, average the
predictions of every dense point over the chunks that hold it, and keep the aligned prior where no
chunk reached.

Two CPU economies, off by default (the paper's setting): ``dense_stride`` s > 1 sends only every
s-th pixel in x and y through the network and gives the others the displacement of their grid
neighbours (bilinear in the image times a 3D proximity weight, so it does not cross depth edges);
``max_guidance`` sends a random subset of X_s. ``ggpt bench refine`` runs with s = 6 and 30k (about 130k network
points for 8 views of 518x388; docs/decisions.md#bench-refine-economies).

Memory, beyond the inputs, for N views of H x W, P = N H W / s^2 network pixels and M' guidance
points: the output, 16 N H W bytes (points, written into the aligned prior at s = 1, and ``conf``),
12 (P + M') for the points sorted along x (``patches.SortedPoints``), 36 P for the running overlap
averages (``OverlapAverage``), at s > 1 45 P for the network pixels' inputs and their grid
(12 N H W more for an output copy when the caller passed ``dense``), and one batch of chunks at a
time (at most ``max_batch_points`` points: their indices, the network input and the network's
activations). At s = 1, 100 views of 518 x 388: 1.3 GB plus a batch. The chunks are made lazily
(``patches.iter_inference_chunks``) and averaged as their predictions arrive, so no list of every
chunk's indices and predictions (24 bytes per point and chunk that holds it) is kept.

The network is any callable ``net(coords, is_guidance, link, has_link, offsets) -> (x_hat, conf)``
on the concatenated points of B chunks (coords (P, 3) in each chunk's unit cube, offsets (B,)
cumulative counts); x_hat (P, 3) is in the same unit cubes, conf (P,) >= 1.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

import torch
from torch import Tensor

from ggpt.geometry.align import apply_sim3
from ggpt.refine.align import align_prior_to_sfm, robust_umeyama, transform_maps
from ggpt.refine.patches import Chunk, ChunkInput, PatchConfig, chunk_half_width, chunk_input, denormalize, \
    iter_inference_chunks, normalize, scene_std, training_chunk
from ggpt.refine.upsample import joint_bilateral_upsample
from ggpt.types import Prior, Reconstruction, SfMResult

Net = Callable[[Tensor, Tensor, Tensor, Tensor, Tensor], tuple[Tensor, Tensor]]
INPUTS = ("prior", "baseline")
GGPT_METHODS = {"prior": "ggpt", "baseline": "ggpt_baseline"}  # the refiner name of the network on each input
MERGE_BLOCK = 1 << 20  # dense points whose averaged prediction is written back at a time


@dataclass
class GGPTRefineConfig:
    """Inference settings (patching from the paper; batching is this machine's choice)."""

    patches: PatchConfig = field(default_factory=PatchConfig)
    max_batch_points: int = 400_000  # points per network call (several small chunks share a call)
    max_batch_chunks: int = 24  # chunks per network call (the paper's training batch)
    dense_stride: int = 1  # 1: every pixel goes through the network (the paper); s > 1: only every s-th pixel
    #   in x and y, the others get the displacement of their grid neighbours (joint bilateral in 3D,
    #   see ``upsample``), a CPU economy
    max_guidance: int | None = None  # None: all of X_s (the paper); else a random subset of this size, a CPU economy
    upsample_sigma_frac: float = 0.02  # 3D range σ of that upsampling, as a fraction of R = 3 std(X_s)
    seed: int = 0  # anchor sampling
    device: str = "cpu"
    input: str = "prior"  # the dense points the network refines: "prior" (X_d aligned to X_s, the paper) or
    #   "baseline" (the classical baseline's output, ``refine.baseline``; the network learns a residual on it)

    def __post_init__(self) -> None:
        if self.input not in INPUTS:
            raise ValueError(f"GGPTRefineConfig.input must be one of {INPUTS}, got {self.input!r}")
        if self.dense_stride < 1:
            raise ValueError(f"GGPTRefineConfig.dense_stride must be >= 1, got {self.dense_stride}")


class OverlapAverage:
    """Running sums of the predictions of every dense point over the chunks that hold it.

    Memory: 36 bytes per dense point (float64 sums of x_hat (P, 3) and of the confidence, int32
    counts); chunks are added as their predictions arrive and need not be kept.
    """

    def __init__(self, num_points: int) -> None:
        self.total = torch.zeros(num_points, 3, dtype=torch.float64)
        self.csum = torch.zeros(num_points, dtype=torch.float64)
        self.count = torch.zeros(num_points, dtype=torch.int32)

    def add(self, chunks: list[Chunk], preds: list[Tensor], conf: list[Tensor] | None = None) -> None:
        """Add ``preds[b]`` (Pd_b, 3) and ``conf[b]`` (Pd_b,) for ``chunks[b].dense_idx``."""
        for b, (ch, p) in enumerate(zip(chunks, preds)):
            self.total.index_add_(0, ch.dense_idx, p.double())
            self.count.index_add_(0, ch.dense_idx, torch.ones_like(ch.dense_idx, dtype=torch.int32))
            if conf is not None:
                self.csum.index_add_(0, ch.dense_idx, conf[b].double())

    def mean(self, lo: int = 0, hi: int | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """Points lo:hi: (k, 3) mean predictions (zero where count is 0), (k,) mean confidence, (k,) long counts."""
        count = self.count[lo:hi]
        den = count.clamp_min(1).double()
        return (self.total[lo:hi] / den[:, None]).float(), (self.csum[lo:hi] / den).float(), count.long()


def iter_batches(chunks: Iterable[Chunk], max_points: int, max_chunks: int) -> Iterator[list[Chunk]]:
    """Greedy consecutive groups of chunks with at most ``max_points`` points (or one chunk) and
    ``max_chunks``, made as the chunks arrive."""
    cur: list[Chunk] = []
    n = 0
    for ch in chunks:
        if cur and (n + ch.num_points > max_points or len(cur) >= max_chunks):
            yield cur
            cur, n = [], 0
        cur.append(ch)
        n += ch.num_points
    if cur:
        yield cur


def run_batch(net: Net, group: list[Chunk], dense: Tensor, links: Tensor, has_link: Tensor, guide: Tensor,
              config: GGPTRefineConfig = GGPTRefineConfig()) -> tuple[list[Tensor], list[Tensor]]:
    """One network call on a group of chunks: per chunk, (Pd, 3) positions in X_s's frame and (Pd,) confidence."""
    inp = chunk_input(group, dense, links, has_link, guide)
    x_hat, conf = _call(net, inp, config.device)
    preds, confs = [], []
    start = 0
    for ch, end in zip(group, inp.offsets.tolist()):
        nd = ch.dense_idx.numel()
        preds.append(denormalize(x_hat[start:start + nd].cpu().float(), ch))
        confs.append(conf[start:start + nd].cpu().float())
        start = end
    return preds, confs


def _call(net: Net, inp: ChunkInput, device: str) -> tuple[Tensor, Tensor]:
    dev = torch.device(device)
    with torch.no_grad():
        x_hat, conf = net(inp.coords.to(dev), inp.is_guidance.to(dev), inp.link.to(dev), inp.has_link.to(dev),
                          inp.offsets.to(dev))
    p = inp.coords.shape[0]
    if x_hat.shape != (p, 3) or conf.reshape(-1).shape != (p,):
        raise ValueError(f"GGPT network returned x_hat {tuple(x_hat.shape)} and conf {tuple(conf.shape)}; "
                         f"expected ({p}, 3) and ({p},)")
    if not bool(torch.isfinite(x_hat).all()):
        raise ValueError("GGPT network returned non-finite x_hat")
    return x_hat, conf.reshape(-1)


def refine_ggpt(prior: Prior, sfm: SfMResult, net: Net, config: GGPTRefineConfig = GGPTRefineConfig(),
                colors: Tensor | None = None, dense: Tensor | None = None) -> Reconstruction:
    """Refine a prior with a GGPT network over patches.

    Args:
        prior: X_d (N, H, W, 3).
        sfm: X_s, its guidance map and mask, and cameras (in X_s's frame).
        net: the network (see the module docstring); put it in eval mode before calling.
        colors: (N, H, W, 3) RGB for the output, mid-grey if None.
        dense: (N, H, W, 3) the input points if already computed (``dense_input(prior, sfm, config.input)``).
    Returns:
        a Reconstruction in X_s's frame with the SfM cameras; ``conf`` is the mean network confidence
        (>= 1) where a chunk reached and 0 where the input (aligned prior, or the baseline's output with
        ``config.input == "baseline"``) was kept. An untrained network (zero last layer) returns its input.
    """
    n, h, w, _ = prior.points.shape
    own = dense is None
    aligned = dense_input(prior, sfm, config.input) if own else dense
    if aligned.shape != prior.points.shape:
        raise ValueError(f"refine_ggpt: dense input {tuple(aligned.shape)} must match the prior "
                         f"{tuple(prior.points.shape)}")
    if config.dense_stride == 1:  # every pixel: views, no copies
        idx = None
        dense_pts, links = aligned.reshape(-1, 3), sfm.guidance.reshape(-1, 3)
        has_link = sfm.guidance_mask.reshape(-1)
    else:
        idx = network_pixels(n, h, w, config.dense_stride).reshape(-1).nonzero()[:, 0]
        dense_pts = aligned.reshape(-1, 3)[idx]
        links = sfm.guidance.reshape(-1, 3)[idx]
        has_link = sfm.guidance_mask.reshape(-1)[idx]
    gen = torch.Generator().manual_seed(config.seed)
    guide = sfm.points
    if config.max_guidance is not None and guide.shape[0] > config.max_guidance:
        guide = guide[torch.randperm(guide.shape[0], generator=gen)[:config.max_guidance]]
    acc = OverlapAverage(dense_pts.shape[0])
    for group in iter_batches(iter_inference_chunks(dense_pts, guide, config.patches, gen), config.max_batch_points,
                              config.max_batch_chunks):
        acc.add(group, *run_batch(net, group, dense_pts, links, has_link, guide, config))
    grid_input = aligned[:, ::config.dense_stride, ::config.dense_stride].clone() if idx is not None else None
    # the input becomes the output when this call made it (no caller holds it); off the network's
    # grid it still holds the input when the off-grid pixels are filled
    out = aligned.reshape(-1, 3) if own else aligned.reshape(-1, 3).clone()
    out_conf = torch.zeros(n * h * w)
    for lo in range(0, dense_pts.shape[0], MERGE_BLOCK):
        mean, conf, count = acc.mean(lo, lo + MERGE_BLOCK)
        reached = count > 0
        where = lo + reached.nonzero()[:, 0] if idx is None else idx[lo:lo + MERGE_BLOCK][reached]
        out[where] = mean[reached]
        out_conf[where] = conf[reached]
    del acc
    out, out_conf = out.reshape(n, h, w, 3), out_conf.reshape(n, h, w)
    if config.dense_stride > 1:
        sigma = config.upsample_sigma_frac * 3.0 * scene_std(sfm.points)
        proc = network_pixels(n, h, w, config.dense_stride)
        _fill_off_grid(aligned, grid_input, out, out_conf, proc, config.dense_stride, sigma)
    colors = torch.full((n, h, w, 3), 0.5) if colors is None else colors
    return Reconstruction(out, out_conf, sfm.cameras, colors, method=GGPT_METHODS[config.input])


def dense_input(prior: Prior, sfm: SfMResult, mode: str = "prior") -> Tensor:
    """(N, H, W, 3) dense points the network refines, in X_s's frame.

    "prior": X_d aligned to X_s (trimmed Umeyama over linked pixels); "baseline": the classical
    baseline's refinement of the prior under X_s (``refine.baseline``).
    """
    if mode == "prior":
        return transform_maps(align_prior_to_sfm(prior.points, sfm), prior.points)
    if mode == "baseline":
        from ggpt.refine.baseline import BaselineConfig, refine_baseline

        return refine_baseline(prior, sfm, BaselineConfig()).points
    raise ValueError(f"dense_input: mode must be one of {INPUTS}, got {mode!r}")


def network_pixels(n: int, h: int, w: int, stride: int) -> Tensor:
    """(N, H, W) bool: the pixels that go through the network, every ``stride``-th in x and y."""
    grid = torch.zeros(h, w, dtype=torch.bool)
    grid[::stride, ::stride] = True
    return grid.expand(n, h, w).clone()


def _fill_off_grid(aligned: Tensor, grid_input: Tensor, out: Tensor, conf: Tensor, proc: Tensor, stride: int,
                   sigma: float) -> None:
    """Give the pixels that skipped the network the displacement and confidence of their grid neighbours, in place.

    Only grid pixels that a chunk reached vote; a pixel whose neighbours were mostly not reached
    (vote share below 1/2) keeps the aligned prior.

    Args:
        aligned: (N, H, W, 3) the input points; only its off-grid pixels are read (it may be ``out``).
        grid_input: (N, h, w, 3) the input points on the grid (``aligned[:, ::stride, ::stride]`` before
            the network's outputs were written).
        out, conf: (N, H, W, 3) and (N, H, W) with the network's outputs on the grid; off-grid pixels are filled.
        proc: (N, H, W) bool, the grid pixels.
    """
    for i in range(out.shape[0]):
        grid_pts = grid_input[i]
        hit = (conf[i, ::stride, ::stride] > 0).float()[..., None]
        delta = out[i, ::stride, ::stride] - grid_pts
        vals = torch.cat([delta * hit, hit, conf[i, ::stride, ::stride, None] * hit], dim=-1)
        # the 3D weights of grid pixels (whose ``aligned`` may already be outputs) are never used: only
        # off-grid pixels are filled
        up = joint_bilateral_upsample(vals, grid_pts, aligned[i], stride, sigma)
        share = up[..., 3]
        fill = ~proc[i] & (share > 0.5)
        safe = share.clamp_min(1e-6)
        out[i][fill] = aligned[i][fill] + (up[..., :3] / safe[..., None])[fill]
        conf[i][fill] = (up[..., 4] / safe)[fill]


@dataclass
class TrainingSample:
    """One training chunk: the network input and the per-point targets.

    Attributes:
        coords, is_guidance, link, has_link: as in ``ChunkInput`` for one chunk (dense then guidance points).
        target: (P, 3) ground truth in the chunk's unit cube (GT pre-aligned to X_s's frame); zero where invalid.
        valid: (P,) bool, points with ground truth (valid dense pixels; guidance points have none).
        half_width: the chunk's r, to bring unit-cube errors back to X_s's units.
    """

    coords: Tensor
    is_guidance: Tensor
    link: Tensor
    has_link: Tensor
    target: Tensor
    valid: Tensor
    half_width: float


def make_training_sample(prior: Prior, sfm: SfMResult, gt_points: Tensor, valid: Tensor,
                         generator: torch.Generator | None = None,
                         config: PatchConfig = PatchConfig()) -> TrainingSample | None:
    """One random training chunk of a scene, or None when no chunk has enough guidance points.

    X_d is aligned to X_s (trimmed Umeyama over linked pixels); the ground truth is aligned to X_s's
    frame the same way, by the similarity of the GT points at valid linked pixels onto their links.

    Args:
        prior: X_d (N, H, W, 3).
        sfm: X_s and its guidance map.
        gt_points: (N, H, W, 3) metric ground-truth points; valid: (N, H, W) bool.
    """
    if gt_points.shape != prior.points.shape or valid.shape != prior.points.shape[:3]:
        raise ValueError(f"make_training_sample: gt_points {tuple(gt_points.shape)} and valid {tuple(valid.shape)} "
                         f"must match the prior's {tuple(prior.points.shape)}")
    dense = apply_sim3(align_prior_to_sfm(prior.points, sfm), prior.points).reshape(-1, 3)
    both = valid & sfm.guidance_mask
    if int(both.sum()) < 3:
        return None
    gt = apply_sim3(robust_umeyama(gt_points[both], sfm.guidance[both]), gt_points).reshape(-1, 3)
    links = sfm.guidance.reshape(-1, 3)
    has_link = sfm.guidance_mask.reshape(-1)
    chunk = training_chunk(dense, sfm.points, config, generator)
    if chunk is None:
        return None
    inp = chunk_input([chunk], dense, links, has_link, sfm.points)
    ng = chunk.guide_idx.numel()
    v = torch.cat([valid.reshape(-1)[chunk.dense_idx], torch.zeros(ng, dtype=torch.bool)])
    target = torch.cat([normalize(gt[chunk.dense_idx], chunk), torch.zeros(ng, 3)])
    target = torch.where(v[:, None], target, 0.0)
    return TrainingSample(inp.coords, inp.is_guidance, inp.link, inp.has_link, target, v, chunk.half_width)


@dataclass
class PreparedScene:
    """A training scene aligned once, on a pixel grid, ready for cheap chunk sampling.

    Everything is in X_s's frame. ``dense`` holds one (N, h, w, 3) map per input mode (the aligned
    prior, and the baseline's output when prepared), on the grid of every ``grid_stride``-th pixel
    in x and y of the working image (pixel (0, 0) top-left is on the grid).

    Attributes:
        dense: mode -> (N, h, w, 3) input points.
        gt: (N, h, w, 3) ground truth brought into X_s's frame (similarity of the GT at valid
            linked pixels onto their links, trimmed Umeyama); read where ``valid``.
        valid: (N, h, w) bool, pixels with ground truth.
        link: (N, h, w, 3) x_{d->s}; zero where not ``has_link``.
        has_link: (N, h, w) bool.
        guide: (M, 3) X_s (possibly a random subset of the full cloud, see ``num_guide_full``).
        num_guide_full: M of the full cloud, to reproduce the inference guidance share.
        grid_stride: the stride of the stored grid.
        name: where it came from (for messages).
    """

    dense: dict[str, Tensor]
    gt: Tensor
    valid: Tensor
    link: Tensor
    has_link: Tensor
    guide: Tensor
    num_guide_full: int
    grid_stride: int = 1
    name: str = ""

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("dense", "gt", "valid", "link", "has_link", "guide", "num_guide_full",
                                              "grid_stride", "name")}


def prepare_training_scene(prior: Prior, sfm: SfMResult, gt_points: Tensor, valid: Tensor,
                           modes: tuple[str, ...] = ("prior",), grid_stride: int = 1, max_guide: int | None = None,
                           name: str = "", seed: int = 0) -> PreparedScene | None:
    """Align a scene once for training (None when fewer than 3 valid linked pixels tie GT to X_s).

    Args:
        prior: X_d (N, H, W, 3); sfm: X_s and its guidance map (same N, H, W).
        gt_points: (N, H, W, 3) metric ground-truth points; valid: (N, H, W) bool.
        modes: input modes to prepare ("prior", "baseline"; see ``dense_input``).
        grid_stride: keep every s-th pixel in x and y (the sampler subsamples further).
        max_guide: keep at most this many X_s points (random), None for all.
    """
    if gt_points.shape != prior.points.shape or valid.shape != prior.points.shape[:3]:
        raise ValueError(f"prepare_training_scene{' ' + name if name else ''}: gt_points {tuple(gt_points.shape)} "
                         f"and valid {tuple(valid.shape)} must match the prior's {tuple(prior.points.shape)}")
    both = valid & sfm.guidance_mask
    if int(both.sum()) < 3:
        return None
    gt = apply_sim3(robust_umeyama(gt_points[both], sfm.guidance[both]), gt_points)
    s = grid_stride
    dense = {m: dense_input(prior, sfm, m)[:, ::s, ::s].contiguous() for m in modes}
    guide = sfm.points
    if max_guide is not None and guide.shape[0] > max_guide:
        g = torch.Generator().manual_seed(seed)
        guide = guide[torch.randperm(guide.shape[0], generator=g)[:max_guide]]
    has = sfm.guidance_mask[:, ::s, ::s].contiguous()
    return PreparedScene(dense, torch.where(valid[..., None], gt, 0.0)[:, ::s, ::s].contiguous(),
                         valid[:, ::s, ::s].contiguous(), torch.where(has[..., None], sfm.guidance[:, ::s, ::s], 0.0),
                         has, guide.clone(), int(sfm.points.shape[0]), s, name)


@dataclass
class TrainingBatch:
    """B training chunks concatenated as the network takes them (``ChunkInput`` plus targets).

    Attributes:
        coords, is_guidance, link, has_link, offsets: the network input (see ``ChunkInput``).
        target: (P, 3) ground truth in each chunk's unit cube; zero where not ``valid``.
        valid: (P,) bool, dense points with ground truth (guidance points have none).
        scale: (P,) float, each point's chunk half-width r over the scene's nominal half-width
            (1 unless the chunk shrank): multiplying unit-cube errors by it measures them in units
            of the scene's nominal chunk (2 x 0.2 x 3 std(X_s)), whatever the chunk's size and the
            prior's units.
        half_width: (B,) r of each chunk in X_s's units.
        center: (B, 3) each chunk's centre (its X_s anchor), so ``u * 2 r + (c - r)`` is in X_s's frame.
        phase: (B, 2) long, the (y, x) phase of the dense-stride grid each chunk's pixels came from.
    """

    coords: Tensor
    is_guidance: Tensor
    link: Tensor
    has_link: Tensor
    offsets: Tensor
    target: Tensor
    valid: Tensor
    scale: Tensor
    half_width: Tensor
    center: Tensor
    phase: Tensor

    @property
    def num_points(self) -> int:
        return int(self.coords.shape[0])


def sample_training_chunk(scene: PreparedScene, mode: str, generator: torch.Generator,
                          config: PatchConfig = PatchConfig(), dense_stride: int = 6,
                          max_guidance: int | None = 30_000) -> TrainingBatch | None:
    """One random training chunk at the inference density, or None when no anchor qualifies.

    Dense points are the pixels of one random phase of the ``dense_stride`` grid (as ``refine_ggpt``
    with that stride sends through the network); guidance points are a random subset of X_s of the
    share inference keeps (``max_guidance`` of the full cloud). The anchor is a random X_s point
    (``patches.training_chunk``).

    Args:
        scene: a ``PreparedScene``; ``dense_stride`` must be a multiple of its ``grid_stride``.
        mode: which input ("prior" or "baseline"); must be prepared.
    """
    if mode not in scene.dense:
        raise ValueError(f"sample_training_chunk: {scene.name or 'scene'} has no {mode!r} input "
                         f"(prepared: {sorted(scene.dense)})")
    if dense_stride % scene.grid_stride:
        raise ValueError(f"sample_training_chunk: dense stride {dense_stride} is not a multiple of the scene's grid "
                         f"stride {scene.grid_stride}")
    k = dense_stride // scene.grid_stride
    py, px = (int(v) for v in torch.randint(k, (2,), generator=generator))
    sl = (slice(None), slice(py, None, k), slice(px, None, k))
    dense = scene.dense[mode][sl].reshape(-1, 3)
    gt, valid = scene.gt[sl].reshape(-1, 3), scene.valid[sl].reshape(-1)
    link, has = scene.link[sl].reshape(-1, 3), scene.has_link[sl].reshape(-1)
    guide = scene.guide
    keep = scene.num_guide_full if max_guidance is None else min(scene.num_guide_full, max_guidance)
    share = keep / scene.num_guide_full
    m = max(1, round(share * guide.shape[0]))
    if m < guide.shape[0]:
        guide = guide[torch.randperm(guide.shape[0], generator=generator)[:m]]
    chunk = training_chunk(dense, guide, config, generator)
    if chunk is None:
        return None
    inp = chunk_input([chunk], dense, link, has, guide)
    ng = chunk.guide_idx.numel()
    v = torch.cat([valid[chunk.dense_idx], torch.zeros(ng, dtype=torch.bool)])
    target = torch.cat([normalize(gt[chunk.dense_idx], chunk), torch.zeros(ng, 3)])
    target = torch.where(v[:, None], target, 0.0)
    nominal = chunk_half_width(guide, config)
    scale = torch.full((inp.coords.shape[0],), chunk.half_width / nominal)
    return TrainingBatch(inp.coords, inp.is_guidance, inp.link, inp.has_link, inp.offsets, target.float(), v,
                         scale, torch.tensor([chunk.half_width]), chunk.center[None].float(),
                         torch.tensor([[py * scene.grid_stride, px * scene.grid_stride]]))


def collate(batches: list[TrainingBatch]) -> TrainingBatch:
    """Concatenate single- or multi-chunk batches into one (offsets shifted)."""
    if not batches:
        raise ValueError("collate: no batches")
    offsets, base = [], 0
    for b in batches:
        offsets.append(b.offsets + base)
        base += b.num_points
    cat = {k: torch.cat([getattr(b, k) for b in batches]) for k in
           ("coords", "is_guidance", "link", "has_link", "target", "valid", "scale", "half_width", "center", "phase")}
    return TrainingBatch(offsets=torch.cat(offsets), **cat)
