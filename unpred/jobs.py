"""The two jobs users run: training (train.py) and evaluation (evaluate.py).

Training composes the pipeline's stages (:func:`unpred.pipeline.run.run_stages`) and plans
the training lane changes; evaluation adds the test split, the paired and two-stage
comparisons, the figures, the zig-zag experiment and cross-dataset transfer
(:mod:`unpred.experiments`). Both reuse every stage the run folder already holds.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from torch.utils.tensorboard import SummaryWriter

from unpred.experiments.transfer import TransferConfig, data_overrides, run_transfer
from unpred.experiments.two_stage import tabulate_with_two_stage
from unpred.experiments.zigzag import zigzag_report
from unpred.pipeline import cache
from unpred.pipeline.figures import FiguresConfig, write_figures
from unpred.pipeline.reports import write_weights
from unpred.pipeline.run import (
    HPARAM_KEYS,
    irl_metrics,
    load_run_config,
    lookup,
    run_stages,
    save_run_config,
    split_metrics,
    summary,
)
from unpred.schema import ZigzagOptions, transfer_data_config
from unpred.unpredictability.sources import OBSERVED
from unpred.utils.errors import ConfigError
from unpred.utils.options import build

log = logging.getLogger("unpred")


def train_job(cfg: dict[str, Any]) -> float:
    """Run the training job on a resolved config; returns ``cfg['objective']``."""
    start = time.perf_counter()
    cache.start_clock()
    run_dir = Path(cfg["run_dir"])
    save_run_config(cfg, run_dir)
    with SummaryWriter(str(run_dir / "tensorboard")) as writer:
        stages = run_stages(cfg, run_dir, writer)
        sources, rewards = stages.sources, stages.rewards
        _, _, metrics = split_metrics(cfg, sources, rewards, "train", run_dir)
        metrics.update(irl_metrics(rewards))
        metrics.update(write_weights(rewards, run_dir / "results", cfg))
        for key, value in metrics.items():
            if value is not None:
                writer.add_scalar(key, value, 0)
    all_metrics = cache.update_metrics(run_dir, metrics)
    summary("train", run_dir, all_metrics, time.perf_counter() - start)
    objective = all_metrics.get(cfg["objective"])
    if objective is None:
        raise ConfigError(f"objective={cfg['objective']!r} is not among {sorted(all_metrics)}")
    return float(objective)


def evaluate_job(eval_cfg: dict[str, Any]) -> dict[str, float]:
    """Plan every requested split of a training run under every reward; tables and figures."""
    start = time.perf_counter()
    cache.start_clock()
    run_dir = Path(eval_cfg["run_dir"])
    cfg = load_run_config(run_dir)
    figures = build(FiguresConfig, eval_cfg.get("figures"), "figures")
    zigzag = build(ZigzagOptions, eval_cfg.get("zigzag"), "zigzag")
    transfer = build(TransferConfig, eval_cfg.get("transfer"), "transfer")
    target_data = None
    if transfer.data:
        # Resolved first, so a bad transfer config fails before any work.
        target_data = transfer_data_config(transfer.data, data_overrides(transfer), cfg)
    metrics: dict[str, float] = {}
    texts: list[str] = []
    with SummaryWriter(str(run_dir / "tensorboard")) as writer:
        stages = run_stages(cfg, run_dir, writer)
        scenes = stages.sources[OBSERVED]
        plans_by_split = {}
        for split in eval_cfg["splits"]:
            tab = tabulate_with_two_stage(
                cfg, eval_cfg, stages.sources, stages.rewards, split, run_dir, ""
            )
            plans_by_split[split] = tab.plans
            metrics.update(tab.metrics)
            texts.append(tab.text)
        if figures.split in plans_by_split and len(scenes[figures.split]):
            written = write_figures(
                scenes[figures.split],
                plans_by_split[figures.split],
                run_dir / "figures",
                figures,
                writer,
            )
            log.info("figures: %s", ", ".join(str(p) for p in written))
        if zigzag.enabled:
            tracks = stages.prepared.load_tracks()
            metrics.update(
                zigzag_report(
                    asdict(zigzag),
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
            numbers, text = run_transfer(
                target_data, transfer.splits, eval_cfg, cfg, stages, run_dir
            )
            metrics.update(numbers)
            texts.append(text)
        for key, value in metrics.items():
            writer.add_scalar(key, value, 0)
        all_metrics = cache.update_metrics(run_dir, metrics)
        hparams = {k: lookup(cfg, k) for k in HPARAM_KEYS}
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
    summary("evaluate", run_dir, all_metrics, time.perf_counter() - start)
    return all_metrics
