"""The well-specified known-answer check (unpred.experiments.well_specified): its demonstrations
are Laplace draws around the plans of a known reward, on the scenes' own neighbours."""

import torch
from scenario_factory import lane_change_batch

from unpred.experiments.well_specified import laplace_demonstrations, main, with_ego_actions
from unpred.planning.planner import PlannerConfig, plan
from unpred.reward.dynamics import rollout
from unpred.reward.features import FEATURE_NAMES, FeatureConfig, FeatureNormaliser, compute_features
from unpred.reward.linear import LinearReward

K = 12


def scene_and_reward():
    scene = lane_change_batch(n=3, k=K, seed=5)
    config = FeatureConfig()
    states = rollout(scene.ego_states[:, 0], scene.ego_actions)
    normaliser = FeatureNormaliser.fit(compute_features(states, scene.ego_actions, scene, config))
    theta = torch.tensor((1.0, 2.0, 5.0, 1.5, 1.0, 3.0, 0.5), dtype=torch.float64)
    return scene, LinearReward(theta, FEATURE_NAMES, config, normaliser)


def test_the_ego_drives_the_new_actions_from_its_start():
    scene, _ = scene_and_reward()
    actions = scene.ego_actions + 0.3
    moved = with_ego_actions(scene, actions)
    assert torch.equal(moved.ego_states[:, 0], scene.ego_states[:, 0])
    assert torch.allclose(moved.ego_states[:, 1:], rollout(scene.ego_states[:, 0], actions))
    assert torch.equal(moved.neighbour_pos, scene.neighbour_pos)


def test_demonstrations_are_seeded_draws_around_the_plans():
    scene, reward = scene_and_reward()
    optimum = plan(scene, reward, PlannerConfig())
    draws = [
        laplace_demonstrations(scene, reward, PlannerConfig(), torch.Generator().manual_seed(seed))
        for seed in (0, 0, 1)
    ]
    (a, counts), (b, _), (c, _) = draws
    assert counts["kept"] == len(a) == 3 and counts["scenarios"] == 3
    assert torch.equal(a.ego_actions, b.ego_actions)
    assert not torch.allclose(a.ego_actions, c.ego_actions)
    step = (a.ego_actions - optimum.actions).abs()
    assert 0 < step.max() < 5.0  # a draw near the optimum, not the optimum itself
    assert torch.allclose(a.ego_states[:, 1:], rollout(a.ego_states[:, 0], a.ego_actions))


def test_a_folder_that_is_not_a_run_is_bad_input(tmp_path, capsys):
    assert main([str(tmp_path)]) == 2
    assert "run_config.yaml" in capsys.readouterr().err
