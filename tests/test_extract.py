"""Lane-change scenarios on a hand-built road: neighbours, masks, lines, w, v_d, splits, rollout.

The road is straight but slanted (lane k's centre is x = 3.7 (k - 1/2) + 0.02 y), so that the
perpendicular distances differ from the lateral ones. Every vehicle but the ego drives along its
lane at constant speed (a linear track, which the smoothing keeps exactly). The ego moves from
lane 2 to lane 3 between lc - 20 and lc + 20 (cosine profile); its label flips at lc = 70.
"""

import math

import numpy as np
import pandas as pd
import pytest
import torch

from unpred.data.centrelines import MIN_LINE_POINTS
from unpred.data.extract import build_scenarios
from unpred.data.lane_changes import find_lane_changes
from unpred.data.report import DataReport
from unpred.data.scenarios import NEIGHBOUR_SLOTS, ScenarioBatch
from unpred.data.smoothing import smooth_tracks
from unpred.data.tracks import DT
from unpred.utils.errors import DataError

SLOPE = 0.02
ALONG = 1.0 / math.sqrt(1.0 + SLOPE**2)  # dy per metre driven along the lane
LC = 70
Y_EGO = 190.0  # ego's y at LC
LANE_WIDTH = 3.7 * ALONG  # perpendicular distance between neighbouring centrelines


def centre(lane: int, y: np.ndarray) -> np.ndarray:
    return 3.7 * (lane - 0.5) + SLOPE * y


def rows(vid, period, frames, x, y, lane):
    frames = np.asarray(frames)
    return pd.DataFrame(
        {
            "dataset": "synthetic",
            "period": period,
            "vehicle_id": vid,
            "frame": frames,
            "x": x,
            "y": y,
            "lane": np.broadcast_to(lane, frames.shape),
            "length": 4.5,
            "width": 1.8,
            "v_class": 2,
        }
    )


def cruiser(vid, period, lane, y_at, speed, first, last, at_frame=LC, lane_labels=None):
    """A vehicle on lane ``lane``'s centre at constant ``speed``, at ``y_at`` on ``at_frame``."""
    f = np.arange(first, last + 1)
    y = y_at + speed * ALONG * (f - at_frame) * DT
    return rows(vid, period, f, centre(lane, y), y, lane if lane_labels is None else lane_labels)


def lane_changer(vid, period, first=0, last=150, from_lane=2, to_lane=3):
    f = np.arange(first, last + 1)
    y = Y_EGO + 20.0 * ALONG * (f - LC) * DT
    phase = np.clip((f - LC + 20) / 40.0, 0.0, 1.0)
    shift = 3.7 * (1.0 - np.cos(np.pi * phase)) / 2.0
    x = centre(from_lane, y) + np.sign(to_lane - from_lane) * shift
    return rows(vid, period, f, x, y, np.where(f < LC, from_lane, to_lane))


def line_fillers(period, lanes, first_id):
    """Ten vehicles per lane within the centreline band, gone before the lane change."""
    return [
        cruiser(first_id + 10 * i + j, period, lane, 100.0 + 18.0 * j, 10.0, 0, 40, at_frame=0)
        for i, lane in enumerate(lanes)
        for j in range(10)
    ]


def main_scene(period: str, ego_id: int) -> list[pd.DataFrame]:
    f9 = np.arange(62, 101)
    y9 = Y_EGO + 10.0 + 20.0 * ALONG * (f9 - LC) * DT
    return [
        lane_changer(ego_id, period),
        # Labelled in lane 2 at LC - 1 only (its own change, too short to count): the nearest
        # origin-lane vehicle ahead, although it is labelled lane 1 at LC.
        rows(9, period, f9, centre(2, y9) - 1.85, y9, np.where(f9 < LC, 2, 1)),
        cruiser(5, period, 2, Y_EGO + 30.0, 22.0, 0, 150),
        cruiser(3, period, 2, Y_EGO + 60.0, 22.0, 0, 150),
        cruiser(12, period, 2, Y_EGO - 25.0, 18.0, 0, 150),
        cruiser(7, period, 3, Y_EGO + 20.0, 25.0, 0, LC + 10),  # leaves at LC + 10
        cruiser(15, period, 3, Y_EGO - 15.0, 20.0, LC - 5, 150),  # enters at LC - 5
        cruiser(20, period, 3, Y_EGO - 50.0, 20.0, 0, 150),
        cruiser(8, period, 1, Y_EGO + 5.0, 20.0, 0, 150),  # closest of all, but in lane 1
        cruiser(100, period, 5, 1000.0, 0.0, 0, 150),  # parked far away; sets the max id
        *line_fillers(period, (2, 3), 40),
    ]


def scenes() -> pd.DataFrame:
    pieces = (
        main_scene("t0", 10)  # 10 <= 0.7 * 100: train
        + main_scene("t3", 75)  # 0.7 < 75/100 <= 0.8: val
        + main_scene("t4", 95)  # test
        # Lane 4 held for 12 frames only: both changes lack a line through lane 4.
        + [
            rows(
                1,
                "t1",
                np.arange(151),
                centre(4, np.arange(151.0)),
                np.arange(151.0),
                np.where(np.arange(151) < LC - 12, 3, np.where(np.arange(151) < LC, 4, 5)),
            ),
            cruiser(2, "t1", 5, 100.0, 10.0, 0, 150),
            cruiser(3, "t1", 3, 100.0, 10.0, 0, 150),
        ]
        # Track starts 15 frames before its change: debounced, but the window starts earlier.
        + [lane_changer(4, "t2", first=LC - 15), *line_fillers("t2", (2, 3), 40)]
        # Alone on the road, changing to the left.
        + [lane_changer(50, "t5", from_lane=3, to_lane=2), *line_fillers("t5", (2, 3), 60)]
    )
    return pd.concat(pieces, ignore_index=True)


@pytest.fixture(scope="module")
def built():
    smoothed = smooth_tracks(scenes())
    report = DataReport()
    changes = find_lane_changes(smoothed, report=report)
    batches = build_scenarios(smoothed, changes, report=report)
    return smoothed, changes, batches, report.to_dict()["scenarios"]


def row_of(smoothed, period, vid, frame):
    one = smoothed[
        (smoothed.period == period) & (smoothed.vehicle_id == vid) & (smoothed.frame == frame)
    ]
    assert len(one) == 1
    return one.iloc[0]


def fitted_line(smoothed, period, lane, y_centre, band=100.0):
    """x = a + b y by numpy's least squares on the points picked by brute force."""
    pts = smoothed[
        (smoothed.period == period)
        & (smoothed.lane == lane)
        & ((smoothed.y - y_centre).abs() <= band)
    ]
    assert len(pts) >= MIN_LINE_POINTS
    b, a = np.polyfit(pts.y.to_numpy(), pts.x.to_numpy(), 1)
    return a, b


def test_counts_and_split_assignment(built):
    _, _, batches, counts = built
    assert counts["lane_changes"] == 7  # t0, t3, t4, two in t1, t2, t5
    assert counts["window_outside_track"] == 1
    assert counts["missing_lane_line"] == 2
    assert counts["kept"] == 4
    assert {s: len(b) for s, b in batches.items()} == {"train": 2, "val": 1, "test": 1}
    assert batches["train"].period == ["t0", "t5"] and batches["train"].ego_ids.tolist() == [10, 50]
    assert batches["val"].period == ["t3"] and batches["val"].ego_ids.tolist() == [75]
    assert batches["test"].period == ["t4"] and batches["test"].ego_ids.tolist() == [95]
    assert all(b.split == s for s, b in batches.items())
    assert batches["train"].dataset == ["synthetic", "synthetic"]
    # Only the lone ego of t5 has empty slots, all four of them.
    assert [counts[f"missing_{slot}"] for slot in NEIGHBOUR_SLOTS] == [1, 1, 1, 1]
    assert counts["desired_speed_from_ego"] == 1


@pytest.mark.parametrize("split", ["train", "val", "test"])
def test_neighbours_masks_and_replay(built, split):
    smoothed, _, batches, _ = built
    b = batches[split].select([0])
    period = b.period[0]
    assert b.neighbour_ids[0].tolist() == [9, 12, 7, 15]
    mask = b.neighbour_mask[0].numpy()
    steps = np.arange(71)
    np.testing.assert_array_equal(mask[0], (steps >= 12) & (steps <= 50))  # frames 62..100
    np.testing.assert_array_equal(mask[1], True)
    np.testing.assert_array_equal(mask[2], steps <= 30)  # gone after LC + 10
    np.testing.assert_array_equal(mask[3], steps >= 15)  # there from LC - 5
    offset = b.offset[0].numpy()
    for slot, vid in enumerate([9, 12, 7, 15]):
        for k in (0, 15, 30, 50, 70):
            pos = b.neighbour_pos[0, slot, k].numpy()
            speed = b.neighbour_speed[0, slot, k].item()
            if not mask[slot, k]:
                assert pos.tolist() == [0.0, 0.0] and speed == 0.0
                continue
            r = row_of(smoothed, period, vid, 50 + k)
            np.testing.assert_allclose(pos + offset, [r.x, r.y], rtol=0, atol=1e-9)
            assert speed == pytest.approx(r.speed, abs=1e-12)


def test_frames_offset_direction_and_rollout(built):
    smoothed, _, batches, _ = built
    b = batches["train"]
    assert b.start_frame.tolist() == [50, 50] and b.lc_frame.tolist() == [70, 70]
    assert b.direction.tolist() == [1, -1]
    assert b.z.shape == (2, 4, 71) and b.z.abs().sum() == 0
    start = row_of(smoothed, "t0", 10, 50)
    np.testing.assert_allclose(b.offset[0].numpy(), [start.x, start.y], rtol=0, atol=0)
    assert b.offset[0, 1].item() == pytest.approx(Y_EGO - 20.0 * ALONG * 2.0, abs=1e-9)
    np.testing.assert_array_equal(b.ego_states[:, 0, :2].numpy(), 0.0)
    # The human's actions rolled through the unicycle reproduce its states.
    states, actions = b.ego_states.numpy(), b.ego_actions.numpy()
    x, y, psi = states[:, 0, 0].copy(), states[:, 0, 1].copy(), states[:, 0, 2].copy()
    for k in range(70):
        x += DT * actions[:, k, 0] * np.cos(psi)
        y += DT * actions[:, k, 0] * np.sin(psi)
        psi += DT * actions[:, k, 1]
        assert np.abs(x - states[:, k + 1, 0]).max() < 1e-6
        assert np.abs(y - states[:, k + 1, 1]).max() < 1e-6
        assert np.abs(psi - states[:, k + 1, 2]).max() < 1e-9
    last = row_of(smoothed, "t0", 10, 120)
    np.testing.assert_allclose(states[0, 70], [last.x - start.x, last.y - start.y, last.heading])


def test_lines_distance_to_target_and_lane_width(built):
    smoothed, _, batches, _ = built
    b = batches["train"].select([0])
    ox, oy = b.offset[0].tolist()
    for line, lane in ((b.origin_line[0], 2), (b.target_line[0], 3)):
        a_ref, b_ref = fitted_line(smoothed, "t0", lane, Y_EGO)
        a, slope = line.tolist()
        assert slope == pytest.approx(b_ref, abs=1e-10)
        assert a - slope * oy + ox == pytest.approx(a_ref, abs=1e-8)  # back in the tracks frame
        # Close to the true centreline; the ego's own off-centre points bias the fit a little.
        assert slope == pytest.approx(SLOPE, abs=2e-3)
        assert a + slope * (Y_EGO - oy) == pytest.approx(centre(lane, Y_EGO) - ox, abs=0.05)

    a, slope = b.target_line[0].tolist()
    xy = b.ego_states[0, :, :2].numpy()
    d = np.abs(xy[:, 0] - a - slope * xy[:, 1]) / math.sqrt(1 + slope**2)
    # Against the true lane-3 centre: within the fit's bias (the smoothing has already moved the
    # ego 8 cm toward lane 3 at x_0, since its window sees the start of the manoeuvre).
    true_d = np.abs(xy[:, 0] + ox - centre(3, xy[:, 1] + oy)) * ALONG
    assert np.abs(d - true_d).max() < 0.03
    assert true_d[0] == pytest.approx(LANE_WIDTH - 0.085 * ALONG, abs=0.01)
    assert d[70] == pytest.approx(0.0, abs=0.03)  # settled in lane 3
    assert np.all(np.diff(d[5:36]) < 0)  # approaching the target centre during the move

    (ao, bo), (at, bt) = b.origin_line[0].tolist(), b.target_line[0].tolist()
    gap = np.abs((at - ao) + (bt - bo) * xy[:, 1]) / math.sqrt(1 + ((bo + bt) / 2) ** 2)
    assert b.lane_width[0].item() == pytest.approx(gap.mean(), abs=1e-12)
    assert b.lane_width[0].item() == pytest.approx(LANE_WIDTH, abs=0.05)


def test_desired_speed(built):
    _, _, batches, _ = built
    b = batches["train"]
    present = {20.0: 39 + 56, 18.0: 71, 25.0: 31}  # ids 9 and 15 at 20 m/s, 12, 7
    expected = sum(v * n for v, n in present.items()) / sum(present.values())
    assert b.desired_speed[0].item() == pytest.approx(expected, abs=1e-9)
    # The lone ego of t5 has no neighbours: its own mean speed (20 m/s along the lane, a bit
    # more while it also moves sideways).
    assert b.desired_speed[1].item() == pytest.approx(b.ego_actions[1, :, 0].mean().item())
    assert 20.0 < b.desired_speed[1].item() < 20.3
    assert b.neighbour_ids[1].tolist() == [-1, -1, -1, -1] and not b.neighbour_mask[1].any()


def test_no_lane_changes_gives_empty_batches_of_the_right_shape(tmp_path):
    smoothed = smooth_tracks(pd.concat(main_scene("t0", 10)[1:], ignore_index=True))
    report = DataReport()
    changes = find_lane_changes(smoothed, report=report)
    assert changes.empty
    batches = build_scenarios(smoothed, changes, report=report)
    assert set(batches) == {"train", "val", "test"}
    for b in batches.values():
        assert len(b) == 0 and b.ego_states.shape == (0, 71, 3)
        assert b.neighbour_pos.shape == (0, 4, 71, 2) and b.neighbour_mask.dtype == torch.bool
        assert b.ego_actions.shape == (0, 70, 2) and b.target_line.shape == (0, 2)
    batches["val"].save(tmp_path / "val.pt", fingerprint="f")
    loaded, _ = ScenarioBatch.load(tmp_path / "val.pt", expected_fingerprint="f")
    assert len(loaded) == 0 and loaded.split == "val" and loaded.z.shape == (0, 4, 71)


def test_lane_changes_that_disagree_with_the_tracks_are_refused(built):
    smoothed, changes, _, _ = built
    unknown = changes.copy()
    unknown.loc[unknown.index[1], "vehicle_id"] = 999
    with pytest.raises(DataError) as err:
        build_scenarios(smoothed, unknown, report=DataReport())
    assert err.value.column == "vehicle_id" and err.value.row == unknown.index[1]
    wrong = changes[changes.period == "t0"].copy()
    wrong["from_lane"] = 1
    with pytest.raises(DataError) as err:
        build_scenarios(smoothed, wrong, report=DataReport())
    assert err.value.column == "from_lane"
