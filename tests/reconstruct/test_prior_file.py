"""The ``file`` prior backend: prior.npz, VGGT-style names, depth instead of points, custom-eval folders."""

import numpy as np
import pytest
import torch

from ggpt.geometry.camera import depth_to_world, transform_points
from ggpt.io.prior import write_prior
from ggpt.prior import get_backend
from ggpt.sfm.synthetic import box_room
from ggpt.types import Scene, ValidationError


@pytest.fixture
def room():
    return box_room(3, 32, 24)


def test_reads_a_prior_npz_and_the_scene_default(tmp_path, room):
    prior = room.prior()
    write_prior(prior, tmp_path / "prior.npz")
    predict = get_backend("file")
    got = predict(Scene(room.views, root=str(tmp_path)))
    assert torch.equal(got.points, prior.points) and torch.equal(got.cameras.extrinsics, prior.cameras.extrinsics)


def test_vggt_names_and_depth_instead_of_points(tmp_path, room):
    prior = room.prior()
    e = prior.cameras.extrinsics.numpy()
    np.savez(tmp_path / "vggt.npz", world_points=prior.points.numpy(), world_points_conf=prior.conf.numpy(),
             extrinsics=e[:, :3], intrinsics=prior.cameras.intrinsics.numpy())
    got = get_backend("file")(Scene(room.views), path=tmp_path / "vggt.npz")
    assert torch.allclose(got.points, prior.points)
    depth = transform_points(prior.cameras.extrinsics, prior.points.reshape(3, -1, 3))[..., 2].reshape(3, 24, 32)
    np.savez(tmp_path / "depth.npz", depth=depth.numpy()[..., None], extrinsics=e,
             intrinsics=prior.cameras.intrinsics.numpy())
    got = get_backend("file")(Scene(room.views), path=tmp_path / "depth.npz")
    twin = depth_to_world(depth, prior.cameras.extrinsics, prior.cameras.intrinsics)
    assert torch.allclose(got.points, twin, atol=1e-4) and torch.equal(got.conf, torch.ones(3, 24, 32))


def test_custom_eval_folder_of_depth_maps(tmp_path, room):
    prior = room.prior()
    depth = transform_points(prior.cameras.extrinsics, prior.points.reshape(3, -1, 3))[..., 2].reshape(3, 24, 32)
    (tmp_path / "pred" / "depths").mkdir(parents=True)
    for name, d in zip(room.views.names, depth):
        np.save(tmp_path / "pred" / "depths" / f"{name}.npy", d.numpy())
    np.save(tmp_path / "pred" / "extrinsics.npy", prior.cameras.extrinsics.numpy())
    np.save(tmp_path / "pred" / "intrinsics.npy", prior.cameras.intrinsics.numpy())
    got = get_backend("file")(Scene(room.views), path=tmp_path / "pred")
    assert torch.allclose(got.points, prior.points, atol=1e-4)


def test_a_prior_at_twice_the_size_is_resampled_to_the_views(tmp_path):
    big = box_room(3, 64, 48)
    small = box_room(3, 32, 24)
    write_prior(big.prior(), tmp_path / "prior.npz")
    got = get_backend("file")(Scene(small.views), path=tmp_path / "prior.npz")
    assert tuple(got.points.shape) == (3, 24, 32, 3) and (got.cameras.width, got.cameras.height) == (32, 24)
    # nearest sampling: working pixel (u, v) takes big pixel (2u + 1, 2v + 1)
    assert torch.equal(got.points[:, 5, 7], big.points[:, 11, 15])
    assert torch.allclose(got.cameras.intrinsics[0, 0, 0], big.cameras.intrinsics[0, 0, 0] / 2)


def test_wrong_number_of_views_and_missing_keys_fail_naming_the_file(tmp_path, room):
    write_prior(box_room(2, 32, 24).prior(), tmp_path / "two.npz")
    with pytest.raises(ValidationError, match="two.npz: 2 point maps; expected 3"):
        get_backend("file")(Scene(room.views), path=tmp_path / "two.npz")
    np.savez(tmp_path / "bad.npz", points=np.zeros((3, 24, 32, 3), np.float32))
    with pytest.raises(ValidationError, match="bad.npz: missing extrinsics, intrinsics"):
        get_backend("file")(Scene(room.views), path=tmp_path / "bad.npz")
    with pytest.raises(ValidationError, match="no path given and no prior.npz"):
        get_backend("file")(Scene(room.views))


def test_registered_flags_are_read_written_and_checked(tmp_path, room):
    from ggpt.io.prior import read_names, read_prior
    from ggpt.types import Prior

    p = room.prior()
    flags = torch.tensor([True, False, True])
    write_prior(Prior(p.points, p.conf, p.cameras, registered=flags), tmp_path / "prior.npz", names=["a", "b", "c"])
    got = get_backend("file")(Scene(room.views, root=str(tmp_path)))
    assert torch.equal(got.registered, flags) and got.unregistered() == [1]
    assert torch.equal(read_prior(tmp_path / "prior.npz").registered, flags)
    assert read_names(tmp_path / "prior.npz") == ["a", "b", "c"]
    write_prior(p, tmp_path / "plain.npz")
    assert read_prior(tmp_path / "plain.npz").registered is None and read_names(tmp_path / "plain.npz") is None
    with np.load(tmp_path / "plain.npz") as z:
        np.savez(tmp_path / "bad.npz", **{k: z[k] for k in z.files}, registered=np.ones(2))
    with pytest.raises(ValidationError, match=r"'registered' has shape \(2,\) dtype float64; expected \(3,\) bool"):
        get_backend("file")(Scene(room.views), path=tmp_path / "bad.npz")
