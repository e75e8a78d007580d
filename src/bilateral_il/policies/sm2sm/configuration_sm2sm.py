"""Configuration of the SM2SM model: (S[t], M[t]) → (S[t+1], M[t+1]) (paper Sec. III-B-2)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from bilateral_il.policies.base import PolicyConfig


@dataclass
class SM2SMConfig(PolicyConfig):
    """SM2SM feeds back both Ŝ and M̂ inside each window of N steps."""

    kind: ClassVar[str] = "sm2sm"
