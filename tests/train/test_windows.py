"""Training windows: the deterministic plan and the compact X_s file (``ggpt.train.windows``)."""

import pytest
import torch

from ggpt.train.windows import (
    FAMILIES,
    MAX_VIEWS,
    MIN_VIEWS,
    PROFILE_ORDER,
    cached_xs_path,
    load_sfm,
    save_sfm,
    window_spec,
)
from ggpt.types import ValidationError


def test_window_specs_are_deterministic_and_cover_families_and_profiles():
    specs = [window_spec(i) for i in range(12)]
    assert [s.index for s in specs] == list(range(12)) and specs[3] == window_spec(3)
    assert {s.family for s in specs} == set(FAMILIES) and {s.profile for s in specs} == set(PROFILE_ORDER)
    assert all(MIN_VIEWS <= s.num_views <= MAX_VIEWS for s in specs) and specs[7].name == "000007"


def test_save_and_load_sfm_keep_every_tensor(tmp_path):
    from ggpt.refine.synthetic_sfm import SyntheticSfMConfig, synthetic_sfm
    from ggpt.types import Views

    from .conftest import H, W, bumpy_gt, noisy_prior

    gt = bumpy_gt(seed=0)
    views = Views(torch.rand(2, H, W, 3), ["a", "b"], [(W, H)] * 2)
    sfm = synthetic_sfm(gt, noisy_prior(gt, 0, 1.0), views, SyntheticSfMConfig(points_per_view=500, seed=0))
    got = load_sfm(save_sfm(sfm, tmp_path / "xs.pt"))
    for name in ("points", "obs_point", "obs_view", "obs_pixel", "guidance", "guidance_mask"):
        assert torch.equal(getattr(got, name), getattr(sfm, name)), name
    assert torch.equal(got.cameras.extrinsics, sfm.cameras.extrinsics) and not list(tmp_path.glob("*.tmp"))
    torch.save({"version": 0}, tmp_path / "old.pt")
    with pytest.raises(ValidationError, match="not a version-1 file written by save_sfm"):
        load_sfm(tmp_path / "old.pt")
    assert cached_xs_path("/data/dev/indoor-8/0003", "vggt", tmp_path) == tmp_path / "dev/indoor-8/0003/xs_vggt.pt"
