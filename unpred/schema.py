"""The config schema of the commands: every key they take, its type and its default.

Each config group's schema is the option dataclass of the module that reads it (``features``:
:class:`~unpred.reward.features.FeatureConfig`, ``planner``:
:class:`~unpred.planning.planner.PlannerConfig`, ...); this module adds the few that belong to
no single module (paths, the data sources, preprocessing, the predictor group as a whole) and
the root of each command, and registers them with Hydra's ConfigStore:

- ``train_schema`` (:class:`TrainConfig`), ``evaluate_schema`` (:class:`EvaluateConfig`) and
  ``prepare_schema`` (:class:`PrepareConfig`): the first entry of the defaults list of
  conf/train.yaml, conf/evaluate.yaml and conf/prepare.yaml;
- ``data/ngsim_schema``, ``data/highd_schema``, ``data/synthetic_schema``: the first entry of
  the defaults list of each conf/data/ file, whose keys differ by reader.

The dataclass holds every default; a YAML file only selects a group option or changes a
value. Hydra merges every file and command-line override onto the schema, so an unknown key
or a value of the wrong type fails at composition, naming the key, before any stage runs; and
``python train.py --cfg job`` prints every key with its default. Value checks (a negative
time, an unknown method) are in the dataclasses' ``__post_init__``: :func:`check` builds the
whole tree once at the start of a command so that they too fail before any work.

A new command builds its schema on these: a dataclass whose fields are the groups it shares
(``paths: PathsConfig``, ``data: Any``, ...) and its own options, stored with
``ConfigStore.instance().store(name="<command>_schema", node=...)`` beside these and named first
in its YAML's defaults list.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, ListConfig, OmegaConf
from omegaconf.errors import MissingMandatoryValue, OmegaConfBaseException

from unpred.data.synthetic import SyntheticConfig
from unpred.experiments.transfer import TransferConfig
from unpred.experiments.two_stage import TwoStageConfig
from unpred.experiments.zigzag import ZigzagConfig
from unpred.irl.estimator import EstimatorConfig
from unpred.pipeline.figures import FiguresConfig
from unpred.pipeline.models import RewardConfig
from unpred.pipeline.reports import StatisticsConfig
from unpred.pipeline.stages import IRLBootstrapConfig
from unpred.planning.planner import PlannerConfig
from unpred.predictor.cslstm import CSLSTMArchitecture
from unpred.predictor.datamodule import DataConfig, VehicleSplit
from unpred.predictor.lit import TrainingConfig
from unpred.predictor.samples import SamplingConfig
from unpred.predictor.training import CallbacksConfig, LoggerConfig, TrainerConfig
from unpred.reward.features import FeatureConfig
from unpred.unpredictability.measure import ZConfig
from unpred.utils.cli import CONF_DIR
from unpred.utils.errors import ConfigError

# --- shared groups -------------------------------------------------------------------------


@dataclass
class PathsConfig:
    """Where inputs are found (``paths``); relative paths are relative to the launch folder."""

    data_dir: str = "data"  # generated synthetic worlds and prepared scenario caches


@dataclass
class NgsimPeriod:
    """One period of an NGSIM dataset: the rows of ``file`` (in ``data.root``) at ``location``
    (where the file has a Location column) between ``start`` and ``end``, local times (where
    it has Global_Time). ``file`` may be a download as it is: ``.zip`` (``member`` names the
    trajectory file inside when there are several), ``.gz`` or plain text/CSV."""

    file: str = MISSING
    location: str | None = None
    start: str | None = None  # "HH:MM"
    end: str | None = None
    member: str | None = None  # the file inside a .zip holding several


@dataclass
class NgsimSource:
    """A dataset in NGSIM's trajectory format (``data`` with ``reader: ngsim``)."""

    name: str = MISSING  # the dataset's name in tables and folders
    reader: str = "ngsim"
    root: str = MISSING  # the folder holding the period files
    periods: dict[str, NgsimPeriod] = field(default_factory=dict)
    timezone: str = "America/Los_Angeles"  # of the Global_Time stamps
    excluded_lanes: list[int] = field(default_factory=list)  # ramps: merges are not lane changes
    lane_boundaries_ft: list[float] | None = None  # Local_X edges of the lanes, without Lane_ID
    default_length_m: float = 4.5  # vehicle length where the file has none


@dataclass
class SyntheticSource(NgsimSource):
    """The embedded synthetic world (docs/method/synthetic_world.md): generated into ``root``
    on first use in the NGSIM format and read back like real data."""

    name: str = "synthetic"
    timezone: str = "UTC"
    generate: bool = True  # write the world into root if it is not there yet
    generator: SyntheticConfig = field(default_factory=SyntheticConfig)


@dataclass
class HighdSource:
    """The highD dataset (``data`` with ``reader: highd``): each recording and driving
    direction is one period; the results tables pool them into one highD row."""

    name: str = "highd"
    reader: str = "highd"
    root: str = MISSING  # the folder holding XX_tracks.csv, XX_tracksMeta.csv, XX_recordingMeta.csv
    recordings: list[str] = field(default_factory=list)  # "01", "02", ...
    excluded_lanes: list[int] = field(default_factory=list)
    default_length_m: float = 4.5


DATA_SOURCES: dict[str, type] = {
    "ngsim_schema": NgsimSource,
    "highd_schema": HighdSource,
    "synthetic_schema": SyntheticSource,
}
"""The schema of each kind of data config, by its name in conf/data/ defaults lists."""


@dataclass
class PreprocessConfig:
    """Smoothing, lane-change extraction and splits (``preprocess``; docs/method/data.md)."""

    smoothing_s: float = 0.5  # symmetric EMA width T on positions
    max_gap_s: float = 1.0  # longer holes in a track are an input error; shorter are interpolated
    debounce_s: float = 1.0  # old lane held this long before the change, new lane this long after
    before_s: float = 2.0  # window start before the lane-label change
    after_s: float = 5.0  # window end after it (K = (before_s + after_s) / dt = 70)
    centreline_band_m: float = 100.0  # longitudinal band around the manoeuvre for the lane fits
    split: VehicleSplit = field(default_factory=VehicleSplit)


@dataclass
class PredictorConfig:
    """The CS-LSTM predictor and the unpredictability measure z (``predictor``;
    docs/method/predictor.md, unpredictability.md)."""

    checkpoint: str | None = None  # a trained .ckpt: skip training (grid and sampling must match)
    resume: str | None = None  # "last" or a path: continue an interrupted training run
    num_threads: int = 1  # torch threads of the training; 2 collapse when a core is shared
    model: CSLSTMArchitecture = field(default_factory=CSLSTMArchitecture)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    data: DataConfig = field(default_factory=DataConfig)
    training: TrainingConfig = field(default_factory=TrainingConfig)
    z: ZConfig = field(default_factory=ZConfig)


# --- the commands --------------------------------------------------------------------------


@dataclass
class TrainConfig:
    """python train.py: data -> predictor -> z -> IRL of every reward -> training MEE."""

    task_name: str = "train"
    run_name: str = "default"  # outputs/<dataset>/<run_name>: a rerun reuses its stages
    seed: int = 0  # the one seed: synthetic world, predictor sampling and training
    device: str = "cpu"  # cpu | cuda | auto: IRL derivatives and the planner
    num_threads: int = 1  # torch threads of the numerical core
    run_dir: str | None = MISSING  # Hydra's output folder (None when composed outside an app)
    objective: str = "train/mee_wplus"  # the metric train.py returns to a sweeper (lower: better)
    paths: PathsConfig = field(default_factory=PathsConfig)
    data: Any = MISSING  # one of DATA_SOURCES, chosen by the conf/data/ file
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    predictor: PredictorConfig = field(default_factory=PredictorConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    callbacks: CallbacksConfig = field(default_factory=CallbacksConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    features: FeatureConfig = field(default_factory=FeatureConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    irl: EstimatorConfig = field(default_factory=EstimatorConfig)
    irl_bootstrap: IRLBootstrapConfig = field(default_factory=IRLBootstrapConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)


@dataclass(frozen=True)
class ZigzagOptions(ZigzagConfig):
    """The zig-zag experiment of evaluate.py (``zigzag``): the weave of
    :class:`~unpred.experiments.zigzag.ZigzagConfig`, whether it runs and on which split."""

    enabled: bool = True
    split: str = "test"


@dataclass
class EvaluateConfig:
    """python evaluate.py run_dir=...: plan a training run's splits under every reward."""

    task_name: str = "evaluate"
    run_dir: str = MISSING  # a folder written by train.py
    splits: list[str] = field(default_factory=lambda: ["train", "test"])  # Tables I and II
    statistics: StatisticsConfig = field(default_factory=StatisticsConfig)
    two_stage: TwoStageConfig = field(default_factory=TwoStageConfig)
    figures: FiguresConfig = field(default_factory=FiguresConfig)
    zigzag: ZigzagOptions = field(default_factory=ZigzagOptions)
    transfer: TransferConfig = field(default_factory=TransferConfig)


@dataclass
class PrepareConfig:
    """python prepare.py: turn a dataset into lane-change scenarios per split."""

    task_name: str = "prepare"
    run_name: str = "prepare"  # Hydra's logs go to outputs/<dataset>/prepare
    seed: int = 0  # fixes the synthetic world
    cache_dir: str = MISSING  # outputs go to <cache_dir>/<fingerprint>/
    force: bool = False  # recompute even when the prepared files are up to date
    paths: PathsConfig = field(default_factory=PathsConfig)
    data: Any = MISSING
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)


COMMANDS: dict[str, type] = {
    "train_schema": TrainConfig,
    "evaluate_schema": EvaluateConfig,
    "prepare_schema": PrepareConfig,
}


def writable(schema: type) -> DictConfig:
    """The structured config of dataclass ``schema``, open to merges.

    OmegaConf marks the node of a frozen dataclass read-only, and Hydra composes by merging
    into the schema's nodes; the option dataclasses stay frozen once built.
    """
    node = OmegaConf.structured(schema)
    _clear_readonly(node)
    return node


def _clear_readonly(node: DictConfig | ListConfig) -> None:
    OmegaConf.set_readonly(node, None)
    keys = node.keys() if isinstance(node, DictConfig) else range(len(node))
    for key in keys:
        child = node._get_node(key)
        if isinstance(child, DictConfig | ListConfig) and not OmegaConf.is_missing(node, key):
            _clear_readonly(child)


def store_schemas() -> None:
    """Register the schemas with Hydra's ConfigStore (done on import of this module)."""
    store = ConfigStore.instance()
    for name, schema in COMMANDS.items():
        store.store(name=name, node=writable(schema))
    for name, schema in DATA_SOURCES.items():
        store.store(group="data", name=name, node=writable(schema))


store_schemas()


def check(cfg: DictConfig) -> Any:
    """The composed config as its dataclasses, which runs every ``__post_init__`` check.

    Composition already refused unknown keys and wrong types, except a key added with Hydra's
    ``+`` (``+planner.max_itr=10``), refused here; and the ``__post_init__`` checks catch the
    values that cannot work (``features.t_p=-1``) before a command does any work.
    """
    _refuse_added_keys(cfg, "")
    try:
        return OmegaConf.to_object(cfg)
    except OmegaConfBaseException as err:
        key = getattr(err, "full_key", None)
        raise ConfigError(f"{key}: {str(err).splitlines()[0]}" if key else str(err)) from None


def _refuse_added_keys(node: DictConfig, prefix: str) -> None:
    schema = OmegaConf.get_type(node)
    known = {f.name for f in fields(schema)} if is_dataclass(schema) else None
    for key in node.keys():
        if known is not None and key not in known:
            raise ConfigError(f"{prefix}{key}: not a key of {schema.__name__}")
        if OmegaConf.is_missing(node, key):
            continue
        child = node._get_node(key)
        if isinstance(child, DictConfig):
            _refuse_added_keys(child, f"{prefix}{key}.")


def transfer_data_config(
    name: str, overrides: dict[str, Any] | None, run_cfg: dict[str, Any]
) -> dict[str, Any]:
    """conf/data/<name>.yaml on its schema, ``overrides`` merged in, resolved against the run.

    Interpolations such as ``${paths.data_dir}`` and ``${seed}`` take the training run's
    values; ``${data.*}`` refers to the new data config itself. An override that is not a key
    of that data config's schema, or of the wrong type, raises :class:`ConfigError` naming
    ``transfer.overrides.<key>``.
    """
    path = Path(CONF_DIR) / "data" / f"{name}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in path.parent.glob("*.yaml"))
        raise ConfigError(f"transfer.data={name!r}: no such data config (have {known})")
    values = OmegaConf.load(path)
    schemas = [DATA_SOURCES[d] for d in values.pop("defaults", []) if d in DATA_SOURCES]
    if len(schemas) != 1:
        raise ConfigError(f"{path}: its defaults list names none of {sorted(DATA_SOURCES)}")
    try:
        data = OmegaConf.merge(writable(schemas[0]), values)
        data = OmegaConf.merge(data, overrides or {})
    except OmegaConfBaseException as err:
        key = getattr(err, "full_key", None) or "?"
        raise ConfigError(f"transfer.overrides.{key}: {str(err).splitlines()[0]}") from None
    context = OmegaConf.create({k: v for k, v in run_cfg.items() if k != "data"})
    context.data = data
    try:
        resolved = OmegaConf.to_container(context, resolve=True, throw_on_missing=True)
    except MissingMandatoryValue as err:
        raise ConfigError(
            f"transfer.data={name!r} needs {err.full_key.removeprefix('data.')}: "
            f"set +transfer.overrides.{err.full_key.removeprefix('data.')}=..."
        ) from None
    return resolved["data"]  # type: ignore[index,return-value]
