"""Cross-dataset generalisation: the rewards of a training run evaluated on another dataset.

theta (and the feature normalisers) are learned on the run's dataset; the predictor that
gives z is the run's too. The other dataset is prepared as usual, its z computed with that
predictor, and its lane changes planned under every learned reward, in the run folder::

    run_dir/transfer/<dataset>-<fingerprint[:8]>/
      z/, plans/          as in the run folder, for the other dataset
      results/            table_{split}.{md,csv}, paired_{split}.{md,csv}: the same format

Configured by ``transfer`` of evaluate.py (:class:`TransferConfig`): ``data`` names a config of
conf/data/, ``overrides`` changes its keys (checked against that config's schema),
``splits`` the splits to tabulate.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from unpred.experiments.two_stage import tabulate_with_two_stage
from unpred.pipeline.models import model_specs, scenes_sources
from unpred.pipeline.run import RunStages
from unpred.pipeline.stages import data_stage, scenario_sources

log = logging.getLogger("unpred")


@dataclass(frozen=True)
class TransferConfig:
    """Cross-dataset generalisation (``transfer`` of evaluate.py).

    - data: a config of conf/data/ (ngsim_i80, highd, synthetic, ...); None: off
    - root: that dataset's folder (its ``data.root``), e.g. ``transfer.root=/data/i80``
    - overrides: any other of its keys to change, e.g. ``+transfer.overrides.timezone=UTC``
    - splits: the splits tabulated, in ``run_dir/transfer/<dataset>-<fingerprint>/results``
    """

    data: str | None = None
    root: str | None = None
    overrides: dict[str, Any] = field(default_factory=dict)
    splits: list[str] = field(default_factory=lambda: ["test"])


def data_overrides(transfer: TransferConfig) -> dict[str, Any]:
    """The keys of the other dataset's config that ``transfer`` changes (``root`` included)."""
    root = {"root": transfer.root} if transfer.root is not None else {}
    return {**dict(transfer.overrides), **root}


def transfer_dir(run_dir: Path, data_cfg: dict[str, Any], fingerprint: str) -> Path:
    """Where the run's rewards on one prepared dataset are kept."""
    return Path(run_dir) / "transfer" / f"{data_cfg['name']}-{fingerprint[:8]}"


def run_transfer(
    target_data: dict[str, Any],
    splits: list[str],
    eval_cfg: dict[str, Any],
    cfg: dict[str, Any],
    stages: RunStages,
    run_dir: Path,
) -> tuple[dict[str, float], str]:
    """The run's rewards (and its predictor's z) on the dataset ``target_data``, tabulated on
    ``splits`` (``transfer.splits``).

    Returns the metrics, keyed ``transfer/<dataset>-<fp>/...``, and the console text.
    """
    target = dict(cfg)
    target["data"] = target_data
    prepared = data_stage(target)
    out_dir = transfer_dir(run_dir, target["data"], prepared.fingerprint)
    needed = scenes_sources(model_specs(cfg))
    sources = scenario_sources(target, prepared, stages.checkpoint, out_dir, needed)
    where = f" of {target['data']['name']}, rewards learned on {cfg['data']['name']}"
    metrics, texts = {}, []
    for split in splits:
        tab = tabulate_with_two_stage(
            target, eval_cfg, sources, stages.rewards, split, out_dir, where
        )
        metrics.update({f"transfer/{out_dir.name}/{k}": v for k, v in tab.metrics.items()})
        texts.append(tab.text)
    log.info("transfer results in %s", out_dir / "results")
    return metrics, "\n".join(texts)
