"""Fake ``pi3.models.pi3``: the interface of yyfz/Pi3's Pi3, geometry from fake_world."""

import numpy as np
import torch

import fake_world

PRINCIPAL_SHIFT = (3.0, -2.0)  # off-centre principal point, to be recovered from local_points


class Pi3(torch.nn.Module):
    """forward(imgs (B, N, 3, H, W) in [0, 1]) -> points, local_points, conf (logits), camera_poses (c2w)."""

    def __init__(self):
        super().__init__()
        self.anchor = torch.nn.Parameter(torch.zeros(1))

    @classmethod
    def from_pretrained(cls, name):
        if name != "yyfz233/Pi3":
            raise OSError(f"fake hub: no weights {name}")
        return cls()

    def forward(self, imgs):
        b, n, _, h, w = imgs.shape
        assert h % 14 == 0 and w % 14 == 0 and h * w <= 255000
        fake_world.record(backend="pi3", device=imgs.device.type, size=(w, h))
        E = fake_world.extrinsics(n)
        K = fake_world.intrinsics(n, w, h, (w - 1) / 2 + PRINCIPAL_SHIFT[0], (h - 1) / 2 + PRINCIPAL_SHIFT[1])
        local = fake_world.local_points(E, K, h, w)
        c2w = np.linalg.inv(E)
        world = np.einsum("nij,nhwj->nhwi", c2w[:, :3, :3], local) + c2w[:, None, None, :3, 3]
        dev = imgs.device
        return {"points": fake_world.as_tensor(world, dev)[None], "local_points": fake_world.as_tensor(local, dev)[None],
                "conf": torch.full((b, n, h, w, 1), 2.0, device=dev),
                "camera_poses": fake_world.as_tensor(c2w, dev)[None]}
