"""Levine's regulariser theta_r: where it starts, and how it is driven to 0
(docs/method/irl.md).

Shapes as in :mod:`unpred.irl.likelihood`: G (N, p, D), Hs (N, p, D, D), theta (p,).

Regularisation (``IRLConfig.regularisation``):
- ``augmented_lagrangian`` (default): theta_r is the smallest value making every -H positive
  definite at the start (:func:`smallest_regulariser`: doubling, then bisection), doubled;
  then it becomes a variable of the fit driven toward 0 by an augmented Lagrangian on the
  constraint theta_r = 0 (:func:`augmented_lagrangian`). Once every demonstration is
  negative definite without it, the last solve runs with theta_r = 0 exactly. When that never
  happens, the result keeps the final theta_r > 0 and says so. With the Newton solver
  (:func:`augmented_lagrangian_newton`) a round is ``IRLConfig.al_newton_steps`` projected
  Newton steps over (theta, theta_r), warm-started, and the test for "every demonstration
  negative definite without theta_r" runs at every accepted step instead of at the end of a
  round.
- ``fixed``: theta_r stays at ``IRLConfig.theta_r`` (0 allowed when the start is feasible).
"""

from __future__ import annotations

import logging

import numpy as np
import torch
from torch import Tensor

from unpred.irl.bounded import Penalty, Trace, solve_bounded, variable_scale
from unpred.irl.likelihood import (
    LaplacePoint,
    ThetaLike,
    as_theta,
    cholesky_factor,
    combine,
    count_not_negative_definite,
    laplace_derivatives,
    laplace_value_and_grad,
)
from unpred.irl.newton import NewtonSolve, newton_solve
from unpred.irl.result import IRLConfig
from unpred.utils.errors import DataError

log = logging.getLogger(__name__)

# Newton rounds but the last: a step lowers theta_r to no less than this fraction of it, and
# the exact solve starts only where -H - theta_r I is positive definite as well (a margin of
# the current regulariser). Both keep the start of that solve away from the boundary of the
# positive-definite set: from a barely feasible point the matrix-fractional term acts as a
# barrier and Newton creeps away from it (tens of iterations on the synthetic world).
AL_THETA_R_FLOOR = 0.03
AL_FEASIBLE_MARGIN = 1.0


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
    return smallest_shift(A[~ok], rel_tol, max_doublings)


def smallest_shift(A: Tensor, rel_tol: float = 1e-3, max_doublings: int = 200) -> float:
    """Smallest r > 0 (to ``rel_tol``) making every A + r I positive definite, for A (M, D, D).

    The search of :func:`smallest_regulariser` on matrices already known not to be positive
    definite: the first of r_k = 1e-8 (mean |diagonal|) 2^k, k = 0, 1, ..., that works, then
    bisection between it and r_{k-1} on the matrices that fail at r_{k-1}. Positive
    definiteness is monotone in r, so that k is found by bisection over k (a few batched
    Cholesky factorisations instead of one per doubling; the same k as doubling one by one).
    Returns the upper end of the final bracket (> 0), so the returned value always works.
    """
    eye = torch.eye(A.shape[-1], dtype=A.dtype, device=A.device)
    scale = float(torch.diagonal(A, dim1=-2, dim2=-1).abs().mean()) or 1.0

    def shift(k: int) -> float:
        return 1e-8 * scale * 2.0**k

    def failing(r: float, B: Tensor) -> Tensor:
        return ~cholesky_factor(B + r * eye)[1]

    if bool(failing(shift(max_doublings - 1), A).any()):
        raise DataError(
            f"no theta_r up to {shift(max_doublings):g} makes every -H positive definite"
        )
    # A holds the matrices failing at r_{k_bad} (r_{-1} = 0: all of them); only those can
    # fail at a larger shift.
    k_bad, k_good = -1, max_doublings - 1
    while k_good - k_bad > 1:
        k = (k_bad + k_good) // 2
        bad = failing(shift(k), A)
        if bool(bad.any()):
            A, k_bad = A[bad], k
        else:
            k_good = k
    lo, hi = (0.0, shift(0)) if k_good == 0 else (shift(k_bad), shift(k_good))
    while hi - lo > rel_tol * hi:
        mid = 0.5 * (lo + hi)
        bad = failing(mid, A)
        if bool(bad.any()):
            A, lo = A[bad], mid
        else:
            hi = mid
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


def augmented_lagrangian_newton(
    G: Tensor, Hs: Tensor, start: LaplacePoint, config: IRLConfig, trace: Trace
) -> tuple[NewtonSolve, int, int]:
    """:func:`augmented_lagrangian` with projected Newton steps; returns (last solve,
    iterations, outer rounds).

    ``start``: the factors at (theta_0, r_0), r_0 > 0 making every A positive definite. The
    rounds, multiplier and penalty updates are those of :func:`augmented_lagrangian`, but a
    round takes ``IRLConfig.al_newton_steps`` Newton steps on its subproblem (an inexact
    augmented Lagrangian) before the multiplier moves, except the last, which runs to
    convergence; each starts from the last one's point, derivatives and log-det Hessian model
    (the penalty enters only theta_r's own second derivative). Every accepted step is tested
    for "every demonstration negative definite at theta_r = 0" (in rounds but the last with
    the margin and step floor of ``AL_FEASIBLE_MARGIN``, ``AL_THETA_R_FLOOR``): the last
    solve's ``feasible`` holds the factors there when such a theta was found, None when
    theta_r could not be driven to 0.
    """
    r = start.theta_r
    ev = laplace_derivatives(start, G, Hs, hessian="full")
    penalty = Penalty(lam=0.0, mu=float(ev.grad_r.mean()) / r)
    point, model, iterations = start, None, 0
    for outer in range(1, config.al_max_outer + 1):
        last = outer == config.al_max_outer
        solve = newton_solve(
            G, Hs, point, True, penalty, config, outer, trace,
            stop_when_feasible=True, start_ev=ev, model=model,
            max_steps=None if last else config.al_newton_steps,
            margin=0.0 if last else AL_FEASIBLE_MARGIN,
            r_floor=0.0 if last else AL_THETA_R_FLOOR,
        )  # fmt: skip
        iterations += solve.iterations
        log.debug("augmented Lagrangian round %d: theta_r = %.3g", outer, solve.theta_r)
        if solve.feasible is not None:
            return solve, iterations, outer
        penalty.lam += penalty.mu * solve.theta_r
        penalty.mu *= config.al_growth
        point, ev, model = solve.point, solve.ev, solve.model
    return solve, iterations, config.al_max_outer
