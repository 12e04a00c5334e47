"""LightningDataModule of predictor samples from the canonical tracks table.

The train/val/test samples follow the CS-LSTM split (:class:`VehicleSplit`, applied by
``unpred.data.splits``); see ``unpred.predictor.samples`` for what a sample is. Neighbours come
from every split (``neighbour_splits: all``) or from the target's only (``same``, the reference
code's).

Budget knobs (``predictor.data``): a sample every ``stride_frames`` frames of each vehicle and
at most ``max_samples[split]`` per split, drawn with the seed.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import lightning.pytorch as pl
import pandas as pd
from torch.utils.data import DataLoader

from unpred.data.splits import SPLITS
from unpred.predictor.samples import (
    SampleSet,
    SamplingConfig,
    TrackIndex,
    build_sample_set,
    sample_rows,
    vehicle_split_array,
)
from unpred.utils.errors import ConfigError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class VehicleSplit:
    """The CS-LSTM split of each period file by vehicle id (``preprocess.split``): ids up to
    ``train`` x the file's largest id are train, up to ``val`` x it validation, the rest test."""

    train: float = 0.7
    val: float = 0.8

    def __post_init__(self) -> None:
        if not 0.0 < self.train <= self.val <= 1.0:
            raise ConfigError(
                f"preprocess.split: need 0 < train <= val <= 1, got train={self.train}, "
                f"val={self.val}"
            )


NEIGHBOUR_SPLITS = ("all", "same")


@dataclass(frozen=True)
class DataConfig:
    """How many samples to draw and how to batch them (``predictor.data``).

    ``neighbour_splits``: which cars may be a sample's grid neighbours. ``all`` (default): every
    car on the road, whatever its split (the split decides which cars are trained and tested
    on, not which are around them). ``same``: only cars of the target's own split, as in the
    reference code, whose training set holds the training split's tracks alone; a neighbour of
    another split leaves its cell empty (the grid is still built from every car).
    """

    stride_frames: int = 10  # one sample per vehicle every this many frames (1 s of track)
    max_train_samples: int | None = 20000  # drawn with the seed; None: all
    max_val_samples: int | None = 4000
    max_test_samples: int | None = 10000
    batch_size: int = 128
    eval_batch_size: int = 512  # validation/test batches (no gradients, so larger is cheaper)
    num_workers: int = 0  # batches are cheap vectorised gathers; workers cost a core
    neighbour_splits: str = "all"  # "all" or "same" (the reference code's)

    def __post_init__(self) -> None:
        for name in ("batch_size", "eval_batch_size", "stride_frames"):
            if getattr(self, name) < 1:
                raise ConfigError(f"predictor.data.{name} must be >= 1, got {getattr(self, name)}")
        if self.neighbour_splits not in NEIGHBOUR_SPLITS:
            raise ConfigError(
                f"predictor.data.neighbour_splits={self.neighbour_splits!r}; "
                f"expected one of {NEIGHBOUR_SPLITS}"
            )

    def max_samples(self, split: str) -> int | None:
        return getattr(self, f"max_{split}_samples")


class PredictorDataModule(pl.LightningDataModule):
    """Samples of the three splits of ``tracks`` (a smoothed canonical table)."""

    def __init__(
        self,
        tracks: pd.DataFrame,
        sampling: SamplingConfig,
        data: DataConfig,
        split: VehicleSplit = VehicleSplit(),
        seed: int = 0,
    ) -> None:
        super().__init__()
        self.tracks = tracks
        self.sampling = sampling
        self.data = data
        self.split = split
        self.seed = seed
        self.index: TrackIndex | None = None
        self.sets: dict[str, SampleSet] = {}

    def setup(self, stage: str | None = None) -> None:
        if self.sets:
            return
        self.index = TrackIndex(self.tracks)
        splits = vehicle_split_array(self.index, self.tracks, self.split.train, self.split.val)
        for i, split in enumerate(SPLITS):
            rows = sample_rows(
                self.index,
                splits,
                split,
                self.sampling,
                self.data.stride_frames,
                self.data.max_samples(split),
                self.seed + i,
            )
            neighbours = splits == split if self.data.neighbour_splits == "same" else None
            self.sets[split] = build_sample_set(self.index, rows, self.sampling, neighbours)
        log.info(
            "predictor samples: %s",
            ", ".join(f"{k}={len(v)}" for k, v in self.sets.items()),
        )
        if len(self.sets["train"]) == 0:
            raise ConfigError(
                "no training samples: the tracks are shorter than the 3 s history plus one "
                "future point, or stride_frames / max_train_samples leave none"
            )

    def _loader(self, split: str, shuffle: bool, batch_size: int) -> DataLoader:
        samples = self.sets[split]
        return DataLoader(
            range(len(samples)),
            batch_size=batch_size,
            shuffle=shuffle,
            collate_fn=samples.collate,
            num_workers=self.data.num_workers,
            persistent_workers=self.data.num_workers > 0,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", True, self.data.batch_size)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", False, self.data.eval_batch_size)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", False, self.data.eval_batch_size)
