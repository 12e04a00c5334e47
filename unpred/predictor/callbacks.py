"""The ModelCheckpoint of the predictor stage: the best epoch chosen among the NLL epochs only.

The stage monitors ``val/nll``, the mixture NLL, which is logged every validated epoch. In the MSE
epochs only the means are trained and the sigmas keep their initial values, so an MSE epoch's
NLL says nothing about the network's uncertainty, and a "best" checkpoint taken from one would
hand the unpredictability measure meaningless sigmas. :class:`PhaseModelCheckpoint` is
Lightning's ModelCheckpoint that does not consider epochs before ``monitor_from_epoch`` for the
best checkpoint (``last.ckpt`` is written as Lightning writes it, with every saved
checkpoint); the stage sets it from ``predictor.training.checkpoint_monitor_from_epoch``.
:class:`ValidationFromEpoch` skips the validation of those epochs, which chooses nothing.
"""

from __future__ import annotations

from typing import Any

import lightning.pytorch as pl
import torch
from lightning.pytorch.callbacks import Callback, ModelCheckpoint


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

    def _save_topk_checkpoint(
        self, trainer: pl.Trainer, monitor_candidates: dict[str, Any]
    ) -> None:
        # With a monitor, nothing before monitor_from_epoch competes for the best and those
        # epochs are not validated by default (ValidationFromEpoch): the monitored key is
        # missing there by design, which Lightning would warn about; the parent saves nothing
        # there either (check_monitor_top_k is False). Without a monitor the parent saves.
        if self.monitor is not None and trainer.current_epoch < self.monitor_from_epoch:
            return
        super()._save_topk_checkpoint(trainer, monitor_candidates)


class ValidationFromEpoch(Callback):
    """Skips the validation loop before epoch ``first_epoch``.

    The MSE epochs' validation chooses nothing (:class:`PhaseModelCheckpoint` does not take
    the best from them) and costs about a third of a default fit on one CPU thread, so by
    default the stage validates from the first epoch that may be the best checkpoint
    (``predictor.training.validate_all_epochs=true`` validates every epoch). The loop is
    switched off by the Trainer's ``limit_val_batches`` for those epochs and restored after;
    validation takes no gradients and draws no random numbers, so the trained weights are the
    same either way.
    """

    def __init__(self, first_epoch: int) -> None:
        self.first_epoch = first_epoch
        self._limit: int | float | None = None

    def on_train_epoch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if self._limit is None:
            self._limit = trainer.limit_val_batches
        skip = trainer.current_epoch < self.first_epoch
        trainer.limit_val_batches = 0 if skip else self._limit

    def on_train_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        # A fit that ends before first_epoch leaves the Trainer able to validate again.
        if self._limit is not None:
            trainer.limit_val_batches = self._limit
