import pytest
import torch

from ggpt.types import Cameras, GroundTruth, Prior, ValidationError, Views


def cams(n=2):
    return Cameras(torch.eye(4).repeat(n, 1, 1), torch.eye(3).repeat(n, 1, 1) * 10 + torch.diag(torch.tensor([0, 0, -9.0])), 8, 6)


def test_cameras_validate_shape_and_values():
    with pytest.raises(ValidationError, match=r"expected shape \(\?, 4, 4\), got \(2, 3, 4\)"):
        Cameras(torch.zeros(2, 3, 4), torch.eye(3).repeat(2, 1, 1), 8, 6)
    bad = torch.eye(4).repeat(2, 1, 1)
    bad[0, 0, 0] = float("nan")
    with pytest.raises(ValidationError, match="non-finite"):
        Cameras(bad, torch.eye(3).repeat(2, 1, 1), 8, 6)
    with pytest.raises(ValidationError, match=r"intrinsics: expected shape \(2, 3, 3\)"):
        Cameras(torch.eye(4).repeat(2, 1, 1), torch.eye(3).repeat(3, 1, 1), 8, 6)


def test_camera_centres_and_projection_matrices():
    c = cams()
    c.extrinsics[1, :3, 3] = torch.tensor([1.0, 2.0, 3.0])
    assert torch.allclose(c.centers[1], torch.tensor([-1.0, -2.0, -3.0]))
    assert c.proj.shape == (2, 3, 4)


def test_prior_and_ground_truth_check_sizes():
    with pytest.raises(ValidationError, match="point maps are 5x6"):
        Prior(torch.zeros(2, 6, 5, 3), torch.ones(2, 6, 5), cams())
    with pytest.raises(ValidationError, match="3 point maps but 2 cameras"):
        Prior(torch.zeros(3, 6, 8, 3), torch.ones(3, 6, 8), cams())
    gt = GroundTruth(torch.tensor([[[1.0, float("nan")] + [0.0] * 6] * 6] * 2), cams())
    assert gt.valid.sum() == 12  # NaN and 0 are invalid


def test_views_names_must_match():
    with pytest.raises(ValidationError, match="2 images but 1 names"):
        Views(torch.zeros(2, 4, 4, 3), ["a"], [(4, 4)])
