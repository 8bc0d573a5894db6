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
