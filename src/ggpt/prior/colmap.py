"""Prior backend ``colmap``: classical SfM (pycolmap) plus densified sparse depth; no weights, no GPU.

1. The views are written at the working resolution (width 518) into a temporary folder: every
   later stage works there, so cameras need no rescaling, and the originals (often not much
   larger for the 4-50 photo captures ggpt targets) would cost SIFT time without changing
   what the prior is used for.
2. SIFT features (OpenCV, shared with ``ggpt.matching.sparse``) into a pycolmap database,
   exhaustive matching with geometric verification, then mapping with one shared camera
   (SIMPLE_PINHOLE with a refined focal length, or the given ``intrinsics`` held fixed): global
   (GLOMAP) and incremental SfM both run; the model with the most registered views is kept, and
   among equals the one more verified matches agree with (``epipolar_support``): either mapper
   can place every view wrongly at a low reprojection error.
3. Views COLMAP left out are placed by PnP (RANSAC + refinement, fixed intrinsics) on their
   verified matches to the model's 3D points; a view with too few such matches is not placed:
   ``Prior.registered`` is False there (its camera is a placeholder), and the run leaves it out.
   Either way it is logged and recorded in ``ColmapReport`` and ``Prior.source``.
4. Each view's dense point map comes from the sparse depths it observes, interpolated by the
   edge-aware, plane-exact ``ggpt.prior._densify.densify_depth``; confidence falls with the
   distance to the nearest sample.

The output is ggpt's prior: world-to-camera extrinsics in COLMAP's (arbitrary similarity) frame,
intrinsics with the top-left pixel centre at (0, 0) (COLMAP's 0.5 shift removed in
``ggpt.io.colmap``), points (N, H, W, 3) and conf (N, H, W) >= 1 (1e-3 for views without depth).
"""

from __future__ import annotations

import contextlib
import logging
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from ggpt.geometry.camera import depth_to_world
from ggpt.io.colmap import COLMAP_PIXEL_SHIFT, cam_from_world, intrinsics_from_colmap
from ggpt.io.images import write_image
from ggpt.matching.learned import DEFAULT_COLMAP_FEATURES
from ggpt.prior._densify import DensifyConfig, densify_depth
from ggpt.types import Cameras, Prior, Scene, ValidationError

log = logging.getLogger(__name__)

FALLBACK_CONF = 1e-3  # confidence of a view that has a borrowed pose and no depth of its own


@dataclass
class ColmapConfig:
    """Options of the ``colmap`` prior (COLMAP's defaults, relaxed for 4-16 sparse views)."""

    mapper: str = "auto"  # "global" (GLOMAP), "incremental", or "auto": both, the better model kept (see _map)
    epipolar_px: float = 2.0  # Sampson distance under which a verified match supports a model
    drop_contradictions: bool = True  # map again without verified pairs the model contradicts
    contradiction_min_matches: int = 30  # ... pairs with at least this many verified matches
    contradiction_share: float = 0.5  # ... of which fewer than this share agree with the model
    features: str = DEFAULT_COLMAP_FEATURES  # "sift" (COLMAP's exhaustive matching) or a learned matcher
    prior_focal: float | None = None  # a focal (px, working size) to start from and refine, e.g. from EXIF
    max_features: int = 8192  # SIFT keypoints per view (COLMAP's default)
    sift_contrast: float = 0.01  # OpenCV contrastThreshold (0.02 / 3 layers = COLMAP's peak threshold 0.0067)
    num_threads: int = 1  # pycolmap threads: 1 gives the same model every run (more: faster, not repeatable)
    init_min_num_inliers: int = 30  # COLMAP: 100; weakly textured sparse views have fewer per pair
    init_min_tri_angle: float = 8.0  # COLMAP: 16 deg; short baselines between neighbouring photos
    abs_pose_min_num_inliers: int = 15  # COLMAP: 30
    keep_two_view_tracks: bool = True  # more depth samples per view (COLMAP still filters them by angle)
    max_reprojection_px: float = 2.0  # sparse points above this error give no depth sample
    pnp_min_inliers: int = 15  # a left-out view needs this many PnP inliers to be placed by PnP
    pnp_max_error_px: float = 4.0
    seed: int = 0
    densify: DensifyConfig = field(default_factory=DensifyConfig)


@dataclass
class ColmapReport:
    """What the ``colmap`` prior did.

    Attributes:
        registered: names of the views COLMAP registered.
        placed_by_pnp: names of left-out views posed by PnP on their matches (their inlier count).
        unplaced: views neither COLMAP nor PnP could place (``Prior.registered`` is False there).
        dropped_pairs: verified pairs the first model contradicted, dropped before mapping again.
        samples: number of sparse depth samples per view (name -> count).
        num_points3d: 3D points of the kept model.
        fixed_intrinsics: whether the given intrinsics were held fixed.
        timings: seconds per step (features, matching, mapping, placing, densify).
    """

    registered: list[str]
    placed_by_pnp: dict[str, int]
    unplaced: list[str]
    samples: dict[str, int]
    num_points3d: int
    fixed_intrinsics: bool
    timings: dict[str, float] = field(default_factory=dict)
    dropped_pairs: list[tuple[str, str]] = field(default_factory=list)

    def summary(self, num_views: int) -> str:
        """One line, used as ``Prior.source``."""
        out = f"colmap: {len(self.registered)}/{num_views} views registered, {self.num_points3d} points"
        if self.placed_by_pnp:
            out += "; placed by PnP: " + ", ".join(f"{k} ({v} inliers)" for k, v in self.placed_by_pnp.items())
        if self.unplaced:
            out += "; not placed: " + ", ".join(self.unplaced)
        if self.dropped_pairs:
            out += "; contradicting pairs dropped: " + ", ".join(f"{a}-{b}" for a, b in self.dropped_pairs)
        return out


def predict(scene: Scene, *, device: str = "cpu", intrinsics=None, config: ColmapConfig | None = None,
            **options) -> Prior:
    """The ``colmap`` prior of a scene (see the module docstring); ``device`` is ignored (CPU only).

    Args:
        scene: views at working resolution; ground truth, if any, is not read.
        intrinsics: known K at working resolution, (3, 3) shared or (N, 3, 3); held fixed. None:
            one shared SIMPLE_PINHOLE camera whose focal length COLMAP estimates.
        config: options; keyword ``options`` override its fields (e.g. ``max_features=4000``).
    Returns:
        the prior; ``prior.source`` summarises the ``ColmapReport`` (see ``reconstruct``).
    """
    prior, _ = reconstruct(scene, intrinsics=intrinsics, config=config, **options)
    return prior


def reconstruct(scene: Scene, *, intrinsics=None, config: ColmapConfig | None = None,
                **options) -> tuple[Prior, ColmapReport]:
    """``predict`` that also returns the report of what was registered, placed and borrowed."""
    import pycolmap

    cfg = _config(config, options)
    views = scene.views
    n = len(views)
    where = scene.root or "the scene"
    K_given = _check_intrinsics(intrinsics, n, where)
    pycolmap.set_random_seed(cfg.seed)
    timings: dict[str, float] = {}
    clock = time.perf_counter()

    def lap(step: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        timings[step] = round(now - clock, 3)
        clock = now

    with tempfile.TemporaryDirectory(prefix="ggpt-colmap-") as tmp, colmap_log_level():
        tmp = Path(tmp)
        image_dir = tmp / "images"
        names = [f"{i:06d}.png" for i in range(n)]  # COLMAP's names; mapped back to the views' names
        for i in range(n):
            write_image(image_dir / names[i], views.images[i])
        db_path = tmp / "database.db"
        _extract(db_path, image_dir, views, K_given, cfg)
        lap("features")
        _match(db_path, tmp, views, cfg)
        lap("matching")
        rec = _map(db_path, image_dir, tmp, n, K_given, cfg)
        rec, dropped = _drop_contradictions(rec, db_path, image_dir, tmp, n, K_given, cfg)
        lap("mapping")
        registered = {} if rec is None else {rec.images[i].name: rec.images[i] for i in rec.reg_image_ids()}
        if len(registered) < 2:
            missing = [views.names[i] for i in range(n) if names[i] not in registered]
            raise ValidationError(
                f"prior 'colmap' on {where}: COLMAP registered {len(registered)} of {n} views (needs at least 2); "
                f"it could not place {', '.join(missing)}. The images may overlap too little or lack texture; "
                "try a learned prior backend (--prior vggt, pi3, mapanything or da3)")
        db = pycolmap.Database.open(db_path)
        try:
            result = _assemble(rec, db, registered, names, cfg)
        finally:
            db.close()
        lap("placing")
    ext, K, samples, placed, borrowed = result
    report = ColmapReport(
        registered=[views.names[i] for i in range(n) if names[i] in registered],
        placed_by_pnp={views.names[i]: v for i, v in placed.items()},
        unplaced=[views.names[i] for i in sorted(borrowed)],
        dropped_pairs=[(views.names[int(Path(a).stem)], views.names[int(Path(b).stem)]) for a, b in dropped],
        samples={views.names[i]: len(samples[i][1]) for i in range(n)},
        num_points3d=rec.num_points3D(), fixed_intrinsics=K_given is not None)
    for name in report.placed_by_pnp:
        log.warning("prior colmap: view %s was not registered by COLMAP; placed by PnP (%d inliers)", name,
                    report.placed_by_pnp[name])
    if report.unplaced:
        log.warning("prior colmap: SfM could not place view(s) %s; they are left out", ", ".join(report.unplaced))
    prior = _dense_prior(ext, K, samples, borrowed, views, cfg, report.summary(n))
    lap("densify")
    report.timings = timings
    return prior, report


@contextlib.contextmanager
def colmap_log_level():
    """COLMAP's own (glog) messages at errors only while it runs, unless ggpt logs at debug level (``-v``).

    Its INFO and WARNING lines (dozens a run, on stderr) would bury the command's progress; what
    matters of them (views registered, placed, borrowed) the backend reports itself.
    """
    import pycolmap

    before = pycolmap.logging.minloglevel
    if not log.isEnabledFor(logging.DEBUG):
        pycolmap.logging.minloglevel = pycolmap.logging.ERROR.value
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = before


def _config(config: ColmapConfig | None, options: dict) -> ColmapConfig:
    cfg = config or ColmapConfig()
    unknown = sorted(set(options) - set(cfg.__dataclass_fields__))
    if unknown:
        raise ValidationError(f"prior 'colmap': unknown options {unknown}; expected fields of ColmapConfig "
                              f"({', '.join(sorted(cfg.__dataclass_fields__))})")
    return replace(cfg, **options)


def _check_intrinsics(intrinsics, n: int, where: str) -> np.ndarray | None:
    """(N, 3, 3) float64 intrinsics from None, (3, 3) or (N, 3, 3)."""
    if intrinsics is None:
        return None
    K = np.asarray(intrinsics.detach().cpu() if isinstance(intrinsics, torch.Tensor) else intrinsics, np.float64)
    if K.shape == (3, 3):
        K = np.broadcast_to(K, (n, 3, 3)).copy()
    if K.shape != (n, 3, 3) or not np.isfinite(K).all() or (K[:, 0, 0] <= 0).any() or (K[:, 1, 1] <= 0).any():
        raise ValidationError(f"prior 'colmap' on {where}: intrinsics of shape {K.shape}; expected finite (3, 3) or "
                              f"({n}, 3, 3) with positive focal lengths, at the working resolution")
    return K


def _colmap_params(K: np.ndarray) -> list[float]:
    """PINHOLE parameters (fx, fy, cx, cy) of a ggpt K, COLMAP's pixel centres."""
    return [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]) + COLMAP_PIXEL_SHIFT, float(K[1, 2]) + COLMAP_PIXEL_SHIFT]


def _extract(db_path: Path, image_dir: Path, views, K: np.ndarray | None, cfg: ColmapConfig) -> None:
    """Images and cameras into a new database (pycolmap), SIFT features from ``ggpt.matching.sparse``.

    OpenCV's SIFT costs a fifth of COLMAP's CPU SIFT at the same registration; ``sift_contrast``
    0.01 keeps more keypoints on weakly textured views (docs/decisions.md#colmap-sift). A learned
    ``features`` matcher writes its keypoints only: its matches go in by ``_match_learned``.
    """
    import pycolmap

    from ggpt.matching.sparse import SparseConfig, extract_features

    reader = pycolmap.ImageReaderOptions()
    shared = K is None or np.allclose(K, K[0])
    if K is None:
        reader.camera_model = "SIMPLE_PINHOLE"
        if cfg.prior_focal:  # COLMAP marks given parameters as a prior focal, still refined
            w, h = views.width, views.height
            reader.camera_params = f"{cfg.prior_focal:.10g},{w / 2:.10g},{h / 2:.10g}"
    else:
        reader.camera_model = "PINHOLE"
        reader.camera_params = ",".join(f"{p:.10g}" for p in _colmap_params(K[0]))
    pycolmap.Database.open(db_path).close()  # import_images wants an existing database
    mode = pycolmap.CameraMode.SINGLE if shared else pycolmap.CameraMode.PER_IMAGE
    pycolmap.import_images(db_path, image_dir, camera_mode=mode, options=reader)
    learned = cfg.features != "sift"
    if learned:
        from ggpt.matching.learned import cached_features, shared_matcher

        matcher = shared_matcher(cfg.features)
        features = [cached_features(matcher, views.images[i]) for i in range(len(views))]
    else:
        features = extract_features(views.gray(), SparseConfig(max_features=cfg.max_features,
                                                               contrast_threshold=cfg.sift_contrast))
    db = pycolmap.Database.open(db_path)
    try:
        for image in db.read_all_images():
            i = int(Path(image.name).stem)
            if not shared:
                cam = db.read_camera(image.camera_id)
                cam.params = _colmap_params(K[i])
                cam.has_prior_focal_length = True
                db.update_camera(cam)
            kp = np.asarray(features[i].keypoints, np.float32) + np.float32(COLMAP_PIXEL_SHIFT)
            db.write_keypoints(image.image_id, kp)
            if not learned:
                db.write_descriptors(image.image_id, pycolmap.FeatureDescriptors(
                    pycolmap.FeatureExtractorType.SIFT, root_sift_bytes(features[i].descriptors)))
    finally:
        db.close()


def root_sift_bytes(descriptors: np.ndarray) -> np.ndarray:
    """(P, 128) float SIFT descriptors as COLMAP stores them: L1-normalised, square-rooted (RootSIFT),
    times 512, rounded and clipped to uint8."""
    d = np.asarray(descriptors, np.float64).reshape(-1, 128)
    d = np.sqrt(d / np.maximum(d.sum(1, keepdims=True), 1e-12))
    return np.clip(np.round(d * 512), 0, 255).astype(np.uint8)


def _match(db_path: Path, tmp: Path, views, cfg: ColmapConfig) -> None:
    import pycolmap

    if cfg.features != "sift":
        _match_learned(db_path, tmp, views, cfg)
        return
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = cfg.num_threads
    pycolmap.match_exhaustive(db_path, matching_options=matching, device=pycolmap.Device.cpu)


def _match_learned(db_path: Path, tmp: Path, views, cfg: ColmapConfig) -> None:
    """Every pair's learned matches into the database, then COLMAP's geometric verification (as hloc does)."""
    import pycolmap

    from ggpt.matching.learned import cached_features, shared_matcher

    matcher = shared_matcher(cfg.features)
    size = (views.width, views.height)
    db = pycolmap.Database.open(db_path)
    try:
        ids = {int(Path(im.name).stem): (im.image_id, im.name) for im in db.read_all_images()}
        lines = []
        for a in range(len(views)):
            for b in range(a + 1, len(views)):
                fa, fb = cached_features(matcher, views.images[a]), cached_features(matcher, views.images[b])
                idx, _ = matcher.match(fa, fb, size, size)
                if len(idx):
                    db.write_matches(ids[a][0], ids[b][0], idx.astype(np.uint32))
                    lines.append(f"{ids[a][1]} {ids[b][1]}")
    finally:
        db.close()
    pairs = tmp / "pairs.txt"
    pairs.write_text("\n".join(lines) + "\n")
    options = pycolmap.TwoViewGeometryOptions()
    options.ransac.random_seed = cfg.seed
    pycolmap.verify_matches(db_path, pairs, options)


def _map(db_path: Path, image_dir: Path, tmp: Path, n: int, K: np.ndarray | None, cfg: ColmapConfig):
    """The model with the most registered views; among equals, the one that more verified matches agree with.

    ``mapper="auto"`` runs global and incremental SfM. Either can register every view with wrong
    cameras at a low reprojection error, so their own cost cannot choose; the verified two-view
    matches of all pairs, triangulated or not, can: ``epipolar_support`` (docs/decisions.md#colmap-mapper).
    """
    import pycolmap

    mappers = {"global": ["global"], "incremental": ["incremental"], "auto": ["global", "incremental"]}
    if cfg.mapper not in mappers:
        raise ValidationError(f"prior 'colmap': mapper {cfg.mapper!r}; expected one of {sorted(mappers)}")
    candidates = []
    for name in mappers[cfg.mapper]:
        if name == "global":
            models = pycolmap.global_mapping(db_path, image_dir, tmp / name, options=_global_options(K, cfg))
        else:
            models = pycolmap.incremental_mapping(db_path, image_dir, tmp / name, options=_incremental_options(K, cfg))
        candidates.extend(models.values())
    if not candidates:
        return None
    if len(candidates) == 1:
        return candidates[0]
    db = pycolmap.Database.open(db_path)
    try:
        return max(candidates, key=lambda rec: (rec.num_reg_images(), epipolar_support(rec, db, cfg.epipolar_px)))
    finally:
        db.close()


def _drop_contradictions(rec, db_path: Path, image_dir: Path, tmp: Path, n: int, K, cfg: ColmapConfig):
    """Map again without the verified pairs that contradict the model (a fold on a symmetric object).

    The new model is kept when it registers at least as many views and no pair contradicts it;
    otherwise the first one. Returns (model, the dropped pairs as image-name pairs).
    """
    import pycolmap

    if rec is None or not cfg.drop_contradictions:
        return rec, []
    db = pycolmap.Database.open(db_path)
    try:
        bad = contradicting_pairs(rec, db, cfg.epipolar_px, cfg.contradiction_min_matches, cfg.contradiction_share)
        if not bad:
            return rec, []
        names = [(rec.images[a].name, rec.images[b].name) for a, b in bad]
        for a, b in bad:
            db.delete_inlier_matches(a, b)
    finally:
        db.close()
    log.info("prior colmap: %d verified pair(s) contradict the model (%s); mapping again without them", len(bad),
             ", ".join(f"{a}-{b}" for a, b in names))
    (tmp / "again").mkdir(exist_ok=True)
    again = _map(db_path, image_dir, tmp / "again", n, K, cfg)
    if again is None or again.num_reg_images() < rec.num_reg_images():
        return rec, names
    db = pycolmap.Database.open(db_path)
    try:
        clean = not contradicting_pairs(again, db, cfg.epipolar_px, cfg.contradiction_min_matches,
                                        cfg.contradiction_share)
    finally:
        db.close()
    return (again if clean else rec), names


def epipolar_support(rec, db, max_px: float) -> int:
    """Verified matches (all registered pairs) whose Sampson error under the model's cameras is below ``max_px``.

    Args:
        rec: a pycolmap Reconstruction; db: the pycolmap Database it was made from.
    """
    return sum(agree for agree, _ in pair_support(rec, db, max_px).values())


def contradicting_pairs(rec, db, max_px: float, min_matches: int, min_share: float) -> list[tuple[int, int]]:
    """Registered pairs (image ids) with at least ``min_matches`` verified matches of which fewer than
    ``min_share`` agree with the model: their own geometry says the model folded them."""
    return [k for k, (agree, total) in pair_support(rec, db, max_px).items()
            if total >= min_matches and agree < min_share * total]


def pair_support(rec, db, max_px: float) -> dict[tuple[int, int], tuple[int, int]]:
    """{(image id a, image id b): (verified matches within ``max_px`` Sampson under the model, all verified)}."""
    images = [rec.images[i] for i in rec.reg_image_ids()]
    out = {}
    for a in range(len(images)):
        for b in range(a + 1, len(images)):
            ia, ib = images[a], images[b]
            if not db.exists_two_view_geometry(ia.image_id, ib.image_id):
                continue
            pairs = np.asarray(db.read_two_view_geometry(ia.image_id, ib.image_id).inlier_matches).reshape(-1, 2)
            if len(pairs) == 0:
                continue
            xa = db.read_keypoints(ia.image_id)[pairs[:, 0], :2].astype(np.float64)
            xb = db.read_keypoints(ib.image_id)[pairs[:, 1], :2].astype(np.float64)
            F = fundamental(cam_from_world(ia), cam_from_world(ib), rec.cameras[ia.camera_id].calibration_matrix(),
                            rec.cameras[ib.camera_id].calibration_matrix())
            out[(ia.image_id, ib.image_id)] = (int((sampson_error(F, xa, xb) < max_px ** 2).sum()), len(pairs))
    return out


def fundamental(Ea: np.ndarray, Eb: np.ndarray, Ka: np.ndarray, Kb: np.ndarray) -> np.ndarray:
    """(3, 3) F with x_b^T F x_a = 0, from world-to-camera (4, 4) extrinsics and (3, 3) intrinsics."""
    rel = Eb @ np.linalg.inv(Ea)
    R, t = rel[:3, :3], rel[:3, 3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return np.linalg.inv(Kb).T @ tx @ R @ np.linalg.inv(Ka)


def sampson_error(F: np.ndarray, xa: np.ndarray, xb: np.ndarray) -> np.ndarray:
    """(M,) squared Sampson distance (pixels^2) of matches xa (M, 2) <-> xb (M, 2) under F."""
    ha = np.concatenate([xa, np.ones((len(xa), 1))], 1)
    hb = np.concatenate([xb, np.ones((len(xb), 1))], 1)
    Fa = ha @ F.T  # rows: F x_a
    Fb = hb @ F  # rows: F^T x_b
    num = np.einsum("ij,ij->i", hb, Fa) ** 2
    return num / np.maximum(Fa[:, 0] ** 2 + Fa[:, 1] ** 2 + Fb[:, 0] ** 2 + Fb[:, 1] ** 2, 1e-300)


def _global_options(K: np.ndarray | None, cfg: ColmapConfig):
    import pycolmap

    opt = pycolmap.GlobalPipelineOptions()
    opt.num_threads = cfg.num_threads
    opt.random_seed = cfg.seed
    opt.min_model_size = 2
    opt.mapper.num_threads = cfg.num_threads
    opt.mapper.random_seed = cfg.seed
    opt.mapper.global_positioning.use_gpu = False
    opt.mapper.global_positioning.random_seed = cfg.seed
    opt.mapper.rotation_averaging.random_seed = cfg.seed
    ba = opt.mapper.bundle_adjustment
    ba.ceres.use_gpu = False
    ba.refine_principal_point = False
    ba.refine_extra_params = False
    ba.refine_focal_length = K is None
    return opt


def _incremental_options(K: np.ndarray | None, cfg: ColmapConfig):
    import pycolmap

    opt = pycolmap.IncrementalPipelineOptions()
    opt.num_threads = cfg.num_threads
    opt.random_seed = cfg.seed
    opt.min_model_size = 2
    opt.extract_colors = False
    opt.mapper.init_min_num_inliers = cfg.init_min_num_inliers
    opt.mapper.init_min_tri_angle = cfg.init_min_tri_angle
    opt.mapper.abs_pose_min_num_inliers = cfg.abs_pose_min_num_inliers
    opt.triangulation.ignore_two_view_tracks = not cfg.keep_two_view_tracks
    opt.ba_local_function_tolerance = 1e-6  # DESIGN section 4: converged cost, a fraction of the time
    opt.ba_global_function_tolerance = 1e-6
    opt.ba_refine_principal_point = False
    opt.ba_refine_extra_params = False
    if K is not None:
        opt.ba_refine_focal_length = False
        opt.mapper.abs_pose_refine_focal_length = False
        opt.mapper.abs_pose_refine_extra_params = False
    return opt


def _observations(rec, image, max_error: float) -> tuple[np.ndarray, np.ndarray]:
    """Sparse samples of one registered image: pixels (P, 2) ggpt convention and their points (P, 3)."""
    xy, xyz = [], []
    for p2d in image.points2D:
        if not p2d.has_point3D():
            continue
        p3d = rec.points3D[p2d.point3D_id]
        if p3d.error > max_error:
            continue
        xy.append(p2d.xy)
        xyz.append(p3d.xyz)
    if not xy:
        return np.zeros((0, 2)), np.zeros((0, 3))
    return np.asarray(xy, np.float64) - COLMAP_PIXEL_SHIFT, np.asarray(xyz, np.float64)


def _matches_to_model(db, rec, image_id: int, registered_ids: dict[int, int]) -> tuple[dict[int, int], np.ndarray, np.ndarray]:
    """Verified matches of a left-out image to the model.

    Returns:
        inlier-match count per registered view index, and 2D-3D correspondences (M, 2) (COLMAP
        pixels) and (M, 3), one per keypoint of the left-out image.
    """
    counts: dict[int, int] = {}
    kp = db.read_keypoints(image_id)[:, :2]
    found: dict[int, np.ndarray] = {}
    for other_id, view in registered_ids.items():
        if not db.exists_two_view_geometry(image_id, other_id):
            continue
        pairs = np.asarray(db.read_two_view_geometry(image_id, other_id).inlier_matches).reshape(-1, 2)
        counts[view] = len(pairs)
        other = rec.images[other_id]
        for a, b in pairs:
            p2d = other.point2D(int(b))
            if p2d.has_point3D() and int(a) not in found:
                found[int(a)] = rec.points3D[p2d.point3D_id].xyz
    idx = np.fromiter(found, np.int64, len(found))
    xyz = np.stack(list(found.values())) if found else np.zeros((0, 3))
    return counts, kp[idx].astype(np.float64), xyz


def _assemble(rec, db, registered: dict, names: list[str], cfg: ColmapConfig):
    """Cameras and sparse samples of every view, left-out views placed by PnP or a borrowed pose."""
    import pycolmap

    n = len(names)
    ext = np.zeros((n, 4, 4))
    K = np.zeros((n, 3, 3))
    samples: list[tuple[np.ndarray, np.ndarray]] = [(np.zeros((0, 2)), np.zeros((0, 3)))] * n
    placed: dict[int, int] = {}
    borrowed: dict[int, int] = {}
    index = {name: i for i, name in enumerate(names)}
    registered_ids = {img.image_id: index[name] for name, img in registered.items()}
    for name, image in registered.items():
        i = index[name]
        ext[i] = cam_from_world(image)
        K[i] = intrinsics_from_colmap(rec.cameras[image.camera_id])
        samples[i] = _observations(rec, image, cfg.max_reprojection_px)
    db_ids = {img.name: img.image_id for img in db.read_all_images()}
    for i, name in enumerate(names):
        if name in registered:
            continue
        image_id = db_ids[name]
        camera = db.read_camera(db.read_image(image_id).camera_id)
        shared = next(iter(registered.values()))
        if not camera.has_prior_focal_length:  # no known K: take the model's estimated shared camera
            camera = rec.cameras[shared.camera_id]
        counts, xy, xyz = _matches_to_model(db, rec, image_id, registered_ids)
        pose = None
        if len(xy) >= cfg.pnp_min_inliers:
            est = pycolmap.AbsolutePoseEstimationOptions()
            est.ransac.max_error = cfg.pnp_max_error_px
            ref = pycolmap.AbsolutePoseRefinementOptions()
            ref.refine_focal_length = False
            ref.refine_extra_params = False
            pose = pycolmap.estimate_and_refine_absolute_pose(xy, xyz, camera, est, ref)
        K[i] = intrinsics_from_colmap(camera)
        if pose is not None and int(pose["num_inliers"]) >= cfg.pnp_min_inliers:
            inl = np.asarray(pose["inlier_mask"], bool)
            ext[i] = np.eye(4)
            ext[i, :3] = pose["cam_from_world"].matrix()
            samples[i] = (xy[inl] - COLMAP_PIXEL_SHIFT, xyz[inl])
            placed[i] = int(inl.sum())
        else:
            reg = sorted(registered_ids.values())
            j = max(reg, key=lambda v: (counts.get(v, 0), -abs(v - i)))
            ext[i] = ext[j]
            borrowed[i] = j
    return ext, K, samples, placed, borrowed


def _dense_prior(ext: np.ndarray, K: np.ndarray, samples, borrowed: dict[int, int], views, cfg: ColmapConfig,
                 source: str) -> Prior:
    """Densify every view's samples into depth and unproject with its camera.

    A view without depth samples of its own (a borrowed pose, or no sparse point in front of it)
    gets the median sample depth of the scene as a constant and confidence ``FALLBACK_CONF``.
    """
    n, h, w = len(views), views.height, views.width
    depth = np.zeros((n, h, w), np.float32)
    conf = np.full((n, h, w), FALLBACK_CONF, np.float32)
    images = views.images.numpy()
    z = [(xyz @ ext[i, :3, :3].T + ext[i, :3, 3])[:, 2] for i, (_, xyz) in enumerate(samples)]
    own = [i not in borrowed and bool((z[i] > 0).any()) for i in range(n)]
    for i in range(n):
        if own[i]:
            depth[i], conf[i] = densify_depth(samples[i][0], z[i], images[i], cfg.densify)
    fallback = float(np.median(np.concatenate([z[i][z[i] > 0] for i in range(n) if own[i]])))
    for i in range(n):
        if not own[i]:
            depth[i] = fallback
    E = torch.from_numpy(ext)
    Kt = torch.from_numpy(K)
    points = depth_to_world(torch.from_numpy(depth).double(), E, Kt).float()
    cams = Cameras(E.float(), Kt.float(), w, h, source="prior colmap")
    registered = torch.tensor([i not in borrowed for i in range(n)]) if borrowed else None
    return Prior(points, torch.from_numpy(conf), cams, source=source, registered=registered)
