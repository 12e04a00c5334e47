"""highD reader (docs/method/data.md#readers): one recording's three CSV files -> the canonical raw
tracks table.

A highD recording ``XX`` is ``XX_tracks.csv`` (one row per vehicle and frame),
``XX_tracksMeta.csv`` (one row per vehicle: class, drivingDirection, ...) and
``XX_recordingMeta.csv`` (one row: frameRate, upperLaneMarkings, lowerLaneMarkings, ...).

Image frame of the files (metres): X to the right, Y downward; ``x``, ``y`` are the upper-left
corner of the bounding box, ``width`` its extent along X (the vehicle's length) and
``height`` its extent along Y (the vehicle's width). drivingDirection 1 is the upper
carriageway (smaller Y), travelling toward -X; 2 the lower one, travelling toward +X.
Germany drives on the right, so each carriageway's median side is the side facing the other
carriageway: the largest Y of the upper one, the smallest Y of the lower one.

Scenario frame of the output (docs/method/conventions.md), per carriageway, from the bounding-box
centre (Xc, Yc):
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

The files are read and checked in :mod:`unpred.data.readers.highd_files`, the carriageway
geometry and lanes live in :mod:`unpred.data.readers.highd_carriageway`, the resampling in
:mod:`unpred.data.readers.resampling`.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd

from unpred.data.readers.highd_carriageway import LOWER, UPPER, Carriageway
from unpred.data.readers.highd_files import (
    RecordingMeta,
    read_recording_meta,
    read_tracks_file,
    read_tracks_meta,
    recording_paths,
)
from unpred.data.readers.resampling import resample_tracks
from unpred.data.report import DataReport
from unpred.data.tracks import check_plausible_units, finalize_tracks
from unpred.utils.errors import DataError

log = logging.getLogger(__name__)

_LANE_ID_DISAGREEMENT_WARN = 0.01
"""Fraction of rows whose laneId contradicts the markings above which the log warns."""
_WRONG_WAY_M = 1.0
"""A track may drift this far against its direction (a stopped car's jitter) before it is an
error in drivingDirection."""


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


def _check_widths(rows: pd.DataFrame, path: Path) -> None:
    bad = np.flatnonzero(rows["height"].to_numpy() <= 0)
    if bad.size:
        raise DataError(
            f"vehicle width must be positive, got {rows['height'].iloc[bad[0]]:g}",
            file=path,
            row=int(rows["row"].iloc[bad[0]]),
            column="height",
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
