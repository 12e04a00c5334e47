"""Resampling of tracks recorded at any frame rate onto the 10 Hz grid t = k * DT."""

from __future__ import annotations

import numpy as np

from unpred.data.tracks import DT

_TIME_TOL = 1e-9
"""Slack, in frames, for float round-off when deciding whether a 10 Hz time falls on an original
frame or a grid bound on a track end."""


def resample_tracks(
    vehicle_id: np.ndarray,
    frame: np.ndarray,
    interpolated: np.ndarray,
    nearest: np.ndarray,
    frame_rate: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Resample tracks recorded at ``frame_rate`` Hz onto the 10 Hz grid.

    Inputs, R rows sorted by vehicle with strictly increasing frames within a vehicle:
    ``vehicle_id`` (R,), ``frame`` (R,) original frame numbers (time frame / frame_rate),
    ``interpolated`` (R, A) columns interpolated linearly in time, ``nearest`` (R, B) columns
    taken from the nearest original frame (the earlier one on a tie).
    Returns, for the Q grid points: values (Q, A), nearest values (Q, B), vehicle ids (Q,),
    10 Hz frames (Q,) = round(t / DT). Grid points between two original frames that are not
    consecutive (a hole in the track) are left out.
    """
    n = len(frame)
    assert interpolated.shape[0] == n and nearest.shape[0] == n, (interpolated.shape, nearest.shape)
    steps_per_frame = 1.0 / (DT * frame_rate)  # 10 Hz steps per original frame
    frames_per_step = DT * frame_rate  # original frames per 10 Hz step
    starts = np.flatnonzero(np.r_[True, vehicle_id[1:] != vehicle_id[:-1]])
    ends = np.r_[starts[1:], n] - 1
    k0 = np.ceil(frame[starts] * steps_per_frame - _TIME_TOL).astype(np.int64)
    k1 = np.floor(frame[ends] * steps_per_frame + _TIME_TOL).astype(np.int64)
    counts = np.maximum(k1 - k0 + 1, 0)
    track = np.repeat(np.arange(len(starts)), counts)
    first_of_track = np.repeat(np.cumsum(counts) - counts, counts)
    k = k0[track] + np.arange(counts.sum()) - first_of_track

    # Position of each grid point in original frames, and the last row at or before it.
    s = k * frames_per_step
    track_of_row = np.repeat(np.arange(len(starts)), ends - starts + 1)
    span = int(frame.max() - frame.min()) + 2
    row_key = track_of_row * span + (frame - frame.min())
    query = track * span + (np.floor(s + _TIME_TOL).astype(np.int64) - frame.min())
    left = np.searchsorted(row_key, query, side="right") - 1
    right = np.minimum(left + 1, ends[track])
    frac = s - frame[left]
    frac[np.abs(frac) < _TIME_TOL] = 0.0
    hop = frame[right] - frame[left]
    keep = (frac == 0.0) | (hop == 1)
    left, right, frac = left[keep], right[keep], frac[keep]
    w = frac[:, None]  # kept points lie on a frame or between consecutive frames
    values = (1.0 - w) * interpolated[left] + w * interpolated[right]
    picked = np.where(w[:, 0] > 0.5, right, left)
    return values, nearest[picked], vehicle_id[left], k[keep]
