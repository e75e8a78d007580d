"""LeRobot 0.4.4's own ``ACTPolicy`` behind our runner's policy interface (issue 18, baseline).

lerobot is not a dependency of the package (its pins clash with ours); this module imports it
only when a LeRobot checkpoint is loaded, in an environment that has it (``make
lerobot-act``: ``.venv-lerobot-act``, docs/training.md "LeRobot ACT"). A checkpoint folder
holds LeRobot's own ``save_pretrained`` output in ``lerobot/`` (its ``config.json`` and
``model.safetensors``) and ``bilateral_il.json`` (the mean/std normalisation of the state
and of the action ``[S[t+1], M[t+1]]``, the demonstration references, the training record).

Every policy period the wrapper normalises the measured S_res, asks LeRobot's
``select_action`` (its own temporal ensembler or action queue) for the next action and
returns ``(Ŝ[t+1], M̂[t+1])``, so the conv and fb commands apply as to our models.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from bilateral_il.errors import UserError, require
from bilateral_il.signals import STATE_DIM

#: The policy kind the runner and the reports see.
KIND = "lerobot_act"
META_FILE = "bilateral_il.json"
LEROBOT_DIR = "lerobot"
FORMAT = "bilateral-il-lerobot-act"
#: LeRobot's ACT needs an image or this feature; S[t] is given as both it and observation.state.
ENV_STATE = "observation.environment_state"


def is_lerobot_checkpoint(path: str | os.PathLike[str]) -> bool:
    p = Path(path)
    return any((d / META_FILE).is_file() for d in (p, p / "checkpoint"))


def import_lerobot_act():
    """``(ACTConfig, ACTPolicy, PolicyFeature, FeatureType)`` of LeRobot, or UserError (one line)."""
    try:
        from lerobot.configs.types import FeatureType, PolicyFeature
        from lerobot.policies.act.configuration_act import ACTConfig
        from lerobot.policies.act.modeling_act import ACTPolicy
    except ImportError as exc:
        raise UserError(
            f"LeRobot's ACT is not importable here ({exc}); run it in .venv-lerobot-act "
            "(make lerobot-act; docs/training.md)"
        ) from None
    return ACTConfig, ACTPolicy, PolicyFeature, FeatureType


class LeRobotACTPolicy:
    """A trained LeRobot ``ACTPolicy`` as a runner policy (``kind`` ``"lerobot_act"``)."""

    kind = KIND

    def __init__(self, lerobot_policy: Any, meta: dict[str, Any]) -> None:
        import torch

        self.policy = lerobot_policy.eval().to("cpu")
        self.meta = meta
        norm = meta["normalization"]
        self._obs_mean = torch.tensor(norm["obs_mean"], dtype=torch.float32)
        self._obs_std = torch.tensor(norm["obs_std"], dtype=torch.float32)
        self._act_mean = np.asarray(norm["action_mean"], dtype=np.float64)
        self._act_std = np.asarray(norm["action_std"], dtype=np.float64)
        self.checkpoint_config = meta
        self._batch = 0

    @property
    def period_steps(self) -> int:
        return int(self.meta.get("policy_period_steps", 20))

    @property
    def references(self) -> dict[float, Any]:
        from bilateral_il.tasks.base import references_of

        return references_of(self.checkpoint_config)

    def set_execution(self, temporal_ensemble_coeff: float | None, n_action_steps: int = 1) -> None:
        """Switch LeRobot's run-time chunk combination (no retraining): its temporal ensembler
        with weight ``temporal_ensemble_coeff`` (``n_action_steps`` 1), or with None its action
        queue of ``n_action_steps`` (1 … chunk_size) actions per query. Takes effect at ``reset``."""
        from lerobot.policies.act.modeling_act import ACTTemporalEnsembler

        c = self.policy.config
        if temporal_ensemble_coeff is not None:
            require(n_action_steps == 1, "LeRobot's temporal ensembling runs with n_action_steps 1")
            self.policy.temporal_ensembler = ACTTemporalEnsembler(temporal_ensemble_coeff, c.chunk_size)
        require(1 <= n_action_steps <= c.chunk_size, f"n_action_steps must be in 1 … {c.chunk_size}")
        c.temporal_ensemble_coeff = temporal_ensemble_coeff
        c.n_action_steps = n_action_steps
        self._batch = 0

    def reset(self, batch_size: int) -> None:
        require(batch_size >= 1, f"batch_size must be >= 1, got {batch_size}")
        self.policy.reset()
        self._batch = batch_size

    def step(self, s_res: np.ndarray, m_prev: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        import torch

        s_res = np.asarray(s_res, dtype=np.float64)
        if self._batch == 0:
            self.reset(s_res.shape[0])
        if s_res.shape != (self._batch, STATE_DIM):
            raise ValueError(f"s_res must have shape {(self._batch, STATE_DIM)}, got {s_res.shape}")
        obs = (torch.from_numpy(s_res).to(torch.float32) - self._obs_mean) / self._obs_std
        with torch.inference_mode():
            a = self.policy.select_action({"observation.state": obs, ENV_STATE: obs})  # (B, 18), normalised
        y = a.to(torch.float64).numpy() * self._act_std + self._act_mean
        return y[:, :STATE_DIM].copy(), y[:, STATE_DIM:].copy()


def load_lerobot_act(path: str | os.PathLike[str]) -> LeRobotACTPolicy:
    """Load a checkpoint written by :func:`bilateral_il.training.lerobot_act.train_lerobot_act`."""
    p = Path(path)
    folder = p if (p / META_FILE).is_file() else p / "checkpoint"
    require((folder / META_FILE).is_file(), f"no LeRobot ACT checkpoint at {p} (no {META_FILE})")
    meta = json.loads((folder / META_FILE).read_text())
    require(meta.get("format") == FORMAT, f"{folder / META_FILE} is not a LeRobot ACT checkpoint of ours")
    _, ACTPolicy, _, _ = import_lerobot_act()  # noqa: N806
    return LeRobotACTPolicy(ACTPolicy.from_pretrained(str(folder / LEROBOT_DIR)), meta)
