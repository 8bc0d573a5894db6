"""Import of the real hololens-000 RGB-D sequence."""

import pytest
import torch

from ggpt.io.scene import read_scene
from ggpt.synth.correspondence import gt_correspondences
from ggpt.synth.importer import dev_window_starts, import_sequence, load_window, window_starts


def test_window_starts():
    assert window_starts(125, 8, 1, 8)[0] == 0 and window_starts(125, 8, 1, 8)[-1] == 117
    assert window_starts(10, 4, 3, 3) == [0]


def test_load_window_geometry_is_consistent(hololens_dir):
    views, gt, filled = load_window(hololens_dir, [10, 12], width=128)
    assert views.width == 128 and views.height == 85 and views.original_sizes[0] == (540, 360)
    assert 0.5 < gt.valid.float().mean() < 0.95  # real depth has holes
    assert (filled > 0).all() and torch.equal(filled[gt.valid], gt.depths[gt.valid])
    _, cov = gt_correspondences(gt.depths[0], gt.depths[1], gt.cameras.subset([0]), gt.cameras.subset([1]),
                                rel_tol=0.01)
    # poses are camera-to-world and were inverted correctly: about half the measured pixels agree at 1 %
    assert cov.sum() / gt.valid[0].sum() > 0.4
    flipped = gt.cameras.subset([1])
    flipped.extrinsics = torch.linalg.inv(flipped.extrinsics)
    _, cov_wrong = gt_correspondences(gt.depths[0], gt.depths[1], gt.cameras.subset([0]), flipped, rel_tol=0.01)
    assert cov_wrong.sum() < 0.2 * cov.sum()


def test_import_writes_readable_scenes(hololens_dir, tmp_path):
    written = import_sequence(hololens_dir, tmp_path, num_views=2, stride=2, count=1, profiles=("vggt",), width=128)
    assert len(written) == 1
    scene = read_scene(written[0], target_width=128)
    assert scene.prior is not None and scene.gt is not None and len(scene) == 2
    assert (scene.gt.depths == 0).any()  # evaluation keeps only valid ground truth


@pytest.mark.parametrize("total, n, stride", [(125, 8, 1), (125, 4, 1), (125, 16, 1), (300, 8, 2), (40, 4, 1)])
def test_dev_windows_share_no_frame_with_the_evaluation_windows(total, n, stride):
    bench = window_starts(total, n, stride, 8)
    used = {s + k * stride for s in bench for k in range(n)}  # the slow, obvious way: every frame they use
    dev = dev_window_starts(total, n, stride, 8)
    for s in dev:
        frames = {s + k * stride for k in range(n)}
        assert not frames & used and max(frames) < total
    assert len(set(dev)) == len(dev) <= 8
    # one window in every gap of unused frames long enough for it
    gaps, run = [], 0
    for f in range(total + 1):
        if f < total and f not in used:
            run += 1
        else:
            gaps.append(run)
            run = 0
    assert len(dev) == min(8, sum(g >= (n - 1) * stride + 1 for g in gaps))
    if (total, n, stride) == (125, 8, 1):
        assert dev == [8, 25, 41, 58, 75, 92, 108]
