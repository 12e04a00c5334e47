"""Bootstrap of the IRL weights over demonstrations (docs/method/irl.md).

Shapes as in :mod:`unpred.irl.likelihood`: G (N, p, D), Hs (N, p, D, D); theta_hat (p,) the
maximum-likelihood weights, Sigma (p, p) their covariance from the observed information
(:mod:`unpred.irl.uncertainty.wald`).

- Bootstrap (:func:`bootstrap_theta`): B resamples of the N demonstrations, drawn with
  replacement, each refitted by :func:`unpred.irl.fit_irl` from theta_hat's direction
  (``method: refit``); the percentile interval, standard deviation, covariance and
  correlation of the refitted weights. It assumes no normality and copes with the bound: a
  weight that is 0 in many resamples gets a lower end of 0.
- Linearised bootstrap (``method: linearised``, :func:`linearised_bootstrap`): the same
  resamples, each solved by one Newton step from theta_hat with the full-data information,
  theta_b = max(0, theta_hat + Sigma sum_n (c_bn - 1) dL_n/dtheta) over the free weights
  (c_bn: how often resample b drew demonstration n). It needs the per-demonstration
  gradients once and costs microseconds per resample, so thousands of resamples are cheap;
  it is the one-step bootstrap of the M-estimator (first order in 1/sqrt(N), like Wald),
  but keeps the bound and the empirical, possibly skewed, distribution of the scores.

Cost: one refit per resample, on a copy of the resampled rows of G and Hs written into one
reused buffer (one pass over N p D^2 numbers, less than one likelihood evaluation). On lane
changes (N = 550, D = 140, one CPU thread) a warm-started refit took 40-80 s with p = 7 and
about 20 s with p = 5, most of it in the three information matrices fit_irl forms (variable
scaling, Newton polish, standard errors). Looser L-BFGS-B or KKT tolerances were measured to
leave theta unchanged to 6 digits but saved under 5 %, so the caller's config is used as is.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
import torch
from torch import Tensor
from tqdm.auto import tqdm

from unpred.irl.likelihood import laplace_value_and_grad
from unpred.irl.result import IRLConfig, IRLResult, json_safe
from unpred.irl.solver import fit_irl
from unpred.irl.uncertainty.wald import as_float_array, normal_quantile
from unpred.utils.errors import ConfigError, DataError

log = logging.getLogger(__name__)

ACCEPTED_STATUSES = ("converged", "regularised")


@dataclass
class BootstrapResult:
    """Nonparametric bootstrap of theta over demonstrations (:func:`bootstrap_theta`).

    feature_names: p names; theta_hat: (p,) the fit on all demonstrations (the warm start);
    n_demonstrations: N; n_resamples: B refits attempted; seed: the numpy Generator's seed;
    confidence: the level of ``low`` / ``high``.
    thetas: (n_accepted, p) the weights of the refits whose status is in
    ``ACCEPTED_STATUSES``, in resample order; statuses: {status: count} over all B refits;
    rejected: [{"resample", "status", "message"}] the refits left out.
    low, high: (p,) percentile interval of each weight; se: (p,) standard deviation of each
    weight over the accepted refits; at_bound_fraction: (p,) share of them with theta_j = 0.
    covariance, correlation: (p, p) of the accepted refits; a correlation is NaN where a
    weight does not vary (0 in every refit). All NaN with fewer than 2 accepted refits.
    """

    feature_names: list[str]
    theta_hat: list[float]
    n_demonstrations: int
    n_resamples: int
    seed: int
    confidence: float
    thetas: list[list[float]]
    statuses: dict[str, int]
    rejected: list[dict[str, Any]] = field(default_factory=list)
    low: list[float] = field(default_factory=list)
    high: list[float] = field(default_factory=list)
    se: list[float] = field(default_factory=list)
    at_bound_fraction: list[float] = field(default_factory=list)
    covariance: list[list[float]] = field(default_factory=list)
    correlation: list[list[float]] = field(default_factory=list)
    method: str = "refit"

    @property
    def n_accepted(self) -> int:
        return len(self.thetas)

    def theta_array(self) -> np.ndarray:
        """(n_accepted, p) float64."""
        return np.asarray(self.thetas, dtype=float).reshape(-1, len(self.feature_names))

    def interval(self, confidence: float) -> tuple[np.ndarray, np.ndarray]:
        """Percentile interval (low (p,), high (p,)) at any level; NaN with < 2 refits."""
        normal_quantile(confidence)  # validates the level
        return _percentile_interval(self.theta_array(), confidence)

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe: non-finite floats become None."""
        return json_safe(asdict(self))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> BootstrapResult:
        """Back from :meth:`to_dict` (None stays None; the functions here read it as NaN)."""
        return cls(**data)


def _percentile_interval(thetas: np.ndarray, confidence: float) -> tuple[np.ndarray, np.ndarray]:
    p = thetas.shape[1]
    if len(thetas) < 2:
        return np.full(p, math.nan), np.full(p, math.nan)
    alpha = 1.0 - confidence
    low, high = np.quantile(thetas, [0.5 * alpha, 1.0 - 0.5 * alpha], axis=0)
    return low, high


def _covariance_and_correlation(thetas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sample covariance (p, p) of the rows of thetas (M, p) and its correlation matrix."""
    p = thetas.shape[1]
    if len(thetas) < 2:
        nan = np.full((p, p), math.nan)
        return nan, nan.copy()
    cov = np.atleast_2d(np.cov(thetas, rowvar=False, ddof=1))
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(divide="ignore", invalid="ignore"):
        corr = np.clip(cov / np.outer(sd, sd), -1.0, 1.0)
    corr[np.outer(sd, sd) == 0] = math.nan  # a weight that never varies has no correlation
    return cov, corr


def _check_start(theta_hat: Any, p: int) -> np.ndarray:
    start = np.asarray(theta_hat, dtype=float).reshape(-1)
    if start.shape != (p,) or not np.isfinite(start).all() or (start < 0).any() or start.sum() <= 0:
        raise ConfigError(f"theta_hat must be {p} finite weights >= 0, not all 0; got {start}")
    return start


@contextlib.contextmanager
def _quiet_refits() -> Iterator[None]:
    """Silence the per-fit INFO lines of unpred.irl for the duration (warnings still show)."""
    irl_log = logging.getLogger("unpred.irl")
    level = irl_log.level
    irl_log.setLevel(max(level, logging.WARNING))
    try:
        yield
    finally:
        irl_log.setLevel(level)


def bootstrap_theta(
    G: Tensor,
    Hs: Tensor,
    config: IRLConfig,
    feature_names: Sequence[str],
    theta_hat: Sequence[float] | np.ndarray | Tensor,
    *,
    n_resamples: int = 100,
    seed: int = 0,
    confidence: float = 0.95,
) -> BootstrapResult:
    """Refit theta on ``n_resamples`` resamples of the demonstrations (module docstring).

    Each resample draws N row indices with replacement from ``numpy.random.default_rng(seed)``
    (the same seed gives the same resamples and the same result); its rows of G and Hs are
    copied into one buffer reused by every refit, which :func:`unpred.irl.fit_irl` fits with
    ``config`` started from theta_hat's direction (``IRLConfig.theta_init``). Refits whose
    status is not in ``ACCEPTED_STATUSES`` are counted and listed, not used.

    Args:
        G: (N, p, D) per-feature gradients, float64, any device; Hs: (N, p, D, D) Hessians.
        config: the IRL settings of the fit being bootstrapped.
        feature_names: p names.
        theta_hat: (p,) the fit on all demonstrations (>= 0, not all 0).
        n_resamples: B >= 2; seed: the resampling seed; confidence: level of the intervals.

    Returns:
        BootstrapResult.
    """
    names = list(feature_names)
    if G.ndim != 3 or Hs.shape != (*G.shape, G.shape[-1]):
        raise DataError(
            f"G must be (N, p, D) and Hs (N, p, D, D); got {tuple(G.shape)}, {tuple(Hs.shape)}"
        )
    n, p, _ = G.shape
    if len(names) != p:
        raise ConfigError(f"{len(names)} feature names for {p} features")
    if n_resamples < 2:
        raise ConfigError(f"n_resamples must be >= 2, got {n_resamples}")
    normal_quantile(confidence)
    start = _check_start(theta_hat.cpu() if isinstance(theta_hat, Tensor) else theta_hat, p)
    refit_config = replace(config, theta_init=[float(v) for v in start])

    rng = np.random.default_rng(seed)
    G_buf, Hs_buf = torch.empty_like(G), torch.empty_like(Hs)
    thetas: list[list[float]] = []
    statuses: dict[str, int] = {}
    rejected: list[dict[str, Any]] = []
    began = time.perf_counter()
    with _quiet_refits():
        for b in tqdm(range(n_resamples), desc="bootstrap theta", leave=False):
            rows = torch.from_numpy(rng.integers(0, n, size=n)).to(G.device)
            torch.index_select(G, 0, rows, out=G_buf)
            torch.index_select(Hs, 0, rows, out=Hs_buf)
            fit = fit_irl(G_buf, Hs_buf, refit_config, names)
            statuses[fit.status] = statuses.get(fit.status, 0) + 1
            if fit.status in ACCEPTED_STATUSES:
                thetas.append([float(v) for v in fit.theta])
            else:
                rejected.append({"resample": b, "status": fit.status, "message": fit.message})
    seconds = (time.perf_counter() - began) / n_resamples
    log.info(
        "bootstrap of theta: %d of %d refits accepted (%s), %.2f s per refit",
        len(thetas), n_resamples, statuses, seconds,
    )  # fmt: skip

    array = np.asarray(thetas, dtype=float).reshape(-1, p)
    return _summarised(
        names, start, n, seed, confidence, array, statuses, rejected, "refit", n_resamples
    )


def _summarised(
    names: list[str],
    start: np.ndarray,
    n: int,
    seed: int,
    confidence: float,
    thetas: np.ndarray,
    statuses: dict[str, int],
    rejected: list[dict[str, Any]],
    method: str,
    n_resamples: int,
) -> BootstrapResult:
    """A :class:`BootstrapResult` of the resampled weights ``thetas`` (M, p)."""
    p = len(names)
    array = np.asarray(thetas, dtype=float).reshape(-1, p)
    low, high = _percentile_interval(array, confidence)
    cov, corr = _covariance_and_correlation(array)
    at_bound = (array <= 0).mean(0) if len(array) else np.full(p, math.nan)
    return BootstrapResult(
        feature_names=names,
        theta_hat=[float(v) for v in start],
        n_demonstrations=n,
        n_resamples=n_resamples,
        seed=seed,
        confidence=confidence,
        thetas=array.tolist(),
        statuses=statuses,
        rejected=rejected,
        low=low.tolist(),
        high=high.tolist(),
        se=np.sqrt(np.diag(cov)).tolist(),
        at_bound_fraction=at_bound.tolist(),
        covariance=cov.tolist(),
        correlation=corr.tolist(),
        method=method,
    )


def used_demonstrations(G: Tensor, Hs: Tensor, result: IRLResult) -> tuple[Tensor, Tensor]:
    """The rows of G (N, p, D) and Hs (N, p, D, D) that ``result``'s fit used (not excluded)."""
    excluded = {int(e["index"]) for e in result.excluded}
    if not excluded:
        return G, Hs
    keep = torch.tensor([i not in excluded for i in range(G.shape[0])], device=G.device)
    return G[keep], Hs[keep]


def linearised_bootstrap(
    G: Tensor,
    Hs: Tensor,
    result: IRLResult,
    *,
    n_resamples: int = 2000,
    seed: int = 0,
    confidence: float = 0.95,
) -> BootstrapResult:
    """One-step (linearised) bootstrap of ``result``'s theta over the demonstrations.

    G (N, p, D), Hs (N, p, D, D): the demonstrations ``result`` was fitted on (those it
    excluded are dropped here too). Resample b draws counts c_b (N,) ~ Multinomial(N, 1/N)
    from ``numpy.random.default_rng(seed)``; its weights are
    theta_b = max(0, theta_hat + Sigma_free sum_n (c_bn - 1) dL_n/dtheta_free), weights at
    the bound staying 0 (module docstring). Same seed, same result.
    """
    _check_start(np.asarray(result.theta, dtype=float), len(result.theta))
    G, Hs = used_demonstrations(G, Hs, result)
    scores = laplace_value_and_grad(result.theta, G, Hs, result.theta_r).grad.cpu().numpy()
    return linearised_bootstrap_scores(
        scores, result, n_resamples=n_resamples, seed=seed, confidence=confidence
    )


def linearised_bootstrap_scores(
    scores: np.ndarray,
    result: IRLResult,
    *,
    n_resamples: int = 2000,
    seed: int = 0,
    confidence: float = 0.95,
) -> BootstrapResult:
    """:func:`linearised_bootstrap` from the per-demonstration scores (N, p) at ``result``'s
    theta and its covariance: any likelihood's, e.g. the fit at the planner's optimum
    (``OptimumResult.scores``, covariance from the Fisher information)."""
    names = list(result.feature_names)
    if n_resamples < 2:
        raise ConfigError(f"n_resamples must be >= 2, got {n_resamples}")
    normal_quantile(confidence)
    theta = np.asarray(result.theta, dtype=float)
    start = _check_start(theta, len(theta))
    scores = np.asarray(scores, dtype=float).reshape(-1, len(theta))
    n = scores.shape[0]
    if n == 0:
        raise ConfigError("the linearised bootstrap needs the scores of at least one demonstration")
    free = np.flatnonzero(theta > 0)
    cov = as_float_array(result.covariance)[np.ix_(free, free)]
    rng = np.random.default_rng(seed)
    counts = rng.multinomial(n, np.full(n, 1.0 / n), size=n_resamples)  # (B, N)
    thetas = np.tile(theta, (n_resamples, 1))
    if free.size and np.isfinite(cov).all():
        steps = (counts - 1.0) @ scores[:, free] @ cov  # (B, free); Sigma is symmetric
        thetas[:, free] = np.clip(theta[free] + steps, 0.0, None)
    else:
        thetas[:, free] = math.nan
    return _summarised(
        names, start, n, seed, confidence, thetas, {"linearised": n_resamples}, [],
        "linearised", n_resamples,
    )  # fmt: skip
