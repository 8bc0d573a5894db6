"""GGPT checkpoints: ``model.safetensors`` (weights and buffers) and ``config.json`` in one folder."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from ggpt.model.ggpt_net import GGPTConfig, GGPTNet

WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
FORMAT_VERSION = 1


def save_checkpoint(model: GGPTNet, path_dir: str | Path) -> Path:
    """Write the model's state dict and configuration.

    Args:
        model: the network.
        path_dir: folder to create or overwrite files in.
    Returns:
        The folder.
    """
    from safetensors.torch import save_file

    path = Path(path_dir)
    path.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    save_file(state, str(path / WEIGHTS_FILE), metadata={"format_version": str(FORMAT_VERSION)})
    meta = {"format_version": FORMAT_VERSION, "model": "GGPTNet", "config": model.config.to_dict()}
    (path / CONFIG_FILE).write_text(json.dumps(meta, indent=2) + "\n")
    return path


def load_checkpoint(path_dir: str | Path, device: str | torch.device = "cpu") -> GGPTNet:
    """Rebuild a network from a folder written by ``save_checkpoint``.

    Args:
        path_dir: the checkpoint folder.
        device: where to put the weights.
    Returns:
        The network in eval mode.
    """
    from safetensors.torch import load_file

    path = Path(path_dir)
    for name in (CONFIG_FILE, WEIGHTS_FILE):
        if not (path / name).is_file():
            raise FileNotFoundError(f"load_checkpoint: expected {path / name}")
    meta = json.loads((path / CONFIG_FILE).read_text())
    if meta.get("format_version") != FORMAT_VERSION or meta.get("model") != "GGPTNet":
        raise ValueError(f"load_checkpoint: {path / CONFIG_FILE} is not a GGPTNet checkpoint of format "
                         f"{FORMAT_VERSION}: {({k: meta.get(k) for k in ('model', 'format_version')})}")
    model = GGPTNet(GGPTConfig.from_dict(meta["config"]))
    model.load_state_dict(load_file(str(path / WEIGHTS_FILE)), strict=True)
    return model.to(device).eval()
