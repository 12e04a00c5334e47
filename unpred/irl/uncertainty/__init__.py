"""Uncertainty of the learned reward weights (docs/method/irl.md): Wald intervals from the
observed information (:mod:`.wald`), the bootstrap over demonstrations, refitted or
linearised (:mod:`.bootstrap`), and tables of the weights with both intervals and the
correlations of paired weights (:mod:`.tables`).

Notation
- N demonstrations, p features, D = 2K flattened actions; G (N, p, D) and Hs (N, p, D, D) the
  per-feature gradients and Hessians of :mod:`unpred.irl`.
- theta_hat (p,): the maximum-likelihood weights, theta >= 0; the free weights are those with
  theta_j > 0, the others sit at the bound 0.
- I = -d2(sum_n L_n)/dtheta^2 over the free weights: the observed information;
  Sigma = I^-1 (p, p) is ``IRLResult.covariance`` (theta_r held fixed).
- z = Phi^-1((1 + confidence) / 2), the two-sided normal quantile.
"""

from unpred.irl.uncertainty.bootstrap import (
    ACCEPTED_STATUSES,
    BootstrapResult,
    bootstrap_theta,
    linearised_bootstrap,
    linearised_bootstrap_scores,
    used_demonstrations,
)
from unpred.irl.uncertainty.tables import (
    CORRELATION_PAIRS,
    MISSING_CELL,
    TABLE_COLUMNS,
    format_weights_markdown,
    weight_correlations,
    weight_table,
)
from unpred.irl.uncertainty.wald import wald_intervals

__all__ = [
    "ACCEPTED_STATUSES",
    "CORRELATION_PAIRS",
    "MISSING_CELL",
    "TABLE_COLUMNS",
    "BootstrapResult",
    "bootstrap_theta",
    "format_weights_markdown",
    "linearised_bootstrap",
    "linearised_bootstrap_scores",
    "used_demonstrations",
    "wald_intervals",
    "weight_correlations",
    "weight_table",
]
