"""Multi-view tracks from dense pairwise matches.

A track anchored at (i, u, v) is the anchor pixel (u, v) of view i plus T[i, k, v, u] in every
view k matched to view i where the mask holds (paper Sec. 3.1, V^j = {k | M[i, k, u, v] = 1}).
Matches are stored per matched pair (``ggpt.types.Matches``); a track is (N, 2) pixels + (N,)
flags, so M tracks cost M N 9 bytes (``view_tracks`` keeps only the anchor's matched views).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ggpt.types import Matches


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


def _rows_by_view(anchor_view: Tensor, n: int) -> list[Tensor]:
    """Indices of the anchors in each of the N views."""
    order = torch.argsort(anchor_view, stable=True)
    counts = torch.bincount(anchor_view, minlength=n).tolist()
    return list(torch.split(order, counts))


def tracks_from_anchors(matches: Matches, mask: Tensor, anchor_view: Tensor, anchor_pixel: Tensor) -> Tracks:
    """Gather the tracks of given anchors through the matched pairs.

    Args:
        matches: P matched ordered pairs of N views (``ggpt.types.Matches``).
        mask: (P, H, W) bool, which matches to use (M_BA or M_DLT).
        anchor_view: (M,) long view of each anchor.
        anchor_pixel: (M, 2) long (u, v) of each anchor.
    Returns:
        Tracks with pixels (M, N, 2) and visible (M, N); views not matched to the anchor's view
        are not visible (their pixels are -1).
    """
    n, m = matches.num_views, len(anchor_view)
    pixels = torch.full((m, n, 2), -1.0, dtype=matches.warp.dtype)
    visible = torch.zeros(m, n, dtype=torch.bool)
    rows_of = _rows_by_view(anchor_view, n)
    for p, (i, k) in enumerate(matches.pairs.tolist()):
        rows = rows_of[i]
        if len(rows):
            u, v = anchor_pixel[rows, 0], anchor_pixel[rows, 1]
            pixels[rows, k] = matches.warp[p, v, u]
            visible[rows, k] = mask[p, v, u]
    rows = torch.arange(m)
    pixels[rows, anchor_view] = anchor_pixel.to(pixels.dtype)
    visible[rows, anchor_view] = True
    return Tracks(pixels, visible, anchor_view, anchor_pixel)


def matched_pixels(matches: Matches, mask: Tensor, view: int) -> Tensor:
    """(P', 2) long (u, v) pixels of ``view`` matched (under ``mask``) to at least one other view."""
    _, ps = matches.outgoing(view)
    any_ = torch.zeros(matches.height, matches.width, dtype=torch.bool)
    for p in ps:
        any_ |= mask[p]
    v, u = torch.nonzero(any_, as_tuple=True)
    return torch.stack([u, v], dim=1)


def view_tracks(matches: Matches, mask: Tensor, view: int) -> tuple[Tracks, list[int]]:
    """All tracks anchored in ``view`` at pixels with at least one other observation (the DLT set).

    Returns:
        Tracks over the L local views (``view`` first, then the views it was matched to), so that
        their cost does not grow with N, and the global indices of those L views.
    """
    ks, ps = matches.outgoing(view)
    local = [view, *ks]
    pix = matched_pixels(matches, mask, view)
    m = len(pix)
    pixels = torch.full((m, len(local), 2), -1.0, dtype=matches.warp.dtype)
    visible = torch.zeros(m, len(local), dtype=torch.bool)
    u, v = pix[:, 0], pix[:, 1]
    for j, p in enumerate(ps, start=1):
        pixels[:, j] = matches.warp[p, v, u]
        visible[:, j] = mask[p, v, u]
    pixels[:, 0] = pix.to(pixels.dtype)
    visible[:, 0] = True
    return Tracks(pixels, visible, torch.zeros(m, dtype=torch.long), pix), local


def chain_tracks(tracks: Tracks, matches: Matches, mask: Tensor, hops: int = 1, agree_px: float = 1.5,
                 views: list[int] | None = None, targets: Tensor | None = None) -> Tracks:
    """Extend tracks to the views they reach through the views they are already seen in.

    A track seen at p_k in view k is proposed at T[k, l](p_k) (bilinear) in every view l it is not
    seen in where M[k, l] holds at p_k's nearest pixel. A view reached through several observed
    views is accepted only when the proposals agree to ``agree_px`` (root mean square about their
    mean, which is taken); one proposal is accepted as it is (two trusted links in a row). Direct
    observations are never replaced. ``hops`` rounds reach views further along the chain.

    Args:
        tracks: M tracks over N views, or over the views ``views`` (their global indices, one per
            column), so that a track costs its L columns and not N.
        matches: the matched pairs; mask: (P, H, W) bool, the trusted matches.
        targets: (L,) bool, the columns that may gain observations (default all).
    Returns:
        Tracks with the same anchors and more observations.
    """
    from ggpt.matching.cycle import sample_bilinear

    n, h, w = matches.num_views, matches.height, matches.width
    views = list(range(n)) if views is None else list(views)
    column = [-1] * n
    for c, k in enumerate(views):
        column[k] = c
    allowed = [True] * len(views) if targets is None else targets.tolist()
    pixels, visible = tracks.pixels.clone(), tracks.visible.clone()
    for _ in range(hops):
        total = torch.zeros_like(pixels, dtype=torch.float64)
        square = torch.zeros(pixels.shape[:2], dtype=torch.float64)
        count = torch.zeros(pixels.shape[:2], dtype=torch.long)
        for kc, k in enumerate(views):
            rows = torch.nonzero(visible[:, kc], as_tuple=True)[0]
            onward = [(column[l], p) for l, p in zip(*matches.outgoing(k)) if column[l] >= 0 and allowed[column[l]]]
            ls, ps = [c for c, _ in onward], [p for _, p in onward]
            if len(rows) == 0 or not ls:
                continue
            p = pixels[rows, kc]
            u = p[:, 0].round().long().clamp(0, w - 1)
            v = p[:, 1].round().long().clamp(0, h - 1)
            ok = mask[torch.tensor(ps)[:, None], v[None], u[None]].T & ~visible[rows][:, ls]  # (m, L): trusted
            # onward links to unseen views
            if not bool(ok.any()):
                continue
            field = matches.warp[ps]  # (L, H, W, 2): T[k, l] for the views l matched to k
            cand, inside = sample_bilinear(field, p[None, :, None, :].expand(len(ls), -1, -1, -1).contiguous())
            cand, inside = cand[:, :, 0].permute(1, 0, 2).double(), inside[:, :, 0].T  # (m, L, 2), (m, L)
            ok &= inside & torch.isfinite(cand).all(-1)
            cand = torch.where(ok[..., None], cand, torch.zeros_like(cand))
            r, c = rows[:, None], torch.tensor(ls)[None, :]
            total[r, c] += cand
            square[r, c] += cand.square().sum(-1)
            count[r, c] += ok.long()
        has = count > 0
        mean = total / count.clamp_min(1)[..., None]
        spread = (square / count.clamp_min(1) - mean.square().sum(-1)).clamp_min(0).sqrt()
        new = has & (spread <= agree_px) & ~visible
        if not bool(new.any()):
            break
        pixels = torch.where(new[..., None], mean.to(pixels.dtype), pixels)
        visible = visible | new
    return Tracks(pixels, visible, tracks.anchor_view, tracks.anchor_pixel)
