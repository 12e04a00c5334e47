"""The two jobs users run: training (train.py) and evaluation (evaluate.py).

Both are thin compositions of :mod:`unpred.pipeline.stages`; every stage reuses what the run
folder already holds when its inputs and config are unchanged, so a killed run is finished by
running the same command again.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import yaml
from torch.utils.tensorboard import SummaryWriter

from unpred.artefacts import atomic_write_text
from unpred.data.prepare import PreparedData
from unpred.errors import ConfigError
from unpred.pipeline import cache
from unpred.pipeline.models import AWARE, BASELINE, controls, model_specs, scenes_sources
from unpred.pipeline.reports import write_paired, write_weights, zigzag_report
from unpred.pipeline.results import headline, mee_per_model, per_dataset_mee
from unpred.pipeline.stages import (
    FittedReward,
    ScenarioSets,
    data_stage,
    irl_stage,
    plan_stage,
    predictor_stage,
    scenario_sources,
)
from unpred.pipeline.two_stage import two_stage_report
from unpred.z_sources import OBSERVED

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


def _lookup(cfg: dict[str, Any], dotted: str) -> Any:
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


def _stages(cfg: dict[str, Any], run_dir: Path, writer: SummaryWriter) -> RunStages:
    """Data, predictor, z of every source the models read, IRL."""
    torch.manual_seed(int(cfg["seed"]))
    torch.set_num_threads(int(cfg.get("num_threads", 1)))
    specs = model_specs(cfg)
    prepared = data_stage(cfg)
    checkpoint = predictor_stage(cfg, prepared, run_dir)
    sources = scenario_sources(cfg, prepared, checkpoint, run_dir, scenes_sources(specs))
    rewards = irl_stage(cfg, sources, run_dir, writer)
    return RunStages(prepared, checkpoint, sources, rewards)


def _irl_metrics(rewards) -> dict[str, float]:
    metrics = {}
    for name, fitted in rewards.items():
        result = fitted.result
        metrics[f"irl/{name}/log_likelihood"] = result["log_likelihood"]
        for feature, value in zip(fitted.reward.features, result["theta"], strict=True):
            metrics[f"irl/{name}/theta/{feature}"] = value
    return metrics


def _split_metrics(cfg, sources: dict[str, ScenarioSets], rewards, split: str, run_dir: Path):
    plans = plan_stage(cfg, sources, rewards, split, run_dir)
    scenes = sources[OBSERVED][split]
    mee = mee_per_model(scenes, plans)
    return plans, mee, headline(split, scenes, mee)


def train(cfg: dict[str, Any]) -> float:
    """Run the training job on a resolved config; returns ``cfg['objective']``."""
    start = time.perf_counter()
    cache.start_clock()
    run_dir = Path(cfg["run_dir"])
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(run_dir / RUN_CONFIG, yaml.safe_dump(cfg, sort_keys=False))
    with SummaryWriter(str(run_dir / "tensorboard")) as writer:
        stages = _stages(cfg, run_dir, writer)
        sources, rewards = stages.sources, stages.rewards
        _, _, metrics = _split_metrics(cfg, sources, rewards, "train", run_dir)
        metrics.update(_irl_metrics(rewards))
        metrics.update(write_weights(rewards, run_dir / "results", cfg))
        for key, value in metrics.items():
            if value is not None:
                writer.add_scalar(key, value, 0)
    all_metrics = cache.update_metrics(run_dir, metrics)
    _summary("train", run_dir, all_metrics, time.perf_counter() - start)
    objective = all_metrics.get(cfg["objective"])
    if objective is None:
        raise ConfigError(f"objective={cfg['objective']!r} is not among {sorted(all_metrics)}")
    return float(objective)


def load_run_config(run_dir: Path) -> dict[str, Any]:
    path = Path(run_dir) / RUN_CONFIG
    if not path.is_file():
        raise ConfigError(
            f"run_dir={run_dir}: not a training run folder (no {RUN_CONFIG}); run train.py first"
        )
    cfg = yaml.safe_load(path.read_text())
    cfg["run_dir"] = str(run_dir)
    return cfg


def evaluate(eval_cfg: dict[str, Any]) -> dict[str, float]:
    """Plan every requested split of a training run under every reward; tables and figures."""
    from unpred.pipeline.figures import write_figures

    start = time.perf_counter()
    cache.start_clock()
    run_dir = Path(eval_cfg["run_dir"])
    cfg = load_run_config(run_dir)
    transfer = eval_cfg.get("transfer") or {}
    target_data = None
    if transfer.get("data"):
        from unpred.pipeline.transfer import transfer_data_config

        # Resolved first, so a bad transfer config fails before any work.
        target_data = transfer_data_config(transfer["data"], transfer.get("overrides"), cfg)
    metrics: dict[str, float] = {}
    texts: list[str] = []
    with SummaryWriter(str(run_dir / "tensorboard")) as writer:
        stages = _stages(cfg, run_dir, writer)
        scenes = stages.sources[OBSERVED]
        plans_by_split = {}
        for split in eval_cfg["splits"]:
            plans, numbers, text = _tabulate(
                cfg, eval_cfg, stages.sources, stages.rewards, split, run_dir, "", writer
            )
            plans_by_split[split] = plans
            metrics.update(numbers)
            texts.append(text)
        figure_split = eval_cfg["figures"]["split"]
        if figure_split in plans_by_split and len(scenes[figure_split]):
            figures = write_figures(
                scenes[figure_split],
                plans_by_split[figure_split],
                run_dir / "figures",
                eval_cfg["figures"],
                writer,
            )
            log.info("figures: %s", ", ".join(str(p) for p in figures))
        if (eval_cfg.get("zigzag") or {}).get("enabled"):
            tracks = stages.prepared.load_tracks()
            metrics.update(
                zigzag_report(
                    eval_cfg["zigzag"],
                    cfg,
                    scenes,
                    tracks,
                    stages.checkpoint,
                    stages.rewards,
                    run_dir,
                    writer,
                )  # fmt: skip
            )
        if target_data is not None:
            numbers, text = _transfer(target_data, eval_cfg, cfg, stages, run_dir, writer)
            metrics.update(numbers)
            texts.append(text)
        for key, value in metrics.items():
            writer.add_scalar(key, value, 0)
        all_metrics = cache.update_metrics(run_dir, metrics)
        hparams = {k: _lookup(cfg, k) for k in HPARAM_KEYS}
        writer.add_hparams(
            {k: v for k, v in hparams.items() if v is not None},
            {
                k: v
                for k, v in all_metrics.items()
                if "/" in k and k.split("/")[0] in ("train", "test")
            },
            run_name=".",
        )
    print("\n".join(texts))
    _summary("evaluate", run_dir, all_metrics, time.perf_counter() - start)
    return all_metrics


def _tabulate(
    cfg: dict[str, Any],
    eval_cfg: dict[str, Any],
    sources: dict[str, ScenarioSets],
    rewards: dict[str, FittedReward],
    split: str,
    out_dir: Path,
    where: str,
    writer=None,
):
    """Plans, Table I/II and paired statistics of one split, in ``out_dir/results``.

    ``where`` qualifies the titles (e.g. " of ngsim_i80, rewards learned on synthetic").
    Returns (plans, metrics keyed ``{split}/...``, the console text).
    """
    from unpred.evaluation.tables import format_console, results_table, write_table

    scenes = sources[OBSERVED]
    if split not in scenes.splits:
        raise ConfigError(f"splits: unknown split {split!r}; expected train, val or test")
    plans, mee, metrics = _split_metrics(cfg, sources, rewards, split, out_dir)
    if len(scenes[split]) == 0:
        log.warning("no %s lane changes%s: no table", split, where)
        return plans, metrics, ""
    models = [BASELINE, AWARE, *controls(model_specs(cfg))]
    per_dataset = per_dataset_mee(scenes[split], mee)
    table = results_table(per_dataset, models)
    number = "I" if split == "train" else "II"
    title = f"Table {number}: MEE on the {split} lane changes{where} (m)"
    paths = write_table(table, out_dir / "results" / f"table_{split}", title)
    log.info("table written to %s", ", ".join(str(p) for p in paths.values()))
    stem = out_dir / "results" / f"paired_{split}"
    paired_metrics, paired_text = write_paired(per_dataset, models, stem, split, eval_cfg, cfg)
    metrics.update(paired_metrics)
    two_metrics, two_text = two_stage_report(eval_cfg, cfg, sources, rewards, split, mee, out_dir)
    metrics.update(two_metrics)
    return plans, metrics, format_console(table, title) + "\n" + paired_text + two_text


def _transfer(target_data, eval_cfg, cfg, stages: RunStages, run_dir: Path, writer):
    """The run's rewards on the dataset ``target_data`` (:mod:`unpred.pipeline.transfer`)."""
    from unpred.pipeline.transfer import transfer_dir

    transfer = eval_cfg["transfer"]
    target = dict(cfg)
    target["data"] = target_data
    prepared = data_stage(target)
    out_dir = transfer_dir(run_dir, target["data"], prepared.fingerprint)
    needed = scenes_sources(model_specs(cfg))
    sources = scenario_sources(target, prepared, stages.checkpoint, out_dir, needed)
    where = f" of {target['data']['name']}, rewards learned on {cfg['data']['name']}"
    metrics, texts = {}, []
    for split in transfer.get("splits") or ["test"]:
        _, numbers, text = _tabulate(
            target, eval_cfg, sources, stages.rewards, split, out_dir, where, writer
        )
        label = out_dir.name
        metrics.update({f"transfer/{label}/{k}": v for k, v in numbers.items()})
        texts.append(text)
    log.info("transfer results in %s", out_dir / "results")
    return metrics, "\n".join(texts)


def _summary(job: str, run_dir: Path, metrics: dict[str, float], seconds: float) -> None:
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
