"""Every config group composes, resolves and instantiates (lightning-hydra-template style)."""

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import OmegaConf, open_dict

from unpred.irl import IRLConfig
from unpred.pipeline.models import model_specs
from unpred.planning.planner import PlannerConfig
from unpred.reward.features import FeatureConfig
from unpred.utils.cli import CONF_DIR

GROUPS = {
    name: sorted(p.stem for p in (Path(CONF_DIR) / name).glob("[!_]*.yaml"))
    for name in (
        "data",
        "trainer",
        "features",
        "reward",
        "irl",
        "planner",
        "preprocess",
        "predictor",
        "experiment",
    )
}


def composed(config_name: str, overrides: list[str]):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name, overrides=overrides, return_hydra_config=True)
        HydraConfig().set_config(cfg)
        # The job's own config, as the task function sees it (Hydra strips its node too).
        with open_dict(cfg):
            del cfg["hydra"]
        resolved = OmegaConf.to_container(cfg, resolve=True)
    return cfg, resolved


def test_every_group_has_options():
    assert GROUPS["data"] == ["highd", "ngsim_i80", "ngsim_us101", "synthetic"]
    assert all(GROUPS[g] for g in GROUPS), GROUPS


@pytest.mark.parametrize("data", GROUPS["data"])
def test_train_config_composes_for_every_dataset(data, tmp_path):
    cfg, resolved = composed("train", [f"data={data}", f"data.root={tmp_path}"])
    assert resolved["data"]["reader"] in ("ngsim", "highd")
    assert HydraConfig.get().run.dir == f"outputs/{resolved['data']['name']}/default"
    assert isinstance(instantiate(cfg.features), FeatureConfig)
    assert isinstance(instantiate(cfg.irl), IRLConfig)
    assert isinstance(instantiate(cfg.planner), PlannerConfig)
    specs = model_specs(resolved)
    assert list(specs)[:2] == ["baseline", "unpredictability"]
    assert {s.z for s in specs.values()} == {"observed", "shuffled", "noise", "sigma"}


@pytest.mark.parametrize("trainer", GROUPS["trainer"])
def test_trainer_options_compose(trainer):
    _, resolved = composed("train", [f"trainer={trainer}"])
    assert resolved["trainer"]["_target_"] == "lightning.pytorch.Trainer"
    assert {"accelerator", "devices", "strategy"} <= set(resolved["trainer"])


@pytest.mark.parametrize("experiment", GROUPS["experiment"])
def test_experiments_compose(experiment):
    _, resolved = composed("train", [f"experiment={experiment}"])
    assert resolved["run_name"]


def test_default_cpu_trainer_instantiates():
    cfg, _ = composed("train", [])
    trainer = instantiate(cfg.trainer, logger=False, enable_checkpointing=False)
    assert trainer.accelerator.__class__.__name__ == "CPUAccelerator"


def test_multirun_folders_and_evaluate_and_prepare_compose(tmp_path):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("train", overrides=["features.t_p=2.0"], return_hydra_config=True)
    assert OmegaConf.to_container(cfg.hydra.sweep)["subdir"] == "${hydra.job.num}"
    composed("evaluate", [f"run_dir={tmp_path}"])
    assert HydraConfig.get().run.dir == f"{tmp_path}/evaluation"
    _, prepare = composed("prepare", [])
    assert prepare["cache_dir"].endswith("prepared/synthetic")
