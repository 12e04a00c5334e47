"""Lane-change detection: debouncing, ramps, skipped lanes, counts, several vehicles and files."""

import numpy as np
import pandas as pd
import pytest

from unpred.data.lane_changes import LANE_CHANGE_COLUMNS, find_lane_changes
from unpred.data.report import DataReport
from unpred.utils.errors import ConfigError


def track(lanes: list[tuple[int, int]], vid: int = 1, period: str = "t0", first: int = 0):
    """Rows of one vehicle whose lane labels are runs of (lane, number of frames)."""
    labels = np.concatenate([np.full(n, lane) for lane, n in lanes])
    return pd.DataFrame(
        {
            "dataset": "us101",
            "period": period,
            "vehicle_id": vid,
            "frame": np.arange(first, first + len(labels)),
            "x": 3.7 * labels,
            "y": np.arange(len(labels), dtype=float),
            "lane": labels,
            "length": 4.5,
            "width": 1.8,
            "v_class": 2,
        }
    )


def detect(tables, **kwargs):
    report = DataReport()
    found = find_lane_changes(pd.concat(tables, ignore_index=True), report=report, **kwargs)
    return found, report.to_dict()["lane_changes"]


def test_one_debounced_change_with_exact_holds():
    # Old lane frames 0..9 (exactly 1 s), new lane frames 10..19 (exactly 1 s).
    found, counts = detect([track([(2, 10), (3, 10)], first=100)])
    assert list(found.columns) == list(LANE_CHANGE_COLUMNS)
    assert found.to_dict("records") == [
        {
            "dataset": "us101",
            "period": "t0",
            "vehicle_id": 1,
            "lc_frame": 110,
            "from_lane": 2,
            "to_lane": 3,
        }
    ]
    assert counts == {"candidates": 1, "ramp": 0, "debounce": 0, "skipped_lane": 0, "kept": 1}


@pytest.mark.parametrize("runs", [[(2, 9), (3, 30)], [(2, 30), (3, 9)]])
def test_a_hold_one_frame_short_is_debounced(runs):
    found, counts = detect([track(runs)])
    assert found.empty and counts["debounce"] == 1 and counts["kept"] == 0


def test_flicker_at_the_line_is_debounced_and_a_later_clean_change_kept():
    # 2 -> 3 -> 2 -> 3 while straddling the line: every one of these changes has a run of 2 or
    # 3 frames on one side, so all are debounced; the clean 3 -> 4 at frame 75 is kept.
    found, counts = detect([track([(2, 30), (3, 2), (2, 3), (3, 40), (4, 15)])])
    assert found[["lc_frame", "from_lane", "to_lane"]].values.tolist() == [[75, 3, 4]]
    assert counts["candidates"] == 4 and counts["debounce"] == 3 and counts["kept"] == 1


def test_ramps_and_skipped_lanes_are_dropped_and_counted():
    tables = [
        track([(7, 20), (6, 20), (5, 20)], vid=1),  # 7 -> 6 and 6 -> 5 touch ramp lanes
        track([(2, 20), (4, 20)], vid=2),  # skips lane 3
        track([(3, 20), (2, 20), (1, 20)], vid=3),  # two kept changes to the left
        track([(6, 5), (5, 20)], vid=4),  # ramp and too short: counted as ramp
    ]
    found, counts = detect(tables, excluded_lanes=[6, 7, 8])
    assert found[["vehicle_id", "lc_frame", "from_lane", "to_lane"]].values.tolist() == [
        [3, 20, 3, 2],
        [3, 40, 2, 1],
    ]
    assert counts == {"candidates": 6, "ramp": 3, "debounce": 0, "skipped_lane": 1, "kept": 2}


def test_without_exclusions_ramp_changes_are_kept():
    found, _ = detect([track([(7, 20), (6, 20)])])
    assert found[["from_lane", "to_lane"]].values.tolist() == [[7, 6]]


def test_periods_and_vehicles_are_kept_apart():
    # The same id in two periods, rows interleaved: a change must not appear across the files.
    a = track([(2, 15)], vid=5, period="t0")
    b = track([(3, 15), (2, 15)], vid=5, period="t1")
    c = track([(1, 15)], vid=6, period="t0")
    table = pd.concat([a, b, c]).sample(frac=1.0, random_state=1)
    found, counts = detect([table])
    assert found[["period", "vehicle_id", "lc_frame"]].values.tolist() == [["t1", 5, 15]]
    assert counts["candidates"] == 1


def test_custom_debounce_and_bad_value():
    found, _ = detect([track([(2, 5), (3, 5)])], debounce_s=0.5)
    assert len(found) == 1
    with pytest.raises(ConfigError):
        detect([track([(2, 5), (3, 5)])], debounce_s=-1.0)


def test_empty_table_gives_empty_result():
    found, counts = detect([track([(2, 5)]).iloc[:0]])
    assert found.empty and list(found.columns) == list(LANE_CHANGE_COLUMNS)
    assert counts["candidates"] == 0
