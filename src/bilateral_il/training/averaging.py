"""An exponential moving average of a model's weights, updated after every optimiser step.

Behaviour cloning's closed-loop result swings between nearby iterates of SGD while the
open-loop loss barely moves ("butterfly effects of SGD noise", arXiv 2310.11428); averaging
the iterates is what damps those swings there (Diffusion Policy trains with one too). The
average is updated by an optimiser step hook, so a trainer's own step loop is unchanged:

``w̄ ← d_t · w̄ + (1 − d_t) · w``,  ``d_t = min(decay, (1 + t) / (10 + t))``

with ``t`` the number of updates so far (the usual warm-up, so the first steps are not
dominated by the initial weights). Integer buffers are copied; constant float buffers
(the normalisation statistics) stay exactly equal. Validation, the checkpoint and the
snapshots of the epoch loop (:mod:`bilateral_il.training.loop`) use the averaged weights.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch


class WeightAverage:
    """EMA of every tensor of ``model.state_dict()`` (see the module docstring)."""

    def __init__(self, model: torch.nn.Module, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"EMA decay must lie in (0, 1), got {decay!r}")
        self.decay = float(decay)
        self.updates = 0
        self.shadow = {k: v.detach().clone() for k, v in model.state_dict().items()}

    def factor(self) -> float:
        """The decay of the next update (warm-up included)."""
        t = self.updates
        return min(self.decay, (1.0 + t) / (10.0 + t))

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        d = self.factor()
        for k, v in model.state_dict().items():
            w = self.shadow[k]
            if w.is_floating_point():
                w.lerp_(v.detach(), 1.0 - d)
            else:
                w.copy_(v)
        self.updates += 1

    def attach(self, model: torch.nn.Module, optimizer: torch.optim.Optimizer):
        """Update after every ``optimizer.step()``; returns the hook's handle (``.remove()``)."""
        return optimizer.register_step_post_hook(lambda *_: self.update(model))

    @contextlib.contextmanager
    def applied(self, model: torch.nn.Module) -> Iterator[None]:
        """The averaged weights in ``model`` inside the block, the trained ones restored after."""
        raw = {k: v.detach().clone() for k, v in model.state_dict().items()}
        model.load_state_dict(self.shadow)
        try:
            yield
        finally:
            model.load_state_dict(raw)


@contextlib.contextmanager
def maybe_applied(average: WeightAverage | None, model: torch.nn.Module) -> Iterator[None]:
    """:meth:`WeightAverage.applied`, or nothing without an average."""
    if average is None:
        yield
    else:
        with average.applied(model):
            yield
