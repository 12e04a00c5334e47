"""One entry point over the per-source adapters: a data config in, canonical tables out.

The data config (conf/data/*.yaml) names the reader (``ngsim`` or ``highd``), the folder
(``root``) and the periods; each adapter returns the canonical raw tracks table of
:mod:`unpred.data.tracks` for one period.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pandas as pd

from unpred.data.readers.highd import read_highd
from unpred.data.readers.ngsim import read_ngsim
from unpred.data.report import DataReport
from unpred.data.tracks import DT
from unpred.utils.errors import ConfigError, DataError

READERS = ("ngsim", "highd")


def _period_entries(data_cfg: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    periods = data_cfg.get("periods") or {}
    entries = {}
    for period, spec in periods.items():
        entries[str(period)] = {"file": spec} if isinstance(spec, str) else dict(spec)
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
    tables = []
    if reader == "ngsim":
        boundaries = data_cfg.get("lane_boundaries_ft")
        for period, entry in _period_entries(data_cfg).items():
            tables.append(
                read_ngsim(
                    root / entry["file"],
                    dataset=str(data_cfg["name"]),
                    period=period,
                    report=report,
                    lane_boundaries_ft=None if boundaries is None else list(boundaries),
                    location=entry.get("location"),
                    start=entry.get("start"),
                    end=entry.get("end"),
                    timezone=str(data_cfg.get("timezone", "America/Los_Angeles")),
                    default_length_m=float(data_cfg.get("default_length_m", 4.5)),
                    max_gap_frames=max_gap_frames,
                )
            )
    elif reader == "highd":
        for rec in data_cfg["recordings"]:
            tables.append(
                read_highd(
                    root,
                    highd_recording_id(rec),
                    report=report,
                    dataset=str(data_cfg["name"]),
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
