"""The Laplace log-likelihood of demonstrations at the planner's optimum, its gradient by the
implicit function theorem and its Fisher information (docs/method/optimum.md).

Notation
- N demonstrations, p features, D = 2K flattened actions (as in :mod:`unpred.reward.derivatives`).
- theta (p,) >= 0; R(u) = theta^T F(u); u* (N, D) the planner's optimum of each scenario under
  theta (g(u*, theta) = sum_j theta_j grad F_j(u*) = 0); u_n (N, D) the demonstrations.
- G (N, p, D), Hs (N, p, D, D): per-feature gradients and Hessians of F **at u***.
- A = -sum_j theta_j H_j(u*) (N, D, D), positive definite at a strict maximum; e = u_n - u*.
- s_k = du*/dtheta_k = A^-1 G_k (N, p, D): differentiate g(u*(theta), theta) = 0.
- T_k = D_u H_R(u*)[s_k] (N, p, D, D): the derivative of the reward's Hessian along s_k
  (:func:`unpred.reward.hessian_derivative.hessian_directional_derivatives`).
- dA_k = dA/dtheta_k = -H_k(u*) - T_k: theta moves A directly and through u*.

Per-demonstration log-likelihood: the density of u_n under N(u*, A^-1), the Laplace
approximation of the max-ent density expanded at its mode (exact for a reward quadratic in u):

    L_n = -1/2 e^T A e + 1/2 log|A| - D/2 log 2 pi

Gradient (de/dtheta_k = -s_k, and s_k^T A e = G_k . e):

    dL_n/dtheta_k = G_k . e + 1/2 tr((A^-1 - e e^T) dA_k)

The third derivatives enter the gradient only as tr(M T_k) with M = A^-1 - e e^T, and
T_k = D_u H_R[s_k] is linear in s_k, so tr(M T_k) = c . s_k with c = grad_u tr(M H_R(u)), one
reverse pass (:func:`optimum_score`; the Fisher information below needs every T_k).

Fisher information (the covariance of the score under e ~ N(0, A^-1); positive semidefinite):

    I_n,jk = G_j . s_k + 1/2 tr(A^-1 dA_j A^-1 dA_k)

Scale: u* does not depend on the scale of theta, so along a ray c theta only A = c A_1 changes
and L_n(c) = -c/2 q_n + D/2 log c + const with q_n = e^T A e: the best scale is
c = N D / sum_n q_n (:func:`best_scale`), with no re-planning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from unpred.irl.likelihood import LOG_2PI, cholesky_factor
from unpred.planning.continuation import optimum_sensitivities
from unpred.reward.derivatives import weighted_hessian

__all__ = [
    "OptimumEval",
    "Sensitivity",
    "best_scale",
    "curvature_at_optimum",
    "gaussian_terms",
    "optimum_log_likelihood",
    "optimum_score",
    "optimum_value_and_grad",
    "score_weights",
    "sensitivities",
]


def curvature_at_optimum(theta: Tensor, Hs: Tensor) -> Tensor:
    """A = -sum_j theta_j H_j (N, D, D) from Hs (N, p, D, D) and theta (p,)."""
    p = Hs.shape[1]
    assert theta.shape == (p,), f"theta must be ({p},), got {tuple(theta.shape)}"
    return weighted_hessian(-theta, Hs)


def gaussian_terms(chol: Tensor, residual: Tensor) -> tuple[Tensor, Tensor]:
    """(q = e^T A e (N,), log|A| (N,)) from the lower Cholesky factor (N, D, D) of A and e
    (N, D); L_n = -q / 2 + log|A| / 2 - D/2 log 2 pi."""
    y = (chol.mT @ residual.unsqueeze(-1)).squeeze(-1)  # e^T A e = |L^T e|^2
    logdet = 2.0 * torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
    return (y * y).sum(-1), logdet


def _log_likelihood(chol: Tensor, ok: Tensor, residual: Tensor) -> tuple[Tensor, Tensor]:
    """(L_n (N,), q_n (N,)); -inf where not ok."""
    q, logdet = gaussian_terms(chol, residual)
    value = -0.5 * q + 0.5 * logdet - 0.5 * residual.shape[-1] * LOG_2PI
    return torch.where(ok, value, torch.full_like(value, -math.inf)), q


def optimum_log_likelihood(theta: Tensor, residual: Tensor, Hs: Tensor) -> Tensor:
    """L_n (N,) for e = u_n - u* (N, D) and Hs (N, p, D, D) at u*; -inf where A is not
    positive definite (u* is not a strict maximum there)."""
    chol, ok = cholesky_factor(curvature_at_optimum(theta, Hs))
    return _log_likelihood(chol, ok, residual)[0]


def best_scale(q: Tensor, used: Tensor, d: int) -> float:
    """argmax_c sum_n L_n(c theta) over the ``used`` (N,) bool demonstrations, from their
    q_n = e^T A e (N,) at theta and D = d: c = n_used D / sum q_n (1 when undefined)."""
    total = float(q[used].sum())
    if total <= 0 or not bool(used.any()):
        return 1.0
    return int(used.sum()) * d / total


@dataclass
class Sensitivity:
    """chol: (N, D, D) lower Cholesky factor of A (I where A is not positive definite);
    ok: (N,) A positive definite; s: (N, p, D) du*/dtheta = A^-1 G_k (0 where not ok)."""

    chol: Tensor
    ok: Tensor
    s: Tensor


def sensitivities(theta: Tensor, G: Tensor, Hs: Tensor) -> Sensitivity:
    """The Cholesky factor of A and s_k = A^-1 G_k at u*, for G (N, p, D), Hs (N, p, D, D)."""
    chol, ok, s = optimum_sensitivities(theta, G, Hs)
    return Sensitivity(chol=chol, ok=ok, s=s)


@dataclass
class OptimumEval:
    """Per-demonstration likelihood at the optimum and its derivatives at one theta.

    value: (N,) L_n (-inf where not ok); grad: (N, p) dL_n/dtheta (the score); fisher:
    (N, p, p) I_n (None unless asked for); ok: (N,) A positive definite; q: (N,) e^T A e.
    Rows that are not ok have zero grad and fisher.
    """

    value: Tensor
    grad: Tensor
    fisher: Tensor | None
    ok: Tensor
    q: Tensor


def optimum_value_and_grad(
    theta: Tensor,
    residual: Tensor,
    G: Tensor,
    Hs: Tensor,
    T: Tensor,
    sensitivity: Sensitivity | None = None,
    fisher: bool = True,
) -> OptimumEval:
    """L_n, its gradient and (optionally) its Fisher information (module docstring).

    Args:
        theta: (p,) weights; residual: (N, D) e = u_n - u*.
        G: (N, p, D), Hs: (N, p, D, D) at u*; T: (N, p, D, D), T_k = D_u H_R(u*)[s_k] with
            s_k from ``sensitivity`` (computed from G and Hs when not given).
        fisher: also return the per-demonstration Fisher information (p triangular solves
            with D right-hand sides per demonstration).
    """
    n, p, d = G.shape
    assert residual.shape == (n, d), f"residual {tuple(residual.shape)} != {(n, d)}"
    assert T.shape == Hs.shape, f"T {tuple(T.shape)} != Hs {tuple(Hs.shape)}"
    sens = sensitivity or sensitivities(theta, G, Hs)
    chol, ok = sens.chol, sens.ok
    value, q = _log_likelihood(chol, ok, residual)
    dA = -(Hs + T)  # (N, p, D, D)
    inverse = torch.cholesky_inverse(chol)
    # tr((A^-1 - e e^T) dA_k) = <A^-1, dA_k> - e^T dA_k e
    trace = torch.einsum("nij,npij->np", inverse, dA)
    quad = torch.einsum("ni,npij,nj->np", residual, dA, residual)
    grad = torch.einsum("npd,nd->np", G, residual) + 0.5 * (trace - quad)
    okf = ok.to(grad.dtype)
    info = None
    if fisher:
        lower = chol[:, None]
        half = torch.linalg.solve_triangular(lower, dA, upper=False)  # L^-1 dA_j
        sym = torch.linalg.solve_triangular(lower, half.mT, upper=False)  # L^-1 dA_j L^-T
        info = torch.einsum("npd,nqd->npq", G, sens.s) + 0.5 * torch.einsum(
            "npij,nqij->npq", sym, sym
        )
        info = 0.5 * (info + info.mT) * okf[:, None, None]
    return OptimumEval(value=value, grad=grad * okf[:, None], fisher=info, ok=ok, q=q * okf)


def score_weights(sensitivity: Sensitivity, residual: Tensor) -> Tensor:
    """M = A^-1 - e e^T (N, D, D), the matrix the score contracts dA_k with, from the
    Cholesky factor of A and e (N, D); zero where A is not positive definite."""
    inverse = torch.cholesky_inverse(sensitivity.chol)
    weights = inverse - residual[:, :, None] * residual[:, None, :]
    return weights * sensitivity.ok.to(weights.dtype)[:, None, None]


def optimum_score(
    residual: Tensor,
    G: Tensor,
    Hs: Tensor,
    sensitivity: Sensitivity,
    weights: Tensor,
    contraction: Tensor,
) -> Tensor:
    """dL_n/dtheta (N, p) without the third derivatives themselves.

    Args:
        residual: (N, D) e; G (N, p, D) and Hs (N, p, D, D) at u*; ``sensitivity`` its s_k;
        weights: (N, D, D) M = A^-1 - e e^T (:func:`score_weights`); contraction: (N, D)
        c = grad_u tr(M H_R(u)) at u*
        (:func:`unpred.reward.hessian_derivative.hessian_contraction_gradient`).

    dL_n/dtheta_k = G_k . e + 1/2 tr(M dA_k) with dA_k = -H_k - T_k and tr(M T_k) = c . s_k:
    the same as :func:`optimum_value_and_grad` (tested), zero where A is not positive definite.
    """
    trace_h = torch.einsum("nij,npij->np", weights, Hs)
    trace_t = torch.einsum("nd,npd->np", contraction, sensitivity.s)
    score = torch.einsum("npd,nd->np", G, residual) - 0.5 * (trace_h + trace_t)
    return score * sensitivity.ok.to(score.dtype)[:, None]
