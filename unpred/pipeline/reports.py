"""The reports of a run beyond Tables I/II: learned weights with their intervals and the paired
comparisons of every reward."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from unpred.evaluation.statistics import comparison_table, format_comparisons_markdown, verdict
from unpred.irl.estimator import result_from_dict
from unpred.irl.uncertainty import (
    BootstrapResult,
    format_weights_markdown,
    weight_correlations,
    weight_table,
)
from unpred.pipeline.models import AWARE, BASELINE, model_specs
from unpred.pipeline.provenance import options_note
from unpred.pipeline.stages import FittedReward, IRLBootstrapConfig
from unpred.utils.artefacts import atomic_write_text
from unpred.utils.errors import ConfigError
from unpred.utils.options import build

log = logging.getLogger("unpred")


@dataclass(frozen=True)
class StatisticsConfig:
    """The paired comparisons of the results tables (``statistics`` of evaluate.py): MEE
    differences per trajectory, bootstrapped over trajectories, and the Wilcoxon test."""

    n_resamples: int = 10000
    confidence: float = 0.95

    def __post_init__(self) -> None:
        if self.n_resamples < 1:
            raise ConfigError(f"statistics.n_resamples must be >= 1, got {self.n_resamples}")
        if not 0.0 < self.confidence < 1.0:
            raise ConfigError(f"statistics.confidence must be in (0, 1), got {self.confidence}")


def write_weights(rewards: dict[str, FittedReward], results_dir: Path, cfg) -> dict[str, float]:
    """results/weights.{md,csv}: every theta with Wald and bootstrap intervals beside it.

    Returns the correlations of the (phi_p, phi_pz) and (phi_f, phi_fz) weights as metrics.
    """
    import pandas as pd

    confidence = build(IRLBootstrapConfig, cfg.get("irl_bootstrap"), "irl_bootstrap").confidence
    tables, frames, metrics = {}, [], {}
    for name, fitted in rewards.items():
        result = result_from_dict(fitted.result)
        if result.status not in ("converged", "regularised", "not_converged"):
            continue
        boot = BootstrapResult.from_dict(fitted.bootstrap) if fitted.bootstrap else None
        features = list(fitted.reward.features)
        table = weight_table(features, result, boot, confidence)
        correlations = weight_correlations(features, result, boot)
        label = name
        if result.method != "demonstration":
            label = f"{name} (fitted at the planner's optimum; Wald from the Fisher information)"
        tables[label] = (table, correlations)
        frames.append(table.reset_index().assign(model=name))
        for pair, values in correlations.items():
            for kind, value in values.items():
                metrics[f"irl/{name}/correlation/{pair}/{kind}"] = value
    if tables:
        level = int(round(100 * confidence))
        text = format_weights_markdown(tables, f"Learned weights with {level} % intervals")
        text += options_note(cfg, model_specs(cfg)) + "\n"
        atomic_write_text(results_dir / "weights.md", text)
        atomic_write_text(
            results_dir / "weights.csv", pd.concat(frames, ignore_index=True).to_csv(index=False)
        )
    return {k: float(v) for k, v in metrics.items() if v == v}  # NaN: undefined, left out


def write_paired(
    per_dataset, models: list[str], stem: Path, split: str, eval_cfg, cfg
) -> tuple[dict[str, float], str]:
    """Paired bootstrap/Wilcoxon comparisons of a split: w vs w+, and each control against both.

    Returns the pooled rows as metrics (``{split}/diff_*`` for w vs w+,
    ``{split}/{a}_vs_{b}/*`` for the others) and the verdict text.
    """

    stats = build(StatisticsConfig, eval_cfg.get("statistics"), "statistics")
    extra = models[2:]
    comparisons = [(BASELINE, AWARE)]
    comparisons += [(BASELINE, c) for c in extra] + [(c, AWARE) for c in extra]
    df = comparison_table(
        per_dataset,
        comparisons,
        n_resamples=stats.n_resamples,
        confidence=stats.confidence,
        seed=int(cfg["seed"]),
    )
    verdicts = [verdict(df, BASELINE, AWARE)] + [verdict(df, c, AWARE) for c in extra]
    title = f"Paired MEE differences on the {split} lane changes"
    text = format_comparisons_markdown(df, title, verdicts)
    text += "\n" + options_note(cfg, model_specs(cfg)) + "\n"
    atomic_write_text(stem.with_suffix(".md"), text)
    atomic_write_text(stem.with_suffix(".csv"), df.to_csv(index=False))
    metrics = {}
    pooled = df[df["dataset"] == "pooled"]
    for row in pooled.itertuples():
        prefix = (
            f"{split}/diff"
            if (row.model_a, row.model_b) == (BASELINE, AWARE)
            else f"{split}/{row.model_a}_vs_{row.model_b}/diff"
        )
        metrics[f"{prefix}_mean"] = float(row.mean_diff)
        metrics[f"{prefix}_ci_low"] = float(row.ci_low)
        metrics[f"{prefix}_ci_high"] = float(row.ci_high)
        key = f"{split}/wilcoxon_p" if prefix == f"{split}/diff" else f"{prefix}_wilcoxon_p"
        metrics[key] = float(row.wilcoxon_p)
    summary = "\n".join([f"{split}: {v}" for v in verdicts])
    return metrics, summary + "\n"
