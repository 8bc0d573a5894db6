"""Shared conversions of the learned prior adapters (vggt, pi3, mapanything, da3) to ggpt's prior.

Every adapter follows the same path:

1. ``model_images``: the working-resolution views (N, H, W, 3) resized (no crop) to the size the
   model wants (a multiple of its patch size), as (N, 3, h, w) in [0, 1];
2. the package's model runs at (h, w) and the adapter reads its depth (z along the optical axis),
   confidence, world-to-camera extrinsics and intrinsics at (h, w);
3. ``prior_from_depth``: inverse depth and confidence are resampled to (H, W) (bilinear, pixel
   centres aligned: a pixel centre x maps to (x + 0.5) * W / w - 0.5), the intrinsics rescaled the
   same way, and the points unprojected from the resampled depth. Inverse depth is affine in the
   pixel coordinates on a plane, so planes survive the resampling exactly; points and cameras are
   consistent by construction (``unproject(depth, K, E) == points``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from ggpt.geometry.camera import depth_to_world, invert_extrinsics, scale_intrinsics
from ggpt.types import Cameras, Prior, Scene, ValidationError

MIN_CONF = 1e-6  # ggpt confidences are positive


def require(backend: str, module: str, install: str):
    """Import ``module`` for prior ``backend`` or fail saying what to install."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ValidationError(f"prior '{backend}' needs the package that provides `{module}` ({exc}); install it with "
                              f"`{install}`, or use the weights-free default `--prior colmap`") from exc


def load_pretrained(backend: str, cls, name: str, device: str):
    """``cls.from_pretrained(name)`` on ``device`` in eval mode, or a ValidationError naming the weights."""
    try:
        model = cls.from_pretrained(name)
    except Exception as exc:  # hub errors differ between versions (OSError, HfHubHTTPError, ...)
        raise ValidationError(f"prior '{backend}': cannot load the weights {name!r} ({type(exc).__name__}: {exc}); "
                              f"they are downloaded from the Hugging Face hub on first use (needs network once), or "
                              f"pass a local folder holding them as checkpoint=...") from exc
    return model.to(device).eval()


def autocast(device: str, dtype: torch.dtype | None = None):
    """Mixed precision on CUDA as the packages' examples do (bfloat16 from compute capability 8, else
    float16, unless ``dtype`` says otherwise); plain float32 elsewhere."""
    if not str(device).startswith("cuda"):
        return torch.autocast("cpu", enabled=False)
    if dtype is None:
        dtype = torch.bfloat16 if torch.cuda.get_device_capability()[0] >= 8 else torch.float16
    return torch.autocast("cuda", dtype=dtype)


def patch_size(width: int, height: int, target_width: int, patch: int) -> tuple[int, int]:
    """(w, h): ``target_width`` wide (a multiple of ``patch``), height rounded to the nearest multiple of ``patch``."""
    if target_width % patch:
        raise ValueError(f"target width {target_width} is not a multiple of the patch size {patch}")
    h = max(patch, int(round(height * target_width / width / patch)) * patch)
    return target_width, h


def pixel_limited_size(width: int, height: int, max_pixels: int, patch: int) -> tuple[int, int]:
    """(w, h), multiples of ``patch`` with w * h <= ``max_pixels``, aspect as close as the grid allows."""
    scale = (max_pixels / (width * height)) ** 0.5
    k, m = max(1, round(width * scale / patch)), max(1, round(height * scale / patch))
    while k * m * patch * patch > max_pixels:
        if k / m > width / height:
            k -= 1
        else:
            m -= 1
    return max(1, k) * patch, max(1, m) * patch


def model_images(images: Tensor, size: tuple[int, int]) -> Tensor:
    """(N, H, W, 3) in [0, 1] -> (N, 3, h, w) in [0, 1] at ``size`` = (w, h), bilinear with antialiasing."""
    x = images.permute(0, 3, 1, 2).float()
    if (x.shape[-1], x.shape[-2]) == tuple(size):
        return x.contiguous()
    return F.interpolate(x, size=(size[1], size[0]), mode="bilinear", align_corners=False, antialias=True).clamp(0, 1)


def as_intrinsics(intrinsics, n: int, backend: str) -> Tensor | None:
    """Known K (3, 3) or (N, 3, 3) at working resolution as (N, 3, 3) float64, or None."""
    if intrinsics is None:
        return None
    K = torch.as_tensor(intrinsics, dtype=torch.float64)
    if K.shape == (3, 3):
        K = K.expand(n, 3, 3).clone()
    if K.shape != (n, 3, 3) or not torch.isfinite(K).all() or (K[:, 0, 0] <= 0).any() or (K[:, 1, 1] <= 0).any():
        raise ValidationError(f"prior '{backend}': intrinsics of shape {tuple(K.shape)}; expected finite (3, 3) or "
                              f"({n}, 3, 3) with positive focal lengths at the working resolution")
    return K


def resize_intrinsics(K: Tensor, src: tuple[int, int], dst: tuple[int, int]) -> Tensor:
    """Intrinsics (..., 3, 3) for images resized from ``src`` = (w, h) to ``dst`` = (W, H), pixel centre 0."""
    return scale_intrinsics(K, dst[0] / src[0], dst[1] / src[1])


def cam_to_world_to_extrinsics(c2w: Tensor) -> Tensor:
    """(N, 4, 4) world-to-camera from camera-to-world poses (N, 4, 4) or (N, 3, 4)."""
    return invert_extrinsics(homogeneous(c2w))


def homogeneous(T: Tensor) -> Tensor:
    """(N, 4, 4) from (N, 3, 4) or (N, 4, 4) rigid transforms."""
    T = T.double()
    if T.shape[-2:] == (4, 4):
        return T
    out = torch.zeros(*T.shape[:-2], 4, 4, dtype=T.dtype, device=T.device)
    out[..., :3, :] = T
    out[..., 3, 3] = 1.0
    return out


def fit_intrinsics(local_points: Tensor, weight: Tensor | None = None) -> Tensor:
    """Pinhole K (N, 3, 3) that best explains camera-frame point maps, per view.

    Solves x = fx * X / Z + cx and y = fy * Y / Z + cy by weighted least squares over the pixel
    grid (pixel centre (0, 0) top-left); pixels with Z <= 0 are ignored.

    Args:
        local_points: (N, h, w, 3) points in each camera's frame.
        weight: (N, h, w) non-negative weights (None: uniform).
    """
    n, h, w, _ = local_points.shape
    p = local_points.double()
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    z = p[..., 2]
    ok = z > 1e-9
    wt = (torch.ones_like(z) if weight is None else weight.double().clamp_min(0)) * ok
    K = torch.zeros(n, 3, 3, dtype=torch.float64)
    K[:, 2, 2] = 1
    for axis, grid in ((0, xs), (1, ys)):
        r = torch.where(ok, p[..., axis] / z.clamp_min(1e-9), torch.zeros_like(z))  # normalised coordinate
        s0, s1, s2 = wt.sum((1, 2)), (wt * r).sum((1, 2)), (wt * r * r).sum((1, 2))
        t0, t1 = (wt * grid).sum((1, 2)), (wt * r * grid).sum((1, 2))
        det = s0 * s2 - s1 * s1
        if (det.abs() < 1e-12).any() or (s0 < 2).any():
            raise ValidationError("prior: cannot fit intrinsics to the model's camera-frame points (too few valid "
                                  "pixels with positive depth)")
        K[:, axis, axis] = (s0 * t1 - s1 * t0) / det
        K[:, axis, 2] = (s2 * t0 - s1 * t1) / det
    return K


def prior_from_depth(depth: Tensor, conf: Tensor, extrinsics: Tensor, intrinsics: Tensor, scene: Scene,
                     source: str) -> Prior:
    """A ggpt prior at the scene's working resolution from a model's output at its own resolution.

    Args:
        depth: (N, h, w) z-depth in each camera (model resolution).
        conf: (N, h, w) confidence (any positive scale; clamped to >= MIN_CONF).
        extrinsics: (N, 4, 4) or (N, 3, 4) world-to-camera.
        intrinsics: (N, 3, 3) at (w, h), pixel centre (0, 0) top-left.
        scene: gives the working size (W, H).
        source: the backend's description (``Prior.source``).
    """
    n, h, w = depth.shape
    W, H = scene.views.width, scene.views.height
    if len(scene.views) != n or conf.shape != depth.shape or extrinsics.shape[0] != n or intrinsics.shape != (n, 3, 3):
        raise ValidationError(f"prior {source}: model output shapes disagree: depth {tuple(depth.shape)}, conf "
                              f"{tuple(conf.shape)}, extrinsics {tuple(extrinsics.shape)}, intrinsics "
                              f"{tuple(intrinsics.shape)}; expected {len(scene.views)} views")
    d = depth.detach().double().cpu()
    if not torch.isfinite(d).all():
        raise ValidationError(f"prior {source}: {int((~torch.isfinite(d)).sum())} non-finite depths in the model output")
    inv = 1.0 / d.clamp_min(1e-6)
    inv = _resize(inv, H, W)
    c = _resize(torch.nan_to_num(conf.detach().double().cpu(), nan=0.0), H, W).clamp_min(MIN_CONF)
    E = homogeneous(extrinsics.detach().cpu())
    K = resize_intrinsics(intrinsics.detach().double().cpu(), (w, h), (W, H))
    points = depth_to_world(1.0 / inv, E, K)
    cams = Cameras(E.float(), K.float(), W, H, source=f"prior {source}")
    return Prior(points.float(), c.float(), cams, source=source)


def _resize(x: Tensor, H: int, W: int) -> Tensor:
    """(N, h, w) -> (N, H, W) bilinear, pixel centres aligned (align_corners=False)."""
    if x.shape[-2:] == (H, W):
        return x
    return F.interpolate(x[:, None], size=(H, W), mode="bilinear", align_corners=False)[:, 0]
