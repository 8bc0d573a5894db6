"""GGPT weights shipped inside the package (half precision) and which refiner is best by default.

A shipped checkpoint is a folder here with ``model.safetensors``, ``config.json`` and ``card.json``
(the data it was trained on, steps, hours, dev and bench numbers, and the refiner it is best as).
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

DEFAULT_NAME = "ggpt-tiny"


def shipped_checkpoint(name: str = DEFAULT_NAME) -> Path | None:
    """The folder of a shipped checkpoint, or None when none ships under that name."""
    root = Path(str(resources.files("ggpt") / "weights" / name))
    return root if (root / "model.safetensors").is_file() else None


def _root() -> Path:
    return Path(str(resources.files("ggpt") / "weights"))


def shipped_card(name: str = DEFAULT_NAME, root: Path | None = None) -> dict | None:
    """The card of a shipped checkpoint (under ``root``, default the package's), or None."""
    folder = (root or _root()) / name
    if not (folder / "model.safetensors").is_file() or not (folder / "card.json").is_file():
        return None
    return json.loads((folder / "card.json").read_text())


def shipped_checkpoint_for(input_mode: str, root: Path | None = None) -> Path | None:
    """The first shipped checkpoint (by name) whose card lists ``input_mode`` ("prior" or "baseline")
    among its ``inputs``, or None."""
    base = root or _root()
    for folder in sorted(p for p in base.iterdir() if p.is_dir()):
        card = shipped_card(folder.name, base)
        if card is not None and input_mode in card.get("inputs", []):
            return folder
    return None


def best_refiner() -> str:
    """The refiner that was best on the dev split: the shipped card's ``best_refiner`` when weights
    ship ("ggpt" or "ggpt_baseline"), else the classical ``"baseline"``."""
    root = shipped_checkpoint()
    if root is None or not (root / "card.json").is_file():
        return "baseline"
    return str(json.loads((root / "card.json").read_text()).get("best_refiner", "baseline"))
