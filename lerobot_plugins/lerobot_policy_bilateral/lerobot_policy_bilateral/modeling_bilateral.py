"""``BilateralPolicy``: one of bilateral-il's LSTM models inside LeRobot's ``PreTrainedPolicy``."""

from __future__ import annotations

from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor

from bilateral_il.policies.lerobot_bilateral import build_model, window_loss
from lerobot_policy_bilateral.common import OurModelPolicy
from lerobot_policy_bilateral.configuration_bilateral import BilateralConfig


class BilateralPolicy(OurModelPolicy, PreTrainedPolicy):
    """S2M, SM2SM or S2SM (``config.model``); ``action`` is M̂[t+1], Ŝ[t+1] stays inside."""

    config_class = BilateralConfig
    name = "bilateral"

    def __init__(self, config: BilateralConfig, dataset_stats=None, dataset_meta=None, **kwargs) -> None:
        PreTrainedPolicy.__init__(self, config)
        model = build_model(config.model, config.hidden_size, config.num_layers, config.autoregression,
                            config.lower)  # fmt: skip
        self.setup(config, model, dataset_stats, dataset_meta)

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        s, m = batch["observation.state"], batch["action"]  # (B, L+1, 9) each, one policy step apart
        loss = window_loss(self.model, s, m, self.config.autoregression, batch.get("action_is_pad"))
        return loss, {"mse_normalised": float(loss.detach())}
