"""LightningModule around :class:`CSLSTM`: the two-phase training, metrics and figures.

Phase 1 (``pretrain_epochs``): mean squared distance of the means of the true manoeuvre's
prediction. Phase 2 (``train_epochs``): its bivariate-normal NLL plus the loss of the two
manoeuvre heads (``maneuver_loss``: cross-entropy, or the reference's BCE of the softmax; NLL
alone for the manoeuvre-free variant). Validation and test score the
full mixture: RMSE of the most probable class's mean and the mixture NLL, beside constant
velocity on the same samples (``unpred.predictor.accuracy``).

The hyperparameters are plain dicts (``model``, ``sampling``, ``training``: the config sections
of :class:`CSLSTMArchitecture`, :class:`SamplingConfig`, :class:`TrainingConfig`) and a
fingerprint string, so a checkpoint loads with ``weights_only=True`` and needs no other
argument.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import lightning.pytorch as pl
import matplotlib
import torch
from torch.nn import functional as nnf

from unpred.predictor.accuracy import (
    HorizonMetrics,
    bivariate_nll,
    constant_velocity,
    masked_mean,
    masked_mse,
    mixture_nll,
    most_probable,
    softmax_bce,
)
from unpred.predictor.cslstm import CSLSTM, CSLSTMConfig
from unpred.predictor.samples import PredictorBatch, SamplingConfig, SharedBatch
from unpred.utils.errors import ConfigError
from unpred.utils.options import build

matplotlib.use("Agg")
from matplotlib import pyplot as plt  # noqa: E402  (the backend must be set first)

log = logging.getLogger(__name__)

FIGURE_SAMPLES = 6


MANEUVER_LOSSES = ("cross_entropy", "reference_bce")


@dataclass(frozen=True)
class TrainingConfig:
    """The two-phase training (``predictor.training``).

    - ``maneuver_loss``: the loss of the two manoeuvre heads in phase 2, ``cross_entropy``
      (default: ``-log p`` of the true class) or ``reference_bce`` (the reference code's
      ``BCELoss`` of the softmax against the one-hot label, averaged over the classes too,
      :func:`~unpred.predictor.accuracy.softmax_bce`; about a half to a third of the weight).
    - ``checkpoint_monitor_from_epoch``: the first epoch the best checkpoint may come from
      (``callbacks.model_checkpoint``, by ``val/nll``). ``None`` (default): the first NLL
      epoch, ``pretrain_epochs``, since the sigmas of an MSE epoch are untrained and its NLL
      says nothing; ``0``: every epoch (the former behaviour). No eligible epoch (e.g.
      ``train_epochs: 0``): the stage uses the last checkpoint.
    - ``validate_all_epochs``: validate every epoch (TensorBoard's validation curves from
      epoch 0). By default (``False``) the epochs before ``first_checkpoint_epoch`` are not
      validated, since they cannot be chosen; the trained weights are the same either way, so
      this key is not part of the predictor's fingerprint.
    """

    pretrain_epochs: int = 5  # MSE on the means
    train_epochs: int = 3  # NLL + manoeuvre loss
    lr: float = 1.0e-3  # Adam
    grad_clip: float = 10.0  # gradient-norm clip
    seed: int = 0  # Lightning's seed_everything before training; also draws the samples
    maneuver_loss: str = "cross_entropy"  # or "reference_bce" (the reference code's)
    checkpoint_monitor_from_epoch: int | None = None  # None: the first NLL epoch; 0: any
    validate_all_epochs: bool = False  # False: validate from first_checkpoint_epoch on

    def __post_init__(self) -> None:
        if self.pretrain_epochs < 0 or self.train_epochs < 0 or self.epochs < 1:
            raise ConfigError(
                "predictor.training: epochs must be >= 0 and at least one in all, got "
                f"pretrain_epochs={self.pretrain_epochs}, train_epochs={self.train_epochs}"
            )
        if not self.lr > 0:
            raise ConfigError(f"predictor.training.lr must be > 0, got {self.lr}")
        if self.maneuver_loss not in MANEUVER_LOSSES:
            raise ConfigError(
                f"predictor.training.maneuver_loss={self.maneuver_loss!r}; "
                f"expected one of {MANEUVER_LOSSES}"
            )
        start = self.checkpoint_monitor_from_epoch
        if start is not None and start < 0:
            raise ConfigError(
                f"predictor.training.checkpoint_monitor_from_epoch={start}: must be >= 0 or null"
            )

    @property
    def epochs(self) -> int:
        return self.pretrain_epochs + self.train_epochs

    @property
    def first_checkpoint_epoch(self) -> int:
        """The first epoch the best checkpoint may come from."""
        start = self.checkpoint_monitor_from_epoch
        return self.pretrain_epochs if start is None else start


class LitPredictor(pl.LightningModule):
    """CS-LSTM training and evaluation; ``self.model`` is the plain network."""

    def __init__(
        self,
        model: dict[str, Any] | None = None,
        sampling: dict[str, Any] | None = None,
        training: dict[str, Any] | None = None,
        fingerprint: str = "",
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        self.sampling = build(SamplingConfig, sampling, "predictor.sampling")
        sizes = {
            "grid_lanes": self.sampling.grid_lanes,
            "grid_cells": self.sampling.grid_cells,
            "future_len": self.sampling.future_len,
        }
        self.model_config = build(CSLSTMConfig, {**sizes, **(model or {})}, "predictor.model")
        if (self.model_config.grid_cells, self.model_config.future_len) != (
            self.sampling.grid_cells,
            self.sampling.future_len,
        ):
            raise ValueError("model grid/future sizes must match the sampling")
        self.training_config = build(TrainingConfig, training, "predictor.training")
        self.model = CSLSTM(self.model_config)
        f, rate = self.sampling.future_len, self.sampling.rate_hz
        self.val_metrics = HorizonMetrics(f, rate)
        self.test_metrics = HorizonMetrics(f, rate)
        self._figure_batch: PredictorBatch | None = None

    # --- helpers ---------------------------------------------------------------------------
    @property
    def pretraining(self) -> bool:
        return self.current_epoch < self.training_config.pretrain_epochs

    def transfer_batch_to_device(
        self, batch: PredictorBatch | SharedBatch, device: torch.device, dataloader_idx: int
    ) -> PredictorBatch | SharedBatch:
        return batch.to(device)

    def _one_hot(
        self, batch: PredictorBatch | SharedBatch
    ) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        c = self.model_config
        if not c.use_maneuvers:
            return None, None
        lat = nnf.one_hot(batch.lat, c.num_lat).to(batch.hist)
        lon = nnf.one_hot(batch.lon, c.num_lon).to(batch.hist)
        return lat, lon

    def training_loss(
        self, batch: PredictorBatch | SharedBatch
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The loss of the current phase and its parts; a :class:`SharedBatch` (frame-grouped
        batches) encodes each distinct history once, with the same loss and gradients."""
        lat, lon = self._one_hot(batch)
        if isinstance(batch, SharedBatch):
            pred, lat_logits, lon_logits = self.model.forward_shared(
                batch.hist,
                batch.target_slot,
                batch.nbr_slot,
                batch.nbr_query,
                batch.nbr_cell,
                lat,
                lon,
            )
        else:
            pred, lat_logits, lon_logits = self.model(
                batch.hist, batch.nbrs, batch.nbr_index, lat, lon
            )
        mask = batch.fut_mask
        if self.pretraining:
            mse = masked_mse(pred[..., :2], batch.fut, mask)
            return mse, {"mse": mse}
        nll = masked_mean(bivariate_nll(pred, batch.fut), mask)
        parts = {"nll": nll}
        loss = nll
        if self.model_config.use_maneuvers:
            if self.training_config.maneuver_loss == "reference_bce":
                ce = softmax_bce(lat_logits, batch.lat) + softmax_bce(lon_logits, batch.lon)
            else:
                ce = nnf.cross_entropy(lat_logits, batch.lat) + nnf.cross_entropy(
                    lon_logits, batch.lon
                )
            parts["maneuver_loss"] = ce
            loss = loss + ce
        return loss, parts

    # --- Lightning hooks ------------------------------------------------------------------
    def training_step(self, batch: PredictorBatch | SharedBatch, batch_idx: int) -> torch.Tensor:
        loss, parts = self.training_loss(batch)
        n = len(batch)
        self.log("train/loss", loss, prog_bar=True, batch_size=n)
        for name, value in parts.items():
            self.log(f"train/{name}", value, batch_size=n)
        return loss

    def _score(self, batch: PredictorBatch, metrics: HorizonMetrics) -> None:
        pred, log_prob = self.model.predict(batch.hist, batch.nbrs, batch.nbr_index)
        mean = most_probable(pred, log_prob)[..., :2]
        cv = constant_velocity(batch.hist, self.sampling.future_len)
        nll = mixture_nll(pred, log_prob, batch.fut)
        metrics.update(mean, cv, nll, batch.fut, batch.fut_mask)

    def validation_step(self, batch: PredictorBatch, batch_idx: int) -> None:
        if batch_idx == 0:
            self._figure_batch = batch
        self._score(batch, self.val_metrics)

    def on_validation_epoch_end(self) -> None:
        self._log_metrics("val", self.val_metrics)
        if self._figure_batch is not None and not self.trainer.sanity_checking:
            self._log_figure(self._figure_batch)
        self._figure_batch = None

    def test_step(self, batch: PredictorBatch, batch_idx: int) -> None:
        self._score(batch, self.test_metrics)

    def on_test_epoch_end(self) -> None:
        self._log_metrics("test", self.test_metrics)

    def _log_metrics(self, stage: str, metrics: HorizonMetrics) -> None:
        values = metrics.compute()
        metrics.reset()
        values.pop("points")
        self.log_dict({f"{stage}/{k}": v.float() for k, v in values.items()}, sync_dist=False)

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.Adam(self.parameters(), lr=self.training_config.lr)

    # --- figure ---------------------------------------------------------------------------
    def _log_figure(self, batch: PredictorBatch) -> None:
        """Predicted (most probable class) vs true futures of the first validation samples."""
        experiment = getattr(self.logger, "experiment", None)
        if experiment is None or not hasattr(experiment, "add_figure"):
            return
        n = min(FIGURE_SAMPLES, len(batch))
        with torch.no_grad():
            pred, log_prob = self.model.predict(batch.hist, batch.nbrs, batch.nbr_index)
        mean = most_probable(pred, log_prob)[:n, :, :2].cpu()
        hist, fut, mask = batch.hist[:n].cpu(), batch.fut[:n].cpu(), batch.fut_mask[:n].cpu()
        fig, axes = plt.subplots(1, n, figsize=(2.2 * n, 4.0), squeeze=False)
        for i, ax in enumerate(axes[0]):
            m = mask[i]
            ax.plot(hist[i, :, 0], hist[i, :, 1], color="0.5", label="history")
            ax.plot(fut[i, m, 0], fut[i, m, 1], color="tab:blue", label="true")
            ax.plot(mean[i, m, 0], mean[i, m, 1], color="tab:red", ls="--", label="predicted")
            ax.set_xlabel("x (m)")
            ax.set_xlim(-4.0, 4.0)
        axes[0, 0].set_ylabel("y (m)")
        axes[0, 0].legend(fontsize="small")
        fig.tight_layout()
        experiment.add_figure("val/futures", fig, global_step=self.global_step)
        plt.close(fig)
