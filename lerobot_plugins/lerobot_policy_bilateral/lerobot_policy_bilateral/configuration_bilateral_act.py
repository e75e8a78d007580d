"""``BilateralACTConfig``: our ACT as the policy type ``bilateral_act``."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import NormalizationMode
from lerobot.optim.optimizers import AdamWConfig

from bilateral_il.policies.act.configuration_act import EXECUTIONS, ACTModelFields
from bilateral_il.policies.lerobot_bilateral import check_rate


@PreTrainedConfig.register_subclass("bilateral_act")
@dataclass
class BilateralACTConfig(PreTrainedConfig, ACTModelFields):
    """bilateral-il's ACT: its model fields (``ACTModelFields``: chunk_size, history, use_master,
    widths, layers, dropout, the CVAE, execution) with their defaults, and the training's."""

    kl_weight: float = 10.0
    """Weight of the KL term with the CVAE (ACT's 10)."""
    policy_period_ms: int = 20
    """The policy period of the checkpoint (20 or 10 ms)."""
    dataset_fps: int = 1000
    """fps of the dataset it trains on (1000 ours; a lerobot-record recording's, e.g. 50)."""
    optimizer_lr: float = 1e-3
    """AdamW learning rate (bilateral-il train --model act's)."""
    optimizer_weight_decay: float = 1e-4
    """AdamW weight decay (ours)."""
    references_from: str | None = None
    """A bilateral-il dataset with ground truth whose demonstration references the checkpoint keeps."""
    references_json: str | None = None
    """Filled at training from ``references_from`` (JSON); read by bilateral-il."""
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {"STATE": NormalizationMode.IDENTITY, "ACTION": NormalizationMode.IDENTITY}
    )
    """IDENTITY: the model normalises inside (buffers from the dataset's stats, as our checkpoints)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_rate(self.policy_period_ms, self.dataset_fps)
        if self.execution not in EXECUTIONS:
            raise ValueError(f"execution must be one of {EXECUTIONS}, got {self.execution!r}")
        if self.relative_yaw:
            raise ValueError("relative_yaw is bilateral-il train's only (the plugin trains absolute yaw)")
        for name in ("chunk_size", "history"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ValueError(f"{name} must be an integer >= 1, got {getattr(self, name)!r}")

    @property
    def step_frames(self) -> int:
        """Dataset frames per policy step."""
        return check_rate(self.policy_period_ms, self.dataset_fps)

    @property
    def observation_delta_indices(self) -> list[int]:
        """The history (the current state last) and the chunk after it, one policy step apart."""
        return [i * self.step_frames for i in range(1 - self.history, self.chunk_size + 1)]

    @property
    def action_delta_indices(self) -> list[int]:
        return self.observation_delta_indices

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=self.optimizer_lr, weight_decay=self.optimizer_weight_decay, grad_clip_norm=1.0)

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        for key, ft in (("observation.state", self.input_features), ("action", self.output_features)):
            got = (ft or {}).get(key)
            if got is None or tuple(got.shape) != (9,):
                raise ValueError(f"the bilateral_act policy needs a 9-channel '{key}' (S or M), got {got}")
