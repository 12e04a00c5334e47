"""The four neighbours of each lane change and their replayed tracks (docs/method/data.md).

M = 4 slots in the order of :data:`unpred.data.scenarios.NEIGHBOUR_SLOTS`, chosen from
positions at lc_frame: origin-lane preceding/following are the nearest vehicles ahead/behind
(by y) among those labelled in ``from_lane`` at lc_frame - 1 (the last frame before crossing)
that still exist at lc_frame; target-lane preceding/following are the nearest ahead/behind
among those labelled in ``to_lane`` at lc_frame. "Ahead" is y strictly greater than the ego's;
a vehicle level with the ego counts as following. Their recorded positions and speeds are
replayed over the window; steps where a neighbour has no row are masked (position and speed 0
there).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from unpred.data.track_arrays import LaneChanges, Tracks


def find_neighbours(tracks: Tracks, changes: LaneChanges) -> np.ndarray:
    """(N, M) segment of each lane change's neighbour per slot, -1 where the slot is empty."""
    ego_y = tracks.y[tracks.rows(changes.ego, changes.lc_frame[:, None])[0][:, 0]]
    index = _FrameLaneIndex.build(tracks)
    origin = index.candidates(tracks, changes, changes.lc_frame - 1, changes.from_lane, ego_y)
    target = index.candidates(tracks, changes, changes.lc_frame, changes.to_lane, ego_y)
    return np.stack(
        [
            _nearest(*origin, len(ego_y), True),
            _nearest(*origin, len(ego_y), False),
            _nearest(*target, len(ego_y), True),
            _nearest(*target, len(ego_y), False),
        ],
        axis=1,
    )  # (N, M) in NEIGHBOUR_SLOTS order


def neighbour_arrays(tracks: Tracks, neighbours: np.ndarray, frames: np.ndarray) -> dict:
    """neighbour_pos (N, M, K+1, 2), _speed and _mask (N, M, K+1), _ids (N, M).

    ``neighbours`` (N, M) is :func:`find_neighbours`'s answer, ``frames`` (N, K+1) the window.
    """
    rows, present = tracks.rows(
        neighbours, np.broadcast_to(frames[:, None, :], (*neighbours.shape, frames.shape[1]))
    )
    pos = np.stack([tracks.x[rows], tracks.y[rows]], axis=-1) * present[..., None]
    speed = tracks.speed[rows] * present
    ids = np.where(neighbours >= 0, tracks.seg_vid[np.maximum(neighbours, 0)], -1)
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
    def build(cls, tracks: Tracks) -> _FrameLaneIndex:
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
        tracks: Tracks,
        changes: LaneChanges,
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
