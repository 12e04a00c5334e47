"""The well-specified known-answer check: drivers who optimise a known z-aware reward.

The synthetic world's drivers follow IDM, which the reward family describes only loosely, so
a failure of :mod:`unpred.evaluation.known_answer` cannot tell a pipeline that misses a
planted effect from an effect the model cannot express. Here the truth is in the model class.
On a training run's own scenes, with z = the generator's erratic labels (the run's ``labels``
source, ``experiment=known_answer``), every ego's actions are replaced by one draw from the
Laplace model N(u*, (-H(theta*; u*))^-1) of a known reward theta* (:mod:`unpred.irl_sampling`).
theta*'s phi_d..phi_f weights are the run's baseline weights; its phi_pz and phi_fz weights
are planted. Then, as the pipeline does:

1. fit theta_w (5 features) and theta_labels (7, labels z) on the drawn training lane changes,
   with theta*'s feature normaliser (so that the learned weights are in theta*'s units);
2. plan the drawn test lane changes under both and compare by MEE, with the paired interval
   (weights fixed) and the two-stage interval (:mod:`unpred.evaluation.two_stage`, from the
   linearised bootstrap of both fits over the same resamples).

With planted weights the labels reward should fit significantly better; with both at 0 it
should not. Scenarios whose plan under theta* is not a strict maximum (H not negative
definite) have no Laplace model and are left out (counted in the report).

    python -m unpred.evaluation.well_specified RUN_DIR [--theta-pz 3.0] [--theta-fz 0.0] \\
        [--resamples 100] [--seed 0] [--out report.md]

Exit status 0 when the check passes, 1 when it fails, 2 on bad input.
"""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import torch

from unpred.data.scenarios import ScenarioBatch
from unpred.dynamics import rollout
from unpred.errors import DataError
from unpred.evaluation.known_answer import run_check
from unpred.evaluation.metrics import mean_euclidean_error
from unpred.evaluation.statistics import paired_statistics
from unpred.evaluation.two_stage import two_stage_interval
from unpred.features import BASELINE_FEATURES, FEATURE_NAMES
from unpred.irl import combine
from unpred.planner import PlannerConfig, plan
from unpred.reward import LinearReward

log = logging.getLogger(__name__)


def with_ego_actions(scenes: ScenarioBatch, actions: torch.Tensor) -> ScenarioBatch:
    """``scenes`` whose ego drives ``actions`` (N, K, 2) from its x_0 (states rolled out)."""
    x0 = scenes.ego_states[:, 0]
    states = torch.cat([x0[:, None], rollout(x0, actions.to(x0))], dim=1)
    return replace(scenes, ego_actions=actions.to(x0), ego_states=states)


def laplace_demonstrations(
    scenes: ScenarioBatch,
    reward: LinearReward,
    planner: PlannerConfig,
    generator: torch.Generator,
) -> tuple[ScenarioBatch, dict[str, int]]:
    """The scenes with each ego's actions drawn from the Laplace model of ``reward``.

    Returns (the kept scenes, counts): a scenario is kept when its plan converged and
    H(theta*) there is negative definite.
    """
    from unpred.derivatives import feature_derivatives
    from unpred.irl_sampling import sample_laplace_demonstrations

    n, k = len(scenes), scenes.horizon
    optimum = plan(scenes, reward, planner)

    def derivatives(index: torch.Tensor, actions: torch.Tensor):
        sub = scenes.select(index)
        return feature_derivatives(
            sub, actions.view(-1, k, 2), reward.config, reward.normaliser, reward.features
        )

    u_star = optimum.actions.reshape(n, 2 * k)
    G, Hs = derivatives(torch.arange(n), u_star)
    _, A = combine(reward.theta.to(G), G, Hs)
    strict = torch.linalg.cholesky_ex(A)[1] == 0
    del A
    keep = torch.nonzero(strict & optimum.converged).flatten()
    kept = scenes.select(keep)
    if len(kept) == 0:
        raise DataError("no scenario's plan under theta* is a strict maximum")
    at_optimum = (G[keep], Hs[keep])
    del G, Hs

    def kept_derivatives(index: torch.Tensor, actions: torch.Tensor):
        return derivatives(keep[index], actions)

    sample = sample_laplace_demonstrations(
        u_star[keep], reward.theta, kept_derivatives, generator, at_optimum=at_optimum
    )
    drawn = sample.negative_definite
    out = with_ego_actions(kept, sample.actions.view(-1, k, 2)).select(drawn)
    counts = {
        "scenarios": n,
        "not_strict_maxima": int((~strict).sum()),
        "not_converged": int((~optimum.converged).sum()),
        "redrawn": int(sample.redrawn),
        "kept": len(out),
    }
    return out, counts


def _fit(train: ScenarioBatch, features, config, normaliser, irl_config):
    from unpred.derivatives import feature_derivatives
    from unpred.irl import fit_irl

    G, Hs = feature_derivatives(train, train.ego_actions, config, normaliser, features)
    result = fit_irl(G, Hs, irl_config, features)
    return result, G, Hs


def check(
    run_dir: Path,
    theta_pz: float = 3.0,
    theta_fz: float = 0.0,
    resamples: int = 100,
    seed: int = 0,
) -> tuple[bool, str, dict[str, Any]]:
    """(passed, Markdown report, numbers) of the well-specified check on one training run."""
    from unpred.irl import IRLConfig
    from unpred.irl_uncertainty import linearised_bootstrap
    from unpred.pipeline.run import _stages, load_run_config
    from unpred.pipeline.stages import feature_config, fit_normaliser
    from unpred.pipeline.two_stage import mee_under_weights
    from unpred.z_sources import LABELS

    run_dir = Path(run_dir)
    cfg = load_run_config(run_dir)
    stages = _stages(cfg, run_dir, None)
    if LABELS not in stages.sources or "baseline" not in stages.rewards:
        raise DataError(
            "the run has no 'labels' z source or no baseline reward: train it with "
            "experiment=known_answer",
            file=run_dir / "run_config.yaml",
        )
    config = feature_config(cfg)
    scenes = stages.sources[LABELS]
    planted = torch.tensor([theta_pz, theta_fz], dtype=torch.float64)
    theta_star = torch.cat([stages.rewards["baseline"].reward.theta, planted])
    star = LinearReward(theta_star, FEATURE_NAMES, config, fit_normaliser(scenes["train"], config))
    planner = PlannerConfig.from_mapping(cfg["planner"])
    generator = torch.Generator().manual_seed(seed)
    drawn, counts = {}, {}
    for split in ("train", "test"):
        drawn[split], counts[split] = laplace_demonstrations(
            scenes[split], star, planner, generator
        )
    # theta*'s normaliser, not one refitted on the draws: the learned weights are then in
    # theta*'s units and can be compared with it.
    normaliser = star.normaliser
    irl_config = IRLConfig.from_mapping(cfg["irl"])
    fits, mee, boots = {}, {}, {}
    for name, features in (("baseline", BASELINE_FEATURES), ("labels", FEATURE_NAMES)):
        result, G, Hs = _fit(drawn["train"], features, config, normaliser, irl_config)
        if result.status in ("unbounded_in_scale", "no_demonstrations"):
            raise DataError(f"IRL for {name} on the drawn demonstrations: {result.message}")
        reward = LinearReward(result.theta_tensor(), features, config, normaliser)
        fits[name] = result
        out = plan(drawn["test"], reward, planner)
        mee[name] = mean_euclidean_error(out.states, drawn["test"].ego_states)
        boot = linearised_bootstrap(G, Hs, result, n_resamples=resamples, seed=seed)
        del G, Hs
        thetas = torch.as_tensor(boot.theta_array(), dtype=torch.float64)
        boots[name] = mee_under_weights(drawn["test"], reward, thetas, planner)
    paired = paired_statistics(mee["baseline"], mee["labels"], seed=seed)
    joint = two_stage_interval(boots["baseline"] - boots["labels"], seed=seed)
    effect = bool(theta_pz or theta_fz)
    passed = joint["ci_low"] > 0 if effect else joint["ci_low"] <= 0 <= joint["ci_high"]
    numbers = {
        "theta_star": theta_star.tolist(),
        "theta_labels": list(fits["labels"].theta),
        "theta_baseline": list(fits["baseline"].theta),
        "mee_baseline": float(mee["baseline"].mean()),
        "mee_labels": float(mee["labels"].mean()),
        "paired": paired,
        "two_stage": joint,
        "counts": counts,
    }
    return passed, _report(numbers, effect, passed), numbers


def _report(numbers: dict[str, Any], effect: bool, passed: bool) -> str:
    def weights(values) -> str:
        return ", ".join(f"{v:.3g}" for v in values)

    p, j = numbers["paired"], numbers["two_stage"]
    lines = [
        "### Well-specified known-answer check (drawn test lane changes)",
        "",
        f"- theta* ({', '.join(FEATURE_NAMES)}): {weights(numbers['theta_star'])}",
        f"- learned theta_labels: {weights(numbers['theta_labels'])}",
        f"- learned theta_w ({', '.join(BASELINE_FEATURES)}): {weights(numbers['theta_baseline'])}",
        f"- MEE_w {numbers['mee_baseline']:.4f} m, MEE_labels {numbers['mee_labels']:.4f} m "
        f"(n = {p['n']})",
        f"- MEE_w - MEE_labels, weights fixed: {p['mean_diff']:+.4f} m "
        f"[{p['ci_low']:+.4f}, {p['ci_high']:+.4f}], Wilcoxon p = {p['wilcoxon_p']:.2g}",
        f"- two-stage: [{j['ci_low']:+.4f}, {j['ci_high']:+.4f}], above 0 in "
        f"{100 * j['share_positive']:.0f} % of {j['n_resamples']} joint resamples",
    ]
    for split, c in numbers["counts"].items():
        lines.append(
            f"- {split}: {c['kept']} of {c['scenarios']} scenarios kept ({c['not_converged']} "
            f"plans not converged, {c['not_strict_maxima']} not strict maxima; "
            f"{c['redrawn']} draws redrawn)"
        )
    want = "above 0" if effect else "containing 0"
    lines += ["", f"- check (two-stage interval {want}): {'PASSED' if passed else 'FAILED'}.", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", type=Path, help="a run of train.py experiment=known_answer")
    parser.add_argument("--theta-pz", type=float, default=3.0, help="planted weight of phi_pz")
    parser.add_argument("--theta-fz", type=float, default=0.0, help="planted weight of phi_fz")
    parser.add_argument("--resamples", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="also write the report here")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    torch.set_num_threads(1)

    def run() -> tuple[bool, str]:
        passed, text, _ = check(
            args.run_dir, args.theta_pz, args.theta_fz, args.resamples, args.seed
        )
        return passed, text

    return run_check(run, args.out)


if __name__ == "__main__":
    sys.exit(main())
