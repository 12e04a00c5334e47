"""Detection of lane changes in a tracks table (docs/method/data.md#lane-change-scenarios).

A lane change is a change of a vehicle's lane label: ``lc_frame`` is the first frame in the new
lane. It is kept when
- the old lane was held for at least ``debounce_s`` before it and the new one for at least
  ``debounce_s`` after it (a label that flickers while a car straddles the line is not a
  manoeuvre; the change where the label settles is kept if the holds around it are long),
- neither lane is excluded (ramps: a merge is not a highway lane change), and
- it moves by one lane (a jump over a lane is a labelling error or two changes we cannot split).

Counts go to the data report under stage ``lane_changes``: ``candidates`` (label changes),
``ramp``, ``debounce``, ``skipped_lane`` (dropped, in this order of precedence) and ``kept``.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable

import numpy as np
import pandas as pd

from unpred.data.report import DataReport
from unpred.data.smoothing import vehicle_segments
from unpred.data.tracks import DT
from unpred.utils.errors import ConfigError

log = logging.getLogger(__name__)

STAGE = "lane_changes"
LANE_CHANGE_COLUMNS = ("dataset", "period", "vehicle_id", "lc_frame", "from_lane", "to_lane")


def find_lane_changes(
    tracks: pd.DataFrame,
    *,
    debounce_s: float = 1.0,
    excluded_lanes: Iterable[int] = (),
    report: DataReport,
) -> pd.DataFrame:
    """The debounced one-lane changes of every vehicle, sorted by dataset, period, vehicle, frame.

    ``tracks`` is a canonical tracks table (raw or smoothed). Returns one row per lane change
    with columns ``LANE_CHANGE_COLUMNS`` (``lc_frame``, ``from_lane``, ``to_lane`` int64).
    """
    if not np.isfinite(debounce_s) or debounce_s < 0:
        raise ConfigError(f"debounce_s must be >= 0 s, got {debounce_s}")
    hold = int(round(debounce_s / DT))
    segments = vehicle_segments(tracks, columns=("lane",))
    table = segments.table
    lane = table["lane"].to_numpy(dtype=np.int64)

    run_start = _run_starts(lane, segments.starts)
    run_length = np.diff(np.append(run_start, len(lane)))
    # A run that opens a vehicle's track is no change; every other run start is one.
    is_change = np.ones(len(run_start), dtype=bool)
    is_change[np.searchsorted(run_start, segments.starts)] = False
    change = np.flatnonzero(is_change)
    rows = run_start[change]
    from_lane, to_lane = lane[rows - 1], lane[rows]

    excluded = np.asarray(sorted(set(int(v) for v in excluded_lanes)), dtype=np.int64)
    ramp = np.isin(from_lane, excluded) | np.isin(to_lane, excluded)
    debounced = (run_length[change - 1] >= hold) & (run_length[change] >= hold)
    one_lane = np.abs(to_lane - from_lane) == 1
    keep = ~ramp & debounced & one_lane

    report.count(STAGE, "candidates", len(rows))
    report.count(STAGE, "ramp", int(ramp.sum()))
    report.count(STAGE, "debounce", int((~ramp & ~debounced).sum()))
    report.count(STAGE, "skipped_lane", int((~ramp & debounced & ~one_lane).sum()))
    report.count(STAGE, "kept", int(keep.sum()))
    log.info("%d lane changes kept of %d label changes", int(keep.sum()), len(rows))

    kept = rows[keep]
    return pd.DataFrame(
        {
            "dataset": table["dataset"].to_numpy()[kept],
            "period": table["period"].to_numpy()[kept],
            "vehicle_id": table["vehicle_id"].to_numpy(dtype=np.int64)[kept],
            "lc_frame": table["frame"].to_numpy(dtype=np.int64)[kept],
            "from_lane": from_lane[keep],
            "to_lane": to_lane[keep],
        },
        columns=list(LANE_CHANGE_COLUMNS),
    )


def _run_starts(lane: np.ndarray, vehicle_starts: np.ndarray) -> np.ndarray:
    """(R,) first row of every run of constant lane within a vehicle, sorted."""
    boundary = np.zeros(len(lane), dtype=bool)
    boundary[vehicle_starts] = True
    boundary[1:] |= lane[1:] != lane[:-1]
    return np.flatnonzero(boundary)
