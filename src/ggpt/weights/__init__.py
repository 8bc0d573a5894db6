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


def shipped_card(name: str = DEFAULT_NAME) -> dict | None:
    """The card of a shipped checkpoint, or None."""
    root = shipped_checkpoint(name)
    if root is None or not (root / "card.json").is_file():
        return None
    return json.loads((root / "card.json").read_text())


def shipped_checkpoint_for(input_mode: str) -> Path | None:
    """The shipped checkpoint trained for an input ("prior" or "baseline", card ``inputs``), or None."""
    root = Path(str(resources.files("ggpt") / "weights"))
    for folder in sorted(p for p in root.iterdir() if p.is_dir()):
        card = shipped_card(folder.name)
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
