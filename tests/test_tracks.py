"""The canonical tracks table: frame checks, gap interpolation, unit plausibility."""

import numpy as np
import pandas as pd
import pytest

from unpred.data.report import DataReport
from unpred.data.tracks import check_plausible_units, finalize_tracks, lane_spacing
from unpred.utils.errors import DataError


def table(frames, vehicle_ids=None, x=None):
    n = len(frames)
    return pd.DataFrame(
        {
            "dataset": "d",
            "period": "t0",
            "vehicle_id": vehicle_ids if vehicle_ids is not None else [1] * n,
            "frame": frames,
            "x": x if x is not None else np.linspace(0.0, 1.0, n),
            "y": np.arange(n, dtype=float) * 2.0,
            "lane": 1,
            "length": 4.5,
            "width": 1.8,
            "v_class": 2,
        }
    )


def test_short_gap_is_interpolated_and_counted():
    report = DataReport()
    out = finalize_tracks(table([0, 1, 4, 5]), source="f.txt", report=report, max_gap_frames=5)
    assert out["frame"].tolist() == [0, 1, 2, 3, 4, 5]
    # y was 0, 2, 4, 6 at frames 0, 1, 4, 5: linear in the frame inside the gap
    np.testing.assert_allclose(out["y"], [0, 2, 8 / 3, 10 / 3, 4, 6])
    assert report.get("read", "gaps_interpolated") == 1
    assert report.get("read", "frames_interpolated") == 2


@pytest.mark.parametrize(
    "frames, match, row",
    [([0, 1, 1, 2], "repeats", 4), ([0, 2, 1], "goes backwards", 4), ([0, 1, 30], "misses 28", 4)],
)
def test_bad_frames_name_file_row_and_column(frames, match, row):
    with pytest.raises(DataError, match=match) as info:
        finalize_tracks(table(frames), source="f.txt", report=DataReport(), max_gap_frames=10)
    assert info.value.file == "f.txt" and info.value.row == row and info.value.column == "frame"


def test_vehicles_interleaved_in_file_order_are_fine():
    df = table([0, 0, 1, 1], vehicle_ids=[1, 2, 1, 2])
    out = finalize_tracks(df, source="f", report=DataReport(), max_gap_frames=1)
    assert out["vehicle_id"].tolist() == [1, 1, 2, 2]


def test_units_plausibility():
    df = pd.concat(
        [
            table([0, 1], x=[1.8, 1.9]).assign(lane=1),
            table([0, 1], x=[5.5, 5.6]).assign(lane=2, vehicle_id=2),
        ]
    )
    check_plausible_units(df, source="f", unit="feet")
    with pytest.raises(DataError, match="lanes are 1.13 m apart"):
        check_plausible_units(df.assign(x=df["x"] * 0.3048), source="f", unit="feet")
    with pytest.raises(DataError, match="length"):
        check_plausible_units(df.assign(length=1.3), source="f", unit="feet")


def lanes_at(centres: dict[int, float]) -> pd.DataFrame:
    """Two frames of one vehicle per lane, at the given lateral centres (m)."""
    return pd.concat(
        [table([0, 1], x=[x, x]).assign(lane=lane, vehicle_id=lane) for lane, x in centres.items()]
    )


def test_lane_spacing_counts_the_empty_lanes_between_occupied_ones():
    # A small sample with lanes 1, 3 and 5 only: centres 7.2 m apart are 3.6 m per lane.
    df = lanes_at({1: 1.8, 3: 9.0, 5: 16.2})
    assert lane_spacing(df) == pytest.approx(3.6)
    check_plausible_units(df, source="f", unit="feet")
    with pytest.raises(DataError, match="lanes are 1.10 m apart"):
        check_plausible_units(df.assign(x=df["x"] * 0.3048), source="f", unit="feet")
    # Lanes inferred from x with configured edges: their spacing is the edges', not checked.
    check_plausible_units(
        df.assign(x=df["x"] * 0.3048), source="f", unit="feet", lanes_from_positions=True
    )


def test_lane_spacing_ignores_ramps_side_by_side():
    # US-101: lanes 1-6, the on-ramp 7 right of lane 6, the off-ramp 8 at the same x as 7.
    centres = {lane: 1.8 + 3.6 * (lane - 1) for lane in range(1, 7)} | {7: 23.4, 8: 23.4}
    assert lane_spacing(lanes_at(centres)) == pytest.approx(3.6)
    assert lane_spacing(lanes_at({2: 5.0})) is None
