
import pytest
import torch

from ggpt.model.checkpoint import load_checkpoint, save_checkpoint
from ggpt.model.ggpt_net import GGPTNet
from ggpt.weights import best_refiner, shipped_card, shipped_checkpoint_for
from ggpt.weights.ship import CARD_KEYS, ship


def _card(**kw):
    card = {k: None for k in CARD_KEYS}
    card.update({"model": "tiny", "inputs": ["prior", "baseline"], "best_refiner": "baseline", **kw})
    return card


def test_ship_writes_half_precision_that_loads_back(tmp_path):
    torch.manual_seed(0)
    net = GGPTNet("tiny")
    torch.nn.init.normal_(net.head[-1].weight, std=0.1)
    save_checkpoint(net, tmp_path / "run")
    out = ship(tmp_path / "run", "ggpt-test", _card(steps=3), root=tmp_path / "weights")
    from safetensors.torch import load_file

    stored = load_file(str(out / "model.safetensors"))
    assert all(v.dtype == torch.float16 for v in stored.values() if v.is_floating_point())
    back = load_checkpoint(out)
    for (k, a), b in zip(net.state_dict().items(), back.state_dict().values()):
        assert b.dtype == a.dtype, k
        assert torch.equal(b, a.half().to(a.dtype)) if a.is_floating_point() else torch.equal(a, b)
    assert shipped_card("ggpt-test", tmp_path / "weights")["steps"] == 3
    assert shipped_checkpoint_for("baseline", tmp_path / "weights") == out
    assert shipped_checkpoint_for("other", tmp_path / "weights") is None


def test_ship_rejects_an_incomplete_card(tmp_path):
    save_checkpoint(GGPTNet("tiny"), tmp_path / "run")
    with pytest.raises(ValueError, match="lacks"):
        ship(tmp_path / "run", "x", {"model": "tiny"}, root=tmp_path)
    with pytest.raises(ValueError, match="best_refiner"):
        ship(tmp_path / "run", "x", _card(best_refiner="magic"), root=tmp_path)


def test_best_refiner_is_the_card_choice():
    card = shipped_card()
    assert best_refiner() == ("baseline" if card is None else card["best_refiner"])
