"""Maximum-entropy IRL with the Laplace approximation (Levine & Koltun 2012; SPEC 6).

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
so the best scale is c = N D / sum_n q_n. Demonstrations that are exactly optimal for some
theta (g = 0 for all of them) make the likelihood grow without bound in that direction;
:func:`fit_irl` reports that case instead of returning a huge theta.

Optimiser: scipy L-BFGS-B with bounds rather than the paper's SLSQP: it keeps every iterate
inside the box (theta >= 0 holds exactly, by projection; SLSQP may evaluate slightly outside
it), stops on a projected-gradient test, the KKT condition we report, and needs only the
closed-form gradient. It starts at the best scale along ``IRLConfig.theta_init`` (closed
form, above), in variables scaled by 1 / sqrt(diagonal of the information). Where a trial
point leaves the positive-definite domain the objective returns a finite value worse than
any seen so far (it never sees an infinity, which makes L-BFGS-B report false convergence),
so its line search backs off. A few projected Newton steps with the exact Hessian finish the
job where L-BFGS-B stops on a flat objective before the KKT residual is small (near-collinear
features); the same Hessian gives the standard errors.

Exactly optimal demonstrations are caught twice: before the fit, a direction theta >= 0 with
G_n theta = 0 for every n (searched on the simplex); after it, an RMS Newton step |A^-1 g|
(scale-free, in action units) below ``IRLConfig.optimal_step_tol``.

Regularisation (``IRLConfig.regularisation``):
- ``augmented_lagrangian`` (default): theta_r is the smallest value making every -H positive
  definite at the start (doubling, then bisection), doubled; then it becomes a variable of the
  fit driven toward 0 by an augmented Lagrangian on the constraint theta_r = 0. Once every
  demonstration is negative definite without it, the last solve runs with theta_r = 0 exactly.
  When that never happens, the result keeps the final theta_r > 0 and says so.
- ``fixed``: theta_r stays at ``IRLConfig.theta_r`` (0 allowed when the start is feasible).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import scipy.optimize
import torch
from torch import Tensor

from unpred.utils.devices import known_keys
from unpred.utils.errors import ConfigError, DataError

log = logging.getLogger(__name__)

REGULARISATIONS = ("augmented_lagrangian", "fixed")
LOG_2PI = math.log(2.0 * math.pi)

ThetaLike = Tensor | np.ndarray | Sequence[float]


# --------------------------------------------------------------------------------------------
# Likelihood, gradient and Hessian in theta
# --------------------------------------------------------------------------------------------


def _as_theta(theta: ThetaLike, like: Tensor) -> Tensor:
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


def _factor(A: Tensor) -> tuple[Tensor, Tensor]:
    """Batched Cholesky of A (N, D, D); failed factors are replaced by I so solves stay finite.

    Returns (L (N, D, D) lower, ok (N,) bool).
    """
    L, info = torch.linalg.cholesky_ex(A)
    ok = info == 0
    if not bool(ok.all()):
        eye = torch.eye(A.shape[-1], dtype=A.dtype, device=A.device)
        L = torch.where(ok[:, None, None], L, eye)
    return L, ok


def _solve(L: Tensor, g: Tensor) -> tuple[Tensor, Tensor]:
    """y = L^-1 g and a = A^-1 g = L^-T y, for g (N, D); returns (y, a), both (N, D)."""
    y = torch.linalg.solve_triangular(L, g.unsqueeze(-1), upper=False)
    a = torch.linalg.solve_triangular(L.mT, y, upper=True)
    return y.squeeze(-1), a.squeeze(-1)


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
    theta = theta if isinstance(theta, Tensor) else _as_theta(theta, G)
    g, A = combine(theta, G, Hs, theta_r)
    L, ok = _factor(A)
    y, _ = _solve(L, g)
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
    theta = _as_theta(theta, G)
    n, p, d = G.shape
    g, A = combine(theta, G, Hs, theta_r)
    L, ok = _factor(A)
    y, a = _solve(L, g)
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
    theta = _as_theta(theta, G)
    n, p, d = G.shape
    out = torch.zeros(p + 1, p + 1, dtype=G.dtype, device=G.device)
    eye = torch.eye(d, dtype=G.dtype, device=G.device)
    for start in range(0, n, chunk):
        Gc, Hc = G[start : start + chunk], Hs[start : start + chunk]
        g, A = combine(theta, Gc, Hc, theta_r)
        L, ok = _factor(A)
        if not bool(ok.any()):
            continue
        Gc, Hc, L, g = Gc[ok], Hc[ok], L[ok], g[ok]
        _, a = _solve(L, g)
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


def smallest_regulariser(
    theta: ThetaLike, G: Tensor, Hs: Tensor, rel_tol: float = 1e-3, max_doublings: int = 200
) -> float:
    """Smallest theta_r >= 0 making every -H + theta_r I positive definite (to ``rel_tol``).

    Doubling from a small fraction of the matrices' scale until every Cholesky succeeds, then
    bisection. Only the demonstrations that still fail are refactored (positive definiteness
    is monotone in theta_r). Returns the upper end of the final bracket, so the returned value
    always works.
    """
    theta = _as_theta(theta, G)
    _, A = combine(theta, G, Hs)
    _, ok = _factor(A)
    if bool(ok.all()):
        return 0.0
    A = A[~ok]
    eye = torch.eye(A.shape[-1], dtype=A.dtype, device=A.device)
    scale = float(torch.diagonal(A, dim1=-2, dim2=-1).abs().mean()) or 1.0
    lo, hi = 0.0, 1e-8 * scale
    for _ in range(max_doublings):
        _, ok = _factor(A + hi * eye)
        if bool(ok.all()):
            break
        A, lo, hi = A[~ok], hi, 2.0 * hi
    else:
        raise DataError(f"no theta_r up to {hi:g} makes every -H positive definite")
    while hi - lo > rel_tol * hi:
        mid = 0.5 * (lo + hi)
        _, ok = _factor(A + mid * eye)
        if bool(ok.all()):
            hi = mid
        else:
            A, lo = A[~ok], mid
    return hi


# --------------------------------------------------------------------------------------------
# Config and result
# --------------------------------------------------------------------------------------------


@dataclass
class IRLConfig:
    """Settings of :func:`fit_irl` (conf/irl/laplace.yaml)."""

    regularisation: str = "augmented_lagrangian"  # or "fixed"
    theta_r: float = 0.0  # the regulariser used with regularisation = fixed
    theta_init: list[float] | None = None  # start direction (>= 0); None: all ones
    max_iter: int = 1000  # L-BFGS-B iterations per solve
    gtol: float = 1e-10  # L-BFGS-B projected-gradient tolerance (scaled variables, mean L_n)
    ftol: float = 1e-14  # L-BFGS-B relative-decrease tolerance; kept tiny so gtol decides
    kkt_tol: float = 1e-5  # scale-free KKT residual (see IRLResult) below which a fit converged
    bisection_rel_tol: float = 1e-3  # relative bracket width of the smallest-theta_r search
    al_max_outer: int = 30  # augmented-Lagrangian outer iterations
    al_growth: float = 10.0  # penalty growth per outer iteration
    null_tol: float = 1e-12  # normalised |G theta|^2 below which demonstrations count as exact
    optimal_step_tol: float = 1e-6  # RMS |A^-1 g| (action units) below which they count exact
    collinearity_cosine: float = 0.99  # |cos| between two features' gradient columns
    collinearity_condition: float = 1e8  # condition number of the scaled information matrix

    def __post_init__(self) -> None:
        if self.regularisation not in REGULARISATIONS:
            raise ConfigError(
                f"irl.regularisation must be one of {REGULARISATIONS}, got {self.regularisation!r}"
            )
        if self.theta_r < 0:
            raise ConfigError(f"irl.theta_r must be >= 0, got {self.theta_r}")
        if self.theta_init is not None:
            init = np.asarray(self.theta_init, dtype=float)
            if init.ndim != 1 or (init < 0).any() or not np.isfinite(init).all() or init.sum() <= 0:
                raise ConfigError(f"irl.theta_init must be finite, >= 0, not all 0: {init}")
        for name in ("max_iter", "al_max_outer"):
            if getattr(self, name) < 1:
                raise ConfigError(f"irl.{name} must be >= 1, got {getattr(self, name)}")
        if self.al_growth <= 1:
            raise ConfigError(f"irl.al_growth must be > 1, got {self.al_growth}")

    @classmethod
    def from_mapping(cls, mapping: Any) -> IRLConfig:
        """From a dict or an omegaconf DictConfig (a ``_target_`` key is ignored)."""
        items = dict(mapping.items())
        items.pop("_target_", None)
        items = known_keys(cls, items, "irl")
        if items.get("theta_init") is not None:
            items["theta_init"] = [float(v) for v in items["theta_init"]]
        return cls(**items)


@dataclass
class IRLResult:
    """What :func:`fit_irl` found, and how far to trust it.

    status: "converged", "not_converged", "regularised" (converged, but the augmented
    Lagrangian could not drive theta_r to 0: the likelihood is that of H - theta_r I),
    "unbounded_in_scale" (theta is then only the direction, unit norm, along which the
    likelihood grows without bound), or "no_demonstrations".
    log_likelihood: sum_n L_n over the demonstrations used, at (theta, theta_r); +inf when
    unbounded.
    theta: (p,) weights; theta_r: the regulariser the result used; regularisation: the
    method ("none needed", "augmented_lagrangian", "fixed"); theta_r_initial: where the
    augmented Lagrangian started (2x the smallest value that worked at the start).
    iterations: L-BFGS-B iterations over all solves; outer_iterations: augmented-Lagrangian
    rounds; newton_steps: projected Newton steps that polished the L-BFGS-B result.
    kkt_residual: |projected gradient of sum_n L_n in theta|_inf (free weights: |dL/dtheta_j|;
    weights at 0: max(dL/dtheta_j, 0)); kkt_residual_scaled: the same in the scale-free form
    |theta_j dL/dtheta_j| / N for free weights and max(dL/dtheta_j, 0) |theta| / N at 0.
    n_used / n_total: demonstrations used / given; excluded: [{"index", "reason"}].
    n_regularised_initial: demonstrations not negative definite at the start without theta_r;
    n_not_negative_definite: the same at the returned theta (those theta_r > 0 was needed for).
    standard_errors: (p,) from the observed information in theta (theta_r held fixed), None
    for weights at their bound (listed in at_bound: the bounded estimator has no Gaussian
    error there).
    covariance: (p, p) the inverse of that observed information over the free weights (the
    asymptotic covariance of theta); None in the rows and columns of weights at their bound,
    NaN throughout the free block when the information is singular; empty when no optimum
    was found.
    gradient_cosine: (p, p) cosine between the features' gradient columns over all
    demonstrations; information_condition: condition number of the information of the free
    weights after scaling it to unit diagonal; collinear: [(i, j, cosine)] pairs above the
    threshold; collinearity_warning: True when either diagnostic is over its threshold.
    newton_step_rms: sqrt(mean_n |A^-1 g|^2 / D), the typical distance (action units) of a
    demonstration from its local optimum; near 0 means exactly optimal demonstrations.
    history: per L-BFGS-B iteration {"iteration", "outer", "log_likelihood", "theta",
    "theta_r"}.
    """

    status: str
    message: str
    log_likelihood: float
    theta: list[float]
    theta_r: float
    regularisation: str
    theta_r_initial: float = 0.0
    iterations: int = 0
    outer_iterations: int = 0
    newton_steps: int = 0
    kkt_residual: float = math.nan
    kkt_residual_scaled: float = math.nan
    n_used: int = 0
    n_total: int = 0
    excluded: list[dict[str, Any]] = field(default_factory=list)
    n_regularised_initial: int = 0
    n_not_negative_definite: int = 0
    standard_errors: list[float | None] = field(default_factory=list)
    covariance: list[list[float | None]] = field(default_factory=list)
    at_bound: list[int] = field(default_factory=list)
    gradient_cosine: list[list[float]] = field(default_factory=list)
    information_condition: float = math.nan
    collinear: list[tuple[int, int, float]] = field(default_factory=list)
    collinearity_warning: bool = False
    newton_step_rms: float = math.nan
    feature_names: list[str] = field(default_factory=list)
    history: list[dict[str, Any]] = field(default_factory=list)

    @property
    def converged(self) -> bool:
        return self.status == "converged"

    def theta_tensor(self) -> Tensor:
        return torch.tensor(self.theta, dtype=torch.float64)

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe: non-finite floats become None (json would write non-standard tokens)."""
        return _json_safe(asdict(self))


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


# --------------------------------------------------------------------------------------------
# Screening: bad inputs, demonstrations that can never be negative definite, exact optimality
# --------------------------------------------------------------------------------------------


def _check_shapes(G: Tensor, Hs: Tensor, feature_names: Sequence[str]) -> None:
    if G.ndim != 3 or Hs.ndim != 4:
        raise DataError(
            f"G must be (N, p, D) and Hs (N, p, D, D); got {tuple(G.shape)}, {tuple(Hs.shape)}"
        )
    n, p, d = G.shape
    if Hs.shape != (n, p, d, d):
        raise DataError(
            f"Hs must be {(n, p, d, d)} to match G {tuple(G.shape)}, got {tuple(Hs.shape)}"
        )
    if len(feature_names) != p:
        raise ConfigError(f"{len(feature_names)} feature names for {p} features")
    if not (G.is_floating_point() and Hs.is_floating_point()):
        raise DataError(f"G and Hs must be floating point, got {G.dtype} and {Hs.dtype}")


def _check_symmetric(Hs: Tensor, finite: Tensor, feature_names: Sequence[str]) -> None:
    """Raise DataError naming the first demonstration and feature whose Hessian is not symmetric.

    Cholesky reads one triangle and the gradient contracts the whole matrix, so an asymmetric
    input would make value and gradient disagree; 1e-6 relative is far above rounding.
    """
    for j, name in enumerate(feature_names):
        Hj = Hs[:, j]
        asym = (Hj - Hj.mT).abs().amax(dim=(-2, -1))
        size = Hj.abs().amax(dim=(-2, -1))
        bad = finite & (asym > 1e-6 * size)
        if bool(bad.any()):
            n = int(torch.nonzero(bad)[0])
            raise DataError(
                f"Hessian not symmetric (max |H - H^T| = {float(asym[n]):.3g}, |H| = "
                f"{float(size[n]):.3g})",
                row=n + 1,
                column=name,
            )


def _max_min_eigenvalue(B: Tensor) -> float:
    """max over the simplex of lambda_min(sum_j w_j B_j) for B (p, D, D), features normalised.

    lambda_min of a linear matrix function is concave in w, so a local search suffices; it
    starts at the best of the uniform weights and the vertices. Positive means some theta >= 0
    makes this demonstration's -H positive definite.
    """
    p = B.shape[0]
    norms = torch.linalg.matrix_norm(B).clamp_min(1e-300)
    Bn = (B / norms[:, None, None]).cpu().numpy()

    def neg_lmin(w: np.ndarray) -> tuple[float, np.ndarray]:
        vals, vecs = np.linalg.eigh(np.tensordot(w, Bn, axes=1))
        v = vecs[:, 0]
        return -vals[0], -np.einsum("i,jik,k->j", v, Bn, v)

    starts = [np.full(p, 1.0 / p)] + [np.eye(p)[j] for j in range(p)]
    best = min(starts, key=lambda w: neg_lmin(w)[0])
    if -neg_lmin(best)[0] > 0:
        return -neg_lmin(best)[0]
    res = scipy.optimize.minimize(
        neg_lmin,
        best,
        jac=True,
        method="SLSQP",
        bounds=[(0.0, 1.0)] * p,
        constraints=[{"type": "eq", "fun": lambda w: w.sum() - 1.0, "jac": lambda w: np.ones(p)}],
    )
    return -float(res.fun)


def _candidate_directions(Hs: Tensor) -> Tensor:
    """Weights to try first when looking for a negative-definite H: (c, p).

    In units where every feature's Hessian has the same size: all features together, each
    alone and each pair (phi_v and phi_a together, say, are negative definite where neither
    is alone).
    """
    p = Hs.shape[1]
    size = Hs.abs().amax(dim=(0, 2, 3)).clamp_min(1e-300)
    eye = torch.eye(p, dtype=Hs.dtype, device=Hs.device)
    pairs = [eye[i] + eye[j] for i in range(p) for j in range(i + 1, p)]
    return torch.stack([torch.ones(p, dtype=Hs.dtype, device=Hs.device), *eye, *pairs]) / size


def screen_demonstrations(
    G: Tensor, Hs: Tensor, theta_start: Tensor, tol: float = 1e-10
) -> tuple[Tensor, list[dict[str, Any]]]:
    """Which demonstrations can enter the fit.

    Excluded, with the reason: non-finite values in G or Hs, and demonstrations for which no
    theta >= 0 makes -H positive definite (their likelihood is never defined, so no
    regulariser could ever be driven to 0 with them in). Only the ones not negative definite
    at ``theta_start`` are examined: first with batched Cholesky factors at a few candidate
    weightings, then, for those still failing, by maximising the smallest eigenvalue.

    Returns (keep (N,) bool, excluded [{"index", "reason"}]).
    """
    finite = torch.isfinite(G).all(dim=(1, 2)) & torch.isfinite(Hs).flatten(1).all(dim=1)
    excluded = [
        {"index": int(i), "reason": "non-finite gradient or Hessian"}
        for i in torch.nonzero(~finite).flatten()
    ]
    keep = finite.clone()
    idx = torch.nonzero(finite).flatten()
    if len(idx):
        _, A = combine(theta_start, G[idx], Hs[idx])
        idx = idx[~_factor(A)[1]]
    if len(idx):
        for w in _candidate_directions(Hs[idx]):
            _, A = combine(w, G[idx], Hs[idx])
            idx = idx[~_factor(A)[1]]
            if not len(idx):
                break
    for i in idx.tolist():
        if _max_min_eigenvalue(-Hs[i]) <= tol:
            keep[i] = False
            excluded.append({"index": i, "reason": "never negative definite for theta >= 0"})
    excluded.sort(key=lambda e: e["index"])
    return keep, excluded


def null_direction(G: Tensor, Hs: Tensor, tol: float = 1e-12) -> np.ndarray | None:
    """A direction theta >= 0 with G_n theta = 0 for every demonstration, if there is one.

    Searches the simplex for the minimum of theta^T M theta with M = sum_n G_n G_n^T (p, p),
    after scaling M to unit diagonal so that features of any size compare. A feature whose
    gradient is zero at every demonstration is such a direction by itself. A direction counts
    only if its Hessian is non-zero somewhere: otherwise the likelihood is flat along it, not
    unbounded. Returns the direction (p,) with unit norm, or None.
    """
    M = torch.einsum("npd,nqd->pq", G, G).cpu().numpy()
    p = M.shape[0]
    hess_size = Hs.abs().amax(dim=(0, 2, 3)).cpu().numpy()
    scale = np.sqrt(np.clip(np.diag(M), 0.0, None))
    candidates = []
    zero = scale <= tol * max(float(scale.max()), 1e-300)
    candidates += [np.eye(p)[j] for j in np.flatnonzero(zero)]
    live = np.flatnonzero(~zero)
    if len(live) >= 2:
        Mn = M[np.ix_(live, live)] / np.outer(scale[live], scale[live])
        q = len(live)
        res = scipy.optimize.minimize(
            lambda w: (w @ Mn @ w, 2.0 * Mn @ w),
            np.full(q, 1.0 / q),
            jac=True,
            method="SLSQP",
            bounds=[(0.0, 1.0)] * q,
            constraints=[{"type": "eq", "fun": lambda w: w.sum() - 1.0}],
            options={"ftol": 1e-16, "maxiter": 500},
        )
        if res.fun <= tol:
            w = np.zeros(p)
            w[live] = np.clip(res.x, 0.0, None) / scale[live]
            candidates.append(w)
    for w in candidates:
        if float(np.abs(w) @ hess_size) > 0:
            return w / np.linalg.norm(w)
    return None


# --------------------------------------------------------------------------------------------
# The bound-constrained solve
# --------------------------------------------------------------------------------------------


@dataclass
class _Penalty:
    """Augmented-Lagrangian terms on theta_r = 0: the fit maximises mean L_n - lam r - mu/2 r^2."""

    lam: float = 0.0
    mu: float = 0.0


class _Objective:
    """-(mean_n L_n - penalty) in scaled variables x = (theta, [theta_r]) / scale, for scipy.

    Outside the positive-definite domain it returns a finite value above every value seen,
    rising linearly from the best point toward the trial point, so that L-BFGS-B's line search
    backs off instead of meeting an infinity.
    """

    def __init__(
        self,
        G: Tensor,
        Hs: Tensor,
        scale: np.ndarray,
        theta_r: float | None,
        penalty: _Penalty,
        outer: int,
        history: list[dict[str, Any]],
        callback: Callable[[dict[str, Any]], None] | None,
    ) -> None:
        self.G, self.Hs, self.scale = G, Hs, scale
        self.fixed_r = theta_r  # None: theta_r is the last variable
        self.penalty, self.outer = penalty, outer
        self.history, self.user_callback = history, callback
        self.n, self.p = G.shape[0], G.shape[1]
        self.worst = -math.inf
        self.best_f, self.best_x = math.inf, None
        self.cache: dict[bytes, float] = {}
        self.iterations = 0

    def split(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        z = x * self.scale
        return z[: self.p], (float(z[self.p]) if self.fixed_r is None else self.fixed_r)

    def __call__(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        theta, r = self.split(x)
        ev = laplace_value_and_grad(theta, self.G, self.Hs, r)
        if not ev.all_ok:
            return self._outside(x)
        mean_l = float(ev.value.mean())
        f = -(mean_l - self.penalty.lam * r - 0.5 * self.penalty.mu * r * r)
        grad = -ev.grad.mean(0).cpu().numpy()
        if self.fixed_r is None:
            grad_r = -(float(ev.grad_r.mean()) - self.penalty.lam - self.penalty.mu * r)
            grad = np.append(grad, grad_r)
        self.cache[x.tobytes()] = mean_l * self.n
        self.worst = max(self.worst, f)
        if f < self.best_f:
            self.best_f, self.best_x = f, x.copy()
        return f, grad * self.scale

    def _outside(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        f_ref = self.worst if math.isfinite(self.worst) else 0.0
        f = f_ref + 1.0 + abs(f_ref)
        if self.best_x is None:
            return f, np.zeros_like(x)
        step = x - self.best_x
        dist2 = float(step @ step)
        grad = (f - self.best_f) * step / dist2 if dist2 > 0 else np.zeros_like(x)
        return f, grad

    def record(self, x: np.ndarray) -> None:
        """Per-iteration history entry (scipy callback)."""
        self.iterations += 1
        theta, r = self.split(x)
        ll = self.cache.get(x.tobytes())
        if ll is None:
            ll = float(laplace_log_likelihood(theta, self.G, self.Hs, r).sum())
        entry = {
            "iteration": len(self.history),
            "outer": self.outer,
            "log_likelihood": ll,
            "theta": theta.tolist(),
            "theta_r": r,
        }
        self.history.append(entry)
        if self.user_callback is not None:
            self.user_callback(entry)


def _solve_bounded(
    G: Tensor,
    Hs: Tensor,
    theta0: np.ndarray,
    r0: float,
    free_r: bool,
    penalty: _Penalty,
    scale: np.ndarray,
    config: IRLConfig,
    outer: int,
    history: list[dict[str, Any]],
    callback: Callable[[dict[str, Any]], None] | None,
) -> tuple[np.ndarray, float, int, str]:
    """One L-BFGS-B maximisation over theta >= 0 (and theta_r >= 0 when ``free_r``).

    Returns (theta, theta_r, iterations, scipy message).
    """
    x0 = np.append(theta0, r0) if free_r else theta0.copy()
    sc = scale if free_r else scale[: len(theta0)]
    objective = _Objective(G, Hs, sc, None if free_r else r0, penalty, outer, history, callback)
    res = scipy.optimize.minimize(
        objective,
        x0 / sc,
        jac=True,
        method="L-BFGS-B",
        bounds=[(0.0, None)] * len(x0),
        callback=lambda intermediate_result: objective.record(intermediate_result.x),
        options={"maxiter": config.max_iter, "gtol": config.gtol, "ftol": config.ftol},
    )
    x = res.x if objective.best_x is None or res.fun <= objective.best_f else objective.best_x
    theta, r = objective.split(x)
    return theta, r, objective.iterations, str(res.message)


# --------------------------------------------------------------------------------------------
# fit_irl and its pieces
# --------------------------------------------------------------------------------------------


def best_scale(direction: np.ndarray, G: Tensor, Hs: Tensor) -> float:
    """argmax_c sum_n L_n(c direction) over the demonstrations negative definite there.

    Closed form with theta_r = 0: c = N D / sum_n q_n, q_n = g^T A^-1 g at the direction.
    """
    theta = _as_theta(direction, G)
    g, A = combine(theta, G, Hs)
    L, ok = _factor(A)
    y, _ = _solve(L, g)
    q = float(((y * y).sum(-1) * ok).sum())
    n_ok = int(ok.sum())
    if q <= 0 or n_ok == 0:
        return 1.0
    return n_ok * G.shape[-1] / q


def _variable_scale(theta: np.ndarray, G: Tensor, Hs: Tensor, r: float, free_r: bool) -> np.ndarray:
    """Scale of each optimisation variable: 1 / sqrt(information diagonal) at the start.

    The features' curvatures differ by orders of magnitude; in these units L-BFGS-B's first
    steps are sensible and it needs far fewer iterations (about 40 % fewer on lane changes).
    A variable with no information (a feature that is zero everywhere) falls back to the
    common scale max(theta), so that a weight at 0 can still move.
    """
    common = float(theta.max()) or 1.0
    diag = -np.diag(laplace_hessian(theta, G, Hs, r).cpu().numpy())
    scale = np.where(diag > 0, 1.0 / np.sqrt(np.where(diag > 0, diag, 1.0)), common)
    return scale if free_r else scale[: len(theta)]


def _kkt(theta: np.ndarray, grad_sum: np.ndarray, n: int) -> tuple[float, float]:
    """(absolute, scale-free) KKT residuals of maximising over theta >= 0; see IRLResult."""
    at_zero = theta <= 0
    proj = np.where(at_zero, np.clip(grad_sum, 0.0, None), grad_sum)
    norm = float(np.linalg.norm(theta)) or 1.0
    scaled = np.where(at_zero, np.clip(grad_sum, 0.0, None) * norm, np.abs(theta * grad_sum)) / n
    return float(np.abs(proj).max()), float(scaled.max())


def _collinearity(
    G: Tensor, info_free: np.ndarray, config: IRLConfig
) -> tuple[np.ndarray, float, list[tuple[int, int, float]], bool]:
    """Gradient-column cosines (p, p), scaled information condition, flagged pairs, warning."""
    flat = G.transpose(0, 1).reshape(G.shape[1], -1)
    norms = torch.linalg.vector_norm(flat, dim=1).clamp_min(1e-300)
    cos = ((flat @ flat.T) / (norms[:, None] * norms[None, :])).cpu().numpy()
    p = cos.shape[0]
    pairs = [
        (i, j, float(cos[i, j]))
        for i in range(p)
        for j in range(i + 1, p)
        if abs(cos[i, j]) >= config.collinearity_cosine
    ]
    condition = math.nan
    if info_free.size:
        d = np.sqrt(np.clip(np.diag(info_free), 1e-300, None))
        eig = np.linalg.eigvalsh(info_free / np.outer(d, d))
        condition = float(eig[-1] / eig[0]) if eig[0] > 0 else math.inf
    # nan (no free weight) is no warning; inf (a singular information matrix) is.
    warning = bool(pairs) or condition > config.collinearity_condition
    return cos, condition, pairs, warning


def _standard_errors(
    theta: np.ndarray, hessian: np.ndarray
) -> tuple[list[float | None], list[int], np.ndarray, list[list[float | None]]]:
    """SEs and covariance (p, p) from the observed information of the free weights.

    Returns (se, at_bound, information of the free weights, covariance); None for weights at 0.
    """
    p = len(theta)
    free = np.flatnonzero(theta > 0)
    info = -hessian[:p, :p][np.ix_(free, free)]
    se: list[float | None] = [None] * p
    covariance: list[list[float | None]] = [[None] * p for _ in range(p)]
    if free.size:
        try:
            cov = np.linalg.inv(info)
            for k, j in enumerate(free):
                se[j] = float(math.sqrt(cov[k, k])) if cov[k, k] > 0 else math.inf
        except np.linalg.LinAlgError:
            cov = np.full((free.size, free.size), math.nan)
            for j in free:
                se[j] = math.inf
        for k, i in enumerate(free):
            for m, j in enumerate(free):
                covariance[i][j] = float(cov[k, m])
    return se, [int(j) for j in np.flatnonzero(theta <= 0)], info, covariance


def _initial_direction(config: IRLConfig, p: int) -> np.ndarray:
    if config.theta_init is None:
        return np.ones(p)
    init = np.asarray(config.theta_init, dtype=float)
    if init.shape != (p,):
        raise ConfigError(f"irl.theta_init has {init.size} values for {p} features")
    return init


def _count_not_nd(theta: np.ndarray, G: Tensor, Hs: Tensor) -> int:
    _, A = combine(_as_theta(theta, G), G, Hs)
    return int((~_factor(A)[1]).sum())


def _augmented_lagrangian(
    G: Tensor,
    Hs: Tensor,
    theta: np.ndarray,
    r: float,
    config: IRLConfig,
    history: list[dict[str, Any]],
    callback: Callable[[dict[str, Any]], None] | None,
) -> tuple[np.ndarray, float, int, int, str]:
    """Drive theta_r from its start ``r`` toward 0; returns (theta, r, iterations, outer, msg).

    Each round maximises mean L_n - lam r - mu/2 r^2 over (theta, r) >= 0, then updates the
    multiplier lam += mu r and grows mu. As soon as every demonstration is negative definite
    at theta without the regulariser, the problem with theta_r = 0 has a feasible start and is
    solved directly, so the result is exactly unregularised.
    """
    ev = laplace_value_and_grad(theta, G, Hs, r)
    penalty = _Penalty(lam=0.0, mu=float(ev.grad_r.mean()) / r)
    iterations, message = 0, ""
    for outer in range(1, config.al_max_outer + 1):
        scale = _variable_scale(theta, G, Hs, r, free_r=True)
        theta, r, its, message = _solve_bounded(
            G, Hs, theta, r, True, penalty, scale, config, outer, history, callback
        )
        iterations += its
        log.debug("augmented Lagrangian round %d: theta_r = %.3g", outer, r)
        if r == 0.0 or _count_not_nd(theta, G, Hs) == 0:
            return theta, 0.0, iterations, outer, message
        penalty.lam += penalty.mu * r
        penalty.mu *= config.al_growth
    return theta, r, iterations, config.al_max_outer, message


def fit_irl(
    G: Tensor,
    Hs: Tensor,
    config: IRLConfig | None = None,
    feature_names: Sequence[str] | None = None,
    callback: Callable[[dict[str, Any]], None] | None = None,
) -> IRLResult:
    """Maximum-likelihood theta >= 0 of the Laplace max-ent model (module docstring).

    Args:
        G: (N, p, D) per-feature gradients of each demonstration, float64, any device.
        Hs: (N, p, D, D) per-feature Hessians (symmetric).
        config: settings; None for the defaults.
        feature_names: p names for messages; default phi_0..phi_{p-1}.
        callback: called with each history entry (per L-BFGS-B iteration), e.g. to log it.

    Returns:
        IRLResult; bad demonstrations are excluded and listed, not NaN.
    """
    config = config or IRLConfig()
    names = list(feature_names) if feature_names is not None else None
    names = names or [f"phi_{j}" for j in range(G.shape[1] if G.ndim == 3 else 0)]
    _check_shapes(G, Hs, names)
    if G.dtype != torch.float64 or Hs.dtype != torch.float64:
        log.warning("IRL inputs are %s/%s; computing in float64", G.dtype, Hs.dtype)
        G, Hs = G.to(torch.float64), Hs.to(torch.float64)
    n_total, p, d = G.shape
    direction = _initial_direction(config, p)

    keep, excluded = screen_demonstrations(G, Hs, _as_theta(direction, G))
    _check_symmetric(Hs, keep, names)
    if not bool(keep.all()):
        G, Hs = G[keep], Hs[keep]
    base = dict(n_total=n_total, n_used=int(keep.sum()), excluded=excluded, feature_names=names)
    for e in excluded:
        log.info("demonstration %d excluded: %s", e["index"], e["reason"])
    if G.shape[0] == 0:
        return IRLResult(
            status="no_demonstrations",
            message="no demonstration can enter the fit",
            log_likelihood=math.nan,
            theta=[math.nan] * p,
            theta_r=math.nan,
            regularisation="none needed",
            **base,
        )

    null = null_direction(G, Hs, config.null_tol)
    if null is not None:
        return _unbounded(null, "g = 0 at every demonstration along this direction", base)

    theta0 = direction * best_scale(direction, G, Hs)
    n_reg0 = _count_not_nd(theta0, G, Hs)
    history: list[dict[str, Any]] = []
    solve = _solve_fixed if config.regularisation == "fixed" else _solve_augmented
    run = solve(G, Hs, theta0, config, history, callback)
    return _finish(G, Hs, run, n_reg0, history, config, base)


@dataclass
class _Run:
    """Where the solves ended: theta (p,), theta_r, where theta_r started, the method name."""

    theta: np.ndarray
    theta_r: float
    theta_r_initial: float
    method: str
    iterations: int
    outer: int
    message: str


def _solve_fixed(
    G: Tensor,
    Hs: Tensor,
    theta0: np.ndarray,
    config: IRLConfig,
    history: list[dict[str, Any]],
    callback: Callable[[dict[str, Any]], None] | None,
) -> _Run:
    """One bound-constrained solve with theta_r held at ``config.theta_r``."""
    r = config.theta_r
    ev0 = laplace_value_and_grad(theta0, G, Hs, r)
    if not ev0.all_ok:
        raise ConfigError(
            f"irl.theta_r = {r:g} leaves {int((~ev0.ok).sum())} demonstrations not negative "
            "definite at the start; use regularisation=augmented_lagrangian or a larger theta_r"
        )
    scale = _variable_scale(theta0, G, Hs, r, False)
    theta, r, iterations, message = _solve_bounded(
        G, Hs, theta0, r, False, _Penalty(), scale, config, 0, history, callback
    )
    return _Run(theta, r, r, "fixed", iterations, 0, message)


def _solve_augmented(
    G: Tensor,
    Hs: Tensor,
    theta0: np.ndarray,
    config: IRLConfig,
    history: list[dict[str, Any]],
    callback: Callable[[dict[str, Any]], None] | None,
) -> _Run:
    """Levine's regulariser where the start needs it, driven to 0; then the exact solve."""
    r0 = 2.0 * smallest_regulariser(theta0, G, Hs, config.bisection_rel_tol)
    theta, r, iterations, outer, message = theta0, r0, 0, 0, ""
    if r0 > 0:
        theta, r, iterations, outer, message = _augmented_lagrangian(
            G, Hs, theta0, r0, config, history, callback
        )
    if r == 0:
        if r0 > 0:  # the best scale along the ray, in closed form, now that it exists
            theta = theta * best_scale(theta, G, Hs)
        scale = _variable_scale(theta, G, Hs, 0.0, False)
        theta, r, its, message = _solve_bounded(
            G, Hs, theta, 0.0, False, _Penalty(), scale, config, outer, history, callback
        )
        iterations += its
    method = "none needed" if r0 == 0 else "augmented_lagrangian"
    return _Run(theta, r, r0, method, iterations, outer, message)


def _unbounded(direction: np.ndarray, why: str, base: dict[str, Any]) -> IRLResult:
    message = (
        "likelihood unbounded in the scale of theta (demonstrations exactly optimal: " + why + ")"
    )
    log.warning(message)
    return IRLResult(
        status="unbounded_in_scale",
        message=message,
        log_likelihood=math.inf,
        theta=[float(v) for v in direction],
        theta_r=0.0,
        regularisation="none needed",
        **base,
    )


def _newton_polish(
    G: Tensor, Hs: Tensor, theta: np.ndarray, r: float, config: IRLConfig, max_steps: int = 8
) -> tuple[np.ndarray, LaplaceEval, np.ndarray, int]:
    """Projected Newton steps with the exact Hessian, after L-BFGS-B.

    L-BFGS-B stops once the objective no longer changes in its 14th digit; with near-collinear
    features (an ill-conditioned information matrix) the gradient can then still be above
    ``kkt_tol``. Newton steps on the free weights (theta_j > 0 or dL/dtheta_j > 0), projected
    onto theta >= 0 and halved until the likelihood does not fall, remove that.

    Returns (theta, its LaplaceEval, its Hessian (p+1, p+1), steps taken).
    """
    n, p = G.shape[0], G.shape[1]
    ev = laplace_value_and_grad(theta, G, Hs, r)
    hess = laplace_hessian(theta, G, Hs, r).cpu().numpy()
    value, steps = float(ev.value.sum()), 0
    for _ in range(max_steps):
        grad = ev.grad.sum(0).cpu().numpy()
        kkt = _kkt(theta, grad, n)[1]
        if kkt <= 1e-3 * config.kkt_tol:
            break
        free = (theta > 0) | (grad > 0)
        step = np.zeros(p)
        try:
            step[free] = -np.linalg.solve(hess[:p, :p][np.ix_(free, free)], grad[free])
        except np.linalg.LinAlgError:
            break
        alpha, accepted = 1.0, None
        for _ in range(30):
            trial = np.maximum(theta + alpha * step, 0.0)
            ev_t = laplace_value_and_grad(trial, G, Hs, r)
            if ev_t.all_ok:
                value_t = float(ev_t.value.sum())
                kkt_t = _kkt(trial, ev_t.grad.sum(0).cpu().numpy(), n)[1]
                # Near the optimum the value is flat to rounding: accept what does not lower it
                # beyond that and brings the gradient down.
                if value_t >= value - 1e-13 * abs(value) and (value_t > value or kkt_t < kkt):
                    accepted = (trial, ev_t, value_t)
                    break
            alpha *= 0.5
        if accepted is None:
            break
        theta, ev, value = accepted
        hess = laplace_hessian(theta, G, Hs, r).cpu().numpy()
        steps += 1
    return theta, ev, hess, steps


def _finish(
    G: Tensor,
    Hs: Tensor,
    run: _Run,
    n_reg0: int,
    history: list[dict[str, Any]],
    config: IRLConfig,
    base: dict[str, Any],
) -> IRLResult:
    """Diagnostics at the optimum: KKT, standard errors, collinearity, exact optimality."""
    n, p, d = G.shape
    theta, r, method, outer = run.theta, run.theta_r, run.method, run.outer
    ev = laplace_value_and_grad(theta, G, Hs, r)
    step_rms = float(torch.sqrt((ev.newton_step**2).mean() / d))
    # With theta_r > 0 the likelihood is bounded in scale; a small step there means theta -> 0.
    if r == 0 and step_rms <= config.optimal_step_tol:
        direction = theta / (np.linalg.norm(theta) or 1.0)
        why = (
            f"RMS distance to the local optimum {step_rms:.2g} at "
            f"|theta| = {np.linalg.norm(theta):.3g}"
        )
        result = _unbounded(direction, why, base)
        result.newton_step_rms = step_rms
        return result
    theta, ev, hessian, newton_steps = _newton_polish(G, Hs, theta, r, config)
    grad_sum = ev.grad.sum(0).cpu().numpy()
    kkt, kkt_scaled = _kkt(theta, grad_sum, n)
    se, at_bound, info_free, covariance = _standard_errors(theta, hessian)
    cos, condition, pairs, warning = _collinearity(G, info_free, config)
    converged = ev.all_ok and kkt_scaled <= config.kkt_tol
    status = "converged" if converged else "not_converged"
    n_not_nd = _count_not_nd(theta, G, Hs)
    stuck = method == "augmented_lagrangian" and r > 0
    if stuck and converged:
        status = "regularised"
    text = (
        f"{status} after {run.iterations} L-BFGS-B iterations ({run.message}) and "
        f"{newton_steps} Newton steps; theta_r = {r:.3g} ({method})"
    )
    if stuck:
        text += (
            f"; theta_r could not be driven to 0 in {outer} rounds: no theta >= 0 found makes "
            f"all demonstrations negative definite at once ({n_not_nd} are not at this theta)"
        )
    if warning:
        text += (
            "; near-collinear features: "
            + ", ".join(
                f"{base['feature_names'][i]}~{base['feature_names'][j]} ({c:.3f})"
                for i, j, c in pairs
            )
            + f" (information condition {condition:.3g})"
        )
    log.info("IRL %s", text)
    return IRLResult(
        status=status,
        message=text,
        log_likelihood=float(ev.value.sum()),
        theta=[float(v) for v in theta],
        theta_r=float(r),
        regularisation=method,
        theta_r_initial=float(run.theta_r_initial),
        iterations=run.iterations,
        outer_iterations=outer,
        newton_steps=newton_steps,
        kkt_residual=kkt,
        kkt_residual_scaled=kkt_scaled,
        n_regularised_initial=n_reg0,
        n_not_negative_definite=n_not_nd,
        standard_errors=se,
        covariance=covariance,
        at_bound=at_bound,
        gradient_cosine=cos.tolist(),
        information_condition=condition,
        collinear=pairs,
        collinearity_warning=warning,
        newton_step_rms=step_rms,
        history=history,
        **base,
    )
