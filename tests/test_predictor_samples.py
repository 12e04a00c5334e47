"""Predictor samples and the datamodule on the tiny world: grids, masks, labels, splits, errors."""

import numpy as np
import pandas as pd
import pytest
import torch
from tiny_world import LANE_WIDTH, make_tiny_world

from unpred.data.splits import vehicle_splits
from unpred.predictor.datamodule import DataConfig, PredictorDataModule
from unpred.predictor.samples import (
    LATERAL_KEEP,
    LATERAL_RIGHT,
    SamplingConfig,
    TrackIndex,
)
from unpred.utils.errors import ConfigError, DataError
from unpred.utils.options import build


@pytest.fixture(scope="module")
def world():
    return make_tiny_world(periods=("t0", "t1"))


@pytest.fixture(scope="module")
def datamodule(world):
    plain = DataConfig(stride_frames=5, batching="sample")
    dm = PredictorDataModule(world.tracks, SamplingConfig(), plain)
    dm.setup()
    return dm


def _brute_force_grid(tracks, dataset, period, vid, frame, sampling):
    """{cell: vehicle_id} of one target, straight from the table."""
    now = tracks[(tracks.dataset == dataset) & (tracks.period == period) & (tracks.frame == frame)]
    first = tracks.groupby(["dataset", "period", "vehicle_id"])["frame"].min()
    me = now[now.vehicle_id == vid].iloc[0]
    best = {}
    for row in now.itertuples():
        dl, dy = row.lane - me.lane, row.y - me.y
        if row.vehicle_id == vid or abs(dl) > 1 or abs(dy) >= sampling.grid_reach_m:
            continue
        if frame - first[(dataset, period, row.vehicle_id)] < sampling.history_frames:
            continue
        cell = int(np.floor(dy / sampling.cell_length_m + 6.5))
        key = (dl + 1) * 13 + cell
        off = abs(dy - (cell - 6) * sampling.cell_length_m)
        if key not in best or off < best[key][0]:
            best[key] = (off, row.vehicle_id)
    return {k: v for k, (_, v) in best.items()}


def test_batch_shapes_and_future_masks(datamodule):
    loader = datamodule.train_dataloader()
    batch = next(iter(loader))
    b = len(batch)
    assert b == 128
    assert batch.hist.shape == (b, 16, 2) and batch.fut.shape == (b, 25, 2)
    assert batch.fut_mask.shape == (b, 25) and batch.fut_mask.dtype == torch.bool
    assert batch.nbrs.shape == (len(batch.nbr_index), 16, 2)
    assert batch.nbr_index.max() < b * 39 and len(batch.nbr_index.unique()) == len(batch.nbr_index)
    assert torch.equal(batch.hist[:, -1], torch.zeros(b, 2))
    # Masks are a prefix of the future; what lies past a track's end is zero.
    m = batch.fut_mask
    assert torch.equal(m, torch.cummin(m.int(), dim=1).values.bool())
    assert torch.equal(batch.fut[~m], torch.zeros(int((~m).sum()), 2))
    # Cars at 12-15 m/s: a 5 Hz step is 2.4-3 m ahead.
    step = batch.hist[:, -1, 1] - batch.hist[:, -2, 1]
    assert step.min() > 2.0 and step.max() < 3.5


def test_short_futures_are_masked(datamodule, world):
    samples = datamodule.sets["train"]
    short = np.flatnonzero(samples.fut_len < 25)
    assert short.size > 0, "the tiny world has tracks that end"
    batch = samples.collate(short[:20])
    assert torch.equal(batch.fut_mask.sum(1), torch.from_numpy(samples.fut_len[short[:20]]))
    ahead = samples.index.rows_ahead(samples.target_row[short[:20]])
    assert np.array_equal(samples.fut_len[short[:20]], ahead // 2)


def test_futures_and_histories_are_the_tracks(datamodule, world):
    samples = datamodule.sets["val"]
    i = len(samples) // 2
    batch = samples.collate([i])
    idx = samples.index
    row = samples.target_row[i]
    key = idx.vkey[row]
    vid, frame = idx.vehicle_id[key], idx.frame[row]
    name = idx.group_names[idx.group[row]]
    tr = world.tracks.set_index(["dataset", "period", "vehicle_id", "frame"])
    now = tr.loc[(*name, vid, frame), ["x", "y"]].to_numpy()
    back = tr.loc[(*name, vid, frame - 30), ["x", "y"]].to_numpy()
    ahead = tr.loc[(*name, vid, frame + 10), ["x", "y"]].to_numpy()
    np.testing.assert_allclose(batch.hist[0, 0].numpy(), back - now, atol=1e-4)
    np.testing.assert_allclose(batch.fut[0, 4].numpy(), ahead - now, atol=1e-4)


def test_grid_matches_a_brute_force_search(datamodule, world):
    samples = datamodule.sets["train"]
    idx = samples.index
    s = samples.sampling
    checked = 0
    for i in np.linspace(0, len(samples) - 1, 25).astype(int):
        row = samples.target_row[i]
        name = idx.group_names[idx.group[row]]
        vid, frame = idx.vehicle_id[idx.vkey[row]], idx.frame[row]
        lo, hi = samples.nbr_ptr[i], samples.nbr_ptr[i + 1]
        got = {
            int(c): int(idx.vehicle_id[idx.vkey[r]])
            for r, c in zip(samples.nbr_row[lo:hi], samples.nbr_cell[lo:hi], strict=True)
        }
        assert got == _brute_force_grid(world.tracks, *name, vid, frame, s)
        checked += len(got)
    assert checked > 20


def test_history_reference_target_shifts_neighbours_by_their_offset(world):
    plain = DataConfig(stride_frames=5, batching="sample")  # another reference: plain batches
    own = PredictorDataModule(world.tracks, SamplingConfig(), plain)
    target = PredictorDataModule(world.tracks, SamplingConfig(history_reference="target"), plain)
    own.setup()
    target.setup()
    ids = np.arange(40)
    a, b = own.sets["train"].collate(ids), target.sets["train"].collate(ids)
    assert torch.equal(a.nbr_index, b.nbr_index) and len(a.nbr_index) > 0
    # own: a neighbour's current point is its origin; target: its offset from the target.
    assert torch.equal(a.nbrs[:, -1], torch.zeros_like(a.nbrs[:, -1]))
    shift = b.nbrs[:, -1:] - a.nbrs[:, -1:]
    torch.testing.assert_close(b.nbrs, a.nbrs + shift, atol=1e-4, rtol=0)
    assert shift[:, 0, 0].abs().max() > LANE_WIDTH / 2  # neighbours in other lanes


def test_manoeuvre_labels(datamodule, world):
    samples = datamodule.sets["test"]  # the special cars have the highest ids: test split
    idx = samples.index
    vid = idx.vehicle_id[idx.vkey[samples.target_row]]
    frame = idx.frame[samples.target_row]
    changer = vid == world.lane_change_id
    lc = world.tracks[
        (world.tracks.vehicle_id == world.lane_change_id) & (world.tracks.period == "t0")
    ]
    lc_frame = lc.frame[lc.lane.diff() > 0].iloc[0]
    near = changer & (np.abs(frame - lc_frame) < 40)
    assert near.sum() > 0 and (samples.lat[near] == LATERAL_RIGHT).all()
    assert (samples.lat[changer & (np.abs(frame - lc_frame) > 45)] == LATERAL_KEEP).all()
    assert (samples.lat[vid == world.constant_id] == LATERAL_KEEP).all()
    assert (samples.lon == 0).all(), "nobody brakes in the tiny world"


def test_brake_label_when_the_car_slows_down(world):
    tracks = world.tracks[world.tracks.period == "t0"].copy()
    car = tracks.vehicle_id == world.constant_id
    frames = tracks.loc[car, "frame"].to_numpy()
    # From frame f0 on, the constant car creeps at a tenth of its speed.
    f0 = frames[100]
    y = tracks.loc[car, "y"].to_numpy()
    slow = np.where(frames > f0, y[100] + 0.1 * (y - y[100]), y)
    tracks.loc[car, "y"] = slow
    dm = PredictorDataModule(tracks, SamplingConfig(), DataConfig(stride_frames=1))
    dm.setup()
    samples = dm.sets["test"]
    idx = samples.index
    mine = idx.vehicle_id[idx.vkey[samples.target_row]] == world.constant_id
    frame = idx.frame[samples.target_row]
    braking = mine & (frame >= f0) & (frame < f0 + 25)
    cruising = mine & (frame < f0 - 40)
    assert braking.sum() == 25 and cruising.sum() > 10
    assert (samples.lon[braking] == 1).all() and (samples.lon[cruising] == 0).all()


def test_splits_follow_the_cs_lstm_rule(datamodule, world):
    splits = vehicle_splits(world.tracks).set_index(["dataset", "period", "vehicle_id"])["split"]
    for name, samples in datamodule.sets.items():
        idx = samples.index
        keys = idx.vkey[samples.target_row]
        got = {
            splits[(*idx.group_names[idx.vehicle_group[k]], idx.vehicle_id[k])]
            for k in np.unique(keys)
        }
        assert got == {name}
    assert all(len(s) > 0 for s in datamodule.sets.values())


def test_stride_and_max_samples(world):
    dm = PredictorDataModule(
        world.tracks, SamplingConfig(), DataConfig(stride_frames=10, max_train_samples=50), seed=3
    )
    dm.setup()
    rows = dm.sets["train"].target_row
    assert len(rows) == 50 and (dm.index.frame[rows] % 10 == 0).all()


def test_bad_tracks_are_data_errors(world):
    tracks = world.tracks.drop(columns=["lane"])
    with pytest.raises(DataError, match="'lane'"):
        TrackIndex(tracks)
    gap = world.tracks.drop(index=world.tracks.index[50])
    with pytest.raises(DataError, match="not consecutive") as err:
        TrackIndex(gap)
    assert err.value.column == "frame" and err.value.row is not None
    bad = world.tracks.copy()
    bad.loc[7, "y"] = np.nan
    with pytest.raises(DataError, match="non-finite") as err:
        TrackIndex(bad, source="tracks.parquet")
    assert (err.value.file, err.value.row, err.value.column) == ("tracks.parquet", 8, "y")


def test_bad_sampling_is_a_config_error():
    with pytest.raises(ConfigError, match="history_reference='ego'"):
        build(SamplingConfig, {"history_reference": "ego"}, "predictor.sampling")
    with pytest.raises(ConfigError, match="rate_hz=3"):
        build(SamplingConfig, {"rate_hz": 3.0}, "predictor.sampling")
    with pytest.raises(ConfigError, match="predictor.sampling.grid"):
        build(SamplingConfig, {"grid": 13}, "predictor.sampling")


def test_empty_world_has_no_training_samples():
    short = pd.DataFrame(
        {
            "dataset": "tiny",
            "period": "t0",
            "vehicle_id": 1,
            "frame": np.arange(10),
            "x": 1.0,
            "y": np.arange(10.0),
            "lane": 1,
        }
    )
    with pytest.raises(ConfigError, match="no training samples"):
        PredictorDataModule(short, SamplingConfig(), DataConfig()).setup()


def test_same_split_neighbours_leave_other_splits_cells_empty(datamodule, world):
    same = PredictorDataModule(
        world.tracks, SamplingConfig(), DataConfig(stride_frames=5, neighbour_splits="same")
    )
    same.setup()
    split_of = vehicle_splits(world.tracks).set_index(["dataset", "period", "vehicle_id"])["split"]
    idx = datamodule.index
    crossing = 0
    for name in ("train", "test"):
        everyone, own = datamodule.sets[name], same.sets[name]
        assert np.array_equal(everyone.target_row, own.target_row)
        for i in range(len(everyone)):
            rows = everyone.nbr_row[everyone.nbr_ptr[i] : everyone.nbr_ptr[i + 1]]
            cells = everyone.nbr_cell[everyone.nbr_ptr[i] : everyone.nbr_ptr[i + 1]]
            keys = idx.vkey[rows]
            splits = np.array(
                [
                    split_of[(*idx.group_names[idx.vehicle_group[k]], idx.vehicle_id[k])]
                    for k in keys
                ]
            )
            kept = splits == name
            crossing += int((~kept).sum())
            # The same grid with the other splits' cars taken out, their cells left empty.
            got = slice(own.nbr_ptr[i], own.nbr_ptr[i + 1])
            assert np.array_equal(own.nbr_row[got], rows[kept])
            assert np.array_equal(own.nbr_cell[got], cells[kept])
    assert crossing > 0  # the default grids do hold cars of other splits


def test_bad_data_config_is_a_config_error():
    with pytest.raises(ConfigError, match="predictor.data.neighbour_splits='train'"):
        build(DataConfig, {"neighbour_splits": "train"}, "predictor.data")
