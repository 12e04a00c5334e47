"""The two-stage bootstrap of the MEE improvement (``two_stage`` in conf/evaluate.yaml).

For each requested comparison (a, b) and split, both models plan the split's scenarios under
the weights of the first ``resamples`` resamples of their bootstrap of theta
(``irl/{model}-bootstrap.json``);
:func:`unpred.evaluation.two_stage_intervals.two_stage_interval` turns
the per-trajectory differences into an interval that covers the training sample's variability
as well as the test sample's. The resampled MEEs of each model are cached in
``plans/{model}-{split}-resampled.pt`` (B, N), so a second comparison with the same model
plans nothing again. ``plans: continued`` (the default) starts every resampled plan from the
model's plan under its fitted weights instead of the planner's neutral start (``cold``);
``plans: linearised`` moves the fitted plan by its first-order change in theta
(:mod:`unpred.planning.continuation`). Writes ``results/two_stage_{split}.{md,csv}`` and
returns metrics ``{split}/two_stage/{a}_vs_{b}/{point,ci_low,ci_high,share_positive,n_resamples}``
for the mean and ``{split}/two_stage_median/...`` for the median (``two_stage.statistics``).
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
import torch

from unpred.data.scenarios import ScenarioBatch
from unpred.evaluation.metrics import mean_euclidean_error
from unpred.evaluation.two_stage_intervals import STATISTICS, two_stage_intervals, two_stage_verdict
from unpred.pipeline.cache import record
from unpred.pipeline.calibrated import calibration_note
from unpred.pipeline.models import model_specs
from unpred.pipeline.provenance import options_note
from unpred.pipeline.run import Tabulated, tabulate
from unpred.pipeline.stages import FittedReward, Plans, ScenarioSets, torch_device
from unpred.planning.continuation import continued_plans, fitted_factors, linearised_plans
from unpred.planning.planner import PlannerConfig, plan
from unpred.reward.dynamics import rollout
from unpred.reward.linear import LinearReward
from unpred.utils.artefacts import (
    atomic_write_text,
    fingerprint,
    load_tensors,
    save_tensors,
    stored_fingerprint,
)
from unpred.utils.errors import ConfigError
from unpred.utils.options import build

log = logging.getLogger("unpred.pipeline")

PLAN_STARTS = ("cold", "continued", "linearised")
"""How the two-stage interval's plans are made: from the planner's neutral starts, continued
from the fitted plan, or the fitted plan moved by its first-order change in theta."""


def check_plans(plans: str, where: str) -> str:
    """``plans`` if it is one of ``PLAN_STARTS``; a ConfigError naming ``where`` otherwise."""
    if plans not in PLAN_STARTS:
        raise ConfigError(f"{where}={plans!r}; expected one of {PLAN_STARTS}")
    return plans


@dataclass(frozen=True)
class TwoStageConfig:
    """The two-stage bootstrap of evaluate.py (``two_stage``).

    - resamples: joint resamples, planned under the bootstrap weights of theta 1..resamples
      (``irl_bootstrap`` of train.py); 0 turns it off
    - splits: the splits it runs on
    - comparisons: pairs (a, b) of reward models, MEE_a - MEE_b as in the paired tables
    - statistics: of the resampled differences (``STATISTICS``); the median resists the few
      plans that switch local optimum (the known-answer checks decide on it)
    - plans: how each resampled plan is made (``PLAN_STARTS``): ``continued`` (default), from
      the plan under the fitted weights, preconditioned by the reward's Hessian there (the
      optimum on the fitted plan's branch of local optima; 7-16 times faster than cold, with
      the same verdicts on the calibration replicates compared); ``cold``, from the planner's
      neutral starts like every other plan (the former default); ``linearised``, the fitted
      plan moved by its first-order change du*/dtheta (theta_b - theta), one Hessian per
      scenario in place of B plans
    - confidence: of the intervals
    - batch_scenarios: scenarios planned per optimiser call (the memory bound)
    """

    resamples: int = 100
    splits: list[str] = field(default_factory=lambda: ["test"])
    comparisons: list[list[str]] = field(default_factory=lambda: [["baseline", "unpredictability"]])
    statistics: list[str] = field(default_factory=lambda: ["mean", "median"])
    plans: str = "continued"
    confidence: float = 0.95
    batch_scenarios: int = 4000

    def __post_init__(self) -> None:
        if self.resamples == 1 or self.resamples < 0:
            raise ConfigError(f"two_stage.resamples must be 0 or >= 2, got {self.resamples}")
        unknown = [s for s in self.statistics if s not in STATISTICS]
        if unknown:
            raise ConfigError(
                f"two_stage.statistics: {unknown}; expected some of {sorted(STATISTICS)}"
            )
        check_plans(self.plans, "two_stage.plans")
        pairs = [p for p in self.comparisons if len(p) != 2]
        if pairs:
            raise ConfigError(f"two_stage.comparisons: {pairs} are not pairs of model names")
        if self.batch_scenarios < 1:
            raise ConfigError(f"two_stage.batch_scenarios must be >= 1, got {self.batch_scenarios}")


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
    start: torch.Tensor | None = None,
    plans: str = "cold",
) -> torch.Tensor:
    """(len(resamples), N) MEE of the split's plans under the bootstrap weights ``resamples``,
    by ``plans`` (``mee_under_weights``) from ``start`` (N, K, 2), the fitted plans."""
    planner = build(PlannerConfig, cfg["planner"], "planner")
    boot = fitted.bootstrap
    fp = fingerprint(
        {
            "planner": asdict(planner),
            "split": split,
            "resamples": resamples,
            "plans": plans,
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
    mee = mee_under_weights(batch, fitted.reward, thetas, planner, batch_scenarios, start, plans)
    save_tensors(path, {"mee": mee}, {"model": fitted.name, "resamples": resamples}, fp)
    record(label, "computed", path)
    return mee


def mee_under_weights(
    batch: ScenarioBatch,
    reward: LinearReward,
    thetas: torch.Tensor,
    planner: PlannerConfig,
    batch_scenarios: int = TwoStageConfig.batch_scenarios,
    fitted: torch.Tensor | None = None,
    plans: str = "cold",
) -> torch.Tensor:
    """(B, N) MEE of the plans of ``batch`` under each weight vector of ``thetas`` (B, p).

    ``plans`` (``PLAN_STARTS``): ``cold``, the scenes stacked once per weight vector and
    planned together from the neutral starts, at most ``batch_scenarios`` scenarios per
    optimiser call; ``continued``, the same from ``fitted`` (N, K, 2), the plans under
    ``reward.theta``, preconditioned by the reward's Hessian there
    (:func:`unpred.planning.continuation.continued_plans`); ``linearised``, ``fitted`` moved
    by its first-order change in theta
    (:func:`unpred.planning.continuation.linearised_plans`), cold plans for the scenarios whose
    fitted plan is not a strict maximum. ``reward`` gives the features and the normaliser.
    Returned on the CPU.
    """
    check_plans(plans, "two_stage.plans")
    if plans != "cold" and fitted is None:
        raise ConfigError(f"two_stage.plans: {plans} needs the plans under the fitted weights")
    if plans == "linearised":
        return _linearised_mee(batch, reward, thetas, planner, batch_scenarios, fitted)
    n = len(batch)
    per_call = max(1, batch_scenarios // max(n, 1))
    rows = []
    if plans == "continued":
        # the metric at the fitted plans, factored once and shared by every weight vector
        fitted = fitted.to(device=batch.ego_states.device, dtype=torch.float64)
        factors = fitted_factors(batch.to(dtype=torch.float64), reward, fitted)
    for first in range(0, len(thetas), per_call):
        chunk = thetas[first : first + per_call].to(batch.ego_states.device)
        stacked = ScenarioBatch.concat([batch] * len(chunk))
        weights = chunk.repeat_interleave(n, dim=0)
        if plans == "cold":
            out = plan(stacked, reward, planner, theta=weights)
        else:
            init = fitted.repeat(len(chunk), 1, 1)
            out = continued_plans(stacked, reward, planner, init, weights, factors)
        rows.append(mean_euclidean_error(out.states, stacked.ego_states).view(len(chunk), n))
        n_bad = int((~out.converged).sum())
        if n_bad:
            log.warning(
                "%d of %d plans under resampled weights did not converge", n_bad, len(stacked)
            )
    return torch.cat(rows).cpu() if rows else torch.zeros(0, n, dtype=torch.float64)


def _linearised_mee(
    batch: ScenarioBatch,
    reward: LinearReward,
    thetas: torch.Tensor,
    planner: PlannerConfig,
    batch_scenarios: int,
    fitted: torch.Tensor,
) -> torch.Tensor:
    """(B, N) MEE of the linearised plans (``mee_under_weights``, ``plans: linearised``)."""
    n, b = len(batch), len(thetas)
    actions, ok = linearised_plans(batch, reward, fitted, thetas)
    x0 = batch.ego_states[:, 0].to(actions).repeat(b, 1)
    states = rollout(x0, actions.reshape(b * n, *actions.shape[2:]))
    states = torch.cat([x0[:, None], states], dim=1)
    truth = batch.ego_states.to(states).repeat(b, 1, 1)
    mee = mean_euclidean_error(states, truth).view(b, n)
    if not ok.all():
        cold = torch.nonzero(~ok).flatten()
        log.info("%d of %d fitted plans are not strict maxima: planned cold", len(cold), n)
        mee[:, cold] = mee_under_weights(
            batch.select(cold), reward, thetas, planner, batch_scenarios
        ).to(mee)
    return mee.cpu()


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
    plans: Plans | None = None,
) -> tuple[dict[str, float], str]:
    """Two-stage intervals of the configured comparisons on ``split``; (metrics, text).

    ``mee``: model -> (N,) MEE of its plans under the fitted weights (the point estimate);
    ``plans``: those plans, where ``two_stage.plans`` continued and linearised start.
    """
    options = build(TwoStageConfig, eval_cfg.get("two_stage"), "two_stage")
    if options.resamples == 0 or split not in options.splits:
        return {}, ""
    if options.plans != "cold" and plans is None:
        raise ConfigError(
            f"two_stage.plans: {options.plans} needs the plans under the fitted weights"
        )
    specs = model_specs(cfg)
    seed = int(cfg["seed"])
    rows, lines, metrics = [], [], {}
    for pair in options.comparisons:
        a, b = (str(m) for m in pair)
        missing = [m for m in (a, b) if m not in rewards]
        if missing:
            raise ConfigError(
                f"two_stage.comparisons: {missing} not among the models {sorted(rewards)}"
            )
        shared, reason = paired_resamples(rewards[a], rewards[b], options.resamples)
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
                options.batch_scenarios,
                plans.actions[m] if options.plans != "cold" else None,
                options.plans,
            )
            for m in (a, b)
        }
        intervals = two_stage_intervals(
            resampled[a] - resampled[b],
            mee[a] - mee[b],
            options.statistics,
            confidence=options.confidence,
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
    note = options_note(cfg, model_specs(cfg)) + " " + calibration_note(cfg, eval_cfg)
    text = "\n".join([title, "", intro, "", *lines, "", note, ""])
    results = run_dir / "results"
    atomic_write_text(results / f"two_stage_{split}.md", text)
    atomic_write_text(results / f"two_stage_{split}.csv", pd.DataFrame(rows).to_csv(index=False))
    return metrics, text


def tabulate_with_two_stage(
    cfg: dict[str, Any],
    eval_cfg: dict[str, Any],
    sources: dict[str, ScenarioSets],
    rewards: dict[str, FittedReward],
    split: str,
    out_dir: Path,
    where: str,
) -> Tabulated:
    """:func:`unpred.pipeline.run.tabulate` of one split with its two-stage intervals added to
    the metrics and the text (what evaluate.py reports for a run and for a transfer)."""
    tab = tabulate(cfg, eval_cfg, sources, rewards, split, out_dir, where)
    metrics, text = two_stage_report(
        eval_cfg, cfg, sources, rewards, split, tab.mee, out_dir, tab.plans
    )
    return Tabulated(tab.plans, tab.mee, {**tab.metrics, **metrics}, tab.text + text)
