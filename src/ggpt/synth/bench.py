"""The deterministic benchmark suite and the training set, written as scene folders.

Benchmark: ``DIR/<family>-<N>/<seq id>/`` for every family x N in {4, 8, 16} (8 sequences each by
default, 32 with ``full``), plus windows of the real ``hololens-000`` sequence as ``DIR/hololens-<N>/``.
Every scene has ``prior.npz`` (vggt profile) and ``prior_<profile>.npz`` for the others. The prior of
each profile is scored against the ground truth (robust Sim3, ``ggpt.eval``) into ``calibration.json``
(``calibration_<families>.json`` for the ring and realistic families, which have splits of their own).

Splits: ``bench`` (indoor, outdoor, object), ``ring`` and ``realistic`` draw from the evaluation seed
stream; ``dev`` draws the same kinds of worlds of any family from a disjoint stream, to tune on; ``long``
(built only when asked) draws walk-through sequences of a suite of rooms and a winding lane from a third
stream, one job per sequence writing its longest length and its prefixes (``ggpt.synth.long``).

Training: ``DIR/<seq id>/`` indoor sequences of 4 to 16 views; sharded and resumable.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ggpt.prior.simulated import PROFILES
from ggpt.synth.generate import (DONE, get_capture, hash_seed, is_done, prior_filename, profiles_version,
                                 render_sequence, simulate_priors, write_sequence)
from ggpt.types import ValidationError

log = logging.getLogger(__name__)

VIEW_COUNTS = (4, 8, 16)
BENCH_FAMILIES = ("indoor", "outdoor", "object")
EXTRA_FAMILIES = ("ring", "realistic")  # evaluation splits of their own, without hololens windows
METRICS = ("auc5", "auc10", "pose_auc5")
# how the priors' scores were measured; a sequence scored otherwise is scored again from its prior files.
# 2: the alignment keeps the best of ``align.RESTARTS`` LO-RANSAC runs (1: one run; docs/decisions.md#scores-version)
SCORES_VERSION = 2
STREAMS = ("bench", "dev")  # seed streams: the evaluation splits, and a disjoint one to tune on
LONG = "long"  # the walk-through split (its own seed stream)
LONG_DEV = "long-dev"  # walk-throughs from another seed stream, to tune pair selection on
LONGS = (LONG, LONG_DEV)
SPLITS = STREAMS + EXTRA_FAMILIES + LONGS


@dataclass(frozen=True)
class Job:
    """One sequence to make: synthetic (family, N, index) or a real window (family 'hololens')."""

    family: str
    num_views: int
    index: int
    out: str
    source: str = ""
    start: int = 0
    stride: int = 1
    split: str = "bench"  # seed stream: "bench" (the evaluation splits), "dev" (for tuning) or "long"
    prefixes: tuple[int, ...] = ()  # long split: the view counts written (the last is num_views)

    @property
    def world(self) -> str:
        """The world family of a synthetic job (a family with several alternates them by index)."""
        worlds = get_capture(self.family).worlds
        return worlds[self.index % len(worlds)]


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)


def _score(scene_gt, priors: dict) -> dict:
    from ggpt.eval.metrics import evaluate_prior

    out = {}
    for name, prior in priors.items():
        m = evaluate_prior(prior, scene_gt)
        out[name] = {k: (None if m.get(k) is None else float(m[k])) for k in METRICS}
    return out


def run_any(job: Job) -> list[tuple[Job, dict]]:
    """``run_long_job`` for a long-split job, else ``run_job``; (job, scores) per scene folder written."""
    return run_long_job(job) if job.prefixes else [run_job(job)]


def long_roots(job: Job) -> dict[int, Path]:
    """{N: scene folder} of a long-split job: ``<out>/<family>-<N>/<id>`` beside its own folder."""
    root = Path(job.out)
    return {n: root.parents[1] / f"{job.family}-{n}" / root.name for n in job.prefixes}


def run_long_job(job: Job) -> list[tuple[Job, dict]]:
    """Render one walk-through at its longest length and write it and every prefix (reused when finished).

    Each prefix folder holds the first N views and the slice of every prior; its ``done.json`` says which
    sequence it is a prefix of and the walk's overlap summary, ``covisibility.npy`` the (N, N) probe
    overlap. The top-down picture of the walk goes to ``<out>/../../walk_<family>_<id>.png``.
    """
    from ggpt.synth.long import prefix, render_long
    from ggpt.synth.walk import overlap_stats
    from ggpt.synth.walk_plot import plot_walk

    roots = long_roots(job)
    version = profiles_version()
    done = [json.loads((r / DONE).read_text()) if (r / DONE).exists() else {} for r in roots.values()]
    if all(d.get("profiles_version") == version and "scores" in d for d in done):
        return [(replace(job, num_views=n, out=str(r), prefixes=()), current_scores(r, d))
                for (n, r), d in zip(roots.items(), done)]
    seed = job_seed(job)
    long = render_long(job.family, job.num_views, seed)
    full = Path(job.out)
    results = []
    for n, root in roots.items():
        seq = prefix(long.sequence, n)
        scores = _score(seq.scene.gt, seq.priors)
        meta = {"split": job.split, "prefix_of": f"{full.parent.name}/{full.name}", "views": n,
                "walk": overlap_stats(long.walk.overlap[:n, :n]), "walk_length_m": float(long.walk.arc[n - 1]),
                "world": long.world.meta["layout"], "seconds": long.seconds, "scores": scores,
                "profiles_version": version}
        write_sequence(seq, root, meta=meta)
        np.save(root / "covisibility.npy", long.walk.overlap[:n, :n].astype(np.float32))
        results.append((replace(job, num_views=n, out=str(root), prefixes=()), scores))
    plot_walk(long.world, long.walk, full.parents[1] / f"walk_{job.family}_{full.name}.png",
              f"{job.family} walk-through {full.name}: {job.num_views} views, {long.walk.arc[-1]:.0f} m",
              marks=job.prefixes)
    return results


def run_job(job: Job) -> tuple[Job, dict]:
    """Make (or reuse) one benchmark sequence and score its priors; returns the job and its scores.

    A finished sequence is reused; if the prior profiles changed since, its priors are simulated
    again from the scene folder (no re-rendering) and re-scored.
    """
    root = Path(job.out)
    marker = root / DONE
    version = profiles_version()
    if marker.exists():
        info = json.loads(marker.read_text())
        if info.get("profiles_version") == version and "scores" in info:
            return job, current_scores(root, info)
        if job.family != "hololens":
            return job, _rescore(root, info, version)
    if job.family == "hololens":
        from ggpt.prior.simulated import simulate_prior
        from ggpt.synth.generate import Sequence
        from ggpt.synth.importer import load_window
        from ggpt.types import Scene

        frames = [job.start + k * job.stride for k in range(job.num_views)]
        views, gt, filled = load_window(job.source, frames)
        seed = hash_seed("bench", job.family, job.num_views, job.start)
        priors = {p: simulate_prior(gt, views.images, p, seed=hash_seed(seed, p), fill=filled) for p in PROFILES}
        seq = Sequence(Scene(views, gt, priors["vggt"]), priors, "real", seed)
        meta = {"source": job.source, "frames": frames}
    else:
        seed = job_seed(job)
        seq = render_sequence(job.family, job.num_views, seed, world=job.world)
        meta = {} if job.world == job.family else {"world": job.world}
    scores = _score(seq.scene.gt, seq.priors)
    write_sequence(seq, root, meta={**meta, "scores": scores, "profiles_version": version,
                                    "scores_version": SCORES_VERSION})
    return job, scores


def current_scores(root: Path, info: dict) -> dict:
    """A finished sequence's stored scores, scored again from its prior files if ``SCORES_VERSION`` changed."""
    return info["scores"] if info.get("scores_version", 1) == SCORES_VERSION else _score_written(root, info)


def _score_written(root: Path, info: dict) -> dict:
    """Score the prior files a finished sequence holds again (``SCORES_VERSION`` changed) and record it."""
    from ggpt.io.scene import read_prior_for, read_scene

    scene = read_scene(root, target_width=None, with_prior=False)  # as written, as it was scored
    priors = {name: read_prior_for(scene, root / prior_filename(name)) for name in PROFILES
              if (root / prior_filename(name)).exists()}
    scores = _score(scene.gt, priors)
    (root / DONE).write_text(json.dumps({**info, "scores": scores, "scores_version": SCORES_VERSION}))
    return scores


def job_seed(job: Job) -> int:
    """The world seed of a synthetic job: its split's seed stream, family, view count and index."""
    return hash_seed(job.split, job.family, job.num_views, job.index)


def _rescore(root: Path, info: dict, version: int) -> dict:
    from ggpt.io.prior import write_prior
    from ggpt.io.scene import read_scene

    scene = read_scene(root, with_prior=False)
    priors = simulate_priors(scene.gt, scene.views.images, info["seed"])
    for name, prior in priors.items():
        write_prior(prior, root / prior_filename(name), compress=False)
    scores = _score(scene.gt, priors)
    (root / DONE).write_text(json.dumps({**info, "scores": scores, "profiles_version": version,
                                         "scores_version": SCORES_VERSION}))
    return scores


def split_families(split: str, families: tuple[str, ...] | None = None) -> tuple[str, ...]:
    """The families of a split: ``ring`` and ``realistic`` are their own; ``long`` takes indoor and outdoor;
    ``bench`` and ``dev`` take any."""
    if split not in SPLITS:
        raise ValueError(f"benchmark split {split!r} is not one of {SPLITS}")
    if split in LONGS:
        from ggpt.synth.long import LONG_FAMILIES

        families = LONG_FAMILIES if families is None else tuple(families)
        if not set(families) <= set(LONG_FAMILIES):
            raise ValidationError(f"benchmark split {split!r} has the families {LONG_FAMILIES}, not {families}")
        return families
    if split in EXTRA_FAMILIES:
        if families is not None and tuple(families) != (split,):
            raise ValueError(f"benchmark split {split!r} has the {split} family only, not {tuple(families)}")
        return (split,)
    families = BENCH_FAMILIES if families is None else tuple(families)
    for f in families:
        get_capture(f)
    return families


def calibration_stem(families: tuple[str, ...]) -> str:
    """``calibration`` for the original families, ``calibration_<f>_...`` naming any others (one file each)."""
    extra = [f for f in families if f not in BENCH_FAMILIES]
    return "_".join(["calibration", *extra])


def benchmark_jobs(out: Path, sequences: int, hololens: Path | None, families=None, view_counts=VIEW_COUNTS,
                   split: str = "bench") -> list[Job]:
    """The jobs of a benchmark folder; ``split="dev"`` draws other seeds (a tuning set, never evaluated on).

    ``families`` defaults to the split's (``split_families``); the ring and realistic splits draw from the
    evaluation seed stream and have no hololens windows. ``split="long"``: one job per family and sequence,
    rendering ``max(view_counts)`` views and writing every count as a prefix (no hololens windows).
    """
    families = split_families(split, families)
    if split in LONGS:
        n, counts = max(view_counts), tuple(sorted(set(view_counts)))
        return [Job(f, n, i, str(out / f"{f}-{n}" / f"{i:04d}"), split=split, prefixes=counts)
                for f in families for i in range(sequences)]
    stream = "dev" if split == "dev" else "bench"
    jobs = [Job(f, n, i, str(out / f"{f}-{n}" / f"{i:04d}"), split=stream) for n in sorted(view_counts, reverse=True)
            for f in families for i in range(sequences)]
    if hololens is not None and split in STREAMS:
        from ggpt.synth.importer import dev_window_starts, read_rgbd, window_starts

        total = len(read_rgbd(hololens)[0])
        starts = dev_window_starts if split == "dev" else window_starts  # dev: frames the evaluation never uses
        for n in view_counts:
            for i, s in enumerate(starts(total, n, 1, sequences)):
                jobs.append(Job("hololens", n, i, str(out / f"hololens-{n}" / f"{s:05d}"), str(hololens), s, 1))
    return jobs


def run_jobs(jobs: list[Job], workers: int, desc: str) -> list[tuple[Job, dict]]:
    from tqdm import tqdm

    results = []
    if workers <= 1:
        _init_worker()
        for job in tqdm(jobs, desc=desc):
            results.extend(run_any(job))
        return results
    import multiprocessing as mp

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with mp.get_context("spawn").Pool(workers, initializer=_init_worker) as pool:
        for r in tqdm(pool.imap_unordered(run_any, jobs), total=len(jobs), desc=desc):
            results.extend(r)
        pool.close()  # let the workers exit on their own (terminate() makes pycolmap print stack traces)
        pool.join()
    return results


def calibration(results: list[tuple[Job, dict]]) -> dict:
    """{split: {profile: {metric: mean over sequences, 'sequences': count}}}."""
    table: dict = {}
    for job, scores in results:
        split = f"{job.family}-{job.num_views}"
        for prof, m in scores.items():
            table.setdefault(split, {}).setdefault(prof, []).append(m)
    out: dict = {}
    for split in sorted(table, key=_split_key):
        out[split] = {}
        for prof, rows in table[split].items():
            agg = {k: float(np.mean([r[k] for r in rows if r[k] is not None])) if any(r[k] is not None for r in rows)
                   else None for k in METRICS}
            out[split][prof] = {**agg, "sequences": len(rows)}
    return out


def merge_calibration(old: dict, new: dict) -> dict:
    """The splits of an earlier calibration file that this run did not make, and this run's (sorted).

    A run of some families or view counts into an existing folder keeps the other splits' rows."""
    merged = {**old, **new}
    return {k: merged[k] for k in sorted(merged, key=_split_key)}


def _split_key(split: str) -> tuple:
    fam, n = split.rsplit("-", 1)
    order = {f: i for i, f in enumerate(BENCH_FAMILIES + EXTRA_FAMILIES + ("hololens",))}
    return order.get(fam, 99), int(n)


def calibration_table(cal: dict) -> str:
    """Markdown: one row per split, auc5 / auc10 / pose_auc5 for every profile."""
    profiles = list(PROFILES)
    head = "| split | " + " | ".join(f"{p} auc5 / auc10 / pose_auc5" for p in profiles) + " |"
    sep = "| --- |" + " --- |" * len(profiles)
    rows = [head, sep]
    for split, per in cal.items():
        cells = []
        for p in profiles:
            m = per.get(p)
            cells.append("-" if m is None else " / ".join("-" if m[k] is None else f"{m[k]:.1f}" for k in METRICS))
        rows.append(f"| {split} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def train_jobs(out: Path, num: int, shard: int, shards: int) -> list[tuple[int, Path]]:
    """(index, folder) of the training sequences of one shard (index % shards == shard)."""
    return [(i, out / f"{i:06d}") for i in range(num) if i % shards == shard]


def make_train_sequence(item: tuple[int, str]) -> str:
    """Make one training sequence (indoor, 4 to 16 views) unless it is already finished."""
    i, root = item
    if is_done(root):
        return root
    seed = hash_seed("train", i)
    n = int(np.random.default_rng(seed).integers(4, 17))
    write_sequence(render_sequence("indoor", n, seed), root)
    return root
