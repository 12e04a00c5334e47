"""Unpredictability z: known answers, the plain reference, masks, and weaving vs steady cars."""

import numpy as np
import pytest
import torch
from tiny_world import make_tiny_world, scenes_from_tracks, tiny_config

from unpred.predictor.checkpoint import load_predictor
from unpred.predictor.lit import LitPredictor
from unpred.predictor.training import train_or_load_predictor
from unpred.unpredictability.measure import (
    ZConfig,
    _interpolation_weights,
    compute_z,
    compute_z_measures,
    compute_z_reference,
)
from unpred.utils.errors import ConfigError
from unpred.utils.options import build

START = 150  # window start frame; every car of the scenes below is on the road 3 s before
SMOOTHING_S = 0.5  # the tiny world's smoothing width T (track-edge margin 3 T = 15 frames)


def _random_predictor(**kwargs) -> LitPredictor:
    """An untrained predictor whose means depend on the encodings (not constant velocity)."""
    torch.manual_seed(1)
    lit = LitPredictor(**kwargs)
    torch.nn.init.normal_(lit.model.op.weight, std=0.05)
    return lit


@pytest.fixture(scope="module")
def world():
    return make_tiny_world()


@pytest.fixture(scope="module")
def scenes(world):
    """Two scenarios around the lane changer; slot 2 empty, slot 3 a regular car."""
    neighbours = [world.weaving_id, world.constant_id, -1, 20]
    return scenes_from_tracks(
        world.tracks,
        "tiny",
        "t0",
        [world.lane_change_id] * 2,
        [neighbours] * 2,
        [START, START + 30],
    )


@pytest.fixture(scope="module")
def trained(world, tmp_path_factory):
    path = train_or_load_predictor(tiny_config(), world.tracks, tmp_path_factory.mktemp("run"))
    return load_predictor(path)


def test_interpolation_weights():
    w, d = _interpolation_weights(2, 2)
    assert d == 1 and np.array_equal(w, [[0.5, 0.5], [0.0, 1.0]])
    w, d = _interpolation_weights(5, 2)
    assert d == 3 and np.array_equal(w[4], [0.0, 0.0, 0.5, 0.5])


def test_known_answer_with_a_constant_velocity_predictor(world, scenes):
    """Zero output layer: mean = constant velocity, sigmas = 1, rho = 0; z by hand."""
    lit = LitPredictor()
    torch.nn.init.zeros_(lit.model.op.weight)
    torch.nn.init.zeros_(lit.model.op.bias)
    keep = {"track_edges": "keep"}  # car 20 leaves the road 0.9 s after the second scene ends
    z, report = compute_z(lit, world.tracks, scenes, keep)
    tr = world.tracks[world.tracks.period == "t0"].set_index(["vehicle_id", "frame"])[["x", "y"]]
    for slot, vid in enumerate(scenes.neighbour_ids[0].tolist()):
        if vid < 0:
            continue
        for k in (0, 7, 40, 70):
            f = START + k - 2
            p = {j: tr.loc[(vid, f + j)].to_numpy() for j in (-2, 0, 1, 2)}
            v = p[0] - p[-2]
            expected = (np.linalg.norm(p[1] - p[0] - 0.5 * v) + np.linalg.norm(p[2] - p[0] - v)) / 2
            assert z[0, slot, k].item() == pytest.approx(expected, abs=2e-5)
    sigma, _ = compute_z(lit, world.tracks, scenes, {**keep, "measure": "sigma"})
    present = scenes.neighbour_mask
    torch.testing.assert_close(sigma[present], torch.full_like(sigma[present], 0.75 * 2**0.5))
    assert report["queries"] == int(present.sum()) == report["computed"]


@pytest.mark.parametrize("window", ["trailing", "before_start"])
def test_both_measures_from_one_pass_equal_each_on_its_own(world, scenes, window):
    lit = _random_predictor()
    options = {"window": window, "track_edges": "keep"}
    both = compute_z_measures(lit, world.tracks, scenes, options, ("error", "sigma"))
    for measure in ("error", "sigma"):
        alone, report = compute_z(lit, world.tracks, scenes, {**options, "measure": measure})
        assert torch.equal(both[measure][0], alone) and both[measure][1] == report
        assert alone.abs().max() > 0
    assert not torch.equal(both["error"][0], both["sigma"][0])
    with pytest.raises(ConfigError, match="measure"):
        compute_z_measures(lit, world.tracks, scenes, options, ("error", "spread"))


@pytest.mark.parametrize("reference", ["own", "target"])
@pytest.mark.parametrize("options", [{}, {"mean": "mixture"}, {"measure": "sigma"}])
def test_fast_path_equals_the_plain_reference(world, scenes, reference, options):
    lit = _random_predictor(sampling={"history_reference": reference})
    fast, report = compute_z(
        lit, world.tracks, scenes, {**options, "batch_size": 64}, smoothing_s=SMOOTHING_S
    )
    plain, plain_report = compute_z_reference(
        lit, world.tracks, scenes, options, smoothing_s=SMOOTHING_S
    )
    torch.testing.assert_close(fast, plain, atol=2e-6, rtol=1e-5)
    assert fast.abs().max() > 0
    # The two scenarios overlap by 40 steps: each (vehicle, frame) is computed once.
    assert report["unique_queries"] < report["computed"]
    if reference == "own":
        assert report["histories_encoded"] < 0.75 * plain_report["histories_encoded"]


def test_manoeuvre_free_predictor(world, scenes):
    lit = _random_predictor(model={"use_maneuvers": False})
    fast, _ = compute_z(lit, world.tracks, scenes, {"mean": "mixture"}, smoothing_s=SMOOTHING_S)
    plain, _ = compute_z_reference(lit, world.tracks, scenes, smoothing_s=SMOOTHING_S)
    torch.testing.assert_close(fast, plain, atol=2e-6, rtol=1e-5)


@pytest.mark.parametrize(("track_edges", "edge"), [("keep", 0), ("exclude", 15)])
def test_masked_steps_and_missing_histories_are_zero_and_counted(world, track_edges, edge):
    tr = world.tracks[world.tracks.period == "t0"]
    first = int(tr.loc[tr.vehicle_id == world.constant_id, "frame"].min())
    # The constant car enters the road at `first`: no full 3 s history until first + 30.
    sc = scenes_from_tracks(
        world.tracks,
        "tiny",
        "t0",
        [world.lane_change_id],
        [[world.constant_id, -1, -1, 20]],
        [first],
    )
    sc.neighbour_mask[0, 3, 50:] = False
    config = {"track_edges": track_edges}
    z, report = compute_z(LitPredictor(), world.tracks, sc, config, smoothing_s=SMOOTHING_S)
    k_first_full = 30 + 2  # prediction from k - 2 needs a history back to `first`
    # ... and, excluding track edges, one that starts 3 T = 15 frames after `first`.
    k_first = k_first_full + edge
    assert (z[0, 0, :k_first] == 0).all() and (z[0, 0, k_first:] > 0).all()
    assert (z[0, 1:3] == 0).all() and (z[0, 3, 50:] == 0).all() and (z[0, 3, :50] > 0).all()
    assert report["no_history"] == k_first_full and report["track_edge"] == edge
    assert report["queries"] == 71 + 50
    assert report["computed"] == report["queries"] - report["no_history"] - report["track_edge"]


def test_weaving_car_is_unpredictable_and_the_steady_one_is_not(trained, world, scenes):
    z, _ = compute_z(trained, world.tracks, scenes, smoothing_s=SMOOTHING_S)
    weaving, steady = z[:, 0].mean().item(), z[:, 1].mean().item()
    print(f"mean z weaving {weaving:.3f} m, steady {steady:.3f} m")
    assert weaving > 3 * steady, (weaving, steady)
    sigma, _ = compute_z(
        trained, world.tracks, scenes, {"measure": "sigma"}, smoothing_s=SMOOTHING_S
    )
    # Both are computed at the same steps: all present ones but car 20's last, at its track end.
    assert torch.isfinite(sigma).all() and torch.equal(sigma > 0, z > 0)
    assert 0.95 * scenes.neighbour_mask.sum() < (z > 0).sum() < scenes.neighbour_mask.sum()


def test_bad_z_config_is_a_config_error():
    with pytest.raises(ConfigError, match="measure='mse'"):
        build(ZConfig, {"measure": "mse"}, "predictor.z")
    with pytest.raises(ConfigError, match="t_n_s=0.25"):
        build(ZConfig, {"t_n_s": 0.25}, "predictor.z")
    with pytest.raises(ConfigError, match="predictor.z.tn"):
        build(ZConfig, {"tn": 0.2}, "predictor.z")
    with pytest.raises(ConfigError, match="track_edges='drop'"):
        build(ZConfig, {"track_edges": "drop"}, "predictor.z")
    with pytest.raises(ConfigError, match="edge_margin_s=-0.1"):
        build(ZConfig, {"edge_margin_s": -0.1}, "predictor.z")
    with pytest.raises(ConfigError, match="window='leading'"):
        build(ZConfig, {"window": "leading"}, "predictor.z")
    with pytest.raises(ConfigError, match="before_start_s=0.05"):
        build(ZConfig, {"before_start_s": 0.05}, "predictor.z")


def test_track_edges_need_the_smoothing_width_or_a_margin(world, scenes):
    lit = LitPredictor()
    with pytest.raises(ConfigError, match="smoothing_s"):
        compute_z(lit, world.tracks, scenes)
    with pytest.raises(ConfigError, match="smoothing_s"):
        compute_z_reference(lit, world.tracks, scenes)
    # An explicit margin, or keeping the track edges, needs no smoothing width.
    z, report = compute_z(lit, world.tracks, scenes, {"edge_margin_s": 1.5})
    zs, _ = compute_z(lit, world.tracks, scenes, smoothing_s=SMOOTHING_S)
    assert report["edge_margin_frames"] == 15 and torch.equal(z, zs)
    assert compute_z(lit, world.tracks, scenes, {"track_edges": "keep"})[1]["track_edge"] == 0
    with pytest.raises(ConfigError, match="t_n_s=5.2"):
        compute_z(lit, world.tracks, scenes, {"t_n_s": 5.2}, smoothing_s=SMOOTHING_S)
