"""Input checks: every bad input fails with a ValidationError naming the file, before any stage."""

import json

import numpy as np
import pytest
import torch

from ggpt.geometry.camera import scale_intrinsics
from ggpt.reconstruct.inputs import load_inputs, read_intrinsics, read_poses, select_views
from ggpt.types import ValidationError

from .conftest import noise_image, write_png


def folder_of(tmp_path, sizes, name="photos"):
    d = tmp_path / name
    for i, (w, h) in enumerate(sizes):
        write_png(d / f"img{i}.png", noise_image(w, h, i))
    return d


def test_empty_folder_fails(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValidationError, match="no images found"):
        load_inputs(tmp_path / "empty")


def test_one_image_fails_naming_it(tmp_path):
    d = folder_of(tmp_path, [(80, 60)])
    with pytest.raises(ValidationError, match="only one image.*img0.png"):
        load_inputs(d)


def test_non_image_files_are_skipped_with_a_warning(tmp_path):
    d = folder_of(tmp_path, [(80, 60), (80, 60)])
    (d / "notes.txt").write_text("hello")
    (d / "img0.xmp").write_text("<xmp/>")
    inputs = load_inputs(d, width=64)
    assert inputs.views.names == ["img0", "img1"]
    assert any("notes.txt" in w for w in inputs.warnings)


def test_truncated_jpeg_fails_naming_the_file(tmp_path):
    from PIL import Image

    d = folder_of(tmp_path, [(80, 60), (80, 60)])
    Image.fromarray(noise_image(200, 150, 5)).save(d / "broken.jpg", quality=90)
    data = (d / "broken.jpg").read_bytes()
    (d / "broken.jpg").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValidationError, match="broken.jpg.*cannot be decoded"):
        load_inputs(d, width=64)


def test_identical_images_fail_naming_both(tmp_path):
    d = folder_of(tmp_path, [(80, 60), (80, 60)])
    (d / "img2.png").write_bytes((d / "img0.png").read_bytes())
    with pytest.raises(ValidationError, match="img0.png and .*img2.png are identical"):
        load_inputs(d, width=64)


def test_same_stem_twice_fails(tmp_path):
    d = folder_of(tmp_path, [(80, 60), (80, 60)])
    write_png(d / "img0.bmp", noise_image(80, 60, 9))
    with pytest.raises(ValidationError, match="share the name 'img0'"):
        load_inputs(d, width=64)


def test_mixed_sizes_are_brought_to_one_working_size(tmp_path):
    # same aspect at two resolutions, and one 10 % wider: all become 64 x 48, originals kept
    d = folder_of(tmp_path, [(160, 120), (80, 60), (176, 120)])
    inputs = load_inputs(d, width=64)
    assert tuple(inputs.views.images.shape) == (3, 48, 64, 3)
    assert inputs.views.original_sizes == [(160, 120), (80, 60), (176, 120)]
    assert inputs.mixed_sizes and any("stretched" in w for w in inputs.warnings)


def test_a_portrait_among_landscapes_fails_with_a_hint(tmp_path):
    d = folder_of(tmp_path, [(160, 120), (160, 120), (120, 160)])
    with pytest.raises(ValidationError, match="img2.png.*aspect ratio.*rotate or crop"):
        load_inputs(d, width=64)


def test_max_views_keeps_evenly_spaced_views_first_and_last():
    assert select_views(5, None) == [0, 1, 2, 3, 4]
    assert select_views(10, 4) == [0, 3, 6, 9]
    for n, k in [(7, 3), (50, 8), (9, 9)]:
        got = select_views(n, k)
        twin = sorted({round(i * (n - 1) / (k - 1)) for i in range(k)})  # slow twin: the spacing by hand
        assert got == twin and got[0] == 0 and got[-1] == n - 1


def test_intrinsics_file_one_for_all_or_per_view_and_scaled_to_working_size(tmp_path):
    d = folder_of(tmp_path, [(128, 96), (128, 96)])
    K = np.array([[100.0, 0, 63.5], [0, 101.0, 47.5], [0, 0, 1]])
    np.savetxt(tmp_path / "K.txt", K)
    inputs = load_inputs(d, width=64, intrinsics=tmp_path / "K.txt")
    expected = scale_intrinsics(torch.from_numpy(K).float(), 0.5, 0.5)
    assert torch.allclose(inputs.intrinsics, expected.expand(2, 3, 3))
    assert abs(float(inputs.intrinsics[0, 0, 2]) - 31.5) < 1e-5  # the image centre stays the centre
    np.save(tmp_path / "K.npy", np.stack([K, K * [[2], [2], [1]]]))
    per_view = load_inputs(d, width=64, intrinsics=tmp_path / "K.npy").intrinsics
    assert float(per_view[1, 0, 0]) == pytest.approx(100.0)


def test_intrinsics_file_with_the_wrong_shape_fails(tmp_path):
    np.save(tmp_path / "K.npy", np.eye(3)[None].repeat(3, 0))
    with pytest.raises(ValidationError, match=r"K.npy.*expected \(3, 3\) for all views or \(2, 3, 3\)"):
        read_intrinsics(tmp_path / "K.npy", 2)
    np.save(tmp_path / "K2.npy", np.array([[1.0, 0, 0], [0, 1, 0], [1, 0, 1]]))
    with pytest.raises(ValidationError, match="K2.npy"):
        read_intrinsics(tmp_path / "K2.npy", 2)
    (tmp_path / "K.json").write_text(json.dumps([[-5, 0, 1], [0, 5, 1], [0, 0, 1]]))
    with pytest.raises(ValidationError, match="focal lengths must be positive"):
        read_intrinsics(tmp_path / "K.json", 2)


def test_poses_file_checks_shape_and_rotations(tmp_path):
    E = np.eye(4)[None].repeat(2, 0)
    E[1, :3, 3] = [1, 0, 0]
    np.save(tmp_path / "p.npy", E[:, :3])
    assert torch.allclose(read_poses(tmp_path / "p.npy", 2), torch.from_numpy(E).float())
    with pytest.raises(ValidationError, match=r"p.npy.*expected \(3, 4, 4\)"):
        read_poses(tmp_path / "p.npy", 3)
    bad = E.copy()
    bad[1, :3, :3] *= 2
    np.save(tmp_path / "bad.npy", bad)
    with pytest.raises(ValidationError, match="bad.npy: matrix 1.*no rotation"):
        read_poses(tmp_path / "bad.npy", 2)


def test_video_frames_are_sampled_evenly(tmp_path):
    import cv2

    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (96, 64))
    for i in range(20):
        writer.write(noise_image(96, 64, i)[..., ::-1].copy())
    writer.release()
    inputs = load_inputs(path, width=64, frames=4, frames_dir=tmp_path / "frames")
    assert inputs.kind == "video" and len(inputs.views) == 4
    assert inputs.views.names == ["frame_000000", "frame_000006", "frame_000013", "frame_000019"]
    assert inputs.views.original_sizes == [(96, 64)] * 4


def test_a_file_that_is_not_a_video_fails(tmp_path):
    (tmp_path / "x.txt").write_text("x")
    with pytest.raises(ValidationError, match="x.txt: a file that is not a video"):
        load_inputs(tmp_path / "x.txt")


def test_scene_folder_brings_ground_truth_and_its_prior(tiny_scene):
    inputs = load_inputs(tiny_scene, width=64, max_views=2)
    assert inputs.kind == "scene" and inputs.scene_prior == tiny_scene / "prior.npz"
    assert inputs.gt is not None and tuple(inputs.gt.depths.shape) == (2, 48, 64)
    assert inputs.views.names == ["000000", "000002"]
