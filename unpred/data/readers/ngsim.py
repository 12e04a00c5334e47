"""NGSIM US-101 / I-80 reader: the three forms the data come in, one canonical table out.

Formats, told apart by the first non-blank line of the file:
- ``original``: the 18-column whitespace ``.txt`` without header
  (``trajectories-0750am-0805am.txt``, ...), columns :data:`ORIGINAL_COLUMNS`.
- ``datagov``: a file with a ``Location`` column, such as the data.gov combined CSV (the 18
  names with ``v_length`` in lower case, then O_Zone, D_Zone, Int_ID, Section_ID, Direction,
  Movement, and Location last). It holds every location and period in no particular order,
  reuses Vehicle_ID across them and repeats rows. Rows are kept where Location matches
  ``location`` (case, spaces and dashes ignored: "us-101" = "US101").
- ``subset``: any other file with a header naming at least Vehicle_ID, Frame_ID or
  Global_Time, Local_X and Local_Y; names are matched ignoring case and punctuation, and the
  aliases of :data:`COLUMN_ALIASES` are accepted. Frames must be in order in the file.

Any of them may be compressed as downloaded (``X.gz``, or a member of ``X.zip``; see
:mod:`unpred.data.readers.archives`).

Periods: in every file with Global_Time, rows are kept where the local clock time of
Global_Time lies in ``[start, end)`` (a file may hold several periods, or a whole morning).
Where Frame_ID is present too, ``Global_Time - 100 * Frame_ID`` is constant within one original
period file, so rows of a neighbouring period that overlap the time window are recognised by
it and dropped. A file without Global_Time is one period: ``start``/``end`` are not applied,
with a warning. ``location`` is used only by files with a Location column.

Conversions (docs/method/conventions.md, docs/method/data.md): feet -> metres; x = Local_X
(lateral, grows to the right); y = Local_Y - length / 2 (Local_Y is the front centre); frame =
Frame_ID, or Global_Time (ms) / 100 counted from the earliest time of the period; lane =
Lane_ID, or, without it, inferred from Local_X with ``lane_boundaries_ft`` (points off the
lanes are dropped; a vehicle that leaves the lanes and comes back keeps its longest stretch on
them). All lanes, ramps included, stay in the table: excluding ramp lanes is the lane-change
stage's job.

A real period is about 1.5 million rows; the file is parsed by pandas' C engine in chunks of
:data:`CHUNK_ROWS` rows, so that a multi-gigabyte data.gov file is filtered as it is read.
"""

from __future__ import annotations

import logging
import re
import zoneinfo
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd

from unpred.data.lanes import OUTSIDE, check_boundaries, infer_lanes
from unpred.data.readers.archives import READ_ERRORS, TextSource, is_number, open_source
from unpred.data.report import DataReport
from unpred.data.tracks import FEET, check_plausible_units, finalize_tracks
from unpred.utils.errors import ConfigError, DataError

log = logging.getLogger(__name__)

ORIGINAL_COLUMNS = (
    "Vehicle_ID",
    "Frame_ID",
    "Total_Frames",
    "Global_Time",
    "Local_X",
    "Local_Y",
    "Global_X",
    "Global_Y",
    "v_Length",
    "v_Width",
    "v_Class",
    "v_Vel",
    "v_Acc",
    "Lane_ID",
    "Preceding",
    "Following",
    "Space_Headway",
    "Time_Headway",
)
"""Columns of the original headerless ``.txt`` files, in file order (feet, ms, ft/s)."""

COLUMN_ALIASES: dict[str, tuple[str, ...]] = {
    "Vehicle_ID": ("vehicleid", "vehid", "vid"),
    "Frame_ID": ("frameid", "frame"),
    "Global_Time": ("globaltime", "globaltimems"),
    "Local_X": ("localx",),
    "Local_Y": ("localy",),
    "v_Length": ("vlength", "length", "vehiclelength"),
    "v_Width": ("vwidth", "width", "vehiclewidth"),
    "v_Class": ("vclass", "class", "vehicleclass"),
    "Lane_ID": ("laneid", "lane"),
    "Location": ("location",),
    "v_Vel": ("vvel", "velocity", "speed"),
    "v_Acc": ("vacc", "acceleration"),
}
"""NGSIM column -> the spellings accepted for it, lower case with punctuation removed."""

REQUIRED_COLUMNS = ("Vehicle_ID", "Local_X", "Local_Y")
"""Besides these, a file needs Frame_ID or Global_Time."""

INTEGER_COLUMNS = ("Vehicle_ID", "Frame_ID", "Lane_ID", "v_Class")

HIGHD_SIGNATURES = (
    ("tracks", frozenset({"id", "frame", "xvelocity", "yvelocity"})),
    ("tracksMeta", frozenset({"initialframe", "finalframe", "drivingdirection"})),
    ("recordingMeta", frozenset({"framerate", "locationid", "upperlanemarkings"})),
)
"""highD file kinds and column names (normalised) that only highD files have."""

HIGHD_FILE = re.compile(r"^\d+_(tracks|tracksMeta|recordingMeta)\.csv$")

FRAME_MS = 100
"""Milliseconds between NGSIM frames (10 Hz)."""

FRAME_TOLERANCE_MS = 10
"""How far Global_Time may sit off the 100 ms grid before it is called an error."""

PERIOD_GAP_MS = 10_000
"""Global_Time - 100 Frame_ID of two period files differ by minutes; of one file, by nothing."""

DEFAULT_WIDTH_M = 1.8
"""Vehicle width where the file has none (a typical passenger car)."""

DEFAULT_V_CLASS = 2
"""Vehicle class where the file has none: car."""

CHUNK_ROWS = 2_000_000


@dataclass(frozen=True)
class _Layout:
    """How to parse one file: its format, delimiter, where the data start, its columns."""

    kind: Literal["original", "datagov", "subset"]
    sep: str
    skiprows: int  # blank lines before the header or the first data line
    has_header: bool
    file_columns: tuple[str, ...]  # the names as in the file (or ORIGINAL_COLUMNS)
    columns: dict[str, str]  # NGSIM name -> file column, for the columns this reader uses
    has_unnamed: bool = False  # the header has nameless columns, which are not read

    @property
    def first_data_line(self) -> int:
        """1-based line of the first data row."""
        return self.skiprows + (2 if self.has_header else 1)


@dataclass(frozen=True)
class _Window:
    """Local clock-time window ``[start_ms, end_ms)`` (ms after midnight) in ``timezone``."""

    start_ms: int | None
    end_ms: int | None
    timezone: str

    def contains(self, global_time_ms: np.ndarray) -> np.ndarray:
        """``(N,)`` bool: which epoch times (ms) fall in the window, on the local clock."""
        t = pd.DatetimeIndex(pd.to_datetime(global_time_ms, unit="ms", utc=True))
        t = t.tz_convert(self.timezone)
        clock = ((t.hour * 60 + t.minute) * 60 + t.second) * 1000 + t.microsecond // 1000
        clock = np.asarray(clock, dtype=np.int64)
        inside = np.ones(clock.shape, dtype=bool)
        if self.start_ms is not None:
            inside &= clock >= self.start_ms
        if self.end_ms is not None:
            inside &= clock < self.end_ms
        return inside

    @property
    def active(self) -> bool:
        return self.start_ms is not None or self.end_ms is not None

    def describe(self) -> str:
        """``"07:50:00-08:05:00 (America/Los_Angeles)"``, open ends written as ``...``."""
        ends = ["..." if ms is None else _clock_text(ms) for ms in (self.start_ms, self.end_ms)]
        return f"{ends[0]}-{ends[1]} ({self.timezone})"


@dataclass
class _Seen:
    """What the filters saw while reading, for the message when nothing is left."""

    locations: set[str] = field(default_factory=set)
    first_time_ms: int | None = None
    last_time_ms: int | None = None

    def times(self, global_time_ms: np.ndarray) -> None:
        if global_time_ms.size == 0:
            return
        first, last = int(global_time_ms.min()), int(global_time_ms.max())
        self.first_time_ms = first if self.first_time_ms is None else min(self.first_time_ms, first)
        self.last_time_ms = last if self.last_time_ms is None else max(self.last_time_ms, last)


@dataclass(frozen=True)
class PeriodTable:
    """One period as read: the canonical table and the clock of its frames."""

    tracks: pd.DataFrame
    """The canonical raw tracks table (:mod:`unpred.data.tracks`)."""
    time_origin_ms: int | None
    """Global_Time (ms) of frame 0, so a row's Global_Time is ``time_origin_ms + 100 frame``;
    None for a file without Global_Time, whose frames are then its only clock."""

    def row_times_ms(self) -> np.ndarray:
        """``(N,)`` int64 Global_Time of each row of :attr:`tracks` (ms)."""
        if self.time_origin_ms is None:
            raise ValueError("this period's file has no Global_Time")
        return self.time_origin_ms + FRAME_MS * self.tracks["frame"].to_numpy(dtype=np.int64)


def read_ngsim(path: str | Path, **options: Any) -> pd.DataFrame:
    """The canonical table of one NGSIM period: :func:`read_ngsim_period` without its clock."""
    return read_ngsim_period(path, **options).tracks


def read_ngsim_period(
    path: str | Path,
    *,
    dataset: str,
    period: str,
    report: DataReport,
    lane_boundaries_ft: list[float] | None = None,
    location: str | None = None,
    start: str | None = None,
    end: str | None = None,
    timezone: str = "America/Los_Angeles",
    default_length_m: float = 4.5,
    max_gap_frames: int = 10,
    member: str | None = None,
) -> PeriodTable:
    """Read one NGSIM period into the canonical raw tracks table (:mod:`unpred.data.tracks`).

    Args:
        path: an original ``.txt``, the data.gov combined CSV, or a CSV export; plain, ``.gz``
            or inside a ``.zip``.
        dataset, period: the keys written into every row ("us101", "t0").
        report: counts of rows dropped and repaired go under stage ``read``.
        lane_boundaries_ft: lane edges in feet (lane 1 = leftmost), used only without Lane_ID.
        location: for files with a Location column, which location.
        start, end: local clock times ``"HH:MM"`` of the period ``[start, end)``, applied to
            every file with Global_Time.
        timezone: the zone of those clock times.
        default_length_m: vehicle length where the file has none.
        max_gap_frames: longest run of missing frames that is interpolated.
        member: the file to read inside a ``.zip`` archive (see
            :mod:`unpred.data.readers.archives` for the choice without it).

    Returns:
        The table, one row per (vehicle, frame), sorted by vehicle then frame, and the
        Global_Time of its frame 0.

    Raises:
        DataError: bad input, naming the file, the line and the column.
        ConfigError: arguments that cannot work with this file.
    """
    path = Path(path)
    _refuse_non_file(path, str(path))
    window = _parse_window(start, end, timezone)
    text = open_source(path, member)
    source = text.name
    _refuse_highd_name(text.file_name, source)
    layout = _detect_layout(text)
    log.info("reading %s as NGSIM %s format", source, layout.kind)
    if "Lane_ID" not in layout.columns:
        if lane_boundaries_ft is None:
            raise ConfigError(
                f"{source} has no Lane_ID column: give lane_boundaries_ft to infer lanes from "
                "Local_X"
            )
        check_boundaries(lane_boundaries_ft)  # before the file is read, not after
    if layout.kind != "datagov" and location is not None:
        log.debug("%s has no Location column: location is not used", source)
    if window.active and "Global_Time" not in layout.columns and layout.kind != "datagov":
        log.warning(
            "%s has no Global_Time: start/end %s are not applied, the whole file is period %s",
            source,
            window.describe(),
            period,
        )
        window = _Window(None, None, timezone)

    rows, lines = _read_rows(text, layout, location, window, report)
    rows, lines = _drop_duplicates(rows, lines, layout, report)
    _check_values(rows, lines, layout, source)
    if layout.kind == "datagov" or window.active:
        rows, lines = _one_period(rows, lines, layout, source, window, report)
    table = _to_canonical(
        rows,
        lines,
        layout,
        source,
        dataset=dataset,
        period=period,
        report=report,
        lane_boundaries_ft=lane_boundaries_ft,
        default_length_m=default_length_m,
    )
    if layout.kind == "datagov":
        # The data.gov table has no row order, so order is restored rather than checked.
        order = np.lexsort((table["frame"].to_numpy(), table["vehicle_id"].to_numpy()))
        table, lines = table.iloc[order].reset_index(drop=True), lines[order]
    tracks = finalize_tracks(
        table, source=source, report=report, max_gap_frames=max_gap_frames, row_numbers=lines
    )
    lanes_inferred = "Lane_ID" not in layout.columns
    if lanes_inferred:
        tracks = _keep_on_lanes(tracks, source, lane_boundaries_ft, report)
    check_plausible_units(tracks, source=source, unit="feet", lanes_from_positions=lanes_inferred)
    log.info(
        "%s: %d rows, %d vehicles (%s %s)",
        source,
        len(tracks),
        tracks["vehicle_id"].nunique(),
        dataset,
        period,
    )
    return PeriodTable(tracks, _time_origin(rows, layout))


def _time_origin(rows: pd.DataFrame, layout: _Layout) -> int | None:
    """Global_Time (ms) of frame 0 of the period read from ``rows`` (None without it)."""
    if "Global_Time" not in layout.columns:
        return None
    time = rows[layout.columns["Global_Time"]].to_numpy().astype(np.int64)
    if "Frame_ID" not in layout.columns:
        return int(time.min())  # frames are counted from the earliest time (see _frames)
    frame = rows[layout.columns["Frame_ID"]].to_numpy().astype(np.int64)
    return int(np.round(np.median(time - FRAME_MS * frame)))


def _clock_text(ms_after_midnight: int) -> str:
    seconds = ms_after_midnight // 1000
    return f"{seconds // 3600:02d}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


def local_time_text(global_time_ms: int, timezone: str) -> str:
    """An epoch time (ms) as local date and clock time, to the tenth of a second."""
    t = pd.Timestamp(global_time_ms, unit="ms", tz="UTC").tz_convert(timezone)
    return f"{t.strftime('%Y-%m-%d %H:%M:%S')}.{t.microsecond // 100_000}"


# --- format detection -------------------------------------------------------------------


def _refuse_non_file(path: Path, source: str) -> None:
    """Raise for a missing path, a folder (naming highD's if it is one), or an empty file."""
    if path.is_dir():
        if any(HIGHD_FILE.match(p.name) for p in path.iterdir()):
            raise DataError(
                "this is a highD folder (XX_tracks.csv, XX_tracksMeta.csv, ...), not an NGSIM "
                "file: read it with the highD reader (reader: highd)",
                file=source,
            )
        raise DataError("is a folder, not an NGSIM trajectory file", file=source)
    if not path.exists():
        raise DataError("no such file", file=source)
    if path.stat().st_size == 0:
        raise DataError("empty file", file=source)


def _refuse_highd_name(file_name: str, source: str) -> None:
    if HIGHD_FILE.match(file_name):
        raise DataError(
            "this is a highD file, not NGSIM: read it with the highD reader (reader: highd)",
            file=source,
        )


def _first_line(text: TextSource) -> tuple[int, str]:
    """``(index, text)`` of the first non-blank line (index 0-based); DataError if none."""
    try:
        with text.open() as stream:
            for index, raw in enumerate(stream):
                line = raw.decode("utf-8")
                if line.strip():
                    return index, line.strip()
    except UnicodeDecodeError as err:
        raise DataError("not a UTF-8 text file", file=text.name) from err
    except READ_ERRORS as err:
        raise DataError(f"cannot read the compressed file ({err})", file=text.name) from err
    raise DataError("empty file (only blank lines)", file=text.name)


def _key(name: str) -> str:
    """Column name compared ignoring case and punctuation: "v_Length" -> "vlength"."""
    return re.sub(r"[^a-z0-9]", "", str(name).lower())


_ALIAS_TO_COLUMN = {
    alias: column for column, aliases in COLUMN_ALIASES.items() for alias in aliases
}


def _detect_layout(text_source: TextSource) -> _Layout:
    """Tell the format from the first non-blank line and map the columns this reader uses."""
    source = text_source.name
    index, text = _first_line(text_source)
    sep = "," if "," in text else r"\s+"
    tokens = [t.strip().strip("\"'") for t in (text.split(",") if sep == "," else text.split())]
    if all(is_number(t) for t in tokens if t):
        if len(tokens) != len(ORIGINAL_COLUMNS):
            raise DataError(
                f"a file without header must be an original NGSIM trajectory file with "
                f"{len(ORIGINAL_COLUMNS)} columns, found {len(tokens)}",
                file=source,
                row=index + 1,
            )
        columns = {c: c for c in ORIGINAL_COLUMNS if c in COLUMN_ALIASES}
        return _Layout("original", sep, index, False, ORIGINAL_COLUMNS, columns)

    try:
        with text_source.open() as stream:
            names = pd.read_csv(stream, sep=sep, skiprows=index, nrows=0, encoding="utf-8").columns
    except (pd.errors.ParserError, ValueError) as err:
        raise DataError(f"cannot read the header: {err}", file=source, row=index + 1) from err
    named = tuple(str(n) for n in names if not str(n).startswith("Unnamed:"))
    _refuse_highd_columns(named, source, index + 1)
    columns = _map_columns(named, source, index + 1)
    kind = "datagov" if "Location" in columns else "subset"
    return _Layout(kind, sep, index, True, named, columns, len(named) < len(names))


def _refuse_highd_columns(names: tuple[str, ...], source: str, row: int) -> None:
    keys = {_key(n) for n in names}
    for kind, signature in HIGHD_SIGNATURES:
        if signature <= keys:
            raise DataError(
                f"this is a highD {kind} file (columns {sorted(signature)}), not NGSIM: read "
                "it with the highD reader (reader: highd)",
                file=source,
                row=row,
            )


def _map_columns(names: tuple[str, ...], source: str, row: int) -> dict[str, str]:
    """NGSIM name -> file column for the recognised names; DataError if a required one lacks."""
    columns: dict[str, str] = {}
    for name in names:
        column = _ALIAS_TO_COLUMN.get(_key(name))
        if column is None:
            continue
        if column in columns:
            raise DataError(
                f"columns {columns[column]!r} and {name!r} both mean {column}",
                file=source,
                row=row,
                column=name,
            )
        columns[column] = name
    missing = [c for c in REQUIRED_COLUMNS if c not in columns]
    if "Frame_ID" not in columns and "Global_Time" not in columns:
        missing.append("Frame_ID or Global_Time")
    if missing:
        raise DataError(
            f"missing column(s) {missing}; the header has {list(names)}",
            file=source,
            row=row,
            column=missing[0],
        )
    return columns


def _parse_clock(text: str | None, name: str) -> int | None:
    """Milliseconds after midnight of a clock time written "HH:MM" or "HH:MM:SS"."""
    if text is None:
        return None
    match = re.fullmatch(r"\s*(\d{1,2}):(\d{2})(?::(\d{2}))?\s*", str(text))
    if match is None:
        raise ConfigError(f"{name}={text!r} is not a clock time like '07:50'")
    hours, minutes, seconds = (int(g) if g else 0 for g in match.groups())
    if hours > 23 or minutes > 59 or seconds > 59:
        raise ConfigError(f"{name}={text!r} is not a clock time like '07:50'")
    return ((hours * 60 + minutes) * 60 + seconds) * 1000


def _parse_window(start: str | None, end: str | None, timezone: str) -> _Window:
    try:
        zoneinfo.ZoneInfo(timezone)
    except (zoneinfo.ZoneInfoNotFoundError, ValueError) as err:
        raise ConfigError(f"unknown timezone {timezone!r}") from err
    window = _Window(_parse_clock(start, "start"), _parse_clock(end, "end"), timezone)
    if window.start_ms is not None and window.end_ms is not None:
        if window.start_ms >= window.end_ms:
            raise ConfigError(f"start={start!r} is not before end={end!r}")
    return window


# --- parsing ------------------------------------------------------------------------------


def _chunks(text: TextSource, layout: _Layout) -> Iterator[tuple[pd.DataFrame, np.ndarray]]:
    """Chunks of the file with each row's 1-based line number; blank lines are dropped."""
    source = text.name
    try:
        with text.open() as stream:
            reader = pd.read_csv(
                stream,
                sep=layout.sep,
                engine="c",
                skiprows=layout.skiprows,
                header=0 if layout.has_header else None,
                names=None if layout.has_header else list(ORIGINAL_COLUMNS),
                # Only unnamed columns (a saved index) are left out: with usecols, pandas would
                # also ignore surplus fields on a line instead of reporting them.
                usecols=list(layout.file_columns) if layout.has_unnamed else None,
                # Never take the first column as an index when a line ends with a delimiter.
                index_col=False,
                # Blank lines stay as all-NaN rows so that the row index counts file lines.
                skip_blank_lines=False,
                chunksize=CHUNK_ROWS,
                # A stray text value is located and reported by the numeric check; reading
                # whole chunks at once keeps pandas from guessing types per block and warning.
                low_memory=False,
                encoding="utf-8",
            )
            for chunk in reader:
                lines = chunk.index.to_numpy() + layout.first_data_line
                filled = chunk.notna().any(axis=1).to_numpy()
                yield chunk[filled], lines[filled]
    except pd.errors.ParserError as err:
        match = re.search(r"line (\d+)", str(err))
        row = int(match.group(1)) if match else None
        raise DataError(
            f"wrong number of fields ({str(err).split('C error: ')[-1].strip()})",
            file=source,
            row=row,
        ) from err
    except UnicodeDecodeError as err:
        raise DataError("not a UTF-8 text file", file=source) from err
    except READ_ERRORS as err:
        raise DataError(f"cannot read the compressed file ({err})", file=source) from err


def _read_rows(
    text: TextSource,
    layout: _Layout,
    location: str | None,
    window: _Window,
    report: DataReport,
) -> tuple[pd.DataFrame, np.ndarray]:
    """All kept rows (file columns, used ones numeric) and their lines ``(M,)``."""
    source = text.name
    used = [layout.columns[c] for c in COLUMN_ALIASES if c in layout.columns and c != "Location"]
    kept, kept_lines = [], []
    seen = _Seen()
    for chunk, lines in _chunks(text, layout):
        report.count("read", "rows_in_file", len(chunk))
        if layout.kind == "datagov":
            chunk, lines = _select_location(chunk, lines, layout, location, seen, report)
        chunk, lines = _select_window(chunk, lines, layout, source, window, seen, report)
        _to_numeric(chunk, used, lines, source)
        kept.append(chunk)
        kept_lines.append(lines)
    if len(kept) == 1:  # one period of an original file: no copy
        rows, lines = kept[0].reset_index(drop=True), kept_lines[0]
    else:
        rows = pd.concat(kept, ignore_index=True) if kept else pd.DataFrame()
        lines = np.concatenate(kept_lines) if kept_lines else np.zeros(0, dtype=np.int64)
    if rows.empty:
        raise DataError(_no_rows_message(layout, location, window, seen), file=source)
    if layout.kind == "datagov" and location is None:
        names = rows[layout.columns["Location"]].astype(str).unique()
        if len(names) > 1:
            raise ConfigError(f"{source} holds locations {sorted(names)}: set location")
    return rows, lines


def _no_rows_message(layout: _Layout, location: str | None, window: _Window, seen: _Seen) -> str:
    if layout.kind == "datagov":
        what = f"no rows for location {location!r}" if location is not None else "no rows"
    else:
        what = "no data rows"
    if window.active:
        what += f" in the time window {window.describe()}"
        if seen.first_time_ms is not None and seen.last_time_ms is not None:
            first = local_time_text(seen.first_time_ms, window.timezone)
            last = local_time_text(seen.last_time_ms, window.timezone)
            what += f"; Global_Time runs from {first} to {last} there"
    if layout.kind == "datagov":
        what += f"; the file holds locations {sorted(seen.locations)}"
    return what


def _select_location(
    chunk: pd.DataFrame,
    lines: np.ndarray,
    layout: _Layout,
    location: str | None,
    seen: _Seen,
    report: DataReport,
) -> tuple[pd.DataFrame, np.ndarray]:
    codes, names = pd.factorize(chunk[layout.columns["Location"]])
    seen.locations.update(str(n) for n in names)
    if location is None:
        return chunk, lines
    wanted = np.array([_key(n) == _key(location) for n in names] + [False])
    keep = wanted[codes]  # code -1 (missing Location) indexes the trailing False
    report.count("read", "rows_other_location", int((~keep).sum()))
    return chunk[keep], lines[keep]


def _select_window(
    chunk: pd.DataFrame,
    lines: np.ndarray,
    layout: _Layout,
    source: str,
    window: _Window,
    seen: _Seen,
    report: DataReport,
) -> tuple[pd.DataFrame, np.ndarray]:
    if not window.active or chunk.empty:
        return chunk, lines
    if "Global_Time" not in layout.columns:
        raise DataError(
            "start/end select rows by Global_Time, which this file lacks",
            file=source,
            column="Global_Time",
        )
    column = layout.columns["Global_Time"]
    _to_numeric(chunk, [column], lines, source)
    _require_present(chunk, lines, column, source)
    time = chunk[column].to_numpy().astype(np.int64)
    seen.times(time)
    keep = window.contains(time)
    report.count("read", "rows_outside_time_window", int((~keep).sum()))
    return chunk[keep], lines[keep]


def _to_numeric(chunk: pd.DataFrame, columns: list[str], lines: np.ndarray, source: str) -> None:
    """Make ``columns`` float64 in place; DataError at the first line holding a non-number."""
    first_bad: list[tuple[int, str, str]] = []
    for column in columns:
        values = chunk[column]
        if pd.api.types.is_bool_dtype(values):  # pandas reads "True"/"False" as booleans
            values = values.astype("string")
        elif pd.api.types.is_numeric_dtype(values):
            chunk[column] = values.astype(np.float64)
            continue
        numbers = pd.to_numeric(values, errors="coerce")
        text = values.astype("string").str.strip()
        bad = (numbers.isna() & text.notna() & (text != "")).to_numpy(dtype=bool)
        if bad.any():
            i = int(np.argmax(bad))
            first_bad.append((int(lines[i]), column, str(values.iloc[i])))
        chunk[column] = numbers.astype(np.float64)
    if first_bad:
        row, column, value = min(first_bad)
        raise DataError(f"non-numeric value {value!r}", file=source, row=row, column=column)


def _require_present(rows: pd.DataFrame, lines: np.ndarray, column: str, source: str) -> None:
    missing = rows[column].isna().to_numpy()
    if missing.any():
        row = int(lines[int(np.argmax(missing))])
        raise DataError("missing value", file=source, row=row, column=column)


def _check_values(rows: pd.DataFrame, lines: np.ndarray, layout: _Layout, source: str) -> None:
    """Required values present; ids, frames, lanes and classes whole numbers."""
    needed = [*REQUIRED_COLUMNS, "Frame_ID", "Lane_ID"]
    if "Frame_ID" not in layout.columns or layout.kind == "datagov":
        needed.append("Global_Time")  # frames are counted from it, or periods told by it
    for name in needed:
        if name in layout.columns:
            _require_present(rows, lines, layout.columns[name], source)
    for name in INTEGER_COLUMNS:
        if name not in layout.columns:
            continue
        values = rows[layout.columns[name]].to_numpy()
        fractional = np.isfinite(values) & (values != np.round(values))
        if fractional.any():
            i = int(np.argmax(fractional))
            raise DataError(
                f"{values[i]!r} is not a whole number",
                file=source,
                row=int(lines[i]),
                column=layout.columns[name],
            )


def _drop_duplicates(
    rows: pd.DataFrame, lines: np.ndarray, layout: _Layout, report: DataReport
) -> tuple[pd.DataFrame, np.ndarray]:
    """Drop rows equal in every column to an earlier one (the data.gov file has many)."""
    # Equal rows share (vehicle, time), so only rows with a repeated key are compared in full:
    # hashing two columns instead of all of them saves most of the time on a clean file.
    key = [
        layout.columns[c] for c in ("Vehicle_ID", "Frame_ID", "Global_Time") if c in layout.columns
    ]
    candidate = rows.duplicated(subset=key, keep=False).to_numpy()
    duplicate = np.zeros(len(rows), dtype=bool)
    if candidate.any():
        duplicate[candidate] = rows[candidate].duplicated(keep="first").to_numpy()
    n = int(duplicate.sum())
    report.count("read", "duplicate_rows", n)
    if not n:
        return rows, lines
    log.info("dropped %d exact duplicate rows", n)
    return rows[~duplicate].reset_index(drop=True), lines[~duplicate]


def _one_period(
    rows: pd.DataFrame,
    lines: np.ndarray,
    layout: _Layout,
    source: str,
    window: _Window,
    report: DataReport,
) -> tuple[pd.DataFrame, np.ndarray]:
    """Keep the rows of one original period file, told by ``Global_Time - 100 Frame_ID``.

    Periods of a location touch in time, so a clock window can hold the last seconds of the
    period before (or the first of the next) with the same Vehicle_IDs meaning other cars.
    """
    if "Frame_ID" not in layout.columns or "Global_Time" not in layout.columns:
        return rows, lines
    frame = rows[layout.columns["Frame_ID"]].to_numpy().astype(np.int64)
    time = rows[layout.columns["Global_Time"]].to_numpy().astype(np.int64)
    origin = time - FRAME_MS * frame
    distinct = np.unique(origin)
    starts = distinct[np.r_[True, np.diff(distinct) > PERIOD_GAP_MS]]
    if starts.size == 1:
        return rows, lines
    group = np.searchsorted(starts, origin, side="right") - 1
    sizes = np.bincount(group, minlength=starts.size)
    if not window.active:
        raise ConfigError(
            f"{source} holds {starts.size} periods of this location: set start and end"
        )
    keep = group == int(np.argmax(sizes))
    n = int((~keep).sum())
    report.count("read", "rows_other_period", n)
    log.warning("%s: dropped %d rows of neighbouring periods inside the time window", source, n)
    return rows[keep].reset_index(drop=True), lines[keep]


# --- conversion ---------------------------------------------------------------------------


def _frames(rows: pd.DataFrame, lines: np.ndarray, layout: _Layout, source: str) -> np.ndarray:
    """``(M,)`` int64 frames: Frame_ID, else Global_Time in 100 ms steps from the earliest."""
    if "Frame_ID" in layout.columns:
        return rows[layout.columns["Frame_ID"]].to_numpy().astype(np.int64)
    column = layout.columns["Global_Time"]
    time = rows[column].to_numpy().astype(np.int64)
    elapsed = time - time.min()
    frame = (elapsed + FRAME_MS // 2) // FRAME_MS
    off_grid = np.abs(elapsed - frame * FRAME_MS) > FRAME_TOLERANCE_MS
    if off_grid.any():
        i = int(np.argmax(off_grid))
        raise DataError(
            f"Global_Time {time[i]} is not a whole number of {FRAME_MS} ms frames after the "
            f"earliest time {time.min()}",
            file=source,
            row=int(lines[i]),
            column=column,
        )
    return frame


def _optional(rows: pd.DataFrame, layout: _Layout, name: str) -> np.ndarray | None:
    """``(M,)`` float64 values of an optional column, or None when the file lacks it."""
    if name not in layout.columns:
        return None
    return rows[layout.columns[name]].to_numpy(dtype=np.float64)


def _sizes_m(
    values_ft: np.ndarray | None,
    n: int,
    default_m: float,
    what: str,
    source: str,
    report: DataReport,
) -> np.ndarray:
    """``(n,)`` lengths or widths in metres, ``default_m`` where missing or not positive."""
    if values_ft is None:
        log.warning("%s has no vehicle %s: using %.2f m for every vehicle", source, what, default_m)
        return np.full(n, default_m)
    missing = ~(np.isfinite(values_ft) & (values_ft > 0))
    if missing.any():
        report.count("read", f"{what}s_defaulted", int(missing.sum()))
        log.warning(
            "%s: %d rows without a vehicle %s get %.2f m", source, missing.sum(), what, default_m
        )
    return np.where(missing, default_m, values_ft * FEET)


def _to_canonical(
    rows: pd.DataFrame,
    lines: np.ndarray,
    layout: _Layout,
    source: str,
    *,
    dataset: str,
    period: str,
    report: DataReport,
    lane_boundaries_ft: list[float] | None,
    default_length_m: float,
) -> pd.DataFrame:
    """The canonical columns in SI units, still in file order (one row per kept line)."""
    n = len(rows)
    length = _sizes_m(
        _optional(rows, layout, "v_Length"), n, default_length_m, "length", source, report
    )
    width = _sizes_m(
        _optional(rows, layout, "v_Width"), n, DEFAULT_WIDTH_M, "width", source, report
    )
    local_x = rows[layout.columns["Local_X"]].to_numpy(dtype=np.float64)
    local_y = rows[layout.columns["Local_Y"]].to_numpy(dtype=np.float64)
    return pd.DataFrame(
        {
            "dataset": dataset,
            "period": period,
            "vehicle_id": rows[layout.columns["Vehicle_ID"]].to_numpy().astype(np.int64),
            "frame": _frames(rows, lines, layout, source),
            "x": local_x * FEET,
            # Local_Y is the front centre; the canonical table holds the vehicle centre.
            "y": local_y * FEET - length / 2,
            "lane": _lanes(rows, layout, source, local_x, lane_boundaries_ft),
            "length": length,
            "width": width,
            "v_class": _classes(_optional(rows, layout, "v_Class"), n, source, report),
        }
    )


def _lanes(
    rows: pd.DataFrame,
    layout: _Layout,
    source: str,
    local_x_ft: np.ndarray,
    lane_boundaries_ft: list[float] | None,
) -> np.ndarray:
    """``(M,)`` int64 lanes: Lane_ID, else inferred from Local_X (0 = off the lanes)."""
    if "Lane_ID" in layout.columns:
        return rows[layout.columns["Lane_ID"]].to_numpy().astype(np.int64)
    assert lane_boundaries_ft is not None, "checked in read_ngsim"
    log.warning(
        "%s has no Lane_ID: lanes are inferred from Local_X with edges %s ft (raw labels, "
        "not debounced)",
        source,
        list(lane_boundaries_ft),
    )
    return infer_lanes(local_x_ft, lane_boundaries_ft)


def _classes(values: np.ndarray | None, n: int, source: str, report: DataReport) -> np.ndarray:
    """``(n,)`` int64 vehicle classes, :data:`DEFAULT_V_CLASS` where missing."""
    if values is None:
        log.info("%s has no v_Class: every vehicle is a car (%d)", source, DEFAULT_V_CLASS)
        return np.full(n, DEFAULT_V_CLASS, dtype=np.int64)
    missing = ~np.isfinite(values)
    if missing.any():
        report.count("read", "classes_defaulted", int(missing.sum()))
    return np.where(missing, DEFAULT_V_CLASS, values).astype(np.int64)


def _keep_on_lanes(
    tracks: pd.DataFrame, source: str, lane_boundaries_ft: list[float] | None, report: DataReport
) -> pd.DataFrame:
    """Drop rows off the lanes (label 0); keep each vehicle's longest run of frames on them.

    ``tracks`` is canonical, so a break in a vehicle's frames can only come from this drop;
    keeping the longest run leaves every vehicle with consecutive frames.
    """
    on = tracks["lane"].to_numpy() != OUTSIDE
    if on.all():
        return tracks
    edges = check_boundaries(lane_boundaries_ft or [])
    report.count("read", "rows_off_lanes", int((~on).sum()))
    log.info("%s: dropped %d rows outside Local_X %s ft", source, (~on).sum(), edges.tolist())
    tracks = tracks[on].reset_index(drop=True)
    if tracks.empty:
        raise DataError(
            f"no point lies within lane_boundaries_ft {edges.tolist()}: are they the site's "
            "edges, in feet?",
            file=source,
            column="Local_X",
        )
    vid = tracks["vehicle_id"].to_numpy()
    frame = tracks["frame"].to_numpy()
    new_run = np.r_[True, (vid[1:] != vid[:-1]) | (np.diff(frame) != 1)]
    run = np.cumsum(new_run) - 1
    runs = pd.Series(np.bincount(run), index=np.arange(run[-1] + 1))
    best = runs.groupby(vid[new_run], sort=False).idxmax().to_numpy()
    keep = np.isin(run, best)
    if not keep.all():
        report.count("read", "rows_split_off_lanes", int((~keep).sum()))
    return tracks[keep].reset_index(drop=True)
