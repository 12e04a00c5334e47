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

Computation: :func:`laplace_point` forms A and its Cholesky factor chunk by chunk (one pass
over Hs) and gives L_n; :func:`laplace_derivatives` reuses that factor for the gradient and,
as asked, the Hessian's first term (a few triangular solves) or both terms (the second needs
Q_j = H_j A^-1 for all j, about 2 p D^3 flops per demonstration), in one more pass over Hs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from unpred.reward.derivatives import weighted_hessian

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
    A = weighted_hessian(-theta, Hs)
    A.diagonal(dim1=-2, dim2=-1).add_(theta_r)
    return g, A


def cholesky_factor(A: Tensor) -> tuple[Tensor, Tensor]:
    """Batched Cholesky of A (N, D, D); failed factors are replaced by I so solves stay finite.

    Returns (L (N, D, D) lower, ok (N,) bool).
    """
    L, info = torch.linalg.cholesky_ex(A)
    ok = info == 0
    if not bool(ok.all()):
        L[~ok] = torch.eye(A.shape[-1], dtype=A.dtype, device=A.device)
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
class LaplacePoint:
    """The Cholesky factors at one (theta, theta_r), shared by the value, gradient and Hessian.

    theta (p,); theta_r; g (N, D) = G^T theta; L (N, D, D) lower Cholesky factors of A (I where
    A is not positive definite); ok (N,) where A is positive definite; a (N, D) = A^-1 g;
    value (N,) L_n (-inf where not ok).
    """

    theta: Tensor
    theta_r: float
    g: Tensor
    L: Tensor
    ok: Tensor
    a: Tensor
    value: Tensor

    @property
    def all_ok(self) -> bool:
        return bool(self.ok.all())

    @property
    def total(self) -> float:
        """sum_n L_n (-inf when some A is not positive definite)."""
        return float(self.value.sum())

    def scaled(self, c: float) -> LaplacePoint:
        """The point at c theta (c > 0, theta_r = 0) without a new factorisation.

        g and A scale by c, so L by sqrt(c), a is unchanged and L_n changes by
        -(c - 1)/2 g^T a + D/2 log c.
        """
        assert c > 0 and self.theta_r == 0.0, "exact scaling needs c > 0 and theta_r = 0"
        d = self.g.shape[-1]
        q = (self.g * self.a).sum(-1)
        value = self.value - 0.5 * (c - 1.0) * q + 0.5 * d * math.log(c)
        return LaplacePoint(
            theta=self.theta * c,
            theta_r=0.0,
            g=self.g * c,
            L=self.L * math.sqrt(c),
            ok=self.ok,
            a=self.a,
            value=torch.where(self.ok, value, self.value),
        )


def default_chunk(device: torch.device, cpu: int) -> int:
    """Demonstrations per chunk of a pass over Hs: ``cpu`` on the CPU, where a chunk's matrices
    should stay in cache; 64 on an accelerator, where fewer, larger kernels are faster."""
    return cpu if device.type == "cpu" else 64


def laplace_point(
    theta: ThetaLike, G: Tensor, Hs: Tensor, theta_r: float = 0.0, chunk: int | None = None
) -> LaplacePoint:
    """Factorise A at (theta, theta_r) and evaluate L_n: one pass over Hs, one batched Cholesky.

    G (N, p, D), Hs (N, p, D, D). A is formed and factorised ``chunk`` demonstrations at a
    time, while it is in cache. The gradient and Hessian at the same point reuse the factors
    (:func:`laplace_derivatives`); a line search needs only this.
    """
    theta = as_theta(theta, G)
    n, p, d = G.shape
    chunk = chunk or default_chunk(G.device, 8)
    g = torch.einsum("p,npd->nd", theta, G)
    L = torch.empty(n, d, d, dtype=G.dtype, device=G.device)
    info = torch.empty(n, dtype=torch.int32, device=G.device)
    for start in range(0, n, chunk):
        sl = slice(start, start + chunk)
        A = weighted_hessian(-theta, Hs[sl])
        A.diagonal(dim1=-2, dim2=-1).add_(theta_r)
        torch.linalg.cholesky_ex(A, out=(L[sl], info[sl]))
    ok = info == 0
    if not bool(ok.all()):
        L[~ok] = torch.eye(d, dtype=G.dtype, device=G.device)
    y, a = cholesky_solve(L, g)
    logdet = 2.0 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
    value = -0.5 * (y * y).sum(-1) + 0.5 * logdet - 0.5 * d * LOG_2PI
    value = torch.where(ok, value, torch.full_like(value, -math.inf))
    return LaplacePoint(theta, float(theta_r), g, L, ok, a, value)


HESSIAN_PARTS = ("none", "fractional", "full")


@dataclass
class LaplaceEval:
    """Per-demonstration likelihood and its closed-form gradient at one (theta, theta_r).

    value: (N,) L_n (-inf where not negative definite); grad: (N, p) dL_n/dtheta;
    grad_r: (N,) dL_n/dtheta_r; ok: (N,) True where A is positive definite (value, grad and
    grad_r are 0-gradient placeholders elsewhere); newton_step: (N,) |A^-1 g|, the distance
    in action units from each demonstration to the optimum of its local quadratic model
    (scale-free in theta). The Hessian of sum_n L_n in (theta, theta_r), (p+1, p+1) over the
    demonstrations where ok, last row/column theta_r, in its two terms when asked for (else
    None): hessian_fractional = -sum_n c_i^T A^-1 c_j (cheap), hessian_logdet =
    -1/2 sum_n tr(A^-1 B_i A^-1 B_j) (about 2 p D^3 flops per demonstration), and
    grad_logdet (p+1,), the gradient of the log-det part 1/2 sum_n log|A| whose Hessian that
    second term is (for secant updates of it).
    """

    value: Tensor
    grad: Tensor
    grad_r: Tensor
    ok: Tensor
    newton_step: Tensor
    hessian_fractional: Tensor | None = None
    hessian_logdet: Tensor | None = None
    grad_logdet: Tensor | None = None

    @property
    def all_ok(self) -> bool:
        return bool(self.ok.all())

    @property
    def hessian(self) -> Tensor | None:
        """(p+1, p+1) the full Hessian, when both terms were computed."""
        if self.hessian_fractional is None or self.hessian_logdet is None:
            return None
        return self.hessian_fractional + self.hessian_logdet


def laplace_derivatives(
    point: LaplacePoint,
    G: Tensor,
    Hs: Tensor,
    hessian: str = "full",
    chunk: int | None = None,
) -> LaplaceEval:
    """Gradient (and Hessian) of L_n at ``point`` from its Cholesky factors (module docstring).

    ``hessian``: "none", "fractional" (the first, cheap term only) or "full". One more pass
    over Hs, ``chunk`` demonstrations at a time, so that a chunk's Hs and temporaries stay in
    cache between their uses. Per demonstration: S = A^-1 from the factor; for the full
    Hessian, Q_j = H_j S for all j in one (pD, D) x (D, D) product, which gives tr(S H_j) =
    tr Q_j for the gradient, tr(S H_i S H_j) = <Q_i, Q_j^T> for the Hessian and H_j a = Q_j g;
    otherwise <H_j, S + a a^T> in one product and H_j a in another.
    """
    assert hessian in HESSIAN_PARTS, f"hessian must be one of {HESSIAN_PARTS}, got {hessian!r}"
    n, p, d = G.shape
    chunk = chunk or default_chunk(G.device, 4)
    like = dict(dtype=G.dtype, device=G.device)
    grad = torch.empty(n, p, **like)
    grad_r = torch.empty(n, **like)
    fractional = torch.zeros(p + 1, p + 1, **like) if hessian != "none" else None
    logdet = torch.zeros(p + 1, p + 1, **like) if hessian == "full" else None
    grad_logdet = torch.zeros(p + 1, **like) if hessian != "none" else None
    for start in range(0, n, chunk):
        sl = slice(start, start + chunk)
        Gc, Hc, L, g, a = G[sl], Hs[sl], point.L[sl], point.g[sl], point.a[sl]
        m = Gc.shape[0]
        S = torch.cholesky_inverse(L)  # symmetric, stored column-major: S.mT is contiguous
        St = S.mT
        trace_inv = torch.diagonal(St, dim1=-2, dim2=-1).sum(-1)
        grad_r[sl] = 0.5 * ((a * a).sum(-1) + trace_inv)
        Ga = torch.einsum("npd,nd->np", Gc, a)
        Hf = Hc.reshape(m, p * d, d)
        if hessian == "full":
            Q = (Hf @ St).reshape(m, p, d, d)  # Q_j = H_j S
            Ha = (Q.reshape(m, p * d, d) @ g.unsqueeze(-1)).reshape(m, p, d)  # H_j a = Q_j g
            tr_SH = torch.diagonal(Q, dim1=-2, dim2=-1).sum(-1)
        elif hessian != "none":
            # <H_j, S> as (m, 1, D*D) x (m, D*D, p); the (m, p, D*D) x (m, D*D, 1) form is a
            # slow batched matrix-vector product on CPU.
            tr_SH = (St.reshape(m, 1, d * d) @ Hc.reshape(m, p, d * d).mT).squeeze(1)
            Ha = (Hf @ a.unsqueeze(-1)).reshape(m, p, d)
        else:
            Sa = St.baddbmm(a.unsqueeze(-1), a.unsqueeze(-2))  # <H_j, S + a a^T> at once
            contraction = (Sa.reshape(m, 1, d * d) @ Hc.reshape(m, p, d * d).mT).squeeze(1)
            grad[sl] = -Ga - 0.5 * contraction
            continue
        grad[sl] = -Ga - 0.5 * ((Ha * a.unsqueeze(1)).sum(-1) + tr_SH)
        okf = point.ok[sl].to(G.dtype)
        grad_logdet[:p] -= 0.5 * (okf @ tr_SH)
        grad_logdet[p] += 0.5 * float(okf @ trace_inv)
        # c_j = G_j + H_j a, c_r = -a; c^T A^-1 c = |L^-1 c|^2.
        C = torch.cat([Gc + Ha, -a.unsqueeze(1)], dim=1)  # (m, p+1, D)
        W = torch.linalg.solve_triangular(L, C.mT, upper=False) * okf[:, None, None]
        fractional -= torch.einsum("ndi,ndj->ij", W, W)
        if hessian != "full":
            continue
        # 1/2 tr(S B_i S B_j) with B_j = -H_j, B_r = I.
        Qf = Q.reshape(m, p, d * d)
        Qt = Q.mT.contiguous().reshape(m, p, d * d)
        logdet[:p, :p] -= 0.5 * torch.einsum("n,nij->ij", okf, Qf @ Qt.mT)
        fr = 0.5 * (okf @ (Qf @ St.reshape(m, d * d, 1)).squeeze(-1))  # -1/2 tr(S B_j S)
        logdet[:p, p] += fr
        logdet[p, :p] += fr
        logdet[p, p] -= 0.5 * float(okf @ (St * St).sum((-2, -1)))
    okf = point.ok.to(G.dtype)
    return LaplaceEval(
        value=point.value,
        grad=grad * okf[:, None],
        grad_r=grad_r * okf,
        ok=point.ok,
        newton_step=torch.linalg.vector_norm(point.a, dim=-1) * okf,
        hessian_fractional=fractional,
        hessian_logdet=logdet,
        grad_logdet=grad_logdet,
    )


def laplace_value_and_grad(
    theta: ThetaLike, G: Tensor, Hs: Tensor, theta_r: float = 0.0
) -> LaplaceEval:
    """L_n and its gradient in theta and theta_r in closed form (module docstring).

    Cost: one batched Cholesky, two triangular solves, one Cholesky inverse and two passes
    over Hs (one to form H, one to contract it with A^-1 + a a^T).
    """
    return laplace_derivatives(laplace_point(theta, G, Hs, theta_r), G, Hs, hessian="none")


def laplace_hessian(
    theta: ThetaLike, G: Tensor, Hs: Tensor, theta_r: float = 0.0, chunk: int | None = None
) -> Tensor:
    """Hessian of sum_n L_n in (theta, theta_r): (p+1, p+1), last row/column theta_r.

    Negative semidefinite; minus it is the observed information. Demonstrations whose A is
    not positive definite are left out (their likelihood is not defined). Runs over ``chunk``
    demonstrations at a time to bound the (chunk, p, D, D) temporaries.
    """
    point = laplace_point(theta, G, Hs, theta_r)
    hessian = laplace_derivatives(point, G, Hs, hessian="full", chunk=chunk).hessian
    assert hessian is not None
    return hessian


def best_scale(direction: ThetaLike, G: Tensor, Hs: Tensor) -> float:
    """argmax_c sum_n L_n(c direction) over the demonstrations negative definite there.

    Closed form with theta_r = 0: c = N D / sum_n q_n, q_n = g^T A^-1 g at the direction.
    """
    return best_scale_at(laplace_point(direction, G, Hs))


def best_scale_at(point: LaplacePoint) -> float:
    """:func:`best_scale` from the factors at the direction (theta_r = 0); 1 when undefined."""
    q = float(((point.g * point.a).sum(-1) * point.ok).sum())
    n_ok = int(point.ok.sum())
    if q <= 0 or n_ok == 0:
        return 1.0
    return n_ok * point.g.shape[-1] / q
