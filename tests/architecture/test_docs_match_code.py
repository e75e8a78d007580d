"""Defaults the docs state are the defaults the code has (a doc that states a default is a promise)."""

from __future__ import annotations

import re
from pathlib import Path

from bilateral_il.execution.runner import RunSettings
from bilateral_il.training.trainer import (
    BASE_RECIPE,
    DEFAULT_EPOCHS,
    S2SM_AR_NOISE,
    S2SM_AR_RECIPE,
    S2SM_AR_TAU_NOISE,
    TrainConfig,
)

DOCS = Path(__file__).resolve().parents[2] / "docs"


def _table_row(doc: str, name: str) -> str:
    match = re.search(rf"^\| {re.escape(name)} \| ([^|]+) \|", (DOCS / doc).read_text(), flags=re.M)
    assert match, f"docs/{doc} has no row for {name}"
    return match.group(1).strip()


def test_training_defaults_table():
    cfg = TrainConfig()
    assert _table_row("training.md", "hidden × layers") == f"{cfg.hidden_size} × {cfg.num_layers}"
    assert float(_table_row("training.md", "lr")) == cfg.lr
    noise = _table_row("training.md", "input_noise_std")
    assert cfg.input_noise_std == BASE_RECIPE["input_noise_std"] and noise.startswith(
        f"{cfg.input_noise_std:g};"
    )
    assert f"S2SM N ≥ 2: {S2SM_AR_NOISE[2]:g} below N = {max(S2SM_AR_NOISE)}" in noise
    assert S2SM_AR_NOISE[max(S2SM_AR_NOISE)] == cfg.input_noise_std  # from N = 10 on: the base level
    tau = _table_row("training.md", "tau_noise_std")
    assert cfg.tau_noise_std == BASE_RECIPE["tau_noise_std"] and tau.startswith(f"{cfg.tau_noise_std:g};")
    assert list(S2SM_AR_TAU_NOISE) == [2] and f"S2SM N ≥ 2: {S2SM_AR_TAU_NOISE[2]:g} (" in tau
    assert f"`tau_noise_joints` = {cfg.tau_noise_joints}" in tau
    assert _table_row("training.md", "loss_weighting") == f'"{cfg.loss_weighting}"'
    assert _table_row("training.md", "eval_every, patience") == f"{cfg.eval_every}, {cfg.patience}"
    epochs = _table_row("training.md", "epochs")
    assert f"N = 1: {DEFAULT_EPOCHS[1]}, N ≥ 2: {DEFAULT_EPOCHS[2]}" in epochs
    assert f"patience {cfg.patience}" in epochs and f"S2SM N ≥ 2: {S2SM_AR_RECIPE['epochs']}" in epochs
    seg = _table_row("training.md", "segment_steps")
    assert seg.startswith(f"{BASE_RECIPE['segment_steps']} ") and S2SM_AR_RECIPE["segment_steps"] is None
    assert (
        f"`tbptt_steps` = {S2SM_AR_RECIPE['tbptt_steps']}" in seg and f'"{S2SM_AR_RECIPE["select"]}"' in seg
    )


def test_training_options_table():
    cfg = TrainConfig()
    assert _table_row("training.md", "`select`") == f'`"{cfg.select}"`'
    for name in ("snapshot_every", "feedback_noise_std", "input_jitter_ms"):
        assert float(_table_row("training.md", f"`{name}`")) == getattr(cfg, name), name


def test_execution_defaults():
    s = RunSettings()
    text = (DOCS / "execution.md").read_text()
    assert f'`command_hold="{s.command_hold}"`, `lpf_rate="{s.lpf_rate}"`' in text
    assert f"`lpf_lead={s.lpf_lead}`" in text
    fb = _table_row("execution.md", "`fb`")
    assert fb.startswith("eqs. 12–15")
    assert f"K = {s.lpf_k:g}" in (DOCS / "execution.md").read_text().split("| `fb` |")[1].splitlines()[0]
    ev = " ".join((DOCS / "evaluation.md").read_text().split())
    assert f'`RunSettings.lpf_rate = "{s.lpf_rate}"`' in ev and f"K = {s.lpf_k:g}" in ev


def test_act_defaults_table():
    from bilateral_il.training.act_trainer import ACTTrainConfig

    c = ACTTrainConfig()
    assert _table_row("training.md", "ACT chunk_size × history") == f"{c.chunk_size} × {c.history}"
    assert _table_row("training.md", "ACT width") == (
        f"{c.dim_model} ({c.n_heads} heads, feed-forward {c.dim_feedforward}), "
        f"{c.n_encoder_layers} encoder + {c.n_decoder_layers} decoder layers"
    )
    assert (
        _table_row("training.md", "ACT execution, ensemble_coeff") == f'"{c.execution}", {c.ensemble_coeff:g}'
    )
    assert _table_row("training.md", "ACT epochs × steps_per_epoch × batch_size") == (
        f"{c.epochs} × {c.steps_per_epoch} × {c.batch_size}"
    )
    lr, wd = (float(x) for x in _table_row("training.md", "ACT lr, weight_decay").split(","))
    assert (lr, wd) == (c.lr, c.weight_decay)
    assert _table_row("training.md", "ACT loss_weighting") == f'"{c.loss_weighting}"'
    noise, dropout = (float(x) for x in _table_row("training.md", "ACT input_noise_std, dropout").split(","))
    assert (noise, dropout) == (c.input_noise_std, c.dropout)
    assert _table_row("training.md", "ACT use_vae") == str(c.use_vae)
