"""Benchmark a prior backend on scene folders with ground truth, beside the folders' own ``prior.npz``.

``python -m ggpt.prior.bench SCENE [SCENE ...] [--backend colmap] [--json out.json]``

Each scene's images alone are copied to a temporary folder, so the backend cannot read ground
truth; its prior is written there as a ``.npz`` and scored exactly as ``ggpt eval`` scores a file
(``ggpt.eval.cli.evaluate_file``). Wall and CPU seconds are of the backend call alone (CPU time
counts every thread of this process; on a busy machine wall time is the larger).
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from ggpt.eval.cli import evaluate_file
from ggpt.eval.table import markdown_table, write_json
from ggpt.io.prior import write_prior
from ggpt.io.scene import read_scene
from ggpt.prior import get_backend


def bench_scene(scene_dir: Path, backend: str = "colmap", **options) -> dict:
    """Metrics (percent), registration and time of one backend on one scene; the scene's ``prior.npz`` beside."""
    scene_dir = Path(scene_dir)
    with tempfile.TemporaryDirectory(prefix="ggpt-prior-bench-") as tmp:
        tmp = Path(tmp)
        shutil.copytree(scene_dir / "images", tmp / "images")
        scene = read_scene(tmp)
        wall, cpu = time.perf_counter(), time.process_time()
        try:
            prior = get_backend(backend)(scene, **options)
        except ValueError as exc:  # ValidationError and the backends' own input errors
            return {"scene": str(scene_dir), "error": str(exc)}
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        write_prior(prior, tmp / "prior.npz")
        metrics = evaluate_file(tmp / "prior.npz", scene_dir)
    row = {"scene": str(scene_dir), "wall_s": round(wall, 1), "cpu_s": round(cpu, 1), "source": prior.source}
    row.update({k: round(metrics[k], 1) for k in ("auc5", "auc10", "pose_auc5")})
    if (scene_dir / "prior.npz").exists():
        ref = evaluate_file(scene_dir / "prior.npz", scene_dir)
        row.update({f"file_{k}": round(ref[k], 1) for k in ("auc5", "auc10", "pose_auc5")})
    return row


def _option(text: str) -> tuple[str, object]:
    key, sep, value = text.partition("=")
    if not sep:
        raise SystemExit(f"--option {text!r}: expected KEY=VALUE")
    for cast in (int, float):
        try:
            return key, cast(value)
        except ValueError:
            pass
    return key, value


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m ggpt.prior.bench", description=__doc__.splitlines()[0])
    p.add_argument("scenes", type=Path, nargs="+", help="scene folders with ground truth")
    p.add_argument("--backend", default="colmap")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help="a backend option, e.g. features=aliked (numbers are parsed as numbers)")
    args = p.parse_args(argv)
    options = dict(_option(o) for o in args.option)
    rows = []
    for s in args.scenes:
        rows.append(bench_scene(s, args.backend, **options))
        print(rows[-1], flush=True)
    print(markdown_table(rows))
    if args.json:
        write_json(args.json, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
