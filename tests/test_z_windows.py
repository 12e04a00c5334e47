"""z near track ends (``track_edges``), z before the manoeuvre (``window: before_start``), and
longer look-backs (``t_n_s`` up to 2 s), on the tiny world."""

import numpy as np
import pandas as pd
import pytest
import torch
from tiny_world import make_tiny_world, scenes_from_tracks

from unpred.predictor.lit import LitPredictor
from unpred.unpredictability.measure import _interpolation_weights, compute_z, compute_z_reference

SMOOTHING_S = 0.5  # the tiny world's smoothing width T: the margin is 3 T = 15 frames
EDGE = 15
START = 150  # every car of the scenes below is on the road from 6.6 s before it
BEFORE = {"window": "before_start"}  # window of 2 s = 20 frames ending at the start


def _constant_velocity_predictor() -> LitPredictor:
    """Zero output layer: the mean is the last history step (2 frames) continued."""
    lit = LitPredictor()
    torch.nn.init.zeros_(lit.model.op.weight)
    torch.nn.init.zeros_(lit.model.op.bias)
    return lit


def _random_predictor() -> LitPredictor:
    """An untrained predictor whose means depend on the encodings (not constant velocity)."""
    torch.manual_seed(1)
    lit = LitPredictor()
    torch.nn.init.normal_(lit.model.op.weight, std=0.05)
    return lit


def _cv_z(xy: pd.DataFrame, vid: int, frame: int, n: int) -> float:
    """z at ``frame`` of a constant-velocity prediction made n frames before, by hand."""
    origin = frame - n
    p = {j: xy.loc[(vid, origin + j)].to_numpy() for j in range(-2, n + 1)}
    v = p[0] - p[-2]
    return float(np.mean([np.linalg.norm(p[j] - p[0] - j / 2 * v) for j in range(1, n + 1)]))


@pytest.fixture(scope="module")
def world():
    return make_tiny_world()


@pytest.fixture(scope="module")
def positions(world):
    return world.tracks.set_index(["vehicle_id", "frame"])[["x", "y"]]


@pytest.fixture(scope="module")
def extents(world):
    return world.tracks.groupby("vehicle_id").frame.agg(["min", "max"])


@pytest.fixture(scope="module")
def track_ends(world, extents):
    """One scene per car that leaves the road: itself in slot 0 over its last 71 frames."""
    ends = extents[(extents["max"] < 400) & (extents["max"] - extents["min"] > 130)]
    vids = [int(v) for v in ends.index]
    return scenes_from_tracks(
        world.tracks,
        "tiny",
        "t0",
        vids,
        [[v, -1, -1, -1] for v in vids],
        [int(ends.loc[v, "max"]) - 70 for v in vids],
    )


@pytest.fixture(scope="module")
def scenes(world, extents):
    """Scenes covering every case: mid-track, track ends, late entries, masks, empty slots."""
    first = int(extents.loc[world.constant_id, "min"])
    ending = int(extents[(extents["max"] < 390) & (extents["max"] > 250)].index[0])
    sc = scenes_from_tracks(
        world.tracks,
        "tiny",
        "t0",
        [world.lane_change_id] * 4,
        [
            [world.weaving_id, world.constant_id, -1, 20],
            [world.weaving_id, world.constant_id, ending, 20],
            [world.constant_id, world.weaving_id, -1, 999],
            [ending, world.constant_id, world.weaving_id, -1],
        ],
        [START, START + 30, first + 25, int(extents.loc[ending, "max"]) - 60],
    )
    sc.neighbour_mask[0, 1, 30:40] = False
    sc.neighbour_mask[1, 0] = False  # a slot never shown: no before_start queries
    return sc


# --------------------------------------------------------------------------- track edges


def test_z_is_inflated_at_track_ends_unless_they_are_excluded(world, track_ends):
    lit = _constant_velocity_predictor()
    kept, kept_report = compute_z(lit, world.tracks, track_ends, {"track_edges": "keep"})
    z, report = compute_z(lit, world.tracks, track_ends, smoothing_s=SMOOTHING_S)
    mid = kept[:, 0, 20:41].mean()
    print(f"mean z mid-track {mid:.4f} m, last 5 frames {kept[:, 0, 66:].mean():.4f} m")
    # Nearly raw positions at the last frames: z several times the mid-track value.
    assert kept[:, 0, 66:].mean() > 3 * mid
    # Excluded: the last 15 frames (observed within the margin) are zero and counted ...
    assert (z[:, 0, 71 - EDGE :] == 0).all() and (z[:, 0, : 71 - EDGE] > 0).all()
    # ... the others are those of `keep`, and the last computed ones are as low as mid-track.
    torch.testing.assert_close(z[:, 0, : 71 - EDGE], kept[:, 0, : 71 - EDGE], rtol=0, atol=1e-7)
    assert z[:, 0, 71 - EDGE - 5 : 71 - EDGE].mean() < 1.5 * mid
    assert kept_report["track_edge"] == 0 and kept_report["computed"] == 71 * len(track_ends)
    assert report["track_edge"] == EDGE * len(track_ends) and report["no_history"] == 0
    assert report["computed"] == report["queries"] - report["track_edge"]
    assert report["edge_margin_frames"] == EDGE and report["track_edges"] == "exclude"


def test_an_explicit_margin_sets_the_excluded_frames(world, track_ends):
    lit = _constant_velocity_predictor()
    z, report = compute_z(lit, world.tracks, track_ends, {"edge_margin_s": 0.5})
    assert (z[:, 0, 66:] == 0).all() and (z[:, 0, :66] > 0).all()
    assert report["track_edge"] == 5 * len(track_ends)
    zero, _ = compute_z(lit, world.tracks, track_ends, {"edge_margin_s": 0.0})
    assert torch.equal(zero, compute_z(lit, world.tracks, track_ends, {"track_edges": "keep"})[0])


# --------------------------------------------------------------------------- fast == plain


@pytest.mark.parametrize("window", ["trailing", "before_start"])
@pytest.mark.parametrize("track_edges", ["exclude", "keep"])
def test_fast_path_equals_the_plain_reference(world, scenes, window, track_edges):
    lit = _random_predictor()
    config = {"window": window, "track_edges": track_edges}
    fast, report = compute_z(
        lit, world.tracks, scenes, {**config, "batch_size": 64}, smoothing_s=SMOOTHING_S
    )
    plain, plain_report = compute_z_reference(lit, world.tracks, scenes, config, smoothing_s=0.5)
    torch.testing.assert_close(fast, plain, atol=2e-6, rtol=1e-5)
    assert fast.abs().max() > 0 and (fast[~scenes.neighbour_mask] == 0).all()
    counts = ["queries", "computed", "no_history", "track_edge", "unknown_vehicles"]
    if window == "before_start":
        counts += ["window_slots", "empty_windows"]
        # 3 slots without a vehicle, 2 never shown (masked, unknown id); the constant car of
        # scene 2 entered the road 2.5 s before the start: too late for any window frame.
        assert report["window_slots"] == 4 * 4 - 3 - 2 and report["empty_windows"] >= 1
    for key in counts:
        assert report[key] == plain_report[key], key
    assert report["no_history"] > 0 and report["unknown_vehicles"] == 1
    assert (report["track_edge"] > 0) == (track_edges == "exclude")
    assert report["computed"] + report["no_history"] + report["track_edge"] == report["queries"]


# --------------------------------------------------------------------------- before_start


def test_before_start_is_the_window_mean_held_over_the_shown_steps(world, scenes, positions):
    lit = _constant_velocity_predictor()
    z, report = compute_z(lit, world.tracks, scenes, BEFORE, smoothing_s=SMOOTHING_S)
    shown = scenes.neighbour_mask
    for slot, vid in ((0, world.weaving_id), (1, world.constant_id)):
        # Window frames START - 19 .. START, each predicted from 2 frames before it.
        expected = np.mean([_cv_z(positions, vid, f, 2) for f in range(START - 19, START + 1)])
        assert z[0, slot, shown[0, slot]] == pytest.approx(expected, abs=2e-6)
        assert (z[0, slot, ~shown[0, slot]] == 0).all()
    assert shown[0, 1].sum() == 61  # masked over steps 30..39: zero there, held elsewhere
    # Without a vehicle, never shown, or entered the road too late: zero throughout.
    assert (z[0, 2] == 0).all() and (z[1, 0] == 0).all() and (z[2, 0] == 0).all()
    assert report["window"] == "before_start"


def _weave_after(tracks: pd.DataFrame, vid: int, after: int, sign: int) -> pd.DataFrame:
    """``tracks`` with car ``vid`` weaving 1 m at 0.5 Hz at frames after (sign > 0) or at and
    before (sign < 0) frame ``after``; continuous at ``after``."""
    woven = tracks.copy()
    rows = (woven.vehicle_id == vid) & (np.sign(woven.frame - after - 0.5) == sign)
    t = (woven.loc[rows, "frame"] - after) * 0.1
    woven.loc[rows, "x"] += np.sin(2 * np.pi * t / 2.0)
    return woven


@pytest.mark.parametrize("edges", ["exclude", "keep"])
def test_before_start_z_does_not_see_motion_after_the_start(world, scenes, edges):
    lit = _random_predictor()
    vid = world.constant_id
    config = {"track_edges": edges}
    after = _weave_after(world.tracks, vid, START, +1)
    before = _weave_after(world.tracks, vid, START, -1)
    kw = {"smoothing_s": SMOOTHING_S}
    z, _ = compute_z(lit, world.tracks, scenes, {**config, **BEFORE}, **kw)
    z_after, _ = compute_z(lit, after, scenes, {**config, **BEFORE}, **kw)
    z_before, _ = compute_z(lit, before, scenes, {**config, **BEFORE}, **kw)
    trailing, _ = compute_z(lit, world.tracks, scenes, config, **kw)
    trailing_after, _ = compute_z(lit, after, scenes, config, **kw)
    # Scene 0, slot 1 starts at START: its before_start z is blind to the weave after it ...
    assert z[0, 1, 0] > 0 and torch.equal(z_after[0], z[0])
    # ... while the trailing z of the same slot sees it from step 1 (observed START + 1) on,
    assert torch.equal(trailing_after[0, 1, 0], trailing[0, 1, 0])
    assert (trailing_after[0, 1, 1:30] - trailing[0, 1, 1:30]).abs().mean() > 0.05
    # and the before_start z does see a weave before the start.
    assert (z_before[0, 1] - z[0, 1])[scenes.neighbour_mask[0, 1]].abs().min() > 1e-3


# --------------------------------------------------------------------------- longer t_n


def test_interpolation_weights_for_longer_look_backs():
    for n in (2, 5, 10, 20):
        w, d = _interpolation_weights(n, 2)
        assert d == -(-n // 2) and w.shape == (n, d + 1)
        np.testing.assert_allclose(w.sum(axis=1), 1.0)
        # Offsets linear in the frame: j / 2 points (offset 0 is the row at k - n).
        np.testing.assert_allclose(w @ np.arange(d + 1), np.arange(1, n + 1) / 2)


@pytest.mark.parametrize("t_n_s", [0.2, 0.5, 1.0, 2.0])
def test_known_answer_for_longer_look_backs(world, scenes, positions, t_n_s):
    n = round(t_n_s / 0.1)
    lit = _constant_velocity_predictor()
    z, report = compute_z(
        lit, world.tracks, scenes, {"t_n_s": t_n_s, "track_edges": "keep"}, smoothing_s=0.5
    )
    for slot, vid in ((0, world.weaving_id), (1, world.constant_id)):
        for k in (0, 7, 25, 70):
            expected = _cv_z(positions, vid, START + k, n)
            assert z[0, slot, k].item() == pytest.approx(expected, abs=2e-5), (slot, k)
    assert report["computed"] > 0


@pytest.mark.parametrize("window", ["trailing", "before_start"])
def test_a_one_second_look_back_equals_the_plain_reference(world, scenes, window):
    lit = _random_predictor()
    config = {"t_n_s": 1.0, "window": window}
    fast, report = compute_z(lit, world.tracks, scenes, config, smoothing_s=SMOOTHING_S)
    plain, plain_report = compute_z_reference(
        lit, world.tracks, scenes, config, smoothing_s=SMOOTHING_S
    )
    torch.testing.assert_close(fast, plain, atol=2e-6, rtol=1e-5)
    assert fast.abs().max() > 0 and report["computed"] == plain_report["computed"]
