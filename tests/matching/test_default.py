import cv2
import numpy as np
import pytest
import torch

from ggpt.matching.default import FlowMatcher, FlowMatcherConfig, farneback_config

FLOWS = {"dis": FlowMatcherConfig, "farneback": farneback_config}

H, W = 64, 96


def _grid():
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float32)
    return np.stack([xs, ys], axis=-1)


def _homography_pair(texture, hom):
    """Image A, image B = A warped by ``hom`` (pixel u of A is at hom(u) in B), and the true warp."""
    a = texture(H, W)
    b = cv2.warpPerspective(a, hom, (W, H), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    p = np.concatenate([_grid(), np.ones((H, W, 1), np.float32)], axis=-1) @ hom.T
    return a, b, (p[..., :2] / p[..., 2:]).astype(np.float32)


SHIFT = np.array([[1, 0, 4.3], [0, 1, -2.6], [0, 0, 1]])
HOMOGRAPHY = np.array([[1.02, 0.03, 3.0], [-0.02, 0.99, 2.0], [1e-4, 5e-5, 1.0]])


@pytest.mark.parametrize("flow", FLOWS)
@pytest.mark.parametrize("hom", [SHIFT, HOMOGRAPHY], ids=["shift", "homography"])
@pytest.mark.parametrize("offset", [(0.0, 0.0), (20.0, 0.0), (-14.0, 14.0), (0.0, -20.0)])
def test_recovers_known_warp_from_an_initial_guess_20px_off(texture, flow, hom, offset):
    a, b, truth = _homography_pair(texture, hom)
    init = torch.from_numpy(truth + np.float32(offset))
    out = FlowMatcher(FLOWS[flow]()).match(torch.from_numpy(a), torch.from_numpy(b), init)
    err = np.linalg.norm(out.warp.numpy() - truth, axis=-1)
    confident = out.certainty.numpy() > 0.1
    assert confident.mean() > 0.8
    assert err[confident].max() < 1.0  # Farneback's 45 px windows are wide for a 64 x 96 image
    assert np.median(err[8:-8, 8:-8]) < 0.1


@pytest.mark.parametrize("flow", FLOWS)
def test_identical_views_give_identity_warp_without_nan(texture, flow):
    a = torch.from_numpy(texture(H, W))
    out = FlowMatcher(FLOWS[flow]()).match(a, a.clone(), None)
    assert torch.isfinite(out.warp).all() and torch.isfinite(out.certainty).all()
    assert (out.warp - torch.from_numpy(_grid())).abs().max() < 0.05
    assert out.certainty.mean() > 0.9


@pytest.mark.parametrize("flow", FLOWS)
def test_flat_image_has_no_certainty(flow):
    flat = torch.full((H, W, 3), 0.5)
    out = FlowMatcher(FLOWS[flow]()).match(flat, flat, None)
    assert torch.isfinite(out.warp).all()
    assert out.certainty.max() < 0.1


@pytest.mark.parametrize("flow", FLOWS)
def test_certainty_is_low_where_images_disagree(texture, flow):
    a = texture(H, W, seed=1)
    b = texture(H, W, seed=2)
    out = FlowMatcher(FLOWS[flow]()).match(torch.from_numpy(a), torch.from_numpy(b), None)
    assert (out.certainty > 0.1).float().mean() < 0.1


def test_unknown_flow_is_refused():
    with pytest.raises(ValueError, match="farneback"):
        FlowMatcher(FlowMatcherConfig(flow="lucas-kanade"))


def test_contrast_normalisation_ignores_gain_and_offset_and_keeps_faint_texture(texture):
    from ggpt.matching.photometric import enhance, to_gray

    gray = to_gray(texture(H, W))
    faint = 0.5 + 0.01 * (gray - gray.mean())  # a 1 % contrast copy, like a painted wall
    a = enhance(gray, 1.0, 8.0, 1e-4).astype(np.float32)
    b = enhance(0.3 + 0.7 * gray, 1.0, 8.0, 1e-4).astype(np.float32)
    c = enhance(faint, 1.0, 8.0, 1e-4).astype(np.float32)
    assert np.abs(a - b).max() <= 1.0  # uint8 rounding only
    assert np.corrcoef(a.ravel(), c.ravel())[0, 1] > 0.99
    flat = enhance(np.full((H, W), 0.5, np.float32), 1.0, 8.0, 0.002)
    assert (flat == 128).all()  # no texture is invented where there is none


def _shifted_pair(texture, shift, h=192, w=256):
    """Image i, image k = i moved by ``shift`` (pixel u of i is at u + shift in k), and the identity warp."""
    a = texture(h, w)[..., 0]
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    b = cv2.remap(a, xs - np.float32(shift[0]), ys - np.float32(shift[1]), cv2.INTER_LINEAR,
                  borderMode=cv2.BORDER_REFLECT)
    return a, b, np.stack([xs, ys], axis=-1)


def _exhaustive_shift(a, b, warp, max_shift):
    """Slow twin of ``ncc_shift``: every even shift at half resolution, NCC over all inside pixels."""
    from ggpt.matching.default import _band

    a2, b2 = _band(a, 2), _band(b, 2)
    p = cv2.resize(warp, a2.shape[::-1], interpolation=cv2.INTER_NEAREST) / 2
    best, arg = -2.0, None
    for dy in range(-max_shift // 2, max_shift // 2 + 1):
        for dx in range(-max_shift // 2, max_shift // 2 + 1):
            q = p + np.float32([dx, dy])
            inside = (q[..., 0] >= 0) & (q[..., 0] <= a2.shape[1] - 1) & (q[..., 1] >= 0) & (q[..., 1] <= a2.shape[0] - 1)
            y = cv2.remap(b2, q[..., 0], q[..., 1], cv2.INTER_LINEAR)[inside]
            x = a2[inside]
            c = np.corrcoef(x, y)[0, 1]
            if c > best:
                best, arg = c, (2 * dx, 2 * dy)
    return np.array(arg, np.float32)


@pytest.mark.parametrize("shift", [(14.0, -22.0), (-40.0, 6.0), (30.0, 30.0)])
def test_ncc_shift_finds_a_global_offset_far_beyond_a_flows_reach(texture, shift):
    from ggpt.matching.default import ncc_shift

    a, b, warp = _shifted_pair(texture, shift)
    found, before, after = ncc_shift(a, b, warp, max_shift=48)
    np.testing.assert_allclose(found, shift, atol=1.0)
    assert after > before + 0.3
    np.testing.assert_allclose(found, _exhaustive_shift(a, b, warp, 48), atol=2.0)


def test_ncc_shift_leaves_an_aligned_warp_alone(texture):
    from ggpt.matching.default import ncc_shift

    a, b, warp = _shifted_pair(texture, (0.0, 0.0))
    found, before, after = ncc_shift(a, b, warp)
    assert np.all(found == 0) and before > 0.99


@pytest.mark.parametrize("flow", FLOWS)
def test_ncc_start_lets_the_flow_capture_a_40px_error(texture, flow):
    a, b, truth = _shifted_pair(texture, (4.0, -3.0))
    init = torch.from_numpy(truth + np.float32([4.0, -3.0]) + np.float32([-36.0, 22.0]))  # the truth 42 px away
    cfg = FLOWS[flow]()
    cfg.shift_search = "ncc"
    rgb = [torch.from_numpy(np.repeat(x[..., None], 3, -1)) for x in (a, b)]
    out = FlowMatcher(cfg).match(*rgb, init)
    err = np.linalg.norm(out.warp.numpy() - (truth + np.float32([4.0, -3.0])), axis=-1)
    assert np.median(err[24:-24, 24:-24]) < 0.2


def test_unknown_shift_search_is_refused():
    with pytest.raises(ValueError, match="shift_search"):
        FlowMatcher(FlowMatcherConfig(shift_search="fft"))
