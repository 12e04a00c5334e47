"""The config tree against its schema (unpred.schema): every group composes, a typo or a wrong
type fails at composition naming the key, and every key of every dataclass is in the config."""

import dataclasses
from pathlib import Path

import pytest
from app_helpers import SWEPT, run_python
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import ConfigCompositionException
from hydra.utils import instantiate
from hydra_plugins.hydra_optuna_sweeper.optuna_sweeper import OptunaSweeper
from omegaconf import OmegaConf, open_dict

from unpred.data.synthetic import SyntheticConfig
from unpred.irl.estimator import EstimatorConfig
from unpred.pipeline.models import model_specs
from unpred.planning.planner import PlannerConfig
from unpred.reward.features import FeatureConfig
from unpred.schema import EvaluateConfig, PrepareConfig, TrainConfig, check
from unpred.utils.cli import CONF_DIR
from unpred.utils.errors import ConfigError
from unpred.utils.options import build

GROUPS = {
    name: sorted(p.stem for p in (Path(CONF_DIR) / name).glob("[!_]*.yaml"))
    for name in (
        "data",
        "trainer",
        "callbacks",
        "logger",
        "features",
        "reward",
        "irl",
        "planner",
        "preprocess",
        "predictor",
        "experiment",
        "evaluation",
        "hparams_search",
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


def composition_error(config_name: str, overrides: list[str]) -> str:
    with pytest.raises(ConfigCompositionException) as info:
        composed(config_name, overrides)
    return f"{info.value} {info.value.__cause__}"


def test_every_group_has_options():
    assert GROUPS["data"] == [
        "highd",
        "ngsim_i80",
        "ngsim_i80_datagov",
        "ngsim_us101",
        "ngsim_us101_datagov",
        "synthetic",
    ]
    assert GROUPS["hparams_search"] == ["optuna", "paper_grid"]
    assert all(GROUPS[g] for g in GROUPS), GROUPS


@pytest.mark.parametrize(
    ("datagov", "original"),
    [("ngsim_us101_datagov", "ngsim_us101"), ("ngsim_i80_datagov", "ngsim_i80")],
)
def test_the_datagov_csv_is_one_choice_whose_periods_keep_their_windows(
    datagov, original, tmp_path
):
    """Each period reads the one combined CSV, with the location and time window of the
    original file's period, so no period override is typed by hand."""
    _, combined = composed("train", [f"data={datagov}", f"data.root={tmp_path}"])
    _, separate = composed("train", [f"data={original}", f"data.root={tmp_path}"])
    files = {period["file"] for period in combined["data"]["periods"].values()}
    assert len(files) == 1 and next(iter(files)).endswith(".csv")
    for name, period in separate["data"]["periods"].items():
        assert {**period, "file": None} == {**combined["data"]["periods"][name], "file": None}
    assert combined["data"]["name"] == separate["data"]["name"]


@pytest.mark.parametrize("data", GROUPS["data"])
def test_train_config_composes_for_every_dataset(data, tmp_path):
    cfg, resolved = composed("train", [f"data={data}", f"data.root={tmp_path}"])
    assert resolved["data"]["reader"] in ("ngsim", "highd")
    assert HydraConfig.get().run.dir == f"outputs/{resolved['data']['name']}/default"
    assert build(FeatureConfig, resolved["features"], "features") == FeatureConfig()
    assert build(EstimatorConfig, resolved["irl"], "irl") == EstimatorConfig()
    assert build(PlannerConfig, resolved["planner"], "planner") == PlannerConfig()
    assert isinstance(check(cfg), TrainConfig)
    specs = model_specs(resolved)
    assert list(specs)[:2] == ["baseline", "unpredictability"]
    sources = {"observed", "before_start", "shuffled", "stratified", "noise", "sigma"}
    assert {s.z for s in specs.values()} == sources


def test_target_only_where_instantiate_builds_the_object():
    _, resolved = composed("train", [])
    for group in ("features", "irl", "planner", "preprocess", "predictor", "reward"):
        assert "_target_" not in OmegaConf.to_yaml(resolved[group]), group
    assert resolved["trainer"]["_target_"] == "lightning.pytorch.Trainer"
    assert resolved["callbacks"]["model_checkpoint"]["_target_"].endswith("ModelCheckpoint")
    assert resolved["logger"]["tensorboard"]["_target_"].endswith("TensorBoardLogger")


@pytest.mark.parametrize("trainer", GROUPS["trainer"])
def test_trainer_options_compose(trainer):
    _, resolved = composed("train", [f"trainer={trainer}"])
    assert resolved["trainer"]["_target_"] == "lightning.pytorch.Trainer"
    assert {"accelerator", "devices", "strategy"} <= set(resolved["trainer"])


@pytest.mark.parametrize("experiment", GROUPS["experiment"])
def test_experiments_compose(experiment):
    cfg, resolved = composed("train", [f"experiment={experiment}"])
    assert resolved["run_name"] and isinstance(check(cfg), TrainConfig)


def test_the_known_answer_evaluation_is_one_setting(tmp_path):
    cfg, resolved = composed("evaluate", [f"run_dir={tmp_path}", "evaluation=known_answer"])
    assert resolved["two_stage"]["comparisons"] == [
        ["baseline", "unpredictability"],
        ["baseline", "labels"],
        ["placebo_shuffled", "unpredictability"],
        ["placebo_stratified", "unpredictability"],
        ["baseline", "unpredictability_before_start"],
        ["placebo_shuffled", "unpredictability_before_start"],
    ]
    assert isinstance(check(cfg), EvaluateConfig)


def test_default_cpu_trainer_and_callbacks_instantiate(tmp_path):
    cfg, _ = composed("train", [])
    trainer = instantiate(cfg.trainer, logger=False, enable_checkpointing=False)
    assert trainer.accelerator.__class__.__name__ == "CPUAccelerator"
    checkpoint = instantiate(cfg.callbacks.model_checkpoint, dirpath=str(tmp_path))
    assert checkpoint.filename == "best" and checkpoint.save_last
    assert checkpoint.monitor == "val/nll"
    logger = instantiate(cfg.logger.tensorboard, save_dir=str(tmp_path))
    assert Path(logger.log_dir) == tmp_path / "tensorboard"


def test_multirun_folders_and_evaluate_and_prepare_compose(tmp_path):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("train", overrides=["features.t_p=2.0"], return_hydra_config=True)
    assert OmegaConf.to_container(cfg.hydra.sweep)["subdir"] == "${hydra.job.num}"
    composed("evaluate", [f"run_dir={tmp_path}"])
    assert HydraConfig.get().run.dir == f"{tmp_path}/evaluation"
    cfg, prepare = composed("prepare", [])
    assert prepare["cache_dir"].endswith("prepared/synthetic")
    assert isinstance(check(cfg), PrepareConfig)


# --- the schema catches what a hand parser missed ------------------------------------------

TYPOS = {
    "paths": "paths.data_dri=x",
    "data": "data.generator.erratic_fracton=0.3",
    "preprocess": "preprocess.smoothing=0.5",
    "predictor": "predictor.data.batchsize=64",
    "trainer": "trainer.acelerator=gpu",
    "callbacks": "callbacks.model_checkpoint.monitr=val/loss",
    "logger": "logger.tensorboard.nam=tb",
    "features": "features.t_q=1.0",
    "reward": "reward.label_z=0.1",
    "irl": "irl.regularization=fixed",
    "irl_bootstrap": "irl_bootstrap.resample=10",
    "planner": "planner.max_itr=10",
}


@pytest.mark.parametrize("group", sorted(TYPOS))
def test_a_typo_in_any_group_fails_at_composition_naming_the_key(group):
    override = TYPOS[group]
    key = override.split("=")[0]
    message = composition_error("train", [override])
    assert key in message and key.rsplit(".", 1)[1] in message
    # Hydra's + adds the key, which the schema has no field for: refused before any stage.
    cfg, _ = composed("train", [f"+{override}"])
    with pytest.raises(ConfigError, match=key.rsplit(".", 1)[1]):
        check(cfg)


@pytest.mark.parametrize(
    "override",
    [
        "planner.max_iter=many",
        "features.c_p=large",
        "predictor.training.train_epochs=1.5",
        "data.generator.planted_effect=sometimes",
        "preprocess.split.train=most",
        "trainer.log_every_n_steps=often",
    ],
)
def test_a_wrong_type_fails_at_composition_naming_the_key(override):
    assert override.split("=")[0] in composition_error("train", [override])


@pytest.mark.parametrize(
    ("config_name", "override"),
    [
        ("evaluate", "two_stage.resample=10"),
        ("evaluate", "statistics.confidense=0.9"),
        ("evaluate", "figures.scenario=2"),
        ("evaluate", "zigzag.amplitude=2"),
        ("evaluate", "transfer.dat=highd"),
        ("evaluate", "two_stage.batch_scenarios=lots"),
        ("prepare", "preprocess.debounce=1"),
    ],
)
def test_evaluate_and_prepare_keys_are_checked_too(config_name, override, tmp_path):
    run_dir = [f"run_dir={tmp_path}"] if config_name == "evaluate" else []
    message = composition_error(config_name, [*run_dir, override])
    assert override.split("=")[0] in message


def test_a_value_that_cannot_work_fails_before_any_stage():
    cfg, _ = composed("train", ["features.t_p=-1"])
    with pytest.raises(ConfigError, match="features.t_p must be > 0"):
        check(cfg)
    cfg, _ = composed("train", ["planner.starts=[initial_speed,sideways]"])
    with pytest.raises(ConfigError, match="planner.starts"):
        check(cfg)


def test_documented_keys_need_no_plus():
    _, resolved = composed(
        "train", ["data.generator.erratic_gap_shrink_m2=800", "reward.label_z_m=0.05"]
    )
    assert resolved["data"]["generator"]["erratic_gap_shrink_m2"] == 800.0
    assert resolved["reward"]["label_z_m"] == 0.05


def _field_paths(cls: type, prefix: str) -> set[str]:
    paths = set()
    for item in dataclasses.fields(cls):
        default = (
            item.default_factory() if item.default_factory is not dataclasses.MISSING else None
        )
        if dataclasses.is_dataclass(default):
            paths |= _field_paths(type(default), f"{prefix}{item.name}.")
        else:
            paths.add(f"{prefix}{item.name}")
    return paths


def _config_paths(node, prefix: str = "") -> set[str]:
    if not isinstance(node, dict):
        return {prefix.rstrip(".")}
    paths = {prefix.rstrip(".")} if prefix else set()
    for key, value in node.items():
        paths |= _config_paths(value, f"{prefix}{key}.")
    return paths


def test_the_composed_config_holds_every_field_with_its_default():
    _, resolved = composed("train", [])
    shown = _config_paths(resolved)
    wanted = _field_paths(TrainConfig, "") | _field_paths(SyntheticConfig, "data.generator.")
    assert not wanted - shown, sorted(wanted - shown)
    assert resolved["predictor"]["data"]["max_train_samples"] == 20000
    assert resolved["preprocess"]["split"] == {"train": 0.7, "val": 0.8}
    assert resolved["irl_bootstrap"]["confidence"] == 0.95


@pytest.mark.slow
def test_cfg_job_prints_every_key(tmp_path):
    out = run_python("train.py", "--cfg", "job", timeout=120)
    assert out.returncode == 0, out.stderr
    printed = OmegaConf.to_container(OmegaConf.create(out.stdout))
    assert not _field_paths(TrainConfig, "") - _config_paths(printed)
    assert "erratic_gap_shrink_m2" in out.stdout and "label_z_m" in out.stdout
    typo = run_python("train.py", "planner.max_itr=10", "--cfg", "job", timeout=120)
    assert typo.returncode == 2 and "planner.max_itr" in typo.stderr
    assert "Traceback" not in typo.stderr


# --- sweeps as configs ---------------------------------------------------------------------


def sweep_params(name: str):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("train", overrides=[f"hparams_search={name}"], return_hydra_config=True)
    params = OmegaConf.to_container(cfg.hydra.sweeper.params)
    parser = OverridesParser.create()
    return cfg, {key: parser.parse_override(f"{key}={value}") for key, value in params.items()}


def test_the_paper_grid_is_a_basic_sweeper_config():
    cfg, params = sweep_params("paper_grid")
    assert cfg.hydra.mode.name == "MULTIRUN" and set(params) == SWEPT
    assert cfg.hydra.sweeper._target_ == "hydra._internal.core_plugins.basic_sweeper.BasicSweeper"
    values = {key: list(override.sweep_iterator()) for key, override in params.items()}
    assert values["features.c_p"] == [5000.0, 20000.0, 50000.0]
    assert values["features.t_p"] == [0.5, 1.0, 2.0]
    assert all(len(v) == 3 for v in values.values())


def test_the_optuna_search_loads_and_its_space_parses():
    cfg, params = sweep_params("optuna")
    assert set(params) == SWEPT and cfg.hydra.sweeper.direction == "minimize"
    assert all(override.is_sweep_override() for override in params.values())
    assert params["features.c_p"].value().tags == {"log"}
    sweeper = instantiate(cfg.hydra.sweeper)
    # Hydra's plugin scan imports the sweeper module anew: compare by name, not identity.
    assert type(sweeper).__qualname__ == OptunaSweeper.__qualname__


def test_method_paper_restores_every_paper_value_and_a_c_its_gap_tolerates():
    from unpred.pipeline.provenance import PAPER_VALUES, configuration, options_note

    _, resolved = composed("train", ["method=paper"])
    options = configuration(resolved, model_specs(resolved))["options"]
    assert {key: options[key] for key in PAPER_VALUES} == PAPER_VALUES
    # The subtracted gap |p - p_i|^2 - c z^2 overflows at the default 3e5 (docs/method/features.md).
    assert resolved["features"]["c_p"] == resolved["features"]["c_f"] == 2.0e4
    assert "All as the paper's" in options_note(resolved, model_specs(resolved))
    _, default = composed("train", [])
    assert default["features"]["c_p"] == default["features"]["c_f"] == 3.0e5
    # The labels control keeps its c_p z^2 = 800 m^2 with either c_p.
    for cfg in (resolved, default):
        assert cfg["features"]["c_p"] * cfg["reward"]["label_z_m"] ** 2 == pytest.approx(
            800, rel=2e-3
        )


def test_the_main_jobs_default_options_are_a_calibrated_configuration():
    """The tables of `make run` state measured error rates, not "not calibrated"."""
    from unpred.pipeline.calibrated import calibration_note

    _, train = composed("train", [])
    _, evaluate = composed("evaluate", ["run_dir=unused"])
    note = calibration_note(train, evaluate)
    assert note.startswith("Effect test calibrated with these options"), note
    _, paper = composed("train", ["method=paper"])
    assert calibration_note(paper, evaluate).startswith("Effect test: not calibrated"), note
