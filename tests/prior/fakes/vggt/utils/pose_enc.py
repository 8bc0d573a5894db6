"""Fake ``vggt.utils.pose_enc``: absT_quaR_FoV decoding as in facebookresearch/vggt."""

import torch
from scipy.spatial.transform import Rotation


def pose_encoding_to_extri_intri(pose_encoding, image_size_hw=None, build_intrinsics=True):
    T = pose_encoding[..., :3]
    quat = pose_encoding[..., 3:7]
    R = torch.as_tensor(Rotation.from_quat(quat.reshape(-1, 4).cpu().double().numpy()).as_matrix(),
                        dtype=pose_encoding.dtype).reshape(*quat.shape[:-1], 3, 3).to(pose_encoding.device)
    extrinsics = torch.cat([R, T[..., None]], dim=-1)
    H, W = image_size_hw
    fy = (H / 2.0) / torch.tan(pose_encoding[..., 7] / 2.0)
    fx = (W / 2.0) / torch.tan(pose_encoding[..., 8] / 2.0)
    K = torch.zeros(pose_encoding.shape[:2] + (3, 3), device=pose_encoding.device)
    K[..., 0, 0], K[..., 1, 1], K[..., 0, 2], K[..., 1, 2], K[..., 2, 2] = fx, fy, W / 2, H / 2, 1.0
    return extrinsics, K
