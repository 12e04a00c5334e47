"""The Laplace log-likelihood of demonstrations, its gradient and Hessian in theta
(Levine & Koltun 2012; docs/method/irl.md).

Notation
- N demonstrations, p reward features, D = 2K flattened actions of one demonstration.
- G: (N, p, D) gradient of demonstration n's summed (normalised) feature j wrt its actions;
  Hs: (N, p, D, D) the matching Hessians. Both float64, computed once per demonstration and
  hyperparameter setting.
- theta: (p,) feature weights, theta >= 0. The reward is linear in theta, so
  g = sum_j theta_j G_j (N, D) and H = sum_j theta_j H_j (N, D, D).
- theta_r >= 0: Levine's regulariser, H -> H - theta_r I.
- A = -H + theta_r I (N, D, D) must be positive definite; a = A^-1 g (N, D).

Per-demonstration log-likelihood (the Laplace approximation of the max-ent density of the
demonstrated actions, exact when the reward is quadratic in the actions):

    L_n = 1/2 g^T H^-1 g + 1/2 log|-H| - D/2 log 2 pi
        = -1/2 g^T a + 1/2 log|A| - D/2 log 2 pi,    log|A| = 2 sum log diag chol(A)

Gradient (dA/dtheta_j = -H_j, dA/dtheta_r = I, dg/dtheta_j = G_j):

    dL/dtheta_j = -G_j . a - 1/2 a^T H_j a - 1/2 tr(A^-1 H_j) = -G_j . a - 1/2 <H_j, A^-1 + a a^T>
    dL/dtheta_r = 1/2 (|a|^2 + tr A^-1)

Hessian in (theta, theta_r), with B_j = -H_j, B_r = I, G_r = 0 and c_j = G_j - B_j a:

    d2L/dtheta_i dtheta_j = -c_i^T A^-1 c_j - 1/2 tr(A^-1 B_i A^-1 B_j)

Both terms are minus a Gram matrix, so sum_n L_n is concave in (theta, theta_r) on the convex
set where every A is positive definite, and tends to -inf at its boundary: the maximiser over
theta >= 0 is unique when it exists. The scale of theta is fixed by the data: along a ray
c theta, L_n(c theta) = -c/2 q_n + D/2 log c + const with q_n = g^T a at theta (theta_r = 0),
so the best scale is c = N D / sum_n q_n (:func:`best_scale`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

LOG_2PI = math.log(2.0 * math.pi)

ThetaLike = Tensor | np.ndarray | Sequence[float]


def as_theta(theta: ThetaLike, like: Tensor) -> Tensor:
    """theta as a flat (p,) tensor of ``like``'s dtype and device."""
    return torch.as_tensor(theta, dtype=like.dtype, device=like.device).reshape(-1)


def combine(
    theta: Tensor, G: Tensor, Hs: Tensor, theta_r: float | Tensor = 0.0
) -> tuple[Tensor, Tensor]:
    """g = G^T theta (N, D) and A = -(sum_j theta_j H_j) + theta_r I (N, D, D)."""
    n, p, d = G.shape
    assert theta.shape == (p,), f"theta must be ({p},), got {tuple(theta.shape)}"
    assert Hs.shape == (n, p, d, d), f"Hs must be {(n, p, d, d)}, got {tuple(Hs.shape)}"
    g = torch.einsum("p,npd->nd", theta, G)
    # (p,) x (N, p, D*D): one vector-matrix product per demonstration, reading Hs in order
    # (the transposed product is several times slower on CPU).
    A = ((-theta) @ Hs.reshape(n, p, d * d)).reshape(n, d, d)
    A.diagonal(dim1=-2, dim2=-1).add_(theta_r)
    return g, A


def cholesky_factor(A: Tensor) -> tuple[Tensor, Tensor]:
    """Batched Cholesky of A (N, D, D); failed factors are replaced by I so solves stay finite.

    Returns (L (N, D, D) lower, ok (N,) bool).
    """
    L, info = torch.linalg.cholesky_ex(A)
    ok = info == 0
    if not bool(ok.all()):
        eye = torch.eye(A.shape[-1], dtype=A.dtype, device=A.device)
        L = torch.where(ok[:, None, None], L, eye)
    return L, ok


def cholesky_solve(L: Tensor, g: Tensor) -> tuple[Tensor, Tensor]:
    """y = L^-1 g and a = A^-1 g = L^-T y, for g (N, D); returns (y, a), both (N, D)."""
    y = torch.linalg.solve_triangular(L, g.unsqueeze(-1), upper=False)
    a = torch.linalg.solve_triangular(L.mT, y, upper=True)
    return y.squeeze(-1), a.squeeze(-1)


def count_not_negative_definite(theta: ThetaLike, G: Tensor, Hs: Tensor) -> int:
    """How many demonstrations have an H at theta (theta_r = 0) that is not negative definite."""
    _, A = combine(as_theta(theta, G), G, Hs)
    return int((~cholesky_factor(A)[1]).sum())


def laplace_log_likelihood(
    theta: ThetaLike, G: Tensor, Hs: Tensor, theta_r: float | Tensor = 0.0
) -> Tensor:
    """Laplace log-likelihood of each demonstration, differentiable by autograd.

    Args:
        theta: (p,) weights.
        G: (N, p, D) per-feature gradients; Hs: (N, p, D, D) per-feature Hessians.
        theta_r: regulariser, H -> H - theta_r I (a float or a 0-d tensor).

    Returns:
        (N,) L_n; -inf where H - theta_r I is not negative definite (the approximation is not
        defined there: count those with ``torch.isinf``).
    """
    theta = theta if isinstance(theta, Tensor) else as_theta(theta, G)
    g, A = combine(theta, G, Hs, theta_r)
    L, ok = cholesky_factor(A)
    y, _ = cholesky_solve(L, g)
    logdet = 2.0 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
    value = -0.5 * (y * y).sum(-1) + 0.5 * logdet - 0.5 * G.shape[-1] * LOG_2PI
    return torch.where(ok, value, torch.full_like(value, -math.inf))


@dataclass
class LaplaceEval:
    """Per-demonstration likelihood and its closed-form gradient at one (theta, theta_r).

    value: (N,) L_n (-inf where not negative definite); grad: (N, p) dL_n/dtheta;
    grad_r: (N,) dL_n/dtheta_r; ok: (N,) True where A is positive definite (value, grad and
    grad_r are 0-gradient placeholders elsewhere); newton_step: (N,) |A^-1 g|, the distance
    in action units from each demonstration to the optimum of its local quadratic model
    (scale-free in theta).
    """

    value: Tensor
    grad: Tensor
    grad_r: Tensor
    ok: Tensor
    newton_step: Tensor

    @property
    def all_ok(self) -> bool:
        return bool(self.ok.all())


def laplace_value_and_grad(
    theta: ThetaLike, G: Tensor, Hs: Tensor, theta_r: float = 0.0
) -> LaplaceEval:
    """L_n and its gradient in theta and theta_r in closed form (module docstring).

    Cost: one batched Cholesky, two triangular solves, one Cholesky inverse and two passes
    over Hs (one to form H, one to contract it with A^-1 + a a^T).
    """
    theta = as_theta(theta, G)
    n, p, d = G.shape
    g, A = combine(theta, G, Hs, theta_r)
    L, ok = cholesky_factor(A)
    y, a = cholesky_solve(L, g)
    logdet = 2.0 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
    value = -0.5 * (y * y).sum(-1) + 0.5 * logdet - 0.5 * d * LOG_2PI
    S = torch.cholesky_inverse(L)
    trace_inv = torch.diagonal(S, dim1=-2, dim2=-1).sum(-1)
    S.baddbmm_(a.unsqueeze(-1), a.unsqueeze(-2))  # A^-1 + a a^T
    # <H_j, S> for all j as (N, 1, D*D) x (N, D*D, p); the (N, p, D*D) x (N, D*D, 1) form is
    # a slow batched matrix-vector product on CPU.
    # S is symmetric and stored column-major: its transpose is the same matrix, contiguous.
    contraction = (S.mT.reshape(n, 1, d * d) @ Hs.reshape(n, p, d * d).mT).squeeze(1)
    grad = -torch.einsum("npd,nd->np", G, a) - 0.5 * contraction
    grad_r = 0.5 * ((a * a).sum(-1) + trace_inv)
    okf = ok.to(value.dtype)
    return LaplaceEval(
        value=torch.where(ok, value, torch.full_like(value, -math.inf)),
        grad=grad * okf[:, None],
        grad_r=grad_r * okf,
        ok=ok,
        newton_step=torch.linalg.vector_norm(a, dim=-1) * okf,
    )


def laplace_hessian(
    theta: ThetaLike, G: Tensor, Hs: Tensor, theta_r: float = 0.0, chunk: int = 32
) -> Tensor:
    """Hessian of sum_n L_n in (theta, theta_r): (p+1, p+1), last row/column theta_r.

    Negative semidefinite; minus it is the observed information. Demonstrations whose A is
    not positive definite are left out (their likelihood is not defined). Runs over ``chunk``
    demonstrations at a time to bound the (chunk, p+1, D, D) temporaries.
    """
    theta = as_theta(theta, G)
    n, p, d = G.shape
    out = torch.zeros(p + 1, p + 1, dtype=G.dtype, device=G.device)
    eye = torch.eye(d, dtype=G.dtype, device=G.device)
    for start in range(0, n, chunk):
        Gc, Hc = G[start : start + chunk], Hs[start : start + chunk]
        g, A = combine(theta, Gc, Hc, theta_r)
        L, ok = cholesky_factor(A)
        if not bool(ok.any()):
            continue
        Gc, Hc, L, g = Gc[ok], Hc[ok], L[ok], g[ok]
        _, a = cholesky_solve(L, g)
        # c_j = G_j - B_j a = G_j + H_j a; for theta_r, c_r = -a.
        c = torch.cat([Gc + (Hc @ a[:, None, :, None]).squeeze(-1), -a[:, None]], dim=1)
        W = torch.linalg.solve_triangular(L, c.mT, upper=False)  # (n, D, p+1)
        out -= torch.einsum("ndi,ndj->ij", W, W)
        B = torch.cat([-Hc, eye.expand(len(Hc), 1, d, d)], dim=1)  # (n, p+1, D, D)
        Lb = L[:, None]
        X = torch.linalg.solve_triangular(Lb, B, upper=False)  # L^-1 B_j
        M = torch.linalg.solve_triangular(Lb, X.mT, upper=False)  # L^-1 B_j L^-T, symmetric
        out -= 0.5 * torch.einsum("nikl,njkl->ij", M, M)
    return out


def best_scale(direction: ThetaLike, G: Tensor, Hs: Tensor) -> float:
    """argmax_c sum_n L_n(c direction) over the demonstrations negative definite there.

    Closed form with theta_r = 0: c = N D / sum_n q_n, q_n = g^T A^-1 g at the direction.
    """
    theta = as_theta(direction, G)
    g, A = combine(theta, G, Hs)
    L, ok = cholesky_factor(A)
    y, _ = cholesky_solve(L, g)
    q = float(((y * y).sum(-1) * ok).sum())
    n_ok = int(ok.sum())
    if q <= 0 or n_ok == 0:
        return 1.0
    return n_ok * G.shape[-1] / q
