"""The three CSV files of a highD recording, read and checked cell by cell.

``XX_recordingMeta.csv`` gives the frame rate and lane markings (:class:`RecordingMeta`),
``XX_tracksMeta.csv`` one row per vehicle (class, drivingDirection), ``XX_tracks.csv`` one row
per vehicle and frame. Every refusal is a :class:`DataError` naming the file, the row (data row
i is file row i + 2) and the column.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from unpred.data.readers.archives import is_number
from unpred.data.readers.highd_carriageway import LOWER, UPPER, Carriageway
from unpred.utils.errors import DataError

TRACK_FILE_COLUMNS = ("frame", "id", "x", "y", "width", "height", "laneId")
META_FILE_COLUMNS = ("id", "class", "drivingDirection")
RECORDING_FILE_COLUMNS = ("frameRate", "upperLaneMarkings", "lowerLaneMarkings")
CLASS_CODES = {"car": 2, "truck": 3, "bus": 3}
"""highD class (case-insensitive) -> canonical v_class."""


@dataclass(frozen=True)
class RecordingMeta:
    """What the reader needs from ``XX_recordingMeta.csv``."""

    frame_rate: float
    upper: Carriageway
    lower: Carriageway

    def carriageway(self, direction: int) -> Carriageway:
        return self.upper if direction == UPPER else self.lower


def recording_paths(folder: str | Path, recording: str) -> dict[str, Path]:
    """The three files of ``recording``: keys "tracks", "tracksMeta", "recordingMeta"."""
    folder = Path(folder)
    return {
        part: folder / f"{recording}_{part}.csv"
        for part in ("tracks", "tracksMeta", "recordingMeta")
    }


def read_recording_meta(path: Path, recording: str) -> RecordingMeta:
    """Frame rate and lane markings from ``XX_recordingMeta.csv`` (its first data row)."""
    df = _read_csv(path, RECORDING_FILE_COLUMNS, optional=("id",))
    if df.empty:
        raise DataError("no data row", file=path)
    if "id" in df.columns and recording.isdigit():
        rec_id = _numeric(df.iloc[:1], "id", path, integer=True)[0]
        if rec_id != int(recording):
            raise DataError(
                f"recording id is {rec_id}, but the file name says {recording!r}",
                file=path,
                row=2,
                column="id",
            )
    frame_rate = float(_numeric(df.iloc[:1], "frameRate", path)[0])
    if frame_rate <= 0:
        raise DataError(
            f"frame rate must be positive, got {frame_rate:g}", file=path, row=2, column="frameRate"
        )
    upper = _lane_markings(df, "upperLaneMarkings", path)
    lower = _lane_markings(df, "lowerLaneMarkings", path)
    if upper[-1] >= lower[0]:
        raise DataError(
            f"upper carriageway ends at y={upper[-1]:g} below the lower one's start y={lower[0]:g}",
            file=path,
            row=2,
            column="lowerLaneMarkings",
        )
    return RecordingMeta(frame_rate, Carriageway(UPPER, upper), Carriageway(LOWER, lower))


def _lane_markings(df: pd.DataFrame, column: str, path: Path) -> np.ndarray:
    """``"8.51;12.59;16.43"`` -> array (L + 1,), at least two markings, strictly ascending."""
    text = str(df[column].iloc[0]).strip()
    try:
        marks = np.array([float(v) for v in text.split(";") if v.strip()], dtype=np.float64)
    except ValueError:
        raise DataError(
            f"lane markings must be numbers separated by ';', got {text!r}",
            file=path,
            row=2,
            column=column,
        ) from None
    if len(marks) < 2 or not np.all(np.isfinite(marks)) or np.any(np.diff(marks) <= 0):
        raise DataError(
            f"need at least two strictly ascending lane markings, got {text!r}",
            file=path,
            row=2,
            column=column,
        )
    return marks


def read_tracks_meta(path: Path) -> pd.DataFrame:
    """One row per vehicle of ``XX_tracksMeta.csv``, indexed by id: v_class, direction, row."""
    df = _read_csv(path, META_FILE_COLUMNS)
    rows = np.arange(2, len(df) + 2)
    ids = _numeric(df, "id", path, integer=True)
    direction = _numeric(df, "drivingDirection", path, integer=True)
    bad = np.flatnonzero((direction != UPPER) & (direction != LOWER))
    if bad.size:
        raise DataError(
            f"drivingDirection must be {UPPER} or {LOWER}, got {direction[bad[0]]}",
            file=path,
            row=int(rows[bad[0]]),
            column="drivingDirection",
        )
    names = df["class"].astype(str).str.strip().str.lower()
    v_class = names.map(CLASS_CODES)
    unknown = np.flatnonzero(v_class.isna().to_numpy())
    if unknown.size:
        raise DataError(
            f"unknown vehicle class {df['class'].iloc[unknown[0]]!r} "
            f"(expected one of Car, Truck, Bus)",
            file=path,
            row=int(rows[unknown[0]]),
            column="class",
        )
    repeated = np.flatnonzero(pd.Series(ids).duplicated().to_numpy())
    if repeated.size:
        raise DataError(
            f"vehicle id {ids[repeated[0]]} appears twice",
            file=path,
            row=int(rows[repeated[0]]),
            column="id",
        )
    return pd.DataFrame(
        {"v_class": v_class.to_numpy(dtype=np.int64), "direction": direction, "row": rows},
        index=pd.Index(ids, name="id"),
    )


def read_tracks_file(path: Path) -> pd.DataFrame:
    """The used columns of ``XX_tracks.csv`` as numbers, plus ``row`` (the file line)."""
    _refuse_ngsim(path)
    df = _read_csv(path, TRACK_FILE_COLUMNS)
    if df.empty:
        raise DataError("no data rows", file=path)
    out = pd.DataFrame({"row": np.arange(2, len(df) + 2)})
    for column in TRACK_FILE_COLUMNS:
        integer = column in ("frame", "id", "laneId")
        out[column] = _numeric(df, column, path, integer=integer)
    return out


def _refuse_ngsim(path: Path) -> None:
    """An NGSIM trajectory file (headerless .txt or named-column CSV) is not highD."""
    with open(path, encoding="utf-8-sig", errors="replace") as f:
        first = f.readline().strip()
    tokens = first.split()
    names = {name.strip().strip('"').lower() for name in first.split(",")}
    looks_txt = "," not in first and len(tokens) >= 10 and all(is_number(t) for t in tokens)
    if looks_txt or {"vehicle_id", "local_x"} <= names:
        raise DataError(
            "this is an NGSIM trajectory file, not a highD tracks file (read it with the "
            "NGSIM reader)",
            file=path,
            row=1,
        )


def _read_csv(
    path: Path, required: tuple[str, ...], optional: tuple[str, ...] = ()
) -> pd.DataFrame:
    """The ``required`` (and present ``optional``) columns of a highD CSV, refusing missing ones
    by name; data row i is file row i + 2."""
    try:
        header = [str(c) for c in pd.read_csv(path, nrows=0, encoding="utf-8-sig").columns]
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as err:
        raise DataError(f"not a readable CSV file ({err})", file=path) from None
    names = [c.strip() for c in header]
    missing = [c for c in required if c not in names]
    if missing:
        raise DataError(
            f"missing column(s) {missing}; the file has {names}", file=path, column=missing[0]
        )
    wanted = set(required) | set(optional)
    try:
        # Blank lines are kept as empty rows so that data row i stays file row i + 2.
        df = pd.read_csv(
            path,
            encoding="utf-8-sig",
            usecols=lambda c: c.strip() in wanted,
            skip_blank_lines=False,
            low_memory=False,
        )
    except (pd.errors.ParserError, UnicodeDecodeError) as err:
        raise DataError(f"not a readable CSV file ({err})", file=path) from None
    return df.rename(columns=lambda c: c.strip())


def _numeric(df: pd.DataFrame, column: str, path: Path, *, integer: bool = False) -> np.ndarray:
    """Column as float64 (or int64 if ``integer``); DataError at the first bad cell."""
    raw = df[column]
    values = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        i = int(bad[0])
        cell = raw.iloc[i]
        what = "empty value" if pd.isna(cell) else f"not a finite number: {cell!r}"
        raise DataError(what, file=path, row=i + 2, column=column)
    if not integer:
        return values
    fractional = np.flatnonzero(values != np.round(values))
    if fractional.size:
        i = int(fractional[0])
        raise DataError(
            f"expected an integer, got {raw.iloc[i]!r}", file=path, row=i + 2, column=column
        )
    return values.astype(np.int64)
