"""bilateral-il: bilateral control-based imitation learning (Hayashi et al., S2SM + command feedback)."""

__version__ = "0.1.0"

# Before anything imports mujoco, which reads MUJOCO_GL once: headless rendering by default.
from bilateral_il.gl import set_default_backend as _set_default_backend  # noqa: E402

_set_default_backend()
