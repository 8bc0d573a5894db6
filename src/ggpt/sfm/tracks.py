"""Multi-view tracks from dense pairwise matches.

A track anchored at (i, u, v) is the anchor pixel (u, v) of view i plus T[i, k, v, u] in every
view k where the mask holds (paper Sec. 3.1, V^j = {k | M[i, k, u, v] = 1}).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass
class Tracks:
    """M tracks over N views.

    Attributes:
        pixels: (M, N, 2) float (x, y) observation in every view (garbage where not visible).
        visible: (M, N) bool, which observations exist (the anchor view always does).
        anchor_view: (M,) long, the view i each track is anchored in.
        anchor_pixel: (M, 2) long (u, v) = (column, row) of the anchor in its view.
    """

    pixels: Tensor
    visible: Tensor
    anchor_view: Tensor
    anchor_pixel: Tensor

    def __len__(self) -> int:
        return self.pixels.shape[0]

    def subset(self, keep: Tensor) -> "Tracks":
        """The tracks selected by a (M,) bool mask or an index tensor."""
        return Tracks(self.pixels[keep], self.visible[keep], self.anchor_view[keep], self.anchor_pixel[keep])

    @property
    def num_views(self) -> Tensor:
        """(M,) long, observations per track."""
        return self.visible.sum(1)


def tracks_from_anchors(warp: Tensor, mask: Tensor, anchor_view: Tensor, anchor_pixel: Tensor) -> Tracks:
    """Gather the tracks of given anchors, vectorised.

    Args:
        warp: (N, N, H, W, 2) T[i, k, v, u] = pixel (x, y) in view k of pixel (u, v) of view i.
        mask: (N, N, H, W) bool, which matches to use (M_BA or M_DLT).
        anchor_view: (M,) long view of each anchor.
        anchor_pixel: (M, 2) long (u, v) of each anchor.
    Returns:
        Tracks with pixels (M, N, 2) and visible (M, N).
    """
    i, u, v = anchor_view, anchor_pixel[:, 0], anchor_pixel[:, 1]
    pixels = warp[i, :, v, u].clone()  # (M, N, 2): advanced indices first, the sliced view axis after
    visible = mask[i, :, v, u].clone()
    rows = torch.arange(len(i), device=i.device)
    pixels[rows, i] = anchor_pixel.to(pixels.dtype)
    visible[rows, i] = True
    return Tracks(pixels, visible, anchor_view, anchor_pixel)


def matched_pixels(mask: Tensor, view: int, min_other_views: int = 1) -> Tensor:
    """(P, 2) long (u, v) pixels of ``view`` matched (under ``mask``) to at least ``min_other_views`` views."""
    count = mask[view].sum(0)  # (H, W)
    v, u = torch.nonzero(count >= min_other_views, as_tuple=True)
    return torch.stack([u, v], dim=1)


def view_tracks(warp: Tensor, mask: Tensor, view: int) -> Tracks:
    """All tracks anchored in ``view`` at pixels with at least one other observation (the DLT set)."""
    pix = matched_pixels(mask, view)
    return tracks_from_anchors(warp, mask, torch.full((len(pix),), view, dtype=torch.long, device=pix.device), pix)


def chain_tracks(tracks: Tracks, warp: Tensor, mask: Tensor, hops: int = 1, agree_px: float = 1.5) -> Tracks:
    """Extend tracks to the views they reach through the views they are already seen in.

    A track seen at p_k in view k is proposed at T[k, l](p_k) (bilinear) in every view l it is not
    seen in where M[k, l] holds at p_k's nearest pixel. A view reached through several observed
    views is accepted only when the proposals agree to ``agree_px`` (root mean square about their
    mean, which is taken); one proposal is accepted as it is (two trusted links in a row). Direct
    observations are never replaced. ``hops`` rounds reach views further along the chain.

    Args:
        tracks: M tracks over N views.
        warp: (N, N, H, W, 2) dense warps; mask: (N, N, H, W) bool, the trusted matches.
    Returns:
        Tracks with the same anchors and more observations.
    """
    from ggpt.matching.cycle import sample_bilinear

    n, _, h, w = mask.shape
    pixels, visible = tracks.pixels.clone(), tracks.visible.clone()
    for _ in range(hops):
        total = torch.zeros_like(pixels, dtype=torch.float64)
        square = torch.zeros(pixels.shape[:2], dtype=torch.float64)
        count = torch.zeros(pixels.shape[:2], dtype=torch.long)
        for k in range(n):
            rows = torch.nonzero(visible[:, k], as_tuple=True)[0]
            if len(rows) == 0:
                continue
            p = pixels[rows, k]
            u = p[:, 0].round().long().clamp(0, w - 1)
            v = p[:, 1].round().long().clamp(0, h - 1)
            ok = mask[k, :, v, u].T & ~visible[rows]  # (m, N): trusted onward links to unseen views
            ok[:, k] = False
            if not bool(ok.any()):
                continue
            field = warp[k].permute(0, 1, 2, 3)  # (N, H, W, 2): T[k, l] for every l
            cand, inside = sample_bilinear(field, p[None, :, None, :].expand(n, -1, -1, -1).contiguous())
            cand, inside = cand[:, :, 0].permute(1, 0, 2).double(), inside[:, :, 0].T  # (m, N, 2), (m, N)
            ok &= inside & torch.isfinite(cand).all(-1)
            cand = torch.where(ok[..., None], cand, torch.zeros_like(cand))
            total[rows] += cand
            square[rows] += cand.square().sum(-1)
            count[rows] += ok.long()
        has = count > 0
        mean = total / count.clamp_min(1)[..., None]
        spread = (square / count.clamp_min(1) - mean.square().sum(-1)).clamp_min(0).sqrt()
        new = has & (spread <= agree_px) & ~visible
        if not bool(new.any()):
            break
        pixels = torch.where(new[..., None], mean.to(pixels.dtype), pixels)
        visible = visible | new
    return Tracks(pixels, visible, tracks.anchor_view, tracks.anchor_pixel)
