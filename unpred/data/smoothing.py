"""Smoothing of positions and the kinematics derived from them
(docs/method/data.md#smoothing-and-derivatives).

Notation: a track is n consecutive frames of one vehicle, dt apart; p_k = (x_k, y_k).

Positions are smoothed with the symmetric exponential moving average of Thiemann, Treiber and
Kesting (2008),

    xs_i = sum_k x_k exp(-|i-k|/D) / sum_k exp(-|i-k|/D),   |i-k| <= min(3D, i, n-1-i),

with D = T/dt. The window shrinks symmetrically at both ends of a track, so the first and last
samples are kept as they are and a signal that is linear in time is reproduced exactly.

Heading, speed and turn rate are finite differences of the smoothed positions, chosen so that the
unicycle x += dt v cos psi, y += dt v sin psi, psi += dt omega, rolled from the first state,
reproduces the smoothed positions:

    v_k = |p_{k+1} - p_k| / dt,  psi_k = atan2 of p_{k+1} - p_k,  omega_k = (psi_{k+1} - psi_k)/dt.

Conventions where the differences are undefined:
- the heading is unwrapped along a track (consecutive values differ by less than pi), so
  psi_0 + dt * cumsum(omega) is the heading itself and omega_k is the wrapped heading change;
- a step shorter than ``MIN_STEP_M`` (a standing vehicle) holds the previous heading; standing
  frames at the start of a track take the first heading that follows, and a track that never
  moves heads along the road (pi/2);
- the last frame of a track has no step to the next one: it holds the heading and speed of the
  frame before and has omega = 0 (so the frame before it has omega = 0 too).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pandas as pd

from unpred.data.tracks import DT, KEY_COLUMNS
from unpred.utils.errors import ConfigError, DataError

log = logging.getLogger(__name__)

MIN_STEP_M = 1e-9
"""Steps shorter than this count as standing still: their direction is rounding noise."""

ALONG_ROAD = np.pi / 2
"""Heading of a vehicle driving straight along +y, used for tracks that never move."""

_WINDOW_WIDTHS = 3.0
"""The EMA sums over at most 3 D samples either side."""


@dataclass(frozen=True)
class VehicleSegments:
    """A tracks table sorted by (dataset, period, vehicle_id, frame) and where each vehicle lies.

    - table: the sorted table, index 0..n-1
    - group: (n,) int64 index into ``groups`` of each row's (dataset, period)
    - groups: the (dataset, period) pairs, sorted
    - starts: (V,) int64 first row of each vehicle; lengths: (V,) its number of rows
    """

    table: pd.DataFrame
    group: np.ndarray
    groups: list[tuple[str, str]]
    starts: np.ndarray
    lengths: np.ndarray

    def vehicle_of_row(self) -> np.ndarray:
        """(n,) the vehicle (segment) index of every row."""
        return np.repeat(np.arange(len(self.starts)), self.lengths)


def vehicle_segments(
    tracks: pd.DataFrame, *, source: str = "tracks table", columns: tuple[str, ...] = ("x", "y")
) -> VehicleSegments:
    """Sort ``tracks`` by vehicle and frame and check that each vehicle's frames are consecutive.

    ``columns`` must be present and finite. Raises :class:`DataError` naming ``source``, the row
    (the input table's index label) and the column for a missing column, a non-finite value, or
    a frame that repeats or skips within a vehicle.
    """
    needed = (*KEY_COLUMNS, "frame", *columns)
    missing = [c for c in needed if c not in tracks.columns]
    if missing:
        raise DataError(f"missing column(s) {missing}", file=source)
    group_codes, groups = _group_codes(tracks)
    vid = tracks["vehicle_id"].to_numpy(dtype=np.int64)
    frame = tracks["frame"].to_numpy(dtype=np.int64)
    if _is_sorted(group_codes, vid, frame):
        table = tracks.reset_index(drop=True)
        labels = tracks.index.to_numpy()
    else:
        order = np.lexsort((frame, vid, group_codes))
        table = tracks.iloc[order].reset_index(drop=True)
        labels = tracks.index.to_numpy()[order]
        group_codes, vid, frame = group_codes[order], vid[order], frame[order]
    for column in columns:
        values = table[column].to_numpy(dtype=np.float64)
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise DataError(
                f"non-finite value {values[bad[0]]}",
                file=source,
                row=_label(labels[bad[0]]),
                column=column,
            )
    new_vehicle = np.ones(len(table), dtype=bool)
    new_vehicle[1:] = (group_codes[1:] != group_codes[:-1]) | (vid[1:] != vid[:-1])
    bad = np.flatnonzero(~new_vehicle[1:] & (np.diff(frame) != 1))
    if bad.size:
        i = bad[0] + 1
        raise DataError(
            f"frame {frame[i]} of vehicle {vid[i]} follows frame {frame[i - 1]}; "
            "frames of a vehicle must be consecutive",
            file=source,
            row=_label(labels[i]),
            column="frame",
        )
    starts = np.flatnonzero(new_vehicle)
    lengths = np.diff(np.append(starts, len(table)))
    return VehicleSegments(table, group_codes, groups, starts, lengths)


def _is_sorted(group: np.ndarray, vid: np.ndarray, frame: np.ndarray) -> bool:
    """Whether rows are in (group, vehicle, frame) order already (the output of a stage is)."""
    dg, dv, df = np.diff(group), np.diff(vid), np.diff(frame)
    return bool(np.all((dg > 0) | ((dg == 0) & ((dv > 0) | ((dv == 0) & (df >= 0))))))


def _label(value: object) -> object:
    """A numpy index label as a plain Python value, for error messages."""
    return value.item() if isinstance(value, np.generic) else value


def _group_codes(tracks: pd.DataFrame) -> tuple[np.ndarray, list[tuple[str, str]]]:
    """(n,) int64 code of each row's (dataset, period) and the sorted list of pairs."""
    dataset = tracks["dataset"].to_numpy()
    period = tracks["period"].to_numpy()
    # Files come in long blocks of one (dataset, period): hash one value per block, not per row.
    first = np.ones(len(dataset), dtype=bool)
    first[1:] = (dataset[1:] != dataset[:-1]) | (period[1:] != period[:-1])
    block_start = np.flatnonzero(first)
    pairs = pd.MultiIndex.from_arrays([dataset[block_start], period[block_start]])
    block_codes, uniques = pd.factorize(pairs, sort=True)
    block_lengths = np.diff(np.append(block_start, len(dataset)))
    codes = np.repeat(block_codes.astype(np.int64), block_lengths)
    return codes, [(str(d), str(p)) for d, p in uniques]


def symmetric_ema(values: np.ndarray, width_steps: float) -> np.ndarray:
    """Symmetric EMA of one track, (n,) -> (n,); ``width_steps`` is D = T/dt (0: no smoothing)."""
    values = np.asarray(values, dtype=np.float64)
    assert values.ndim == 1, values.shape
    return symmetric_ema_segments(values, np.array([0]), np.array([len(values)]), width_steps)


def symmetric_ema_segments(
    values: np.ndarray, starts: np.ndarray, lengths: np.ndarray, width_steps: float
) -> np.ndarray:
    """Symmetric EMA of many tracks laid end to end: (n,) -> (n,).

    Track j is ``values[starts[j] : starts[j] + lengths[j]]``; the tracks must tile ``values``.
    One convolution serves every sample whose full window lies inside its track; the samples
    near the ends of a track, where the window shrinks, are summed directly, one reach at a time.
    """
    if not np.isfinite(width_steps) or width_steps < 0:
        raise ConfigError(f"smoothing width must be >= 0 steps, got {width_steps}")
    values = np.asarray(values, dtype=np.float64)
    half = int(np.floor(_WINDOW_WIDTHS * width_steps + 1e-9))
    if half == 0 or values.size == 0:
        return values.copy()
    offsets = np.arange(-half, half + 1)
    weights = np.exp(-np.abs(offsets) / width_steps)
    out = np.convolve(values, weights, mode="same") / weights.sum()

    position = np.arange(values.size) - np.repeat(starts, lengths)
    reach = np.minimum(np.minimum(position, np.repeat(lengths, lengths) - 1 - position), half)
    edge = np.flatnonzero(reach < half)
    edge_reach = reach[edge]
    for r in range(half):
        rows = edge[edge_reach == r]
        if rows.size == 0:
            continue
        # Weights |j| <= r of the full window, renormalised to the shrunken one.
        total = values[rows].copy()
        for j in range(1, r + 1):
            total += weights[half + j] * (values[rows - j] + values[rows + j])
        out[rows] = total / weights[half - r : half + r + 1].sum()
    return out


def kinematics(
    x: np.ndarray, y: np.ndarray, dt: float = DT
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Heading (rad), speed (m/s) and turn rate (rad/s) of one track, each (n,); see module doc."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    assert x.shape == y.shape and x.ndim == 1, (x.shape, y.shape)
    return kinematics_segments(x, y, np.array([0]), np.array([len(x)]), dt)


def kinematics_segments(
    x: np.ndarray, y: np.ndarray, starts: np.ndarray, lengths: np.ndarray, dt: float = DT
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Heading, speed and turn rate of many tracks laid end to end, each (n,)."""
    n = x.size
    if n == 0:
        empty = np.zeros(0)
        return empty, empty.copy(), empty.copy()
    # has_step[i]: row i has a next frame in the same track.
    has_step = np.ones(n, dtype=bool)
    has_step[starts + lengths - 1] = False
    dx = np.append(np.diff(x), 0.0)
    dy = np.append(np.diff(y), 0.0)
    step = np.hypot(dx, dy)
    moving = has_step & (step >= MIN_STEP_M)

    raw_heading = _held_heading(np.arctan2(dy, dx), moving, starts, lengths)
    heading = _unwrap_segments(raw_heading, starts)
    speed = np.where(has_step, step / dt, 0.0)
    last = starts + lengths - 1
    long_enough = lengths > 1
    speed[last[long_enough]] = speed[last[long_enough] - 1]

    turn_rate = np.append(np.diff(heading) / dt, 0.0)
    turn_rate[~has_step] = 0.0
    return heading, speed, turn_rate


def _held_heading(
    angle: np.ndarray, valid: np.ndarray, starts: np.ndarray, lengths: np.ndarray
) -> np.ndarray:
    """``angle`` where ``valid``; elsewhere the last valid one of the track before, else the next.

    A track with no valid angle at all gets ``ALONG_ROAD``.
    """
    n = angle.size
    index = np.arange(n)
    track_start = np.repeat(starts, lengths)
    track_end = track_start + np.repeat(lengths, lengths)
    before = np.maximum.accumulate(np.where(valid, index, -1))
    after = np.minimum.accumulate(np.where(valid, index, n)[::-1])[::-1]
    source = np.where(before >= track_start, before, np.where(after < track_end, after, -1))
    return np.where(source >= 0, angle[np.clip(source, 0, n - 1)], ALONG_ROAD)


def _unwrap_segments(angle: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Unwrap each track's angles independently: whole turns added so that steps are < pi."""
    change = np.diff(angle)
    wrapped = (change + np.pi) % (2 * np.pi) - np.pi
    turns = np.concatenate([[0.0], np.round((wrapped - change) / (2 * np.pi))])
    turns[starts] = 0.0
    # Whole turns accumulate within a track only: subtract the running count at its start.
    total = np.cumsum(turns)
    total -= np.repeat(total[starts], np.diff(np.append(starts, angle.size)))
    return angle + 2 * np.pi * total


def smooth_tracks(tracks: pd.DataFrame, smoothing_s: float = 0.5) -> pd.DataFrame:
    """Smooth the positions of every vehicle and add heading, speed and turn rate.

    Returns the table sorted by (dataset, period, vehicle_id, frame) with ``x``/``y`` smoothed
    (width T = ``smoothing_s``), the raw positions kept as ``x_raw``/``y_raw``, and the columns
    ``heading``, ``speed``, ``turn_rate`` (see :mod:`unpred.data.tracks`). Other columns pass
    through; a table that has ``x_raw``/``y_raw`` already is smoothed again from those. Raises
    :class:`DataError` for frames that are not consecutive within a vehicle.
    """
    if not np.isfinite(smoothing_s) or smoothing_s < 0:
        raise ConfigError(f"smoothing_s must be >= 0 s, got {smoothing_s}")
    # A table smoothed before is smoothed again from its raw positions, never twice over.
    source = ("x_raw", "y_raw") if {"x_raw", "y_raw"} <= set(tracks.columns) else ("x", "y")
    segments = vehicle_segments(tracks, columns=source)
    table = segments.table
    x_raw = table[source[0]].to_numpy(dtype=np.float64)
    y_raw = table[source[1]].to_numpy(dtype=np.float64)
    width = smoothing_s / DT
    x = symmetric_ema_segments(x_raw, segments.starts, segments.lengths, width)
    y = symmetric_ema_segments(y_raw, segments.starts, segments.lengths, width)
    heading, speed, turn_rate = kinematics_segments(x, y, segments.starts, segments.lengths, DT)
    table["x_raw"], table["y_raw"] = x_raw, y_raw
    table["x"], table["y"] = x, y
    table["heading"], table["speed"], table["turn_rate"] = heading, speed, turn_rate
    log.info(
        "smoothed %d rows of %d vehicles (T = %.2f s)",
        len(table),
        len(segments.starts),
        smoothing_s,
    )
    return table
