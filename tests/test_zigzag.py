"""The zig-zag experiment: the weave, the woven scenario, z, distances, the run and its files."""

import json
import math

import numpy as np
import pandas as pd
import pytest
import torch
from tiny_world import make_tiny_world, scenes_from_tracks

from unpred.data.extract import build_scenarios
from unpred.data.lane_changes import find_lane_changes
from unpred.data.report import DataReport
from unpred.data.scenarios import NEIGHBOUR_SLOTS, ScenarioBatch
from unpred.data.tracks import DT
from unpred.experiments.zigzag import (
    ZigzagConfig,
    min_distance,
    pick_scenario,
    run_zigzag,
    weave_offset,
    weave_scene,
    weave_start_frame,
    weave_tracks,
    write_zigzag,
)
from unpred.predictor.lit import LitPredictor
from unpred.reward.dynamics import rollout
from unpred.reward.features import (
    BASELINE_FEATURES,
    FEATURE_NAMES,
    FeatureConfig,
    FeatureNormaliser,
    compute_features,
)
from unpred.reward.linear import LinearReward
from unpred.unpredictability.measure import compute_z
from unpred.utils.errors import ConfigError, DataError
from unpred.utils.options import build

SLOT = NEIGHBOUR_SLOTS.index("target_preceding")
LEAD = 2 + 30  # n + H: the first z step's history starts this many frames before x_0
# The tiny world's tracks are short: z keeps the steps near track ends (no edge margin), so
# LEAD stays n + H.
KEEP = {"track_edges": "keep"}
FAR_LANE_1_CAR = 6  # in lane 1: never in the grid of a lane-3 car


@pytest.fixture(scope="module")
def world():
    return make_tiny_world()


@pytest.fixture(scope="module")
def scenes(world) -> ScenarioBatch:
    """The tiny world's one lane change (lane 2 -> 3), cut by the real extraction."""
    report = DataReport()
    changes = find_lane_changes(world.tracks, report=report)
    batches = build_scenarios(world.tracks, changes, split_fractions=(1.0, 1.0), report=report)
    return batches["train"]


@pytest.fixture(scope="module")
def constant_velocity():
    """Zero output layer: the mean is the constant-velocity extrapolation (a known z)."""
    lit = LitPredictor()
    torch.nn.init.zeros_(lit.model.op.weight)
    torch.nn.init.zeros_(lit.model.op.bias)
    return lit


@pytest.fixture(scope="module")
def random_predictor():
    """Untrained, with means that depend on the encodings (the social context included)."""
    torch.manual_seed(1)
    lit = LitPredictor()
    torch.nn.init.normal_(lit.model.op.weight, std=0.05)
    return lit


@pytest.fixture(scope="module")
def rewards(scenes):
    config = FeatureConfig()
    states = rollout(scenes.ego_states[:, 0], scenes.ego_actions)
    raw = compute_features(states, scenes.ego_actions, scenes.with_z(scenes.z + 0.3), config)
    normaliser = FeatureNormaliser.fit(raw)

    def theta(*values):
        return torch.tensor(values, dtype=torch.float64)

    return {
        "baseline": LinearReward(theta(1, 1, 5, 2, 1), BASELINE_FEATURES, config, normaliser),
        "unpredictability": LinearReward(
            theta(1, 1, 5, 0.5, 0.5, 2, 1), FEATURE_NAMES, config, normaliser
        ),
    }


@pytest.fixture(scope="module")
def result(scenes, world, constant_velocity, rewards):
    return run_zigzag(scenes, world.tracks, constant_velocity, KEEP, rewards, {}, {})


def _vehicle(tracks: pd.DataFrame, vehicle_id: int) -> pd.DataFrame:
    return tracks[tracks.vehicle_id == vehicle_id].sort_values("frame")


# --------------------------------------------------------------------------- the weave


def test_offset_is_zero_before_ramped_then_exactly_the_sine():
    amplitude, period, start = 0.8, 4.0, 100
    frames = np.arange(50, 250)
    offset = weave_offset(frames, start, amplitude, period)
    t = (frames - start) * DT
    assert np.array_equal(offset[frames <= start], np.zeros((frames <= start).sum()))
    after = frames >= start + 40
    np.testing.assert_allclose(
        offset[after], amplitude * np.sin(2 * np.pi * t[after] / period), rtol=0, atol=1e-14
    )
    # A quarter into the ramp: r(1/4) = (1/64) (10 - 15/4 + 6/16), times sin(pi/2) = 1.
    assert offset[frames == start + 10][0] == pytest.approx(amplitude * 6.625 / 64, abs=1e-14)
    # No jump: steps and their changes stay at the size of the sine's own (C2 ramp).
    omega = 2 * np.pi / period
    assert np.abs(np.diff(offset)).max() <= 1.5 * amplitude * omega * DT
    assert np.abs(np.diff(offset, 2)).max() <= 3.0 * amplitude * omega**2 * DT**2


def test_weave_starts_one_ramp_before_the_first_history():
    assert weave_start_frame(150, LEAD, 3.0) == 150 - 32 - 30
    assert weave_start_frame(150, LEAD, 2.05) == 150 - 32 - 21


def test_weave_tracks_changes_one_vehicle_and_keeps_its_kinematics_consistent(world):
    vid, start = 28, 88
    before = world.tracks.copy()
    woven = weave_tracks(world.tracks, "tiny", "t0", vid, 1.0, 3.0, start)
    pd.testing.assert_frame_equal(world.tracks, before)  # the input is left alone
    others = world.tracks.vehicle_id != vid
    pd.testing.assert_frame_equal(woven[others], world.tracks[others])

    old, new = _vehicle(world.tracks, vid), _vehicle(woven, vid)
    for column in ("frame", "y", "lane", "y_raw", "length", "width"):
        assert np.array_equal(new[column].to_numpy(), old[column].to_numpy()), column
    frames = new.frame.to_numpy()
    expected = weave_offset(frames, start, 1.0, 3.0)
    np.testing.assert_allclose(new.x.to_numpy() - old.x.to_numpy(), expected, atol=1e-12)
    np.testing.assert_allclose(
        (new.x_raw - new.x).to_numpy(), (old.x_raw - old.x).to_numpy(), atol=1e-12
    )

    # The tracks table's definition: the unicycle rolled from the first frame with the
    # recorded speed and heading reproduces the positions; turn rate = heading change / dt.
    x, y = new.x.to_numpy(), new.y.to_numpy()
    v, psi, omega = new.speed.to_numpy(), new.heading.to_numpy(), new.turn_rate.to_numpy()
    x_roll = x[0] + np.concatenate([[0.0], np.cumsum(DT * v[:-1] * np.cos(psi[:-1]))])
    y_roll = y[0] + np.concatenate([[0.0], np.cumsum(DT * v[:-1] * np.sin(psi[:-1]))])
    assert np.abs(x_roll - x).max() < 1e-9 and np.abs(y_roll - y).max() < 1e-9
    np.testing.assert_allclose(omega[:-2], np.diff(psi)[:-1] / DT, atol=1e-9)
    # Before the weave the kinematics are the recorded ones; after it the car moves sideways.
    early = frames < start - 1
    for column in ("heading", "speed", "turn_rate"):
        np.testing.assert_allclose(new[column][early], old[column][early], atol=1e-9)
    lateral = new.speed * np.cos(new.heading) - old.speed * np.cos(old.heading)
    assert lateral[frames > start + 30].abs().max() > 1.5  # A omega = 2.1 m/s


def test_weave_of_an_unknown_vehicle_is_a_data_error(world):
    with pytest.raises(DataError, match="vehicle 999 of tiny t0"):
        weave_tracks(world.tracks, "tiny", "t0", 999, 1.0, 3.0, 0)


def test_weave_scene_replays_the_woven_slot_only(world, scenes):
    vid = int(scenes.neighbour_ids[0, SLOT])
    start = int(scenes.start_frame[0])
    woven_tracks = weave_tracks(world.tracks, "tiny", "t0", vid, 1.0, 3.0, start - 40)
    woven = weave_scene(scenes, 0, "target_preceding", woven_tracks)
    assert len(woven) == 1
    for name, value in scenes.tensor_fields().items():
        if name in ("neighbour_pos", "neighbour_speed"):
            others = [m for m in range(len(NEIGHBOUR_SLOTS)) if m != SLOT]
            assert torch.equal(getattr(woven, name)[:, others], value[:, others]), name
        else:
            assert torch.equal(getattr(woven, name), value), name

    window = _vehicle(woven_tracks, vid).set_index("frame").loc[start : start + scenes.horizon]
    offset = scenes.offset[0].numpy()
    pos = woven.neighbour_pos[0, SLOT].numpy()
    np.testing.assert_allclose(pos, window[["x", "y"]].to_numpy() - offset, atol=1e-12)
    np.testing.assert_allclose(woven.neighbour_speed[0, SLOT].numpy(), window.speed, atol=1e-12)
    frames = np.arange(start, start + scenes.horizon + 1)
    shift = pos[:, 0] - scenes.neighbour_pos[0, SLOT, :, 0].numpy()
    np.testing.assert_allclose(shift, weave_offset(frames, start - 40, 1.0, 3.0), atol=1e-12)


def test_weave_scene_of_an_empty_slot_is_a_data_error(world, scenes):
    emptied = scenes.select([0])
    emptied.neighbour_ids[0, SLOT] = -1
    with pytest.raises(DataError, match="no target_preceding"):
        weave_scene(emptied, 0, SLOT, world.tracks)


# --------------------------------------------------------------------------- measures


def test_min_distance_is_the_brute_force_minimum():
    gen = torch.Generator().manual_seed(0)
    n, k1 = 5, 12
    ego = torch.randn(n, k1, 3, generator=gen, dtype=torch.float64) * 5
    other = torch.randn(n, k1, 2, generator=gen, dtype=torch.float64) * 5
    mask = torch.rand(n, k1, generator=gen) > 0.3
    mask[0, 0] = True
    other[0, 0] = ego[0, 0, :2]  # distance 0 at step 0, which is not counted
    mask[4] = False
    got = min_distance(ego, other, mask).numpy()
    for i in range(n):
        gaps = [
            math.dist(ego[i, k, :2].tolist(), other[i, k].tolist())
            for k in range(1, k1)
            if mask[i, k]
        ]
        if gaps:
            assert got[i] == pytest.approx(min(gaps), rel=1e-14)
        else:
            assert math.isnan(got[i])


def test_woven_car_z_changes_and_cars_outside_its_grid_do_not(world, scenes, random_predictor):
    vid = int(scenes.neighbour_ids[0, SLOT])
    start = int(scenes.start_frame[0])
    woven_tracks = weave_tracks(world.tracks, "tiny", "t0", vid, 1.0, 3.0, start - LEAD - 30)
    sc = scenes_from_tracks(
        world.tracks, "tiny", "t0", [int(scenes.ego_ids[0])], [[vid, FAR_LANE_1_CAR]], [start]
    )
    z_old, _ = compute_z(random_predictor, world.tracks, sc, KEEP)
    z_new, _ = compute_z(random_predictor, woven_tracks, sc, KEEP)
    assert (z_old[0, 1] > 0).all() and torch.equal(z_new[0, 1], z_old[0, 1])
    assert (z_new[0, 0] - z_old[0, 0]).abs().mean() > 0.1 * z_old[0, 0].mean()


# --------------------------------------------------------------------------- the experiment


def test_run_zigzag_weaves_the_first_eligible_scenario(result, scenes):
    assert result.scenario == 0 and result.slot == "target_preceding"
    assert result.vehicle_id == int(scenes.neighbour_ids[0, SLOT])
    assert result.from_frame == int(scenes.start_frame[0]) - LEAD - 30
    assert result.snapshot_step == int(scenes.lc_frame[0] - scenes.start_frame[0]) == 20
    # Constant velocity cannot follow a 1 m, 3 s weave: z grows many times over, and the
    # other cars' z (their own paths only, for this predictor) stays as it was.
    assert result.z_mean["woven"] > 5 * result.z_mean["original"] > 0
    for name, z in result.z_mean_by_slot.items():
        if name != "target_preceding":
            assert z["woven"] == z["original"], name
    assert torch.equal(
        result.woven_scene.z[0, SLOT] > 0, result.woven_scene.neighbour_mask[0, SLOT]
    )


def test_run_zigzag_distances_are_those_of_its_plans(result, rewards):
    woven, original = result.woven_scene, result.original_scene
    for name in rewards:
        assert all(result.converged[name].values()), name
        for scene, plans, key in (
            (original, result.plans_original, "original"),
            (woven, result.plans_woven, "woven"),
        ):
            states = plans[name][0].numpy()
            assert states.shape == (woven.horizon + 1, 3)
            other = scene.neighbour_pos[0, SLOT].numpy()
            brute = np.linalg.norm(states[1:, :2] - other[1:], axis=1).min()
            assert result.min_distance[name][key] == pytest.approx(brute, rel=1e-12)
    human = np.linalg.norm(
        woven.ego_states[0, 1:, :2].numpy() - woven.neighbour_pos[0, SLOT, 1:].numpy(), axis=1
    )
    assert result.human_min_distance["woven"] == pytest.approx(human.min(), rel=1e-12)
    # The weave moves the car: the woven plans see another scene than the original ones.
    assert not torch.equal(result.plans_woven["baseline"], result.plans_original["baseline"])
    json.dumps(result.to_dict(), allow_nan=False)


def test_zero_amplitude_changes_nothing(scenes, world, constant_velocity, rewards):
    flat = run_zigzag(
        scenes, world.tracks, constant_velocity, KEEP, rewards, {}, {"amplitude_m": 0.0}
    )
    assert torch.equal(flat.woven_scene.neighbour_pos, flat.original_scene.neighbour_pos)
    assert torch.equal(flat.woven_scene.z, flat.original_scene.z)
    for name, d in flat.min_distance.items():
        assert d["woven"] == pytest.approx(d["original"], abs=1e-9), name


def test_pick_scenario_skips_and_refuses_ineligible_scenarios(world, scenes):
    gappy = scenes.select([0])
    gappy.neighbour_mask[0, SLOT, 5] = False
    two = ScenarioBatch.concat([gappy, scenes])
    assert pick_scenario(two, world.tracks, SLOT, LEAD) == 1
    with pytest.raises(DataError, match="misses its target_preceding neighbour at 1 steps"):
        pick_scenario(two, world.tracks, SLOT, LEAD, scenario=0)
    with pytest.raises(ConfigError, match="zigzag.scenario=2 is outside 0..1"):
        pick_scenario(two, world.tracks, SLOT, LEAD, scenario=2)
    with pytest.raises(DataError, match="none of the 2 scenarios"):
        pick_scenario(two, world.tracks, SLOT, lead_frames=10_000)


def test_write_zigzag_writes_json_markdown_and_figure(result, tmp_path):
    paths = write_zigzag(result, tmp_path / "results", tmp_path / "figures")
    assert [p.name for p in paths] == ["zigzag.json", "zigzag.md", "zigzag.png"]
    stored = json.loads(paths[0].read_text())
    assert stored == json.loads(json.dumps(result.to_dict()))
    change = stored["min_distance"]["baseline"]["change"]
    d = result.min_distance["baseline"]
    assert change == pytest.approx(d["woven"] - d["original"])
    text = paths[1].read_text()
    assert "| reward | min distance original | min distance woven | change |" in text
    for name, d in result.min_distance.items():
        row = f"| {name} | {d['original']:.2f} | {d['woven']:.2f} | {change_cell(d)} |"
        assert row in text, row
    assert paths[2].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(tmp_path.rglob("*.tmp"))


def change_cell(d):
    return f"{d['woven'] - d['original']:+.2f}"


# --------------------------------------------------------------------------- config


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"amplitude_m": -1.0}, "amplitude_m=-1.0"),
        ({"amplitude_m": float("nan")}, "amplitude_m=nan"),
        ({"amplitude_m": "big"}, r"zigzag\.amplitude_m: Value 'big' .*converted to Float"),
        ({"period_s": 0.2}, "period_s=0.2"),
        ({"slot": "left"}, "slot='left'"),
        ({"scenario": -1}, "scenario=-1"),
        ({"scenario": 1.5}, r"zigzag\.scenario: Value '1\.5' .*converted to Integer"),
        ({"snapshot_step": True}, r"zigzag\.snapshot_step: Value 'True' .*converted to Integer"),
        ({"amplitude": 1.0}, r"zigzag\.amplitude: Key 'amplitude' not in 'ZigzagConfig'"),
    ],
)
def test_bad_config_is_a_config_error(values, message):
    with pytest.raises(ConfigError, match=message):
        build(ZigzagConfig, values, "zigzag")


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"amplitude_m": "big"}, "must be a number"),
        ({"scenario": 1.5}, "scenario=1.5"),
        ({"snapshot_step": True}, "snapshot_step=True"),
    ],
)
def test_config_built_directly_checks_its_types(values, message):
    with pytest.raises(ConfigError, match=message):
        ZigzagConfig(**values)


def test_run_zigzag_reads_the_planner_section_without_its_target(
    scenes, world, constant_velocity, rewards
):
    section = {"_target_": "unpred.planning.planner.PlannerConfig", "max_itr": 5}
    with pytest.raises(ConfigError, match=r"planner\.max_itr"):
        run_zigzag(scenes, world.tracks, constant_velocity, KEEP, rewards, section, {})


def test_run_zigzag_refuses_bad_requests(scenes, world, constant_velocity, rewards):
    def run(config, chosen=rewards):
        return run_zigzag(scenes, world.tracks, constant_velocity, KEEP, chosen, {}, config)

    with pytest.raises(ConfigError, match="snapshot_step=71 is outside 0..70"):
        run({"snapshot_step": 71})
    with pytest.raises(ConfigError, match="zigzag.scenario=1 is outside 0..0"):
        run({"scenario": 1})
    with pytest.raises(ConfigError, match="at least one reward"):
        run({}, chosen={})
