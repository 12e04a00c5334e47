"""Mean Euclidean error of planned against human trajectories, and the rows of Tables I/II.

Notation: N trajectories, K steps; states x = (x, y, psi), positions p = (x, y) in metres.

    MEE_n = (1/K) sum_{k=1..K} |p_k(plan) - p_k(human)|        (docs/method/evaluation.md)

x_0 is shared by construction (both start from the recorded initial state), so it is left out
of the mean whether or not the inputs include it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from unpred.utils.errors import DataError


def mean_euclidean_error(
    planned_states: Tensor, human_states: Tensor, *, includes_x0: bool = True
) -> Tensor:
    """MEE (N,) in metres between planned and human trajectories of the same shape.

    With ``includes_x0`` (the default, as ``PlanResult.states`` and ``ScenarioBatch.ego_states``
    are laid out) both are (N, K+1, 3) starting with x_0, which must agree (1 mm) and is left
    out; otherwise both are (N, K, 3) holding x_1..x_K. Only positions (x, y) enter.
    """
    if planned_states.shape != human_states.shape:
        raise DataError(
            f"planned states {tuple(planned_states.shape)} and human states "
            f"{tuple(human_states.shape)} differ in shape"
        )
    if planned_states.dim() != 3 or planned_states.shape[-1] < 2:
        raise DataError(f"states must be (N, K, 3), got {tuple(planned_states.shape)}")
    if includes_x0:
        start_gap = (planned_states[:, 0, :2] - human_states[:, 0, :2]).norm(dim=-1)
        bad = torch.nonzero(~(start_gap <= 1e-3)).flatten()
        if bad.numel():
            raise DataError(
                f"planned and human trajectories start {float(start_gap[bad[0]]):.3g} m apart; "
                "they must share x_0 (or pass includes_x0=False)",
                row=int(bad[0]) + 1,
                column="x_0",
            )
        planned_states, human_states = planned_states[:, 1:], human_states[:, 1:]
    if planned_states.shape[1] == 0:
        raise DataError("no steps to compare")
    return _mee(planned_states, human_states)


def _mee(planned: Tensor, human: Tensor) -> Tensor:
    return (planned[..., :2] - human[..., :2]).norm(dim=-1).mean(dim=1)


def _mean_std(values: Tensor) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof 1; 0 for a single value; NaN for none)."""
    n = values.numel()
    if n == 0:
        return math.nan, math.nan
    mean = float(values.mean())
    std = float(values.std(unbiased=True)) if n > 1 else 0.0
    return mean, std


def table_row(dataset: str, mee_w: Tensor, mee_wplus: Tensor) -> dict[str, Any]:
    """One row of Table I/II for ``dataset`` from the per-trajectory MEE (N,) of each reward.

    Returns ``{"dataset", "count", "mee_w_mean", "mee_w_std", "mee_wplus_mean",
    "mee_wplus_std", "improvement_pct"}`` with improvement = (mean_w - mean_w+) / mean_w * 100.
    """
    if mee_w.shape != mee_wplus.shape or mee_w.dim() != 1:
        raise DataError(
            f"MEE of both rewards must be (N,) over the same trajectories, got "
            f"{tuple(mee_w.shape)} and {tuple(mee_wplus.shape)}",
            column=dataset,
        )
    w_mean, w_std = _mean_std(mee_w.double())
    p_mean, p_std = _mean_std(mee_wplus.double())
    return {
        "dataset": dataset,
        "count": int(mee_w.numel()),
        "mee_w_mean": w_mean,
        "mee_w_std": w_std,
        "mee_wplus_mean": p_mean,
        "mee_wplus_std": p_std,
        "improvement_pct": _improvement(w_mean, p_mean),
    }


def _improvement(mean_w: float, mean_wplus: float) -> float:
    return (mean_w - mean_wplus) / mean_w * 100.0 if mean_w > 0 else math.nan


def weighted_average_row(rows: Sequence[dict[str, Any]], name: str = "weighted average") -> dict:
    """The average of ``table_row`` rows weighted by their counts (docs/method/evaluation.md).

    - means: count-weighted, i.e. the mean over all trajectories pooled;
    - standard deviations: those of all trajectories pooled, exactly, from the rows' counts,
      means and (ddof 1) standard deviations;
    - improvement_pct: the count-weighted average of the rows' improvements, the paper's
      reading (on its Table II this gives 6.0 %, near its 5.86 %, where the improvement of the
      pooled means would give 6.7 %); ``pooled_improvement_pct`` is the latter.
    Rows with count 0 are skipped.
    """
    rows = [r for r in rows if r["count"] > 0]
    total = sum(r["count"] for r in rows)
    if total == 0:
        raise DataError("no trajectories to average", column=name)

    def average(key: str) -> float:
        return sum(r["count"] * r[key] for r in rows) / total

    def pooled_std(mean_key: str, std_key: str, mean: float) -> float:
        if total < 2:
            return 0.0
        within = sum((r["count"] - 1) * r[std_key] ** 2 for r in rows)
        between = sum(r["count"] * (r[mean_key] - mean) ** 2 for r in rows)
        return math.sqrt((within + between) / (total - 1))

    w_mean, p_mean = average("mee_w_mean"), average("mee_wplus_mean")
    return {
        "dataset": name,
        "count": total,
        "mee_w_mean": w_mean,
        "mee_w_std": pooled_std("mee_w_mean", "mee_w_std", w_mean),
        "mee_wplus_mean": p_mean,
        "mee_wplus_std": pooled_std("mee_wplus_mean", "mee_wplus_std", p_mean),
        "improvement_pct": average("improvement_pct"),
        "pooled_improvement_pct": _improvement(w_mean, p_mean),
    }
