"""Fake ``mapanything.models``: the interface of facebookresearch/map-anything's MapAnything."""

import numpy as np
import torch

import fake_world


class MapAnything(torch.nn.Module):
    """infer(views) -> per view depth_z (1, H, W, 1), conf (1, H, W), intrinsics (1, 3, 3), camera_poses (c2w)."""

    def __init__(self):
        super().__init__()
        self.anchor = torch.nn.Parameter(torch.zeros(1))

    @classmethod
    def from_pretrained(cls, name):
        if name not in ("facebook/map-anything", "facebook/map-anything-apache"):
            raise OSError(f"fake hub: no weights {name}")
        return cls()

    def infer(self, views, memory_efficient_inference=False, use_amp=True, amp_dtype="bf16", apply_mask=True,
              mask_edges=True, apply_confidence_mask=False, **kwargs):
        n = len(views)
        _, _, h, w = views[0]["img"].shape
        dev = self.anchor.device
        given = [v.get("intrinsics") for v in views]
        fake_world.record(backend="mapanything", device=dev.type, size=(w, h), intrinsics=given, use_amp=use_amp)
        E = fake_world.extrinsics(n)
        if given[0] is not None:  # calibrated: the model's output intrinsics are the given ones
            K = np.stack([g.detach().cpu().double().numpy().reshape(3, 3) for g in given])
        else:
            K = fake_world.intrinsics(n, w, h, (w - 1) / 2, (h - 1) / 2)
        d = fake_world.depth(E, K, h, w)
        c2w = np.linalg.inv(E)
        return [{"depth_z": fake_world.as_tensor(d[i], dev)[None, ..., None],
                 "conf": torch.full((1, h, w), 3.0, device=dev),
                 "intrinsics": fake_world.as_tensor(K[i], dev)[None],
                 "camera_poses": fake_world.as_tensor(c2w[i], dev)[None]} for i in range(n)]
