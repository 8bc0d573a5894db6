"""Fake ``depth_anything_3.api``: the interface of ByteDance-Seed/Depth-Anything-3's DepthAnything3."""

from types import SimpleNamespace

import numpy as np
import torch

import fake_world


class DepthAnything3(torch.nn.Module):
    """inference(list of (H, W, 3) uint8, intrinsics=None) -> Prediction (depth, conf, extrinsics w2c (N, 3, 4), ...)."""

    def __init__(self):
        super().__init__()
        self.anchor = torch.nn.Parameter(torch.zeros(1))

    @classmethod
    def from_pretrained(cls, name):
        if not name.startswith("depth-anything/"):
            raise OSError(f"fake hub: no weights {name}")
        return cls()

    def inference(self, image, extrinsics=None, intrinsics=None, process_res=504,
                  process_res_method="upper_bound_resize", **kwargs):
        n = len(image)
        h, w = image[0].shape[:2]
        assert image[0].dtype == np.uint8 and max(h, w) == process_res and h % 14 == 0 and w % 14 == 0
        fake_world.record(backend="da3", device=self.anchor.device.type, size=(w, h), intrinsics=intrinsics)
        E = fake_world.extrinsics(n)
        K = fake_world.intrinsics(n, w, h, (w - 1) / 2 - 1.5, (h - 1) / 2 + 1.0) if intrinsics is None \
            else np.asarray(intrinsics, np.float64)
        d = fake_world.depth(E, K, h, w)
        return SimpleNamespace(depth=d.astype(np.float32), conf=np.full((n, h, w), 1.5, np.float32),
                               extrinsics=E[:, :3].astype(np.float32), intrinsics=K.astype(np.float32),
                               processed_images=np.stack(image))
