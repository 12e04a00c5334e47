"""Levine's regulariser theta_r: where it starts, and how it is driven to 0
(docs/method/irl.md).

Shapes as in :mod:`unpred.irl.likelihood`: G (N, p, D), Hs (N, p, D, D), theta (p,).

Regularisation (``IRLConfig.regularisation``):
- ``augmented_lagrangian`` (default): theta_r is the smallest value making every -H positive
  definite at the start (:func:`smallest_regulariser`: doubling, then bisection), doubled;
  then it becomes a variable of the fit driven toward 0 by an augmented Lagrangian on the
  constraint theta_r = 0 (:func:`augmented_lagrangian`). Once every demonstration is
  negative definite without it, the last solve runs with theta_r = 0 exactly. When that never
  happens, the result keeps the final theta_r > 0 and says so.
- ``fixed``: theta_r stays at ``IRLConfig.theta_r`` (0 allowed when the start is feasible).
"""

from __future__ import annotations

import logging

import numpy as np
import torch
from torch import Tensor

from unpred.irl.bounded import Penalty, Trace, solve_bounded, variable_scale
from unpred.irl.likelihood import (
    ThetaLike,
    as_theta,
    cholesky_factor,
    combine,
    count_not_negative_definite,
    laplace_value_and_grad,
)
from unpred.irl.result import IRLConfig
from unpred.utils.errors import DataError

log = logging.getLogger(__name__)


def smallest_regulariser(
    theta: ThetaLike, G: Tensor, Hs: Tensor, rel_tol: float = 1e-3, max_doublings: int = 200
) -> float:
    """Smallest theta_r >= 0 making every -H + theta_r I positive definite (to ``rel_tol``).

    Doubling from a small fraction of the matrices' scale until every Cholesky succeeds, then
    bisection. Only the demonstrations that still fail are refactored (positive definiteness
    is monotone in theta_r). Returns the upper end of the final bracket, so the returned value
    always works.
    """
    theta = as_theta(theta, G)
    _, A = combine(theta, G, Hs)
    _, ok = cholesky_factor(A)
    if bool(ok.all()):
        return 0.0
    A = A[~ok]
    eye = torch.eye(A.shape[-1], dtype=A.dtype, device=A.device)
    scale = float(torch.diagonal(A, dim1=-2, dim2=-1).abs().mean()) or 1.0
    lo, hi = 0.0, 1e-8 * scale
    for _ in range(max_doublings):
        _, ok = cholesky_factor(A + hi * eye)
        if bool(ok.all()):
            break
        A, lo, hi = A[~ok], hi, 2.0 * hi
    else:
        raise DataError(f"no theta_r up to {hi:g} makes every -H positive definite")
    while hi - lo > rel_tol * hi:
        mid = 0.5 * (lo + hi)
        _, ok = cholesky_factor(A + mid * eye)
        if bool(ok.all()):
            hi = mid
        else:
            A, lo = A[~ok], mid
    return hi


def augmented_lagrangian(
    G: Tensor,
    Hs: Tensor,
    theta: np.ndarray,
    r: float,
    config: IRLConfig,
    trace: Trace,
) -> tuple[np.ndarray, float, int, int, str]:
    """Drive theta_r from its start ``r`` toward 0; returns (theta, r, iterations, outer, msg).

    Each round maximises mean L_n - lam r - mu/2 r^2 over (theta, r) >= 0, then updates the
    multiplier lam += mu r and grows mu. As soon as every demonstration is negative definite
    at theta without the regulariser, the problem with theta_r = 0 has a feasible start and is
    solved directly, so the result is exactly unregularised.
    """
    ev = laplace_value_and_grad(theta, G, Hs, r)
    penalty = Penalty(lam=0.0, mu=float(ev.grad_r.mean()) / r)
    iterations, message = 0, ""
    for outer in range(1, config.al_max_outer + 1):
        scale = variable_scale(theta, G, Hs, r, free_r=True)
        theta, r, its, message = solve_bounded(
            G, Hs, theta, r, True, penalty, scale, config, outer, trace
        )
        iterations += its
        log.debug("augmented Lagrangian round %d: theta_r = %.3g", outer, r)
        if r == 0.0 or count_not_negative_definite(theta, G, Hs) == 0:
            return theta, 0.0, iterations, outer, message
        penalty.lam += penalty.mu * r
        penalty.mu *= config.al_growth
    return theta, r, iterations, config.al_max_outer, message
