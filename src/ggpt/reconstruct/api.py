"""``ggpt.reconstruct(INPUT, OUT)``: from a folder of photos (or a scene folder, or a video) to outputs.

Stages, each cached in ``OUT/cache/`` (``ggpt.reconstruct.cache``):
    inputs (checked, never cached) -> prior -> grounding (matching + BA + DLT) -> refinement
    -> outputs (``ggpt.reconstruct.outputs``) -> report.html (``ggpt.report``)
Everything the user can get wrong (options, files, images) is checked before the prior runs, and
raises ``ValidationError`` naming the file and the problem; nothing in OUT is written before that.
Views the prior could not place (``Prior.registered``; known poses place every view) are left out
of grounding, refinement and the dense and COLMAP outputs, with a warning naming them; they stay in
``cameras.json`` as ``"registered": false``. Fewer than 2 placed views is a ``ValidationError``.
When grounding links fewer than ``MIN_LINKED`` pixels to X_s (views that share no trusted match),
the result is the prior itself (refiner "prior", its own cameras), with a warning.
"""

from __future__ import annotations

import importlib.util
import logging
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from ggpt.io.images import WORKING_WIDTH
from ggpt.matching import MatchConfig
from ggpt.pipeline import GroundingConfig
from ggpt.reconstruct import cache as C
from ggpt.reconstruct.inputs import Inputs, load_inputs
from ggpt.reconstruct.known import apply_known_cameras
from ggpt.types import Interrupted, Prior, Reconstruction, Scene, SfMResult, ValidationError

log = logging.getLogger(__name__)

STAGES = ("prior", "grounding", "refinement")
MIN_LINKED = 3  # pixels linked to X_s below which no refiner can align the prior: the prior is the result


@dataclass
class ReconstructConfig:
    """Options of a run (the command line's, one to one).

    Attributes:
        prior: prior backend name (``ggpt.prior.BACKENDS``) or a path to a prior file/folder (``file``).
        prior_file: the file or folder for the ``file`` backend (default: a scene folder's prior.npz).
        prior_options: extra keyword options for the backend.
        refine: "ggpt", "ggpt_baseline", "baseline" or "prior"; None is the best shipped refiner
            (``ggpt.weights``).
        checkpoint: GGPT weights folder for a GGPT refiner (default: the shipped weights for its input).
        baseline_precision: the baseline refiner weighs X_s's links by their rays' angle
            (``BaselineConfig.precision``; with ``refine="baseline"`` only).
        intrinsics, poses: files of known cameras (``ggpt.reconstruct.inputs``).
        max_views: keep at most this many views, evenly spaced (None: all).
        frames: frames sampled from a video input.
        device: where the prior backend and learned matchers run.
        width: working width (518, the paper's; smaller for quick looks).
        resume: reuse the finished stages in OUT/cache whose options did not change.
        match, grounding: the matching stage's and the grounding rounds' options (``device`` follows
            ``device`` unless set here).
        colmap_max_points: points written to ``sparse/`` (a seeded subset of X_s; ``sfm_points.ply`` has all).
        report: write report.html.
        progress: a progress bar over the stages.
    """

    prior: str = "colmap"
    prior_file: str | Path | None = None
    prior_options: dict = field(default_factory=dict)
    refine: str | None = None
    checkpoint: str | Path | None = None
    baseline_precision: bool = False
    intrinsics: str | Path | None = None
    poses: str | Path | None = None
    max_views: int | None = None
    frames: int = 8
    device: str = "cpu"
    width: int = WORKING_WIDTH
    resume: bool = False
    match: MatchConfig = field(default_factory=MatchConfig)
    grounding: GroundingConfig = field(default_factory=GroundingConfig)
    matcher: str | None = None  # sparse matcher of the colmap prior and the SfM stage (None: the default)
    colmap_max_points: int = 50000
    report: bool = True
    progress: bool = True


@dataclass
class ReconstructResult:
    """What a run made.

    Attributes:
        out: the output folder.
        paths: output name -> path (``ff_points``, ``sfm_points``, ``ggpt_points``, ``prior``,
            ``refined``, ``depths``, ``cameras``, ``sparse``, ``images``, ``report``, ...).
        inputs: the checked inputs of the placed views (views, files, ground truth if any).
        prior: the prior of the placed views (with known cameras applied).
        sfm: the grounding's SfM result (cameras after BA, X_s, guidance).
        reconstruction: the refined dense point maps and cameras.
        timings: seconds per stage (``time_<stage>_s``; a cached stage keeps the time it took when it ran).
        cached: the stages loaded from the cache instead of run.
        coverage: (N,) fraction of each view's pixels with a trusted match (M_DLT) to another view.
        metrics: with ground truth, {"prior": {...}, "refined": {...}, "sparse": {...}} (``ggpt.eval.metrics``;
            the views left out count as misses), else None.
        rounds: what each grounding round did.
        unregistered: the views the prior could not place, in input order: ``index`` (among the
            inputs), ``name``, ``file``, ``original_size``.
    """

    out: Path
    paths: dict[str, Path]
    inputs: Inputs
    prior: Prior
    sfm: SfMResult
    reconstruction: Reconstruction
    timings: dict[str, float]
    cached: list[str]
    coverage: np.ndarray
    metrics: dict | None = None
    rounds: list[dict] = field(default_factory=list)
    unregistered: list[dict] = field(default_factory=list)


def reconstruct(input: str | Path, out: str | Path, config: ReconstructConfig | None = None,
                **options) -> ReconstructResult:
    """Reconstruct a folder of photos, a scene folder or a video into ``out``.

    Args:
        input: the folder (or video file).
        out: the output folder (created; earlier outputs are replaced only once the new ones exist).
        config: the options; ``options`` override its fields by name, e.g.
            ``reconstruct("photos", "out", prior="file", refine="baseline")``.
    Returns:
        ReconstructResult with the paths written and the prior, SfM and refined objects.
    """
    config = replace(config or ReconstructConfig(), **options)
    out = Path(out)
    method, checkpoint = check_options(config)
    backend, prior_path = resolve_prior(config)
    check_output(out)
    inputs = load_inputs(input, width=config.width, max_views=config.max_views, frames=config.frames,
                         frames_dir=out / "cache" / "frames", intrinsics=config.intrinsics, poses=config.poses)
    prior_path = check_prior_source(backend, prior_path, inputs)
    progress = _Progress(config.progress)
    try:
        return _run_stages(inputs, out, config, method, checkpoint, backend, prior_path, progress)
    except KeyboardInterrupt as exc:
        raise Interrupted(f"interrupted during the {progress.stage} stage; finished stages are kept in "
                          f"{out / 'cache'}: run the same command with --resume to go on") from exc
    finally:
        progress.close()


def _run_stages(inputs: Inputs, out: Path, config: ReconstructConfig, method: str, checkpoint, backend: str,
                prior_path: Path | None, bar: "_Progress") -> ReconstructResult:
    """The stages of ``reconstruct`` after its checks, each cached (see the module docstring)."""
    cache = C.StageCache(out / "cache", config.resume)
    timings: dict[str, float] = {}
    cached: list[str] = []
    t_all = time.perf_counter()

    bar.set_description("prior")
    key = C.stage_key(inputs.fingerprint, backend=backend, file=_file_hash(prior_path), options=config.prior_options,
                      device=config.device, matcher=config.matcher)
    hit = cache.load("prior", key)
    if hit is not None:
        prior, meta = C.prior_from(hit[0], source=hit[1].get("source", backend)), hit[1]
        cached.append("prior")
    else:
        t0 = time.perf_counter()
        prior = run_prior(backend, prior_path, inputs, config)
        meta = {"time_s": time.perf_counter() - t0, "source": prior.source}
        cache.save("prior", key, C.prior_arrays(prior), meta)
    timings["time_prior_s"] = meta["time_s"]
    bar.update()
    all_inputs = inputs
    inputs, prior, unregistered = placed_views(inputs, prior, backend)

    bar.set_description("grounding")
    sfm_config = sfm_config_for(inputs, sparse_matcher(config))
    match = config.match if config.match.device != "cpu" else replace(config.match, device=config.device)
    key = C.stage_key(key, match=match, sfm=sfm_config, grounding=config.grounding)
    hit = cache.load("grounding", key)
    if hit is not None:
        arrays, meta = hit
        sfm = C.sfm_from(arrays, meta["sfm"])
        coverage = arrays["coverage"]
        cached.append("grounding")
    else:
        from ggpt.pipeline import ground
        from ggpt.sfm.masks import match_masks

        t0 = time.perf_counter()
        g = ground(inputs.views, prior, match, sfm_config, config.grounding)
        coverage = g.matches.per_view_any(match_masks(g.matches, sfm_config.masks)[1]).float().mean((1, 2)).numpy()
        sfm = g.sfm
        del g.matches
        arrays, sfm_meta = C.sfm_arrays(sfm)
        meta = {"time_s": time.perf_counter() - t0, "sfm": sfm_meta, "rounds": g.rounds, "timings": g.timings}
        cache.save("grounding", key, {**arrays, "coverage": coverage}, meta)
    timings["time_grounding_s"] = meta["time_s"]
    timings.update({k: v for k, v in meta["timings"].items() if k.startswith("time_")})
    rounds = meta["rounds"]
    bar.update()

    bar.set_description(f"refinement ({method})")
    weighted = method == "baseline" and config.baseline_precision
    options = {"precision": True} if weighted else {}  # the default run keeps its earlier key
    key = C.stage_key(key, method=method, checkpoint=_file_hash(checkpoint), **options)
    hit = cache.load("refinement", key)
    if hit is not None:
        rec, meta = C.reconstruction_from(hit[0], hit[1].get("method", method)), hit[1]
        cached.append("refinement")
    else:
        from ggpt.refine.api import refine
        from ggpt.refine.baseline import BaselineConfig

        t0 = time.perf_counter()
        if int(sfm.guidance_mask.sum()) < MIN_LINKED:
            log.warning("grounding linked %d pixels to X_s (the views share no trusted matches): the result is the "
                        "prior as it is, on its own cameras", int(sfm.guidance_mask.sum()))
            rec = Reconstruction(prior.points, prior.conf, prior.cameras, inputs.views.images, method="prior")
        else:
            rec = refine(prior, sfm, method=method, checkpoint=checkpoint, colors=inputs.views.images,
                         config=BaselineConfig(precision=True) if weighted else None)
        meta = {"time_s": time.perf_counter() - t0, "method": rec.method}
        cache.save("refinement", key, C.reconstruction_arrays(rec), meta)
    timings["time_refine_s"] = meta["time_s"]
    bar.update()

    bar.set_description("outputs")
    t0 = time.perf_counter()
    metrics = evaluate(all_inputs, [u["index"] for u in unregistered], prior, sfm, rec)
    result = ReconstructResult(out, {}, inputs, prior, sfm, rec, timings, cached, np.asarray(coverage), metrics, rounds,
                               unregistered)
    timings["time_metrics_s"] = time.perf_counter() - t0
    from ggpt.reconstruct.outputs import write_outputs

    t0 = time.perf_counter()
    result.paths = write_outputs(result, colmap_max_points=config.colmap_max_points)
    timings["time_outputs_s"] = time.perf_counter() - t0
    bar.update()
    if config.report:
        bar.set_description("report")
        from ggpt.report import write_report

        result.paths["report"] = write_report(result, out / "report.html")
    bar.update()
    timings["time_total_s"] = time.perf_counter() - t_all
    log.info("reconstruct: %d views, %d X_s points, stages cached: %s; %.1f s", len(inputs.views), len(sfm.points),
             ", ".join(cached) or "none", timings["time_total_s"])
    return result


def check_output(out: Path) -> None:
    """OUT is a folder, or can become one, that this user may write (checked before anything is written)."""
    if out.exists() and not out.is_dir():
        raise ValidationError(f"--out {out}: is a file; expected a folder (new or from an earlier run)")
    parent = out
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ValidationError(f"--out {out}: {parent} is a file, so no folder can be made under it")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValidationError(f"--out {out}: {parent} is not writable")


def check_options(config: ReconstructConfig) -> tuple[str, str | Path | None]:
    """The refiner and its checkpoint, checked before any stage (a missing checkpoint fails here)."""
    from ggpt.refine.api import GGPT_INPUTS, METHODS
    from ggpt.weights import best_refiner, shipped_checkpoint_for

    method = config.refine or best_refiner()
    if method not in METHODS:
        raise ValidationError(f"--refine {method}: unknown refiner; expected one of {', '.join(METHODS)}")
    checkpoint = config.checkpoint
    if method in GGPT_INPUTS:
        checkpoint = checkpoint or shipped_checkpoint_for(GGPT_INPUTS[method])
        if checkpoint is None:
            raise ValidationError(f"--refine {method} needs GGPT weights: none ship with this version and no "
                                  "--checkpoint DIR was given (use --refine baseline)")
        if not Path(checkpoint).exists():
            raise ValidationError(f"--checkpoint {checkpoint}: does not exist; expected a GGPT checkpoint folder")
    if config.baseline_precision and method != "baseline":
        raise ValidationError(f"--baseline-precision weighs the baseline refiner's links; --refine {method} does "
                              "not run it (use --refine baseline)")
    if config.max_views is not None and config.max_views < 2:
        raise ValidationError(f"--max-views {config.max_views}: a reconstruction needs at least 2 views")
    if config.width < 32:
        raise ValidationError(f"--width {config.width}: expected at least 32 pixels")
    return method, checkpoint


def resolve_prior(config: ReconstructConfig) -> tuple[str, Path | None]:
    """The backend name and the file for ``file``; a path given as ``--prior`` means ``file``."""
    from ggpt.prior import BACKENDS

    name, path = config.prior, config.prior_file
    if name not in BACKENDS:
        if Path(name).exists():
            name, path = "file", Path(name)
        else:
            raise ValidationError(f"--prior {name}: unknown backend and not an existing file; expected one of "
                                  f"{', '.join(sorted(BACKENDS))} or a prior file/folder")
    if importlib.util.find_spec(BACKENDS[name]) is None:
        raise ValidationError(f"--prior {name}: this version of ggpt has no {BACKENDS[name]} module yet; use "
                              "--prior file --prior-file PRIOR.npz (any model's output), or simulated on a scene "
                              "with ground truth")
    return name, Path(path) if path is not None else None


def check_prior_source(backend: str, path: Path | None, inputs: Inputs) -> Path | None:
    """What the backend needs from the input exists (a prior file; ground truth for ``simulated``)."""
    if backend == "file":
        path = path or inputs.scene_prior
        if path is None:
            raise ValidationError(f"--prior file: no --prior-file given and no prior.npz in {inputs.root}; expected "
                                  "a prior .npz or a folder in the custom-eval layout")
        if not path.exists():
            raise ValidationError(f"--prior-file {path}: does not exist")
    if backend == "simulated" and inputs.gt is None:
        raise ValidationError(f"--prior simulated makes a prior from ground truth; {inputs.root} has none (expected "
                              "a scene folder with depths/, extrinsics.npy, intrinsics.npy)")
    return path


def exif_focal(inputs: Inputs) -> float | None:
    """The median EXIF focal of the photos at the working size, or None (then COLMAP guesses it); said in the log."""
    from ggpt.io.exif import exif_focal_px

    v = inputs.views
    focals = [exif_focal_px(p) for p in inputs.files]
    found = [f * v.width / size[0] for f, size in zip(focals, v.original_sizes) if f]
    if len(found) < len(focals) or not found:
        log.warning("no EXIF focal length in %d of %d photos; COLMAP guesses the focal (give --intrinsics to fix it)",
                    len(focals) - len(found), len(focals))
        return None
    f = float(np.median(found))
    log.info("focal from EXIF: %.1f px at width %d (a prior that SfM refines)", f, v.width)
    return f


def run_prior(backend: str, path: Path | None, inputs: Inputs, config: ReconstructConfig) -> Prior:
    """Run the backend, check its output against the views and put the known cameras on it."""
    from ggpt.prior import get_backend

    predict = get_backend(backend)
    scene = Scene(inputs.views, inputs.gt, None, str(inputs.root) if inputs.kind == "scene" else "")
    options = dict(config.prior_options)
    if backend == "file":
        options["path"] = path
    if backend == "colmap" and inputs.intrinsics is None and "prior_focal" not in options:
        options["prior_focal"] = exif_focal(inputs)
    if backend == "colmap" and "features" not in options:
        from ggpt.matching.learned import DEFAULT_COLMAP_FEATURES

        options["features"] = sparse_matcher(config) if config.matcher else DEFAULT_COLMAP_FEATURES
    try:
        prior = predict(scene, device=config.device, intrinsics=inputs.intrinsics, **options)
    except ImportError as exc:
        raise ValidationError(f"--prior {backend}: {exc}") from exc
    v = inputs.views
    if len(prior) != len(v) or (prior.cameras.width, prior.cameras.height) != (v.width, v.height):
        raise ValidationError(f"--prior {backend}: returned {len(prior)} maps of {prior.cameras.width}x"
                              f"{prior.cameras.height}; expected {len(v)} of {v.width}x{v.height}")
    source = prior.source or backend
    prior = apply_known_cameras(prior, inputs.intrinsics, inputs.poses)
    prior.source = source  # what the backend says of itself (the report shows it)
    return prior


def placed_views(inputs: Inputs, prior: Prior, backend: str) -> tuple[Inputs, Prior, list[dict]]:
    """The inputs and prior of the views the prior placed, and a record of those it did not."""
    missing = prior.unregistered()
    if not missing:
        return inputs, prior, []
    n, names = len(prior), inputs.views.names
    keep = [i for i in range(n) if i not in set(missing)]
    left_out = ", ".join(names[i] for i in missing)
    if len(keep) < 2:
        raise ValidationError(f"--prior {backend}: the prior placed {len(keep)} of {n} views (not placed: {left_out}); "
                              "a reconstruction needs at least 2 placed views (give --poses, or photos that overlap "
                              "more)")
    log.warning("the prior could not place %d of %d views; left out of the reconstruction: %s", len(missing), n,
                left_out)
    record = [{"index": i, "name": names[i], "file": inputs.files[i], "original_size": inputs.views.original_sizes[i]}
              for i in missing]
    return inputs.subset(keep), prior.subset(keep), record


def sparse_matcher(config: ReconstructConfig) -> str:
    """The sparse matcher of the run: ``--matcher`` or the default (``ggpt.matching.learned``)."""
    from ggpt.matching.learned import DEFAULT_MATCHER, SPARSE_MATCHERS

    name = config.matcher or DEFAULT_MATCHER
    if name not in SPARSE_MATCHERS:
        raise ValidationError(f"--matcher {name}: unknown; expected one of {', '.join(SPARSE_MATCHERS)}")
    return name


def sfm_config_for(inputs: Inputs, matcher: str = "sift"):
    """The SfM options the inputs call for: known K keeps the focal fixed, known poses skip BA,
    mixed image sizes give one PINHOLE camera per view; a learned ``matcher`` anchors BA and judges it."""
    from ggpt.sfm import SfMConfig
    from ggpt.sfm.bundle_adjustment import BAConfig

    ba = BAConfig()
    if inputs.mixed_sizes:
        ba = replace(ba, camera_model="PINHOLE", shared_camera=False)
    if inputs.intrinsics is not None:
        ba = replace(ba, refine_focal=False)
    cfg = SfMConfig(ba=ba, run_ba=inputs.poses is None)
    return cfg if matcher == "sift" else with_learned_matcher(cfg, matcher)


def with_learned_matcher(cfg, matcher: str):
    """SfM options whose BA anchors and acceptance evidence come from the learned ``matcher``."""
    return replace(cfg, learned_anchors=matcher, acceptance=replace(cfg.acceptance, evidence_matcher=matcher))


def evaluate(inputs: Inputs, unregistered: list[int], prior: Prior, sfm: SfMResult, rec: Reconstruction) -> dict | None:
    """Metrics of the prior, the refinement and X_s against ground truth, when the input has it.

    ``inputs`` are all the views; the ``unregistered`` ones (left out of ``prior``, ``sfm`` and ``rec``)
    count as misses.
    """
    gt = inputs.gt
    if gt is None:
        return None
    from ggpt.eval.metrics import evaluate_points, evaluate_sparse, expand_views, first_observations

    n = len(gt.cameras)
    placed = [i for i in range(n) if i not in set(unregistered)]
    out = {}
    for key, m in (("prior", prior), ("refined", rec)):
        points, cameras, present = expand_views(m.points, m.cameras, placed, n)
        out[key] = evaluate_points(points, gt, cameras, present=present)
    if bool(gt.valid.any()):
        view, pix = first_observations(sfm.obs_point, sfm.obs_view, sfm.obs_pixel, len(sfm.points))
        view = torch.where(view >= 0, torch.tensor(placed)[view.clamp_min(0)], view)
        out["sparse"] = evaluate_sparse(sfm.points, view, pix, gt)
    return out


def _file_hash(path) -> str | None:
    """Identity of a file or folder for a cache key: its path, size and modification time."""
    if path is None:
        return None
    p = Path(path)
    if not p.exists():
        return str(p)
    files = sorted(x for x in p.rglob("*") if x.is_file()) if p.is_dir() else [p]
    return str(p.resolve()) + ";" + ";".join(f"{f.name}:{f.stat().st_size}:{f.stat().st_mtime_ns}" for f in files)


class _Progress:
    """The stage being run (an interruption names it) and, when shown, a progress bar over the stages."""

    def __init__(self, show: bool):
        self.stage = "inputs"
        self.bar = None
        if show:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=len(STAGES) + 2, unit="stage", bar_format="{desc}: {n}/{total} stages [{elapsed}]")

    def set_description(self, stage: str) -> None:
        self.stage = stage
        if self.bar is not None:
            self.bar.set_description(stage)

    def update(self) -> None:
        if self.bar is not None:
            self.bar.update()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
