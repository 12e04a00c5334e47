"""The well-specified known-answer check (unpred.experiments.well_specified): its demonstrations
are Laplace draws around the plans of a known reward, on the scenes' own neighbours."""

import os
import subprocess
import sys
from pathlib import Path

import torch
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
from unpred.utils.hydra_app import run_app

K = 12
REPO = Path(__file__).resolve().parent.parent
QUIET = ("hydra/job_logging=none", "hydra/hydra_logging=none")
"""Hydra leaves the test process's logging alone."""


def command(tmp_path, *overrides: str) -> int:
    """Exit status of ``python -m unpred.experiments.well_specified OVERRIDES``, run
    in-process (Hydra's own files in tmp_path)."""
    return run_app(main, [*overrides, f"hydra.run.dir={tmp_path / 'hydra'}", *QUIET])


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
    for overrides, named in (
        ((run, "c_q=3e5"), "'c_q'"),  # typo: fails at composition, before any stage runs
        ((run, "+eps_gap2=1"), "eps_gap2"),  # only c_p and c_f are offered
        ((run, "resamples=many"), "resamples=many"),
        ((run, "statistic=mode"), "'mode'"),
        (("z=observed",), "run_dir"),  # left ???
    ):
        assert command(tmp_path, *overrides) == 2, overrides
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and named in err[0], (overrides, err)


def test_the_command_shows_every_key_and_writes_hydra_files_into_the_run(tmp_path, capsys):
    assert command(tmp_path, "--cfg", "job") == 0
    shown = capsys.readouterr().out
    assert all(f"{key}:" in shown for key in WellSpecifiedConfig.__dataclass_fields__)
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(CONFIG_NAME, overrides=["run_dir=runs/a", "c_p=3e5"])
        assert cfg.c_p == 3e5 and cfg.c_f is None and cfg.theta_pz == 3.0
        cfg = compose(CONFIG_NAME, overrides=["run_dir=runs/a"], return_hydra_config=True)
    assert cfg.hydra.run.dir.startswith("runs/a/well_specified/")


def test_python_m_exits_2_on_a_typo_naming_the_key(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "unpred.experiments.well_specified", "run_dir=a", "theta_zp=0"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        env={
            **os.environ,
            "OMP_NUM_THREADS": "1",
            "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
        },
    )
    assert result.returncode == 2, result.stderr
    assert result.stderr.strip().splitlines() == [
        "error: Could not override 'theta_zp': Key 'theta_zp' not in 'WellSpecifiedConfig'"
    ]
    assert not any(tmp_path.iterdir()), "nothing written into the current folder"
