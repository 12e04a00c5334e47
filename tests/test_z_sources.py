"""Placebo z (shuffled series, noise of the same marginal) and the reward-model specs."""

from dataclasses import replace

import numpy as np
import pytest
import torch
from scenario_factory import lane_change_batch

from unpred.pipeline.models import ModelSpec, controls, model_specs
from unpred.unpredictability.sources import (
    noise_z,
    placebo_rng,
    placebo_z,
    series_strata,
    shuffled_z,
    stratified_z,
)
from unpred.utils.errors import ConfigError

N, K = 6, 10


def masked_scene():
    mask = torch.ones(N, 4, K + 1, dtype=torch.bool)
    mask[0, 1] = False  # an empty slot: never receives nor gives a series
    mask[2, 3, :4] = False  # a neighbour that appears late
    mask[4, 0, 7:] = False  # ... and one that leaves early
    return lane_change_batch(n=N, k=K, seed=3, mask=mask)


def series_key(row: np.ndarray) -> tuple:
    return tuple(np.round(row, 12))


def test_shuffled_z_permutes_whole_series_among_present_neighbours():
    scene = masked_scene()
    full = scene.neighbour_mask.all(dim=-1)
    out = shuffled_z(scene.z, scene.neighbour_mask, np.random.default_rng(0))
    assert out.shape == scene.z.shape and out.dtype == scene.z.dtype
    assert torch.all(out[~scene.neighbour_mask] == 0)
    # Fully present recipients with fully present donors carry an original series unchanged.
    originals = {series_key(r) for r in scene.z[full].numpy()}
    received = [series_key(r) for r in out[full].numpy()]
    assert sum(r in originals for r in received) >= int(full.sum()) - 2
    # It is a real shuffle: most neighbours get another series than their own.
    assert (out[full] != scene.z[full]).any(dim=-1).float().mean() > 0.5


def test_shuffled_z_fills_absent_donor_steps_with_the_nearest_present_value():
    z = torch.zeros(2, 1, 5, dtype=torch.float64)
    mask = torch.zeros(2, 1, 5, dtype=torch.bool)
    z[0, 0, 1:3] = torch.tensor([1.0, 2.0])
    mask[0, 0, 1:3] = True  # donor present at steps 1, 2 only
    z[1, 0] = torch.arange(10.0, 15.0)
    mask[1, 0] = True  # recipient present at every step
    # Two series: the only derangement gives each the other's.
    rng = next(
        np.random.default_rng(s)
        for s in range(100)
        if (np.random.default_rng(s).permutation(2) == [1, 0]).all()
    )
    out = shuffled_z(z, mask, rng)
    assert out[1, 0].tolist() == [1.0, 1.0, 2.0, 2.0, 2.0]
    assert out[0, 0].tolist() == [0.0, 11.0, 12.0, 0.0, 0.0]


def confounded_scene(n: int = 400):
    """Neighbour speeds vary by scenario and z grows with speed (a confounder), two periods."""
    scene = lane_change_batch(n=n, k=K, seed=5)
    gen = torch.Generator().manual_seed(5)
    speed = 5.0 + 25.0 * torch.rand(n, 4, 1, generator=gen, dtype=torch.float64)
    noise = 0.002 * torch.rand(n, 4, K + 1, generator=gen, dtype=torch.float64)
    z = (0.001 * speed + noise) * scene.neighbour_mask
    periods = ["t0" if i % 2 else "t1" for i in range(n)]
    return replace(scene, neighbour_speed=speed.expand(n, 4, K + 1).clone(), z=z, period=periods)


def test_stratified_z_keeps_the_confounder_and_the_shuffle_does_not():
    scene = confounded_scene()
    mean_speed = scene.neighbour_speed.mean(-1).flatten().numpy()

    def link(z):  # correlation of a series' mean z with its neighbour's speed
        return np.corrcoef(z.mean(-1).flatten().numpy(), mean_speed)[0, 1]

    stratified, report = stratified_z(scene, np.random.default_rng(0))
    shuffled = shuffled_z(scene.z, scene.neighbour_mask, np.random.default_rng(0))
    assert link(scene.z) > 0.99
    assert link(stratified) > 0.9  # speed bins keep most of the link
    assert abs(link(shuffled)) < 0.2
    # ... but it is a real shuffle within the strata, never across slots or periods.
    assert (stratified != scene.z).any(dim=-1).float().mean() > 0.8
    strata = series_strata(scene)
    flat_in = scene.z.reshape(-1, K + 1).numpy()
    flat_out = stratified.reshape(-1, K + 1).numpy()
    origin = {series_key(r): i for i, r in enumerate(flat_in)}
    for i, row in enumerate(flat_out):
        assert strata[origin[series_key(row)]] == strata[i]
    slot = np.tile(np.arange(4), len(scene.period))
    assert len({(strata[i], slot[i]) for i in range(len(strata))}) == len(set(strata))
    assert report["series"] == 4 * len(scene.period) and report["strata"] >= 4 * 2 * 4


def test_the_stratified_placebo_is_a_seeded_placebo_source():
    scene = masked_scene()
    one = stratified_z(scene, np.random.default_rng(3))[0]
    assert placebo_z(scene, "stratified", np.random.default_rng(3)).equal(one)
    assert not one.equal(scene.z)
    assert torch.all(one[~scene.neighbour_mask] == 0)


def test_noise_z_has_the_marginal_of_the_observed_z_and_no_link_to_it():
    scene = lane_change_batch(n=200, k=30, seed=1)
    out = noise_z(scene.z, scene.neighbour_mask, np.random.default_rng(5))
    observed = scene.z[scene.neighbour_mask].numpy()
    drawn = out[scene.neighbour_mask].numpy()
    assert set(np.unique(drawn)) <= set(np.unique(observed))
    quantiles = [0.1, 0.5, 0.9]
    assert np.allclose(np.quantile(drawn, quantiles), np.quantile(observed, quantiles), atol=0.03)
    assert abs(np.corrcoef(drawn, observed)[0, 1]) < 0.05


def test_placebos_are_reproducible_per_seed_split_and_source():
    scene = masked_scene()
    a = placebo_z(scene, "shuffled", placebo_rng(0, "train", "shuffled"))
    b = placebo_z(scene, "shuffled", placebo_rng(0, "train", "shuffled"))
    c = placebo_z(scene, "shuffled", placebo_rng(1, "train", "shuffled"))
    d = placebo_z(scene, "shuffled", placebo_rng(0, "test", "shuffled"))
    assert torch.equal(a, b) and not torch.equal(a, c) and not torch.equal(a, d)
    with pytest.raises(ConfigError, match="not a placebo"):
        placebo_z(scene, "sigma", placebo_rng(0, "train", "sigma"))


FEATURES7 = ["phi_d", "phi_v", "phi_a", "phi_p", "phi_f", "phi_pz", "phi_fz"]


def test_model_specs_read_the_models_and_check_them():
    cfg = {
        "reward": {
            "models": {
                "baseline": {"features": FEATURES7[:5]},
                "unpredictability": {"features": FEATURES7},
                "placebo": {"features": FEATURES7, "z": "noise"},
                "dropped": None,
            }
        }
    }
    specs = model_specs(cfg)
    assert specs["baseline"] == ModelSpec("baseline", tuple(FEATURES7[:5]), "observed")
    assert specs["placebo"].z == "noise" and specs["placebo"].scenes_source == "noise"
    assert not specs["baseline"].reads_z and controls(specs) == ["placebo"]
    # A model without z features plans on the observed scenarios whatever its z says.
    cfg["reward"]["models"]["baseline"] = {"features": FEATURES7[:5], "z": "noise"}
    assert model_specs(cfg)["baseline"].scenes_source == "observed"
    aware = {"features": FEATURES7}
    bad = [
        ({"unpredictability": aware}, "must define 'baseline'"),
        ({"baseline": aware, "unpredictability": {"features": FEATURES7, "z": "x"}}, "z="),
        ({"baseline": aware, "unpredictability": {"feature": FEATURES7}}, "ility.feature:"),
        ({"baseline": aware, "unpredictability": {"z": "noise"}}, "unpredictability.features"),
        ({"baseline": FEATURES7, "unpredictability": aware}, "^reward"),
        ({"baseline": {"features": ["phi_q"]}, "unpredictability": aware}, "phi_q"),
    ]
    for models, message in bad:
        with pytest.raises(ConfigError, match=message):
            model_specs({"reward": {"models": models}})


def test_labelled_z_marks_the_erratic_neighbours_of_each_period(tmp_path):
    from unpred.unpredictability.sources import erratic_labels, labelled_z

    scene = masked_scene()
    scene.neighbour_ids[:] = torch.arange(N * 4).reshape(N, 4)
    scene.period = ["t0"] * 3 + ["t1"] * 3
    (tmp_path / "erratic-t0.csv").write_text("vehicle_id,erratic,kind\n1,1,weave\n2,0,none\n")
    (tmp_path / "erratic-t1.csv").write_text("vehicle_id,erratic,kind\n1,1,both\n13,1,speed\n")
    labels = erratic_labels(tmp_path, ["t0", "t1"])
    assert labels == {"t0": {1}, "t1": {1, 13}}
    z = labelled_z(scene, labels, 0.2)
    expected = torch.zeros(N, 4, dtype=torch.float64)
    expected[0, 1] = 0.2  # vehicle 1 in a t0 scenario, but masked at every step: z stays 0
    expected[3, 1] = 0.2  # vehicle 13 in t1
    assert torch.equal(z.amax(dim=-1), expected * scene.neighbour_mask.any(-1))
    assert torch.all(z[~scene.neighbour_mask] == 0)
    with pytest.raises(ConfigError, match="erratic-t2.csv is missing"):
        erratic_labels(tmp_path, ["t2"])


def test_a_null_model_is_left_out():
    models = {
        "baseline": {"features": FEATURES7[:5]},
        "unpredictability": {"features": FEATURES7},
        "sigma": None,
    }
    assert list(model_specs({"reward": {"models": models}})) == ["baseline", "unpredictability"]
