"""One entry point over the per-source adapters: a data config in, canonical tables out.

The data config (conf/data/*.yaml) names the reader (``ngsim`` or ``highd``), the folder
(``root``) and the periods; each adapter returns the canonical raw tracks table of
:mod:`unpred.data.tracks` for one period.

An NGSIM period is ``{file, location, start, end, member}`` (all but ``file`` optional; see
:func:`unpred.data.readers.ngsim.read_ngsim_period`), or just the file name. Several periods
may read one file, each keeping the rows of its time window; two periods that would hold the
same rows (same Vehicle_ID at the same Global_Time) are refused, since every vehicle would
then count twice.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pandas as pd
from tqdm.auto import tqdm

from unpred.data.readers.highd import read_highd
from unpred.data.readers.ngsim import PeriodTable, local_time_text, read_ngsim_period
from unpred.data.report import DataReport
from unpred.data.tracks import DT
from unpred.utils.errors import ConfigError, DataError

READERS = ("ngsim", "highd")
PERIOD_KEYS = ("file", "location", "start", "end", "member")
"""What an NGSIM period entry may set."""


def _period_entries(data_cfg: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    periods = data_cfg.get("periods") or {}
    entries = {}
    for period, spec in periods.items():
        entry = {"file": spec} if isinstance(spec, str) else dict(spec)
        unknown = sorted(set(entry) - set(PERIOD_KEYS))
        if unknown:
            raise ConfigError(
                f"data.periods.{period}.{unknown[0]}: unknown key; a period has {list(PERIOD_KEYS)}"
            )
        if "file" not in entry:
            raise ConfigError(f"data.periods.{period}.file: missing (the trajectory file)")
        entries[str(period)] = entry
    return entries


def highd_recording_id(rec: object) -> str:
    """The two-digit id of a highD recording; Hydra reads ``01`` on the command line as 1."""
    text = str(rec)
    return f"{int(text):02d}" if text.isdigit() else text


def input_files(data_cfg: Mapping[str, Any]) -> list[Path]:
    """Every file the config reads, so their contents can enter a fingerprint."""
    root = Path(str(data_cfg["root"]))
    reader = data_cfg["reader"]
    if reader == "ngsim":
        files = {root / entry["file"] for entry in _period_entries(data_cfg).values()}
    elif reader == "highd":
        files = {
            root / f"{highd_recording_id(rec)}_{part}.csv"
            for rec in data_cfg["recordings"]
            for part in ("tracks", "tracksMeta", "recordingMeta")
        }
    else:
        raise ConfigError(f"data.reader={reader!r}: expected one of {READERS}")
    return sorted(files)


def check_inputs_exist(data_cfg: Mapping[str, Any]) -> None:
    """Fail early, naming the config key, when the data folder or a file is missing."""
    root = Path(str(data_cfg["root"]))
    if not root.is_dir():
        raise ConfigError(f"data.root={root}: no such folder (dataset {data_cfg['name']!r})")
    missing = [str(p) for p in input_files(data_cfg) if not p.is_file()]
    if missing:
        raise DataError(f"missing input file(s) for dataset {data_cfg['name']!r}: {missing}")


def read_dataset(
    data_cfg: Mapping[str, Any], report: DataReport, max_gap_s: float = 1.0
) -> pd.DataFrame:
    """All periods of a dataset as one canonical raw tracks table."""
    check_inputs_exist(data_cfg)
    root = Path(str(data_cfg["root"]))
    max_gap_frames = int(round(max_gap_s / DT))
    reader = data_cfg["reader"]
    name = str(data_cfg["name"])
    tables = []
    if reader == "ngsim":
        boundaries = data_cfg.get("lane_boundaries_ft")
        entries = _period_entries(data_cfg)
        timezone = str(data_cfg.get("timezone", "America/Los_Angeles"))
        periods: dict[str, PeriodTable] = {}
        for period, entry in tqdm(
            entries.items(), desc=f"reading {name}", unit="period", leave=False
        ):
            periods[period] = read_ngsim_period(
                root / entry["file"],
                dataset=name,
                period=period,
                report=report,
                lane_boundaries_ft=None if boundaries is None else list(boundaries),
                location=entry.get("location"),
                start=entry.get("start"),
                end=entry.get("end"),
                timezone=timezone,
                default_length_m=float(data_cfg.get("default_length_m", 4.5)),
                max_gap_frames=max_gap_frames,
                member=entry.get("member"),
            )
        sources = {p: _period_source(root, e) for p, e in entries.items()}
        refuse_shared_rows(periods, sources, timezone)
        tables = [p.tracks for p in periods.values()]
    elif reader == "highd":
        recordings = list(data_cfg["recordings"])
        for rec in tqdm(recordings, desc=f"reading {name}", unit="recording", leave=False):
            tables.append(
                read_highd(
                    root,
                    highd_recording_id(rec),
                    report=report,
                    dataset=name,
                    default_length_m=float(data_cfg.get("default_length_m", 4.5)),
                    max_gap_frames=max_gap_frames,
                )
            )
    else:
        raise ConfigError(f"data.reader={reader!r}: expected one of {READERS}")
    tracks = pd.concat(tables, ignore_index=True)
    report.count("read", "rows", len(tracks))
    report.count(
        "read", "vehicles", len(tracks.drop_duplicates(["dataset", "period", "vehicle_id"]))
    )
    return tracks


def _period_source(root: Path, entry: Mapping[str, Any]) -> str:
    """The file a period reads, as messages name it (``archive.zip/member`` inside a zip)."""
    path = (root / entry["file"]).resolve()
    member = entry.get("member")
    return str(path) if member is None else f"{path}/{member}"


def refuse_shared_rows(
    periods: Mapping[str, PeriodTable], sources: Mapping[str, str], timezone: str
) -> None:
    """Raise :class:`DataError` when two periods read from one file hold the same rows.

    Args:
        periods: period name -> what was read for it.
        sources: period name -> the file it was read from (periods of different files never
            share rows: Vehicle_IDs are reused from file to file for other cars).
        timezone: the zone in which the message gives the first shared row's time.

    A row is identified by (Vehicle_ID, Global_Time), or (Vehicle_ID, Frame_ID) for a file
    without Global_Time.
    """
    for first, second in itertools.combinations(periods, 2):
        if sources[first] != sources[second]:
            continue
        keys = [_row_keys(periods[p]) for p in (first, second)]
        shared = keys[0].merge(keys[1], on=["vehicle_id", "time"], how="inner")
        if shared.empty:
            continue
        example = shared.sort_values(["time", "vehicle_id"]).iloc[0]
        if periods[first].time_origin_ms is None:
            when = f"frame {int(example['time'])}"
        else:
            when = f"{local_time_text(int(example['time']), timezone)} {timezone}"
        raise DataError(
            f"periods {first!r} and {second!r} both hold {len(shared)} rows (the same Vehicle_ID "
            f"at the same time, the first vehicle {int(example['vehicle_id'])} at {when}), so "
            "their vehicles would count twice: give the periods start/end windows that do not "
            "overlap",
            file=sources[first],
        )


def _row_keys(period: PeriodTable) -> pd.DataFrame:
    """(vehicle_id, time): Global_Time (ms) of each row, or its frame without Global_Time."""
    frame = period.tracks["frame"].to_numpy()
    time = frame if period.time_origin_ms is None else period.row_times_ms()
    return pd.DataFrame({"vehicle_id": period.tracks["vehicle_id"].to_numpy(), "time": time})
