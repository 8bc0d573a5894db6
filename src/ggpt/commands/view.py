"""``ggpt view DIR``: a reconstruction in the browser with viser (``pip install -e ".[viewer]"``).

Scene nodes: ``/prior``, ``/sfm`` and ``/refined`` point clouds (from ``ff_points.ply``,
``sfm_points.ply``, ``ggpt_points.ply``; toggled by check boxes), and ``/cameras/NAME`` frusta with
their images (from ``cameras.json`` and ``images/``). Clouds are subsampled to ``--max-points``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from ggpt.types import ValidationError

CLOUDS = {"prior": "ff_points.ply", "sfm": "sfm_points.ply", "refined": "ggpt_points.ply"}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", help="open a ggpt reconstruct output folder in the browser (viser)")
    p.add_argument("dir", type=Path, help="a folder written by ggpt reconstruct")
    p.add_argument("--port", type=int, default=8080, help="port of the viewer (default 8080)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--max-points", type=int, default=300000, help="points drawn per cloud (default 300000)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    server, _ = serve(args.dir, args.port, args.host, args.max_points)
    print(f"ggpt view: http://{args.host}:{server.get_port()} (Ctrl+C to stop)")
    try:
        server.sleep_forever()
    except KeyboardInterrupt:
        server.stop()
    return 0


def import_viser():
    try:
        import viser
    except ImportError as exc:
        raise ValidationError("ggpt view needs viser: pip install -e \".[viewer]\" (or pip install viser)") from exc
    return viser


def load_cloud(path: Path, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """(P, 3) float32 points and (P, 3) uint8 colours of a PLY, a seeded subsample of at most ``max_points``."""
    from ggpt.io.ply import read_ply

    ply = read_ply(path)
    pts = np.stack([ply["x"], ply["y"], ply["z"]], axis=1).astype(np.float32)
    cols = (np.stack([ply["red"], ply["green"], ply["blue"]], axis=1) if "red" in ply
            else np.full((len(pts), 3), 180, np.uint8))
    if len(pts) > max_points:
        idx = np.sort(np.random.default_rng(0).choice(len(pts), max_points, replace=False))
        pts, cols = pts[idx], cols[idx]
    return pts, cols


def serve(folder: str | Path, port: int = 8080, host: str = "127.0.0.1", max_points: int = 300000):
    """Start a viser server showing the folder; returns (server, {node name: handle})."""
    folder = Path(folder)
    cameras_json = folder / "cameras.json"
    if not cameras_json.is_file():
        raise ValidationError(f"{folder}: no cameras.json; expected a folder written by ggpt reconstruct")
    viser = import_viser()
    server = viser.ViserServer(host=host, port=port, verbose=False)
    nodes = build_scene(server, folder, max_points)
    return server, nodes


def build_scene(server, folder: Path, max_points: int = 300000) -> dict:
    """Add the clouds, the camera frusta and the toggles to a viser server's scene."""
    from PIL import Image

    from ggpt.geometry.rotation import matrix_to_quaternion
    import torch

    nodes: dict = {}
    centres = []
    views = [v for v in json.loads((folder / "cameras.json").read_text())["views"] if v.get("registered", True)]
    for v in views:
        centres.append(v["center"])
    centres = np.asarray(centres)
    spread = float(np.linalg.norm(centres - centres.mean(0), axis=1).mean()) if len(centres) > 1 else 1.0
    size = max(spread, 1e-3)
    for label, name in CLOUDS.items():
        if (folder / name).is_file():
            pts, cols = load_cloud(folder / name, max_points)
            nodes[f"/{label}"] = server.scene.add_point_cloud(f"/{label}", pts, cols, point_size=0.004 * size,
                                                              visible=label != "prior")
    for v in views:
        E = np.asarray(v["world_to_camera"])
        K = np.asarray(v["K_working"])
        w, h = v["working_size"]
        R_c2w = E[:3, :3].T
        q = matrix_to_quaternion(torch.from_numpy(R_c2w)).numpy()
        image = None
        path = folder / v["image"]
        if path.is_file():
            with Image.open(path) as im:
                im = im.convert("RGB")
                im.thumbnail((160, 160))
                image = np.asarray(im)
        name = f"/cameras/{v['name']}"
        nodes[name] = server.scene.add_camera_frustum(name, fov=2 * math.atan(h / 2 / K[1, 1]), aspect=w / h,
                                                      scale=0.15 * size, image=image, wxyz=q,
                                                      position=np.asarray(v["center"]))
    for label in CLOUDS:
        if f"/{label}" in nodes:
            box = server.gui.add_checkbox(f"{label} cloud", initial_value=nodes[f"/{label}"].visible)
            box.on_update(_toggle(nodes[f"/{label}"], box))
    cams = [h for k, h in nodes.items() if k.startswith("/cameras/")]
    box = server.gui.add_checkbox("cameras", initial_value=True)
    box.on_update(_toggle_all(cams, box))
    return nodes


def _toggle(handle, box):
    def update(_event) -> None:
        handle.visible = box.value

    return update


def _toggle_all(handles, box):
    def update(_event) -> None:
        for h in handles:
            h.visible = box.value

    return update
