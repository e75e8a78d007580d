"""The S2SM model: the slave state in, both next states out (paper Sec. III-B-3)."""

from __future__ import annotations

from bilateral_il.policies.base import POLICIES, BilateralModel
from bilateral_il.policies.s2sm.configuration_s2sm import S2SMConfig


@POLICIES.register("s2sm")
class S2SMModel(BilateralModel):
    """S[t] → (S[t+1], M[t+1]); only measured slave states enter during execution."""

    kind = "s2sm"
    config_class = S2SMConfig
    input_parts = ("s",)
    output_parts = ("s", "m")
