"""Cross-dataset generalisation: the rewards of a training run evaluated on another dataset.

theta (and the feature normalisers) are learned on the run's dataset; the predictor that
gives z is the run's too. The other dataset is prepared as usual, its z computed with that
predictor, and its lane changes planned under every learned reward, in the run folder::

    run_dir/transfer/<dataset>-<fingerprint[:8]>/
      z/, plans/          as in the run folder, for the other dataset
      results/            table_{split}.{md,csv}, paired_{split}.{md,csv}: the same format

Configured by ``transfer`` in conf/evaluate.yaml: ``data`` names a config of conf/data/,
``overrides`` changes its keys (a dict merged over it), ``splits`` the splits to tabulate.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from unpred.experiments.two_stage import two_stage_report
from unpred.pipeline.models import model_specs, scenes_sources
from unpred.pipeline.run import RunStages, tabulate
from unpred.pipeline.stages import data_stage, scenario_sources
from unpred.utils.cli import CONF_DIR
from unpred.utils.errors import ConfigError

log = logging.getLogger("unpred")


def transfer_data_config(
    name: str, overrides: dict[str, Any] | None, run_cfg: dict[str, Any]
) -> dict[str, Any]:
    """conf/data/<name>.yaml with ``overrides`` merged in, resolved against the run's config.

    Interpolations such as ``${paths.data_dir}`` and ``${seed}`` take the training run's
    values; ``${data.*}`` refers to the new data config itself.
    """
    path = Path(CONF_DIR) / "data" / f"{name}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in path.parent.glob("*.yaml"))
        raise ConfigError(f"transfer.data={name!r}: no such data config (have {known})")
    data = OmegaConf.merge(OmegaConf.load(path), OmegaConf.create(overrides or {}))
    context = OmegaConf.create({k: v for k, v in run_cfg.items() if k != "data"})
    context.data = data
    resolved = OmegaConf.to_container(context, resolve=True)
    return resolved["data"]  # type: ignore[index,return-value]


def transfer_dir(run_dir: Path, data_cfg: dict[str, Any], fingerprint: str) -> Path:
    """Where the run's rewards on one prepared dataset are kept."""
    return Path(run_dir) / "transfer" / f"{data_cfg['name']}-{fingerprint[:8]}"


def run_transfer(
    target_data: dict[str, Any],
    eval_cfg: dict[str, Any],
    cfg: dict[str, Any],
    stages: RunStages,
    run_dir: Path,
) -> tuple[dict[str, float], str]:
    """The run's rewards (and its predictor's z) on the dataset ``target_data``.

    Returns the metrics, keyed ``transfer/<dataset>-<fp>/...``, and the console text.
    """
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
        tab = tabulate(target, eval_cfg, sources, stages.rewards, split, out_dir, where)
        two_metrics, two_text = two_stage_report(
            eval_cfg, target, sources, stages.rewards, split, tab.mee, out_dir
        )
        label = out_dir.name
        numbers = {**tab.metrics, **two_metrics}
        metrics.update({f"transfer/{label}/{k}": v for k, v in numbers.items()})
        texts.append(tab.text + two_text)
    log.info("transfer results in %s", out_dir / "results")
    return metrics, "\n".join(texts)
