"""Training stage on the tiny world: artefacts, checkpoint round trip, reuse, resume, refusal."""

import json
import pickle
import shutil
from dataclasses import replace

import lightning.pytorch as pl
import numpy as np
import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tiny_world import make_tiny_world, tiny_config

from unpred.predictor.checkpoint import load_predictor
from unpred.predictor.datamodule import DataConfig, PredictorDataModule, VehicleSplit
from unpred.predictor.lit import LitPredictor
from unpred.predictor.samples import SamplingConfig
from unpred.predictor.training import (
    MARKER,
    STAGE_DIR,
    PredictorSetup,
    predictor_fingerprint,
    train_or_load_predictor,
)
from unpred.utils.errors import ConfigError


@pytest.fixture(scope="module")
def world():
    return make_tiny_world()


@pytest.fixture(scope="module")
def trained(world, tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("run")
    path = train_or_load_predictor(tiny_config(), world.tracks, run_dir)
    return run_dir, path


def _no_training(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("training ran")

    monkeypatch.setattr(pl.Trainer, "fit", refuse)
    monkeypatch.setattr(LitPredictor, "training_step", refuse)


def test_training_writes_checkpoints_evaluation_and_tensorboard(trained):
    run_dir, path = trained
    out = run_dir / STAGE_DIR
    assert path.is_file() and path == out / "checkpoints" / "best.ckpt"
    assert (out / "checkpoints" / "last.ckpt").is_file()
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["best.ckpt", "last.ckpt"]
    metrics = json.loads((out / "evaluation.json").read_text())
    for h in range(1, 6):
        assert np.isfinite(metrics[f"rmse_{h}s"]) and np.isfinite(metrics[f"cv_rmse_{h}s"])
    assert np.isfinite(metrics["nll"]) and metrics["test_samples"] > 0
    events = EventAccumulator(str(out / "tensorboard")).Reload()
    scalars = set(events.Tags()["scalars"])
    assert {"train/loss", "val/nll", "val/rmse_1s", "val/rmse_5s", "test/cv_rmse_5s"} <= scalars
    assert "val/futures" in events.Tags()["images"]


def test_checkpoint_is_plain_and_loads_with_no_arguments(trained):
    _, path = trained
    payload = torch.load(path, map_location="cpu", weights_only=True)
    hp = payload["hyper_parameters"]
    assert hp["sampling"]["grid_cells"] == 13 and hp["sampling"]["history_reference"] == "own"
    lit = LitPredictor.load_from_checkpoint(path, weights_only=True)
    assert lit.sampling == SamplingConfig() and lit.model_config.use_maneuvers


def test_round_trip_gives_identical_predictions(world, tmp_path):
    torch.manual_seed(0)
    dm = PredictorDataModule(
        world.tracks, SamplingConfig(), DataConfig(stride_frames=10, max_train_samples=256)
    )
    lit = LitPredictor(training={"pretrain_epochs": 1, "train_epochs": 0, "lr": 1e-3})
    trainer = pl.Trainer(
        max_epochs=1,
        limit_train_batches=2,
        limit_val_batches=1,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        accelerator="cpu",
    )
    trainer.fit(lit, datamodule=dm)
    trainer.save_checkpoint(tmp_path / "m.ckpt")
    batch = dm.sets["val"].collate(np.arange(32))
    lit.eval()
    loaded = load_predictor(tmp_path / "m.ckpt")
    with torch.no_grad():
        before = lit.model.predict(batch.hist, batch.nbrs, batch.nbr_index)
        after = loaded.model.predict(batch.hist, batch.nbrs, batch.nbr_index)
    assert torch.equal(before[0], after[0]) and torch.equal(before[1], after[1])
    fresh = LitPredictor()
    with torch.no_grad():
        other = fresh.model.predict(batch.hist, batch.nbrs, batch.nbr_index)
    assert not torch.equal(before[0], other[0])


def test_checkpoint_in_config_skips_training(trained, world, tmp_path, monkeypatch):
    _, path = trained
    _no_training(monkeypatch)
    cfg = tiny_config(checkpoint=str(path))
    assert train_or_load_predictor(cfg, world.tracks, tmp_path) == path
    assert not (tmp_path / STAGE_DIR).exists()


def test_finished_run_is_reused_and_a_changed_config_is_not(trained, world, monkeypatch):
    run_dir, path = trained
    _no_training(monkeypatch)
    assert train_or_load_predictor(tiny_config(), world.tracks, run_dir) == path
    with pytest.raises(AssertionError, match="training ran"):
        train_or_load_predictor(tiny_config(**{"training.lr": 1e-4}), world.tracks, run_dir)


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("sampling.grid_cells", 11, "sampling.grid_cells=13.*predictor.sampling.grid_cells=11"),
        ("sampling.cell_length_m", 5.0, "cell_length_m=4.572.*cell_length_m=5.0"),
        ("sampling.history_reference", "target", "history_reference='own'.*'target'"),
        ("model.use_maneuvers", False, "use_maneuvers=True.*use_maneuvers=False"),
    ],
)
def test_incompatible_checkpoint_is_refused(trained, world, tmp_path, key, value, message):
    _, path = trained
    cfg = tiny_config(checkpoint=str(path), **{key: value})
    with pytest.raises(ConfigError, match=message):
        train_or_load_predictor(cfg, world.tracks, tmp_path)


def test_missing_checkpoint_is_a_config_error(world, tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        train_or_load_predictor(tiny_config(checkpoint="nope.ckpt"), world.tracks, tmp_path)


@pytest.mark.parametrize("kind", ["text", "pickle"])
def test_a_file_that_is_not_a_checkpoint_is_a_one_line_config_error(world, tmp_path, kind):
    path = tmp_path / "model.ckpt"
    if kind == "text":
        path.write_text("not a checkpoint\n")
    else:
        path.write_bytes(pickle.dumps({"state_dict": {}, "epoch": 3}))
    with pytest.raises(ConfigError) as info:
        train_or_load_predictor(tiny_config(checkpoint=str(path)), world.tracks, tmp_path)
    message = str(info.value)
    assert str(path) in message and "not a predictor checkpoint" in message
    assert "\n" not in message and "weights_only" not in message


def test_fingerprint_covers_the_split_and_the_trainer_but_not_the_display(world):
    base = PredictorSetup.from_config(tiny_config())
    wanted = predictor_fingerprint(base, world.tracks)
    changed = {
        "split": replace(base, split=VehicleSplit(train=0.6, val=0.8)),
        "precision": replace(base, trainer=replace(base.trainer, precision="64-true")),
        "devices": replace(base, trainer=replace(base.trainer, devices=2)),
    }
    for name, setup in changed.items():
        assert predictor_fingerprint(setup, world.tracks) != wanted, name
    quiet = replace(base.trainer, enable_progress_bar=True, log_every_n_steps=50)
    assert predictor_fingerprint(replace(base, trainer=quiet), world.tracks) == wanted


def test_a_changed_split_trains_again(trained, world, monkeypatch):
    # The vehicles past the old train fraction are test vehicles now: the old predictor learnt
    # from some of them, so it is not reused.
    run_dir, path = trained
    _no_training(monkeypatch)
    cfg = tiny_config()
    cfg["preprocess"] = {"split": {"train": 0.5, "val": 0.8}}
    with pytest.raises(AssertionError, match="training ran"):
        train_or_load_predictor(cfg, world.tracks, run_dir)
    cfg["preprocess"] = {"split": {"train": 0.7, "val": 0.8}}
    assert train_or_load_predictor(cfg, world.tracks, run_dir) == path


def test_resume_continues_from_the_last_epoch(trained, world, tmp_path, monkeypatch):
    run_dir, _ = trained
    shutil.copytree(run_dir / STAGE_DIR, tmp_path / STAGE_DIR)
    (tmp_path / STAGE_DIR / MARKER).unlink()
    epochs = []
    original = LitPredictor.on_train_epoch_start

    def record(self):
        epochs.append(self.current_epoch)
        return original(self)

    monkeypatch.setattr(LitPredictor, "on_train_epoch_start", record)
    cfg = tiny_config(resume="last", **{"training.train_epochs": 2})
    path = train_or_load_predictor(cfg, world.tracks, tmp_path)
    assert epochs == [2] and path.is_file()
