"""Feature values on hand-computed cases, masks, the paper form's gate, the speed floor, the
normaliser, the linear reward and the reward configs."""

import json
import logging
import math
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from scenario_factory import lane_change_batch, scene_from_parts

from unpred.reward.dynamics import rollout
from unpred.reward.features import (
    BASELINE_FEATURES,
    FEATURE_NAMES,
    FeatureConfig,
    FeatureNormaliser,
    compute_features,
    feature_indices,
)
from unpred.reward.linear import LinearReward
from unpred.utils.errors import ConfigError, DataError
from unpred.utils.options import build

# The hand-computed cases use c_p = c_f = 50 (the shrink c z^2 stays below the squared gaps).
PAPER = FeatureConfig(form="paper", z_shrink="subtract", c_p=50.0, c_f=50.0)
SMOOTH = FeatureConfig(form="smooth", c_p=50.0, c_f=50.0)
UP = math.pi / 2  # heading along +y
W = 3.7
TARGET = (-W, 0.0)  # target centreline x = -3.7


def sig(t: float) -> float:
    return 1.0 / (1.0 + math.exp(-t))


def sabs(t: float, eps: float) -> float:
    return math.sqrt(t * t + eps * eps) - eps


def one_step(
    config: FeatureConfig,
    ego=(0.0, 0.0, UP),
    action=(20.0, 0.0),
    neighbours: dict | None = None,
    line=TARGET,
    vd=20.0,
) -> dict[str, float]:
    """Features of one step with the ego at ``ego`` after ``action``; neighbours maps a slot to
    (x, y, speed, z) at that step, or to None for a masked slot."""
    neighbours = neighbours or {}
    pos = torch.zeros(1, 4, 2, 2, dtype=torch.float64)
    speed = torch.zeros(1, 4, 2, dtype=torch.float64)
    z = torch.zeros(1, 4, 2, dtype=torch.float64)
    mask = torch.zeros(1, 4, 2, dtype=torch.bool)
    for slot, value in neighbours.items():
        if value is None:
            continue
        nx, ny, nv, nz = value
        pos[0, slot, 1] = torch.tensor([nx, ny], dtype=torch.float64)
        speed[0, slot, 1], z[0, slot, 1], mask[0, slot, 1] = nv, nz, True
    actions = torch.tensor([[action]], dtype=torch.float64)
    scene = scene_from_parts(
        torch.zeros(1, 3, dtype=torch.float64),
        actions,
        pos,
        speed,
        mask,
        z,
        torch.tensor([line], dtype=torch.float64),
        torch.tensor([W], dtype=torch.float64),
        torch.tensor([vd], dtype=torch.float64),
    )
    states = torch.tensor([[ego]], dtype=torch.float64)
    out = compute_features(states, actions, scene, config)[0, 0]
    return dict(zip(FEATURE_NAMES, out.tolist(), strict=True))


d_tilt = 3.0 / math.sqrt(1.25)  # ego (0, 4) to x = 1 + 0.5 y
ahead = {0: (0.0, 20.0, 18.0, 1.0)}  # 20 m straight ahead, z = 1 m
diag45 = {2: (-10.0, 10.0, 18.0, 0.5)}  # ahead-left at 45 degrees
gate_in = {0: (-10.0, 0.1, 18.0, 0.0)}  # angle pi/2 - atan(0.01): just in front
gate_out = {0: (-10.0, -0.1, 18.0, 0.0)}  # just behind
behind = {2: (0.0, -10.0, 18.0, 0.0)}
follower = {3: (-W, -10.0, 22.0, 0.5)}
r2_f = 2.7**2 + 100.0  # ego at (-1, 0) to the follower

CASES = [
    # (config, setting, feature, expected)
    (PAPER, dict(ego=(-1.0, 0.0, UP)), "phi_d", -math.exp(2.7 / W)),
    (SMOOTH, dict(ego=(-1.0, 0.0, UP)), "phi_d", -math.exp(sabs(2.7, 0.1) / W)),
    (PAPER, dict(ego=(-5.0, 0.0, UP)), "phi_d", -math.exp(1.3 / W)),  # unsigned: beyond the line
    (PAPER, dict(ego=(0.0, 4.0, UP), line=(1.0, 0.5)), "phi_d", -math.exp(d_tilt / W)),
    (PAPER, dict(ego=(-W, 0.0, UP)), "phi_d", -1.0),
    (PAPER, dict(action=(18.0, 0.3)), "phi_v", -4.0),
    (PAPER, dict(action=(18.0, 0.3)), "phi_a", -0.09),
    (PAPER, dict(neighbours=ahead), "phi_p", -math.exp(-400.0 / 400.0)),
    (PAPER, dict(neighbours=ahead), "phi_pz", -math.exp(-(400.0 - 50.0) / 400.0)),
    (SMOOTH, dict(neighbours=ahead), "phi_p", -sig(UP / 0.1) * math.exp(-400.0 / 400.25)),
    (PAPER, dict(neighbours=diag45), "phi_p", -math.exp(-math.pi / 4) * math.exp(-0.5)),
    (PAPER, dict(neighbours=diag45), "phi_pz", -math.exp(-math.pi / 4) * math.exp(-187.5 / 400)),
    (
        SMOOTH,
        dict(neighbours=diag45),
        "phi_p",
        -math.exp(-sabs(math.pi / 4, 0.05))
        * sig((UP - sabs(math.pi / 4, 0.05)) / 0.1)
        * math.exp(-200.0 / 400.25),
    ),
    (
        PAPER,
        dict(neighbours={**ahead, **diag45}),
        "phi_p",
        -math.exp(-1) - math.exp(-math.pi / 4 - 0.5),
    ),
    (
        PAPER,
        dict(neighbours=gate_in),
        "phi_p",
        -math.exp(-(UP - math.atan(0.01))) * math.exp(-100.01 / 400),
    ),
    (PAPER, dict(neighbours=gate_out), "phi_p", 0.0),
    (PAPER, dict(neighbours=behind), "phi_p", 0.0),
    (
        SMOOTH,
        dict(neighbours=behind),
        "phi_p",
        -math.exp(-sabs(math.pi, 0.05))
        * sig((UP - sabs(math.pi, 0.05)) / 0.1)
        * math.exp(-100.0 / 400.25),
    ),
    # Only slots 0 and 2 are preceding vehicles; slot 1 and the follower do not enter phi_p.
    (PAPER, dict(neighbours={1: (0.0, 20.0, 18.0, 1.0), 3: (0.0, 20.0, 18.0, 1.0)}), "phi_p", 0.0),
    (PAPER, dict(neighbours={0: None}), "phi_p", 0.0),  # masked
    (PAPER, dict(neighbours={0: None}), "phi_pz", 0.0),
    (
        PAPER,
        dict(ego=(-1.0, 0.0, UP), neighbours=follower),
        "phi_f",
        -(2.7**2 / W**2) * math.exp(-r2_f / 22.0**2),
    ),
    (
        PAPER,
        dict(ego=(-1.0, 0.0, UP), neighbours=follower),
        "phi_fz",
        -(2.7**2 / W**2) * math.exp(-(r2_f - 12.5) / 22.0**2),
    ),
    # h2 = d^2 / w^2 is the same in both forms.
    (
        SMOOTH,
        dict(ego=(-1.0, 0.0, UP), neighbours=follower),
        "phi_f",
        -(2.7**2 / W**2) * math.exp(-r2_f / 22.0**2),
    ),
    (PAPER, dict(ego=(-W, 0.0, UP), neighbours=follower), "phi_f", 0.0),  # on the target line
    (PAPER, dict(ego=(-1.0, 0.0, UP), neighbours={3: None}), "phi_f", 0.0),
    (PAPER, dict(ego=(-1.0, 0.0, UP), neighbours={0: (-W, -10.0, 22.0, 0.5)}), "phi_f", 0.0),
    # Speed floor 0.5 m/s: the ego's speed in phi_p, the follower's in phi_f.
    (
        PAPER,
        dict(action=(0.1, 0.0), neighbours={0: (0.0, 1.0, 0.0, 0.0)}),
        "phi_p",
        -math.exp(-1.0 / 0.25),
    ),
    (
        PAPER,
        dict(action=(-5.0, 0.0), neighbours={0: (0.0, 1.0, 0.0, 0.0)}),
        "phi_p",
        -math.exp(-1.0 / 25.0),
    ),
    (
        SMOOTH,
        dict(action=(0.1, 0.0), neighbours={0: (0.0, 1.0, 0.0, 0.0)}),
        "phi_p",
        -sig(UP / 0.1) * math.exp(-1.0 / 0.26),
    ),
    (
        PAPER,
        dict(ego=(-1.0, 0.0, UP), neighbours={3: (-W, -1.0, 0.0, 0.0)}),
        "phi_f",
        -(2.7**2 / W**2) * math.exp(-(2.7**2 + 1.0) / 0.25),
    ),
]


@pytest.mark.parametrize("config, setting, feature, expected", CASES)
def test_hand_computed_value(config, setting, feature, expected):
    assert one_step(config, **setting)[feature] == pytest.approx(expected, rel=1e-12, abs=1e-15)


def test_each_z_shrink_of_the_squared_gap():
    ahead = {0: (0.0, 20.0, 18.0, 1.0)}  # straight ahead: h1 = 1 (paper), sig(pi/2 / 0.1)
    # c z^2 = 1000 m^2 exceeds the squared gap (< 400 m^2).
    paper = one_step(FeatureConfig(form="paper", z_shrink="subtract", c_p=1000.0), neighbours=ahead)
    assert paper["phi_pz"] == pytest.approx(paper["phi_p"] * math.exp(1000.0 / 20.0**2))
    floor = one_step(FeatureConfig(z_shrink="floor", c_p=1000.0), neighbours=ahead)
    assert floor["phi_pz"] == pytest.approx(-sig(UP / 0.1), rel=1e-12)
    # Where c z^2 equals the squared gap the floor is eps log 2 (softplus at 0).
    gap2 = -math.log(-paper["phi_p"]) * 20.0**2
    exact = one_step(FeatureConfig(z_shrink="floor", c_p=gap2, eps_gap2=2.0), neighbours=ahead)
    expected = -sig(UP / 0.1) * math.exp(-2.0 * math.log(2.0) / 400.25)  # s(v)^2 = v^2 + 0.5^2
    assert exact["phi_pz"] == pytest.approx(expected, rel=1e-9)
    # The ratio r^2 / (r + s): r = 400 m^2 (the squared gap), s = 1000 m^2.
    ratio = one_step(FeatureConfig(c_p=1000.0), neighbours=ahead)
    expected = -sig(UP / 0.1) * math.exp(-(400.0**2 / 1400.0) / 400.25)
    assert ratio["phi_pz"] == pytest.approx(expected, rel=1e-12)


def test_the_ratio_shrink_equals_phi_p_at_z_zero_and_approaches_the_paper_far_away():
    still = {0: (0.0, 20.0, 18.0, 0.0)}
    at_zero = one_step(FeatureConfig(), neighbours=still)
    assert at_zero["phi_pz"] == at_zero["phi_p"]
    # Far car, small shrink: r - s + s^2 / r to first order (r = 1600, s = 20).
    far = {0: (0.0, 40.0, 18.0, 0.02)}
    config = FeatureConfig(form="paper", c_p=5e4, t_p=2.0)
    subtract = one_step(replace(config, z_shrink="subtract"), neighbours=far)["phi_pz"]
    ratio = one_step(config, neighbours=far)["phi_pz"]
    assert ratio == pytest.approx(subtract, rel=1e-3) and ratio != subtract


def _proximity_along_y(config: FeatureConfig, ys: torch.Tensor, z: float) -> torch.Tensor:
    """phi_pz of an ego at (0, y) for each y (B,), a leader at (0, 30) with that z: (B,)."""
    out = []
    for y in ys:
        out.append(one_step(config, ego=(0.0, float(y), UP), neighbours={0: (0.0, 30.0, 18.0, z)}))
    return torch.tensor([o["phi_pz"] for o in out], dtype=torch.float64)


@pytest.mark.parametrize("z", [0.03, 0.1, 0.2])
def test_the_ratio_shrink_pushes_back_inside_the_radius_without_a_curvature_spike(z):
    # sqrt(c_p) z = 4.2, 14 and 28 m; the ego moves from 40 m to 2 m behind the leader.
    config = FeatureConfig(c_p=2e4)
    radius = math.sqrt(config.c_p) * z
    gaps = torch.linspace(max(2.0, 0.3 * radius), 1.5 * radius + 2.0, 60, dtype=torch.float64)
    h = 1e-3

    def slope_and_curvature(cfg):
        ys = 30.0 - gaps
        f0 = _proximity_along_y(cfg, ys, z)
        fp, fm = _proximity_along_y(cfg, ys + h, z), _proximity_along_y(cfg, ys - h, z)
        return (fp - fm) / (2 * h), (fp - 2 * f0 + fm) / h**2

    slope, curvature = slope_and_curvature(config)
    slope_p, curvature_p = slope_and_curvature(replace(config, c_p=0.0))
    inside = gaps < radius
    # Moving toward the leader always lowers phi_pz, by at least a tenth of what it lowers phi_p
    # where it is non-negligible ...
    assert bool((slope < 0).all())
    assert bool((slope[inside] <= 0.1 * slope_p[inside]).all() or radius < 5)
    # ... and its curvature stays of the order of phi_p's (the floor's edge spikes to ~+2 m^-2).
    assert curvature.abs().max() <= 3.0 * curvature_p.abs().max() + 0.02
    floor_slope, floor_curvature = slope_and_curvature(replace(config, z_shrink="floor"))
    deep = gaps < radius - 2.0
    if bool(deep.any()):  # the floor is flat there: the defect
        assert bool((floor_slope[deep].abs() < 1e-4 * slope_p[deep].abs()).all())
    # At the radius itself (r = s) the floor's curvature spikes; the ratio's does not.
    gaps = torch.tensor([radius], dtype=torch.float64)
    spike = slope_and_curvature(replace(config, z_shrink="floor"))[1].abs().max()
    assert spike > 5.0 * curvature.abs().max()


def test_increment_features_are_zero_at_z_zero_and_the_difference_otherwise():
    still = {0: (0.0, 20.0, 18.0, 0.0), 3: (-W, -10.0, 22.0, 0.0)}
    moving = {0: (0.0, 20.0, 18.0, 0.1), 3: (-W, -10.0, 22.0, 0.1)}
    increment = FeatureConfig(z_features="increment")
    for neighbours in (still, moving):
        inc = one_step(increment, ego=(-1.0, 0.0, UP), neighbours=neighbours)
        base = one_step(FeatureConfig(), ego=(-1.0, 0.0, UP), neighbours=neighbours)
        assert inc["phi_p"] == base["phi_p"] and inc["phi_f"] == base["phi_f"]
        assert inc["phi_pz"] == pytest.approx(base["phi_pz"] - base["phi_p"], abs=1e-15)
        assert inc["phi_fz"] == pytest.approx(base["phi_fz"] - base["phi_f"], abs=1e-15)
    assert one_step(increment, ego=(-1.0, 0.0, UP), neighbours=still)["phi_pz"] == 0.0
    assert one_step(increment, ego=(-1.0, 0.0, UP), neighbours=moving)["phi_pz"] < -1e-3


def test_features_use_the_neighbours_at_the_next_step():
    """Step k is scored with the neighbours at k+1: a neighbour present only at step 0 counts
    for nothing, one present only at the last step counts at feature step K-1."""
    k = 4
    for present, expected_nonzero in [(0, []), (k, [k - 1]), (2, [1])]:
        mask = torch.zeros(1, 4, k + 1, dtype=torch.bool)
        mask[0, 0, present] = True
        scene = lane_change_batch(n=1, k=k, mask=mask)
        states = rollout(scene.ego_states[:, 0], scene.ego_actions)
        raw = compute_features(states, scene.ego_actions, scene, PAPER)
        nonzero = torch.nonzero(raw[0, :, FEATURE_NAMES.index("phi_p")]).flatten().tolist()
        assert nonzero == expected_nonzero


def test_batched_equals_one_by_one():
    scene = lane_change_batch(n=3, k=6, seed=2)
    states = rollout(scene.ego_states[:, 0], scene.ego_actions)
    raw = compute_features(states, scene.ego_actions, scene, SMOOTH)
    assert raw.shape == (3, 6, 7) and raw.dtype == torch.float64
    for i in range(3):
        one = scene.select([i])
        torch.testing.assert_close(
            raw[i : i + 1], compute_features(states[i : i + 1], one.ego_actions, one, SMOOTH)
        )


def test_masked_neighbours_leave_finite_gradients():
    mask = torch.ones(2, 4, 7, dtype=torch.bool)
    mask[:, 0, 3:] = False
    mask[1] = False  # no neighbour at all
    scene = lane_change_batch(n=2, k=6, mask=mask)
    actions = scene.ego_actions.clone().requires_grad_(True)
    for config in (PAPER, SMOOTH):
        raw = compute_features(rollout(scene.ego_states[:, 0], actions), actions, scene, config)
        (grad,) = torch.autograd.grad(raw.sum(), actions)
        assert torch.isfinite(grad).all()
        assert (raw[1, :, [3, 4, 5, 6]] == 0).all()


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(form="exact"),
        dict(t_p=0.0),
        dict(t_f=-1.0),
        dict(speed_floor=0.0),
        dict(c_p=-1.0),
        dict(gate_width=0.0),
    ],
)
def test_bad_config_is_a_config_error(kwargs):
    with pytest.raises(ConfigError):
        FeatureConfig(**kwargs)


def test_config_round_trip_and_unknown_key():
    config = FeatureConfig(t_p=1.5, form="paper")
    assert build(FeatureConfig, json.loads(json.dumps(config.to_dict())), "features") == config
    with pytest.raises(ConfigError, match="features.t_q"):
        build(FeatureConfig, {"t_q": 1.0}, "features")


@pytest.mark.parametrize("names", [("phi_x",), ("phi_d", "phi_d"), ()])
def test_bad_feature_names(names):
    with pytest.raises(ConfigError):
        feature_indices(names)


def test_bad_lane_width_names_the_scenario():
    scene = lane_change_batch(n=3, k=4)
    scene.lane_width[1] = 0.0
    states = rollout(scene.ego_states[:, 0], scene.ego_actions)
    with pytest.raises(DataError, match="row 2.*lane_width"):
        compute_features(states, scene.ego_actions, scene, SMOOTH)


def test_normaliser_fit_apply_and_round_trip(caplog):
    gen = torch.Generator().manual_seed(0)
    raw = torch.randn(4, 5, 7, generator=gen, dtype=torch.float64)
    raw[..., 4] = -0.25  # e.g. no follower anywhere: constant
    with caplog.at_level(logging.WARNING, logger="unpred.reward.features"):
        norm = FeatureNormaliser.fit(raw)
    assert "phi_f" in caplog.text
    out = norm.apply(raw)
    torch.testing.assert_close(
        out.amin((0, 1))[[0, 1, 2, 3, 5, 6]], torch.zeros(6, dtype=torch.float64)
    )
    torch.testing.assert_close(
        out.amax((0, 1))[[0, 1, 2, 3, 5, 6]], torch.ones(6, dtype=torch.float64)
    )
    assert (out[..., 4] == 0).all() and norm.scale[4] == 1.0
    again = FeatureNormaliser.from_dict(json.loads(json.dumps(norm.to_dict())))
    torch.testing.assert_close(again.apply(raw), out, rtol=0, atol=0)


def test_normaliser_refuses_non_finite_features():
    raw = torch.zeros(2, 3, 7, dtype=torch.float64)
    raw[1, 2, 5] = float("inf")
    with pytest.raises(DataError, match="row 2.*phi_pz"):
        FeatureNormaliser.fit(raw)


def fitted_reward(features=FEATURE_NAMES, config=SMOOTH):
    scene = lane_change_batch(n=3, k=8, seed=4)
    states = rollout(scene.ego_states[:, 0], scene.ego_actions)
    norm = FeatureNormaliser.fit(compute_features(states, scene.ego_actions, scene, config))
    theta = torch.linspace(0.5, 2.0, len(features), dtype=torch.float64)
    return scene, norm, LinearReward(theta, tuple(features), config, norm)


def test_linear_reward_per_feature_total_and_round_trip():
    scene, norm, reward = fitted_reward(("phi_fz", "phi_d", "phi_p"))
    raw = compute_features(
        rollout(scene.ego_states[:, 0], scene.ego_actions), scene.ego_actions, scene, SMOOTH
    )
    expected = norm.apply(raw)[..., [6, 0, 3]].sum(1)
    per = reward.per_feature(scene.ego_actions, scene)
    torch.testing.assert_close(per, expected)
    torch.testing.assert_close(reward.total(scene.ego_actions, scene), expected @ reward.theta)
    again = LinearReward.from_dict(json.loads(json.dumps(reward.to_dict())))
    assert again.features == reward.features and again.config == reward.config
    torch.testing.assert_close(
        again.total(scene.ego_actions, scene), reward.total(scene.ego_actions, scene)
    )


def test_linear_reward_is_differentiable_for_the_planner():
    scene, _, reward = fitted_reward()
    actions = scene.ego_actions.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(reward.total(actions, scene).sum(), actions)
    assert grad.dtype == torch.float64 and torch.isfinite(grad).all() and grad.abs().sum() > 0


def test_linear_reward_theta_shape_must_match():
    _, norm, _ = fitted_reward()
    with pytest.raises(ConfigError, match="theta"):
        LinearReward(torch.ones(3, dtype=torch.float64), BASELINE_FEATURES, SMOOTH, norm)


def test_reward_and_feature_configs_compose():
    from hydra import compose, initialize_config_dir

    conf = Path(__file__).resolve().parents[1] / "conf"
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        cfg = compose(overrides=["+reward=paper", "+features=default"])
    assert tuple(cfg.reward.models.baseline.features) == BASELINE_FEATURES
    assert tuple(cfg.reward.models.unpredictability.features) == FEATURE_NAMES
    assert build(FeatureConfig, cfg.features, "features") == FeatureConfig()
