"""The public entry of the pipeline: the stages of a run composed, its folder and its tables.

:func:`run_stages` runs (or reuses) data, predictor, z and IRL for a resolved run config;
:func:`tabulate` plans one split under every reward and writes Tables I/II and the paired
comparisons. The jobs (:mod:`unpred.jobs`) and the experiments (:mod:`unpred.experiments`)
are built on these. Every stage reuses what the run folder already holds when its inputs and
config are unchanged, so a killed run is finished by running the same command again.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import yaml
from torch.utils.tensorboard import SummaryWriter

from unpred.data.prepare import PreparedData
from unpred.evaluation.tables import format_console, results_table, write_table
from unpred.pipeline import cache
from unpred.pipeline.calibrated import calibration_note
from unpred.pipeline.models import AWARE, BASELINE, controls, model_specs, scenes_sources
from unpred.pipeline.provenance import configuration, estimator_metrics, options_note
from unpred.pipeline.reports import write_paired
from unpred.pipeline.results import headline, mee_per_model, per_dataset_mee
from unpred.pipeline.stages import (
    FittedReward,
    Plans,
    ScenarioSets,
    data_stage,
    irl_stage,
    plan_stage,
    predictor_stage,
    scenario_sources,
)
from unpred.unpredictability.sources import OBSERVED
from unpred.utils.artefacts import atomic_write_text
from unpred.utils.errors import ConfigError

log = logging.getLogger("unpred")

RUN_CONFIG = "run_config.yaml"
"""The resolved config of the training run, saved in its folder for evaluate.py."""

HPARAM_KEYS = (
    "features.t_p",
    "features.t_f",
    "features.c",
    "features.c_p",
    "features.c_f",
    "features.form",
    "preprocess.smoothing_s",
    "seed",
    "data.name",
)


def lookup(cfg: dict[str, Any], dotted: str) -> Any:
    node: Any = cfg
    for part in dotted.split("."):
        node = node.get(part) if isinstance(node, dict) else None
    return node


@dataclass
class RunStages:
    """What the stages of a training run produced (each reused when unchanged)."""

    prepared: PreparedData
    checkpoint: Path
    sources: dict[str, ScenarioSets]
    rewards: dict[str, FittedReward]


def run_stages(cfg: dict[str, Any], run_dir: Path, writer: SummaryWriter | None) -> RunStages:
    """Data, predictor, z of every source the models read, IRL (each reused when unchanged)."""
    torch.manual_seed(int(cfg["seed"]))
    torch.set_num_threads(int(cfg.get("num_threads", 1)))
    specs = model_specs(cfg)
    prepared = data_stage(cfg)
    checkpoint = predictor_stage(cfg, prepared, run_dir)
    sources = scenario_sources(cfg, prepared, checkpoint, run_dir, scenes_sources(specs))
    rewards = irl_stage(cfg, sources, run_dir, writer)
    return RunStages(prepared, checkpoint, sources, rewards)


def irl_metrics(rewards) -> dict[str, float]:
    metrics = {}
    for name, fitted in rewards.items():
        result = fitted.result
        metrics[f"irl/{name}/log_likelihood"] = result["log_likelihood"]
        for feature, value in zip(fitted.reward.features, result["theta"], strict=True):
            metrics[f"irl/{name}/theta/{feature}"] = value
    return metrics


def split_metrics(cfg, sources: dict[str, ScenarioSets], rewards, split: str, run_dir: Path):
    plans = plan_stage(cfg, sources, rewards, split, run_dir)
    scenes = sources[OBSERVED][split]
    mee = mee_per_model(scenes, plans)
    return plans, mee, headline(split, scenes, mee)


def save_run_config(cfg: dict[str, Any], run_dir: Path) -> None:
    """Write the resolved config into the run folder, where evaluate.py and the checks read it."""
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(run_dir / RUN_CONFIG, yaml.safe_dump(cfg, sort_keys=False))


def load_run_config(run_dir: Path) -> dict[str, Any]:
    path = Path(run_dir) / RUN_CONFIG
    if not path.is_file():
        raise ConfigError(
            f"run_dir={run_dir}: not a training run folder (no {RUN_CONFIG}); run train.py first"
        )
    cfg = yaml.safe_load(path.read_text())
    cfg["run_dir"] = str(run_dir)
    return cfg


@dataclass
class Tabulated:
    """One split of a run tabulated: its plans, MEE per model, metrics and console text."""

    plans: Plans
    mee: dict[str, torch.Tensor]
    metrics: dict[str, float]
    text: str


def tabulate(
    cfg: dict[str, Any],
    eval_cfg: dict[str, Any],
    sources: dict[str, ScenarioSets],
    rewards: dict[str, FittedReward],
    split: str,
    out_dir: Path,
    where: str,
) -> Tabulated:
    """Plans, Table I/II and paired statistics of one split, in ``out_dir/results``.

    ``where`` qualifies the titles (e.g. " of ngsim_i80, rewards learned on synthetic").
    """
    scenes = sources[OBSERVED]
    if split not in scenes.splits:
        raise ConfigError(f"splits: unknown split {split!r}; expected train, val or test")
    plans, mee, metrics = split_metrics(cfg, sources, rewards, split, out_dir)
    if len(scenes[split]) == 0:
        log.warning("no %s lane changes%s: no table", split, where)
        return Tabulated(plans, mee, metrics, "")
    models = [BASELINE, AWARE, *controls(model_specs(cfg))]
    per_dataset = per_dataset_mee(scenes[split], mee)
    table = results_table(per_dataset, models)
    number = "I" if split == "train" else "II"
    title = f"Table {number}: MEE on the {split} lane changes{where} (m)"
    specs = model_specs(cfg)
    note = options_note(cfg, specs) + " " + calibration_note(cfg, eval_cfg)
    paths = write_table(table, out_dir / "results" / f"table_{split}", title, note)
    atomic_write_text(
        out_dir / "results" / "configuration.json",
        json.dumps(configuration(cfg, specs), indent=2) + "\n",
    )
    metrics.update(estimator_metrics(specs))
    log.info("table written to %s", ", ".join(str(p) for p in paths.values()))
    stem = out_dir / "results" / f"paired_{split}"
    paired_metrics, paired_text = write_paired(per_dataset, models, stem, split, eval_cfg, cfg)
    metrics.update(paired_metrics)
    console = format_console(table, title) + note + "\n"
    return Tabulated(plans, mee, metrics, console + "\n" + paired_text)


def summary(job: str, run_dir: Path, metrics: dict[str, float], seconds: float) -> None:
    lines = [f"== unpred {job}: done in {seconds:.0f} s; run folder {run_dir}"]
    for stage, action, where, seconds in cache.STAGE_LOG:
        lines.append(f"   {stage:<22} {action:<10} {seconds:6.1f} s  {where}")
    for split in ("train", "test"):
        if f"{split}/mee_w" in metrics:
            lines.append(
                f"   {split}: MEE_w {metrics[f'{split}/mee_w']:.3f} m, MEE_w+ "
                f"{metrics[f'{split}/mee_wplus']:.3f} m, improvement "
                f"{metrics[f'{split}/improvement_pct']:.2f} % "
                f"({metrics[f'{split}/trajectories']:.0f} lane changes)"
            )
        if f"{split}/diff_ci_low" in metrics:
            lines.append(
                f"   {split}: MEE_w - MEE_w+ {metrics[f'{split}/diff_mean']:.3f} m, "
                f"95 % CI [{metrics[f'{split}/diff_ci_low']:.3f}, "
                f"{metrics[f'{split}/diff_ci_high']:.3f}], Wilcoxon p "
                f"{metrics[f'{split}/wilcoxon_p']:.3g}"
            )
    lines.append(
        f"   metrics: {run_dir / 'metrics.json'}; TensorBoard: tensorboard --logdir {run_dir}"
    )
    print("\n".join(lines))
    log.info("metrics: %s", json.dumps(metrics))
