"""The trained predictor beats constant velocity where that is possible, and its untrained self.

The world: three lanes of cars that all slow down at 0.4 m/s^2 (from 22-26 m/s, so none
reaches the "brake" label and every sample is keep / normal). Constant velocity misses by
0.2 t^2 m (1.8 m at 3 s); the network, whose untrained means are constant velocity exactly
(``cv_residual``), must learn the deceleration. The training goes through the stage itself
(``train_or_load_predictor``: Trainer, two phases, best checkpoint among the NLL epochs), with
the default architecture and learning rate on 1,500 samples for 3 epochs.
"""

import json
from dataclasses import asdict

import lightning.pytorch as pl
import numpy as np
import pandas as pd
import pytest
from omegaconf import OmegaConf
from tiny_world import kinematics, lane_centre, symmetric_ema, tiny_config

from unpred.data.tracks import DT, TRACK_DTYPES
from unpred.predictor.datamodule import PredictorDataModule
from unpred.predictor.lit import LitPredictor
from unpred.predictor.training import (
    EVALUATION,
    STAGE_DIR,
    PredictorSetup,
    train_or_load_predictor,
)

DECELERATION = 0.4  # m/s^2
BUDGET = {
    "data.stride_frames": 2,
    "data.max_train_samples": 1500,
    "data.batch_size": 32,
    "training.pretrain_epochs": 1,
    "training.train_epochs": 2,
}
HORIZONS = (2, 3)  # s: where constant velocity's miss (0.8 m, 1.8 m) dwarfs the noise
MAX_RATIO = 0.5  # the trained RMSE must be below half the other's at those horizons


def slowing_world(seed: int = 0, duration_s: float = 30.0, cars_per_lane: int = 10):
    """Smoothed canonical tracks of cars decelerating uniformly on a 400 m section."""
    rng = np.random.default_rng(seed)
    t = np.arange(round(duration_s / DT) + 1) * DT
    tables = []
    for lane in (1, 2, 3):
        for j in range(cars_per_lane):
            v = rng.uniform(22.0, 26.0) - DECELERATION * t
            y = j * 30.0 + 5.0 * lane - 100.0 + np.concatenate([[0.0], np.cumsum(v[:-1]) * DT])
            frames = np.flatnonzero((y >= 0.0) & (y <= 400.0))
            x_raw = lane_centre(lane) + rng.normal(0.0, 0.03, len(frames))
            y_raw = y[frames] + rng.normal(0.0, 0.03, len(frames))
            x, y_s = symmetric_ema(x_raw), symmetric_ema(y_raw)
            heading, speed, turn = kinematics(x, y_s)
            tables.append(
                pd.DataFrame(
                    {
                        "dataset": "slowing",
                        "period": "t0",
                        "vehicle_id": (lane - 1) * cars_per_lane + j + 1,
                        "frame": frames,
                        "x": x,
                        "y": y_s,
                        "lane": lane,
                        "length": 4.5,
                        "width": 1.8,
                        "v_class": 2,
                        "x_raw": x_raw,
                        "y_raw": y_raw,
                        "heading": heading,
                        "speed": speed,
                        "turn_rate": turn,
                    }
                )
            )
    return pd.concat(tables, ignore_index=True).astype(TRACK_DTYPES)


def untrained_test_metrics(cfg, tracks) -> dict[str, float]:
    """Test metrics of the stage's network before any step: same seed, samples and scoring."""
    setup = PredictorSetup.from_config(OmegaConf.to_container(cfg, resolve=True))
    pl.seed_everything(setup.training.seed)
    datamodule = PredictorDataModule(
        tracks, setup.sampling, setup.data, split=setup.split, seed=setup.training.seed
    )
    lit = LitPredictor(
        model=asdict(setup.model), sampling=asdict(setup.sampling), training=asdict(setup.training)
    )
    trainer = pl.Trainer(logger=False, enable_progress_bar=False, enable_model_summary=False)
    results = trainer.test(lit, datamodule=datamodule, verbose=False)[0]
    return {k.removeprefix("test/"): v for k, v in results.items()}


def assert_learnt(trained: dict[str, float], untrained: dict[str, float]) -> None:
    for h in HORIZONS:
        rmse = trained[f"rmse_{h}s"]
        assert rmse < MAX_RATIO * trained[f"cv_rmse_{h}s"], (h, rmse, trained[f"cv_rmse_{h}s"])
        assert rmse < MAX_RATIO * untrained[f"rmse_{h}s"], (h, rmse, untrained[f"rmse_{h}s"])


@pytest.fixture(scope="module")
def world():
    return slowing_world()


def test_the_world_defeats_constant_velocity(world):
    cfg = tiny_config(**BUDGET)
    untrained = untrained_test_metrics(cfg, world)
    for h in HORIZONS:
        # The untrained network is constant velocity, which misses by the deceleration.
        assert untrained[f"rmse_{h}s"] == pytest.approx(untrained[f"cv_rmse_{h}s"], rel=1e-5)
        assert untrained[f"cv_rmse_{h}s"] == pytest.approx(0.5 * DECELERATION * h**2, rel=0.1)


def test_training_beats_constant_velocity_and_the_untrained_network(world, tmp_path):
    cfg = tiny_config(**BUDGET)
    train_or_load_predictor(cfg, world, tmp_path)
    trained = json.loads((tmp_path / STAGE_DIR / EVALUATION).read_text())
    assert trained["checkpoint"] == "best.ckpt"
    assert_learnt(trained, untrained_test_metrics(cfg, world))
