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
from collections.abc import Iterator
from dataclasses import dataclass

import lightning.pytorch as pl
import numpy as np
import pandas as pd
import torch
from torch.utils.data import DataLoader, Sampler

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
BATCHINGS = ("sample", "frame")


@dataclass(frozen=True)
class DataConfig:
    """How many samples to draw and how to batch them (``predictor.data``).

    ``neighbour_splits``: which cars may be a sample's grid neighbours. ``all`` (default): every
    car on the road, whatever its split (the split decides which cars are trained and tested
    on, not which are around them). ``same``: only cars of the target's own split, as in the
    reference code, whose training set holds the training split's tracks alone; a neighbour of
    another split leaves its cell empty (the grid is still built from every car).

    ``batching``: how training batches are drawn. ``sample``: ``batch_size`` samples shuffled
    independently. ``frame`` (default): the samples of one (period, frame) stay together, the
    frames in a new random order each epoch (:class:`FrameGroupedSampler`), and each batch
    stores and encodes every distinct history once (:class:`SharedBatch`): the cars of a frame
    are each other's neighbours, so a batch holds about a third as many histories (needs
    ``sampling.history_reference: own``; the loss and gradients of a batch are those of the
    same samples batched plainly). Validation and test batches are plain either way.
    """

    stride_frames: int = 10  # one sample per vehicle every this many frames (1 s of track)
    max_train_samples: int | None = 20000  # drawn with the seed; None: all
    max_val_samples: int | None = 4000
    max_test_samples: int | None = 10000
    batch_size: int = 128
    eval_batch_size: int = 512  # validation/test batches (no gradients, so larger is cheaper)
    num_workers: int = 0  # batches are cheap vectorised gathers; workers cost a core
    neighbour_splits: str = "all"  # "all" or "same" (the reference code's)
    batching: str = "frame"  # "frame" (shared histories, about 2x faster) or "sample"

    def __post_init__(self) -> None:
        for name in ("batch_size", "eval_batch_size", "stride_frames"):
            if getattr(self, name) < 1:
                raise ConfigError(f"predictor.data.{name} must be >= 1, got {getattr(self, name)}")
        if self.batching not in BATCHINGS:
            raise ConfigError(
                f"predictor.data.batching={self.batching!r}; expected one of {BATCHINGS}"
            )
        if self.neighbour_splits not in NEIGHBOUR_SPLITS:
            raise ConfigError(
                f"predictor.data.neighbour_splits={self.neighbour_splits!r}; "
                f"expected one of {NEIGHBOUR_SPLITS}"
            )

    def max_samples(self, split: str) -> int | None:
        return getattr(self, f"max_{split}_samples")


class FrameGroupedSampler(Sampler[int]):
    """Sample indices with the samples of each frame together, the frames shuffled per epoch.

    ``frame_keys (S,)``: any integer that is equal for the samples of one (period, frame). The
    order of epoch ``e`` is drawn from ``(seed, e)``: Lightning calls :meth:`set_epoch` before
    each epoch (without it, as inside a distributed wrapper, each pass counts one epoch on).
    Within a frame the samples keep their order. A DataLoader cuts the order into batches.
    """

    def __init__(self, frame_keys: np.ndarray, seed: int) -> None:
        _, self._frame_of = np.unique(np.asarray(frame_keys), return_inverse=True)
        self._n_frames = int(self._frame_of.max()) + 1 if len(self._frame_of) else 0
        self.seed = seed
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self._frame_of)

    def __iter__(self) -> Iterator[int]:
        rng = np.random.default_rng([self.seed, self.epoch])
        self.epoch += 1
        rank = rng.permutation(self._n_frames)
        yield from np.argsort(rank[self._frame_of], kind="stable").tolist()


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
        if data.batching == "frame" and sampling.history_reference != "own":
            raise ConfigError(
                "predictor.data.batching='frame' shares each history between the grids it is "
                "in, which needs predictor.sampling.history_reference='own', got "
                f"{sampling.history_reference!r} (with another reference, set "
                "predictor.data.batching=sample)"
            )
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
        # Every iterator of a DataLoader draws a seed from its generator, torch's global one by
        # default, which also shuffles the sample batches: the evaluation loaders get their own,
        # so whether an epoch is validated does not change the next epoch's order.
        generator = None if shuffle else torch.Generator().manual_seed(self.seed)
        return DataLoader(
            range(len(samples)),
            batch_size=batch_size,
            shuffle=shuffle,
            collate_fn=samples.collate,
            num_workers=self.data.num_workers,
            persistent_workers=self.data.num_workers > 0,
            generator=generator,
        )

    def train_dataloader(self) -> DataLoader:
        if self.data.batching == "sample":
            return self._loader("train", True, self.data.batch_size)
        samples = self.sets["train"]
        rows = samples.target_row
        keys = samples.index.group[rows] * (int(samples.index.frame.max()) + 1)
        keys = keys + samples.index.frame[rows]
        return DataLoader(
            range(len(samples)),
            batch_size=self.data.batch_size,
            sampler=FrameGroupedSampler(keys, self.seed),
            collate_fn=samples.collate_shared,
            num_workers=self.data.num_workers,
            persistent_workers=self.data.num_workers > 0,
        )

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", False, self.data.eval_batch_size)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", False, self.data.eval_batch_size)
