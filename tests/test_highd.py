"""highD reader: coordinates, lanes, resampling and bad input, on hand-made official-format files.

The fixture recording "01" (tests/fixtures/highd, see its README) has three lanes per
carriageway: upper markings 8.51 12.59 16.43 20.38, lower 24.10 28.02 31.95 35.91, 25 Hz.
Expected numbers below are worked out by hand from rows of 01_tracks.csv.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from unpred.data.readers.highd import read_highd
from unpred.data.readers.highd_carriageway import LOWER, UPPER, Carriageway
from unpred.data.readers.resampling import resample_tracks
from unpred.data.report import DataReport
from unpred.data.tracks import TRACK_DTYPES
from unpred.utils.errors import DataError

UPPER_MARKS = np.array([8.51, 12.59, 16.43, 20.38])
LOWER_MARKS = np.array([24.10, 28.02, 31.95, 35.91])
TRACK_COLUMNS_IN_FILE = 25


@pytest.fixture(scope="module")
def fixture_folder() -> Path:
    return Path(__file__).parent / "fixtures" / "highd"


@pytest.fixture(scope="module")
def tracks(fixture_folder: Path) -> pd.DataFrame:
    return read_highd(fixture_folder, "01", report=DataReport())


def row_of(tracks: pd.DataFrame, vid: int, frame: int) -> pd.Series:
    hit = tracks[(tracks["vehicle_id"] == vid) & (tracks["frame"] == frame)]
    assert len(hit) == 1, (vid, frame, len(hit))
    return hit.iloc[0]


def copy_recording(src: Path, dst: Path) -> Path:
    for part in ("tracks", "tracksMeta", "recordingMeta"):
        shutil.copy(src / f"01_{part}.csv", dst / f"01_{part}.csv")
    return dst


def edit_lines(path: Path, edit) -> None:
    """Rewrite a CSV as text: ``edit`` gets and returns the list of lines (header first)."""
    lines = path.read_text().splitlines()
    path.write_text("\n".join(edit(lines)) + "\n")


def set_cell(path: Path, line: int, column: str, value: str) -> None:
    """Set one cell, ``line`` 1-based as an editor counts (1 = header)."""

    def edit(lines):
        col = lines[0].split(",").index(column)
        cells = lines[line - 1].split(",")
        cells[col] = value
        lines[line - 1] = ",".join(cells)
        return lines

    edit_lines(path, edit)


def line_of(path: Path, frame: int, vid: int) -> int:
    lines = path.read_text().splitlines()
    return next(i + 1 for i, s in enumerate(lines) if s.startswith(f"{frame},{vid},"))


def read_copy(folder: Path, **kwargs) -> pd.DataFrame:
    return read_highd(folder, "01", report=kwargs.pop("report", DataReport()), **kwargs)


# --- the geometry of the two carriageways ----------------------------------------------------


def test_upper_carriageway_travel_is_plus_y_and_its_right_is_plus_x():
    road = Carriageway(UPPER, UPPER_MARKS)
    # A car driving toward -X: its longitudinal coordinate must grow.
    _, y = road.to_scenario(np.array([300.0, 290.0, 280.0]), np.full(3, 14.0))
    assert np.all(np.diff(y) > 0)
    # Facing -X with image Y downward, the driver's right is -Y (the hard shoulder at the top).
    x, _ = road.to_scenario(np.array([300.0, 300.0]), np.array([15.0, 10.0]))
    assert x[1] > x[0]
    # The lane touching the median (largest Y) is lane 1, the one at the shoulder lane 3.
    x, _ = road.to_scenario(np.zeros(3), np.array([18.0, 14.0, 10.0]))
    assert road.lane_of(x).tolist() == [1, 2, 3]
    np.testing.assert_allclose(road.lateral_markings(), [0.0, 3.95, 7.79, 11.87])


def test_lower_carriageway_travel_is_plus_y_and_its_right_is_plus_x():
    road = Carriageway(LOWER, LOWER_MARKS)
    _, y = road.to_scenario(np.array([10.0, 20.0, 30.0]), np.full(3, 30.0))
    assert np.all(np.diff(y) > 0)
    # Facing +X with image Y downward, the driver's right is +Y (the hard shoulder at the bottom).
    x, _ = road.to_scenario(np.array([10.0, 10.0]), np.array([26.0, 34.0]))
    assert x[1] > x[0]
    x, _ = road.to_scenario(np.zeros(3), np.array([26.0, 30.0, 34.0]))
    assert road.lane_of(x).tolist() == [1, 2, 3]
    np.testing.assert_allclose(road.lateral_markings(), [0.0, 3.92, 7.85, 11.81])


@pytest.mark.parametrize("direction, marks", [(UPPER, UPPER_MARKS), (LOWER, LOWER_MARKS)])
def test_transforms_preserve_distances_and_flag_positions_off_the_carriageway(direction, marks):
    road = Carriageway(direction, marks)
    rng = np.random.default_rng(0)
    xc, yc = rng.uniform(0, 400, 20), rng.uniform(0, 40, 20)
    x, y = road.to_scenario(xc, yc)
    image = np.hypot(xc[:, None] - xc, yc[:, None] - yc)
    scenario = np.hypot(x[:, None] - x, y[:, None] - y)
    np.testing.assert_allclose(scenario, image, atol=1e-12)
    outside, _ = road.to_scenario(np.zeros(2), np.array([marks[0] - 0.1, marks[-1] + 0.1]))
    assert sorted(road.lane_of(outside).tolist()) == [0, road.n_lanes + 1]


def test_lane_ids_highd_would_write():
    # highD numbers areas from the top; with 3 lanes each way: upper 2, 3, 4; lower 6, 7, 8.
    upper, lower = Carriageway(UPPER, UPPER_MARKS), Carriageway(LOWER, LOWER_MARKS)
    assert upper.highd_lane_id(np.array([1, 2, 3]), 3).tolist() == [4, 3, 2]
    assert lower.highd_lane_id(np.array([1, 2, 3]), 3).tolist() == [6, 7, 8]


# --- the fixture recording -------------------------------------------------------------------


def test_both_directions_are_separate_periods_with_canonical_columns(tracks):
    assert tracks.dtypes.astype(str).to_dict() == TRACK_DTYPES
    assert set(tracks["dataset"]) == {"highd"}
    vehicles = tracks.groupby("period")["vehicle_id"].unique().apply(sorted).to_dict()
    assert vehicles == {"01_dir1": [4, 5, 6], "01_dir2": [1, 2, 3]}


@pytest.mark.parametrize(
    "vid, frame, x, y, lane",
    [
        # 10 Hz frame 4 is original frame 10 (t = 0.4 s): x 389.92 + 4.20/2, y 17.50 + 1.80/2
        (4, 4, 20.38 - 18.40, -392.02, 1),
        # frame 1 lies between original frames 2 and 3: x (11.20 + 12.40)/2 + 4.50/2
        (1, 1, 26.06 - 24.10, 14.05, 1),
        # frame 19 between original frames 47 and 48 (still lane 2), frame 20 = frame 50 (lane 1)
        (3, 19, 28.20 - 24.10, 67.50, 2),
        (3, 20, 28.00 - 24.10, 71.00, 1),
        # frame 23 between 57 and 58 (tie: lane of the earlier, 57, already lane 2)
        (5, 22, 20.38 - 12.50, -(350.88 + 2.30), 3),
        (5, 23, 20.38 - 12.70, -(347.68 + 2.30), 2),
    ],
)
def test_exact_centre_coordinates_and_lanes(tracks, vid, frame, x, y, lane):
    row = row_of(tracks, vid, frame)
    assert row["x"] == pytest.approx(x, abs=1e-9)
    assert row["y"] == pytest.approx(y, abs=1e-9)
    assert row["lane"] == lane


def test_every_vehicle_travels_along_plus_y(tracks):
    steps = tracks.groupby(["period", "vehicle_id"])["y"].diff().dropna()
    assert (steps > 0).all()
    speed = tracks.groupby("vehicle_id")["y"].apply(lambda y: np.diff(y.to_numpy()).mean() / 0.1)
    np.testing.assert_allclose(speed.loc[[1, 2, 3, 4, 5, 6]], [30, 22, 35, 28, 32, 20], rtol=1e-9)


def test_lane_changes_are_to_the_left_in_both_directions(tracks):
    # Both lane changers move toward the median: lane number and lateral x both decrease.
    for vid, before, after in ((3, 2, 1), (5, 3, 2)):
        track = tracks[tracks["vehicle_id"] == vid]
        lanes = list(dict.fromkeys(track["lane"]))
        assert lanes == [before, after]
        assert track["x"].iloc[-1] < track["x"].iloc[0]
    for _, period in tracks.groupby("period"):
        centre = period.groupby("lane")["x"].median()
        assert centre.index.tolist() == [1, 2, 3] and centre.is_monotonic_increasing


def test_resampled_frame_counts_and_shoulder_rows(fixture_folder):
    report = DataReport()
    tracks = read_highd(fixture_folder, "01", report=report)
    frames = tracks.groupby("vehicle_id")["frame"].agg(["min", "max", "size"])
    # 25 Hz frames 1..F span t = 0.04 .. F/25 s: 10 Hz frames 1 .. floor(F * 0.4)
    assert frames.loc[[1, 2, 3, 4, 5]].to_numpy().tolist() == [
        [1, 20, 20],
        [1, 30, 30],
        [1, 40, 40],
        [1, 24, 24],
        [1, 40, 40],
    ]
    # Vehicle 6 is on the hard shoulder (centre above 8.51) for its original frames 1..5.
    assert frames.loc[6].tolist() == [3, 16, 14]
    assert report.get("read", "highd_rows_off_carriageway") == 5
    assert report.get("read", "highd_rows") == 425
    assert report.get("read", "highd_lane_id_disagreements") == 0


def test_classes_and_sizes(tracks):
    per_vehicle = tracks.groupby("vehicle_id")[["v_class", "length", "width"]].first()
    assert per_vehicle["v_class"].to_dict() == {1: 2, 2: 3, 3: 2, 4: 2, 5: 2, 6: 3}
    # highD's width is the length along the road, its height the vehicle's width.
    assert per_vehicle.loc[2, ["length", "width"]].tolist() == [16.0, 2.5]
    assert per_vehicle.loc[4, ["length", "width"]].tolist() == [4.2, 1.8]


def test_bus_is_a_truck(fixture_folder, tmp_path):
    folder = copy_recording(fixture_folder, tmp_path)
    set_cell(folder / "01_tracksMeta.csv", 3, "class", "Bus")
    out = read_copy(folder)
    assert set(out.loc[out["vehicle_id"] == 2, "v_class"]) == {3}


def test_other_frame_rate_gives_the_same_10hz_tracks(fixture_folder, tmp_path, tracks):
    """The same recording written at 50 Hz (midpoints added) must read the same."""
    folder = copy_recording(fixture_folder, tmp_path)
    raw = pd.read_csv(fixture_folder / "01_tracks.csv")
    doubled = raw.copy()
    doubled["frame"] = 2 * raw["frame"]
    mids = []
    for _, track in raw.groupby("id"):
        a, b = track.iloc[:-1].reset_index(drop=True), track.iloc[1:].reset_index(drop=True)
        mid = a.copy()
        mid["frame"] = 2 * a["frame"] + 1
        mid[["x", "y"]] = (a[["x", "y"]] + b[["x", "y"]]) / 2
        mids.append(mid)
    out50 = pd.concat([doubled, *mids]).sort_values(["id", "frame"], kind="stable")
    out50.to_csv(folder / "01_tracks.csv", index=False, float_format="%.3f")
    set_cell(folder / "01_recordingMeta.csv", 2, "frameRate", "50")
    at50 = read_copy(folder)
    key = ["period", "vehicle_id", "frame"]
    at25 = tracks.sort_values(key).reset_index(drop=True)
    at50 = at50.sort_values(key).reset_index(drop=True)
    pd.testing.assert_frame_equal(at50[key + ["lane", "v_class"]], at25[key + ["lane", "v_class"]])
    np.testing.assert_allclose(at50[["x", "y"]], at25[["x", "y"]], atol=1e-9)


def test_resample_known_answer_at_24hz_with_a_hole():
    frame = np.r_[np.arange(3, 20), np.arange(27, 51)]
    t = frame / 24.0
    values = np.stack([2.0 + 0.5 * t, -1.0 * t], axis=1)
    nearest = frame[:, None].astype(float)
    interp, near, vid, k = resample_tracks(np.zeros(len(frame), int), frame, values, nearest, 24.0)
    # t = 0.125 .. 2.083 s: k = 2 .. 20, less k = 8..11 whose times fall in the hole (frames 19..27)
    assert k.tolist() == [2, 3, 4, 5, 6, 7, *range(12, 21)]
    np.testing.assert_allclose(interp[:, 0], 2.0 + 0.05 * k, atol=1e-12)
    np.testing.assert_allclose(interp[:, 1], -0.1 * k, atol=1e-12)
    # nearest original frame to 2.4 k, the earlier one on a tie (k = 5: 12 -> 12)
    s = 2.4 * k
    expected = np.where(s - np.floor(s + 1e-9) > 0.5, np.ceil(s), np.floor(s + 1e-9))
    np.testing.assert_array_equal(near[:, 0], expected)
    assert (vid == 0).all()


def test_short_hole_is_interpolated_and_counted(fixture_folder, tmp_path):
    folder = copy_recording(fixture_folder, tmp_path)
    path = folder / "01_tracks.csv"
    drop = {line_of(path, f, 3) for f in range(20, 24)}
    edit_lines(path, lambda lines: [s for i, s in enumerate(lines) if i + 1 not in drop])
    report = DataReport()
    out = read_copy(folder, report=report)
    track = out[out["vehicle_id"] == 3]
    assert track["frame"].tolist() == list(range(1, 41))
    # 10 Hz frame 8 (original 20, removed): the motion is linear there, so exactly 1.4*19 + 2.4
    assert row_of(out, 3, 8)["y"] == pytest.approx(29.0, abs=1e-9)
    assert report.get("read", "highd_frame_holes") == 1
    assert report.get("read", "frames_interpolated") == 2


def test_track_leaving_the_carriageway_keeps_its_longest_stretch(fixture_folder, tmp_path):
    folder = copy_recording(fixture_folder, tmp_path)
    path = folder / "01_tracks.csv"
    for f in (20, 21, 22):  # vehicle 4's centre onto the median (y 21.00 + 0.90)
        set_cell(path, line_of(path, f, 4), "y", "21.00")
    report = DataReport()
    out = read_copy(folder, report=report)
    frames = out.loc[out["vehicle_id"] == 4, "frame"]
    # original frames 23..60 are kept (38 rows > 19 rows of 1..19): t = 0.92 .. 2.4 s
    assert frames.tolist() == list(range(10, 25))
    assert report.get("read", "highd_rows_off_carriageway") == 5 + 3
    assert report.get("read", "highd_rows_cut_off_track") == 19


def test_non_positive_length_gets_the_default(fixture_folder, tmp_path):
    folder = copy_recording(fixture_folder, tmp_path)
    path = folder / "01_tracks.csv"
    set_cell(path, line_of(path, 10, 4), "width", "0.00")
    report = DataReport()
    out = read_copy(folder, report=report, default_length_m=5.0)
    assert row_of(out, 4, 4)["length"] == 5.0
    assert report.get("read", "highd_lengths_defaulted") == 1


# --- bad input ---------------------------------------------------------------------------------


@pytest.mark.parametrize("part", ["tracks", "tracksMeta", "recordingMeta"])
def test_missing_file(fixture_folder, tmp_path, part):
    folder = copy_recording(fixture_folder, tmp_path)
    (folder / f"01_{part}.csv").unlink()
    with pytest.raises(DataError) as err:
        read_copy(folder)
    assert err.value.file.endswith(f"01_{part}.csv")


@pytest.mark.parametrize(
    "part, column",
    [
        ("tracks", "laneId"),
        ("tracks", "height"),
        ("tracksMeta", "drivingDirection"),
        ("recordingMeta", "frameRate"),
        ("recordingMeta", "lowerLaneMarkings"),
    ],
)
def test_missing_column(fixture_folder, tmp_path, part, column):
    folder = copy_recording(fixture_folder, tmp_path)
    path = folder / f"01_{part}.csv"
    pd.read_csv(path, dtype=str).drop(columns=column).to_csv(path, index=False)
    with pytest.raises(DataError, match="missing column") as err:
        read_copy(folder)
    assert err.value.file == str(path) and err.value.column == column


@pytest.mark.parametrize("value, message", [("abc", "not a finite number"), ("", "empty value")])
def test_bad_number_names_file_row_and_column(fixture_folder, tmp_path, value, message):
    folder = copy_recording(fixture_folder, tmp_path)
    path = folder / "01_tracks.csv"
    set_cell(path, 10, "x", value)
    with pytest.raises(DataError, match=message) as err:
        read_copy(folder)
    assert (err.value.file, err.value.row, err.value.column) == (str(path), 10, "x")


@pytest.mark.parametrize("new_frame, kind", [("3", "goes backwards"), ("4", "repeats")])
def test_frames_must_increase_within_a_vehicle(fixture_folder, tmp_path, new_frame, kind):
    folder = copy_recording(fixture_folder, tmp_path)
    path = folder / "01_tracks.csv"
    set_cell(path, 6, "frame", new_frame)  # line 6 is vehicle 1's frame 5, after frame 4
    with pytest.raises(DataError, match=kind) as err:
        read_copy(folder)
    assert (err.value.row, err.value.column) == (6, "frame")


def test_long_hole_is_refused_at_the_row_after_it(fixture_folder, tmp_path):
    folder = copy_recording(fixture_folder, tmp_path)
    path = folder / "01_tracks.csv"
    drop = {line_of(path, f, 3) for f in range(20, 61)}
    edit_lines(path, lambda lines: [s for i, s in enumerate(lines) if i + 1 not in drop])
    with pytest.raises(DataError, match="misses") as err:
        read_copy(folder)
    # The first 10 Hz point after the hole, t = 2.5 s, is nearest to original frame 62.
    assert (err.value.file, err.value.row, err.value.column) == (
        str(path),
        line_of(path, 62, 3),
        "frame",
    )


NGSIM_CSV = (
    "Vehicle_ID,Frame_ID,Total_Frames,Global_Time,Local_X,Local_Y,Global_X,Global_Y,v_length,"
    "v_Width,v_Class,v_Vel,v_Acc,Lane_ID,O_Zone,D_Zone,Int_ID,Section_ID,Direction,Movement,"
    "Preceding,Following,Space_Headway,Time_Headway,Location\n"
    "2,13,437,1118846980200,16.467,35.381,6451137.641,1873344.962,14.5,4.9,2,40,0,2,,,,,,,0,0,"
    "0,0,us-101\n"
)
NGSIM_TXT = (
    "    1    12   884 1113433136100  16.884  48.213 6042842.116 2133117.662  14.3   6.4 2 "
    "12.50   0.00   2     0     0   0.00   0.00\n"
)


@pytest.mark.parametrize("text", [NGSIM_CSV, NGSIM_TXT], ids=["csv", "txt"])
def test_ngsim_file_is_refused(fixture_folder, tmp_path, text):
    folder = copy_recording(fixture_folder, tmp_path)
    (folder / "01_tracks.csv").write_text(text)
    with pytest.raises(DataError, match="NGSIM") as err:
        read_copy(folder)
    assert err.value.row == 1


@pytest.mark.parametrize(
    "part, line, column, value, message",
    [
        ("tracksMeta", 4, "class", "Van", "unknown vehicle class"),
        ("tracksMeta", 5, "drivingDirection", "3", "must be 1 or 2"),
        # vehicle 4 drives toward -X: declaring it lower-carriageway contradicts its motion
        ("tracksMeta", 5, "drivingDirection", "2", "moves the other way"),
        ("tracksMeta", 5, "id", "1", "appears twice"),
        ("recordingMeta", 2, "upperLaneMarkings", "8.51;abc;16.43", "lane markings"),
        ("recordingMeta", 2, "lowerLaneMarkings", "24.10;22.00;31.95", "ascending"),
        ("recordingMeta", 2, "id", "7", "file name says"),
        ("tracks", 8, "height", "0.00", "width must be positive"),
        ("tracks", 8, "laneId", "6.5", "expected an integer"),
    ],
)
def test_bad_values_name_file_row_and_column(
    fixture_folder, tmp_path, part, line, column, value, message
):
    folder = copy_recording(fixture_folder, tmp_path)
    path = folder / f"01_{part}.csv"
    set_cell(path, line, column, value)
    with pytest.raises(DataError, match=message) as err:
        read_copy(folder)
    assert (err.value.file, err.value.row, err.value.column) == (str(path), line, column)


def test_track_of_unknown_vehicle(fixture_folder, tmp_path):
    folder = copy_recording(fixture_folder, tmp_path)
    path = folder / "01_tracksMeta.csv"
    edit_lines(path, lambda lines: [s for s in lines if not s.startswith("6,")])
    with pytest.raises(DataError, match="no row in the tracksMeta") as err:
        read_copy(folder)
    tracks_path = folder / "01_tracks.csv"
    assert (err.value.row, err.value.column) == (line_of(tracks_path, 1, 6), "id")


def test_positions_in_feet_are_refused(fixture_folder, tmp_path):
    folder = copy_recording(fixture_folder, tmp_path)
    path = folder / "01_tracks.csv"
    raw = pd.read_csv(path)
    raw[["x", "y", "width", "height"]] /= 0.3048
    raw.to_csv(path, index=False, float_format="%.2f")
    meta = folder / "01_recordingMeta.csv"
    rec = pd.read_csv(meta, dtype=str)
    for column in ("upperLaneMarkings", "lowerLaneMarkings"):
        marks = [float(v) / 0.3048 for v in rec.loc[0, column].split(";")]
        rec.loc[0, column] = ";".join(f"{m:.2f}" for m in marks)
    rec.to_csv(meta, index=False)
    with pytest.raises(DataError, match="are the values in m") as err:
        read_copy(folder)
    assert err.value.file == str(path)
