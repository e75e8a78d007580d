"""``BilateralACTPolicy``: bilateral-il's ACT inside LeRobot's ``PreTrainedPolicy``."""

from __future__ import annotations

from dataclasses import asdict

from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor

from bilateral_il.policies.lerobot_bilateral import act_chunk_loss, act_model
from lerobot_policy_bilateral.common import OurModelPolicy
from lerobot_policy_bilateral.configuration_bilateral_act import BilateralACTConfig


class BilateralACTPolicy(OurModelPolicy, PreTrainedPolicy):
    """Recent S (optionally M) → a chunk of future (S, M); ``action`` is M̂[t+1] after our
    execution (temporal ensembling or chunk by chunk, ``config.execution``)."""

    config_class = BilateralACTConfig
    name = "bilateral_act"

    def __init__(self, config: BilateralACTConfig, dataset_stats=None, dataset_meta=None, **kwargs) -> None:
        PreTrainedPolicy.__init__(self, config)
        self.setup(config, act_model(asdict(config), config.policy_period_ms), dataset_stats, dataset_meta)

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        s, m = batch["observation.state"], batch["action"]  # (B, h+k, 9) each, one policy step apart
        loss = act_chunk_loss(self.model, s, m, batch.get("action_is_pad"), self.config.kl_weight)
        return loss, {"loss": float(loss.detach())}
