"""A tiny scene folder for the reconstruct tests: a textured box room seen by 3 cameras, stored at
128x96 (the "original" size), reconstructed at working width 64, with ground truth and a prior."""

from pathlib import Path

import numpy as np
import pytest
import torch

WIDTH = 64


def make_tiny_scene(root: Path, n: int = 3, width: int = 128, height: int = 96) -> Path:
    from ggpt.geometry.camera import transform_points
    from ggpt.io.scene import write_scene
    from ggpt.sfm.synthetic import box_room, perturb_cameras
    from ggpt.types import GroundTruth, Scene

    room = box_room(n, width, height)
    pts = room.points
    depth = transform_points(room.cameras.extrinsics, pts.reshape(n, -1, 3))[..., 2].reshape(n, height, width)
    prior = room.prior(perturb_cameras(room.cameras, 0.5, 0.02))
    write_scene(Scene(room.views, GroundTruth(depth, room.cameras), prior), root)
    return root


@pytest.fixture
def tiny_scene(tmp_path) -> Path:
    return make_tiny_scene(tmp_path / "scene")


def write_png(path: Path, rgb: np.ndarray) -> Path:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(rgb).save(path)
    return path


def noise_image(w: int, h: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, (h, w, 3), dtype=np.uint8)
