"""The well-specified known-answer check (unpred.experiments.well_specified): its demonstrations
are Laplace draws around the plans of a known reward, on the scenes' own neighbours."""

import pytest
import torch
from app_helpers import (
    assert_bad_input_names_the_key,
    assert_cfg_job_shows_every_key,
    assert_python_m_refuses_a_typo,
    run_in_process,
)
from hydra import compose, initialize_config_dir
from scenario_factory import lane_change_batch

from unpred.experiments.well_specified import (
    CONFIG_NAME,
    WellSpecifiedConfig,
    laplace_demonstrations,
    main,
    with_ego_actions,
)
from unpred.planning.planner import PlannerConfig, plan
from unpred.reward.dynamics import rollout
from unpred.reward.features import FEATURE_NAMES, FeatureConfig, FeatureNormaliser, compute_features
from unpred.reward.linear import LinearReward
from unpred.utils.cli import CONF_DIR

K = 12


def command(tmp_path, *overrides: str) -> int:
    """Exit status of ``python -m unpred.experiments.well_specified OVERRIDES``, run
    in-process (Hydra's own files in tmp_path)."""
    return run_in_process(main, tmp_path, *overrides)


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
    assert command(tmp_path, f"run_dir={tmp_path}", "z=observed", "c_p=3e5", "c_f=3e5") == 2
    assert "run_config.yaml" in capsys.readouterr().err


def test_bad_keys_and_values_are_bad_input_naming_the_key(tmp_path, capsys):
    run = f"run_dir={tmp_path}"
    assert_bad_input_names_the_key(
        command,
        tmp_path,
        capsys,
        (
            ((run, "c_q=3e5"), "'c_q'"),  # typo: fails at composition, before any stage runs
            ((run, "+eps_gap2=1"), "eps_gap2"),  # only c_p and c_f are offered
            ((run, "resamples=many"), "resamples=many"),
            ((run, "statistic=mode"), "'mode'"),
            ((run, "grad_tol=0"), "grad_tol"),
            ((run, "grad_test=loose"), "'loose'"),
            (("z=observed",), "run_dir"),  # left ???
        ),
    )


def test_the_command_shows_every_key_and_writes_hydra_files_into_the_run(tmp_path, capsys):
    assert_cfg_job_shows_every_key(command, tmp_path, capsys, WellSpecifiedConfig)
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(CONFIG_NAME, overrides=["run_dir=runs/a", "c_p=3e5"])
        assert cfg.c_p == 3e5 and cfg.c_f is None and cfg.theta_pz == 3.0
        cfg = compose(CONFIG_NAME, overrides=["run_dir=runs/a"], return_hydra_config=True)
    assert cfg.hydra.run.dir.startswith("runs/a/well_specified/")


@pytest.mark.slow
def test_python_m_exits_2_on_a_typo_naming_the_key(tmp_path):
    assert_python_m_refuses_a_typo(
        "unpred.experiments.well_specified",
        ["run_dir=a", "theta_zp=0"],
        tmp_path,
        "error: Could not override 'theta_zp': Key 'theta_zp' not in 'WellSpecifiedConfig'",
    )
