"""The two-stage bootstrap of the MEE improvement (``two_stage`` in conf/evaluate.yaml).

For each requested comparison (a, b) and split, both models plan the split's scenarios under
the weights of the first ``resamples`` resamples of their bootstrap of theta
(``irl/{model}-bootstrap.json``);
:func:`unpred.evaluation.two_stage_intervals.two_stage_interval` turns
the per-trajectory differences into an interval that covers the training sample's variability
as well as the test sample's. The resampled MEEs of each model are cached in
``plans/{model}-{split}-resampled.pt`` (B, N), so a second comparison with the same model
plans nothing again. Writes ``results/two_stage_{split}.{md,csv}`` and returns metrics
``{split}/two_stage/{a}_vs_{b}/{point,ci_low,ci_high,share_positive,n_resamples}`` for the mean and
``{split}/two_stage_median/...`` for the median (``two_stage.statistics``).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import pandas as pd
import torch

from unpred.data.scenarios import ScenarioBatch
from unpred.evaluation.metrics import mean_euclidean_error
from unpred.evaluation.two_stage_intervals import STATISTICS, two_stage_intervals, two_stage_verdict
from unpred.pipeline.cache import record
from unpred.pipeline.models import model_specs
from unpred.pipeline.stages import FittedReward, ScenarioSets, torch_device
from unpred.planning.planner import PlannerConfig, plan
from unpred.reward.linear import LinearReward
from unpred.utils.artefacts import (
    atomic_write_text,
    fingerprint,
    load_tensors,
    save_tensors,
    stored_fingerprint,
)
from unpred.utils.errors import ConfigError

log = logging.getLogger("unpred.pipeline")


def resample_indices(bootstrap: dict[str, Any]) -> list[int]:
    """Resample number of each stored theta of a bootstrap: those whose refit was not rejected."""
    rejected = {int(r["resample"]) for r in bootstrap.get("rejected") or []}
    return [b for b in range(int(bootstrap["n_resamples"])) if b not in rejected]


def paired_resamples(a: FittedReward, b: FittedReward, count: int) -> tuple[list[int], str | None]:
    """(up to ``count`` resample numbers both bootstraps hold, None), or ([], why not).

    Two bootstraps share their resamples when they drew them with the same seed over the same
    demonstrations (:func:`unpred.irl.uncertainty.linearised_bootstrap`, ``bootstrap_theta``).
    """
    boots = (a.bootstrap, b.bootstrap)
    if any(boot is None for boot in boots):
        return [], "no bootstrap of theta (irl_bootstrap.resamples = 0 or the fit failed)"
    keys = ("seed", "n_demonstrations", "method", "n_resamples")
    differing = [k for k in keys if boots[0][k] != boots[1][k]]
    excluded = [sorted(int(e["index"]) for e in m.result.get("excluded") or []) for m in (a, b)]
    if differing or excluded[0] != excluded[1]:
        what = ", ".join(differing) or "the demonstrations the fits excluded"
        return [], f"the bootstraps of {a.name} and {b.name} differ in {what}"
    shared = sorted(set(resample_indices(boots[0])) & set(resample_indices(boots[1])))
    return shared[:count], None


def resampled_mee(
    cfg: dict[str, Any],
    scenes: ScenarioSets,
    fitted: FittedReward,
    split: str,
    resamples: list[int],
    run_dir: Path,
    batch_scenarios: int,
) -> torch.Tensor:
    """(len(resamples), N) MEE of the split's plans under the bootstrap weights ``resamples``."""
    planner_cfg = {k: v for k, v in cfg["planner"].items() if k != "_target_"}
    boot = fitted.bootstrap
    fp = fingerprint(
        {
            "planner": planner_cfg,
            "split": split,
            "resamples": resamples,
            "bootstrap": {k: boot[k] for k in ("seed", "method", "n_resamples")},
        },
        parents=[scenes.fingerprint, fitted.fingerprint],
    )
    path = run_dir / "plans" / f"{fitted.name}-{split}-resampled.pt"
    label = f"plans/{fitted.name}/{split}/resampled"
    if stored_fingerprint(path) == fp:
        record(label, "reused", path)
        return load_tensors(path, fp)[0]["mee"]
    position = {r: i for i, r in enumerate(resample_indices(boot))}
    thetas = torch.tensor(boot["thetas"], dtype=torch.float64)[[position[r] for r in resamples]]
    batch = scenes[split].to(torch_device(cfg))
    mee = mee_under_weights(
        batch, fitted.reward, thetas, PlannerConfig.from_mapping(planner_cfg), batch_scenarios
    )
    save_tensors(path, {"mee": mee}, {"model": fitted.name, "resamples": resamples}, fp)
    record(label, "computed", path)
    return mee


def mee_under_weights(
    batch: ScenarioBatch,
    reward: LinearReward,
    thetas: torch.Tensor,
    planner: PlannerConfig,
    batch_scenarios: int = 4000,
) -> torch.Tensor:
    """(B, N) MEE of the plans of ``batch`` under each weight vector of ``thetas`` (B, p).

    The scenes are stacked once per weight vector and planned together, at most
    ``batch_scenarios`` scenarios per optimiser call; ``reward`` gives the features and the
    normaliser. Returned on the CPU.
    """
    n = len(batch)
    per_call = max(1, batch_scenarios // max(n, 1))
    rows = []
    for start in range(0, len(thetas), per_call):
        chunk = thetas[start : start + per_call].to(batch.ego_states.device)
        stacked = ScenarioBatch.concat([batch] * len(chunk))
        out = plan(stacked, reward, planner, theta=chunk.repeat_interleave(n, dim=0))
        rows.append(mean_euclidean_error(out.states, stacked.ego_states).view(len(chunk), n))
        n_bad = int((~out.converged).sum())
        if n_bad:
            log.warning(
                "%d of %d plans under resampled weights did not converge", n_bad, len(stacked)
            )
    return torch.cat(rows).cpu() if rows else torch.zeros(0, n, dtype=torch.float64)


def metric_group(statistic: str) -> str:
    """The metrics group of ``statistic``: ``two_stage`` (mean) or ``two_stage_<statistic>``."""
    return "two_stage" if statistic == "mean" else f"two_stage_{statistic}"


def two_stage_report(
    eval_cfg: dict[str, Any],
    cfg: dict[str, Any],
    sources: dict[str, ScenarioSets],
    rewards: dict[str, FittedReward],
    split: str,
    mee: dict[str, torch.Tensor],
    run_dir: Path,
) -> tuple[dict[str, float], str]:
    """Two-stage intervals of the configured comparisons on ``split``; (metrics, text).

    ``mee``: model -> (N,) MEE of its plans under the fitted weights (the point estimate).
    """
    options = eval_cfg.get("two_stage") or {}
    count = int(options.get("resamples", 0))
    if count == 0 or split not in (options.get("splits") or []):
        return {}, ""
    if count < 2:
        raise ConfigError(f"two_stage.resamples must be 0 or >= 2, got {count}")
    specs = model_specs(cfg)
    seed = int(cfg["seed"])
    confidence = float(options.get("confidence", 0.95))
    statistics = [str(s) for s in options.get("statistics") or ["mean"]]
    unknown = [s for s in statistics if s not in STATISTICS]
    if unknown:
        raise ConfigError(f"two_stage.statistics: {unknown}; expected some of {sorted(STATISTICS)}")
    rows, lines, metrics = [], [], {}
    for pair in options.get("comparisons") or []:
        a, b = (str(m) for m in pair)
        missing = [m for m in (a, b) if m not in rewards]
        if missing:
            raise ConfigError(
                f"two_stage.comparisons: {missing} not among the models {sorted(rewards)}"
            )
        shared, reason = paired_resamples(rewards[a], rewards[b], count)
        if reason is not None:
            log.warning("two-stage %s vs %s on %s: %s", a, b, split, reason)
            lines.append(f"- {a} vs {b}: no two-stage interval: {reason}.")
            continue
        resampled = {
            m: resampled_mee(
                cfg,
                sources[specs[m].scenes_source],
                rewards[m],
                split,
                shared,
                run_dir,
                int(options.get("batch_scenarios", 4000)),
            )
            for m in (a, b)
        }
        intervals = two_stage_intervals(
            resampled[a] - resampled[b],
            mee[a] - mee[b],
            statistics,
            confidence=confidence,
            seed=seed,
        )
        for statistic, stats in intervals.items():
            rows.append({"model_a": a, "model_b": b, **stats})
            lines.append(f"- {two_stage_verdict(a, b, stats['point'], stats)}")
            stem = f"{split}/{metric_group(statistic)}/{a}_vs_{b}"
            for key in ("point", "ci_low", "ci_high", "share_positive", "n_resamples"):
                metrics[f"{stem}/{key}"] = float(stats[key])
    title = f"## Two-stage bootstrap of the MEE differences on the {split} lane changes"
    intro = (
        "Each joint resample takes the weights learned on one bootstrap resample of the "
        "training demonstrations (the same resample for both rewards), plans the "
        f"{split} lane changes under them and resamples those trajectories once: the interval "
        "covers the training sample's variability as well as the test sample's."
    )
    text = "\n".join([title, "", intro, "", *lines, ""])
    results = run_dir / "results"
    atomic_write_text(results / f"two_stage_{split}.md", text)
    atomic_write_text(results / f"two_stage_{split}.csv", pd.DataFrame(rows).to_csv(index=False))
    return metrics, text
