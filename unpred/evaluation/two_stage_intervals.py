"""The interval of the MEE improvement over the training sample as well as the test sample.

The paired bootstrap of :mod:`unpred.evaluation.statistics` resamples the test trajectories
with both learned rewards held fixed. It answers "do these two weight vectors plan differently
on these lane changes?", and with a hundred trajectories it resolves almost any two different
weight vectors: the plans under two rewards are so strongly correlated that a systematic shift
of a few millimetres is significant. But theta_w and theta_w+ are estimates from a finite
training sample, and a difference that another training sample could as well have reversed is
no evidence that one reward *fits* better. (Dietterich 1998 and Nadeau & Bengio 2003 make the
same point for comparing learning algorithms: test-only intervals ignore the variance that
comes from the training set.)

The two-stage bootstrap resamples both. For b = 1..B:

1. take the weights (theta_a^b, theta_b^b) that the bootstrap of theta
   (:mod:`unpred.irl.uncertainty`) learned from the b-th resample of the training
   demonstrations; that bootstrap draws its resample counts from its seed alone, so the b-th
   weights of two models fitted on the same demonstrations come from the *same* resample;
2. plan the test scenarios under both, giving per-trajectory differences d^b (N,) =
   MEE_a^b - MEE_b^b;
3. draw one resample of the test trajectories i^b (N,) and take the mean of d^b[i^b].

The percentile interval of the B means is the two-stage interval; ``share_positive`` is the
fraction of them above 0 (b beats a in that share of the joint resamples). The point estimate
stays the mean difference of the plans under the fitted weights.

``statistic="median"`` takes the median of d^b[i^b] instead of the mean (same draws). MEE
differences are heavy-tailed: a plan sitting at a fork between two local optima of the reward
(change lanes early or late, pass or fall back) can switch under a small change of theta and
move by metres, so a few trajectories dominate the mean of a few hundred. The median is the
location of the typical lane change's difference, the estimate that goes with the Wilcoxon
signed-rank test of the paired tables, and it is what the known-answer checks decide on.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from unpred.evaluation.statistics import significance_sentence
from unpred.utils.errors import DataError

STATISTICS = {"mean": np.mean, "median": np.median}
"""Location statistics of the resampled differences, by name."""


def two_stage_interval(
    differences: torch.Tensor | np.ndarray,
    *,
    confidence: float = 0.95,
    seed: int = 0,
    statistic: str = "mean",
) -> dict[str, Any]:
    """Two-stage bootstrap interval of the mean (or median) of per-trajectory differences.

    differences (B, N): row b holds d^b, the per-trajectory differences of the plans under the
    weights of training resample b. Each row is resampled once over its N trajectories
    (``numpy.random.default_rng(seed)``; the draws do not depend on ``statistic``); returns
    n, n_resamples, confidence, statistic, ci_low, ci_high (percentiles of the B resampled
    statistics), share_positive and resample_mean (their mean).
    """
    if statistic not in STATISTICS:
        raise DataError(f"two-stage statistic {statistic!r}; expected one of {sorted(STATISTICS)}")
    d = torch.as_tensor(differences, dtype=torch.float64).cpu().numpy()
    if d.ndim != 2:
        raise DataError(f"two-stage differences must be (B, N), got shape {d.shape}")
    if not 0.0 < confidence < 1.0:
        raise DataError(f"confidence must be in (0, 1), got {confidence}")
    b, n = d.shape
    out: dict[str, Any] = {
        "n": int(n),
        "n_resamples": int(b),
        "confidence": confidence,
        "statistic": statistic,
        "ci_low": math.nan,
        "ci_high": math.nan,
        "share_positive": math.nan,
        "resample_mean": math.nan,
    }
    if b < 2 or n < 1:
        return out
    if not np.isfinite(d).all():
        raise DataError("two-stage differences contain non-finite values")
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, n, size=(b, n))
    means = STATISTICS[statistic](np.take_along_axis(d, picks, axis=1), axis=1)  # (B,)
    tail = 100.0 * (1.0 - confidence) / 2.0
    low, high = np.percentile(means, [tail, 100.0 - tail])
    out.update(
        ci_low=float(low),
        ci_high=float(high),
        share_positive=float((means > 0).mean()),
        resample_mean=float(means.mean()),
    )
    return out


def two_stage_intervals(
    resampled: torch.Tensor | np.ndarray,
    fitted: torch.Tensor | np.ndarray,
    statistics=tuple(STATISTICS),
    *,
    confidence: float = 0.95,
    seed: int = 0,
) -> dict[str, dict[str, Any]]:
    """statistic -> {point, **two_stage_interval} for each of ``statistics``.

    resampled (B, N): the per-trajectory differences under the weights of each training
    resample; fitted (N,): those under the fitted weights, whose statistic is the point.
    """
    fitted = torch.as_tensor(fitted, dtype=torch.float64).cpu().numpy()
    out = {}
    for s in statistics:
        interval = two_stage_interval(resampled, confidence=confidence, seed=seed, statistic=s)
        out[s] = {"point": float(STATISTICS[s](fitted)), **interval}
    return out


def two_stage_verdict(a: str, b: str, point: float, stats: dict[str, Any]) -> str:
    """One sentence: does b beat a over training and test resamples?

    ``point``: the statistic of the differences of the plans under the fitted weights."""
    level = int(round(100 * float(stats["confidence"])))
    numbers = (
        f"{stats.get('statistic', 'mean')} MEE_{a} - MEE_{b} = {point:.4f} m, two-stage "
        f"{level} % CI "
        f"[{stats['ci_low']:.4f}, {stats['ci_high']:.4f}], above 0 in "
        f"{100 * stats['share_positive']:.0f} % of {stats['n_resamples']} joint resamples, "
        f"n = {stats['n']}"
    )
    over = " over training and test resamples"
    return significance_sentence(a, b, stats["ci_low"], stats["ci_high"], numbers, over)
