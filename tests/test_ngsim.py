"""NGSIM reader and lane inference: known converted values on files in each real format,
hand-counted lane changes on real US-101 data, and one case per kind of bad input."""

from __future__ import annotations

import gzip
import logging
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from unpred.data.lanes import check_boundaries, infer_lanes
from unpred.data.readers import read_dataset
from unpred.data.readers.ngsim import read_ngsim
from unpred.data.report import DataReport
from unpred.data.tracks import FEET, TRACK_COLUMNS, TRACK_DTYPES
from unpred.utils.errors import ConfigError, DataError

US101_EDGES_FT = [0, 12, 24, 36, 48, 60, 72]
US101_PERIODS = {"t0": ("07:50", "08:05"), "t1": ("08:05", "08:20"), "t2": ("08:20", "08:35")}
"""The periods of conf/data/ngsim_us101.yaml: local clock times, America/Los_Angeles."""
PDT_0750_MS = 1118847000000
"""Global_Time of 2005-06-15 07:50:00 PDT (14:50:00 UTC)."""
MINUTE_MS = 60_000


@pytest.fixture
def ngsim_dir(fixtures_dir: Path) -> Path:
    return fixtures_dir / "ngsim"


def read(path: Path, **kwargs) -> tuple[pd.DataFrame, DataReport]:
    report = DataReport()
    tracks = read_ngsim(path, dataset="us101", period="t0", report=report, **kwargs)
    return tracks, report


def row(tracks: pd.DataFrame, vehicle: int, frame: int) -> pd.Series:
    match = tracks[(tracks["vehicle_id"] == vehicle) & (tracks["frame"] == frame)]
    assert len(match) == 1, f"vehicle {vehicle} frame {frame}: {len(match)} rows"
    return match.iloc[0]


def assert_row(tracks: pd.DataFrame, vehicle: int, frame: int, **expected: float) -> None:
    got = row(tracks, vehicle, frame)
    for name, value in expected.items():
        assert got[name] == pytest.approx(value, abs=1e-9), (vehicle, frame, name)


def assert_canonical(tracks: pd.DataFrame) -> None:
    assert tuple(tracks.columns) == TRACK_COLUMNS
    assert {c: str(t) for c, t in tracks.dtypes.items()} == TRACK_DTYPES
    for _, track in tracks.groupby("vehicle_id"):
        assert np.all(np.diff(track["frame"].to_numpy()) == 1)


def write_edited(src: Path, dst: Path, edit) -> Path:
    """Copy ``src`` to ``dst`` with its list of lines passed through ``edit``."""
    lines = src.read_text().splitlines()
    dst.write_text("\n".join(edit(lines)) + "\n")
    return dst


def replace_field(line: str, index: int, value: str, sep: str | None) -> str:
    fields = line.split(sep)
    fields[index] = value
    return (sep or " ").join(fields)


def assert_data_error(path: Path, match: str, *, row: int | None, column: str | None, **kw):
    with pytest.raises(DataError, match=match) as info:
        read(path, **kw)
    assert info.value.file == str(path)
    assert (info.value.row, info.value.column) == (row, column)


# --- lanes ------------------------------------------------------------------------------


def test_infer_lanes_known_labels():
    x = np.array([-0.1, 0.0, 11.99, 12.0, 35.5, 71.9, 72.0, 80.0, np.nan])
    np.testing.assert_array_equal(infer_lanes(x, US101_EDGES_FT), [0, 1, 1, 2, 3, 6, 0, 0, 0])
    assert infer_lanes(x, US101_EDGES_FT).dtype == np.int64


@pytest.mark.parametrize("edges", [[0], [0, 12, 12], [12, 0], [0, float("nan")]])
def test_bad_lane_boundaries(edges):
    with pytest.raises(ConfigError, match="lane_boundaries_ft"):
        check_boundaries(edges)


# --- original 18-column txt -----------------------------------------------------------


def test_original_txt_converted_values(ngsim_dir: Path):
    tracks, report = read(ngsim_dir / "original_18col.txt")
    assert_canonical(tracks)
    assert tracks["vehicle_id"].unique().tolist() == [1, 2, 3]
    # Centre = front (Local_Y) minus half the length, all in feet, then to metres.
    assert_row(
        tracks,
        1,
        12,
        x=16.467 * FEET,
        y=(35.381 - 14.5 / 2) * FEET,
        lane=2,
        length=14.5 * FEET,
        width=4.9 * FEET,
        v_class=2,
    )
    assert_row(tracks, 1, 12, x=5.0191416, y=8.5743288)
    assert_row(
        tracks, 2, 16, x=36.4 * FEET, y=(110.5 - 22.5) * FEET, lane=4, v_class=3, length=13.716
    )
    assert_row(tracks, 3, 20, x=5.0 * FEET, y=(200.0 - 3.5) * FEET, lane=1, v_class=1)
    # Frames 23 and 24 of vehicle 3 are missing in the file: linear between 22 and 25.
    assert_row(tracks, 3, 23, x=5.3 * FEET, y=(215.0 - 3.5) * FEET, lane=1)
    assert_row(tracks, 3, 24, x=5.4 * FEET, y=(220.0 - 3.5) * FEET, lane=1)
    assert len(tracks) == 16
    assert report.get("read", "gaps_interpolated") == 1
    assert report.get("read", "frames_interpolated") == 2
    assert (tracks["dataset"] == "us101").all() and (tracks["period"] == "t0").all()


# --- data.gov combined CSV --------------------------------------------------------------


def test_datagov_us101_t0(ngsim_dir: Path):
    tracks, report = read(
        ngsim_dir / "datagov_combined.csv", location="us-101", start="07:50", end="08:05"
    )
    assert_canonical(tracks)
    # Vehicle 7 of t0 from 07:50:00.0 (frame 599 is 07:49:59.9); vehicle 3 up to 08:04:59.9.
    assert tracks.groupby("vehicle_id")["frame"].agg(list).to_dict() == {
        3: [9597, 9598, 9599],
        7: [600, 601, 602, 603],
    }
    assert_row(
        tracks,
        7,
        601,
        x=18.2 * FEET,
        y=(304.0 - 7.5) * FEET,
        length=15.0 * FEET,
        width=6.0 * FEET,
        lane=2,
    )
    counts = report.to_dict()["read"]
    assert counts["rows_other_location"] == 7
    assert counts["duplicate_rows"] == 2
    # t1's vehicle 7 at 08:04:59.8 and 08:04:59.9 is inside the window but another car.
    assert counts["rows_other_period"] == 2
    assert counts["rows_outside_time_window"] == 6


def test_datagov_us101_t1_reuses_vehicle_id(ngsim_dir: Path):
    tracks, report = read(
        ngsim_dir / "datagov_combined.csv", location="US101", start="08:05", end="08:20"
    )
    assert tracks["frame"].tolist() == [600, 601, 602]
    assert tracks["vehicle_id"].unique().tolist() == [7]
    assert_row(tracks, 7, 600, x=54.2 * FEET, y=(56.0 - 6.5) * FEET, lane=5)
    assert report.get("read", "rows_other_period") == 2  # t0's vehicle 3 after 08:05


def test_datagov_i80(ngsim_dir: Path):
    tracks, report = read(
        ngsim_dir / "datagov_combined.csv", location="i-80", start="16:00", end="16:15"
    )
    assert sorted(tracks["vehicle_id"].unique()) == [7, 12]
    assert_row(tracks, 12, 602, x=18.0 * FEET, y=(66.0 - 8.5) * FEET, v_class=3, lane=2)
    assert report.get("read", "duplicate_rows") == 1


def test_datagov_needs_location_and_window(ngsim_dir: Path):
    with pytest.raises(ConfigError, match="holds locations"):
        read(ngsim_dir / "datagov_combined.csv")
    with pytest.raises(ConfigError, match="set start and end"):
        read(ngsim_dir / "datagov_combined.csv", location="us-101")


def test_datagov_unknown_location(ngsim_dir: Path):
    path = ngsim_dir / "datagov_combined.csv"
    assert_data_error(
        path,
        r"location 'peachtree'.*\['i-80', 'us-101'\]",
        row=None,
        column=None,
        location="peachtree",
        start="07:50",
        end="08:05",
    )


def test_datagov_repeated_frame_names_later_line(ngsim_dir: Path, tmp_path: Path):
    # Turn one of the duplicate rows into a conflicting one: same vehicle and frame.
    def edit(lines):
        i = [k for k, s in enumerate(lines) if s.startswith("7,601,5,1118847000100")][-1]
        lines[i] = lines[i].replace("18.200", "18.250", 1)
        return lines

    src = ngsim_dir / "datagov_combined.csv"
    lines = src.read_text().splitlines()
    later = [k for k, s in enumerate(lines) if s.startswith("7,601,5,1118847000100")][-1] + 1
    path = write_edited(src, tmp_path / "combined.csv", edit)
    assert_data_error(
        path,
        "frame 601 of vehicle 7 repeats",
        row=later,
        column="frame",
        location="us-101",
        start="07:50",
        end="08:05",
    )


# --- CSV exports with a subset of columns -----------------------------------------------


def test_subset_odd_capitalisation(ngsim_dir: Path):
    tracks, report = read(ngsim_dir / "subset_odd_case.csv")
    assert_canonical(tracks)
    assert_row(tracks, 5, 100, x=40.0 * FEET, y=(500.0 - 7.75) * FEET, lane=4, width=1.8, v_class=2)
    assert_row(tracks, 5, 102, x=40.4 * FEET, y=(508.0 - 7.75) * FEET)  # interpolated
    # Empty v_length: default length, so the centre is 2.25 m behind the front.
    assert_row(tracks, 9, 101, y=483.0 * FEET - 2.25, length=4.5, lane=5)
    assert report.get("read", "lengths_defaulted") == 3


def test_real_us101_slice_values(ngsim_dir: Path, caplog):
    with caplog.at_level(logging.WARNING, logger="unpred.data.readers.ngsim"):
        tracks, report = read(ngsim_dir / "us101_0750_slice.csv", lane_boundaries_ft=US101_EDGES_FT)
    assert "lanes are inferred from Local_X" in caplog.text
    assert_canonical(tracks)
    assert tracks["vehicle_id"].nunique() == 16
    assert (tracks.groupby("vehicle_id").size() == 149).all()
    # The earliest Global_Time of the file, 1118847021200 (vehicle 169, line 449), is frame 0.
    assert row(tracks, 169, 0)["x"] == pytest.approx(54.076 * FEET)
    # Line 2: 2522,1118847703400,50.846,45.664 -> frame 6822; no length, so 4.5 m.
    assert_row(
        tracks,
        2522,
        6822,
        x=15.4978608,
        y=45.664 * FEET - 2.25,
        length=4.5,
        width=1.8,
        v_class=2,
        lane=5,
    )
    assert report.get("read", "rows_off_lanes") == 0


def test_real_us101_slice_lane_changes_match_hand_count(ngsim_dir: Path):
    tracks, _ = read(ngsim_dir / "us101_0750_slice.csv", lane_boundaries_ft=US101_EDGES_FT)
    # Hand count of RAW label changes (every crossing of an edge), made by printing each
    # vehicle's 149 Local_X values and reading off the crossings of 24/36/48/60 ft:
    #   358:  70.7 -> 43.9 ft, crosses 60 (frames 96-97) and 48 (frames 127-128)       -> 2
    #   2072: 65.9 -> 41.8 ft, crosses 60 (frame ~18) and 48 (frame ~72)               -> 2
    #   2333: 70.5 -> 41.2 ft, crosses 60 (frame ~48) and 48 (frame ~108)              -> 2
    #   818:  24.17 ft dips to 23.91 (frames 10-15) and climbs back over 24 to 30.6     -> 2
    #         (flicker on the 24 ft edge: 0 sustained changes)
    #   2564: 27.6 -> 42.8 ft, crosses 36 (frame ~66)                                  -> 1
    #   2159: 69.7 -> 59.4 ft, crosses 60 in its last two frames                       -> 1
    #         (not sustained within this 15 s slice)
    #   1161: 15.8 -> 29.2 ft, crosses 24 (frame ~90)                                  -> 1
    #   2522: 50.6 .. 55.5 ft, stays between 48 and 60                                 -> 0
    hand_count = {358: 2, 2072: 2, 2333: 2, 818: 2, 2564: 1, 2159: 1, 1161: 1, 2522: 0}
    hand_lanes = {
        358: (6, 4),
        2072: (6, 4),
        2333: (6, 4),
        818: (3, 3),
        2564: (3, 4),
        2159: (6, 5),
        1161: (2, 3),
        2522: (5, 5),
    }  # (first, last) lane
    for vehicle, count in hand_count.items():
        lanes = tracks.loc[tracks["vehicle_id"] == vehicle, "lane"].to_numpy()
        assert int((np.diff(lanes) != 0).sum()) == count, vehicle
        assert (lanes[0], lanes[-1]) == hand_lanes[vehicle], vehicle


def test_points_off_the_lanes_are_dropped(tmp_path: Path):
    # Vehicle 1 drifts past the 72 ft edge for two frames and comes back: its longest run on
    # the lanes (frames 4-6) is kept. Vehicle 2 enters from the on-ramp side (x > 72).
    path = tmp_path / "offlanes.csv"
    path.write_text(
        "Vehicle_ID,Frame_ID,Local_X,Local_Y,v_Length,v_Width\n"
        "1,0,70.0,100,15,6\n1,1,71.0,104,15,6\n1,2,73.0,108,15,6\n1,3,74.0,112,15,6\n"
        "1,4,71.0,116,15,6\n1,5,70.0,120,15,6\n1,6,69.0,124,15,6\n"
        "2,0,80.0,100,15,6\n2,1,75.0,104,15,6\n2,2,62.0,108,15,6\n2,3,58.0,112,15,6\n"
        "2,4,57.0,116,15,6\n"
    )
    tracks, report = read(path, lane_boundaries_ft=US101_EDGES_FT)
    assert tracks.groupby("vehicle_id")["frame"].agg(list).to_dict() == {
        1: [4, 5, 6],
        2: [2, 3, 4],
    }
    assert tracks["lane"].tolist() == [6, 6, 6, 6, 5, 5]
    assert report.get("read", "rows_off_lanes") == 4
    assert report.get("read", "rows_split_off_lanes") == 2


# --- bad input ----------------------------------------------------------------------------


def test_missing_column(tmp_path: Path):
    path = tmp_path / "export.csv"
    path.write_text("Vehicle_ID,Frame_ID,Local_X,Lane_ID\n1,0,10.0,1\n")
    assert_data_error(path, r"missing column\(s\) \['Local_Y'\]", row=1, column="Local_Y")
    path.write_text("Vehicle_ID,Local_X,Local_Y,Lane_ID\n1,10.0,20.0,1\n")
    assert_data_error(path, "Frame_ID or Global_Time", row=1, column="Frame_ID or Global_Time")


def test_non_numeric_value_txt(ngsim_dir: Path, tmp_path: Path):
    def edit(lines):
        lines[2] = replace_field(lines[2], 4, "16.4x6", None)  # Local_X of line 3
        lines[5] = replace_field(lines[5], 8, "long", None)  # v_Length of line 6
        return lines

    path = write_edited(ngsim_dir / "original_18col.txt", tmp_path / "t.txt", edit)
    assert_data_error(path, "non-numeric value '16.4x6'", row=3, column="Local_X")


def test_non_numeric_value_csv(ngsim_dir: Path, tmp_path: Path):
    def edit(lines):
        lines[3] = replace_field(lines[3], 4, "n/a ft", ",")  # V_LENGTH of line 4
        return lines

    path = write_edited(ngsim_dir / "subset_odd_case.csv", tmp_path / "s.csv", edit)
    assert_data_error(path, "non-numeric value 'n/a ft'", row=4, column="V_LENGTH")


def test_missing_value_and_fraction(ngsim_dir: Path, tmp_path: Path):
    src = ngsim_dir / "subset_odd_case.csv"
    path = write_edited(
        src, tmp_path / "a.csv", lambda ls: ls[:5] + [replace_field(ls[5], 3, "", ",")] + ls[6:]
    )
    assert_data_error(path, "missing value", row=6, column="LOCAL_y")
    path = write_edited(
        src,
        tmp_path / "b.csv",
        lambda ls: ls[:2] + [replace_field(ls[2], 1, "101.5", ",")] + ls[3:],
    )
    assert_data_error(path, "not a whole number", row=3, column="frame_ID")


def test_frames_out_of_order(ngsim_dir: Path, tmp_path: Path):
    # Lines 2 and 3 (frames 13 and 14 of vehicle 1) swapped: frame 13 on line 3 goes back.
    path = write_edited(
        ngsim_dir / "original_18col.txt",
        tmp_path / "t.txt",
        lambda ls: [ls[0], ls[2], ls[1], *ls[3:]],
    )
    assert_data_error(path, "frame 13 of vehicle 1 goes backwards", row=3, column="frame")


def test_long_gap(ngsim_dir: Path):
    path = ngsim_dir / "original_18col.txt"
    # Line 14 is frame 25 of vehicle 3, after frame 22: 2 frames missing, 1 allowed.
    assert_data_error(
        path, "misses 2 frames before frame 25", row=14, column="frame", max_gap_frames=1
    )


def test_wrong_number_of_fields(ngsim_dir: Path, tmp_path: Path):
    path = write_edited(
        ngsim_dir / "original_18col.txt",
        tmp_path / "t.txt",
        lambda ls: ls[:6] + [ls[6] + " 7.0"] + ls[7:],
    )
    assert_data_error(path, "Expected 18 fields in line 7, saw 19", row=7, column=None)
    path = write_edited(
        ngsim_dir / "original_18col.txt",
        tmp_path / "u.txt",
        lambda ls: [" ".join(ls[0].split()[:17])] + ls[1:],
    )
    assert_data_error(path, "18 columns, found 17", row=1, column=None)


def test_empty_file(tmp_path: Path):
    path = tmp_path / "empty.txt"
    path.write_text("")
    assert_data_error(path, "empty file", row=None, column=None)
    path.write_text("\n   \n\n")
    assert_data_error(path, "empty file", row=None, column=None)
    path.write_text("Vehicle_ID,Frame_ID,Local_X,Local_Y,Lane_ID\n\n")
    assert_data_error(path, "no data rows", row=None, column=None)


HIGHD_TRACKS_HEADER = (
    "frame,id,x,y,width,height,xVelocity,yVelocity,xAcceleration,yAcceleration,"
    "frontSightDistance,backSightDistance,dhw,thw,ttc,precedingXVelocity,precedingId,"
    "followingId,leftPrecedingId,leftAlongsideId,leftFollowingId,rightPrecedingId,"
    "rightAlongsideId,rightFollowingId,laneId\n"
    "1,1,362.26,21.68,4.85,2.12,40.85,0.00,0.30,0.00,362.26,57.74,0.00,0.00,0.00,0.00,0,0,0,0,0,"
    "0,0,0,4\n"
)


def test_highd_input_is_recognised(tmp_path: Path):
    folder = tmp_path / "highD" / "data"
    folder.mkdir(parents=True)
    (folder / "01_tracks.csv").write_text(HIGHD_TRACKS_HEADER)
    (folder / "01_tracksMeta.csv").write_text("id,width,height,initialFrame,finalFrame\n")
    assert_data_error(folder, "highD folder", row=None, column=None)
    assert_data_error(folder / "01_tracks.csv", "highD file", row=None, column=None)
    renamed = tmp_path / "tracks_export.csv"
    renamed.write_text(HIGHD_TRACKS_HEADER)
    assert_data_error(renamed, "highD tracks file", row=1, column=None)
    plain = tmp_path / "plain"
    plain.mkdir()
    assert_data_error(plain, "is a folder", row=None, column=None)


def test_metres_where_feet_expected(ngsim_dir: Path, tmp_path: Path):
    # Every length-like field converted to metres, as a metric re-export would hold.
    def to_metres(lines):
        out = []
        for line in lines:
            f = line.split()
            for i in (4, 5, 8, 9):
                f[i] = f"{float(f[i]) * FEET:.3f}"
            out.append(" ".join(f))
        return out

    path = write_edited(ngsim_dir / "original_18col.txt", tmp_path / "m.txt", to_metres)
    assert_data_error(path, "are the values in feet", row=None, column="length")


def test_config_errors(ngsim_dir: Path):
    with pytest.raises(ConfigError, match="lane_boundaries_ft"):
        read(ngsim_dir / "us101_0750_slice.csv")
    with pytest.raises(ConfigError, match="not a clock time"):
        read(ngsim_dir / "datagov_combined.csv", location="i-80", start="4pm", end="16:15")
    with pytest.raises(ConfigError, match="not before"):
        read(ngsim_dir / "datagov_combined.csv", location="i-80", start="16:15", end="16:00")
    with pytest.raises(ConfigError, match="unknown timezone"):
        read(ngsim_dir / "original_18col.txt", timezone="Mars/Olympus")


def test_global_time_off_the_frame_grid(ngsim_dir: Path, tmp_path: Path):
    def edit(lines):
        lines[5] = lines[5].replace("1118847703800", "1118847703850")  # line 6
        return lines

    path = write_edited(ngsim_dir / "us101_0750_slice.csv", tmp_path / "g.csv", edit)
    assert_data_error(
        path,
        "not a whole number of 100 ms frames",
        row=6,
        column="Global_Time",
        lane_boundaries_ft=US101_EDGES_FT,
    )


def test_line_numbers_count_blank_lines(tmp_path: Path):
    path = tmp_path / "blank.csv"
    path.write_text(
        "\nVehicle_ID,Frame_ID,Local_X,Local_Y,Lane_ID\n1,0,10.0,20.0,1\n\n1,1,10.0,24.0,1\n"
        "1,2,10.0,2x.0,1\n"
    )
    assert_data_error(path, "non-numeric value '2x.0'", row=6, column="Local_Y")


def test_saved_index_and_trailing_delimiters(tmp_path: Path):
    # A pandas export with its index as a nameless first column, lines ending with a comma.
    path = tmp_path / "export.csv"
    path.write_text(
        ",Vehicle_ID,Frame_ID,Local_X,Local_Y,v_Length,Lane_ID,\n"
        "0,4,10,18.0,100.0,15.0,2,\n1,4,11,18.0,104.0,15.0,2,\n"
        "2,8,10,30.0,90.0,15.0,3,\n3,8,11,30.0,94.0,15.0,3,\n"
    )
    tracks, _ = read(path)
    assert_row(tracks, 4, 11, x=18.0 * FEET, y=(104.0 - 7.5) * FEET, lane=2)
    assert_row(tracks, 8, 10, x=30.0 * FEET, y=(90.0 - 7.5) * FEET, lane=3)


def test_lane_boundaries_in_metres_are_refused():
    with pytest.raises(ConfigError, match=r"make lanes 1\.12 m wide .*are they in feet"):
        check_boundaries([0, 3.66, 7.32, 10.98])


# --- periods: the time window of any file with Global_Time ------------------------------


def us101_config(root: Path, periods: dict[str, dict]) -> dict:
    """A data config like conf/data/ngsim_us101.yaml over ``root``."""
    return {
        "name": "us101",
        "reader": "ngsim",
        "root": str(root),
        "periods": periods,
        "timezone": "America/Los_Angeles",
        "lane_boundaries_ft": US101_EDGES_FT,
    }


def write_morning(slice_path: Path, dst: Path) -> Path:
    """The real slice (07:50:21-08:02:57) three times, 0, 15 and 30 minutes later, with
    Vehicle_IDs + 0, 10000, 20000: one named-column file of a whole morning, no Location."""
    rows = pd.read_csv(slice_path)
    copies = [
        rows.assign(
            Vehicle_ID=rows["Vehicle_ID"] + 10000 * k,
            Global_Time=rows["Global_Time"] + 15 * MINUTE_MS * k,
        )
        for k in range(3)
    ]
    pd.concat(copies).to_csv(dst, index=False)
    return dst


def test_time_window_applies_to_a_file_without_location(ngsim_dir: Path):
    path = ngsim_dir / "us101_0750_slice.csv"
    tracks, report = read(path, lane_boundaries_ft=US101_EDGES_FT, start="07:55", end="08:00")
    rows = pd.read_csv(path)
    time = rows["Global_Time"]
    inside = rows[(time >= PDT_0750_MS + 5 * MINUTE_MS) & (time < PDT_0750_MS + 10 * MINUTE_MS)]
    assert len(tracks) == len(inside) > 0
    assert sorted(tracks["vehicle_id"].unique()) == sorted(inside["Vehicle_ID"].unique())
    assert report.get("read", "rows_outside_time_window") == len(rows) - len(inside)
    # Frames count from the earliest Global_Time inside the window.
    first = inside.loc[inside["Global_Time"].idxmin()]
    assert row(tracks, int(first["Vehicle_ID"]), 0)["x"] == pytest.approx(first["Local_X"] * FEET)


def test_periods_of_one_file_each_keep_their_own_rows(ngsim_dir: Path, tmp_path: Path):
    write_morning(ngsim_dir / "us101_0750_slice.csv", tmp_path / "morning.csv")
    periods = {
        p: {"file": "morning.csv", "location": "us-101", "start": s, "end": e}
        for p, (s, e) in US101_PERIODS.items()
    }
    tracks = read_dataset(us101_config(tmp_path, periods), DataReport())
    alone, _ = read(ngsim_dir / "us101_0750_slice.csv", lane_boundaries_ft=US101_EDGES_FT)
    # 16 vehicles per period, 48 in all (not 48 in every period, each lane change three times).
    assert tracks.groupby("period")["vehicle_id"].nunique().to_dict() == {
        "t0": 16,
        "t1": 16,
        "t2": 16,
    }
    for k, period in enumerate(US101_PERIODS):
        got = tracks[tracks["period"] == period].reset_index(drop=True)
        expected = alone.assign(vehicle_id=alone["vehicle_id"] + 10000 * k)
        pd.testing.assert_frame_equal(got.drop(columns="period"), expected.drop(columns="period"))


def test_periods_holding_the_same_rows_are_refused(ngsim_dir: Path, tmp_path: Path):
    path = write_morning(ngsim_dir / "us101_0750_slice.csv", tmp_path / "morning.csv")
    periods = {
        "t0": {"file": "morning.csv", "start": "07:50", "end": "08:10"},
        "t1": {"file": "morning.csv", "start": "08:05", "end": "08:20"},
    }
    with pytest.raises(DataError, match=r"periods 't0' and 't1' both hold \d+ rows") as info:
        read_dataset(us101_config(tmp_path, periods), DataReport())
    assert info.value.file == str(path)
    assert "08:05:21.2 America/Los_Angeles" in str(info.value)  # the first row of copy 2
    no_windows = {"t0": {"file": "morning.csv"}, "t1": {"file": "morning.csv"}}
    with pytest.raises(DataError, match="periods 't0' and 't1' both hold 7152 rows"):
        read_dataset(us101_config(tmp_path, no_windows), DataReport())


def test_time_window_without_rows_says_where_the_file_is(ngsim_dir: Path):
    path = ngsim_dir / "us101_0750_slice.csv"
    assert_data_error(
        path,
        r"no data rows in the time window 09:00:00-09:15:00 \(America/Los_Angeles\); "
        r"Global_Time runs from 2005-06-15 07:50:21\.2 to 2005-06-15 08:02:57\.7",
        row=None,
        column=None,
        lane_boundaries_ft=US101_EDGES_FT,
        start="09:00",
        end="09:15",
    )


def test_time_window_of_a_file_without_global_time_warns(ngsim_dir: Path, caplog):
    with caplog.at_level(logging.WARNING, logger="unpred.data.readers.ngsim"):
        tracks, report = read(ngsim_dir / "subset_odd_case.csv", start="07:50", end="08:05")
    assert "has no Global_Time: start/end 07:50:00-08:05:00" in caplog.text
    assert len(tracks) == 7 and report.get("read", "rows_outside_time_window") == 0


def test_reading_a_dataset_shows_a_progress_bar(ngsim_dir: Path, tmp_path: Path, capsys):
    shutil.copy(ngsim_dir / "us101_0750_slice.csv", tmp_path / "slice.csv")
    read_dataset(us101_config(tmp_path, {"t0": {"file": "slice.csv"}}), DataReport())
    captured = capsys.readouterr()
    assert "reading us101:" in captured.err and "period/s" in captured.err
    assert captured.out == ""


def test_unknown_period_key_is_refused(tmp_path: Path):
    config = us101_config(tmp_path, {"t0": {"file": "a.csv", "stat": "07:50"}})
    with pytest.raises(ConfigError, match=r"data\.periods\.t0\.stat: unknown key"):
        read_dataset(config, DataReport())


# --- unit plausibility on small real samples ---------------------------------------------


def test_real_first_1000_rows_read(ngsim_dir: Path, tmp_path: Path):
    # 7 vehicles in lanes 1, 3 and 5 only: lanes 2 and 4 are empty in this sample.
    path = ngsim_dir / "us101_0750_first1000.csv"
    tracks, _ = read(path, lane_boundaries_ft=US101_EDGES_FT)
    assert len(tracks) == 1000 and tracks["vehicle_id"].nunique() == 7
    assert sorted(tracks["lane"].unique()) == [1, 3, 5]
    # The same rows with those lanes as a Lane_ID column: the spacing comes from the data.
    rows = pd.read_csv(path)
    rows["Lane_ID"] = infer_lanes(rows["Local_X"].to_numpy(), US101_EDGES_FT)
    rows.to_csv(tmp_path / "with_lanes.csv", index=False)
    with_lanes, _ = read(tmp_path / "with_lanes.csv")
    pd.testing.assert_frame_equal(with_lanes, tracks)


def test_real_rows_in_metres_are_refused_with_the_figure(ngsim_dir: Path, tmp_path: Path):
    rows = pd.read_csv(ngsim_dir / "us101_0750_first1000.csv")
    rows["Lane_ID"] = infer_lanes(rows["Local_X"].to_numpy(), US101_EDGES_FT)
    rows[["Local_X", "Local_Y"]] = (rows[["Local_X", "Local_Y"]] * FEET).round(3)
    rows.to_csv(tmp_path / "metres.csv", index=False)
    # Lane centres 3.51 m apart in feet are 3.51 * 0.3048 = 1.07 m when metres are read as feet.
    assert_data_error(
        tmp_path / "metres.csv",
        r"lanes are 1\.07 m apart after reading as feet .*are the values in feet",
        row=None,
        column="x",
    )


# --- compressed downloads ------------------------------------------------------------------


def gzip_copy(src: Path, dst: Path) -> Path:
    with src.open("rb") as f_in, gzip.open(dst, "wb") as f_out:
        shutil.copyfileobj(f_in, f_out)
    return dst


def zip_copy(dst: Path, members: dict[str, Path | str]) -> Path:
    with zipfile.ZipFile(dst, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name, content in members.items():
            if isinstance(content, Path):
                archive.write(content, name)
            else:
                archive.writestr(name, content)
    return dst


@pytest.mark.parametrize(
    "kind",
    ["gz", "txt.gz", "zip_one", "zip_named_like_archive", "zip_member_key", "zip_member_name"],
)
def test_compressed_downloads_read_like_the_plain_file(ngsim_dir: Path, tmp_path: Path, kind):
    plain = ngsim_dir / "original_18col.txt"
    docs = "NGSIM US-101 data analysis summary\n"
    member = None
    if kind == "gz":
        path = gzip_copy(plain, tmp_path / "trajectories-0750am-0805am.gz")
    elif kind == "txt.gz":
        path = gzip_copy(plain, tmp_path / "trajectories-0750am-0805am.txt.gz")
    elif kind == "zip_one":
        path = zip_copy(tmp_path / "us101.zip", {"data/trajectories.txt": plain, "README": docs})
    elif kind == "zip_named_like_archive":
        path = zip_copy(
            tmp_path / "trajectories-0750am-0805am.zip",
            {
                "trajectories-0750am-0805am.txt": plain,
                "trajectories-0805am-0820am.txt": "1 2 3\n",
                "summary.csv": docs,
            },
        )
    else:
        member = (
            "us-101/0750am-0805am/trajectories-0750am-0805am.txt"
            if kind == "zip_member_key"
            else "trajectories-0750am-0805am.txt"
        )
        path = zip_copy(
            tmp_path / "US-101-LosAngeles-CA.zip",
            {
                "us-101/0750am-0805am/trajectories-0750am-0805am.txt": plain,
                "us-101/0805am-0820am/trajectories-0805am-0820am.txt": "1 2 3\n",
            },
        )
    tracks, _ = read(path, member=member)
    expected, _ = read(plain)
    pd.testing.assert_frame_equal(tracks, expected)


def test_zip_with_several_trajectory_files_lists_them(tmp_path: Path):
    path = zip_copy(tmp_path / "US-101.zip", {"a/t0.txt": "1\n", "a/t1.txt": "2\n"})
    assert_data_error(
        path, r"2 trajectory files \['a/t0.txt', 'a/t1.txt'\].*`member`", row=None, column=None
    )
    assert_data_error(
        path,
        r"member 't2.txt'.*no file.*\['a/t0.txt', 'a/t1.txt'\]",
        row=None,
        column=None,
        member="t2.txt",
    )
    images = zip_copy(tmp_path / "aerial.zip", {f"img/{k:02d}.jpg": "x" for k in range(25)})
    assert_data_error(
        images,
        r"no .txt or .csv file; it holds \[.*'img/19.jpg'\] and 5 more",
        row=None,
        column=None,
    )
    empty = zip_copy(tmp_path / "docs.zip", {"README.pdf": "x"})
    assert_data_error(
        empty, r"no .txt or .csv file; it holds \['README.pdf'\]", row=None, column=None
    )


def test_bad_input_in_a_zip_names_the_member_and_line(ngsim_dir: Path, tmp_path: Path):
    lines = (ngsim_dir / "original_18col.txt").read_text().splitlines()
    lines[2] = replace_field(lines[2], 4, "16.4x6", None)
    path = zip_copy(tmp_path / "us101.zip", {"trajectories.txt": "\n".join(lines) + "\n"})
    with pytest.raises(DataError, match="non-numeric value '16.4x6'") as info:
        read(path)
    assert info.value.file == f"{path}/trajectories.txt"
    assert (info.value.row, info.value.column) == (3, "Local_X")


def test_damaged_or_misnamed_archives(ngsim_dir: Path, tmp_path: Path):
    not_gzip = tmp_path / "trajectories.txt.gz"
    shutil.copy(ngsim_dir / "original_18col.txt", not_gzip)
    assert_data_error(not_gzip, "cannot read the compressed file", row=None, column=None)
    truncated = tmp_path / "cut.txt.gz"
    truncated.write_bytes(
        gzip_copy(ngsim_dir / "original_18col.txt", tmp_path / "g.gz").read_bytes()[:200]
    )
    assert_data_error(truncated, "cannot read the compressed file", row=None, column=None)
    not_zip = tmp_path / "us101.zip"
    shutil.copy(ngsim_dir / "original_18col.txt", not_zip)
    assert_data_error(not_zip, "not a readable zip archive", row=None, column=None)
    with pytest.raises(ConfigError, match="member='x.txt' picks a file inside a .zip"):
        read(ngsim_dir / "original_18col.txt", member="x.txt")


def test_a_zipped_download_through_the_data_config(ngsim_dir: Path, tmp_path: Path):
    zip_copy(
        tmp_path / "us101.zip",
        {
            "us-101/morning.csv": write_morning(
                ngsim_dir / "us101_0750_slice.csv", tmp_path / "morning.csv"
            )
        },
    )
    periods = {
        p: {"file": "us101.zip", "start": s, "end": e} for p, (s, e) in US101_PERIODS.items()
    }
    tracks = read_dataset(us101_config(tmp_path, periods), DataReport())
    assert tracks.groupby("period")["vehicle_id"].nunique().tolist() == [16, 16, 16]
