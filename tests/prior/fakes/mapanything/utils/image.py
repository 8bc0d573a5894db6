"""Fake ``mapanything.utils.image.preprocess_inputs``: resize/normalise views to the model's input format."""

import torch


def preprocess_inputs(input_views, resize_mode="fixed_mapping", size=None, norm_type="dinov2", patch_size=14,
                      resolution_set=518, verbose=False):
    out = []
    for i, v in enumerate(input_views):
        img = v["img"]
        assert img.ndim == 3 and img.shape[-1] == 3 and float(img.max()) > 1.0, "expects (H, W, 3) in [0, 255]"
        if resize_mode == "fixed_size":
            assert (img.shape[1], img.shape[0]) == tuple(size), "the fake only accepts images already at size"
        view = {"img": (img.permute(2, 0, 1)[None] / 255.0), "true_shape": torch.tensor([img.shape[:2]]),
                "idx": i, "instance": str(i), "data_norm_type": [norm_type]}
        if "intrinsics" in v:
            view["intrinsics"] = v["intrinsics"][None]
        out.append(view)
    return out
