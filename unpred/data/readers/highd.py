"""highD reader (SPEC 0, 2.1): one recording's three CSV files -> the canonical raw tracks table.

A highD recording ``XX`` is ``XX_tracks.csv`` (one row per vehicle and frame),
``XX_tracksMeta.csv`` (one row per vehicle: class, drivingDirection, ...) and
``XX_recordingMeta.csv`` (one row: frameRate, upperLaneMarkings, lowerLaneMarkings, ...).

Image frame of the files (metres): X to the right, Y downward; ``x``, ``y`` are the upper-left
corner of the bounding box, ``width`` its extent along X (the vehicle's length) and
``height`` its extent along Y (the vehicle's width). drivingDirection 1 is the upper
carriageway (smaller Y), travelling toward -X; 2 the lower one, travelling toward +X.
Germany drives on the right, so each carriageway's median side is the side facing the other
carriageway: the largest Y of the upper one, the smallest Y of the lower one.

Scenario frame of the output (SPEC 0), per carriageway, from the bounding-box centre (Xc, Yc):
- direction 1: x = Y_med - Yc, y = -Xc   with Y_med = the upper carriageway's last marking
- direction 2: x = Yc - Y_med, y = Xc    with Y_med = the lower carriageway's first marking
so y grows along the direction of travel, x grows to the right of it, and x = 0 is the
median-side marking. Both maps are distance-preserving (the image frame is left-handed, so in
coordinates each is a reflection, but physically it keeps left and right). Lanes are
numbered from the markings, 1 = the lane next to the median (the leftmost in the direction of
travel); rows whose centre lies beyond the carriageway's outer markings (the areas that
highD's laneId counts as its first and last ids of a direction) are dropped and counted.

Time: original frame n is at t = n / frameRate. Each track is resampled to the 10 Hz grid
t = k * DT for k = ceil(t_first / DT) .. floor(t_last / DT) by linear interpolation of the
centre; lane and sizes come from the nearest original frame (the earlier one on a tie).
Grid points inside a hole in the original frames are left out, so the canonical gap rule of
:func:`unpred.data.tracks.finalize_tracks` (interpolate and count, or refuse) applies to them.
Each driving direction becomes its own period ``"{recording}_dir1"`` / ``"{recording}_dir2"``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from unpred.data.report import DataReport
from unpred.data.tracks import DT, check_plausible_units, finalize_tracks
from unpred.utils.errors import DataError

log = logging.getLogger(__name__)

UPPER, LOWER = 1, 2
"""highD drivingDirection values: upper carriageway (toward -X), lower one (toward +X)."""

TRACK_FILE_COLUMNS = ("frame", "id", "x", "y", "width", "height", "laneId")
META_FILE_COLUMNS = ("id", "class", "drivingDirection")
RECORDING_FILE_COLUMNS = ("frameRate", "upperLaneMarkings", "lowerLaneMarkings")
CLASS_CODES = {"car": 2, "truck": 3, "bus": 3}
"""highD class (case-insensitive) -> canonical v_class."""

_TIME_TOL = 1e-9
"""Slack, in frames, for float round-off when deciding whether a 10 Hz time falls on an original
frame or a grid bound on a track end."""
_LANE_ID_DISAGREEMENT_WARN = 0.01
"""Fraction of rows whose laneId contradicts the markings above which the log warns."""
_WRONG_WAY_M = 1.0
"""A track may drift this far against its direction (a stopped car's jitter) before it is an
error in drivingDirection."""


@dataclass(frozen=True)
class Carriageway:
    """One driving direction of a recording and its map into the scenario frame.

    ``markings`` are the image Y of its lane markings, ascending, shape (L + 1,) for L lanes.
    """

    direction: int
    markings: np.ndarray

    @property
    def n_lanes(self) -> int:
        return len(self.markings) - 1

    @property
    def _median_y(self) -> float:
        return float(self.markings[-1] if self.direction == UPPER else self.markings[0])

    def to_scenario(self, xc: np.ndarray, yc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Image centre (Xc, Yc), each (N,), -> scenario (x lateral, y longitudinal), each (N,)."""
        xc = np.asarray(xc, dtype=np.float64)
        yc = np.asarray(yc, dtype=np.float64)
        if self.direction == UPPER:
            return self._median_y - yc, -xc
        return yc - self._median_y, xc.copy()

    def lateral_markings(self) -> np.ndarray:
        """Scenario x of the markings, ascending from 0 at the median side, shape (L + 1,)."""
        x, _ = self.to_scenario(np.zeros(len(self.markings)), self.markings)
        return np.sort(x)

    def lane_of(self, x: np.ndarray) -> np.ndarray:
        """Lane (1 = median side .. L) of scenario lateral positions ``x`` (N,); 0 or L + 1 for
        positions beyond the outer markings. A centre exactly on a marking counts to the lane
        on its right."""
        return np.searchsorted(self.lateral_markings(), np.asarray(x), side="right").astype(
            np.int64
        )

    def highd_lane_id(self, lane: np.ndarray, n_upper_lanes: int) -> np.ndarray:
        """The laneId highD writes for ``lane`` (N,) if it numbers the areas from the top, the
        median being one area; used only to check the files, never to label lanes."""
        lane = np.asarray(lane, dtype=np.int64)
        if self.direction == UPPER:
            return n_upper_lanes + 2 - lane
        return n_upper_lanes + 2 + lane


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


def read_highd(
    folder: str | Path,
    recording: str,
    *,
    report: DataReport,
    dataset: str = "highd",
    default_length_m: float = 4.5,
    max_gap_frames: int = 10,
) -> pd.DataFrame:
    """Both driving directions of highD ``recording`` (e.g. "01") in ``folder`` as one canonical
    raw tracks table (:mod:`unpred.data.tracks`), periods ``"{recording}_dir1"`` and
    ``"{recording}_dir2"``, vehicle ids as in the files.

    A non-positive length is replaced by ``default_length_m`` (counted); ``max_gap_frames`` is
    the longest hole, in 10 Hz frames, that is interpolated. Raises :class:`DataError` naming
    the file, row and column for a missing file or column, a non-numeric or empty value,
    frames that do not increase within a vehicle, a hole that is too long, an unknown class or
    direction, a track moving against its drivingDirection, an NGSIM file in place of highD,
    or positions whose geometry says they are not in metres.
    """
    recording = str(recording)
    paths = recording_paths(folder, recording)
    for path in paths.values():
        if not path.is_file():
            raise DataError(f"missing highD file of recording {recording!r}", file=path)
    meta = read_recording_meta(paths["recordingMeta"], recording)
    vehicles = read_tracks_meta(paths["tracksMeta"])
    rows = read_tracks_file(paths["tracks"])
    report.count("read", "highd_rows", len(rows))
    rows = _join_vehicles(rows, vehicles, paths["tracks"])
    _check_frame_order(rows, paths["tracks"])
    rows = _default_lengths(rows, default_length_m, report)

    tables = []
    for direction in (UPPER, LOWER):
        period = f"{recording}_dir{direction}"
        part = rows[rows["direction"].to_numpy() == direction]
        table = _read_direction(part, meta, direction, vehicles, paths, report)
        if table.empty:
            log.warning("%s: no vehicles in driving direction %d", paths["tracks"], direction)
            continue
        table.insert(0, "period", period)
        table.insert(0, "dataset", dataset)
        row_numbers = table.pop("row").to_numpy()
        table = finalize_tracks(
            table,
            source=str(paths["tracks"]),
            report=report,
            max_gap_frames=max_gap_frames,
            row_numbers=row_numbers,
        )
        check_plausible_units(table, source=str(paths["tracks"]), unit="m")
        tables.append(table)
    if not tables:
        raise DataError("no vehicle rows on either carriageway", file=paths["tracks"])
    out = pd.concat(tables, ignore_index=True)
    log.info(
        "%s: %d vehicles, %d rows at 10 Hz from %d rows at %g Hz",
        paths["tracks"],
        out.groupby("period")["vehicle_id"].nunique().sum(),
        len(out),
        len(rows),
        meta.frame_rate,
    )
    return out


# --- the three files --------------------------------------------------------------------------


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
    looks_txt = "," not in first and len(tokens) >= 10 and all(_is_number(t) for t in tokens)
    if looks_txt or {"vehicle_id", "local_x"} <= names:
        raise DataError(
            "this is an NGSIM trajectory file, not a highD tracks file (read it with the "
            "NGSIM reader)",
            file=path,
            row=1,
        )


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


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


# --- checks on the joined rows ----------------------------------------------------------------


def _join_vehicles(rows: pd.DataFrame, vehicles: pd.DataFrame, path: Path) -> pd.DataFrame:
    """Add v_class and direction from tracksMeta; every track id must be described there."""
    known = np.isin(rows["id"].to_numpy(), vehicles.index.to_numpy())
    if not known.all():
        i = int(np.flatnonzero(~known)[0])
        raise DataError(
            f"vehicle {rows['id'].iloc[i]} has no row in the tracksMeta file",
            file=path,
            row=int(rows["row"].iloc[i]),
            column="id",
        )
    info = vehicles.loc[rows["id"].to_numpy()]
    rows = rows.copy()
    rows["v_class"] = info["v_class"].to_numpy()
    rows["direction"] = info["direction"].to_numpy()
    return rows


def _check_frame_order(rows: pd.DataFrame, path: Path) -> None:
    """Frames must strictly increase within each vehicle, in file order."""
    vid = rows["id"].to_numpy()
    order = np.argsort(vid, kind="stable")
    vid_s = vid[order]
    frame_s = rows["frame"].to_numpy()[order]
    step = np.diff(frame_s)
    bad = np.flatnonzero((vid_s[1:] == vid_s[:-1]) & (step <= 0))
    if bad.size:
        i = order[bad[0] + 1]
        kind = "repeats" if step[bad[0]] == 0 else "goes backwards"
        raise DataError(
            f"frame {frame_s[bad[0] + 1]} of vehicle {vid_s[bad[0] + 1]} {kind} "
            f"(previous frame {frame_s[bad[0]]})",
            file=path,
            row=int(rows["row"].iloc[i]),
            column="frame",
        )


def _default_lengths(
    rows: pd.DataFrame, default_length_m: float, report: DataReport
) -> pd.DataFrame:
    """Replace non-positive lengths (``width``) by the default and count them. Non-positive
    widths (``height``) are refused instead (:func:`_check_widths`): nothing says which
    default would put the centre in the right lane."""
    short = rows["width"].to_numpy() <= 0
    if short.any():
        rows = rows.copy()
        rows.loc[short, "width"] = default_length_m
        report.count("read", "highd_lengths_defaulted", int(short.sum()))
    return rows


def _check_widths(rows: pd.DataFrame, path: Path) -> None:
    bad = np.flatnonzero(rows["height"].to_numpy() <= 0)
    if bad.size:
        raise DataError(
            f"vehicle width must be positive, got {rows['height'].iloc[bad[0]]:g}",
            file=path,
            row=int(rows["row"].iloc[bad[0]]),
            column="height",
        )


# --- one driving direction --------------------------------------------------------------------


def _read_direction(
    rows: pd.DataFrame,
    meta: RecordingMeta,
    direction: int,
    vehicles: pd.DataFrame,
    paths: dict[str, Path],
    report: DataReport,
) -> pd.DataFrame:
    """Rows of one carriageway -> scenario frame, lanes, 10 Hz (columns of the canonical table
    without dataset/period, plus ``row``)."""
    if rows.empty:
        return rows
    _check_widths(rows, paths["tracks"])
    road = meta.carriageway(direction)
    rows = rows.iloc[np.argsort(rows["id"].to_numpy(), kind="stable")].reset_index(drop=True)
    xc = rows["x"].to_numpy() + rows["width"].to_numpy() / 2
    yc = rows["y"].to_numpy() + rows["height"].to_numpy() / 2
    x, y = road.to_scenario(xc, yc)
    lane = road.lane_of(x)
    rows = rows.assign(sx=x, sy=y, lane=lane)

    # Before any row is dropped: a wrong drivingDirection would also put the whole track
    # off this carriageway, where it would vanish as "off the road" instead of being reported.
    _check_travel_direction(rows, vehicles, direction, paths["tracksMeta"])
    on_road = (lane >= 1) & (lane <= road.n_lanes)
    report.count("read", "highd_rows_off_carriageway", int((~on_road).sum()))
    rows = _longest_run_on_road(rows, on_road, report)
    if rows.empty:
        return rows
    _check_lane_ids(rows, road, meta.upper.n_lanes, paths["tracks"], report)

    frames = rows["frame"].to_numpy()
    same = rows["id"].to_numpy()[1:] == rows["id"].to_numpy()[:-1]
    report.count("read", "highd_frame_holes", int((same & (np.diff(frames) > 1)).sum()))
    out = resample_tracks(
        rows["id"].to_numpy(),
        frames,
        rows[["sx", "sy"]].to_numpy(),
        rows[["lane", "width", "height", "v_class", "row"]].to_numpy(),
        meta.frame_rate,
    )
    interp, nearest, vid, frame10 = out
    n_before = rows["id"].nunique()
    n_after = len(np.unique(vid))
    report.count("read", "highd_vehicles_shorter_than_dt", n_before - n_after)
    return pd.DataFrame(
        {
            "vehicle_id": vid,
            "frame": frame10,
            "x": interp[:, 0],
            "y": interp[:, 1],
            "lane": nearest[:, 0].astype(np.int64),
            "length": nearest[:, 1],
            "width": nearest[:, 2],
            "v_class": nearest[:, 3].astype(np.int64),
            "row": nearest[:, 4].astype(np.int64),
        }
    )


def _longest_run_on_road(
    rows: pd.DataFrame, on_road: np.ndarray, report: DataReport
) -> pd.DataFrame:
    """Keep, per vehicle, its longest stretch of consecutive rows inside the carriageway.

    Vehicle ids stay as in the file and a canonical track has no holes, so a vehicle that
    leaves the carriageway and comes back keeps only its longest stretch (the rest counted).
    ``rows`` is sorted by vehicle.
    """
    vid = rows["id"].to_numpy()
    new_run = np.r_[True, (vid[1:] != vid[:-1]) | (on_road[1:] != on_road[:-1])]
    run = np.cumsum(new_run)
    runs = pd.DataFrame({"vid": vid, "run": run, "on": on_road})
    sizes = runs[runs["on"]].groupby(["vid", "run"]).size().reset_index(name="n")
    # The first of equally long stretches wins: sort by length, stable on the run order.
    best = sizes.sort_values("n", ascending=False, kind="stable").drop_duplicates("vid")
    keep = np.isin(run, best["run"].to_numpy())
    report.count("read", "highd_rows_cut_off_track", int((on_road & ~keep).sum()))
    return rows[keep].reset_index(drop=True)


def _check_lane_ids(
    rows: pd.DataFrame, road: Carriageway, n_upper_lanes: int, path: Path, report: DataReport
) -> None:
    """Count rows whose laneId disagrees with the lane the markings give; warn if many do."""
    if rows.empty:
        return
    expected = road.highd_lane_id(rows["lane"].to_numpy(), n_upper_lanes)
    disagree = int((rows["laneId"].to_numpy() != expected).sum())
    report.count("read", "highd_lane_id_disagreements", disagree)
    if disagree > _LANE_ID_DISAGREEMENT_WARN * len(rows):
        log.warning(
            "%s: laneId disagrees with the lane markings on %d of %d rows of direction %d; "
            "lanes are taken from the markings",
            path,
            disagree,
            len(rows),
            road.direction,
        )


def _check_travel_direction(
    rows: pd.DataFrame, vehicles: pd.DataFrame, direction: int, path: Path
) -> None:
    """Each track must advance along +y of the scenario frame, as its drivingDirection says."""
    if rows.empty:
        return
    ends = rows.groupby("id", sort=False)["sy"].agg(["first", "last"])
    wrong = ends.index[(ends["last"] - ends["first"]) < -_WRONG_WAY_M]
    if len(wrong):
        vid = wrong[0]
        toward = "-x" if direction == UPPER else "+x"
        raise DataError(
            f"vehicle {vid} has drivingDirection {direction} (toward {toward}) but moves the "
            f"other way",
            file=path,
            row=int(vehicles.loc[vid, "row"]),
            column="drivingDirection",
        )


# --- resampling -------------------------------------------------------------------------------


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
