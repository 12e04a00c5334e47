"""The canonical tracks table: the one format every reader produces.

One row per (dataset, period, vehicle_id, frame); SI units; 10 Hz; the vehicle's centre;
scenario-frame axes (``x`` lateral, growing to the right of the direction of travel,
``y`` longitudinal, growing along it; see docs/method/conventions.md). Readers return the *raw*
table; :func:`unpred.data.smoothing.smooth_tracks` replaces ``x``/``y`` with smoothed positions,
keeps the raw ones as ``x_raw``/``y_raw`` and adds the columns of ``KINEMATIC_COLUMNS``.

Columns (name: dtype, meaning)
- dataset: str, e.g. "us101", "i80", "highd", "synthetic"
- period: str, e.g. "t0" (NGSIM/synthetic) or the highD recording id "01"
- vehicle_id: int64, unique within (dataset, period)
- frame: int64, 0.1 s ticks; consecutive frames of a vehicle differ by exactly 1
- x: float64, m, lateral position of the vehicle centre
- y: float64, m, longitudinal position of the vehicle centre
- lane: int64, lane label, 1 = leftmost lane in the direction of travel
- length: float64, m, vehicle length
- width: float64, m, vehicle width
- v_class: int64, 1 motorcycle, 2 car, 3 truck (highD: 2 car, 3 truck)
After smoothing, also
- x_raw, y_raw: float64, m, the positions before smoothing
- heading: float64, rad, direction of the step to the next frame, measured from +x
- speed: float64, m/s, length of the step to the next frame / dt
- turn_rate: float64, rad/s, wrapped heading change to the next frame / dt
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from unpred.data.report import DataReport
from unpred.utils.artefacts import load_tensors, save_tensors
from unpred.utils.errors import DataError

DT = 0.1
"""Seconds between frames after reading."""

FEET = 0.3048
"""Metres per foot."""

KEY_COLUMNS = ("dataset", "period", "vehicle_id")
TRACK_COLUMNS = (
    "dataset",
    "period",
    "vehicle_id",
    "frame",
    "x",
    "y",
    "lane",
    "length",
    "width",
    "v_class",
)
KINEMATIC_COLUMNS = ("x_raw", "y_raw", "heading", "speed", "turn_rate")
TRACK_DTYPES = {
    "dataset": "object",
    "period": "object",
    "vehicle_id": "int64",
    "frame": "int64",
    "x": "float64",
    "y": "float64",
    "lane": "int64",
    "length": "float64",
    "width": "float64",
    "v_class": "int64",
}


def empty_tracks() -> pd.DataFrame:
    """A canonical table with no rows."""
    return pd.DataFrame({c: pd.Series(dtype=t) for c, t in TRACK_DTYPES.items()})


def finalize_tracks(
    df: pd.DataFrame,
    *,
    source: str,
    report: DataReport,
    max_gap_frames: int,
    row_numbers: np.ndarray | None = None,
) -> pd.DataFrame:
    """Validate frame order per vehicle, interpolate short gaps, and return the canonical table.

    ``df`` holds at least ``TRACK_COLUMNS`` in file order (one dataset and period); ``row_numbers``
    gives each row's line in ``source`` for error messages. Exact duplicate rows must already be
    dropped. Raises :class:`DataError` naming ``source`` and the row for frames that go backwards
    or repeat within a vehicle, or a gap longer than ``max_gap_frames`` missing frames.
    Interpolated gaps are counted in ``report`` under ``read``.
    """
    missing = [c for c in TRACK_COLUMNS if c not in df.columns]
    if missing:
        raise DataError(f"missing column(s) {missing}", file=source)
    if df.empty:
        raise DataError("no rows", file=source)
    rows = np.arange(2, len(df) + 2) if row_numbers is None else np.asarray(row_numbers)
    df = df.loc[:, list(TRACK_COLUMNS)].reset_index(drop=True)

    vid = df["vehicle_id"].to_numpy()
    frame = df["frame"].to_numpy()
    # A stable sort by vehicle keeps the file order within a vehicle, where it is checked.
    order = np.argsort(vid, kind="stable")
    vid_s, frame_s, rows_s = vid[order], frame[order], rows[order]
    same_vehicle = vid_s[1:] == vid_s[:-1]
    step = np.diff(frame_s)
    bad = np.flatnonzero(same_vehicle & (step <= 0))
    if bad.size:
        i = bad[0] + 1
        kind = "repeats" if step[bad[0]] == 0 else "goes backwards"
        raise DataError(
            f"frame {frame_s[i]} of vehicle {vid_s[i]} {kind} (previous frame {frame_s[i - 1]})",
            file=source,
            row=int(rows_s[i]),
            column="frame",
        )
    gap = same_vehicle & (step > 1)
    too_long = np.flatnonzero(gap & (step - 1 > max_gap_frames))
    if too_long.size:
        i = too_long[0] + 1
        raise DataError(
            f"vehicle {vid_s[i]} misses {step[too_long[0]] - 1} frames before frame {frame_s[i]} "
            f"(at most {max_gap_frames} are interpolated)",
            file=source,
            row=int(rows_s[i]),
            column="frame",
        )
    df = df.iloc[order].reset_index(drop=True)
    n_gaps = int(gap.sum())
    if n_gaps:
        df = _interpolate_gaps(df)
        report.count("read", "gaps_interpolated", n_gaps)
        report.count("read", "frames_interpolated", int((step[gap] - 1).sum()))
    return df.astype(TRACK_DTYPES)


def _interpolate_gaps(df: pd.DataFrame) -> pd.DataFrame:
    """Fill missing frames of each vehicle linearly in x, y; carry lane and sizes forward."""
    pieces = []
    for _, track in df.groupby("vehicle_id", sort=False):
        full = np.arange(track["frame"].iloc[0], track["frame"].iloc[-1] + 1)
        if len(full) == len(track):
            pieces.append(track)
            continue
        filled = track.set_index("frame").reindex(full)
        filled[["x", "y"]] = filled[["x", "y"]].interpolate(method="index")
        filled = filled.ffill()
        pieces.append(filled.rename_axis("frame").reset_index())
    return pd.concat(pieces, ignore_index=True)[list(TRACK_COLUMNS)]


LENGTH_RANGE_M = (2.0, 25.0)
"""Median vehicle lengths (m) that a highway sample can have."""

LANE_SPACING_RANGE_M = (2.5, 5.5)
"""Distances (m) between neighbouring lane centres of a highway."""


def lane_spacing(df: pd.DataFrame) -> float | None:
    """Distance between neighbouring lane centres (m) seen in a tracks table; None below 2 lanes.

    A lane's centre is the median ``x`` of its rows. Occupied lanes need not be neighbours (a
    small sample can hold lanes 1, 3 and 5 only), so each gap between consecutive occupied
    lanes is divided by the number of lane widths it spans; the median of these per-lane gaps
    is returned. The median, not the smallest, because ramp lanes (NGSIM's 7 on-ramp and 8
    off-ramp) can lie side by side at the same ``x``.
    """
    centres = df.groupby("lane")["x"].median().sort_index()
    if len(centres) < 2:
        return None
    lanes = centres.index.to_numpy(dtype=np.float64)
    per_lane = np.diff(centres.to_numpy()) / np.diff(lanes)
    return float(np.median(np.abs(per_lane)))


def check_plausible_units(
    df: pd.DataFrame, *, source: str, unit: str, lanes_from_positions: bool = False
) -> None:
    """Refuse tracks whose geometry says they are in other units than ``unit`` claims.

    Works on a canonical (already converted to metres) table: highway lanes are 2.5-5.5 m apart
    (:func:`lane_spacing`) and cars 2-25 m long. A file in metres read as feet shrinks both by
    0.3048, one in feet read as metres stretches them by 3.28, and either falls outside these
    ranges. With ``lanes_from_positions`` (lanes inferred from ``x`` with configured edges) the
    spacing of the lanes is that of the edges, not a property of the file, and is not checked.
    """
    lengths = df["length"].to_numpy()
    lengths = lengths[lengths > 0]
    if lengths.size:
        median_length = float(np.median(lengths))
        low, high = LENGTH_RANGE_M
        if not low <= median_length <= high:
            raise DataError(
                f"median vehicle length is {median_length:.2f} m after reading as {unit} "
                f"(expected {low:g}-{high:g} m); are the values in {unit}?",
                file=source,
                column="length",
            )
    if lanes_from_positions:
        return
    spacing = lane_spacing(df)
    low, high = LANE_SPACING_RANGE_M
    if spacing is not None and not low <= spacing <= high:
        raise DataError(
            f"lanes are {spacing:.2f} m apart after reading as {unit} (median distance between "
            f"neighbouring lane centres; expected {low:g}-{high:g} m); are the values in {unit}?",
            file=source,
            column="x",
        )


_STRING_COLUMNS = ("dataset", "period")


def save_tracks(path, tracks: pd.DataFrame, fingerprint: str) -> None:
    """Save a tracks table as tensors (strings as category codes), loadable without unpickling."""
    import torch

    tensors, categories = {}, {}
    for column in tracks.columns:
        values = tracks[column]
        if column in _STRING_COLUMNS:
            cat = pd.Categorical(values.astype(str))
            tensors[column] = torch.from_numpy(cat.codes.astype(np.int64))
            categories[column] = [str(c) for c in cat.categories]
        else:
            tensors[column] = torch.from_numpy(values.to_numpy().copy())
    save_tensors(
        path, tensors, {"columns": list(tracks.columns), "categories": categories}, fingerprint
    )


def load_tracks(path, expected_fingerprint: str | None = None) -> pd.DataFrame:
    """Load what :func:`save_tracks` wrote (raises StaleArtefactError on a fingerprint mismatch)."""

    tensors, meta, _ = load_tensors(path, expected_fingerprint)
    data = {}
    for column in meta["columns"]:
        values = tensors[column].numpy()
        if column in meta["categories"]:
            data[column] = np.asarray(meta["categories"][column], dtype=object)[values]
        else:
            data[column] = values
    return pd.DataFrame(data)
