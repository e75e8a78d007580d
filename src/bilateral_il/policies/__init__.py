"""Policies: LSTM backbone + S2M / SM2SM / S2SM models (paper Sec. III-B, DESIGN.md §7).

Importing this package registers the three models and ACT (``act``, an action-chunking
transformer, :mod:`bilateral_il.policies.act`) in :data:`POLICIES`.
"""

from bilateral_il.policies.act.configuration_act import ACTConfig
from bilateral_il.policies.act.modeling_act import ACTModel
from bilateral_il.policies.act.policy_act import ACTPolicy
from bilateral_il.policies.base import (
    POLICIES,
    BilateralModel,
    LSTMBackbone,
    PolicyConfig,
    make_config,
    make_model,
)
from bilateral_il.policies.policy import Policy, load_policy
from bilateral_il.policies.s2m.configuration_s2m import S2MConfig
from bilateral_il.policies.s2m.modeling_s2m import S2MModel
from bilateral_il.policies.s2sm.configuration_s2sm import S2SMConfig
from bilateral_il.policies.s2sm.modeling_s2sm import S2SMModel
from bilateral_il.policies.sm2sm.configuration_sm2sm import SM2SMConfig
from bilateral_il.policies.sm2sm.modeling_sm2sm import SM2SMModel

__all__ = [
    "ACTConfig",
    "ACTModel",
    "ACTPolicy",
    "POLICIES",
    "BilateralModel",
    "LSTMBackbone",
    "Policy",
    "PolicyConfig",
    "S2MConfig",
    "S2MModel",
    "S2SMConfig",
    "S2SMModel",
    "SM2SMConfig",
    "SM2SMModel",
    "load_policy",
    "make_config",
    "make_model",
]
