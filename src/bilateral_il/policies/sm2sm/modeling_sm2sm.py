"""The SM2SM model: slave and master in, both next states out (paper Sec. III-B-2)."""

from __future__ import annotations

from bilateral_il.policies.base import POLICIES, BilateralModel
from bilateral_il.policies.sm2sm.configuration_sm2sm import SM2SMConfig


@POLICIES.register("sm2sm")
class SM2SMModel(BilateralModel):
    """(S[t], M[t]) → (S[t+1], M[t+1]); during execution M[t] is its own previous M̂."""

    kind = "sm2sm"
    config_class = SM2SMConfig
    input_parts = ("s", "m")
    output_parts = ("s", "m")
