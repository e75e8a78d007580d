"""``BilateralConfig``: the policy type ``bilateral`` (LeRobot's naming: ``configuration_<type>``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import NormalizationMode
from lerobot.optim.optimizers import AdamConfig

from bilateral_il.policies.lerobot_bilateral import KINDS, check_lerobot_fields


@PreTrainedConfig.register_subclass("bilateral")
@dataclass
class BilateralConfig(PreTrainedConfig):
    """One of bilateral-il's LSTM models; the fields of ``bilateral-il train`` it shares."""

    model: str = "s2sm"
    """s2m, sm2sm or s2sm (paper Sec. III-B)."""
    autoregression: int = 1
    """Autoregression number N (1 = teacher forcing; s2m needs 1)."""
    hidden_size: int = 32
    """LSTM width."""
    num_layers: int = 1
    """LSTM layers."""
    lower: str = "linear"
    """Layer under the LSTM: linear (the paper's head) or feedback (docs/training.md)."""
    sequence_steps: int = 50
    """Policy steps per training window (a window of 1 s at 20 ms); a multiple of N."""
    policy_period_ms: int = 20
    """The policy period of the checkpoint (20 ms, the paper's)."""
    dataset_fps: int = 1000
    """fps of the dataset it trains on: 1000 for bilateral-il's, the --dataset.fps of a
    lerobot-record recording (e.g. 50); checked against the dataset."""
    optimizer_lr: float = 1e-3
    """Adam learning rate (bilateral-il train's default)."""
    references_from: str | None = None
    """A bilateral-il dataset with ground truth (collect's) whose demonstration references the
    checkpoint keeps, so that ``bilateral-il evaluate`` can judge strict success."""
    references_json: str | None = None
    """Filled at training from ``references_from`` (JSON); read by bilateral-il."""
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {"STATE": NormalizationMode.IDENTITY, "ACTION": NormalizationMode.IDENTITY}
    )
    """IDENTITY: the model normalises inside (buffers from the dataset's stats, as our checkpoints)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_lerobot_fields(self.model, self.autoregression, self.sequence_steps, self.policy_period_ms,
                             self.dataset_fps)  # fmt: skip
        if self.lower not in ("linear", "feedback"):
            raise ValueError(f"lower must be 'linear' or 'feedback', got {self.lower!r}")
        if self.model not in KINDS:
            raise ValueError(f"model must be one of {KINDS}, got {self.model!r}")

    @property
    def step_frames(self) -> int:
        """Dataset frames per policy step."""
        return self.policy_period_ms * self.dataset_fps // 1000

    @property
    def observation_delta_indices(self) -> list[int]:
        return [i * self.step_frames for i in range(self.sequence_steps + 1)]

    @property
    def action_delta_indices(self) -> list[int]:
        return self.observation_delta_indices

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamConfig:
        return AdamConfig(lr=self.optimizer_lr)

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        for key, ft in (("observation.state", self.input_features), ("action", self.output_features)):
            got = (ft or {}).get(key)
            if got is None or tuple(got.shape) != (9,):
                raise ValueError(f"the bilateral policy needs a 9-channel '{key}' (S or M), got {got}")
