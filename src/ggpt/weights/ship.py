"""Ship a trained checkpoint inside the package: half-precision weights, its config and a card.

``python -m ggpt.weights.ship RUN/best --name ggpt-tiny --card card.json`` writes
``src/ggpt/weights/<name>/{model.safetensors, config.json, card.json}``. The weights are stored as
float16 (``load_checkpoint`` loads them into the float32 network); the card records what the
weights are: the data, steps, hours, the inputs they were trained for, dev and bench numbers,
and ``best_refiner`` (the refiner best on the dev split; "baseline" unless a GGPT variant beat it).
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from ggpt.model.checkpoint import CONFIG_FILE, FORMAT_VERSION, WEIGHTS_FILE

WEIGHTS_ROOT = Path(__file__).resolve().parent
CARD_KEYS = ("model", "inputs", "data", "steps", "hours", "dev", "bench", "best_refiner", "best_refiner_reason")


def ship(checkpoint: str | Path, name: str, card: dict, root: str | Path = WEIGHTS_ROOT) -> Path:
    """Copy ``checkpoint`` (a ``save_checkpoint`` folder) to ``root / name`` in float16 with ``card``.

    Raises:
        ValueError if the card lacks a key of ``CARD_KEYS`` or names an unknown refiner.
    """
    from safetensors.torch import load_file, save_file

    missing = [k for k in CARD_KEYS if k not in card]
    if missing:
        raise ValueError(f"ship: the card lacks {missing}")
    if card["best_refiner"] not in ("baseline", "ggpt", "ggpt_baseline"):
        raise ValueError(f"ship: best_refiner must be baseline, ggpt or ggpt_baseline, got {card['best_refiner']!r}")
    src = Path(checkpoint)
    for f in (WEIGHTS_FILE, CONFIG_FILE):
        if not (src / f).is_file():
            raise FileNotFoundError(f"ship: expected {src / f}")
    dst = Path(root) / name
    dst.mkdir(parents=True, exist_ok=True)
    state = {k: (v.half() if v.is_floating_point() else v).contiguous()
             for k, v in load_file(str(src / WEIGHTS_FILE)).items()}
    save_file(state, str(dst / WEIGHTS_FILE), metadata={"format_version": str(FORMAT_VERSION), "dtype": "float16"})
    shutil.copyfile(src / CONFIG_FILE, dst / CONFIG_FILE)
    (dst / "card.json").write_text(json.dumps(card, indent=1) + "\n")
    return dst


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m ggpt.weights.ship", description=__doc__.splitlines()[0])
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--name", default="ggpt-tiny")
    p.add_argument("--card", type=Path, required=True, help="JSON file with the card's fields")
    args = p.parse_args(argv)
    out = ship(args.checkpoint, args.name, json.loads(args.card.read_text()))
    print(f"shipped {args.checkpoint} -> {out} ({sum(f.stat().st_size for f in out.iterdir()) / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
