"""Serialized patch attention against naive softmax attention computed patch by patch."""

import math

import pytest
import torch

from ggpt.model.attention import SerializedAttention, build_patch_index


def naive_patch_attention(attn: SerializedAttention, feat, order, offset, k):
    """Loop over elements and windows: [0, K), [K, 2K), ..., and the last K points for the rest."""
    n_total, c = feat.shape
    h = attn.num_heads
    d = c // h
    out = torch.full((n_total, c), float("nan"))
    start = 0
    for end in offset.tolist():
        seq = order[start:end]
        n = end - start
        done = 0
        while done < n:
            lo = min(done, n - k)
            window = seq[lo:lo + k]
            qkv = attn.qkv(feat[window]).view(k, 3, h, d)
            q, key, v = qkv[:, 0], qkv[:, 1], qkv[:, 2]
            for head in range(h):
                logits = q[:, head] @ key[:, head].T / math.sqrt(d)
                weights = torch.exp(logits - logits.max(dim=1, keepdim=True).values)
                weights = weights / weights.sum(dim=1, keepdim=True)
                res = weights @ v[:, head]
                fresh = torch.arange(lo, lo + k) >= done
                out[window[fresh], head * d:(head + 1) * d] = res[fresh]
            done = lo + k
        start = end
    return attn.proj(out)


@pytest.mark.parametrize("counts,patch_size", [([70, 33, 128], 16), ([64, 64], 16), ([10, 300], 32), ([5], 8)])
def test_patch_attention_matches_naive(counts, patch_size):
    torch.manual_seed(1)
    c, h = 24, 3
    offset = torch.tensor(counts).cumsum(0)
    n = int(offset[-1])
    feat = torch.randn(n, c)
    # A serialization order: a random permutation inside each batch element, elements in sequence.
    order = torch.cat([torch.randperm(cnt) + s for cnt, s in zip(counts, [0] + offset[:-1].tolist())])
    attn = SerializedAttention(c, h).eval()
    patches = build_patch_index(order, offset, patch_size)
    assert patches.patch_size == min(patch_size, min(counts))
    got = attn(feat, patches)
    expected = naive_patch_attention(attn, feat, order, offset, patches.patch_size)
    assert torch.allclose(got, expected, atol=1e-5)


def test_patches_hold_each_point_once_and_stay_in_their_element():
    counts = [37, 100, 16]
    offset = torch.tensor(counts).cumsum(0)
    order = torch.cat([torch.randperm(37), torch.randperm(100) + 37, torch.randperm(16) + 137])
    p = build_patch_index(order, offset, 16)
    slots = p.gather.view(-1, p.patch_size)
    batch = torch.repeat_interleave(torch.arange(3), torch.tensor(counts))
    assert slots.shape[0] == 3 + 7 + 1
    for patch in slots:
        assert len(set(patch.tolist())) == p.patch_size
        assert len(set(batch[patch].tolist())) == 1
    assert torch.equal(p.gather[p.restore], torch.arange(153))
