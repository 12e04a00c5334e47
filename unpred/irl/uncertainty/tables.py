"""Tables of the IRL weights with their intervals, and the correlations of paired weights
(docs/method/irl.md).

Correlations: phi_pz is phi_p with each gap shrunk by c_p z^2 (phi_fz likewise phi_f), so with
small z their gradients are nearly parallel; the data then fix theta_p + theta_pz far better
than either weight, and the two weights are strongly negatively correlated. A correlation
near -1 says the split between the pair is not identified, whatever each interval says.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd

from unpred.irl.result import IRLResult
from unpred.irl.uncertainty.bootstrap import BootstrapResult
from unpred.irl.uncertainty.wald import as_float_array, wald_intervals
from unpred.utils.errors import DataError

CORRELATION_PAIRS = (("phi_p", "phi_pz"), ("phi_f", "phi_fz"))
TABLE_COLUMNS = ("theta", "se", "wald_low", "wald_high", "boot_low", "boot_high", "boot_se")
MISSING_CELL = "–"  # no interval: a weight at the bound, or no bootstrap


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
    info_cov = as_float_array(result.covariance) if result.covariance else np.full((p, p), math.nan)
    boot_cov = np.full((p, p), math.nan)
    if boot is not None:
        _check_features(features, boot.feature_names, "the bootstrap")
        boot_cov = as_float_array(boot.covariance)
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
