"""Flat arrays of a smoothed tracks table and of the lane changes built into scenarios.

:class:`Tracks` turns the sorted smoothed table into numpy columns with lookups from (group,
vehicle, frame) to rows; :class:`LaneChanges` holds the lane changes still being built, as
parallel arrays. Both are shared by the steps of :func:`unpred.data.extract.build_scenarios`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from unpred.data.smoothing import VehicleSegments, vehicle_segments

_SMOOTHED_COLUMNS = ("x", "y", "lane", "heading", "speed", "turn_rate")


@dataclass(frozen=True)
class Tracks:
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
    def build(cls, tracks: pd.DataFrame) -> Tracks:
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
class LaneChanges:
    """The lane changes being built, as parallel (N,) arrays."""

    source_row: np.ndarray
    group: np.ndarray
    ego: np.ndarray  # segment index of the ego vehicle
    lc_frame: np.ndarray
    from_lane: np.ndarray
    to_lane: np.ndarray

    def take(self, keep: np.ndarray) -> LaneChanges:
        return LaneChanges(*(getattr(self, f)[keep] for f in self.__dataclass_fields__))
