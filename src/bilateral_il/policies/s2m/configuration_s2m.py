"""Configuration of the S2M model: S[t] → M[t+1] (paper Sec. III-B-1)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from bilateral_il.policies.base import PolicyConfig


@dataclass
class S2MConfig(PolicyConfig):
    """S2M predicts only the master, so it cannot feed back its output: N must be 1."""

    kind: ClassVar[str] = "s2m"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.autoregression != 1:
            raise ValueError(
                f"S2MConfig.autoregression must be 1 (S2M has no autoregression), got {self.autoregression!r}"
            )
