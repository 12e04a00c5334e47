"""The ModelCheckpoint of the predictor stage: the best epoch chosen among the NLL epochs only.

The stage monitors ``val/nll``, the mixture NLL, which is logged every epoch. In the MSE
epochs only the means are trained and the sigmas keep their initial values, so an MSE epoch's
NLL says nothing about the network's uncertainty, and a "best" checkpoint taken from one would
hand the unpredictability measure meaningless sigmas. :class:`PhaseModelCheckpoint` is
Lightning's ModelCheckpoint that does not consider epochs before ``monitor_from_epoch`` for the
best checkpoint (``last.ckpt`` is written every epoch as before); the stage sets it from
``predictor.training.checkpoint_monitor_from_epoch``.
"""

from __future__ import annotations

from typing import Any

import lightning.pytorch as pl
import torch
from lightning.pytorch.callbacks import ModelCheckpoint


class PhaseModelCheckpoint(ModelCheckpoint):
    """ModelCheckpoint whose best checkpoint comes from epoch ``monitor_from_epoch`` or later."""

    def __init__(self, *args: Any, monitor_from_epoch: int = 0, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.monitor_from_epoch = monitor_from_epoch

    def check_monitor_top_k(self, trainer: pl.Trainer, current: torch.Tensor | None = None) -> bool:
        # Every process sees the same epoch, so the decision stays unanimous under DDP.
        if trainer.current_epoch < self.monitor_from_epoch:
            return False
        return super().check_monitor_top_k(trainer, current)
