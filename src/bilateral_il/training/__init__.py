"""Training: 20 ms sequences and the autoregressive trainer.

Normalisation and checkpoint I/O live with the models in :mod:`bilateral_il.policies`
(re-exported here).

See paper Sec. III-B and DESIGN.md §6, §7; ``docs/training.md`` documents the defaults.
"""

from bilateral_il.policies.checkpoint import FORMAT_VERSION, load_checkpoint, save_checkpoint
from bilateral_il.policies.normalization import NormStats
from bilateral_il.training.normalization import compute_norm_stats
from bilateral_il.training.sequences import Sequence20ms, make_sequences, split_episodes
from bilateral_il.training.trainer import TrainConfig, TrainResult, fit, train

__all__ = [
    "FORMAT_VERSION",
    "NormStats",
    "Sequence20ms",
    "TrainConfig",
    "TrainResult",
    "compute_norm_stats",
    "fit",
    "load_checkpoint",
    "make_sequences",
    "save_checkpoint",
    "split_episodes",
    "train",
]
