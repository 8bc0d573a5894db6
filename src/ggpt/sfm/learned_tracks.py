"""Multi-view tracks from learned sparse matches: BA anchors that wide baselines do not lose.

The verified matches of every pair (``ggpt.matching.learned.verified_matches``) are joined into
tracks by their keypoints (union-find); a track that reaches one view at two keypoints is
ambiguous and dropped. A fixed share of the tracks is held out of BA: their pairwise matches are
the acceptance test's independent evidence (``ggpt.sfm.acceptance.SparseEvidence``).
"""

from __future__ import annotations

import numpy as np
import torch

from ggpt.sfm.acceptance import SparseEvidence
from ggpt.sfm.tracks import Tracks


def join_tracks(matches: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]], n: int) -> Tracks:
    """Tracks over ``n`` views from pairwise matches {(a, b): (pixels in a, pixels in b)}.

    Keypoints are identified by their exact pixel in their view (matches of one matcher share them).
    Returns:
        Tracks with at least two views each; anchored at the lowest view, pixel rounded.
    """
    ids: dict[tuple[int, float, float], int] = {}
    parent: list[int] = []

    def node(view: int, p: np.ndarray) -> int:
        key = (view, float(p[0]), float(p[1]))
        if key not in ids:
            ids[key] = len(parent)
            parent.append(len(parent))
        return ids[key]

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for (a, b), (pa, pb) in sorted(matches.items()):
        for u, v in zip(pa, pb):
            ra, rb = find(node(a, u)), find(node(b, v))
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
    groups: dict[int, list[tuple[int, float, float]]] = {}
    for key, i in ids.items():
        groups.setdefault(find(i), []).append(key)
    rows = []
    for members in groups.values():
        views = [m[0] for m in members]
        if len(members) >= 2 and len(set(views)) == len(views):
            rows.append(sorted(members))
    m = len(rows)
    pixels = torch.full((m, n, 2), -1.0)
    visible = torch.zeros(m, n, dtype=torch.bool)
    anchor_view = torch.zeros(m, dtype=torch.long)
    anchor_pixel = torch.zeros(m, 2, dtype=torch.long)
    for r, members in enumerate(rows):
        for view, x, y in members:
            pixels[r, view] = torch.tensor([x, y])
            visible[r, view] = True
        anchor_view[r] = members[0][0]
        anchor_pixel[r] = torch.tensor([round(members[0][1]), round(members[0][2])])
    return Tracks(pixels, visible, anchor_view, anchor_pixel)


def split_held_out(tracks: Tracks, every: int) -> tuple[Tracks, Tracks]:
    """(tracks for BA, every ``every``-th track held out); ``every`` <= 0 holds none out."""
    held = torch.zeros(len(tracks), dtype=torch.bool)
    if every > 0:
        held[::every] = True
    return tracks.subset(~held), tracks.subset(held)


def evidence_from_tracks(tracks: Tracks, views: list[int]) -> SparseEvidence:
    """The pairwise matches (a < b, both in ``views``) that held-out tracks make."""
    out: dict[tuple[int, int], tuple[list, list]] = {}
    keep = set(views)
    vis = tracks.visible
    for r in range(len(tracks)):
        seen = [int(v) for v in torch.nonzero(vis[r]).ravel() if int(v) in keep]
        for i, a in enumerate(seen):
            for b in seen[i + 1:]:
                pa, pb = out.setdefault((a, b), ([], []))
                pa.append(tracks.pixels[r, a])
                pb.append(tracks.pixels[r, b])
    return SparseEvidence({k: (torch.stack(pa).double(), torch.stack(pb).double()) for k, (pa, pb) in out.items()})


def merge_tracks(a: Tracks, b: Tracks) -> Tracks:
    """The tracks of ``a`` followed by those of ``b`` (same views)."""
    return Tracks(torch.cat([a.pixels, b.pixels.to(a.pixels.dtype)]), torch.cat([a.visible, b.visible]),
                  torch.cat([a.anchor_view, b.anchor_view]), torch.cat([a.anchor_pixel, b.anchor_pixel]))


def sample_points(points: torch.Tensor, tracks: Tracks) -> torch.Tensor:
    """(M, 3) prior points (N, H, W, 3) at each track's anchor, bilinear at its exact pixel."""
    from ggpt.matching.cycle import sample_bilinear

    out = torch.empty(len(tracks), 3, dtype=points.dtype)
    for v in torch.unique(tracks.anchor_view).tolist():
        rows = tracks.anchor_view == v
        pix = tracks.pixels[rows, v].to(points.dtype)
        val, _ = sample_bilinear(points[v][None], pix[None, None])
        out[rows] = val[0, 0]
    return out
