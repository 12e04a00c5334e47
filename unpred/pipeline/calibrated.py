"""What "significant" means under a run's tables: the measured error rates of its effect test.

The calibration study (docs/selfcheck.md, "Calibration") replicates the well-specified
known-answer check and reports, per configuration of the method, how often the z reward is
found better than the baseline and the placebo when the effect is planted (power) and when it
is absent (false-positive rate), in ``docs/selfcheck/calibration/report/calibration.json``.
:func:`calibration_note` finds the calibrated configuration whose options are the run's and
says its rates in one line under the tables, or says that the run's options are not
calibrated (or measured on too few replicates, ``enough_replicates``) and which are.

Matched: the likelihood (``irl.method``), the z features' hyperparameters as the replicates
used them (``features.c_p``, ``c_f``, ``z_shrink``, ``z_features``), the z source of the
unpredictability-aware model (``observed``) and how the two-stage plans are made
(``two_stage.plans``). A calibration on the synthetic well-specified world is not one on
NGSIM or highD: it says how the test behaves when the model is right.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from unpred.irl.estimator import DEMONSTRATION
from unpred.utils.cli import CONF_DIR

CALIBRATION_REPORT = (
    Path(CONF_DIR).parent / "docs" / "selfcheck" / "calibration" / "report" / "calibration.json"
)
"""The committed report of the calibration study (``unpred.experiments.calibration_report``)."""

FEATURE_KEYS = ("c_p", "c_f", "z_shrink", "z_features")
FORMER_PLANS = "cold"
"""``two_stage.plans`` of records and configs from before the option existed."""


def run_options(cfg: Mapping[str, Any], eval_cfg: Mapping[str, Any] | None) -> dict[str, Any]:
    """The options of a run that a calibrated configuration must share (module docstring)."""
    features = cfg.get("features") or {}
    irl = cfg.get("irl") or {}
    two_stage = (eval_cfg or {}).get("two_stage") or {}
    return {
        "estimator": irl.get("method") or DEMONSTRATION,
        "z": "observed",
        "plans": two_stage.get("plans") or FORMER_PLANS,
        **{key: features.get(key) for key in FEATURE_KEYS},
    }


def calibrated_options(row: Mapping[str, Any]) -> dict[str, Any]:
    """The same keys for one configuration of ``calibration.json`` (its features as the
    replicates ran them, which ``features`` records)."""
    options = row["options"]
    features = row.get("features") or {}
    return {
        "estimator": options.get("estimator", DEMONSTRATION),
        "z": options.get("z"),
        "plans": options.get("plans") or FORMER_PLANS,
        **{key: features.get(key, options.get(key)) for key in FEATURE_KEYS},
    }


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, int | float) and isinstance(b, int | float):
        return abs(float(a) - float(b)) <= 1e-9 * max(abs(float(a)), abs(float(b)), 1.0)
    return a == b


def _rates(row: Mapping[str, Any]) -> str:
    def share(key: str, n: int) -> str:
        value, (low, high) = row[key], row[f"{key}_ci"]
        if value is None:
            return "not measured"
        return f"{value:.2f} [{low:.2f}, {high:.2f}] of {n}"

    return (
        f"power {share('power', row['n_planted'])} planted replicates, false-positive rate "
        f"{share('false_positive_rate', row['n_null'])} null ones"
    )


def _spell(options: Mapping[str, Any]) -> str:
    return ", ".join(
        f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in options.items()
    )


def calibration_note(
    cfg: Mapping[str, Any],
    eval_cfg: Mapping[str, Any] | None,
    report: Path = CALIBRATION_REPORT,
) -> str:
    """One line: the measured power and false-positive rate of the effect test with the run's
    options, or that they are not calibrated (and the calibrated options)."""
    if not report.is_file():
        return f"Effect test: not calibrated (no calibration report at {report})."
    rows = json.loads(report.read_text())
    ours = run_options(cfg, eval_cfg)
    where = "docs/selfcheck/calibration, well-specified world"
    for row in rows:
        theirs = calibrated_options(row)
        if all(_same(ours[k], theirs[k]) for k in ours):
            if row.get("enough_replicates", True):
                return f"Effect test calibrated with these options ({where}): {_rates(row)}."
            return (
                f"Effect test: these options are measured on too few replicates to be "
                f"calibrated ({where}): {_rates(row)}."
            )
    known = "; ".join(
        f"{_spell(calibrated_options(r))}: {_rates(r)}"
        for r in rows
        if r.get("enough_replicates", True)
    )
    return (
        f"Effect test: not calibrated with these options ({_spell(ours)}); calibrated "
        f"({where}): {known or 'none yet'}."
    )
