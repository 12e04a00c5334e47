"""The erratic / steady separation of z: AUC, ratio and overlap on known samples; the command."""

import numpy as np
import pytest
import torch
from app_helpers import assert_bad_input_names_the_key, assert_cfg_job_shows_every_key

from unpred.experiments import z_separation as app
from unpred.experiments.z_separation import ZSeparationConfig, separation, series_means
from unpred.utils.errors import ConfigError
from unpred.utils.hydra_app import run_app


def command(tmp_path, *overrides: str) -> int:
    return run_app(app.main, [*overrides, f"hydra.run.dir={tmp_path}/hydra"])


def test_separation_of_disjoint_identical_and_shifted_samples():
    rng = np.random.default_rng(0)
    steady = rng.uniform(0.0, 1.0, 500)
    disjoint = separation(steady + 2.0, steady)
    assert disjoint["auc"] == 1.0 and disjoint["overlap"] == 0.0
    same = separation(steady.copy(), steady)
    assert same["auc"] == pytest.approx(0.5) and same["overlap"] == pytest.approx(1.0)
    assert same["ratio"] == pytest.approx(1.0)
    # Uniform(0, 1) against Uniform(0.5, 1.5): AUC 7/8, overlap 1/2, ratio 2.
    shifted = separation(rng.uniform(0.5, 1.5, 20000), rng.uniform(0.0, 1.0, 20000), bins=20)
    assert shifted["auc"] == pytest.approx(0.875, abs=0.01)
    assert shifted["overlap"] == pytest.approx(0.5, abs=0.03)
    assert shifted["ratio"] == pytest.approx(2.0, rel=0.02)
    with pytest.raises(ConfigError, match="erratic and steady"):
        separation(np.array([]), steady)


def test_series_means_average_the_present_steps_of_present_series():
    z = torch.tensor([[[1.0, 3.0, 9.0], [0.0, 0.0, 0.0]]], dtype=torch.float64)
    mask = torch.tensor([[[True, True, False], [False, False, False]]])
    means, rows = series_means(z, mask)
    assert rows.tolist() == [0] and means.tolist() == [2.0]


def test_the_command_shows_every_key_and_refuses_bad_input(tmp_path, capsys):
    assert_cfg_job_shows_every_key(command, tmp_path, capsys, ZSeparationConfig)
    assert_bad_input_names_the_key(
        command,
        tmp_path,
        capsys,
        (
            ((f"run_dir={tmp_path}", "windows=[sideways]"), "sideways"),
            ((f"run_dir={tmp_path}",), "run_config.yaml"),
            (("split=test",), "run_dir"),
        ),
    )
