"""``BilateralPolicy``: bilateral-il's model inside LeRobot's ``PreTrainedPolicy``."""

from __future__ import annotations

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor

from bilateral_il.policies.lerobot_bilateral import build_model, norm_from_lerobot_stats, window_loss
from lerobot_policy_bilateral.configuration_bilateral import BilateralConfig


def references_json(dataset: str) -> str:
    """The demonstration references (strict rule) of one of our datasets with ground truth, as JSON."""
    import json

    from bilateral_il.datasets import load_dataset
    from bilateral_il.errors import require
    from bilateral_il.training.provenance import demonstration_references

    refs = demonstration_references(load_dataset(dataset).episodes)
    require(refs is not None, f"{dataset}: no episode has ground truth (truth.*) and a paper height")
    return json.dumps(refs)


class BilateralPolicy(PreTrainedPolicy):
    """S2M, SM2SM or S2SM (``config.model``); ``action`` is M̂[t+1], Ŝ[t+1] stays inside."""

    config_class = BilateralConfig
    name = "bilateral"

    def __init__(self, config: BilateralConfig, dataset_stats=None, dataset_meta=None, **kwargs) -> None:
        super().__init__(config)
        config.validate_features()
        if dataset_meta is not None and int(dataset_meta.fps) != config.dataset_fps:
            fps = dataset_meta.fps
            raise ValueError(f"the dataset is at {fps} fps but --policy.dataset_fps is "
                             f"{config.dataset_fps}; pass --policy.dataset_fps={fps}")  # fmt: skip
        self.model = build_model(config.model, config.hidden_size, config.num_layers, config.autoregression,
                                 config.lower)  # fmt: skip
        if (
            dataset_stats is not None
        ):  # a fresh policy: the dataset's statistics (from_pretrained: the buffers)
            self.model.set_normalization(norm_from_lerobot_stats(dataset_stats))
        if config.references_from and not config.references_json:
            config.references_json = references_json(config.references_from)
        self.reset()

    def get_optim_params(self) -> dict:
        return self.parameters()

    def reset(self) -> None:
        self._state = None
        self._m_prev: Tensor | None = None

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        s, m = batch["observation.state"], batch["action"]  # (B, L+1, 9) each, 20 ms apart
        pad = batch.get("action_is_pad")
        loss = window_loss(self.model, s, m, self.config.autoregression, pad)
        return loss, {"mse_normalised": float(loss.detach())}

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        return self.select_action(batch)[:, None]

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """One policy step from S_res ``(B, 9)``: the master prediction M̂[t+1] ``(B, 9)``.
        SM2SM is fed its own previous M̂ (the first step: [θ_s, ω_s, −τ_s], as our Policy)."""
        s = batch["observation.state"].to(torch.float32)[:, None]  # (B, 1, 9)
        m = None
        if "m" in self.model.input_parts:
            if self._m_prev is None:
                m = s.clone()
                m[..., 6:] = -m[..., 6:]
            else:
                m = self._m_prev
        x = self.model.normalize_inputs(s, m)
        y, self._state = self.model.predict(x, self._state)
        _, m_hat = self.model.denormalize_outputs(y)  # (B, 1, 9)
        self._m_prev = m_hat
        return m_hat[:, 0]
