"""bilateral-il: bilateral control-based imitation learning (Hayashi et al., S2SM + command feedback)."""

__version__ = "0.1.0"
