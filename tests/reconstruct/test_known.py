import math

import torch

from ggpt.geometry.align import Sim3, apply_sim3, umeyama
from ggpt.geometry.rotation import axis_angle_to_matrix
from ggpt.reconstruct.known import apply_known_cameras, pose_similarity
from ggpt.sfm.synthetic import box_room


def _moved(room, sim: Sim3):
    ext = sim.transform_extrinsics(room.cameras.extrinsics.double()).float()
    return apply_sim3(sim, room.points), ext


def test_known_poses_bring_the_prior_into_their_frame():
    room = box_room(4, 32, 24)
    sim = Sim3(2.5, axis_angle_to_matrix(torch.tensor([0.3, -1.1, 0.4])), torch.tensor([1.0, -2.0, 0.5]))
    pts, ext = _moved(room, sim)
    from ggpt.types import Cameras, Prior

    prior = Prior(pts, torch.ones(4, 24, 32), Cameras(ext, room.cameras.intrinsics, 32, 24))
    out = apply_known_cameras(prior, poses=room.cameras.extrinsics)
    assert torch.allclose(out.points, room.points, atol=1e-4)
    assert torch.equal(out.cameras.extrinsics, room.cameras.extrinsics)


def test_pose_similarity_matches_umeyama_on_centres_and_works_for_two_views():
    room = box_room(4, 32, 24)
    sim = Sim3(0.7, axis_angle_to_matrix(torch.tensor([0.0, 0.5, 0.2])), torch.tensor([0.3, 0.1, -0.2]))
    _, ext = _moved(room, sim)
    fitted = pose_similarity(ext.double(), room.cameras.extrinsics.double(), prior_depth=1.0)
    twin = umeyama(_centres(ext).double(), _centres(room.cameras.extrinsics).double())  # slow twin: centres only
    assert abs(fitted.scale - twin.scale) < 1e-4 and abs(fitted.scale - 1 / 0.7) < 1e-4
    assert torch.allclose(fitted.R.float(), twin.R.float(), atol=1e-4)
    two = pose_similarity(ext[:2].double(), room.cameras.extrinsics[:2].double(), prior_depth=1.0)
    assert abs(two.scale - 1 / 0.7) < 1e-4 and torch.allclose(two.R.float(), sim.R.T, atol=1e-4)


def _centres(ext):
    return -(ext[:, :3, :3].transpose(1, 2) @ ext[:, :3, 3:])[..., 0]


def test_known_intrinsics_replace_the_priors():
    room = box_room(2, 32, 24)
    prior = room.prior()
    K = room.cameras.intrinsics * torch.tensor([[1.1], [1.1], [1.0]])
    out = apply_known_cameras(prior, intrinsics=K)
    assert torch.equal(out.cameras.intrinsics, K) and torch.equal(out.points, prior.points)
    assert not math.isclose(float(out.cameras.intrinsics[0, 0, 0]), float(prior.cameras.intrinsics[0, 0, 0]))
