"""Configuration of the S2SM model: S[t] → (S[t+1], M[t+1]) (paper Sec. III-B-3)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from bilateral_il.policies.base import PolicyConfig


@dataclass
class S2SMConfig(PolicyConfig):
    """S2SM feeds back Ŝ inside each window of N steps (the paper's proposed model)."""

    kind: ClassVar[str] = "s2sm"
