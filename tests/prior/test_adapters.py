"""The learned prior adapters (vggt, pi3, mapanything, da3) against fake packages of the same interface.

Each fake (tests/prior/fakes/) returns the exact geometry of one known world (fake_world: tilted
cameras before the plane z = 4) in its package's own convention (camera-to-world or
world-to-camera, principal point, resolution). The adapter's prior must come back in ggpt's:
the known world-to-camera extrinsics, the intrinsics rescaled to the working size, and points on
the plane that reproject to their own pixels.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from ggpt.geometry.camera import pixel_grid, project, scale_intrinsics
from ggpt.prior import get_backend
from ggpt.prior._convert import fit_intrinsics, pixel_limited_size, prior_from_depth
from ggpt.types import Cameras, Scene, ValidationError, Views

FAKES = Path(__file__).parent / "fakes"
PACKAGES = ("vggt", "pi3", "mapanything", "depth_anything_3", "fake_world")
W, H, N = 518, 345, 3


def _forget_packages() -> None:
    for name in list(sys.modules):
        if name.split(".")[0] in PACKAGES:
            del sys.modules[name]


@pytest.fixture
def fakes(monkeypatch):
    """Put the fake packages first on the import path; afterwards no fake stays importable or imported."""
    saved = {k: v for k, v in sys.modules.items() if k.split(".")[0] in PACKAGES}
    _forget_packages()
    monkeypatch.syspath_prepend(str(FAKES))
    import fake_world

    fake_world.CALLS.clear()
    yield fake_world
    _forget_packages()
    sys.modules.update(saved)


@pytest.fixture
def no_packages(monkeypatch):
    """Make the real packages unimportable, whatever is installed."""
    for name in list(sys.modules):
        if name.split(".")[0] in PACKAGES:
            monkeypatch.delitem(sys.modules, name)
    for name in PACKAGES[:-1]:
        monkeypatch.setitem(sys.modules, name, None)


def scene() -> Scene:
    g = torch.Generator().manual_seed(0)
    images = torch.rand(N, H, W, 3, generator=g)
    return Scene(Views(images, [f"{i:06d}" for i in range(N)], [(W, H)] * N))


def check_known_world(prior, world, K_expected: np.ndarray | None = None) -> None:
    """Extrinsics, intrinsics and points of the known world, in ggpt's conventions, at working size."""
    assert prior.points.shape == (N, H, W, 3) and prior.conf.shape == (N, H, W)
    assert (prior.conf > 0).all()
    assert (prior.cameras.width, prior.cameras.height) == (W, H)
    E = prior.cameras.extrinsics.double()
    assert torch.allclose(E, torch.from_numpy(world.extrinsics(N)), atol=1e-5)
    if K_expected is not None:
        assert torch.allclose(prior.cameras.intrinsics.double(), torch.from_numpy(K_expected), atol=1e-3)
    # every point on the plane (planes survive the inverse-depth resampling exactly; skip the border rows that
    # a bilinear resize clamps)
    pts = prior.points.double()[:, 1:-1, 1:-1]
    assert (pts[..., 2] - world.PLANE_Z).abs().max() < 1e-4
    # and each point projects back to its own pixel with its own camera
    uv, z = project(prior.points.double().reshape(N, -1, 3), E, prior.cameras.intrinsics.double())
    grid = pixel_grid(H, W, dtype=torch.float64).reshape(1, -1, 2)
    assert (uv - grid).abs().max() < 1e-3 and (z > 0).all()


def expected_K(world, size, cx, cy) -> np.ndarray:
    """The fake's intrinsics at model size ``size`` = (w, h), rescaled to the working size (pixel centre 0)."""
    w, h = size
    K = torch.from_numpy(world.intrinsics(N, w, h, cx, cy))
    return scale_intrinsics(K, W / w, H / h).numpy()


def test_vggt_converts_pose_encoding_and_depth(fakes):
    prior = get_backend("vggt")(scene(), device="cpu")
    call = fakes.CALLS[-1]
    assert call["device"] == "cpu" and call["size"] == (518, 350)  # 518 wide, height rounded to 14
    check_known_world(prior, fakes, expected_K(fakes, (518, 350), 518 / 2, 350 / 2))


def test_pi3_inverts_camera_to_world_and_fits_intrinsics(fakes):
    prior = get_backend("pi3")(scene())
    size = fakes.CALLS[-1]["size"]
    assert size == pixel_limited_size(W, H, 255_000, 14) and size[0] * size[1] <= 255_000
    import pi3.models.pi3 as fake_pi3

    dx, dy = fake_pi3.PRINCIPAL_SHIFT
    check_known_world(prior, fakes, expected_K(fakes, size, (size[0] - 1) / 2 + dx, (size[1] - 1) / 2 + dy))


def test_mapanything_passes_known_intrinsics_at_model_size(fakes):
    K_work = torch.tensor([[470.0, 0, 260.0], [0, 470.0, 170.0], [0, 0, 1]], dtype=torch.float64)
    prior = get_backend("mapanything")(scene(), intrinsics=K_work)
    call = fakes.CALLS[-1]
    w, h = call["size"]
    assert (w, h) == (518, 350) and call["use_amp"] is False
    sent = torch.stack([k[0] for k in call["intrinsics"]]).double()
    assert torch.allclose(sent, scale_intrinsics(K_work, w / W, h / H).expand(N, 3, 3), atol=1e-4)
    check_known_world(prior, fakes, K_work.expand(N, 3, 3).numpy())


def test_mapanything_without_intrinsics(fakes):
    prior = get_backend("mapanything")(scene())
    check_known_world(prior, fakes, expected_K(fakes, (518, 350), (518 - 1) / 2, (350 - 1) / 2))


def test_da3_converts_world_to_camera_3x4(fakes):
    prior = get_backend("da3")(scene())
    call = fakes.CALLS[-1]
    assert call["size"] == (504, 336) and call["intrinsics"] is None
    check_known_world(prior, fakes, expected_K(fakes, (504, 336), (504 - 1) / 2 - 1.5, (336 - 1) / 2 + 1.0))


def test_da3_passes_known_intrinsics(fakes):
    K_work = torch.tensor([[480.0, 0, 258.0], [0, 480.0, 172.0], [0, 0, 1]], dtype=torch.float64)
    prior = get_backend("da3")(scene(), intrinsics=K_work)
    sent = torch.as_tensor(fakes.CALLS[-1]["intrinsics"], dtype=torch.float64)
    assert torch.allclose(sent, scale_intrinsics(K_work, 504 / W, 336 / H).expand(N, 3, 3), atol=1e-3)
    check_known_world(prior, fakes, K_work.expand(N, 3, 3).numpy())


@pytest.mark.parametrize("backend,install", [("vggt", "pip install"), ("pi3", "pip install"),
                                             ("mapanything", "pip install"), ("da3", "depth-anything-3")])
def test_missing_package_says_what_to_install(no_packages, backend, install):
    with pytest.raises(ValidationError, match=install):
        get_backend(backend)(scene())


def test_missing_weights_name_the_weights(fakes):
    with pytest.raises(ValidationError, match="no-such/weights"):
        get_backend("vggt")(scene(), checkpoint="no-such/weights")


def test_bad_intrinsics_rejected(fakes):
    with pytest.raises(ValidationError, match=r"\(3, 3\) or \(3, 3, 3\)"):
        get_backend("pi3")(scene(), intrinsics=torch.eye(4))


def test_fit_intrinsics_matches_direct_solve():
    """The closed-form per-axis fit against numpy least squares on the same weighted system."""
    g = torch.Generator().manual_seed(1)
    n, h, w = 2, 7, 9
    local = torch.rand(n, h, w, 3, generator=g, dtype=torch.float64) + torch.tensor([0.0, 0.0, 1.0])
    weight = torch.rand(n, h, w, generator=g, dtype=torch.float64)
    K = fit_intrinsics(local, weight)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    for i in range(n):
        sw = np.sqrt(weight[i].numpy()).ravel()
        for axis, grid in ((0, xs), (1, ys)):
            r = (local[i, ..., axis] / local[i, ..., 2]).numpy().ravel()
            A = np.stack([r, np.ones_like(r)], 1) * sw[:, None]
            f, c = np.linalg.lstsq(A, grid.ravel() * sw, rcond=None)[0]
            assert abs(K[i, axis, axis] - f) < 1e-8 and abs(K[i, axis, 2] - c) < 1e-8


def test_prior_from_depth_rejects_non_finite_depth():
    d = torch.ones(N, 14, 14)
    d[0, 0, 0] = float("nan")
    K = torch.eye(3).expand(N, 3, 3).clone()
    with pytest.raises(ValidationError, match="non-finite"):
        prior_from_depth(d, torch.ones(N, 14, 14), torch.eye(4).expand(N, 4, 4), K, scene(), "test")


def test_cameras_type_is_ggpt():
    """prior_from_depth returns ggpt Cameras (world-to-camera, at the working size)."""
    d = torch.full((N, 14, 21), 2.0)
    K = torch.tensor([[20.0, 0, 10.0], [0, 20.0, 6.5], [0, 0, 1]]).expand(N, 3, 3)
    prior = prior_from_depth(d, torch.ones(N, 14, 21), torch.eye(4).expand(N, 4, 4), K, scene(), "test")
    assert isinstance(prior.cameras, Cameras) and prior.points.shape == (N, H, W, 3)
    assert torch.allclose(prior.points[..., 2], torch.full((N, H, W), 2.0))
