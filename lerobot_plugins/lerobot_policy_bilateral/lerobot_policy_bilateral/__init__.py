"""bilateral-il's models as LeRobot 0.4.4 policies (docs/lerobot.md): S2M, SM2SM, S2SM as
``--policy.type=bilateral``, our ACT as ``--policy.type=bilateral_act``.

``lerobot-train --policy.type=bilateral --policy.model=s2sm --policy.autoregression=5 ...``
trains the very model class of ``bilateral-il train`` (``bilateral_il.policies``) on a
LeRobot dataset: windows of ``sequence_steps`` policy steps (20 ms apart, as
``delta_indices``), the autoregressive loss of DESIGN.md §7 in normalised units. The
checkpoint LeRobot writes (``pretrained_model/``: ``config.json``, ``model.safetensors``)
runs through ``bilateral-il run`` and ``evaluate`` as it is
(:mod:`bilateral_il.policies.lerobot_bilateral`).
"""

from __future__ import annotations

from lerobot_policy_bilateral.configuration_bilateral import BilateralConfig
from lerobot_policy_bilateral.configuration_bilateral_act import BilateralACTConfig
from lerobot_policy_bilateral.modeling_bilateral import BilateralPolicy
from lerobot_policy_bilateral.modeling_bilateral_act import BilateralACTPolicy
from lerobot_policy_bilateral.processor_bilateral import make_bilateral_pre_post_processors
from lerobot_policy_bilateral.processor_bilateral_act import make_bilateral_act_pre_post_processors

__all__ = [
    "BilateralACTConfig",
    "BilateralACTPolicy",
    "BilateralConfig",
    "BilateralPolicy",
    "make_bilateral_act_pre_post_processors",
    "make_bilateral_pre_post_processors",
]
