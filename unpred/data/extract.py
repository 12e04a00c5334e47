"""Lane-change scenarios from a smoothed tracks table (SPEC 2.3).

Notation: N scenarios, K = round((before_s + after_s) / dt) action steps (70), M = 4 neighbour
slots in the order of :data:`unpred.data.scenarios.NEIGHBOUR_SLOTS`, B = round(before_s / dt)
(20). Scenario n has states x_0..x_K at frames lc_frame - B .. lc_frame - B + K of its ego.

What is built for each lane change, and the choices where the SPEC leaves room:
- Window: the ego must exist on every frame of it, else the lane change is excluded.
- Neighbours, from positions at lc_frame: origin-lane preceding/following are the nearest
  vehicles ahead/behind (by y) among those labelled in ``from_lane`` at lc_frame - 1 (the last
  frame before crossing) that still exist at lc_frame; target-lane preceding/following are the
  nearest ahead/behind among those labelled in ``to_lane`` at lc_frame. "Ahead" is y strictly
  greater than the ego's; a vehicle level with the ego counts as following. Their recorded
  positions and speeds are replayed over the window; steps where a neighbour has no row are
  masked (position and speed 0 there).
- Centrelines: least-squares line x = a + b y through the positions of all vehicles (the ego
  included) labelled in the lane at any frame of the period, with |y - y_ego(lc_frame)| <= band.
  Fewer than ``MIN_LINE_POINTS`` points, or points that do not spread in y, exclude the lane
  change ("missing lane line").
- Lane width w: at each state's y, the lateral gap between the two lines times the cosine of
  their mean angle to the y axis (the perpendicular distance for parallel lines), averaged
  over x_0..x_K.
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
from dataclasses import dataclass

import numpy as np
import pandas as pd
import torch

from unpred.data.lane_changes import LANE_CHANGE_COLUMNS
from unpred.data.report import DataReport
from unpred.data.scenarios import NEIGHBOUR_SLOTS, ScenarioBatch
from unpred.data.smoothing import VehicleSegments, vehicle_segments
from unpred.data.splits import SPLITS, split_of_ids
from unpred.data.tracks import DT
from unpred.utils.errors import ConfigError, DataError

log = logging.getLogger(__name__)

STAGE = "scenarios"
MIN_LINE_POINTS = 20
"""Fewest points a centreline fit may rest on."""
MIN_LINE_SPREAD_M2 = 1e-6
"""Smallest variance of y (m^2) for which a line x = a + b y is determined."""
_SMOOTHED_COLUMNS = ("x", "y", "lane", "heading", "speed", "turn_rate")


@dataclass(frozen=True)
class _Tracks:
    """Flat arrays of a sorted smoothed table and lookups from (group, vehicle, frame) to rows."""

    segments: VehicleSegments
    x: np.ndarray
    y: np.ndarray
    lane: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    turn_rate: np.ndarray
    frame: np.ndarray
    vehicle: np.ndarray  # (n,) segment index of each row
    seg_first: np.ndarray  # (V,) first frame of each vehicle
    seg_vid: np.ndarray  # (V,) vehicle id of each vehicle

    @classmethod
    def build(cls, tracks: pd.DataFrame) -> _Tracks:
        segments = vehicle_segments(tracks, columns=_SMOOTHED_COLUMNS)
        t = segments.table
        frame = t["frame"].to_numpy(dtype=np.int64)
        vid = t["vehicle_id"].to_numpy(dtype=np.int64)
        return cls(
            segments=segments,
            x=t["x"].to_numpy(dtype=np.float64),
            y=t["y"].to_numpy(dtype=np.float64),
            lane=t["lane"].to_numpy(dtype=np.int64),
            heading=t["heading"].to_numpy(dtype=np.float64),
            speed=t["speed"].to_numpy(dtype=np.float64),
            turn_rate=t["turn_rate"].to_numpy(dtype=np.float64),
            frame=frame,
            vehicle=segments.vehicle_of_row(),
            seg_first=frame[segments.starts],
            seg_vid=vid[segments.starts],
        )

    @property
    def seg_group(self) -> np.ndarray:
        return self.segments.group[self.segments.starts]

    def find_vehicle(self, group: np.ndarray, vid: np.ndarray) -> np.ndarray:
        """Segment index of each (group, vehicle id), -1 where there is none."""
        if self.seg_vid.size == 0:
            return np.full(len(vid), -1, dtype=np.int64)
        # Segments are sorted by (group, id), so a combined key is sorted too.
        lo = int(self.seg_vid.min())
        span = int(self.seg_vid.max()) - lo + 1
        keys = self.seg_group * span + (self.seg_vid - lo)
        query = group * span + (vid - lo)
        pos = np.clip(np.searchsorted(keys, query), 0, len(keys) - 1)
        found = (keys[pos] == query) & (vid >= lo) & (vid - lo < span)
        return np.where(found, pos, -1)

    def rows(self, seg: np.ndarray, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows of vehicles ``seg`` (...,) at ``frames`` (..., T): (rows, present), both (..., T).

        ``seg`` may be -1 (no vehicle: nothing present); absent rows point at row 0.
        """
        safe = np.maximum(seg, 0)[..., None]
        local = frames - self.seg_first[safe]
        present = (seg[..., None] >= 0) & (local >= 0) & (local < self.segments.lengths[safe])
        rows = np.where(present, self.segments.starts[safe] + local, 0)
        return rows, present


@dataclass(frozen=True)
class _LaneChanges:
    """The lane changes being built, as parallel (N,) arrays."""

    source_row: np.ndarray
    group: np.ndarray
    ego: np.ndarray  # segment index of the ego vehicle
    lc_frame: np.ndarray
    from_lane: np.ndarray
    to_lane: np.ndarray

    def take(self, keep: np.ndarray) -> _LaneChanges:
        return _LaneChanges(*(getattr(self, f)[keep] for f in self.__dataclass_fields__))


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
    tracks = _Tracks.build(tracks_smoothed)
    changes = _lane_change_arrays(lane_changes, tracks)
    report.count(STAGE, "lane_changes", len(changes.lc_frame))

    start = changes.lc_frame - before
    _, inside = tracks.rows(changes.ego, start[:, None] + np.array([0, horizon]))
    changes = _drop(changes, inside.all(axis=1), "window_outside_track", report)
    _check_lanes(changes, tracks)

    y_lc = tracks.y[tracks.rows(changes.ego, changes.lc_frame[:, None])[0][:, 0]]
    lines = _LineIndex.build(tracks)
    origin_line = lines.fit(changes.group, changes.from_lane, y_lc, centreline_band_m)
    target_line = lines.fit(changes.group, changes.to_lane, y_lc, centreline_band_m)
    fitted = np.isfinite(origin_line).all(axis=1) & np.isfinite(target_line).all(axis=1)
    changes = _drop(changes, fitted, "missing_lane_line", report)
    origin_line, target_line = origin_line[fitted], target_line[fitted]

    frames = (changes.lc_frame - before)[:, None] + np.arange(horizon + 1)
    arrays = _ego_arrays(tracks, changes, frames)
    arrays.update(_neighbour_arrays(tracks, changes, frames, report))
    arrays["desired_speed"] = _desired_speed(arrays, report)
    arrays["lane_width"] = _lane_width(origin_line, target_line, arrays["ego_states"][:, :, 1])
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


def _lane_change_arrays(lane_changes: pd.DataFrame, tracks: _Tracks) -> _LaneChanges:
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
    return _LaneChanges(
        source_row=lane_changes.index.to_numpy(),
        group=group,
        ego=ego,
        lc_frame=lane_changes["lc_frame"].to_numpy(dtype=np.int64),
        from_lane=lane_changes["from_lane"].to_numpy(dtype=np.int64),
        to_lane=lane_changes["to_lane"].to_numpy(dtype=np.int64),
    )


def _drop(changes: _LaneChanges, keep: np.ndarray, reason: str, report: DataReport):
    report.count(STAGE, reason, int((~keep).sum()))
    return changes.take(keep)


def _check_lanes(changes: _LaneChanges, tracks: _Tracks) -> None:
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


@dataclass(frozen=True)
class _LineBlock:
    """One (group, lane)'s points sorted by y, centred on their mean, with prefix sums."""

    y: np.ndarray  # (P,) y - mean_y, sorted
    mean_y: float
    mean_x: float
    prefix: np.ndarray  # (P + 1, 5) prefix sums of 1, y, x, y^2, x y (centred)


@dataclass(frozen=True)
class _LineIndex:
    """Band-limited least-squares lines x = a + b y of every (group, lane).

    Each block's points are sorted by y once; the normal equations of any band then come from
    two binary searches into the prefix sums. Centring keeps the sums small, so the differences
    of prefix sums lose little precision.
    """

    lane_lo: int
    lanes: int
    blocks: dict[int, _LineBlock]

    @classmethod
    def build(cls, tracks: _Tracks) -> _LineIndex:
        lane_lo = int(tracks.lane.min(initial=0))
        lanes = int(tracks.lane.max(initial=0)) - lane_lo + 1
        block = tracks.segments.group * lanes + (tracks.lane - lane_lo)
        # Group rows by block (a radix sort when the codes are small), then sort each by y:
        # far faster than one lexsort with a float key.
        small = block.max(initial=0) < np.iinfo(np.int16).max
        order = np.argsort(block.astype(np.int16) if small else block, kind="stable")
        edges = np.flatnonzero(np.diff(block[order])) + 1
        blocks = {}
        for rows in np.split(order, edges) if len(order) else []:
            rows = rows[np.argsort(tracks.y[rows])]
            y, x = tracks.y[rows], tracks.x[rows]
            mean_y, mean_x = float(y.mean()), float(x.mean())
            y, x = y - mean_y, x - mean_x
            prefix = np.zeros((len(rows) + 1, 5))
            prefix[1:] = np.cumsum(np.stack([np.ones_like(y), y, x, y * y, x * y], 1), 0)
            blocks[int(block[rows[0]])] = _LineBlock(y, mean_y, mean_x, prefix)
        return cls(lane_lo, lanes, blocks)

    def fit(
        self, group: np.ndarray, lane: np.ndarray, y_centre: np.ndarray, band: float
    ) -> np.ndarray:
        """(N, 2) (a, b) of x = a + b y within y_centre +- band; NaN where undetermined."""
        lines = np.full((len(group), 2), np.nan)
        query_block = group * self.lanes + (lane - self.lane_lo)
        for code in np.unique(query_block).tolist():
            block = self.blocks.get(code)
            if block is None:
                continue
            queries = np.flatnonzero(query_block == code)
            centre = y_centre[queries] - block.mean_y
            lo = np.searchsorted(block.y, centre - band, side="left")
            hi = np.searchsorted(block.y, centre + band, side="right")
            n, sy, sx, syy, sxy = (block.prefix[hi] - block.prefix[lo]).T
            spread = n * syy - sy * sy
            ok = (n >= MIN_LINE_POINTS) & (spread > MIN_LINE_SPREAD_M2 * n * n)
            slope = np.where(ok, n * sxy - sy * sx, np.nan) / np.where(ok, spread, 1.0)
            intercept = (sx - slope * sy) / np.maximum(n, 1)
            # Back from centred coordinates: x - mean_x = intercept + slope (y - mean_y).
            lines[queries, 0] = block.mean_x + intercept - slope * block.mean_y
            lines[queries, 1] = slope
        return lines


def _ego_arrays(tracks: _Tracks, changes: _LaneChanges, frames: np.ndarray) -> dict:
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


def _neighbour_arrays(
    tracks: _Tracks, changes: _LaneChanges, frames: np.ndarray, report: DataReport
) -> dict:
    """neighbour_pos (N, M, K+1, 2), _speed and _mask (N, M, K+1), _ids (N, M)."""
    ego_y = tracks.y[tracks.rows(changes.ego, changes.lc_frame[:, None])[0][:, 0]]
    index = _FrameLaneIndex.build(tracks)
    origin = index.candidates(tracks, changes, changes.lc_frame - 1, changes.from_lane, ego_y)
    target = index.candidates(tracks, changes, changes.lc_frame, changes.to_lane, ego_y)
    seg = np.stack(
        [
            _nearest(*origin, len(ego_y), True),
            _nearest(*origin, len(ego_y), False),
            _nearest(*target, len(ego_y), True),
            _nearest(*target, len(ego_y), False),
        ],
        axis=1,
    )  # (N, M) in NEIGHBOUR_SLOTS order
    for slot, name in enumerate(NEIGHBOUR_SLOTS):
        report.count(STAGE, f"missing_{name}", int((seg[:, slot] < 0).sum()))
    rows, present = tracks.rows(
        seg, np.broadcast_to(frames[:, None, :], (*seg.shape, frames.shape[1]))
    )
    pos = np.stack([tracks.x[rows], tracks.y[rows]], axis=-1) * present[..., None]
    speed = tracks.speed[rows] * present
    ids = np.where(seg >= 0, tracks.seg_vid[np.maximum(seg, 0)], -1)
    return {
        "neighbour_pos": pos,
        "neighbour_speed": speed,
        "neighbour_mask": present,
        "neighbour_ids": ids.astype(np.int64),
    }


@dataclass(frozen=True)
class _FrameLaneIndex:
    """Rows sorted by (group, frame, lane), to list who is in a lane at a frame."""

    order: np.ndarray
    sorted_key: np.ndarray
    lane_lo: int
    lanes: int
    frame_lo: int
    frames: int

    @classmethod
    def build(cls, tracks: _Tracks) -> _FrameLaneIndex:
        lane_lo = int(tracks.lane.min(initial=0))
        frame_lo = int(tracks.frame.min(initial=0))
        index = cls(
            order=np.zeros(0, dtype=np.int64),
            sorted_key=np.zeros(0, dtype=np.int64),
            lane_lo=lane_lo,
            lanes=int(tracks.lane.max(initial=0)) - lane_lo + 1,
            frame_lo=frame_lo,
            frames=int(tracks.frame.max(initial=0)) - frame_lo + 1,
        )
        row_key = index.key(tracks.segments.group, tracks.frame, tracks.lane)
        order = np.argsort(row_key, kind="stable")
        return cls(order, row_key[order], lane_lo, index.lanes, frame_lo, index.frames)

    def key(self, group: np.ndarray, frame: np.ndarray, lane: np.ndarray) -> np.ndarray:
        return (group * self.frames + (frame - self.frame_lo)) * self.lanes + (lane - self.lane_lo)

    def candidates(
        self,
        tracks: _Tracks,
        changes: _LaneChanges,
        label_frame: np.ndarray,
        lane: np.ndarray,
        ego_y: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vehicles labelled ``lane`` at ``label_frame``, not the ego, and their y at lc_frame.

        Returns flat (query, dy, segment) arrays, dy = y(lc_frame) - ego y(lc_frame); candidates
        without a row at lc_frame are left out.
        """
        query_key = self.key(changes.group, label_frame, lane)
        lo = np.searchsorted(self.sorted_key, query_key, side="left")
        hi = np.searchsorted(self.sorted_key, query_key, side="right")
        count = hi - lo
        query = np.repeat(np.arange(len(lo)), count)
        # Concatenate the ranges lo[q]:hi[q] without a Python loop.
        first = np.repeat(lo - np.concatenate([[0], np.cumsum(count)[:-1]]), count)
        cand_row = self.order[first + np.arange(count.sum())]
        cand_seg = tracks.vehicle[cand_row]
        at_lc, present = tracks.rows(cand_seg, changes.lc_frame[query, None])
        keep = present[:, 0] & (cand_seg != changes.ego[query])
        dy = tracks.y[at_lc[:, 0]] - ego_y[query]
        return query[keep], dy[keep], cand_seg[keep]


def _nearest(
    query: np.ndarray, dy: np.ndarray, seg: np.ndarray, n_queries: int, ahead: bool
) -> np.ndarray:
    """(n_queries,) segment of the nearest candidate ahead (dy > 0) or behind, -1 if none."""
    side = dy > 0 if ahead else dy <= 0
    q, d, s = query[side], np.abs(dy[side]), seg[side]
    order = np.lexsort((d, q))
    q, s = q[order], s[order]
    first = np.flatnonzero(np.concatenate([[True], q[1:] != q[:-1]])) if q.size else q
    out = np.full(n_queries, -1, dtype=np.int64)
    out[q[first]] = s[first]
    return out


def _desired_speed(arrays: dict, report: DataReport) -> np.ndarray:
    """(N,) mean neighbour speed over present samples; the ego's mean speed without any."""
    mask = arrays["neighbour_mask"]
    samples = mask.sum(axis=(1, 2))
    total = (arrays["neighbour_speed"] * mask).sum(axis=(1, 2))
    own = arrays["ego_actions"][:, :, 0].mean(axis=1)
    report.count(STAGE, "desired_speed_from_ego", int((samples == 0).sum()))
    return np.where(samples > 0, total / np.maximum(samples, 1), own)


def _lane_width(origin: np.ndarray, target: np.ndarray, ego_y: np.ndarray) -> np.ndarray:
    """(N,) w from lines (N, 2) and the ego's y (N, K+1); any common frame gives the same w."""
    gap = (target[:, :1] - origin[:, :1]) + (target[:, 1:] - origin[:, 1:]) * ego_y
    mean_slope = 0.5 * (target[:, 1:] + origin[:, 1:])
    return (np.abs(gap) / np.sqrt(1.0 + mean_slope**2)).mean(axis=1)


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


def _splits(tracks: _Tracks, changes: _LaneChanges, fractions: tuple[float, float]) -> np.ndarray:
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
