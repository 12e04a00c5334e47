"""Lane-change scenarios from a smoothed tracks table (docs/method/data.md#lane-change-scenarios).

Notation: N scenarios, K = round((before_s + after_s) / dt) action steps (70), M = 4 neighbour
slots in the order of :data:`unpred.data.scenarios.NEIGHBOUR_SLOTS`, B = round(before_s / dt)
(20). Scenario n has states x_0..x_K at frames lc_frame - B .. lc_frame - B + K of its ego.

What is built for each lane change, and the choices where the method leaves room:
- Window: the ego must exist on every frame of it, else the lane change is excluded.
- Neighbours (:mod:`unpred.data.neighbours`): the nearest vehicles ahead and behind in the
  origin and the target lane, from positions at lc_frame, replayed over the window and masked
  where they have no row.
- Centrelines (:mod:`unpred.data.centrelines`): least-squares lines through the positions of
  all vehicles (the ego included) labelled in the lane at any frame of the period, within
  ``centreline_band_m`` of y_ego(lc_frame); a lane change with an undetermined line is
  excluded ("missing lane line").
- Lane width w (:func:`unpred.data.centrelines.lane_width`): the perpendicular distance between
  the two lines at the ego's y, averaged over x_0..x_K.
- Desired speed v_d: mean neighbour speed over all present (slot, step) samples of the window;
  with no neighbour at all, the mean of the ego's own action speeds.
- Everything is translated so that the ego's x_0 is (0, 0); ``offset`` keeps the translation
  and the lines are given in the translated frame.

Counts go to the data report under stage ``scenarios``: ``lane_changes`` (input rows),
``window_outside_track``, ``missing_lane_line`` (excluded), ``missing_<slot>`` per empty
neighbour slot, ``desired_speed_from_ego`` and ``kept`` (the sizes of the batches give the
split of the kept ones).
"""

from __future__ import annotations

import logging

import numpy as np
import pandas as pd
import torch

from unpred.data.centrelines import LineIndex, lane_width
from unpred.data.lane_changes import LANE_CHANGE_COLUMNS
from unpred.data.neighbours import find_neighbours, neighbour_arrays
from unpred.data.report import DataReport
from unpred.data.scenarios import NEIGHBOUR_SLOTS, ScenarioBatch
from unpred.data.splits import SPLITS, split_of_ids
from unpred.data.track_arrays import LaneChanges, Tracks
from unpred.data.tracks import DT
from unpred.utils.errors import ConfigError, DataError

log = logging.getLogger(__name__)

STAGE = "scenarios"


def build_scenarios(
    tracks_smoothed: pd.DataFrame,
    lane_changes: pd.DataFrame,
    *,
    before_s: float = 2.0,
    after_s: float = 5.0,
    centreline_band_m: float = 100.0,
    split_fractions: tuple[float, float] = (0.7, 0.8),
    report: DataReport,
) -> dict[str, ScenarioBatch]:
    """One :class:`ScenarioBatch` per split ("train", "val", "test"; possibly empty).

    ``tracks_smoothed`` is the output of :func:`unpred.data.smoothing.smooth_tracks`;
    ``lane_changes`` that of :func:`unpred.data.lane_changes.find_lane_changes` on it. A lane
    change is in the split of its ego vehicle (:mod:`unpred.data.splits`, max id of its period).
    """
    before, horizon = _window_steps(before_s, after_s)
    if not centreline_band_m > 0:
        raise ConfigError(f"centreline_band_m must be > 0, got {centreline_band_m}")
    tracks = Tracks.build(tracks_smoothed)
    changes = _lane_change_arrays(lane_changes, tracks)
    report.count(STAGE, "lane_changes", len(changes.lc_frame))

    start = changes.lc_frame - before
    _, inside = tracks.rows(changes.ego, start[:, None] + np.array([0, horizon]))
    changes = _drop(changes, inside.all(axis=1), "window_outside_track", report)
    _check_lanes(changes, tracks)

    y_lc = tracks.y[tracks.rows(changes.ego, changes.lc_frame[:, None])[0][:, 0]]
    lines = LineIndex.build(tracks)
    origin_line = lines.fit(changes.group, changes.from_lane, y_lc, centreline_band_m)
    target_line = lines.fit(changes.group, changes.to_lane, y_lc, centreline_band_m)
    fitted = np.isfinite(origin_line).all(axis=1) & np.isfinite(target_line).all(axis=1)
    changes = _drop(changes, fitted, "missing_lane_line", report)
    origin_line, target_line = origin_line[fitted], target_line[fitted]

    frames = (changes.lc_frame - before)[:, None] + np.arange(horizon + 1)
    arrays = _ego_arrays(tracks, changes, frames)
    neighbours = find_neighbours(tracks, changes)
    _count_missing_neighbours(neighbours, report)
    arrays.update(neighbour_arrays(tracks, neighbours, frames))
    arrays["desired_speed"] = _desired_speed(arrays, report)
    arrays["lane_width"] = lane_width(origin_line, target_line, arrays["ego_states"][:, :, 1])
    _translate(arrays, origin_line, target_line)

    split = _splits(tracks, changes, split_fractions)
    report.count(STAGE, "kept", len(split))
    groups = tracks.segments.groups
    dataset = np.array([groups[g][0] for g in changes.group], dtype=object)
    period = np.array([groups[g][1] for g in changes.group], dtype=object)
    batches = {}
    for name in SPLITS:
        batches[name] = _to_batch(arrays, split == name, dataset, period, name)
    log.info("%d scenarios: %s", len(split), ", ".join(f"{k} {len(b)}" for k, b in batches.items()))
    return batches


def _window_steps(before_s: float, after_s: float) -> tuple[int, int]:
    """(B, K): steps before the lane change and total action steps of the window."""
    before = int(round(before_s / DT))
    horizon = int(round((before_s + after_s) / DT))
    if before < 1 or horizon - before < 1:
        raise ConfigError(
            f"the window needs at least one step before and after the lane change, got "
            f"before_s={before_s}, after_s={after_s}"
        )
    return before, horizon


def _lane_change_arrays(lane_changes: pd.DataFrame, tracks: Tracks) -> LaneChanges:
    """Parallel arrays of the lane changes; each ego must be a vehicle of ``tracks``."""
    source = "lane changes table"
    missing = [c for c in LANE_CHANGE_COLUMNS if c not in lane_changes.columns]
    if missing:
        raise DataError(f"missing column(s) {missing}", file=source)
    group_index = {pair: i for i, pair in enumerate(tracks.segments.groups)}
    pairs = zip(
        lane_changes["dataset"].astype(str), lane_changes["period"].astype(str), strict=True
    )
    group = np.array([group_index.get(pair, -1) for pair in pairs], dtype=np.int64)
    vid = lane_changes["vehicle_id"].to_numpy(dtype=np.int64)
    ego = np.where(group >= 0, tracks.find_vehicle(np.maximum(group, 0), vid), -1)
    bad = np.flatnonzero(ego < 0)
    if bad.size:
        row = lane_changes.index.tolist()[bad[0]]
        raise DataError(
            f"vehicle {vid[bad[0]]} of {lane_changes['dataset'].iloc[bad[0]]}/"
            f"{lane_changes['period'].iloc[bad[0]]} is not in the tracks table",
            file=source,
            row=row,
            column="vehicle_id",
        )
    return LaneChanges(
        source_row=lane_changes.index.to_numpy(),
        group=group,
        ego=ego,
        lc_frame=lane_changes["lc_frame"].to_numpy(dtype=np.int64),
        from_lane=lane_changes["from_lane"].to_numpy(dtype=np.int64),
        to_lane=lane_changes["to_lane"].to_numpy(dtype=np.int64),
    )


def _drop(changes: LaneChanges, keep: np.ndarray, reason: str, report: DataReport) -> LaneChanges:
    report.count(STAGE, reason, int((~keep).sum()))
    return changes.take(keep)


def _check_lanes(changes: LaneChanges, tracks: Tracks) -> None:
    """The ego's labels at lc_frame - 1 and lc_frame must be from_lane and to_lane."""
    rows, _ = tracks.rows(changes.ego, changes.lc_frame[:, None] + np.array([-1, 0]))
    for column, lanes, k in (("from_lane", changes.from_lane, 0), ("to_lane", changes.to_lane, 1)):
        bad = np.flatnonzero(tracks.lane[rows[:, k]] != lanes)
        if bad.size:
            i = bad[0]
            raise DataError(
                f"{column} {lanes[i]} disagrees with the tracks, where vehicle "
                f"{tracks.seg_vid[changes.ego[i]]} is in lane {tracks.lane[rows[i, k]]} at frame "
                f"{changes.lc_frame[i] - 1 + k}",
                file="lane changes table",
                row=changes.source_row.tolist()[i],
                column=column,
            )


def _ego_arrays(tracks: Tracks, changes: LaneChanges, frames: np.ndarray) -> dict:
    """ego_states (N, K+1, 3) and ego_actions (N, K, 2) in the tracks frame, plus ids/frames."""
    rows, _ = tracks.rows(changes.ego, frames)
    states = np.stack([tracks.x[rows], tracks.y[rows], tracks.heading[rows]], axis=-1)
    actions = np.stack([tracks.speed[rows[:, :-1]], tracks.turn_rate[rows[:, :-1]]], axis=-1)
    direction = np.where(changes.to_lane > changes.from_lane, 1, -1).astype(np.int64)
    return {
        "ego_states": states.reshape(len(rows), frames.shape[1], 3),
        "ego_actions": actions.reshape(len(rows), frames.shape[1] - 1, 2),
        "ego_ids": tracks.seg_vid[changes.ego],
        "start_frame": frames[:, 0].copy(),
        "lc_frame": changes.lc_frame.copy(),
        "direction": direction,
    }


def _count_missing_neighbours(neighbours: np.ndarray, report: DataReport) -> None:
    """Count the empty slots of ``neighbours`` (N, M), one count per slot."""
    for slot, name in enumerate(NEIGHBOUR_SLOTS):
        report.count(STAGE, f"missing_{name}", int((neighbours[:, slot] < 0).sum()))


def _desired_speed(arrays: dict, report: DataReport) -> np.ndarray:
    """(N,) mean neighbour speed over present samples; the ego's mean speed without any."""
    mask = arrays["neighbour_mask"]
    samples = mask.sum(axis=(1, 2))
    total = (arrays["neighbour_speed"] * mask).sum(axis=(1, 2))
    own = arrays["ego_actions"][:, :, 0].mean(axis=1)
    report.count(STAGE, "desired_speed_from_ego", int((samples == 0).sum()))
    return np.where(samples > 0, total / np.maximum(samples, 1), own)


def _translate(arrays: dict, origin: np.ndarray, target: np.ndarray) -> None:
    """Move the ego's x_0 to (0, 0): positions, masked neighbours and lines; store ``offset``."""
    offset = arrays["ego_states"][:, 0, :2].copy()
    arrays["offset"] = offset
    arrays["ego_states"][:, :, :2] -= offset[:, None, :]
    mask = arrays["neighbour_mask"][..., None]
    arrays["neighbour_pos"] = np.where(mask, arrays["neighbour_pos"] - offset[:, None, None], 0.0)
    # x = a + b y in the old frame is x' = (a + b oy - ox) + b y' in the new one.
    for name, line in (("origin_line", origin), ("target_line", target)):
        a = line[:, 0] + line[:, 1] * offset[:, 1] - offset[:, 0]
        arrays[name] = np.stack([a, line[:, 1]], axis=1)


def _splits(tracks: Tracks, changes: LaneChanges, fractions: tuple[float, float]) -> np.ndarray:
    """(N,) split name of each lane change: that of its ego within its period file."""
    train, val = fractions
    if not 0.0 < train <= val <= 1.0:
        raise ConfigError(f"split fractions must satisfy 0 < train <= val <= 1, got {fractions}")
    seg_group = tracks.seg_group
    max_id = np.full(len(tracks.segments.groups), np.iinfo(np.int64).min)
    np.maximum.at(max_id, seg_group, tracks.seg_vid)
    return split_of_ids(tracks.seg_vid[changes.ego], max_id[changes.group], train, val)


def _to_batch(
    arrays: dict, pick: np.ndarray, dataset: np.ndarray, period: np.ndarray, split: str
) -> ScenarioBatch:
    tensors = {k: torch.from_numpy(np.ascontiguousarray(v[pick])) for k, v in arrays.items()}
    tensors["z"] = torch.zeros(tensors["neighbour_speed"].shape, dtype=torch.float64)
    return ScenarioBatch(
        **tensors, dataset=list(dataset[pick]), period=list(period[pick]), split=split
    )
