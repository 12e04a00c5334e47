"""Settings and result of an IRL fit, and the diagnostics of its optimum (docs/method/irl.md).

The diagnostics read the fit at its optimum theta (p,) over N demonstrations: the KKT
residuals of maximising over theta >= 0, the standard errors and covariance from the observed
information of the free weights (theta_j > 0), and two collinearity checks (gradient-column
cosines, condition number of the scaled information).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

from unpred.utils.errors import ConfigError

REGULARISATIONS = ("augmented_lagrangian", "fixed")
SOLVERS = ("newton", "lbfgsb")


@dataclass
class IRLConfig:
    """Settings of :func:`unpred.irl.fit_irl` (conf/irl/laplace.yaml).

    Built from a config section with ``unpred.utils.options.build(IRLConfig, mapping, "irl")``;
    out-of-range values are refused here, with a ConfigError naming the key.

    solver: "newton" (default), projected Newton (:mod:`unpred.irl.newton`), or "lbfgsb", the
    earlier L-BFGS-B solves with a Newton polish (:mod:`unpred.irl.bounded`); both reach the
    same optimum, Newton in far fewer iterations. max_iter bounds the iterations of one solve
    of either; gtol and ftol are L-BFGS-B's alone; newton_tol (relative to the larger of
    each weight and its standard error) and al_newton_steps (steps per augmented-Lagrangian
    round before the multiplier moves; the last round runs to convergence) are Newton's
    alone.
    """

    regularisation: str = "augmented_lagrangian"  # or "fixed"
    theta_r: float = 0.0  # the regulariser used with regularisation = fixed
    theta_init: list[float] | None = None  # start direction (>= 0); None: all ones
    max_iter: int = 1000  # iterations per solve (L-BFGS-B or Newton)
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
    solver: str = "newton"  # or "lbfgsb"
    newton_tol: float = 1e-9  # Newton stops when no step exceeds this x max(|theta_j|, se_j)
    al_newton_steps: int = 1  # Newton steps per augmented-Lagrangian round but the last

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise ConfigError(f"irl.solver must be one of {SOLVERS}, got {self.solver!r}")
        if not 0 < self.newton_tol < 1:
            raise ConfigError(f"irl.newton_tol must be in (0, 1), got {self.newton_tol}")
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
        for name in ("max_iter", "al_max_outer", "al_newton_steps"):
            if getattr(self, name) < 1:
                raise ConfigError(f"irl.{name} must be >= 1, got {getattr(self, name)}")
        if self.al_growth <= 1:
            raise ConfigError(f"irl.al_growth must be > 1, got {self.al_growth}")


@dataclass
class IRLResult:
    """What :func:`unpred.irl.fit_irl` found, and how far to trust it.

    status: "converged", "not_converged", "regularised" (converged, but the augmented
    Lagrangian could not drive theta_r to 0: the likelihood is that of H - theta_r I),
    "unbounded_in_scale" (theta is then only the direction, unit norm, along which the
    likelihood grows without bound), or "no_demonstrations".
    log_likelihood: sum_n L_n over the demonstrations used, at (theta, theta_r); +inf when
    unbounded.
    theta: (p,) weights; theta_r: the regulariser the result used; regularisation: the
    method ("none needed", "augmented_lagrangian", "fixed"); theta_r_initial: where the
    augmented Lagrangian started (2x the smallest value that worked at the start).
    iterations: solver iterations (L-BFGS-B or Newton, ``IRLConfig.solver``) over all solves;
    outer_iterations: augmented-Lagrangian rounds; newton_steps: projected Newton steps that
    polished the L-BFGS-B result (0 with the Newton solver, whose result needs none).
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
    history: per solver iteration {"iteration", "outer", "log_likelihood", "theta",
    "theta_r"}.
    solver: the solver that ran (``IRLConfig.solver``); empty when the fit stopped before
    any solve (unbounded in scale, no demonstrations). started_from: the model whose fitted
    weights were the start (``irl.warm_start``; "" when the fit started from
    ``irl.theta_init``). method: the likelihood fitted,
    "demonstration" here (the paper's; :mod:`unpred.irl.estimator`).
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
    solver: str = ""
    method: str = "demonstration"  # the likelihood (unpred.irl.estimator.METHODS)
    started_from: str = ""  # the fitted model whose weights the fit started from, if any

    @property
    def converged(self) -> bool:
        return self.status == "converged"

    def theta_tensor(self) -> Tensor:
        return torch.tensor(self.theta, dtype=torch.float64)

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe: non-finite floats become None (json would write non-standard tokens)."""
        return json_safe(asdict(self))


def json_safe(obj: Any) -> Any:
    """``obj`` with tuples as lists and non-finite floats as None, recursively through dicts
    and lists: what ``json.dumps(..., allow_nan=False)`` accepts."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def kkt_residuals(theta: np.ndarray, grad_sum: np.ndarray, n: int) -> tuple[float, float]:
    """(absolute, scale-free) KKT residuals of maximising over theta >= 0; see IRLResult.

    theta: (p,) weights; grad_sum: (p,) d(sum_n L_n)/dtheta there; n: demonstrations used.
    """
    at_zero = theta <= 0
    proj = np.where(at_zero, np.clip(grad_sum, 0.0, None), grad_sum)
    norm = float(np.linalg.norm(theta)) or 1.0
    scaled = np.where(at_zero, np.clip(grad_sum, 0.0, None) * norm, np.abs(theta * grad_sum)) / n
    return float(np.abs(proj).max()), float(scaled.max())


def collinearity(
    G: Tensor, info_free: np.ndarray, config: IRLConfig
) -> tuple[np.ndarray, float, list[tuple[int, int, float]], bool]:
    """Gradient-column cosines (p, p), scaled information condition, flagged pairs, warning.

    G: (N, p, D) per-feature gradients; info_free: (f, f) observed information of the f free
    weights (f = 0: no condition number, NaN).
    """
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


def standard_errors(
    theta: np.ndarray, hessian: np.ndarray
) -> tuple[list[float | None], list[int], np.ndarray, list[list[float | None]]]:
    """SEs and covariance (p, p) from the observed information of the free weights.

    theta: (p,) weights; hessian: (p+1, p+1) of sum_n L_n in (theta, theta_r).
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
