"""The small sample scene embedded in the package (``ggpt/data/sample``, under 10 MB).

Same layout as every scene folder; to fit the budget the depth maps are float16 ``.npy`` and the
prior is a compressed float16 ``prior.npz`` (readers accept any float dtype).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from ggpt.synth.generate import render_sequence
from ggpt.types import Scene


def write_sample(out: str | Path, num_views: int = 6, seed: int = 0) -> Path:
    """Render a ``num_views``-view indoor sequence and write it compactly to ``out`` (replaced)."""
    from ggpt.io.scene import write_scene

    out = Path(out)
    seq = render_sequence("indoor", num_views, seed, profiles=("vggt",))
    for sub in ("images", "depths"):
        if (out / sub).exists():
            shutil.rmtree(out / sub)
    write_scene(Scene(seq.scene.views, seq.scene.gt, None), out, image_format="jpg", depth_dtype=np.float16)
    p = seq.priors["vggt"]
    np.savez_compressed(out / "prior.npz", points=p.points.numpy().astype(np.float16),
                        conf=p.conf.numpy().astype(np.float16),
                        extrinsics=p.cameras.extrinsics.numpy().astype(np.float32),
                        intrinsics=p.cameras.intrinsics.numpy().astype(np.float32))
    (out / "README.md").write_text(
        f"# Sample scene\n\nMade by `ggpt synth sample --out {out}` (indoor world, seed {seed}, {num_views} views at "
        f"518 x 388): JPEG (quality 95) images, exact float16 depth in metres, world-to-camera extrinsics, intrinsics, and a "
        f"simulated `vggt` prior (float16). Regenerate it with the same command; do not edit by hand.\n")
    (out / "meta.json").write_text(json.dumps({"family": "indoor", "seed": seed, "num_views": num_views}))
    return out
