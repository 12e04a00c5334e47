"""Paired statistics of the per-trajectory MEE difference between two rewards.

The paper reports mean MEE only. Each trajectory is planned under both rewards, so the
natural test is paired: d_n = MEE_w(n) - MEE_w+(n) (positive when the unpredictability-aware
reward is closer to the human). Reported:
- mean_diff: the mean of d (m); improvement_pct = 100 mean(d) / mean(MEE_w);
- a bootstrap confidence interval of mean(d) (percentile method, scipy.stats.bootstrap,
  resampling trajectories; seeded, so the same inputs give the same interval);
- the Wilcoxon signed-rank p-value of d (two-sided, scipy.stats.wilcoxon), which does not
  assume normal differences.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.stats
import torch

from unpred.utils.errors import DataError


def paired_statistics(
    mee_w: torch.Tensor,
    mee_wplus: torch.Tensor,
    *,
    n_resamples: int = 10_000,
    confidence: float = 0.95,
    seed: int = 0,
) -> dict[str, Any]:
    """Paired comparison of MEE_w (n,) and MEE_w+ (n,) over the same n trajectories."""
    w = torch.as_tensor(mee_w, dtype=torch.float64).cpu().numpy()
    wplus = torch.as_tensor(mee_wplus, dtype=torch.float64).cpu().numpy()
    if w.shape != wplus.shape or w.ndim != 1:
        raise DataError(f"paired MEE must be (n,) and (n,), got {w.shape} and {wplus.shape}")
    d = w - wplus
    n = int(d.size)
    out: dict[str, Any] = {
        "n": n,
        "mean_diff": float(d.mean()) if n else math.nan,
        "improvement_pct": float(100.0 * d.mean() / w.mean()) if n and w.mean() > 0 else math.nan,
        "ci_low": math.nan,
        "ci_high": math.nan,
        "confidence": confidence,
        "wilcoxon_p": math.nan,
    }
    if n >= 2:
        if np.ptp(d) == 0.0:
            # Every resample has the same mean; scipy would warn about a degenerate sample.
            out["ci_low"] = out["ci_high"] = out["mean_diff"]
        else:
            interval = scipy.stats.bootstrap(
                (d,),
                np.mean,
                n_resamples=n_resamples,
                confidence_level=confidence,
                method="percentile",
                rng=np.random.default_rng(seed),
            ).confidence_interval
            out["ci_low"], out["ci_high"] = float(interval.low), float(interval.high)
    if n >= 1:
        # All-zero differences carry no evidence either way.
        out["wilcoxon_p"] = 1.0 if not np.any(d) else float(scipy.stats.wilcoxon(d).pvalue)
    out["ci_above_zero"] = bool(out["ci_low"] > 0)
    return out


POOLED_ROW = "pooled"


def paired_table(
    per_dataset: dict[str, tuple[torch.Tensor, torch.Tensor]],
    *,
    n_resamples: int = 10_000,
    confidence: float = 0.95,
    seed: int = 0,
):
    """One row of :func:`paired_statistics` per dataset, plus all trajectories pooled."""
    import pandas as pd

    rows = []
    for name, (w, wplus) in per_dataset.items():
        rows.append(
            {
                "dataset": name,
                **paired_statistics(
                    w, wplus, n_resamples=n_resamples, confidence=confidence, seed=seed
                ),
            }
        )
    pooled_w = torch.cat([torch.as_tensor(w, dtype=torch.float64) for w, _ in per_dataset.values()])
    pooled_p = torch.cat([torch.as_tensor(p, dtype=torch.float64) for _, p in per_dataset.values()])
    rows.append(
        {
            "dataset": POOLED_ROW,
            **paired_statistics(
                pooled_w, pooled_p, n_resamples=n_resamples, confidence=confidence, seed=seed
            ),
        }
    )
    return pd.DataFrame(rows)


def format_paired_markdown(
    df,
    title: str,
    difference: str = "MEE_w - MEE_w+",
    positive: str = "the unpredictability-aware reward is closer to the human",
) -> str:
    """Markdown of :func:`paired_table`: mean difference, its interval, Wilcoxon p."""
    level = int(round(100 * float(df["confidence"].iloc[0]))) if len(df) else 95
    header = (
        f"| Highway | # Traj. | mean {difference} (m) | {level} % bootstrap CI | % Imp "
        "| Wilcoxon p |"
    )
    lines = [f"### {title}", "", header, "|---|---|---|---|---|---|"]
    for row in df.itertuples():
        interval = f"[{row.ci_low:.4f}, {row.ci_high:.4f}]"
        lines.append(
            f"| {row.dataset} | {row.n} | {row.mean_diff:.4f} | {interval} "
            f"| {row.improvement_pct:.2f} % | {row.wilcoxon_p:.3g} |"
        )
    lines += ["", f"Positive differences: {positive}."]
    return "\n".join(lines) + "\n"


def comparison_table(
    per_dataset: dict[str, dict[str, torch.Tensor]],
    comparisons: list[tuple[str, str]],
    *,
    n_resamples: int = 10_000,
    confidence: float = 0.95,
    seed: int = 0,
):
    """:func:`paired_table` of each comparison (a, b), stacked with a ``comparison`` column.

    ``per_dataset[label][model]`` is the MEE (n,) of ``model``'s plans; comparison (a, b) pairs
    d = MEE_a - MEE_b, positive when b's plans are closer to the human. Columns: comparison,
    better_if_positive (b), worse_if_positive (a), then those of :func:`paired_table`.
    """
    import pandas as pd

    frames = []
    for a, b in comparisons:
        pairs = {label: (mee[a], mee[b]) for label, mee in per_dataset.items()}
        df = paired_table(pairs, n_resamples=n_resamples, confidence=confidence, seed=seed)
        df.insert(0, "comparison", f"{a} - {b}")
        df.insert(1, "model_a", a)
        df.insert(2, "model_b", b)
        frames.append(df)
    return pd.concat(frames, ignore_index=True)


def verdict(df, a: str, b: str) -> str:
    """One sentence on the pooled comparison (a, b) of :func:`comparison_table`: does b beat a?"""
    rows = df[(df["model_a"] == a) & (df["model_b"] == b) & (df["dataset"] == POOLED_ROW)]
    if rows.empty:
        raise DataError(f"no pooled comparison {a} - {b} in the table")
    row = rows.iloc[0]
    level = int(round(100 * float(row["confidence"])))
    numbers = (
        f"mean MEE_{a} - MEE_{b} = {row['mean_diff']:.4f} m, {level} % CI "
        f"[{row['ci_low']:.4f}, {row['ci_high']:.4f}], Wilcoxon p = {row['wilcoxon_p']:.3g}, "
        f"n = {int(row['n'])}"
    )
    return significance_sentence(a, b, row["ci_low"], row["ci_high"], numbers)


def significance_sentence(a: str, b: str, low: float, high: float, numbers: str, over="") -> str:
    """Whether b beats a, a beats b or neither, given the interval [low, high] of a - b."""
    if low > 0:
        return f"{b} beats {a} significantly{over} ({numbers})."
    if high < 0:
        return f"{a} beats {b} significantly{over} ({numbers})."
    return f"{b} does not differ significantly from {a}{over} ({numbers})."


def format_comparisons_markdown(df, title: str, verdicts: list[str]) -> str:
    """Markdown of :func:`comparison_table`: one section per comparison, then the verdicts."""
    parts = [f"## {title}", ""]
    for _, group in df.groupby("comparison", sort=False):
        a, b = group["model_a"].iloc[0], group["model_b"].iloc[0]
        difference = f"MEE_{a} - MEE_{b}"
        positive = f"{b}'s plans are closer to the human than {a}'s"
        parts.append(format_paired_markdown(group, difference, difference, positive))
    if verdicts:
        parts += ["### Verdicts (pooled)", "", *[f"- {v}" for v in verdicts], ""]
    return "\n".join(parts)
