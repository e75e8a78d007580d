"""What the ``bilateral`` and ``bilateral_act`` policies share: their setup from the dataset and
their run time, which is bilateral-il's own runtime policy (so ``select_action`` gives what
``bilateral-il run`` would command, step for step)."""

from __future__ import annotations

import json

import numpy as np
import torch
from torch import Tensor

from bilateral_il.policies.lerobot_bilateral import norm_from_lerobot_stats, runtime_config


def references_json(dataset: str) -> str:
    """The demonstration references (strict rule) of one of our datasets with ground truth, as JSON."""
    from bilateral_il.datasets import load_dataset
    from bilateral_il.errors import require
    from bilateral_il.training.provenance import demonstration_references

    refs = demonstration_references(load_dataset(dataset).episodes)
    require(refs is not None, f"{dataset}: no episode has ground truth (truth.*) and a paper height")
    return json.dumps(refs)


class OurModelPolicy:
    """Mixin before ``PreTrainedPolicy``: ``self.model`` is one of our models (normalisation inside)."""

    def setup(self, config, model, dataset_stats=None, dataset_meta=None) -> None:
        """Check the dataset's fps, draw the initial weights from the training's seed and take the
        dataset's statistics (a fresh policy; from_pretrained: its weights and buffers), keep the
        references; ``config`` has ``dataset_fps`` and ``references_from``."""
        config.validate_features()
        if dataset_meta is not None and int(dataset_meta.fps) != config.dataset_fps:
            fps = dataset_meta.fps
            raise ValueError(f"the dataset is at {fps} fps but --policy.dataset_fps is {config.dataset_fps}; "
                             f"pass --policy.dataset_fps={fps}")  # fmt: skip
        self.model = model
        if dataset_stats is not None:  # a fresh policy to train (from_pretrained then loads its weights)
            # The initial weights as ``bilateral-il train --seed S`` draws them: our init_weights from a
            # generator seeded with lerobot-train's --seed (set_seed: torch.manual_seed), not the
            # model's fixed seed-0 draw nor torch's default init (docs/lerobot.md).
            self.model.init_weights(torch.Generator().manual_seed(torch.initial_seed()))
            self.model.set_normalization(norm_from_lerobot_stats(dataset_stats))
        if config.references_from and not config.references_json:
            config.references_json = references_json(config.references_from)
        self.reset()

    def get_optim_params(self) -> dict:
        return self.parameters()

    def reset(self) -> None:
        self._runtime = None
        self._m_prev = None

    def _runtime_policy(self):
        from dataclasses import asdict

        from bilateral_il.policies.policy import runtime_policy

        cfg = {"type": self.config.type, **asdict(self.config)}
        return runtime_policy(self.model, runtime_config(self.model, cfg))

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """One policy step from S_res ``(B, 9)``: M̂[t+1] ``(B, 9)``, by bilateral-il's runtime
        policy (on the CPU): the LSTM state, SM2SM's own previous M̂, ACT's history and
        temporal ensembling are kept between calls until :meth:`reset`."""
        s = batch["observation.state"].detach().to("cpu", torch.float64).numpy()
        if self._runtime is None:
            self._runtime = self._runtime_policy()
            self._runtime.reset(s.shape[0])
        _, m_hat = self._runtime.step(s, self._m_prev)
        self._m_prev = m_hat
        return torch.as_tensor(
            np.asarray(m_hat), dtype=torch.float32, device=batch["observation.state"].device
        )

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        return self.select_action(batch)[:, None]
