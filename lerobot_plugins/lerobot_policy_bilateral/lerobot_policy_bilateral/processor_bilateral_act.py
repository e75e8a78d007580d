"""Pre- and post-processors of the ``bilateral_act`` policy: those of ``bilateral`` (no normaliser)."""

from __future__ import annotations

from lerobot_policy_bilateral.processor_bilateral import make_bilateral_pre_post_processors

make_bilateral_act_pre_post_processors = make_bilateral_pre_post_processors
