"""Uncertainty of the learned reward weights theta_w (5) and theta_w+ (7) (SPEC 6).

Notation
- N demonstrations, p features, D = 2K flattened actions; G (N, p, D) and Hs (N, p, D, D) the
  per-feature gradients and Hessians of :mod:`unpred.irl`.
- theta_hat (p,): the maximum-likelihood weights, theta >= 0; the free weights are those with
  theta_j > 0, the others sit at the bound 0.
- I = -d2(sum_n L_n)/dtheta^2 over the free weights: the observed information;
  Sigma = I^-1 (p, p) is ``IRLResult.covariance`` (theta_r held fixed).
- z = Phi^-1((1 + confidence) / 2), the two-sided normal quantile.

Two intervals per weight:
- Wald: theta_j +- z sqrt(Sigma_jj), clipped at 0 from below (theta >= 0). It is the
  asymptotic normal interval of a free weight; a weight at the bound has none (below).
- Bootstrap: B resamples of the N demonstrations, drawn with replacement, each refitted by
  :func:`unpred.irl.fit_irl` from theta_hat's direction (``method: refit``); the percentile
  interval, standard deviation, covariance and correlation of the refitted weights. It
  assumes no normality and copes with the bound: a weight that is 0 in many resamples gets
  a lower end of 0.
- Linearised bootstrap (``method: linearised``, :func:`linearised_bootstrap`): the same
  resamples, each solved by one Newton step from theta_hat with the full-data information,
  theta_b = max(0, theta_hat + Sigma sum_n (c_bn - 1) dL_n/dtheta) over the free weights
  (c_bn: how often resample b drew demonstration n). It needs the per-demonstration
  gradients once and costs microseconds per resample, so thousands of resamples are cheap;
  it is the one-step bootstrap of the M-estimator (first order in 1/sqrt(N), like Wald),
  but keeps the bound and the empirical, possibly skewed, distribution of the scores.

Correlations: phi_pz is phi_p with each gap shrunk by c_p z^2 (phi_fz likewise phi_f), so with
small z their gradients are nearly parallel; the data then fix theta_p + theta_pz far better
than either weight, and the two weights are strongly negatively correlated. A correlation
near -1 says the split between the pair is not identified, whatever each interval says.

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
import pandas as pd
import scipy.stats
import torch
from torch import Tensor
from tqdm.auto import tqdm

from unpred.irl.solver import IRLConfig, IRLResult, _json_safe, fit_irl, laplace_value_and_grad
from unpred.utils.errors import ConfigError, DataError

log = logging.getLogger(__name__)

ACCEPTED_STATUSES = ("converged", "regularised")
CORRELATION_PAIRS = (("phi_p", "phi_pz"), ("phi_f", "phi_fz"))
TABLE_COLUMNS = ("theta", "se", "wald_low", "wald_high", "boot_low", "boot_high", "boot_se")
MISSING_CELL = "–"  # no interval: a weight at the bound, or no bootstrap


def _normal_quantile(confidence: float) -> float:
    """z with P(|N(0, 1)| <= z) = confidence."""
    if not 0.0 < confidence < 1.0:
        raise ConfigError(f"confidence must be in (0, 1), got {confidence}")
    return float(scipy.stats.norm.ppf(0.5 * (1.0 + confidence)))


def _as_float_array(values: Sequence[Any]) -> np.ndarray:
    """A list with None entries (JSON's missing values) as a float array with NaN there."""
    return np.array([[math.nan if v is None else v for v in row] for row in values], dtype=float)


# --------------------------------------------------------------------------------------------
# Wald intervals from the observed information
# --------------------------------------------------------------------------------------------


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
    z = _normal_quantile(confidence)
    theta = np.asarray(result.theta, dtype=float)
    if len(result.standard_errors) != len(theta):
        nan = np.full(len(theta), math.nan)
        return nan, nan.copy()
    se = np.array([math.nan if s is None else s for s in result.standard_errors], dtype=float)
    low = np.clip(theta - z * se, 0.0, None)  # NaN stays NaN
    return low, theta + z * se


# --------------------------------------------------------------------------------------------
# Bootstrap over demonstrations
# --------------------------------------------------------------------------------------------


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
        _normal_quantile(confidence)  # validates the level
        return _percentile_interval(self.theta_array(), confidence)

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe: non-finite floats become None."""
        return _json_safe(asdict(self))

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
    _normal_quantile(confidence)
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
    names = list(result.feature_names)
    if n_resamples < 2:
        raise ConfigError(f"n_resamples must be >= 2, got {n_resamples}")
    _normal_quantile(confidence)
    theta = np.asarray(result.theta, dtype=float)
    start = _check_start(theta, len(theta))
    G, Hs = used_demonstrations(G, Hs, result)
    n = G.shape[0]
    scores = laplace_value_and_grad(theta, G, Hs, result.theta_r).grad.cpu().numpy()  # (N, p)
    free = np.flatnonzero(theta > 0)
    cov = _as_float_array(result.covariance)[np.ix_(free, free)]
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


# --------------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------------


def _check_features(features: Sequence[str], names: Sequence[str], what: str) -> None:
    if names and list(names) != list(features):
        raise DataError(f"{what} has the features {list(names)}, not {list(features)}")


def weight_table(
    features: Sequence[str],
    result: IRLResult,
    boot: BootstrapResult | None = None,
    confidence: float = 0.95,
) -> pd.DataFrame:
    """One row per feature (index ``feature``) with the columns :data:`TABLE_COLUMNS`.

    theta, se (NaN at the bound), wald_low / wald_high (:func:`wald_intervals`), and
    boot_low / boot_high / boot_se from ``boot`` at the same ``confidence`` (NaN without one).
    ``df.attrs`` holds confidence, status, n_resamples and n_accepted.
    """
    features = list(features)
    _check_features(features, result.feature_names, "the IRL result")
    if len(result.theta) != len(features):
        raise DataError(f"the IRL result has {len(result.theta)} weights for {features}")
    low, high = wald_intervals(result, confidence)
    se = [math.nan if s is None else s for s in result.standard_errors] or [math.nan] * len(low)
    nan = np.full(len(features), math.nan)
    boot_low, boot_high, boot_se = nan, nan, nan
    if boot is not None:
        _check_features(features, boot.feature_names, "the bootstrap")
        boot_low, boot_high = boot.interval(confidence)
        boot_se = np.array([math.nan if v is None else v for v in boot.se], dtype=float)
    df = pd.DataFrame(
        {
            "theta": result.theta,
            "se": se,
            "wald_low": low,
            "wald_high": high,
            "boot_low": boot_low,
            "boot_high": boot_high,
            "boot_se": boot_se,
        },
        index=pd.Index(features, name="feature"),
    )
    df.attrs.update(
        confidence=confidence,
        status=result.status,
        n_resamples=0 if boot is None else boot.n_resamples,
        n_accepted=0 if boot is None else boot.n_accepted,
    )
    return df


def _correlation(cov: np.ndarray, i: int, j: int) -> float:
    denominator = math.sqrt(cov[i, i] * cov[j, j]) if cov[i, i] * cov[j, j] > 0 else math.nan
    return float(np.clip(cov[i, j] / denominator, -1.0, 1.0))  # NaN stays NaN


def weight_correlations(
    features: Sequence[str], result: IRLResult, boot: BootstrapResult | None = None
) -> dict[str, dict[str, float]]:
    """Correlation of the weights of (phi_p, phi_pz) and (phi_f, phi_fz), where both are present.

    Returns ``{"phi_p~phi_pz": {"information": r, "bootstrap": r}, ...}``: from the observed
    information's covariance (NaN where a weight is at the bound or the information is
    singular) and from the bootstrap's (NaN without one, or where a weight never varies).
    """
    features = list(features)
    _check_features(features, result.feature_names, "the IRL result")
    p = len(features)
    info_cov = (
        _as_float_array(result.covariance) if result.covariance else np.full((p, p), math.nan)
    )
    boot_cov = np.full((p, p), math.nan)
    if boot is not None:
        _check_features(features, boot.feature_names, "the bootstrap")
        boot_cov = _as_float_array(boot.covariance)
    out: dict[str, dict[str, float]] = {}
    for a, b in CORRELATION_PAIRS:
        if a in features and b in features:
            i, j = features.index(a), features.index(b)
            out[f"{a}~{b}"] = {
                "information": _correlation(info_cov, i, j),
                "bootstrap": _correlation(boot_cov, i, j),
            }
    return out


def _number(value: float) -> str:
    return MISSING_CELL if math.isnan(value) else f"{value:.4g}"


def _interval_cell(low: float, high: float) -> str:
    if math.isnan(low) or math.isnan(high):
        return MISSING_CELL
    return f"[{low:.4g}, {high:.4g}]"


def _model_markdown(
    model: str, table: pd.DataFrame, correlations: Mapping[str, Mapping[str, float]]
) -> list[str]:
    missing = [c for c in TABLE_COLUMNS if c not in table.columns]
    if missing:
        raise DataError(f"not a weight table: columns {missing} are missing", column=model)
    level = f"{100 * table.attrs.get('confidence', 0.95):g} %"
    header = ("Feature", "theta", "SE", f"Wald {level} CI", f"Bootstrap {level} CI", "Bootstrap SE")
    lines = [f"#### {model}", "", "| " + " | ".join(header) + " |"]
    lines.append("|" + "|".join([":---"] + ["---:"] * (len(header) - 1)) + "|")
    for feature, row in table.iterrows():
        cells = [
            str(feature),
            _number(row.theta),
            _number(row.se),
            _interval_cell(row.wald_low, row.wald_high),
            _interval_cell(row.boot_low, row.boot_high),
            _number(row.boot_se),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    n_boot = f"{table.attrs.get('n_accepted', 0)} of {table.attrs.get('n_resamples', 0)}"
    status = table.attrs.get("status", "?")
    lines += ["", f"IRL status: {status}; bootstrap resamples used: {n_boot}."]
    for pair, values in correlations.items():
        a, b = pair.split("~")
        lines.append(
            f"- correlation of the weights of {a} and {b}: "
            f"{_number(values['information'])} (observed information), "
            f"{_number(values['bootstrap'])} (bootstrap)"
        )
    return lines + [""]


def format_weights_markdown(
    tables: Mapping[str, tuple[pd.DataFrame, Mapping[str, Mapping[str, float]]]], title: str
) -> str:
    """One table per reward model (``tables[model] = (weight_table, weight_correlations)``).

    Each lists theta with its standard error and both intervals beside it, then a line per
    correlation pair; a legend at the end says how the intervals were made.
    """
    if not tables:
        raise DataError("no reward models to tabulate")
    lines = [f"### {title}", ""]
    for model, (table, correlations) in tables.items():
        lines += _model_markdown(model, table, correlations)
    lines += [
        "Wald: theta ± z SE from the observed information, clipped at 0; "
        f"{MISSING_CELL} for a weight at the bound 0, where the estimator is not normal. "
        "Bootstrap: percentile interval and standard deviation of theta over demonstrations "
        "resampled with replacement (refitted, or one Newton step from theta for the "
        "linearised bootstrap).",
        "",
    ]
    return "\n".join(lines)
