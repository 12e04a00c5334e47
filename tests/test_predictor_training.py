"""Training stage on the tiny world: artefacts, checkpoint round trip, reuse, resume, refusal."""

import json
import pickle
import shutil
from dataclasses import asdict, replace
from pathlib import Path

import lightning.pytorch as pl
import numpy as np
import pytest
import torch
from hydra.utils import instantiate
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tiny_world import make_tiny_world, tiny_config

from unpred.predictor.accuracy import bivariate_nll, masked_mean, softmax_bce
from unpred.predictor.checkpoint import load_predictor
from unpred.predictor.datamodule import DataConfig, PredictorDataModule, VehicleSplit
from unpred.predictor.lit import LitPredictor, TrainingConfig
from unpred.predictor.samples import SamplingConfig, SharedBatch
from unpred.predictor.training import (
    MARKER,
    STAGE_DIR,
    CallbacksConfig,
    PredictorSetup,
    predictor_fingerprint,
    train_or_load_predictor,
)
from unpred.utils.errors import ConfigError
from unpred.utils.options import build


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
    every_epoch = replace(base.training, validate_all_epochs=True)
    assert predictor_fingerprint(replace(base, training=every_epoch), world.tracks) == wanted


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


@pytest.fixture
def validated(monkeypatch):
    """The epochs validated, in order, while the test runs."""
    epochs = []
    original = LitPredictor.on_validation_epoch_end

    def record(self):
        epochs.append(self.current_epoch)
        return original(self)

    monkeypatch.setattr(LitPredictor, "on_validation_epoch_end", record)
    return epochs


@pytest.mark.parametrize("batching", ["frame", "sample"])
def test_mse_epochs_are_validated_only_when_asked_and_the_weights_are_the_same(
    world, tmp_path, validated, batching
):
    epochs = {"training.pretrain_epochs": 2, "training.train_epochs": 1, "data.batching": batching}
    weights = {}
    for every in (False, True):
        validated.clear()
        cfg = tiny_config(**epochs, **{"training.validate_all_epochs": every})
        path = train_or_load_predictor(cfg, world.tracks, tmp_path / str(every))
        assert validated == ([0, 1, 2] if every else [2])
        weights[every] = torch.load(path, map_location="cpu", weights_only=True)
        assert weights[every]["epoch"] == 2
    for name, tensor in weights[True]["state_dict"].items():
        assert torch.equal(tensor, weights[False]["state_dict"][name]), name


def test_a_plain_model_checkpoint_validates_every_epoch(world, tmp_path, validated):
    # Every epoch competes for the best with Lightning's own ModelCheckpoint: all validated.
    cfg = tiny_config(**{"training.pretrain_epochs": 2, "training.train_epochs": 1})
    cfg["callbacks"] = {
        "model_checkpoint": {"_target_": "lightning.pytorch.callbacks.ModelCheckpoint"}
    }
    assert train_or_load_predictor(cfg, world.tracks, tmp_path).is_file()
    assert validated == [0, 1, 2]


def test_best_checkpoint_is_an_nll_epoch(trained):
    # tiny_config: one MSE epoch (0), then one NLL epoch (1).
    _, path = trained
    assert torch.load(path, map_location="cpu", weights_only=True)["epoch"] == 1


class _ScriptedNll(pl.LightningModule):
    """Logs a fixed val/nll per epoch, lowest in the first (an MSE epoch in the stage)."""

    NLL = (1.0, 3.0, 2.0, 4.0)

    def __init__(self):
        super().__init__()
        self.weight = torch.nn.Parameter(torch.zeros(1))

    def training_step(self, batch, batch_idx):
        return (self.weight - batch[0]).pow(2).sum()

    def validation_step(self, batch, batch_idx):
        self.log("val/nll", self.NLL[self.current_epoch])

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)


@pytest.mark.parametrize(
    ("monitor", "first", "best_epoch"),
    [("val/nll", 0, 0), ("val/nll", 1, 2), ("val/nll", 3, 3), (None, 1, 3)],
)
def test_phase_checkpoint_picks_the_best_from_its_first_epoch(tmp_path, monitor, first, best_epoch):
    data = torch.utils.data.DataLoader(torch.ones(2, 1), batch_size=1)
    config = build(CallbacksConfig, {"model_checkpoint": {"monitor": monitor}}, "callbacks")
    checkpoint = instantiate(asdict(config.model_checkpoint), dirpath=str(tmp_path))
    checkpoint.monitor_from_epoch = first
    trainer = pl.Trainer(
        max_epochs=len(_ScriptedNll.NLL),
        callbacks=[checkpoint],
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        num_sanity_val_steps=0,
    )
    trainer.fit(_ScriptedNll(), data, data)
    assert Path(checkpoint.best_model_path) == tmp_path / "best.ckpt"
    assert torch.load(checkpoint.best_model_path, weights_only=True)["epoch"] == best_epoch


def test_reference_bce_is_the_manoeuvre_loss_when_asked(world):
    dm = PredictorDataModule(world.tracks, SamplingConfig(), DataConfig(stride_frames=10))
    dm.setup()
    batch = dm.sets["train"].collate(np.arange(64))
    losses = {}
    for name in ("cross_entropy", "reference_bce"):
        torch.manual_seed(0)
        lit = LitPredictor(training={"pretrain_epochs": 0, "maneuver_loss": name})
        losses[name], parts = lit.training_loss(batch)
    lat, lon = lit._one_hot(batch)
    pred, lat_logits, lon_logits = lit.model(batch.hist, batch.nbrs, batch.nbr_index, lat, lon)
    nll = masked_mean(bivariate_nll(pred, batch.fut), batch.fut_mask)
    bce = softmax_bce(lat_logits, batch.lat) + softmax_bce(lon_logits, batch.lon)
    torch.testing.assert_close(losses["reference_bce"], nll + bce)
    torch.testing.assert_close(parts["maneuver_loss"], bce)
    assert losses["cross_entropy"] > losses["reference_bce"]


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"pretrain_epochs": 0, "train_epochs": 0}, "at least one"),
        ({"maneuver_loss": "bce"}, "maneuver_loss='bce'"),
        ({"checkpoint_monitor_from_epoch": -1}, "checkpoint_monitor_from_epoch=-1"),
    ],
)
def test_bad_training_config_is_a_config_error(values, message):
    with pytest.raises(ConfigError, match=message):
        build(TrainingConfig, values, "predictor.training")


def test_checkpoint_epoch_defaults_to_the_first_nll_epoch():
    assert TrainingConfig(pretrain_epochs=4).first_checkpoint_epoch == 4
    assert (
        TrainingConfig(pretrain_epochs=4, checkpoint_monitor_from_epoch=0).first_checkpoint_epoch
        == 0
    )


@pytest.mark.parametrize("pretraining", [True, False])
def test_shared_batch_has_the_plain_batchs_loss_and_gradients(world, pretraining):
    dm = PredictorDataModule(world.tracks, SamplingConfig(), DataConfig(stride_frames=5))
    dm.setup()
    samples = dm.sets["train"]
    # Two frames' samples, as frame batching groups them: most neighbours are shared.
    frames = dm.index.frame[samples.target_row]
    ids = np.flatnonzero(np.isin(frames, np.unique(frames)[[20, 21]]))
    shared = samples.collate_shared(ids)
    plain = samples.collate(ids)
    assert shared.hist.shape[0] < plain.hist.shape[0] + plain.nbrs.shape[0]
    torch.manual_seed(0)
    lit = LitPredictor(training={"pretrain_epochs": 1 if pretraining else 0}).double()
    torch.nn.init.normal_(lit.model.op.weight, std=0.05)  # means that depend on the inputs
    results = []
    for batch in (plain, shared):
        batch = replace(batch, hist=batch.hist.double(), fut=batch.fut.double())
        if hasattr(batch, "nbrs"):
            batch = replace(batch, nbrs=batch.nbrs.double())
        lit.zero_grad()
        loss, _ = lit.training_loss(batch)
        loss.backward()
        grads = [
            torch.zeros_like(p) if p.grad is None else p.grad.clone() for p in lit.parameters()
        ]
        results.append((loss.detach(), grads))
    (loss_plain, grads_plain), (loss_shared, grads_shared) = results
    torch.testing.assert_close(loss_shared, loss_plain, rtol=1e-12, atol=0.0)
    for g_shared, g_plain in zip(grads_shared, grads_plain, strict=True):
        torch.testing.assert_close(g_shared, g_plain, rtol=1e-9, atol=1e-12)
    assert sum(g.abs().sum() for g in grads_plain) > 0


def test_shared_batch_expands_to_the_plain_batch(world):
    dm = PredictorDataModule(world.tracks, SamplingConfig(), DataConfig(stride_frames=5))
    dm.setup()
    ids = np.arange(0, 200, 3)
    plain, shared = dm.sets["val"].collate(ids), dm.sets["val"].collate_shared(ids)
    for name, value in asdict(shared.expand(39)).items():
        assert torch.equal(value, getattr(plain, name)), name


def test_frame_batches_keep_frames_together_and_reshuffle_each_epoch(world):
    data = DataConfig(stride_frames=5, batch_size=32, batching="frame")
    dm = PredictorDataModule(world.tracks, SamplingConfig(), data, seed=4)
    dm.setup()
    loader = dm.train_dataloader()
    samples = dm.sets["train"]
    key = dm.index.frame[samples.target_row]
    orders = []
    for epoch in (0, 1, 0):
        loader.sampler.set_epoch(epoch)
        order = np.fromiter(iter(loader.sampler), dtype=np.int64)
        assert np.array_equal(np.sort(order), np.arange(len(samples)))
        # Each frame's samples are one run of the order.
        assert (np.diff(key[order]) != 0).sum() == len(np.unique(key)) - 1
        orders.append(order)
    assert not np.array_equal(orders[0], orders[1]) and np.array_equal(orders[0], orders[2])
    batch = next(iter(loader))
    assert isinstance(batch, SharedBatch) and len(batch) == 32
    with pytest.raises(ConfigError, match="history_reference='own'"):
        PredictorDataModule(world.tracks, SamplingConfig(history_reference="target"), data)
    with pytest.raises(ConfigError, match="batching='frames'"):
        build(DataConfig, {"batching": "frames"}, "predictor.data")
