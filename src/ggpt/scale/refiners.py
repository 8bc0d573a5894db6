"""Peak memory and time of the refiners and the guidance maps against the number of views.

``python -m ggpt.scale.refiners --scene DIR --json FILE [--views 8 32 100] [--what baseline ggpt guidance]``

The inputs are fabricated (``scale.fabricate.repeat_views``): the scene's prior and a synthetic X_s
(``refine.synthetic_sfm``, ``--points-per-view`` anchors per view) repeated as translated copies to
N views. Each (what, N) runs in a fresh Python process; its peak RSS is measured as in
``scale.memory`` (reset after the inputs are built, read after the call), so ``peak_gb`` is the
process peak during the call (inputs included, listed as ``inputs_gb``) and ``extra_gb`` what the
call added on top. GGPT runs with a stand-in network (returns its input, confidence 1): the
network's own memory depends on the batch (``max_batch_points``), not on N, and its time would
hide the refiner's bookkeeping.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from ggpt.eval.table import markdown_table, write_json

WHAT = ("baseline", "ggpt", "ggpt_s6", "guidance")


def identity_net(coords, is_guidance, link, has_link, offsets):
    """Stand-in network: x_hat = coords, confidence 1."""
    return coords, torch.ones(coords.shape[0])


def prepare(scene_dir: str | Path, out: str | Path, points_per_view: int = 30_000) -> Path:
    """Read the scene, make its synthetic X_s and save (prior, sfm) to ``out`` (torch.save)."""
    from ggpt.io.scene import read_scene
    from ggpt.refine.synthetic_sfm import SyntheticSfMConfig, synthetic_sfm

    scene = read_scene(scene_dir)
    if scene.prior is None or scene.gt is None:
        raise FileNotFoundError(f"{scene_dir}: needs prior.npz and ground truth")
    sfm = synthetic_sfm(scene.gt, scene.prior, scene.views, SyntheticSfMConfig(points_per_view=points_per_view))
    torch.save({"prior": scene.prior, "sfm": sfm}, out)
    return Path(out)


def _worker(payload: str, what: str, n: int) -> None:
    """One measurement in this process; prints a JSON line."""
    from ggpt.scale.fabricate import repeat_views
    from ggpt.scale.memory import read_status_kb, release_free_memory, reset_peak

    torch.set_num_threads(1)
    base = torch.load(payload, weights_only=False)
    prior, sfm = repeat_views(base["prior"], base["sfm"], n)
    del base
    import gc

    gc.collect()
    release_free_memory()
    inputs = read_status_kb("VmRSS") / 1e6
    reset_peak()
    t0 = time.perf_counter()
    if what == "baseline":
        from ggpt.refine.baseline import refine_baseline

        out = refine_baseline(prior, sfm).points
    elif what in ("ggpt", "ggpt_s6"):
        from ggpt.refine.ggpt_refiner import GGPTRefineConfig, refine_ggpt

        cfg = GGPTRefineConfig() if what == "ggpt" else GGPTRefineConfig(dense_stride=6, max_guidance=30_000)
        out = refine_ggpt(prior, sfm, identity_net, cfg).points
    elif what == "guidance":
        from ggpt.sfm.guidance import guidance_maps

        out = guidance_maps(sfm.points, sfm.obs_point, sfm.obs_view, sfm.cameras)[0]
    else:
        raise ValueError(f"unknown measurement {what!r}; expected one of {WHAT}")
    secs = time.perf_counter() - t0
    peak = read_status_kb("VmHWM") / 1e6
    print(json.dumps({"what": what, "views": n, "time_s": secs, "peak_gb": peak, "inputs_gb": inputs,
                      "extra_gb": peak - inputs, "num_xs": len(sfm.points), "num_obs": len(sfm.obs_point),
                      "linked_pct": float(sfm.guidance_mask.float().mean() * 100),
                      "checksum": float(out.double().abs().sum())}))


def measure(payload: Path, what: str, n: int, timeout: float = 1800) -> dict:
    code = "import sys; from ggpt.scale.refiners import _worker; _worker(sys.argv[1], sys.argv[2], int(sys.argv[3]))"
    try:
        proc = subprocess.run([sys.executable, "-c", code, str(payload), what, str(n)], capture_output=True,
                              text=True, timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        return {"what": what, "views": n, "error": f"timeout after {timeout:.0f} s"}
    if proc.returncode != 0:
        return {"what": what, "views": n, "error": f"exit {proc.returncode}: {proc.stderr.strip()[-300:]}"}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m ggpt.scale.refiners", description=__doc__.splitlines()[0])
    p.add_argument("--scene", required=True, help="scene folder with prior.npz and ground truth")
    p.add_argument("--json", required=True)
    p.add_argument("--views", type=int, nargs="+", default=[8, 32, 100])
    p.add_argument("--what", nargs="+", default=list(WHAT), choices=WHAT)
    p.add_argument("--points-per-view", type=int, default=30_000)
    p.add_argument("--label", default="", help="a label stored with every row (e.g. before / after)")
    args = p.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        payload = prepare(args.scene, Path(tmp) / "base.pt", args.points_per_view)
        for what in args.what:
            for n in args.views:
                row = {"label": args.label, **measure(payload, what, n)}
                rows.append(row)
                print(json.dumps(row), flush=True)
                write_json(args.json, {"scene": str(args.scene), "rows": rows})
    print(markdown_table(rows, ["label", "what", "views", "time_s", "peak_gb", "inputs_gb", "extra_gb", "num_xs",
                                "num_obs", "linked_pct", "checksum", "error"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
