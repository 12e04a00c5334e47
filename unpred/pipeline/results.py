"""MEE per trajectory, grouped into the results tables' rows, and the headline metrics.

A row of Tables I/II is one dataset period (``us101 t0``, ``synthetic t2``); highD's
recordings and driving directions are pooled into one ``highd`` row, as in the paper.
"""

from __future__ import annotations

from collections import OrderedDict

import torch

from unpred.data.scenarios import ScenarioBatch
from unpred.evaluation.metrics import mean_euclidean_error, table_row, weighted_average_row
from unpred.pipeline.models import AWARE, BASELINE
from unpred.pipeline.stages import Plans

__all__ = ["AWARE", "BASELINE", "grouped", "headline", "mee_per_model", "per_dataset_mee"]


def group_label(dataset: str, period: str) -> str:
    return dataset if dataset == "highd" else f"{dataset} {period}"


def mee_per_model(scenes: ScenarioBatch, plans: Plans) -> dict[str, torch.Tensor]:
    """(N,) MEE of every model's plans against the human trajectories."""
    return {
        m: mean_euclidean_error(states, scenes.ego_states) for m, states in plans.states.items()
    }


def grouped(scenes: ScenarioBatch, values: torch.Tensor) -> OrderedDict[str, torch.Tensor]:
    """``values`` (N,) split by results-table row, rows in order of first appearance."""
    labels = [group_label(d, p) for d, p in zip(scenes.dataset, scenes.period, strict=True)]
    out: OrderedDict[str, torch.Tensor] = OrderedDict()
    for label in sorted(set(labels), key=labels.index):
        mask = torch.tensor([x == label for x in labels])
        out[label] = values[mask]
    return out


def per_dataset_mee(
    scenes: ScenarioBatch, mee: dict[str, torch.Tensor]
) -> OrderedDict[str, dict[str, torch.Tensor]]:
    """Row label -> model -> MEE (n,) of the trajectories in that row, models as in ``mee``."""
    by_model = {model: grouped(scenes, values) for model, values in mee.items()}
    labels = by_model[BASELINE]
    return OrderedDict(
        (label, {model: rows[label] for model, rows in by_model.items()}) for label in labels
    )


def headline(split: str, scenes: ScenarioBatch, mee: dict[str, torch.Tensor]) -> dict[str, float]:
    """``{split}/mee_w``, ``{split}/mee_wplus``, ``{split}/improvement_pct`` (weighted rows),
    and ``{split}/mee/{model}`` (the mean over all trajectories) of every model."""
    if len(scenes) == 0:
        return {}
    rows = [
        table_row(label, by_model[BASELINE], by_model[AWARE])
        for label, by_model in per_dataset_mee(scenes, mee).items()
    ]
    average = weighted_average_row(rows)
    out = {
        f"{split}/mee_w": average["mee_w_mean"],
        f"{split}/mee_wplus": average["mee_wplus_mean"],
        f"{split}/improvement_pct": average["improvement_pct"],
        f"{split}/trajectories": float(average["count"]),
    }
    out.update({f"{split}/mee/{model}": float(values.mean()) for model, values in mee.items()})
    return out
