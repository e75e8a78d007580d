"""Checkpoints: bit-exact round trip, no pickle, refusal of other versions and damage."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import torch

from bilateral_il.errors import UserError
from bilateral_il.policies import load_policy, make_config, make_model
from bilateral_il.policies.checkpoint import load_checkpoint, save_checkpoint
from bilateral_il.policies.normalization import NormStats


def saved(tmp_path, kind: str = "s2sm"):
    torch.manual_seed(1)
    model = make_model(make_config(kind, hidden_size=8, num_layers=2, autoregression=1))
    torch.nn.init.normal_(model.backbone.head.weight)  # residual models start with a zero head
    rng = np.random.default_rng(0)
    norm = NormStats(rng.normal(size=9), rng.uniform(0.5, 2, 9), rng.normal(size=9), rng.uniform(0.5, 2, 9))
    model.set_normalization({k: torch.as_tensor(v) for k, v in norm.to_dict().items()})
    path = save_checkpoint(tmp_path / "ckpt", model, norm, {"results": {"epochs": 3}})
    return model, path


@pytest.mark.parametrize("kind", ["s2m", "sm2sm", "s2sm"])
def test_save_load_gives_bit_identical_outputs(tmp_path, kind: str) -> None:
    model, path = saved(tmp_path, kind)
    loaded, config = load_checkpoint(path)
    assert config["model"]["kind"] == kind and config["format_version"] == 1
    assert {"package_version", "normalization", "results"} <= set(config)
    s, m = torch.randn(3, 20, 9), torch.randn(3, 20, 9)
    model.eval()
    with torch.no_grad():
        a = model(s, m)
        b = loaded(s, m)
    assert torch.equal(a[1], b[1])
    if kind != "s2m":
        assert torch.equal(a[0], b[0])
    for k, v in model.state_dict().items():
        assert torch.equal(v, loaded.state_dict()[k])
    assert load_policy(path).kind == kind


def test_pickle_renamed_to_safetensors_is_refused(tmp_path) -> None:
    model, path = saved(tmp_path)
    torch.save(model.state_dict(), path / "model.safetensors")  # a zip of pickles
    with pytest.raises(UserError, match="not a valid safetensors"):
        load_checkpoint(path)
    (path / "model.safetensors").write_bytes(pickle.dumps({"x": 1}))
    with pytest.raises(UserError, match="not a valid safetensors"):
        load_policy(path)


def test_other_format_version_and_bad_json_are_refused(tmp_path) -> None:
    _, path = saved(tmp_path)
    cfg_file = path / "config.json"
    cfg = json.loads(cfg_file.read_text())
    cfg["format_version"] = 99
    cfg_file.write_text(json.dumps(cfg))
    with pytest.raises(UserError, match="format version 99"):
        load_checkpoint(path)
    cfg_file.write_text("{not json")
    with pytest.raises(UserError, match="not a readable JSON"):
        load_checkpoint(path)
    with pytest.raises(UserError, match="no checkpoint"):
        load_checkpoint(tmp_path / "nowhere")


def test_weights_of_another_size_are_refused(tmp_path) -> None:
    _, path = saved(tmp_path)
    cfg_file = path / "config.json"
    cfg = json.loads(cfg_file.read_text())
    cfg["model"]["hidden_size"] = 16
    cfg_file.write_text(json.dumps(cfg))
    with pytest.raises(UserError, match="does not match"):
        load_checkpoint(path)
