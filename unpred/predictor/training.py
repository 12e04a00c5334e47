"""The predictor stage: train CS-LSTM on a tracks table (or reuse a checkpoint) and evaluate it.

``train_or_load_predictor(cfg, tracks, run_dir)`` returns the checkpoint the later stages use:
- ``predictor.checkpoint=PATH``: that file, after checking its grid and sampling against the
  config; nothing is trained or evaluated;
- else, when ``run_dir/predictor/predictor.json`` records a finished run with the same
  fingerprint (:func:`predictor_fingerprint`: the predictor's config, the vehicle split, the
  trainer and the content of the tracks), its best checkpoint;
- else it trains: ``seed_everything(seed)``, ``pretrain_epochs`` of MSE then ``train_epochs``
  of NLL + manoeuvre loss, with the Lightning Trainer (``trainer``), ModelCheckpoint
  (``callbacks.model_checkpoint``: the best NLL epoch by ``val/nll`` and the last epoch) and
  TensorBoardLogger (``logger.tensorboard``) instantiated from the config, under
  ``run_dir/predictor``; ``predictor.resume`` (``last`` or a path) continues an interrupted
  run. Then the best checkpoint is scored on the test split beside constant velocity, to
  TensorBoard and ``run_dir/predictor/evaluation.json``.

Layout of ``run_dir/predictor``: ``checkpoints/best.ckpt``, ``checkpoints/last.ckpt``,
``tensorboard/``, ``evaluation.json``, ``predictor.json``.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import pandas as pd
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from unpred.predictor.accuracy import write_metrics
from unpred.predictor.callbacks import PhaseModelCheckpoint, ValidationFromEpoch
from unpred.predictor.checkpoint import load_compatible
from unpred.predictor.cslstm import CSLSTMArchitecture
from unpred.predictor.datamodule import DataConfig, PredictorDataModule, VehicleSplit
from unpred.predictor.lit import LitPredictor, TrainingConfig
from unpred.predictor.samples import SamplingConfig
from unpred.utils.artefacts import atomic_write_text, fingerprint
from unpred.utils.errors import ConfigError
from unpred.utils.options import build

log = logging.getLogger(__name__)

STAGE_DIR = "predictor"
MARKER = "predictor.json"
EVALUATION = "evaluation.json"
CHECKPOINTS = "checkpoints"
BEST, LAST = "best", "last"
"""The checkpoint names: ``checkpoints/best.ckpt`` and ``checkpoints/last.ckpt``."""


@dataclass(frozen=True)
class TrainerConfig:
    """Lightning's Trainer (``trainer``; conf/trainer/ picks CPU, one GPU or DDP).

    ``max_epochs`` and ``gradient_clip_val`` come from ``predictor.training``; the callbacks
    and the logger from their own groups. Another Trainer argument is a new field here (the
    schema refuses keys it does not know, ``+trainer.<name>=...`` included).
    """

    _target_: str = "lightning.pytorch.Trainer"
    accelerator: str = "cpu"
    devices: Any = 1  # a count, a list of indices, -1 (all) or "auto"
    strategy: str = "auto"
    precision: str = "32-true"
    deterministic: Any = True  # True, False or "warn" (cuDNN's LSTM has no deterministic kernels)
    log_every_n_steps: int = 20
    num_sanity_val_steps: int = 0  # the first validation runs after the first epoch anyway
    enable_progress_bar: bool = True
    enable_model_summary: bool = False


DISPLAY_KEYS = ("enable_progress_bar", "enable_model_summary", "log_every_n_steps")
"""Trainer settings that change what is shown or logged, not the trained weights: they stay
out of the predictor's fingerprint."""


@dataclass
class ModelCheckpointConfig:
    """Lightning's ModelCheckpoint (``callbacks.model_checkpoint``): ``best.ckpt`` by the
    validation NLL and ``last.ckpt``, both in ``run_dir/predictor/checkpoints`` (the stage sets
    ``dirpath``). No version counter: a retrained predictor overwrites the files rather than
    writing ``best-v1.ckpt`` beside a stale ``best.ckpt``. The class is
    :class:`~unpred.predictor.callbacks.PhaseModelCheckpoint`, which takes the best only from
    ``predictor.training.checkpoint_monitor_from_epoch`` on (the NLL epochs by default); with
    ``_target_: lightning.pytorch.callbacks.ModelCheckpoint`` every epoch competes."""

    _target_: str = "unpred.predictor.callbacks.PhaseModelCheckpoint"
    filename: str = BEST
    monitor: str | None = "val/nll"  # null: best.ckpt is the latest epoch (the reference's)
    mode: str = "min"
    save_top_k: int = 1
    save_last: bool = True
    auto_insert_metric_name: bool = False
    enable_version_counter: bool = False


@dataclass
class CallbacksConfig:
    """The Trainer's callbacks (``callbacks``; conf/callbacks/)."""

    model_checkpoint: ModelCheckpointConfig = field(default_factory=ModelCheckpointConfig)


@dataclass
class TensorBoardLoggerConfig:
    """Lightning's TensorBoardLogger (``logger.tensorboard``): ``run_dir/predictor/tensorboard``
    (the stage sets ``save_dir``)."""

    _target_: str = "lightning.pytorch.loggers.TensorBoardLogger"
    name: str = "tensorboard"
    version: str = ""  # no version_N subfolder: one training per run folder


@dataclass
class LoggerConfig:
    """The Trainer's loggers (``logger``; conf/logger/)."""

    tensorboard: TensorBoardLoggerConfig = field(default_factory=TensorBoardLoggerConfig)


@dataclass(frozen=True)
class PredictorSetup:
    """Everything the predictor stage reads from a run config, built and checked."""

    model: CSLSTMArchitecture
    sampling: SamplingConfig
    data: DataConfig
    training: TrainingConfig
    split: VehicleSplit
    trainer: TrainerConfig
    callbacks: CallbacksConfig
    logger: LoggerConfig

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> PredictorSetup:
        """From a run config: its ``predictor`` section, ``preprocess.split`` (the split the
        prepared scenarios use too), ``trainer``, ``callbacks`` and ``logger``; a missing
        section takes the defaults."""
        pcfg, preprocess = cfg["predictor"], cfg.get("preprocess") or {}
        return cls(
            model=build(CSLSTMArchitecture, pcfg.get("model"), "predictor.model"),
            sampling=build(SamplingConfig, pcfg.get("sampling"), "predictor.sampling"),
            data=build(DataConfig, pcfg.get("data"), "predictor.data"),
            training=build(TrainingConfig, pcfg.get("training"), "predictor.training"),
            split=build(VehicleSplit, preprocess.get("split"), "preprocess.split"),
            trainer=build(TrainerConfig, cfg.get("trainer"), "trainer"),
            callbacks=build(CallbacksConfig, cfg.get("callbacks"), "callbacks"),
            logger=build(LoggerConfig, cfg.get("logger"), "logger"),
        )


def _plain(cfg: Any) -> Any:
    """A DictConfig (or plain mapping) as plain dicts/lists, interpolations resolved."""
    if isinstance(cfg, DictConfig):
        return OmegaConf.to_container(cfg, resolve=True)
    if isinstance(cfg, Mapping):
        return {k: _plain(v) for k, v in cfg.items()}
    return cfg


def tracks_digest(tracks: pd.DataFrame) -> str:
    """sha256 of the table's values (row order and columns included)."""
    digest = hashlib.sha256(",".join(map(str, tracks.columns)).encode())
    digest.update(pd.util.hash_pandas_object(tracks, index=False).to_numpy().tobytes())
    return digest.hexdigest()


def predictor_fingerprint(setup: PredictorSetup, tracks: pd.DataFrame) -> str:
    """Fingerprint of what a trained predictor depends on: its architecture, samples and
    training, the vehicle split (which vehicles it may learn from), the trainer (devices and
    precision change the numbers) and which epoch counts as best; not the display settings."""
    trainer = {k: v for k, v in asdict(setup.trainer).items() if k not in DISPLAY_KEYS}
    checkpoint = setup.callbacks.model_checkpoint
    relevant = {
        "model": asdict(setup.model),
        "sampling": asdict(setup.sampling),
        "data": asdict(setup.data),
        # Which epochs are validated changes what is logged, not the weights.
        "training": {k: v for k, v in asdict(setup.training).items() if k != "validate_all_epochs"},
        "split": asdict(setup.split),
        "trainer": trainer,
        "best": {"monitor": checkpoint.monitor, "mode": checkpoint.mode},
    }
    if setup.data.batching == "sample":
        # Sample batches are shuffled by torch's global generator, which the evaluation loaders
        # drew from until they got their own: the same config now trains another order.
        relevant["evaluation_loader_generator"] = "own"
    return fingerprint(relevant, parents=[tracks_digest(tracks)])


def build_trainer(setup: PredictorSetup, out_dir: Path, callbacks: list[Any]) -> pl.Trainer:
    """The Trainer of ``setup.trainer`` with this stage's epochs, clip, logger and callbacks."""
    logger = instantiate(asdict(setup.logger.tensorboard), save_dir=str(out_dir))
    return instantiate(
        asdict(setup.trainer),
        max_epochs=setup.training.epochs,
        gradient_clip_val=setup.training.grad_clip,
        logger=logger,
        callbacks=callbacks,
        default_root_dir=str(out_dir),
    )


def _reusable(out_dir: Path, wanted: str) -> Path | None:
    marker = out_dir / MARKER
    if not marker.is_file():
        return None
    record = json.loads(marker.read_text())
    path = out_dir / record.get("checkpoint", "")
    if record.get("fingerprint") == wanted and path.is_file():
        return path
    log.info("predictor in %s was made from other inputs or config; training again", out_dir)
    return None


def _resume_path(resume: str | None, ckpt_dir: Path) -> str | None:
    if resume in (None, ""):
        return None
    path = ckpt_dir / f"{LAST}.ckpt" if resume == LAST else Path(resume)
    if not path.is_file():
        if resume == LAST:
            log.info("no %s to resume from; training from scratch", path)
            return None
        raise ConfigError(f"predictor.resume={resume!r}: no such file")
    return str(path)


def train_or_load_predictor(
    cfg: Mapping[str, Any], tracks: pd.DataFrame, run_dir: str | Path
) -> Path:
    """The predictor checkpoint for ``tracks`` (smoothed canonical table); see the module doc."""
    cfg = _plain(cfg)
    pcfg = cfg["predictor"]
    setup = PredictorSetup.from_config(cfg)
    if pcfg.get("checkpoint"):
        path = Path(pcfg["checkpoint"])
        load_compatible(path, asdict(setup.sampling), pcfg.get("model") or {})
        log.info("using predictor checkpoint %s (no training)", path)
        return path

    out_dir = Path(run_dir) / STAGE_DIR
    wanted = predictor_fingerprint(setup, tracks)
    reused = _reusable(out_dir, wanted)
    if reused is not None:
        log.info("reusing trained predictor %s", reused)
        return reused

    torch.set_num_threads(int(pcfg.get("num_threads") or 1))
    pl.seed_everything(setup.training.seed, workers=True)
    datamodule = PredictorDataModule(
        tracks, setup.sampling, setup.data, split=setup.split, seed=setup.training.seed
    )
    lit = LitPredictor(
        model=asdict(setup.model),
        sampling=asdict(setup.sampling),
        training=asdict(setup.training),
        fingerprint=wanted,
    )
    ckpt_dir = out_dir / CHECKPOINTS
    checkpoint = instantiate(asdict(setup.callbacks.model_checkpoint), dirpath=str(ckpt_dir))
    if isinstance(checkpoint, PhaseModelCheckpoint):
        checkpoint.monitor_from_epoch = setup.training.first_checkpoint_epoch
    callbacks: list[Any] = [checkpoint]
    if isinstance(checkpoint, PhaseModelCheckpoint) and not setup.training.validate_all_epochs:
        # Only the phase checkpoint ignores the early epochs; another one needs them validated.
        callbacks.append(ValidationFromEpoch(checkpoint.monitor_from_epoch))
    trainer = build_trainer(setup, out_dir, callbacks)
    trainer.fit(
        lit,
        datamodule=datamodule,
        ckpt_path=_resume_path(pcfg.get("resume"), ckpt_dir),
        weights_only=True,
    )
    # No best when no epoch was eligible (no NLL epoch): the last one is used.
    best = Path(checkpoint.best_model_path or checkpoint.last_model_path)
    # Every process takes part in the test (metrics are summed across them); one writes.
    metrics = evaluate_on_test(trainer, lit, datamodule, best)
    if not trainer.is_global_zero:
        return best
    write_metrics(out_dir / EVALUATION, {**metrics, "checkpoint": best.name})
    record = {"fingerprint": wanted, "checkpoint": str(best.relative_to(out_dir))}
    atomic_write_text(out_dir / MARKER, json.dumps(record, indent=2) + "\n")
    return best


def evaluate_on_test(
    trainer: pl.Trainer, lit: LitPredictor, datamodule: PredictorDataModule, checkpoint: Path
) -> dict[str, Any]:
    """RMSE per horizon, NLL and constant-velocity RMSE of ``checkpoint`` on the test split."""
    results = trainer.test(lit, datamodule=datamodule, ckpt_path=str(checkpoint), weights_only=True)
    metrics = {k.removeprefix("test/"): v for k, v in results[0].items()} if results else {}
    metrics["test_samples"] = len(datamodule.sets["test"])
    metrics["train_samples"] = len(datamodule.sets["train"])
    log.info(
        "test RMSE (m) CS-LSTM %s | constant velocity %s",
        " / ".join(f"{metrics.get(f'rmse_{h}s', float('nan')):.2f}" for h in range(1, 6)),
        " / ".join(f"{metrics.get(f'cv_rmse_{h}s', float('nan')):.2f}" for h in range(1, 6)),
    )
    return metrics
