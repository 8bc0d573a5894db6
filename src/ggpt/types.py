"""Plain data types that move between the stages of ggpt.

Conventions (DESIGN.md section 3): OpenCV camera axes, 4x4 world-to-camera
extrinsics, 3x3 linear pinhole intrinsics with the top-left pixel centre at
(0, 0), pixel coordinates (x, y) = (column, row). All tensors are float32 on the
CPU unless a stage moves them; every constructor validates shapes, dtypes and
finiteness, so a bad array fails where it enters, not three stages later.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import torch
from torch import Tensor


class ValidationError(ValueError):
    """Raised when data entering ggpt has the wrong shape, dtype or values."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a command, with a message that says what was kept and how to go on."""


def _check(t: object, name: str, shape: tuple, *, dtype_kind: str = "float",
           finite: bool = True, source: str = "") -> Tensor:
    """Check a tensor against an expected shape; ``None`` entries are free, ints fixed.

    Returns the tensor (floats converted to float32).
    """
    where = f" in {source}" if source else ""
    if not isinstance(t, Tensor):
        raise ValidationError(f"{name}{where}: expected a torch.Tensor of shape {_fmt(shape)}, got {type(t).__name__}")
    if t.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, t.shape)):
        raise ValidationError(f"{name}{where}: expected shape {_fmt(shape)}, got {tuple(t.shape)}")
    if dtype_kind == "float":
        if not t.is_floating_point():
            raise ValidationError(f"{name}{where}: expected a floating-point array, got {t.dtype}")
        t = t.float()
        if finite and t.numel() and not torch.isfinite(t).all():
            bad = int((~torch.isfinite(t)).sum())
            raise ValidationError(f"{name}{where}: {bad} non-finite values (NaN or inf); expected all finite")
    elif dtype_kind == "bool" and t.dtype != torch.bool:
        raise ValidationError(f"{name}{where}: expected dtype bool, got {t.dtype}")
    elif dtype_kind == "int" and (t.is_floating_point() or t.dtype == torch.bool):
        raise ValidationError(f"{name}{where}: expected an integer dtype, got {t.dtype}")
    return t


def _fmt(shape: tuple) -> str:
    return "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"


@dataclass
class Cameras:
    """N pinhole cameras at one image size.

    Attributes:
        extrinsics: (N, 4, 4) world-to-camera.
        intrinsics: (N, 3, 3) linear pinhole, pixel centre (0, 0) top-left.
        width, height: the image size these intrinsics refer to.
    """

    extrinsics: Tensor
    intrinsics: Tensor
    width: int
    height: int
    source: str = field(default="", repr=False, compare=False)

    def __post_init__(self) -> None:
        self.extrinsics = _check(self.extrinsics, "extrinsics", (None, 4, 4), source=self.source)
        n = self.extrinsics.shape[0]
        self.intrinsics = _check(self.intrinsics, "intrinsics", (n, 3, 3), source=self.source)
        bottom = self.extrinsics[:, 3]
        expected = torch.tensor([0.0, 0.0, 0.0, 1.0])
        if not torch.allclose(bottom, expected.expand_as(bottom), atol=1e-4):
            raise ValidationError(f"extrinsics{' in ' + self.source if self.source else ''}: "
                                  "last row of every 4x4 matrix must be [0, 0, 0, 1]")
        if (self.intrinsics[:, 0, 0] <= 0).any() or (self.intrinsics[:, 1, 1] <= 0).any():
            raise ValidationError(f"intrinsics{' in ' + self.source if self.source else ''}: focal lengths must be positive")
        if self.width <= 0 or self.height <= 0:
            raise ValidationError(f"camera image size must be positive, got {self.width}x{self.height}")

    def __len__(self) -> int:
        return self.extrinsics.shape[0]

    @property
    def R(self) -> Tensor:
        """(N, 3, 3) world-to-camera rotations."""
        return self.extrinsics[:, :3, :3]

    @property
    def t(self) -> Tensor:
        """(N, 3) world-to-camera translations."""
        return self.extrinsics[:, :3, 3]

    @property
    def centers(self) -> Tensor:
        """(N, 3) camera centres in world coordinates."""
        return -(self.R.transpose(1, 2) @ self.t[..., None])[..., 0]

    @property
    def proj(self) -> Tensor:
        """(N, 3, 4) projection matrices K @ [R | t]."""
        return self.intrinsics @ self.extrinsics[:, :3]

    def subset(self, idx: list[int] | Tensor) -> "Cameras":
        return replace(self, extrinsics=self.extrinsics[idx], intrinsics=self.intrinsics[idx])

    def scaled(self, width: int, height: int) -> "Cameras":
        """The same cameras for images resized to ``width`` x ``height``."""
        from ggpt.geometry.camera import scale_intrinsics

        K = scale_intrinsics(self.intrinsics, width / self.width, height / self.height)
        return replace(self, intrinsics=K, width=width, height=height)


@dataclass
class Views:
    """N images at working resolution.

    Attributes:
        images: (N, H, W, 3) float32 RGB in [0, 1].
        names: N file names (stems identify the view in every output).
        original_sizes: N (width, height) of the files as read.
    """

    images: Tensor
    names: list[str]
    original_sizes: list[tuple[int, int]]

    def __post_init__(self) -> None:
        self.images = _check(self.images, "images", (None, None, None, 3))
        n = self.images.shape[0]
        if len(self.names) != n or len(self.original_sizes) != n:
            raise ValidationError(f"Views: {n} images but {len(self.names)} names and "
                                  f"{len(self.original_sizes)} original sizes")

    def __len__(self) -> int:
        return self.images.shape[0]

    @property
    def height(self) -> int:
        return self.images.shape[1]

    @property
    def width(self) -> int:
        return self.images.shape[2]

    def gray(self) -> Tensor:
        """(N, H, W) luminance in [0, 1]."""
        w = torch.tensor([0.299, 0.587, 0.114], dtype=self.images.dtype)
        return self.images @ w

    def subset(self, idx: list[int]) -> "Views":
        return Views(self.images[idx], [self.names[i] for i in idx], [self.original_sizes[i] for i in idx])


@dataclass
class Prior:
    """A feed-forward prediction: dense point maps, confidence and cameras.

    Attributes:
        points: (N, H, W, 3) point maps in one (arbitrary similarity) world frame.
        conf: (N, H, W) confidence, larger is more confident (any positive scale).
        cameras: the predicted cameras at the same H, W.
        registered: (N,) bool, False for a view the backend could not place (its camera and points
            are placeholders and must not be used); None when every view is placed.
    """

    points: Tensor
    conf: Tensor
    cameras: Cameras
    source: str = field(default="", repr=False, compare=False)
    registered: Tensor | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        self.points = _check(self.points, "points", (None, None, None, 3), source=self.source)
        n, h, w, _ = self.points.shape
        self.conf = _check(self.conf, "conf", (n, h, w), source=self.source)
        if len(self.cameras) != n:
            raise ValidationError(f"prior{' ' + self.source if self.source else ''}: {n} point maps but "
                                  f"{len(self.cameras)} cameras")
        if (self.cameras.width, self.cameras.height) != (w, h):
            raise ValidationError(f"prior{' ' + self.source if self.source else ''}: point maps are {w}x{h} but "
                                  f"cameras refer to {self.cameras.width}x{self.cameras.height}")
        if self.registered is not None:
            self.registered = torch.as_tensor(self.registered, dtype=torch.bool).reshape(-1)
            if len(self.registered) != n:
                raise ValidationError(f"prior{' ' + self.source if self.source else ''}: {n} point maps but "
                                      f"{len(self.registered)} registered flags")

    def __len__(self) -> int:
        return self.points.shape[0]

    def unregistered(self) -> list[int]:
        """Indices of the views the backend could not place."""
        return [] if self.registered is None else [int(i) for i in torch.nonzero(~self.registered).ravel()]

    def subset(self, idx: list[int]) -> "Prior":
        reg = None if self.registered is None else self.registered[idx]
        return Prior(self.points[idx], self.conf[idx], self.cameras.subset(idx), source=self.source, registered=reg)


@dataclass
class GroundTruth:
    """Metric ground truth of a scene at working resolution.

    Attributes:
        depths: (N, H, W) z-depth in metres; 0 marks invalid.
        cameras: metric cameras at the same H, W.
    """

    depths: Tensor
    cameras: Cameras

    def __post_init__(self) -> None:
        self.depths = _check(self.depths, "depths", (None, None, None), finite=False)
        self.depths = torch.where(torch.isfinite(self.depths) & (self.depths > 0), self.depths,
                                  torch.zeros_like(self.depths))
        n, h, w = self.depths.shape
        if len(self.cameras) != n:
            raise ValidationError(f"ground truth: {n} depth maps but {len(self.cameras)} cameras")
        if (self.cameras.width, self.cameras.height) != (w, h):
            raise ValidationError(f"ground truth: depth maps are {w}x{h} but cameras refer to "
                                  f"{self.cameras.width}x{self.cameras.height}")

    @property
    def valid(self) -> Tensor:
        """(N, H, W) bool, pixels with a depth measurement."""
        return self.depths > 0

    def points(self) -> Tensor:
        """(N, H, W, 3) ground-truth world points (invalid pixels hold garbage; use ``valid``)."""
        from ggpt.geometry.camera import depth_to_world

        return depth_to_world(self.depths, self.cameras.extrinsics, self.cameras.intrinsics)

    def subset(self, idx: list[int]) -> "GroundTruth":
        return GroundTruth(self.depths[idx], self.cameras.subset(idx))


@dataclass
class Scene:
    """Everything known about one scene: its views and optionally ground truth and a prior."""

    views: Views
    gt: GroundTruth | None = None
    prior: Prior | None = None
    root: str = ""

    def __len__(self) -> int:
        return len(self.views)


@dataclass
class Matches:
    """Dense per-pixel correspondences of the P ordered pairs of N views that were matched.

    Only the matched pairs are stored (``ggpt.matching.pairs`` chooses them), so memory grows with
    P, not N^2: 16 bytes per pixel and pair (float32 warp x, y, certainty, cycle error), i.e.
    P * H * W * 16 bytes; at width 518 (518 x 388) that is 3.2 MB a pair.

    Attributes:
        pairs: (P, 2) long, the ordered pairs (i, k), i != k, each at most once. Pair selection
            adds both directions of a pair (the cycle error of i -> k needs k -> i).
        warp: (P, H, W, 2) T[p, v, u] = pixel (x, y) in view k of pixel (u, v) of view i, p = (i, k).
        certainty: (P, H, W) C in [0, 1].
        cycle_error: (P, H, W) |T[k, i, T[i, k, u]] - u| in pixels (inf where undefined).
        num_views: N.
        selection: how the pairs were chosen (``ggpt.matching.pairs.PairSelection``), when known.
    """

    pairs: Tensor
    warp: Tensor
    certainty: Tensor
    cycle_error: Tensor
    num_views: int
    selection: object = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.pairs = _check(self.pairs, "pairs", (None, 2), dtype_kind="int").long()
        p = len(self.pairs)
        self.warp = _check(self.warp, "warp", (p, None, None, 2), finite=False)
        h, w = self.warp.shape[1:3]
        self.certainty = _check(self.certainty, "certainty", (p, h, w))
        self.cycle_error = _check(self.cycle_error, "cycle_error", (p, h, w), finite=False)
        n = int(self.num_views)
        if p and (int(self.pairs.min()) < 0 or int(self.pairs.max()) >= n):
            raise ValidationError(f"pairs: view indices must lie in [0, {n}), got {self.pairs.min()}..{self.pairs.max()}")
        if p and bool((self.pairs[:, 0] == self.pairs[:, 1]).any()):
            raise ValidationError("pairs: a view cannot be matched to itself")
        index = torch.full((n, n), -1, dtype=torch.long)
        index[self.pairs[:, 0], self.pairs[:, 1]] = torch.arange(p)
        if int((index >= 0).sum()) != p:
            raise ValidationError("pairs: an ordered pair is listed twice")
        self.index = index

    def __len__(self) -> int:
        return self.num_views

    @property
    def height(self) -> int:
        return self.warp.shape[1]

    @property
    def width(self) -> int:
        return self.warp.shape[2]

    def pair(self, i: int, k: int) -> int:
        """Index of the ordered pair (i, k) in ``pairs``, -1 when it was not matched."""
        return int(self.index[i, k])

    def outgoing(self, i: int) -> tuple[list[int], list[int]]:
        """The views k that view i was matched to, and the indices of the pairs (i, k)."""
        ks = torch.nonzero(self.index[i] >= 0, as_tuple=True)[0]
        return ks.tolist(), self.index[i, ks].tolist()

    def per_view_any(self, mask: Tensor) -> Tensor:
        """(N, H, W) bool: pixels of each view i where ``mask`` (P, H, W) holds for some pair (i, k)."""
        out = torch.zeros(self.num_views, self.height, self.width, dtype=torch.bool)
        for p, (i, _) in enumerate(self.pairs.tolist()):
            out[i] |= mask[p]
        return out

    def dense(self) -> tuple[Tensor, Tensor, Tensor]:
        """(N, N, H, W, 2) warp, (N, N, H, W) certainty and cycle error; unmatched pairs warp to
        (-1, -1) with certainty 0 and cycle error inf. For small N (tests, benchmarks)."""
        n, h, w = self.num_views, self.height, self.width
        warp = torch.full((n, n, h, w, 2), -1.0)
        cert = torch.zeros(n, n, h, w)
        cyc = torch.full((n, n, h, w), float("inf"))
        i, k = self.pairs[:, 0], self.pairs[:, 1]
        warp[i, k], cert[i, k], cyc[i, k] = self.warp, self.certainty, self.cycle_error
        return warp, cert, cyc

    @classmethod
    def from_dense(cls, warp: Tensor, certainty: Tensor, cycle_error: Tensor,
                   pairs: Tensor | None = None) -> "Matches":
        """Matches of ``pairs`` (default: every ordered pair i != k) from (N, N, H, W, ...) arrays."""
        n = warp.shape[0]
        if warp.ndim != 5 or warp.shape[1] != n:
            raise ValidationError(f"warp: expected (N, N, H, W, 2), got {tuple(warp.shape)}")
        if pairs is None:
            i, k = torch.nonzero(~torch.eye(n, dtype=torch.bool), as_tuple=True)
            pairs = torch.stack([i, k], 1)
        i, k = pairs[:, 0], pairs[:, 1]
        return cls(pairs, warp[i, k], certainty[i, k], cycle_error[i, k], n)


@dataclass
class SfMResult:
    """The output of the SfM stage.

    Attributes:
        cameras: cameras after bundle adjustment (the prior's where BA failed).
        points: (M, 3) triangulated sparse cloud X_s in the prior's frame.
        colors: (M, 3) float RGB in [0, 1].
        obs_point: (K,) long, index into ``points`` of each observation.
        obs_view: (K,) long, the view of each observation.
        obs_pixel: (K, 2) float (x, y) pixel of each observation.
        guidance: (N, H, W, 3) X_s averaged per pixel (the links x_{d->s}); zero where unlinked.
        guidance_mask: (N, H, W) bool, pixels linked to X_s.
        excluded_views: views left out of BA and DLT (no matches to any other view).
        ba_converged: whether BA's cameras were accepted by the held-out test (``ggpt.sfm.acceptance``);
            False means the prior's cameras were kept.
        timings: seconds per sub-stage.
        ba_report: what BA did and why (``ba_decision``, ``ba_reason``, track counts, held-out errors).
    """

    cameras: Cameras
    points: Tensor
    colors: Tensor
    obs_point: Tensor
    obs_view: Tensor
    obs_pixel: Tensor
    guidance: Tensor
    guidance_mask: Tensor
    excluded_views: list[int] = field(default_factory=list)
    ba_converged: bool = True
    timings: dict[str, float] = field(default_factory=dict)
    ba_report: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.points = _check(self.points, "points", (None, 3))
        m = self.points.shape[0]
        self.colors = _check(self.colors, "colors", (m, 3))
        self.obs_point = _check(self.obs_point, "obs_point", (None,), dtype_kind="int")
        k = self.obs_point.shape[0]
        self.obs_view = _check(self.obs_view, "obs_view", (k,), dtype_kind="int")
        self.obs_pixel = _check(self.obs_pixel, "obs_pixel", (k, 2))
        n = len(self.cameras)
        self.guidance = _check(self.guidance, "guidance", (n, self.cameras.height, self.cameras.width, 3))
        self.guidance_mask = _check(self.guidance_mask, "guidance_mask", (n, self.cameras.height, self.cameras.width),
                                    dtype_kind="bool")


@dataclass
class Reconstruction:
    """The final product: refined dense point maps and cameras.

    Attributes:
        points: (N, H, W, 3) refined dense point maps X^_d.
        conf: (N, H, W) confidence of the refinement (or the prior's).
        cameras: the cameras that go with the points.
        colors: (N, H, W, 3) RGB in [0, 1].
        method: which refiner produced it ("prior", "baseline", "ggpt", "ggpt_baseline").
    """

    points: Tensor
    conf: Tensor
    cameras: Cameras
    colors: Tensor
    method: str = "prior"

    def __post_init__(self) -> None:
        self.points = _check(self.points, "points", (None, None, None, 3))
        n, h, w, _ = self.points.shape
        self.conf = _check(self.conf, "conf", (n, h, w))
        self.colors = _check(self.colors, "colors", (n, h, w, 3))
