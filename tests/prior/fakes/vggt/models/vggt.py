"""Fake ``vggt.models.vggt``: the interface of facebookresearch/vggt's VGGT, geometry from fake_world."""

import numpy as np
import torch
from scipy.spatial.transform import Rotation

import fake_world


class VGGT(torch.nn.Module):
    """forward(images (B, S, 3, H, W) in [0, 1]) -> pose_enc (B, S, 9), depth (B, S, H, W, 1), depth_conf..."""

    def __init__(self):
        super().__init__()
        self.anchor = torch.nn.Parameter(torch.zeros(1))

    @classmethod
    def from_pretrained(cls, name):
        if name != "facebook/VGGT-1B":
            raise OSError(f"fake hub: no weights {name}")
        return cls()

    def forward(self, images):
        if images.ndim == 4:
            images = images[None]
        b, s, _, h, w = images.shape
        assert h % 14 == 0 and w % 14 == 0 and float(images.min()) >= 0 and float(images.max()) <= 1
        fake_world.record(backend="vggt", device=images.device.type, size=(w, h))
        E = fake_world.extrinsics(s)
        K = fake_world.intrinsics(s, w, h, w / 2, h / 2)  # VGGT: principal point (W / 2, H / 2)
        d = fake_world.depth(E, K, h, w)
        quat = Rotation.from_matrix(E[:, :3, :3]).as_quat()  # scalar last, as vggt.utils.rotation
        fov_h = 2 * np.arctan((h / 2) / K[:, 1, 1])
        fov_w = 2 * np.arctan((w / 2) / K[:, 0, 0])
        enc = np.concatenate([E[:, :3, 3], quat, fov_h[:, None], fov_w[:, None]], 1)
        dev = images.device
        return {"pose_enc": fake_world.as_tensor(enc, dev)[None].expand(b, -1, -1),
                "depth": fake_world.as_tensor(d, dev)[None, ..., None].expand(b, -1, -1, -1, -1),
                "depth_conf": 1 + fake_world.as_tensor(np.ones_like(d), dev)[None].expand(b, -1, -1, -1),
                "images": images}
