"""Photometric degradations: deterministic per generator, each effect of the size it claims."""

import numpy as np
import pytest

from ggpt.synth.photometric import GAMMA, Photometric, degrade, draw_effects, jpeg, motion_kernel

H, W = 48, 64
OFF = Photometric(exposure_stops=0.0, white_balance=0.0, vignetting=(0.0, 0.0), shot_noise=0.0, read_noise=0.0,
                  blur_prob=0.0, jpeg_quality=(100, 100))


def _image(seed=0) -> np.ndarray:
    """A textured but locally smooth image (per-pixel colour noise is what JPEG's chroma subsampling drops)."""
    rng = np.random.default_rng(seed)
    ys, xs = np.mgrid[:H, :W] / 8.0
    phase = rng.uniform(0, 2 * np.pi, 3)
    return (0.5 + 0.3 * np.sin(xs[..., None] + phase) * np.cos(ys[..., None] * 1.3 + phase)).astype(np.float32)


def test_degrade_is_deterministic_per_generator():
    img = _image()
    a = degrade(img, np.random.default_rng(3))
    b = degrade(img, np.random.default_rng(3))
    c = degrade(img, np.random.default_rng(4))
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).mean() > 1e-3
    assert a.shape == img.shape and a.dtype == np.float32
    np.testing.assert_allclose(a * 255, np.round(a * 255), atol=1e-4)  # 8-bit, as a decoded JPEG


def test_all_effects_off_is_nearly_the_identity():
    img = _image()
    err = np.abs(degrade(img, np.random.default_rng(0), OFF) - img)
    assert err.mean() < 1 / 255 and err.max() < 10 / 255  # JPEG at quality 100


def test_exposure_stays_within_its_stops():
    flat = np.full((H, W, 3), 0.4, np.float32)
    cfg = Photometric(**{**OFF.__dict__, "exposure_stops": 0.5})
    stops = []
    for seed in range(20):
        out = degrade(flat, np.random.default_rng(seed), cfg)
        stops.append(np.log2((out.mean() / 0.4) ** GAMMA))
    assert max(np.abs(stops)) <= 0.5 + 0.05
    assert np.std(stops) > 0.15  # it does change between views


def test_noise_grows_with_the_signal():
    cfg = Photometric(**{**OFF.__dict__, "shot_noise": 0.05, "read_noise": 0.002})
    std = [(degrade(np.full((H, W, 3), v, np.float32), np.random.default_rng(0), cfg) ** GAMMA).std() for v in (0.3, 0.9)]
    assert std[1] > 1.5 * std[0]


def test_vignetting_darkens_the_corners():
    cfg = Photometric(**{**OFF.__dict__, "vignetting": (0.3, 0.3)})
    out = degrade(np.full((H, W, 3), 0.6, np.float32), np.random.default_rng(0), cfg) ** GAMMA
    center = out[H // 2 - 2:H // 2 + 2, W // 2 - 2:W // 2 + 2].mean()
    assert out[0, 0].mean() / center == pytest.approx(0.7, abs=0.03)


@pytest.mark.parametrize("blur", [(4.0, 0.0), (0.0, 3.0), (2.5, 2.5), (0.2, 0.1)])
def test_motion_kernel_is_a_line_of_the_blur_length(blur):
    k = motion_kernel(np.array(blur))
    assert k.sum() == pytest.approx(1.0)
    ys, xs = np.mgrid[:k.shape[0], :k.shape[1]] - (k.shape[0] - 1) / 2
    assert (k * xs).sum() == pytest.approx(0, abs=0.05) and (k * ys).sum() == pytest.approx(0, abs=0.05)
    length = np.hypot(*blur)
    if length < 0.5:
        assert k.shape == (1, 1)
        return
    u = np.array(blur) / length
    along = (k * (xs * u[0] + ys * u[1]) ** 2).sum()
    across = (k * (xs * -u[1] + ys * u[0]) ** 2).sum()
    assert along == pytest.approx(length ** 2 / 12 + 1 / 12, rel=0.35)  # uniform segment (+ pixel rounding)
    assert across < 0.2


def test_blur_draws_and_smooths_some_views():
    cfg = Photometric(blur_prob=0.5)
    lengths = [np.hypot(*draw_effects(np.random.default_rng(s), cfg, 518).blur) for s in range(40)]
    blurred = [x for x in lengths if x > 0]
    assert 8 < len(blurred) < 32 and min(blurred) >= 2.0 and max(blurred) <= 5.0
    img = np.random.default_rng(0).uniform(0.2, 0.8, (H, 518, 3)).astype(np.float32)  # blur_px are at width 518
    sharp = degrade(img, np.random.default_rng(0), OFF)
    smooth = degrade(img, np.random.default_rng(0), Photometric(**{**OFF.__dict__, "blur_prob": 1.0, "blur_px": (5.0, 5.0)}))
    grad = lambda x: np.abs(np.diff(x, axis=1)).mean() + np.abs(np.diff(x, axis=0)).mean()
    assert grad(smooth) < 0.6 * grad(sharp)


def test_jpeg_quality_matters():
    img = _image()
    err = [np.abs(jpeg(img, q) - img).mean() for q in (70, 92)]
    assert err[0] > err[1] > 0
