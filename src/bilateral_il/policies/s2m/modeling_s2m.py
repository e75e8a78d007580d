"""The S2M model: the slave state in, the next master state out (paper Sec. III-B-1)."""

from __future__ import annotations

from bilateral_il.policies.base import POLICIES, BilateralModel
from bilateral_il.policies.s2m.configuration_s2m import S2MConfig


@POLICIES.register("s2m")
class S2MModel(BilateralModel):
    """S[t] → M[t+1]; execution uses M̂ as the slave's command (conv only, DESIGN.md §8)."""

    kind = "s2m"
    config_class = S2MConfig
    input_parts = ("s",)
    output_parts = ("m",)
