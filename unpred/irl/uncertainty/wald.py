"""Wald intervals of the IRL weights from the observed information (docs/method/irl.md).

theta_hat (p,) is the maximum-likelihood fit, theta >= 0; its free weights are those with
theta_j > 0. I = -d2(sum_n L_n)/dtheta^2 over the free weights is the observed information,
Sigma = I^-1 (p, p) is ``IRLResult.covariance`` (theta_r held fixed), and
z = Phi^-1((1 + confidence) / 2) the two-sided normal quantile.

Wald: theta_j +- z sqrt(Sigma_jj), clipped at 0 from below (theta >= 0). It is the
asymptotic normal interval of a free weight; a weight at the bound has none
(:func:`wald_intervals`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.stats

from unpred.irl.result import IRLResult
from unpred.utils.errors import ConfigError


def normal_quantile(confidence: float) -> float:
    """z with P(|N(0, 1)| <= z) = confidence."""
    if not 0.0 < confidence < 1.0:
        raise ConfigError(f"confidence must be in (0, 1), got {confidence}")
    return float(scipy.stats.norm.ppf(0.5 * (1.0 + confidence)))


def as_float_array(values: Sequence[Any]) -> np.ndarray:
    """Rows (M, p) with None entries (JSON's missing values) as a float array, NaN there."""
    return np.array([[math.nan if v is None else v for v in row] for row in values], dtype=float)


def wald_intervals(result: IRLResult, confidence: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """theta_j +- z SE_j from the observed information, clipped at 0 from below.

    A weight at the bound theta_j = 0 gets NaN: there the bounded estimator is not
    asymptotically normal (its distribution is a point mass at 0 plus half a normal), and
    :func:`unpred.irl.fit_irl` computes no information for it, so no symmetric interval
    describes it (the bootstrap percentile interval does). A free weight with a singular
    information gets [0, inf]. A result without standard errors (no optimum) gets NaN.

    Returns:
        (low (p,), high (p,)).
    """
    z = normal_quantile(confidence)
    theta = np.asarray(result.theta, dtype=float)
    if len(result.standard_errors) != len(theta):
        nan = np.full(len(theta), math.nan)
        return nan, nan.copy()
    se = np.array([math.nan if s is None else s for s in result.standard_errors], dtype=float)
    low = np.clip(theta - z * se, 0.0, None)  # NaN stays NaN
    return low, theta + z * se
