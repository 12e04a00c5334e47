"""The predictor stage: train CS-LSTM on a tracks table (or reuse a checkpoint) and evaluate it.

``train_or_load_predictor(cfg, tracks, run_dir)`` returns the checkpoint the later stages use:
- ``predictor.checkpoint=PATH``: that file, after checking its grid and sampling against the
  config; nothing is trained or evaluated;
- else, when ``run_dir/predictor/predictor.json`` records a finished run with the same
  fingerprint (config of the predictor and content of the tracks), its best checkpoint;
- else it trains: ``seed_everything(seed)``, ``pretrain_epochs`` of MSE then ``train_epochs``
  of NLL + manoeuvre cross-entropy, ModelCheckpoint (best by ``val/nll`` and ``last.ckpt``)
  and TensorBoard under ``run_dir/predictor``; ``predictor.resume`` (``last`` or a path)
  continues an interrupted run. Then the best checkpoint is scored on the test split beside
  constant velocity, to TensorBoard and ``run_dir/predictor/evaluation.json``.

Layout of ``run_dir/predictor``: ``checkpoints/best-epochEEE.ckpt``, ``checkpoints/last.ckpt``,
``tensorboard/``, ``evaluation.json``, ``predictor.json``.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import pandas as pd
import torch
from hydra.utils import instantiate
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.loggers import TensorBoardLogger
from omegaconf import DictConfig, OmegaConf

from unpred.predictor.accuracy import write_metrics
from unpred.predictor.checkpoint import load_compatible
from unpred.predictor.datamodule import DataConfig, PredictorDataModule
from unpred.predictor.lit import LitPredictor
from unpred.predictor.samples import SamplingConfig
from unpred.utils.artefacts import atomic_write_text, fingerprint
from unpred.utils.errors import ConfigError

log = logging.getLogger(__name__)

STAGE_DIR = "predictor"
MARKER = "predictor.json"
EVALUATION = "evaluation.json"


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


def predictor_fingerprint(pcfg: Mapping[str, Any], tracks: pd.DataFrame) -> str:
    """Fingerprint of what a trained predictor depends on."""
    relevant = {k: pcfg.get(k) for k in ("model", "sampling", "data", "training", "split")}
    return fingerprint(relevant, parents=[tracks_digest(tracks)])


def split_fractions(cfg: Mapping[str, Any]) -> tuple[float, float]:
    """(train, val) fractions: ``preprocess.split`` when the config has it, else 0.7 / 0.8."""
    split = (cfg.get("preprocess") or {}).get("split") or {}
    return float(split.get("train", 0.7)), float(split.get("val", 0.8))


def build_datamodule(
    pcfg: Mapping[str, Any], tracks: pd.DataFrame, fractions
) -> PredictorDataModule:
    return PredictorDataModule(
        tracks,
        SamplingConfig.from_dict(pcfg.get("sampling") or {}),
        DataConfig.from_dict(pcfg.get("data") or {}),
        split_fractions=fractions,
        seed=int(pcfg["training"]["seed"]),
    )


def build_trainer(
    trainer_cfg: Mapping[str, Any], out_dir: Path, max_epochs: int, grad_clip: float, **extra: Any
) -> pl.Trainer:
    """A Trainer from the ``trainer`` group (``_target_`` optional) with this stage's settings."""
    kwargs = dict(trainer_cfg)
    kwargs.setdefault("_target_", "lightning.pytorch.Trainer")
    logger = TensorBoardLogger(save_dir=str(out_dir), name="tensorboard", version="")
    return instantiate(
        kwargs,
        max_epochs=max_epochs,
        gradient_clip_val=grad_clip,
        logger=logger,
        default_root_dir=str(out_dir),
        **extra,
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
    path = ckpt_dir / "last.ckpt" if resume == "last" else Path(resume)
    if not path.is_file():
        if resume == "last":
            log.info("no %s to resume from; training from scratch", path)
            return None
        raise ConfigError(f"predictor.resume={resume!r}: no such file")
    return str(path)


def train_or_load_predictor(
    cfg: Mapping[str, Any], tracks: pd.DataFrame, run_dir: str | Path
) -> Path:
    """The predictor checkpoint for ``tracks`` (smoothed canonical table); see the module doc."""
    pcfg = _plain(cfg["predictor"])
    if pcfg.get("checkpoint"):
        path = Path(pcfg["checkpoint"])
        load_compatible(path, pcfg.get("sampling") or {}, pcfg.get("model") or {})
        log.info("using predictor checkpoint %s (no training)", path)
        return path

    out_dir = Path(run_dir) / STAGE_DIR
    wanted = predictor_fingerprint(pcfg, tracks)
    reused = _reusable(out_dir, wanted)
    if reused is not None:
        log.info("reusing trained predictor %s", reused)
        return reused

    torch.set_num_threads(int(pcfg.get("num_threads", 1)))
    training = pcfg["training"]
    pl.seed_everything(int(training["seed"]), workers=True)
    datamodule = build_datamodule(pcfg, tracks, split_fractions(cfg))
    lit = LitPredictor(
        model=pcfg.get("model") or {},
        sampling=pcfg.get("sampling") or {},
        training={k: training[k] for k in ("pretrain_epochs", "train_epochs", "lr")},
        fingerprint=wanted,
    )
    ckpt_dir = out_dir / "checkpoints"
    checkpoint = ModelCheckpoint(
        dirpath=str(ckpt_dir),
        filename="best-epoch{epoch:03d}",
        monitor="val/nll",
        mode="min",
        save_top_k=1,
        save_last=True,
        auto_insert_metric_name=False,
    )
    epochs = int(training["pretrain_epochs"]) + int(training["train_epochs"])
    trainer = build_trainer(
        _plain(cfg["trainer"]),
        out_dir,
        epochs,
        float(training["grad_clip"]),
        callbacks=[checkpoint],
    )
    trainer.fit(
        lit,
        datamodule=datamodule,
        ckpt_path=_resume_path(pcfg.get("resume"), ckpt_dir),
        weights_only=True,
    )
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
