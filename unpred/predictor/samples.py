"""Predictor samples from the canonical tracks table (docs/method/predictor.md).

Notation: R rows of the tracks table, Q queries (a target vehicle at one frame), E neighbours
of all queries together, T = 16 history points, F = 25 future points, s = 2 frames between
points (5 Hz from 10 Hz), G = 3 x 13 grid cells.

A sample is a target vehicle at its current frame t with a full 3 s history (frames t - 30,
t - 28, ..., t), at least one future point (t + 2) and its grid neighbours at t: every vehicle
of the same (dataset, period) in the lane left of, the lane of, or the lane right of the
target (by lane label, 1 = leftmost) within +-6 cells (+-27.43 m) longitudinally, whose own
history is full (a neighbour without one is left out, as in the reference implementation).
Two vehicles in one cell: the one nearer to the cell centre is kept.

Histories are offsets from a reference point:
- ``history_reference: own`` (default): every vehicle's history is relative to its own
  current position, so the encoding of a (vehicle, frame) history does not depend on which
  target's grid it sits in and is computed once when many queries share it
  (docs/method/unpredictability.md); the neighbour's place relative to the target is carried by its
  grid cell.
- ``history_reference: target``: neighbours relative to the target's current position, as in
  the reference implementation; a neighbour's encoding is then specific to each target.
Futures are always relative to the target's current position.

By default neighbours come from the whole period file whatever their split: the split decides
which targets are trained and tested on, not which cars are on the road around them. A test
target is thus never a training target, although its neighbours may be. The reference code
keeps only the split's own tracks (its training set holds the training vehicles alone, so a
neighbour of another split has no history and its cell stays empty): ``build_sample_set`` with
``neighbour_vehicles`` (``predictor.data.neighbour_splits: same``).
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
import pandas as pd
import torch

from unpred.data.splits import vehicle_splits
from unpred.data.tracks import DT
from unpred.utils.errors import ConfigError, DataError

log = logging.getLogger(__name__)

HISTORY_REFERENCES = ("own", "target")
LATERAL_KEEP, LATERAL_LEFT, LATERAL_RIGHT = 0, 1, 2
LONGITUDINAL_NORMAL, LONGITUDINAL_BRAKE = 0, 1
_NEEDED_COLUMNS = ("dataset", "period", "vehicle_id", "frame", "x", "y", "lane")


@dataclass(frozen=True)
class SamplingConfig:
    """What a sample is; stored in every checkpoint and checked against the config on reuse."""

    history_s: float = 3.0  # history length, including the current point
    future_s: float = 5.0  # prediction horizon
    rate_hz: float = 5.0  # rate of history and future points
    grid_lanes: int = 3  # left, own, right lane
    grid_cells: int = 13  # longitudinal cells
    cell_length_m: float = 4.572  # 15 ft
    history_reference: str = "own"  # "own" or "target" (module docstring)
    lateral_window_s: float = 4.0  # lane label this far ahead/behind gives the lateral manoeuvre
    brake_ratio: float = 0.8  # "brake" when future mean speed < ratio * past mean speed

    def __post_init__(self) -> None:
        if self.history_reference not in HISTORY_REFERENCES:
            raise ConfigError(
                f"predictor.sampling.history_reference={self.history_reference!r}; "
                f"expected one of {HISTORY_REFERENCES}"
            )
        step = 1.0 / (self.rate_hz * DT)
        if self.rate_hz <= 0 or abs(step - round(step)) > 1e-9:
            raise ConfigError(
                f"predictor.sampling.rate_hz={self.rate_hz}: must divide the {1 / DT:g} Hz tracks"
            )
        for name in ("history_s", "future_s"):
            points = getattr(self, name) * self.rate_hz
            if points < 1 or abs(points - round(points)) > 1e-9:
                raise ConfigError(
                    f"predictor.sampling.{name}={getattr(self, name)}: must be a positive "
                    f"multiple of 1 / rate_hz = {1 / self.rate_hz:g} s"
                )
        if self.grid_lanes != 3 or self.grid_cells % 2 != 1 or self.cell_length_m <= 0:
            raise ConfigError(
                f"predictor.sampling: grid {self.grid_cells} x {self.grid_lanes} cells of "
                f"{self.cell_length_m} m; need 3 lanes, an odd number of cells, a positive length"
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def frame_step(self) -> int:
        """Frames between two history/future points (2 at 5 Hz)."""
        return round(1.0 / (self.rate_hz * DT))

    @property
    def history_len(self) -> int:
        """T, history points including the current one (16)."""
        return round(self.history_s * self.rate_hz) + 1

    @property
    def future_len(self) -> int:
        """F, future points (25)."""
        return round(self.future_s * self.rate_hz)

    @property
    def history_frames(self) -> int:
        """Frames a full history reaches back (30)."""
        return (self.history_len - 1) * self.frame_step

    @property
    def grid_reach_m(self) -> float:
        """Largest |dy| of a grid neighbour: half the cells either side (27.43 m)."""
        return (self.grid_cells - 1) / 2 * self.cell_length_m

    def history_offsets(self) -> np.ndarray:
        """Row offsets of the history points, oldest first: ``(T,)`` = -30, -28, ..., 0."""
        return np.arange(-self.history_frames, 1, self.frame_step)

    def future_offsets(self) -> np.ndarray:
        """Row offsets of the future points: ``(F,)`` = 2, 4, ..., 50."""
        return np.arange(1, self.future_len + 1) * self.frame_step


class TrackIndex:
    """Row arrays of a tracks table sorted by (dataset, period, vehicle, frame), and lookups.

    Because the frames of a vehicle are consecutive (canonical table), the row of vehicle ``v``
    at frame ``f`` is ``first_row[v] + f - first_frame[v]``; offsets along a track are offsets
    in rows.
    """

    def __init__(self, tracks: pd.DataFrame, source: str = "tracks table") -> None:
        missing = [c for c in _NEEDED_COLUMNS if c not in tracks.columns]
        if missing:
            raise DataError(f"missing column(s) {missing}", file=source, column=missing[0])
        if tracks.empty:
            raise DataError("no rows", file=source)
        df = tracks.loc[:, list(_NEEDED_COLUMNS)]
        for column in ("x", "y"):
            bad = np.flatnonzero(~np.isfinite(df[column].to_numpy(dtype=np.float64)))
            if bad.size:
                raise DataError(
                    f"non-finite position {df[column].iloc[bad[0]]!r}",
                    file=source,
                    row=int(bad[0]) + 1,
                    column=column,
                )
        df = df.sort_values(["dataset", "period", "vehicle_id", "frame"], kind="stable")
        self.source = source
        self.group_names: list[tuple[str, str]] = []
        group = df.groupby(["dataset", "period"], sort=True).ngroup().to_numpy()
        for dataset, period in df[["dataset", "period"]].drop_duplicates().itertuples(index=False):
            self.group_names.append((str(dataset), str(period)))
        self.group_names.sort()
        vid = df["vehicle_id"].to_numpy(dtype=np.int64)
        frame = df["frame"].to_numpy(dtype=np.int64)
        new_vehicle = np.ones(len(df), dtype=bool)
        new_vehicle[1:] = (group[1:] != group[:-1]) | (vid[1:] != vid[:-1])
        jumps = np.flatnonzero(~new_vehicle & (np.diff(frame, prepend=frame[0]) != 1))
        if jumps.size:
            i = jumps[0]
            raise DataError(
                f"frames of vehicle {vid[i]} are not consecutive ({frame[i - 1]} then {frame[i]})",
                file=source,
                row=int(df.index[i]) + 1,
                column="frame",
            )
        self.pos = np.stack([df["x"].to_numpy(np.float64), df["y"].to_numpy(np.float64)], 1)
        self.lane = df["lane"].to_numpy(dtype=np.int64)
        self.frame = frame
        self.group = group.astype(np.int64)
        self.vkey = np.cumsum(new_vehicle) - 1
        self.first_row = np.flatnonzero(new_vehicle)
        self.n_rows = np.diff(np.append(self.first_row, len(df)))
        self.first_frame = frame[self.first_row]
        self.vehicle_group = self.group[self.first_row]
        self.vehicle_id = vid[self.first_row]
        self._build_spatial_index()

    def __len__(self) -> int:
        return len(self.frame)

    # --- per-row facts -------------------------------------------------------------------
    def rows_back(self, rows: np.ndarray) -> np.ndarray:
        """Frames each row's vehicle was seen before it ``(n,)``."""
        return self.frame[rows] - self.first_frame[self.vkey[rows]]

    def rows_ahead(self, rows: np.ndarray) -> np.ndarray:
        """Frames each row's vehicle is seen after it ``(n,)``."""
        v = self.vkey[rows]
        return self.first_frame[v] + self.n_rows[v] - 1 - self.frame[rows]

    def vehicle_keys(self, datasets: list[str], periods: list[str], ids: np.ndarray) -> np.ndarray:
        """Vehicle keys ``(n,)`` of (dataset, period, vehicle_id) triples; -1 where unknown."""
        table = pd.DataFrame(
            {
                "group": self.vehicle_group,
                "vehicle_id": self.vehicle_id,
                "vkey": np.arange(len(self.first_row)),
            }
        )
        code = {name: i for i, name in enumerate(self.group_names)}
        groups = np.array(
            [code.get((str(d), str(p)), -1) for d, p in zip(datasets, periods, strict=True)]
        )
        query = pd.DataFrame({"group": groups, "vehicle_id": np.asarray(ids, dtype=np.int64)})
        found = query.merge(table, how="left", on=["group", "vehicle_id"])
        return found["vkey"].fillna(-1).to_numpy(dtype=np.int64)

    def rows_at(self, vkeys: np.ndarray, frames: np.ndarray) -> np.ndarray:
        """Row of each vehicle key at each frame ``(n,)``; -1 where it is not on the road."""
        vkeys = np.asarray(vkeys, dtype=np.int64)
        frames = np.asarray(frames, dtype=np.int64)
        safe = np.where(vkeys >= 0, vkeys, 0)
        rel = frames - self.first_frame[safe]
        ok = (vkeys >= 0) & (rel >= 0) & (rel < self.n_rows[safe])
        return np.where(ok, self.first_row[safe] + rel, -1)

    # --- grid neighbours -----------------------------------------------------------------
    def _build_spatial_index(self) -> None:
        """Rows ordered by (group, frame, lane, y) with one sortable float key per row."""
        self._frame0 = int(self.frame.min())
        self._lane0 = int(self.lane.min()) - 1  # room for the lane left of the leftmost
        self._n_frames = int(self.frame.max()) - self._frame0 + 1
        self._n_lanes = int(self.lane.max()) - self._lane0 + 2
        self._y0 = float(self.pos[:, 1].min())
        # Any span larger than the y range plus the search reach keeps blocks apart.
        self._span = float(self.pos[:, 1].max() - self._y0) + 1000.0
        key = self._block(self.group, self.frame, self.lane) * self._span + (
            self.pos[:, 1] - self._y0
        )
        self._order = np.argsort(key, kind="stable")
        self._key = key[self._order]

    def _block(self, group: np.ndarray, frame: np.ndarray, lane: np.ndarray) -> np.ndarray:
        return (
            (group * self._n_frames + (frame - self._frame0)) * self._n_lanes + (lane - self._lane0)
        ).astype(np.float64)

    def grid_neighbours(
        self, rows: np.ndarray, sampling: SamplingConfig
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Grid neighbours of the vehicles at ``rows (Q,)``, at the same frame.

        Returns CSR arrays: ``ptr (Q+1,)``, ``nbr_rows (E,)`` and ``nbr_cells (E,)`` with the
        cell ``lane * cells + cell`` (lane 0 = left, cell 0 = furthest behind) in 0..G-1.
        """
        rows = np.asarray(rows, dtype=np.int64)
        reach = sampling.grid_reach_m
        length = sampling.cell_length_m
        half = (sampling.grid_cells - 1) / 2
        y = self.pos[rows, 1]
        q_parts, r_parts, c_parts = [], [], []
        for col, dl in enumerate((-1, 0, 1)):
            base = self._block(self.group[rows], self.frame[rows], self.lane[rows] + dl)
            base = base * self._span + (y - self._y0)
            lo = np.searchsorted(self._key, base - reach, side="left")
            hi = np.searchsorted(self._key, base + reach, side="right")
            counts = hi - lo
            q = np.repeat(np.arange(len(rows)), counts)
            within = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
            cand = self._order[np.repeat(lo, counts) + within]
            dy = self.pos[cand, 1] - y[q]
            keep = (cand != rows[q]) & (np.abs(dy) < reach)
            keep &= self.rows_back(cand) >= sampling.history_frames
            q, cand, dy = q[keep], cand[keep], dy[keep]
            cell = np.clip(np.floor(dy / length + half + 0.5), 0, sampling.grid_cells - 1)
            q_parts.append(q)
            r_parts.append(cand)
            c_parts.append(col * sampling.grid_cells + cell.astype(np.int64))
        q = np.concatenate(q_parts)
        cand = np.concatenate(r_parts)
        cell = np.concatenate(c_parts)
        # One vehicle per cell: the one nearest to the cell centre.
        centre = (cell % sampling.grid_cells - half) * length
        off_centre = np.abs(self.pos[cand, 1] - y[q] - centre)
        order = np.lexsort((off_centre, cell, q))
        q, cand, cell = q[order], cand[order], cell[order]
        first = np.ones(len(q), dtype=bool)
        first[1:] = (q[1:] != q[:-1]) | (cell[1:] != cell[:-1])
        q, cand, cell = q[first], cand[first], cell[first]
        ptr = np.zeros(len(rows) + 1, dtype=np.int64)
        np.cumsum(np.bincount(q, minlength=len(rows)), out=ptr[1:])
        return ptr, cand, cell

    # --- tensors ------------------------------------------------------------------------
    def histories(
        self, rows: np.ndarray, reference: np.ndarray, sampling: SamplingConfig
    ) -> torch.Tensor:
        """Histories of full-history ``rows (n,)`` minus ``reference (n, 2)`` -> ``(n, T, 2)``."""
        idx = rows[:, None] + sampling.history_offsets()[None, :]
        return torch.from_numpy((self.pos[idx] - reference[:, None, :]).astype(np.float32))


@dataclass
class PredictorBatch:
    """One batch of samples (float32 tensors, metres).

    - hist: (B, T, 2) target histories, relative to the target's current position
    - nbrs: (E, T, 2) neighbour histories (relative to ``history_reference``)
    - nbr_index: (E,) int64 flat cells, ``b * G + cell``
    - fut: (B, F, 2) future positions relative to the target's current position (0 past the end)
    - fut_mask: (B, F) bool, True where the future point exists
    - lat: (B,) int64 keep/left/right; lon: (B,) int64 normal/brake
    """

    hist: torch.Tensor
    nbrs: torch.Tensor
    nbr_index: torch.Tensor
    fut: torch.Tensor
    fut_mask: torch.Tensor
    lat: torch.Tensor
    lon: torch.Tensor

    def to(self, device: torch.device | str) -> PredictorBatch:
        return PredictorBatch(**{f.name: getattr(self, f.name).to(device) for f in fields(self)})

    def __len__(self) -> int:
        return self.hist.shape[0]


@dataclass
class SharedBatch:
    """A batch whose distinct histories are stored once (``history_reference: own`` only).

    - hist: (U, T, 2) the distinct target and neighbour histories, each relative to its car
    - target_slot: (B,) int64 row of each target's history in ``hist``
    - nbr_slot: (E,) int64 row of each neighbour's history in ``hist``
    - nbr_query: (E,) int64 its target in the batch; nbr_cell: (E,) int64 its cell
      ``lane * cells + cell``
    - fut, fut_mask, lat, lon: as in :class:`PredictorBatch`
    """

    hist: torch.Tensor
    target_slot: torch.Tensor
    nbr_slot: torch.Tensor
    nbr_query: torch.Tensor
    nbr_cell: torch.Tensor
    fut: torch.Tensor
    fut_mask: torch.Tensor
    lat: torch.Tensor
    lon: torch.Tensor

    def to(self, device: torch.device | str) -> SharedBatch:
        return SharedBatch(**{f.name: getattr(self, f.name).to(device) for f in fields(self)})

    def __len__(self) -> int:
        return self.target_slot.shape[0]

    def expand(self, grid_size: int) -> PredictorBatch:
        """The same samples as a :class:`PredictorBatch` (``grid_size`` = G cells)."""
        return PredictorBatch(
            hist=self.hist[self.target_slot],
            nbrs=self.hist[self.nbr_slot],
            nbr_index=self.nbr_query * grid_size + self.nbr_cell,
            fut=self.fut,
            fut_mask=self.fut_mask,
            lat=self.lat,
            lon=self.lon,
        )


@dataclass
class SampleSet:
    """The samples of one split: rows into a :class:`TrackIndex`, neighbours as CSR arrays.

    - target_row: (S,) row of the target at its current frame
    - nbr_ptr: (S+1,), nbr_row: (E,), nbr_cell: (E,) grid neighbours (``grid_neighbours``)
    - fut_len: (S,) future points that exist (1..F)
    - lat, lon: (S,) manoeuvre labels
    """

    index: TrackIndex
    sampling: SamplingConfig
    target_row: np.ndarray
    nbr_ptr: np.ndarray
    nbr_row: np.ndarray
    nbr_cell: np.ndarray
    fut_len: np.ndarray
    lat: np.ndarray
    lon: np.ndarray

    def __len__(self) -> int:
        return len(self.target_row)

    def _edges(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For the neighbours of samples ``ids (B,)``: their sample's place in ``ids`` and their
        position in ``nbr_row`` / ``nbr_cell``, two ``(E,)`` arrays."""
        starts, ends = self.nbr_ptr[ids], self.nbr_ptr[ids + 1]
        counts = ends - starts
        which = np.repeat(np.arange(len(ids)), counts)
        edge = (
            np.repeat(starts, counts)
            + np.arange(counts.sum())
            - np.repeat(np.cumsum(counts) - counts, counts)
        )
        return which, edge

    def _futures(self, ids: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Futures ``(B, F, 2)`` relative to the target's current position and their mask."""
        s, idx = self.sampling, self.index
        rows = self.target_row[ids]
        ref = idx.pos[rows]
        fut_mask = np.arange(1, s.future_len + 1)[None, :] <= self.fut_len[ids][:, None]
        fut_idx = np.where(fut_mask, rows[:, None] + s.future_offsets()[None, :], rows[:, None])
        fut = np.where(fut_mask[..., None], idx.pos[fut_idx] - ref[:, None, :], 0.0)
        return torch.from_numpy(fut.astype(np.float32)), torch.from_numpy(fut_mask)

    def collate(self, ids: list[int] | np.ndarray) -> PredictorBatch:
        """The batch of samples ``ids``; usable as a DataLoader ``collate_fn`` over indices."""
        ids = np.asarray(ids, dtype=np.int64)
        s = self.sampling
        idx = self.index
        rows = self.target_row[ids]
        ref = idx.pos[rows]
        which, edge = self._edges(ids)
        nbr_rows = self.nbr_row[edge]
        nbr_ref = idx.pos[nbr_rows] if s.history_reference == "own" else ref[which]
        fut, fut_mask = self._futures(ids)
        grid = s.grid_lanes * s.grid_cells
        return PredictorBatch(
            hist=idx.histories(rows, ref, s),
            nbrs=idx.histories(nbr_rows, nbr_ref, s),
            nbr_index=torch.from_numpy(which * grid + self.nbr_cell[edge]),
            fut=fut,
            fut_mask=fut_mask,
            lat=torch.from_numpy(self.lat[ids]),
            lon=torch.from_numpy(self.lon[ids]),
        )

    def collate_shared(self, ids: list[int] | np.ndarray) -> SharedBatch:
        """The batch of samples ``ids`` with each distinct history once (``own`` reference).

        The same samples as :meth:`collate` (``SharedBatch.expand`` gives that batch exactly);
        a car that is a target and a neighbour, or the neighbour of several targets, has one
        history, which the network encodes once.
        """
        if self.sampling.history_reference != "own":
            raise ValueError("shared histories need history_reference='own'")
        ids = np.asarray(ids, dtype=np.int64)
        idx = self.index
        rows = self.target_row[ids]
        which, edge = self._edges(ids)
        unique, inverse = np.unique(np.concatenate([rows, self.nbr_row[edge]]), return_inverse=True)
        fut, fut_mask = self._futures(ids)
        return SharedBatch(
            hist=idx.histories(unique, idx.pos[unique], self.sampling),
            target_slot=torch.from_numpy(inverse[: len(ids)]),
            nbr_slot=torch.from_numpy(inverse[len(ids) :]),
            nbr_query=torch.from_numpy(which),
            nbr_cell=torch.from_numpy(self.nbr_cell[edge]),
            fut=fut,
            fut_mask=fut_mask,
            lat=torch.from_numpy(self.lat[ids]),
            lon=torch.from_numpy(self.lon[ids]),
        )


def sample_rows(
    index: TrackIndex,
    vehicle_split: np.ndarray,
    split: str,
    sampling: SamplingConfig,
    stride_frames: int,
    max_samples: int | None,
    seed: int,
) -> np.ndarray:
    """Rows that are samples of ``split``, sorted ``(S,)``.

    ``vehicle_split (V,)`` gives each vehicle key's split. A row qualifies with a full history,
    at least one future point and a frame that is a multiple of ``stride_frames``; at most
    ``max_samples`` of them are kept, drawn without replacement with ``seed``.
    """
    if stride_frames < 1:
        raise ConfigError(f"predictor.data.stride_frames={stride_frames}: must be >= 1")
    rows = np.arange(len(index))
    ok = (index.rows_back(rows) >= sampling.history_frames) & (
        index.rows_ahead(rows) >= sampling.frame_step
    )
    ok &= index.frame % stride_frames == 0
    ok &= vehicle_split[index.vkey] == split
    rows = rows[ok]
    if max_samples is not None and len(rows) > max_samples:
        rng = np.random.default_rng(seed)
        rows = np.sort(rng.choice(rows, size=max_samples, replace=False))
    return rows


def maneuver_labels(
    index: TrackIndex, rows: np.ndarray, sampling: SamplingConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Lateral and longitudinal manoeuvre labels of ``rows (S,)`` -> two ``(S,)`` int64 arrays.

    Lateral (reference rule): the lane label ``lateral_window_s`` ahead (or at the track's end)
    is right of the current one, or the current one is right of the label as far behind ->
    right; the same to the left -> left; else keep. Longitudinal: brake when the mean speed
    along y over the next ``future_s`` (or to the track's end) is below ``brake_ratio`` times
    the mean over the past ``history_s``.
    """
    window = round(sampling.lateral_window_s / DT)
    back = index.rows_back(rows)
    ahead = index.rows_ahead(rows)
    lane = index.lane
    lane_ahead = lane[rows + np.minimum(window, ahead)]
    lane_behind = lane[rows - np.minimum(window, back)]
    right = (lane_ahead > lane[rows]) | (lane[rows] > lane_behind)
    left = (lane_ahead < lane[rows]) | (lane[rows] < lane_behind)
    lat = np.where(right, LATERAL_RIGHT, np.where(left, LATERAL_LEFT, LATERAL_KEEP))

    n_hist = np.minimum(sampling.history_frames, back)
    n_fut = np.minimum(round(sampling.future_s / DT), ahead)
    y = index.pos[:, 1]
    v_hist = (y[rows] - y[rows - n_hist]) / np.maximum(n_hist, 1)
    v_fut = (y[rows + n_fut] - y[rows]) / np.maximum(n_fut, 1)
    brake = v_fut < sampling.brake_ratio * v_hist
    lon = np.where(brake, LONGITUDINAL_BRAKE, LONGITUDINAL_NORMAL)
    return lat.astype(np.int64), lon.astype(np.int64)


def build_sample_set(
    index: TrackIndex,
    rows: np.ndarray,
    sampling: SamplingConfig,
    neighbour_vehicles: np.ndarray | None = None,
) -> SampleSet:
    """Neighbours, future lengths and labels of the sample ``rows (S,)``.

    ``neighbour_vehicles (V,)`` bool, per vehicle key: the cars that may be neighbours (None:
    all). The grid is built from every car first, so a cell whose nearest car is not allowed
    stays empty rather than taking another car, as in the reference code.
    """
    ptr, nbr_row, nbr_cell = index.grid_neighbours(rows, sampling)
    if neighbour_vehicles is not None:
        ptr, nbr_row, nbr_cell = _keep_edges(
            ptr, nbr_row, nbr_cell, neighbour_vehicles[index.vkey[nbr_row]]
        )
    fut_len = np.minimum(index.rows_ahead(rows) // sampling.frame_step, sampling.future_len)
    lat, lon = maneuver_labels(index, rows, sampling)
    return SampleSet(index, sampling, rows, ptr, nbr_row, nbr_cell, fut_len, lat, lon)


def _keep_edges(
    ptr: np.ndarray, nbr_row: np.ndarray, nbr_cell: np.ndarray, keep: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The CSR neighbour arrays without the edges where ``keep (E,)`` is False."""
    query = np.repeat(np.arange(len(ptr) - 1), np.diff(ptr))[keep]
    out = np.zeros_like(ptr)
    np.cumsum(np.bincount(query, minlength=len(ptr) - 1), out=out[1:])
    return out, nbr_row[keep], nbr_cell[keep]


def vehicle_split_array(
    index: TrackIndex, tracks: pd.DataFrame, train: float, val: float
) -> np.ndarray:
    """The split of every vehicle key of ``index`` ``(V,)`` by the CS-LSTM rule."""
    splits = vehicle_splits(tracks, train, val)
    keys = index.vehicle_keys(
        splits["dataset"].tolist(), splits["period"].tolist(), splits["vehicle_id"].to_numpy()
    )
    out = np.empty(len(index.first_row), dtype=object)
    out[keys] = splits["split"].to_numpy()
    return out
