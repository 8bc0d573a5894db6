"""Checkpoint round trip."""

import json

import pytest
import torch

from ggpt.model.checkpoint import load_checkpoint, save_checkpoint
from ggpt.model.ggpt_net import GGPTNet


def test_round_trip_restores_config_weights_and_outputs(tmp_path):
    model = GGPTNet("tiny")
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.01 * torch.randn_like(p))  # move the zero-initialised head away from zero
    model.backbone.stem[1].running_mean.fill_(0.3)
    model.eval()
    save_checkpoint(model, tmp_path / "ckpt")
    meta = json.loads((tmp_path / "ckpt" / "config.json").read_text())
    assert meta["config"]["backbone"]["enc_channels"] == [32, 48, 64, 128, 192]
    loaded = load_checkpoint(tmp_path / "ckpt")
    assert loaded.config == model.config and not loaded.training
    for (k, a), (k2, b) in zip(model.state_dict().items(), loaded.state_dict().items()):
        assert k == k2 and torch.equal(a, b)
    coords = torch.rand(400, 3)
    none = torch.zeros(400, dtype=torch.bool)
    args = (coords, none, torch.zeros(400, 3), none, torch.tensor([400]))
    with torch.no_grad():
        assert torch.equal(model(*args)[0], loaded(*args)[0])


def test_missing_files_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="config.json"):
        load_checkpoint(tmp_path)
