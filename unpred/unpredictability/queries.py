"""Which predictions the unpredictability z is made of, and where each one's z goes
(docs/method/unpredictability.md).

Notation: N scenarios, M neighbour slots, K1 = K + 1 steps, n = t_n / dt frames of look-back,
H = 30 frames of predictor history, E frames of track-edge margin, L frames of the
``before_start`` window, Q queries, Qv valid ones.

A query is a neighbour vehicle's track row at frame ``f - n``, the frame a prediction is made
from, for the z at frame ``f``. It uses the positions at frames ``f - n - H .. f`` (the history,
then the n observed positions). It is valid when the track holds all of them (otherwise
``no_history``) and none lies among the first or last E frames of the track, where the
symmetric smoothing window has shrunk and the positions are nearly raw (otherwise
``track_edge``; E = 0 keeps every such query).

- ``trailing``: one query per present (scenario, slot, step k), ``f = start_frame + k``; its z
  goes to that step.
- ``before_start``: per slot with a vehicle present at some step, one query per window frame
  ``f = start_frame - L + 1 .. start_frame``; the slot's z is the mean over its valid ones.

:func:`trailing_plan` and :func:`before_start_plan` are vectorised; :func:`plain_plan` builds the
same plan one query at a time from the track extents alone, for the reference path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from unpred.data.scenarios import ScenarioBatch
from unpred.predictor.samples import TrackIndex

VALID, NO_HISTORY, TRACK_EDGE = 0, 1, 2


@dataclass(frozen=True)
class QueryFrames:
    """Frame counts that decide which queries are valid."""

    n: int  # look-back t_n / dt
    history: int  # frames a full predictor history reaches back (H = 30)
    edge: int  # track-edge margin E (0: keep queries near track ends)
    window: int | None = None  # L of the before_start window; None: trailing


@dataclass
class QueryPlan:
    """The valid queries and where their z goes.

    - rows: (Qv,) track rows at ``f - n``
    - target: (Qv,) trailing: positions in the flat ``(N*M*K1)`` z; before_start: flat
      ``(N*M)`` slot of the mean
    - counts: the report's counts (``queries``, ``computed``, ``no_history``, ``track_edge``,
      ``unknown_vehicles``; before_start adds ``window_slots`` and ``empty_windows``)
    - per_slot: True when ``target`` holds slots (before_start)
    """

    rows: np.ndarray
    target: np.ndarray
    counts: dict[str, int]
    per_slot: bool = False


def present_mask(scenes: ScenarioBatch) -> np.ndarray:
    """Where a slot holds a vehicle that the scene shows: ``(N, M, K1)`` bool."""
    ids = scenes.neighbour_ids.cpu().numpy()
    return scenes.neighbour_mask.cpu().numpy() & (ids >= 0)[:, :, None]


def row_status(index: TrackIndex, rows: np.ndarray, frames: QueryFrames) -> np.ndarray:
    """``VALID``, ``NO_HISTORY`` or ``TRACK_EDGE`` of each query row ``(Q,)`` (-1: untracked)."""
    safe = np.maximum(rows, 0)
    back = index.rows_back(safe)
    ahead = index.rows_ahead(safe)
    full = (rows >= 0) & (back >= frames.history) & (ahead >= frames.n)
    clear = (back >= frames.history + frames.edge) & (ahead >= frames.n + frames.edge)
    return np.where(full, np.where(clear, VALID, TRACK_EDGE), NO_HISTORY)


def _slot_vehicle_keys(index: TrackIndex, scenes: ScenarioBatch) -> tuple[np.ndarray, int]:
    """Vehicle key of each slot ``(N, M)`` (-1: no vehicle or unknown) and the unknown count."""
    ids = scenes.neighbour_ids.cpu().numpy()
    m = ids.shape[1]
    datasets = np.repeat(np.asarray(scenes.dataset, dtype=object), m)
    periods = np.repeat(np.asarray(scenes.period, dtype=object), m)
    vkeys = index.vehicle_keys(list(datasets), list(periods), ids.reshape(-1)).reshape(ids.shape)
    vkeys = np.where(ids >= 0, vkeys, -1)
    return vkeys, int(((vkeys < 0) & (ids >= 0)).sum())


def _counts(status: np.ndarray, unknown: int) -> dict[str, int]:
    return {
        "queries": int(status.size),
        "computed": int((status == VALID).sum()),
        "no_history": int((status == NO_HISTORY).sum()),
        "track_edge": int((status == TRACK_EDGE).sum()),
        "unknown_vehicles": unknown,
    }


def trailing_plan(index: TrackIndex, scenes: ScenarioBatch, frames: QueryFrames) -> QueryPlan:
    """One query per present (scenario, slot, step), predicting from ``start + k - n``."""
    vkeys, unknown = _slot_vehicle_keys(index, scenes)
    present = present_mask(scenes).reshape(-1)
    k1 = scenes.horizon + 1
    at = scenes.start_frame.cpu().numpy()[:, None, None] + np.arange(k1)[None, None, :]
    shape = (*vkeys.shape, k1)
    flat = np.flatnonzero(present)
    rows = index.rows_at(
        np.broadcast_to(vkeys[:, :, None], shape).reshape(-1)[flat],
        np.broadcast_to(at - frames.n, shape).reshape(-1)[flat],
    )
    status = row_status(index, rows, frames)
    valid = status == VALID
    return QueryPlan(rows=rows[valid], target=flat[valid], counts=_counts(status, unknown))


def before_start_plan(index: TrackIndex, scenes: ScenarioBatch, frames: QueryFrames) -> QueryPlan:
    """L queries per slot shown at some step, at the window frames ending at ``start_frame``."""
    assert frames.window is not None and frames.window >= 1, frames.window
    vkeys, unknown = _slot_vehicle_keys(index, scenes)
    slots = np.flatnonzero(present_mask(scenes).any(axis=2).reshape(-1))  # (S,)
    start = np.repeat(scenes.start_frame.cpu().numpy(), vkeys.shape[1])[slots]
    at = start[:, None] + np.arange(1 - frames.window, 1)[None, :]  # (S, L)
    rows = index.rows_at(
        np.repeat(vkeys.reshape(-1)[slots], frames.window), (at - frames.n).ravel()
    )
    status = row_status(index, rows, frames)
    valid = status == VALID
    slot_of = np.repeat(slots, frames.window)
    counts = _counts(status, unknown)
    counts["window_slots"] = len(slots)
    counts["empty_windows"] = len(slots) - len(np.unique(slot_of[valid]))
    return QueryPlan(rows=rows[valid], target=slot_of[valid], counts=counts, per_slot=True)


def plain_plan(index: TrackIndex, scenes: ScenarioBatch, frames: QueryFrames) -> QueryPlan:
    """The plan of :func:`trailing_plan` / :func:`before_start_plan`, one query at a time.

    Each track's extent (first and last frame) decides directly whether the frames
    ``f - n - H .. f`` lie inside it and at least E frames from both of its ends.
    """
    extent = {}
    for key in range(len(index.first_row)):
        dataset, period = index.group_names[index.vehicle_group[key]]
        first = int(index.first_frame[key])
        extent[(dataset, period, int(index.vehicle_id[key]))] = (
            first,
            first + int(index.n_rows[key]) - 1,
            int(index.first_row[key]),
        )
    ids = scenes.neighbour_ids.cpu().numpy()
    present = present_mask(scenes)
    n_sc, m, k1 = present.shape
    rows, target, status, slots, filled = [], [], [], 0, set()
    unknown = 0
    for i in range(n_sc):
        start = int(scenes.start_frame[i])
        for j in range(m):
            if ids[i, j] < 0:
                continue
            track = extent.get((str(scenes.dataset[i]), str(scenes.period[i]), int(ids[i, j])))
            unknown += track is None
            if frames.window is None:
                asked = [(start + k, (i * m + j) * k1 + k) for k in range(k1) if present[i, j, k]]
            elif present[i, j].any():
                slots += 1
                asked = [(start - lag, i * m + j) for lag in range(frames.window)]
            else:
                asked = []
            for at, where in asked:
                code = NO_HISTORY
                if track is not None:
                    first, last, first_row = track
                    oldest, origin = at - frames.n - frames.history, at - frames.n
                    if first <= oldest and at <= last:
                        near_edge = oldest - first < frames.edge or last - at < frames.edge
                        code = TRACK_EDGE if near_edge else VALID
                if code == VALID:
                    rows.append(first_row + origin - first)
                    target.append(where)
                    filled.add(where)
                status.append(code)
    counts = _counts(np.asarray(status, dtype=np.int64), unknown)
    if frames.window is not None:
        counts["window_slots"] = slots
        counts["empty_windows"] = slots - len(filled)
    return QueryPlan(
        rows=np.asarray(rows, dtype=np.int64),
        target=np.asarray(target, dtype=np.int64),
        counts=counts,
        per_slot=frames.window is not None,
    )
