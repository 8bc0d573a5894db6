"""Sparse bundle adjustment through pycolmap (Ceres), initialised from the prior (paper Sec. 3.1, Eq. 5).

Cameras and anchor points are refined jointly under a Cauchy loss on the pixel reprojection
error; only the cameras go on to the next stage. The gauge is fixed by three of the anchor
points (COLMAP's THREE_POINTS), so the result stays in the prior's frame, next to the cameras
of views left out of BA; a second pass with TWO_CAMS_FROM_WORLD, well-conditioned near the optimum,
removes the bias of the three inexact points (``BAConfig.gauges``; docs/decisions.md#ba-gauge). The
three points move the frame a little; a similarity then puts the first adjusted camera back on its
prior pose, with the prior's length of its widest baseline.

The Cauchy scale is in pixels: COLMAP's residuals are pixel reprojection errors, and Ceres'
CauchyLoss(a) = a² log(1 + r²/a²) down-weights residuals beyond a; a = 1 px
(docs/decisions.md#ba-cauchy-scale).

pycolmap 3.12 and 4.x differ in two places, handled by the shims below: the Ceres options
(loss, solver) moved from ``BundleAdjustmentOptions`` to ``BundleAdjustmentOptions.ceres``, and
``BundleAdjuster.solve()`` returns a ``BundleAdjustmentSummary`` wrapping the Ceres summary.
(``Image.cam_from_world`` became a method; ``ggpt.io.colmap.cam_from_world`` handles that.)

A focal length that the tracks barely observe can be refined under a prior instead of being
fixed or left free (``BAConfig.focal_prior``): one more residual per focal parameter of each
camera, (f - f0) / (sigma f0) with f0 its starting value, added to pycolmap's own Ceres problem (``_FocalPrior``; it needs
``create_default_ceres_bundle_adjuster``, pycolmap 4.x, and pyceres; without them the focal stays
fixed and the log says so). Against thousands of pixel residuals it only decides where the images are indifferent
to the focal, and lets it move where they are not.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from torch import Tensor

from ggpt.sfm.tracks import Tracks
from ggpt.types import Cameras

log = logging.getLogger(__name__)


@dataclass
class BAConfig:
    """Bundle-adjustment options; defaults follow the paper and DESIGN section 4."""

    camera_model: str = "SIMPLE_PINHOLE"  # or "PINHOLE"
    shared_camera: bool = True  # one intrinsics for all views (False: one camera per view)
    refine_focal: bool = True  # whether the focal is observable is the SfM stage's call (``ggpt.sfm.pipeline.focal_is_free``)
    refine_principal_point: bool = False
    # with refine_focal: relative std of a Gaussian prior on each focal at its start (0: none); the SfM
    # stage sets it where the surface is too shallow to observe the focal (``SfMConfig.shallow_focal_prior``)
    focal_prior: float = 0.0
    # std (deg) of a Gaussian prior on each adjusted view's rotation at its start (0: none). Off: it helps rings
    # but shrinks wrong turns on objects under the trust region (docs/learned-matching.md#rotation-prior)
    rotation_prior_deg: float = 0.0
    loss_scale_px: float = 1.0  # Cauchy scale of L_r, in pixels of reprojection error (module docstring)
    # looser than Ceres' default: several times faster at the same pose AUC and camera errors
    # (docs/decisions.md#ba-function-tolerance)
    function_tolerance: float = 1e-4
    max_iterations: int = 100
    min_tracks: int = 32  # fewer tracks than this: BA is not attempted
    num_threads: int = 1  # one Ceres thread was faster than all (2) cores here; raise on many-core machines
    # pycolmap.BundleAdjustmentGauge per pass: three fixed points bring the solve into the basin,
    # then two fixed cameras remove the bias of those (prior, hence inexact) points
    gauges: tuple[str, ...] = ("THREE_POINTS", "TWO_CAMS_FROM_WORLD")


@dataclass
class BAResult:
    """What BA returns: the cameras to use and how the solve went."""

    cameras: Cameras
    converged: bool
    initial_cost: float = float("nan")
    final_cost: float = float("nan")
    iterations: int = 0
    num_tracks: int = 0
    num_observations: int = 0
    message: str = ""
    info: dict = field(default_factory=dict)


def _ceres(options):
    """The Ceres part of BundleAdjustmentOptions (``.ceres`` in pycolmap 4.x, the options themselves in 3.12)."""
    return getattr(options, "ceres", options)


def _ceres_summary(summary):
    """The Ceres solver summary (wrapped as ``.ceres_summary`` in pycolmap 4.x, returned directly in 3.12)."""
    return getattr(summary, "ceres_summary", summary)


def ba_options(config: BAConfig):
    """pycolmap.BundleAdjustmentOptions for ``config`` (either pycolmap API)."""
    import pycolmap

    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = config.refine_focal
    opts.refine_principal_point = config.refine_principal_point
    opts.refine_extra_params = False
    opts.print_summary = False
    ceres = _ceres(opts)
    ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
    ceres.loss_function_scale = config.loss_scale_px
    ceres.solver_options.function_tolerance = config.function_tolerance
    ceres.solver_options.max_num_iterations = config.max_iterations
    ceres.solver_options.num_threads = config.num_threads
    return opts


def _focal_prior_cost(f0: tuple[float, ...], idx: tuple[int, ...], sigma: float, size: int):
    """A Ceres cost function of one camera's parameter block (``size`` parameters): one residual
    (p[j] - f0) / (sigma f0) per focal parameter j in ``idx`` (SIMPLE_PINHOLE f; PINHOLE fx, fy),
    ``f0`` their starting values."""
    import pyceres

    class _FocalPrior(pyceres.CostFunction):
        def __init__(self) -> None:
            super().__init__()
            self.set_num_residuals(len(idx))
            self.set_parameter_block_sizes([size])

        def Evaluate(self, parameters, residuals, jacobians):  # noqa: N802 (Ceres' name)
            for r, (j, f) in enumerate(zip(idx, f0)):
                residuals[r] = (parameters[0][j] - f) / (sigma * f)
            if jacobians is not None and jacobians[0] is not None:
                jacobians[0][:] = 0.0  # row-major (residuals, parameters)
                for r, (j, f) in enumerate(zip(idx, f0)):
                    jacobians[0][r * size + j] = 1.0 / (sigma * f)
            return True

    return _FocalPrior()


def _rotation_prior_cost(p0: np.ndarray, sigma_deg: float):
    """A Ceres cost function of one pose block (pycolmap's Rigid3d params: quaternion x, y, z, w, then
    the translation): four residuals (q - q0) / (sigma / 2), so that a turn of sigma costs about one."""
    import pyceres

    w = 2.0 / np.radians(sigma_deg)
    start, size = np.array(p0, dtype=np.float64), len(p0)

    class _RotationPrior(pyceres.CostFunction):
        def __init__(self) -> None:
            super().__init__()
            self.set_num_residuals(4)
            self.set_parameter_block_sizes([size])

        def Evaluate(self, parameters, residuals, jacobians):  # noqa: N802 (Ceres' name)
            for j in range(4):
                residuals[j] = w * (parameters[0][j] - start[j])
            if jacobians is not None and jacobians[0] is not None:
                jacobians[0][:] = 0.0  # row-major (residuals, parameters)
                for j in range(4):
                    jacobians[0][j * size + j] = w
            return True

    return _RotationPrior()


def _adjuster(opts, ba_config, rec, config: BAConfig, focal0: dict[int, tuple[float, ...]], keep: list,
              rotations0: list = ()):
    """pycolmap's default bundle adjuster, with ``config.focal_prior`` on every camera's focal
    (centred at ``focal0``, by camera id) and ``config.rotation_prior_deg`` on every rotation in
    ``rotations0`` ((start, the pose's parameter block) pairs; empty: none). The cost objects go
    into ``keep``: Ceres does not own them, so they must outlive the solve."""
    import pycolmap

    focal = config.refine_focal and config.focal_prior > 0
    if not (focal or rotations0):
        return pycolmap.create_default_bundle_adjuster(opts, ba_config, rec)
    import pyceres  # noqa: F401 (registers ceres::Problem, the type of ``adjuster.problem``)

    adjuster = pycolmap.create_default_ceres_bundle_adjuster(opts, ba_config, rec)
    problem = adjuster.problem
    for q0, block in rotations0:  # a held or gauge-fixed pose is constant: Ceres asks it for no Jacobian
        if problem.has_parameter_block(block) and not problem.is_parameter_block_constant(block):
            cost = _rotation_prior_cost(q0, config.rotation_prior_deg)
            keep.append(cost)
            problem.add_residual_block(cost, None, [block])
    for cam_id, f0 in focal0.items() if focal else ():
        camera = rec.camera(cam_id)
        params = camera.params
        if problem.has_parameter_block(params):
            cost = _focal_prior_cost(f0, tuple(camera.focal_length_idxs()), config.focal_prior, len(params))
            keep.append(cost)
            problem.add_residual_block(cost, None, [params])
    keep.append(adjuster)  # its problem refers to the costs above: both live until the last pass is read
    return adjuster


def _can_take_prior(pycolmap) -> bool:
    """Whether a prior (focal or rotation) can be added: pycolmap 4.x's Ceres adjuster and pyceres are both there."""
    import importlib.util

    return hasattr(pycolmap, "create_default_ceres_bundle_adjuster") and importlib.util.find_spec("pyceres") is not None


def build_reconstruction(cameras: Cameras, views: list[int], points: Tensor, tracks: Tracks, config: BAConfig):
    """A pycolmap Reconstruction of the given views, anchor points and track observations.

    Image ids are view index + 1; camera ids are 1 (shared) or view index + 1. Pixels get the
    COLMAP +0.5 shift here (``ggpt.io.colmap`` converts cameras the same way).

    Args:
        cameras: all N cameras (poses and intrinsics of the prior).
        views: the views to include.
        points: (M, 3) initial points of the tracks.
        tracks: M tracks; observations in views not listed are ignored.
    Returns:
        the reconstruction and the ids of its 3D points, (M,) int64 (-1 for tracks left out).
    """
    import pycolmap

    from ggpt.io.colmap import COLMAP_PIXEL_SHIFT, add_camera_and_image, colmap_camera

    K = cameras.intrinsics.double().numpy()
    ext = cameras.extrinsics.double().numpy()
    include = torch.zeros(len(cameras), dtype=torch.bool)
    include[views] = True
    vis = (tracks.visible & include[None]).numpy()
    n_obs = vis.sum(1)
    use = n_obs >= 2
    pix = tracks.pixels.double().numpy() + COLMAP_PIXEL_SHIFT
    # keypoint index of every (track, view) observation inside its image
    kp_idx = np.cumsum(vis, axis=0) - 1
    rec = pycolmap.Reconstruction()
    shared_K = K[views].mean(0)
    for i in views:
        cam_id = 1 if config.shared_camera else i + 1
        Ki = shared_K if config.shared_camera else K[i]
        cam = colmap_camera(Ki, cameras.width, cameras.height, camera_id=cam_id, model=config.camera_model)
        add_camera_and_image(rec, cam, f"{i:06d}", i + 1, ext[i], pix[vis[:, i], i])
    ids = np.full(len(vis), -1, dtype=np.int64)
    xyz = points.double().numpy()
    jj, kk = np.nonzero(vis & use[:, None])  # observations of the used tracks, grouped by track
    image_id, point2d = (kk + 1).tolist(), kp_idx[jj, kk].tolist()
    bounds = np.searchsorted(jj, np.arange(len(vis) + 1)).tolist()
    for j in np.nonzero(use)[0].tolist():  # one pycolmap call per point: the cost of building is here
        track = pycolmap.Track()
        for o in range(bounds[j], bounds[j + 1]):
            track.add_element(image_id[o], point2d[o])
        ids[j] = rec.add_point3D(xyz[j], track)
    return rec, ids


def field_of_view_deg(cameras: Cameras, views: list[int]) -> float:
    """Horizontal field of view (degrees) at the mean focal length of ``views``."""
    focal = float(cameras.intrinsics[views, 0, 0].double().mean())
    return float(np.degrees(2 * np.arctan(cameras.width / 2 / focal)))


def bundle_adjust(cameras: Cameras, points: Tensor, tracks: Tracks, views: list[int] | None = None,
                  config: BAConfig = BAConfig(), held: list[int] | tuple[int, ...] = ()) -> BAResult:
    """Refine poses (and the focal length) of ``views`` from the tracks; keep the prior on failure.

    Args:
        cameras: N prior cameras.
        points: (M, 3) initial 3D points of the tracks (the prior's points at the anchors).
        tracks: M tracks (pixels (M, N, 2), visible (M, N)).
        views: views in the problem (default all); the others keep their cameras.
        held: views among them whose poses stay fixed (too weakly constrained to move); with any,
            the gauge is theirs and the result is not moved back to the prior frame.
    Returns:
        BAResult; ``converged`` is False (and the cameras are the prior's) when there were too few
        tracks, the final cost is not below the initial one, or the result is not finite.
    """
    import pycolmap

    from ggpt.io.colmap import cam_from_world, intrinsics_from_colmap

    views = list(range(len(cameras))) if views is None else sorted(views)
    if len(views) < 2:
        return _failed(cameras, f"BA needs >= 2 views, got {len(views)}", 0, 0)
    t0 = time.perf_counter()
    rec, ids = build_reconstruction(cameras, views, points, tracks, config)
    t_build = time.perf_counter() - t0
    num_tracks = int((ids >= 0).sum())
    num_obs = int(rec.compute_num_observations())
    if num_tracks < config.min_tracks:
        return _failed(cameras, f"only {num_tracks} tracks seen in >= 2 views (need {config.min_tracks})",
                       num_tracks, num_obs)
    if config.refine_focal and config.focal_prior > 0 and not _can_take_prior(pycolmap):
        log.warning("BA: this pycolmap (%s) or a missing pyceres cannot take a prior on the focal; the focal "
                    "stays fixed", getattr(pycolmap, "__version__", "?"))
        config = replace(config, refine_focal=False)
    if config.rotation_prior_deg > 0 and not _can_take_prior(pycolmap):
        log.warning("BA: this pycolmap (%s) or a missing pyceres cannot take a prior on the rotations; BA runs "
                    "without it", getattr(pycolmap, "__version__", "?"))
        config = replace(config, rotation_prior_deg=0.0)
    opts = ba_options(config)
    focal0 = {int(cam_id): tuple(float(cam.params[j]) for j in cam.focal_length_idxs())
              for cam_id, cam in rec.cameras.items()}
    costs: list = []
    rotations0 = [(np.array(p), p) for p in (rec.frame(rec.image(i + 1).frame_id).rig_from_world.params
                                            for i in views)] if config.rotation_prior_deg > 0 else []
    t0 = time.perf_counter()
    init, iterations = float("nan"), 0
    held = sorted(set(held) & set(views))
    gauges = config.gauges if not held else (config.gauges[-1],)
    for k, gauge in enumerate(gauges):
        ba_config = pycolmap.BundleAdjustmentConfig()
        for i in views:
            ba_config.add_image(i + 1)
        for i in held:
            ba_config.set_constant_rig_from_world_pose(rec.image(i + 1).frame_id)
        if not held:
            ba_config.fix_gauge(getattr(pycolmap.BundleAdjustmentGauge, gauge))
        summary = _ceres_summary(_adjuster(opts, ba_config, rec, config, focal0, costs, rotations0).solve())
        init = float(summary.initial_cost) if k == 0 else init
        iterations += int(summary.num_successful_steps + summary.num_unsuccessful_steps)
    t_solve = time.perf_counter() - t0
    final = float(summary.final_cost)
    ext = cameras.extrinsics.clone()
    K = cameras.intrinsics.clone()
    for i in views:
        image = rec.image(i + 1)
        ext[i] = torch.from_numpy(cam_from_world(image)).float()
        K[i] = torch.from_numpy(intrinsics_from_colmap(rec.camera(image.camera_id))).float()
    if not held:
        ext = _back_to_prior_frame(ext, cameras.extrinsics, views)
    finite = bool(torch.isfinite(ext).all() and torch.isfinite(K).all() and (K[:, 0, 0] > 0).all())
    improved = np.isfinite(final) and (final < init or final == init == 0.0)
    result = BAResult(cameras, False, init, final, iterations, num_tracks, num_obs, summary.message,
                      {"termination": str(summary.termination_type), "time_build_s": t_build,
                       "time_solve_s": t_solve, "held_views": held, "refine_focal": config.refine_focal,
                       "focal_prior": config.focal_prior if config.refine_focal else 0.0})
    if not (finite and improved):
        why = "non-finite cameras" if not finite else f"final cost {final:.4g} not below initial {init:.4g}"
        return _failed(cameras, why, num_tracks, num_obs, result)
    result.cameras = replace(cameras, extrinsics=ext, intrinsics=K)
    result.converged = True
    return result


def _back_to_prior_frame(ext: Tensor, prior_ext: Tensor, views: list[int]) -> Tensor:
    """Move BA cameras by the similarity that puts the first adjusted view back on its prior pose
    and gives the widest adjusted baseline from it its prior length (the two-camera gauge), so the
    cameras of views left out of BA stay consistent with the adjusted ones."""
    from ggpt.geometry.align import Sim3

    a = views[0]
    centres = -(ext[:, :3, :3].transpose(1, 2) @ ext[:, :3, 3:])[..., 0]
    prior_centres = -(prior_ext[:, :3, :3].transpose(1, 2) @ prior_ext[:, :3, 3:])[..., 0]
    b = max(views[1:], key=lambda i: float((centres[i] - centres[a]).norm()))
    base = float((centres[b] - centres[a]).norm())
    scale = float((prior_centres[b] - prior_centres[a]).norm()) / base if base > 0 else 1.0
    R = prior_ext[a, :3, :3].T @ ext[a, :3, :3]
    sim = Sim3(scale, R, prior_centres[a] - scale * R @ centres[a])
    out = ext.clone()
    out[views] = sim.transform_extrinsics(ext[views])
    return out


def _failed(cameras: Cameras, why: str, num_tracks: int, num_obs: int, result: BAResult | None = None) -> BAResult:
    log.warning("bundle adjustment failed (%s); keeping the prior's cameras", why)
    result = result or BAResult(cameras, False, num_tracks=num_tracks, num_observations=num_obs)
    result.cameras, result.converged, result.message = cameras, False, why
    return result


def weak_views(tracks: Tracks, views: list[int], width: int, height: int, min_observations: int = 50,
               min_cells: int = 4, grid: int = 4) -> list[int]:
    """Views whose multi-view observations are too few or too clustered for BA to place them.

    An observation counts when its track is seen in at least two of ``views``; spread is the
    number of cells of a ``grid`` x ``grid`` partition of the image that hold one.

    Returns:
        the weak views (sorted).
    """
    include = torch.zeros(tracks.visible.shape[1], dtype=torch.bool)
    include[views] = True
    vis = tracks.visible & include[None]
    vis &= (vis.sum(1) >= 2)[:, None]
    weak = []
    for v in views:
        p = tracks.pixels[vis[:, v], v]
        cx = (p[:, 0] / width * grid).long().clamp(0, grid - 1)
        cy = (p[:, 1] / height * grid).long().clamp(0, grid - 1)
        cells = len(torch.unique(cy * grid + cx)) if len(p) else 0
        if len(p) < min_observations or cells < min_cells:
            weak.append(v)
    return weak
