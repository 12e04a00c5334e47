"""Benchmark: the likelihood at the planner's optimum against the paper's, on well-specified
demonstrations.

    python benchmarks/bench_optimum.py [--n-score 1000] [--n-fit 1000] [--k 70]
                                       [--multiple 1.0] [--seed 0] [--threads 1] [--json PATH]

The world: ``--n-score`` hand-made lane changes of K steps (``bench_derivatives.make_scenarios``:
ego at 5-30 m/s changing lane within 2-5 s, four neighbours that come and go, z like a
predictor's error), the seven features normalised on the human actions, and a known theta*:
``--multiple`` times the best scale of the direction (0.5, 1, 1, 0.5, 1, 0.5, 1) for the human
demonstrations (1: the scale the paper's fit would give them). Each ego's actions are replaced
by one draw from the Laplace model at the planner's optimum, u = u*(theta*) + A*^-1/2 xi
(``sample_laplace_demonstrations`` without redraws: the exact Gaussian), on the scenarios
whose plan converged and is a strict maximum (as ``unpred.experiments.well_specified`` does).

(a) Score at the truth, no fitting: the mean of each weight's per-demonstration score over its
    standard error, for this estimator (``OptimumObjective.differentiate`` at theta* with the
    plans the draws were made around) and for the paper's likelihood
    (``laplace_value_and_grad`` at the draws, over those whose Hessian is negative definite).
    A consistent estimator's score has mean 0 at the truth. JSON keys ``optimum_score_z`` and
    ``demonstration_score_z``: the largest |mean| / SE over the weights.
(b) Fit speed: one 7-feature ``fit_optimum`` (default settings, both starts) on the first
    ``--n-fit`` draws, started from the paper's fit on the same draws (``fit_irl``, the
    reference, timed too). Keys ``optimum_fit_s``, ``optimum_fit_n``, the split
    ``optimum_planning_s``, ``optimum_derivatives_s``, ``optimum_likelihood_s``, and
    ``laplace_fit_s``; both estimates with their z-scores against theta*.
    ``--compare-curvature fisher_secant`` fits the same draws once more with that
    ``irl.optimum.curvature`` (the exact Fisher information at every outer iteration), in
    the same process: keys under ``compared``, with the time ratio and the largest
    difference of the two estimates in standard errors.

Prints torch.get_num_threads() and os.cpu_count(); ``--json`` writes every figure.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_derivatives import make_scenarios  # noqa: E402

from unpred.experiments.well_specified import with_ego_actions  # noqa: E402
from unpred.irl import best_scale, fit_irl, laplace_value_and_grad  # noqa: E402
from unpred.irl.optimum import OptimumConfig, OptimumObjective, fit_optimum  # noqa: E402
from unpred.irl.sampling import sample_laplace_demonstrations  # noqa: E402
from unpred.planning.planner import PlannerConfig  # noqa: E402
from unpred.reward.derivatives import feature_derivatives  # noqa: E402
from unpred.reward.dynamics import rollout  # noqa: E402
from unpred.reward.features import (  # noqa: E402
    FEATURE_NAMES,
    FeatureConfig,
    FeatureNormaliser,
    compute_features,
)

DIRECTION = (0.5, 1.0, 1.0, 0.5, 1.0, 0.5, 1.0)
HISTORY_KEYS = ("start", "iteration", "round", "log_likelihood", "step_se", "step_length",
                "trials", "n_switched", "n_used")  # fmt: skip


def score_z(scores: torch.Tensor) -> torch.Tensor:
    """(p,) mean / standard error of per-demonstration scores (n, p)."""
    return scores.mean(0) / (scores.std(0) / math.sqrt(len(scores)))


def well_specified_draws(n: int, k: int, multiple: float, seed: int) -> dict:
    """The world of the module docstring: scenes, theta*, plans and draws around them."""
    scene = make_scenarios(n, k, seed=seed)
    config = FeatureConfig()
    human = scene.ego_actions
    normaliser = FeatureNormaliser.fit(
        compute_features(rollout(scene.ego_states[:, 0], human), human, scene, config)
    )
    G, Hs = feature_derivatives(scene, human, config, normaliser, FEATURE_NAMES)
    direction = torch.tensor(DIRECTION, dtype=torch.float64)
    theta = multiple * best_scale(direction.numpy(), G, Hs) * direction
    del G, Hs
    objective = OptimumObjective(
        scene, FEATURE_NAMES, config, normaliser, OptimumConfig(), PlannerConfig()
    )
    tick = time.perf_counter()
    at_star = objective.at(theta)
    plan_s = time.perf_counter() - tick
    keep = torch.nonzero(at_star.used).flatten()
    kept = scene.select(keep)
    u_star = at_star.actions[keep]

    def derivatives(index: torch.Tensor, actions: torch.Tensor):
        sub = kept.select(index)
        return feature_derivatives(sub, actions.view(-1, k, 2), config, normaliser, FEATURE_NAMES)

    draws = sample_laplace_demonstrations(
        u_star.reshape(len(keep), -1),
        theta,
        derivatives,
        torch.Generator().manual_seed(seed),
        max_rounds=0,
    )
    return {
        "scene": with_ego_actions(kept, draws.actions.view(-1, k, 2)),
        "config": config,
        "normaliser": normaliser,
        "theta": theta,
        "u_star": u_star,
        "draws": draws,
        "n_scenarios": n,
        "n_not_used": n - len(keep),
        "plan_s": plan_s,
    }


def score_at_truth(world: dict, n: int) -> dict:
    """(a): both estimators' score at theta* on the first n draws."""
    scene = world["scene"].select(slice(0, n))
    theta, u_star = world["theta"], world["u_star"][:n]
    objective = OptimumObjective(
        scene, FEATURE_NAMES, world["config"], world["normaliser"], OptimumConfig(),
        PlannerConfig(),
    )  # fmt: skip
    tick = time.perf_counter()
    point = objective.evaluate(theta, u_star, torch.ones(len(u_star), dtype=torch.bool))
    point = objective.differentiate(point, fisher=False)
    optimum_s = time.perf_counter() - tick
    ours = score_z(point.grad[point.used])
    draws = world["draws"]
    ok = draws.negative_definite[:n]
    tick = time.perf_counter()
    paper = laplace_value_and_grad(theta, draws.G[:n][ok], draws.Hs[:n][ok])
    paper_s = time.perf_counter() - tick
    theirs = score_z(paper.grad[paper.ok])
    return {
        "score_n": int(point.used.sum()),
        "optimum_score_z": float(ours.abs().max()),
        "optimum_score_z_per_weight": ours.tolist(),
        "demonstration_score_n": int(paper.ok.sum()),
        "demonstration_not_negative_definite": int((~ok).sum()),
        "demonstration_score_z": float(theirs.abs().max()),
        "demonstration_score_z_per_weight": theirs.tolist(),
        "optimum_score_s": optimum_s,
        "demonstration_score_s": paper_s,
    }


def fit_speed(world: dict, n: int, curvature: str | None = None) -> dict:
    """(b): the paper's fit, then one fit at the optimum from it, on the first n draws
    (``curvature``: that ``OptimumConfig.curvature`` instead of the default)."""
    scene = world["scene"].select(slice(0, n))
    draws = world["draws"]
    ok = draws.negative_definite[:n]
    tick = time.perf_counter()
    paper = fit_irl(draws.G[:n][ok], draws.Hs[:n][ok], feature_names=FEATURE_NAMES)
    paper_s = time.perf_counter() - tick
    tick = time.perf_counter()
    settings = OptimumConfig() if curvature is None else OptimumConfig(curvature=curvature)
    result = fit_optimum(
        scene, FEATURE_NAMES, world["config"], world["normaliser"], paper.theta, settings
    )
    fit_s = time.perf_counter() - tick
    theta = world["theta"]
    # The likelihood at theta* with the plans the draws were made around: above the fit's
    # means the fit stopped at a local maximum (the plans' branches make it non-concave).
    objective = OptimumObjective(
        scene, FEATURE_NAMES, world["config"], world["normaliser"], OptimumConfig(),
        PlannerConfig(),
    )  # fmt: skip
    at_truth = objective.evaluate(theta, world["u_star"][:n], torch.ones(n, dtype=torch.bool))

    def z(estimate, se):
        return [
            (e - t) / s if s else None for e, t, s in zip(estimate, theta.tolist(), se, strict=True)
        ]

    return {
        "optimum_curvature": settings.curvature,
        "optimum_iterations": sum(s["iterations"] for s in result.starts),
        "optimum_standard_errors": result.standard_errors,
        "optimum_fit_s": fit_s,
        "optimum_fit_n": n,
        "optimum_planning_s": result.timing["planning"],
        "optimum_derivatives_s": result.timing["derivatives"],
        "optimum_likelihood_s": result.timing["likelihood"],
        "optimum_status": result.status,
        "optimum_message": result.message,
        "optimum_n_used": result.n_used,
        "optimum_n_saddle": result.n_saddle,
        "optimum_n_not_converged": result.n_not_converged,
        "optimum_n_switched": result.n_switched,
        "optimum_n_cold_differs": result.n_cold_differs,
        "optimum_starts": [
            {
                key: s[key]
                for key in (
                    "start",
                    "log_likelihood",
                    "iterations",
                    "status",
                    "n_switched",
                    "n_cold_differs",
                    "kept",
                )
            }  # fmt: skip
            for s in result.starts
        ],
        # Per outer iteration of every start: where the solver's time goes.
        "optimum_history": [{k: h.get(k) for k in HISTORY_KEYS} for h in result.history],
        "optimum_log_likelihood": result.log_likelihood,
        "optimum_log_likelihood_at_truth": at_truth.log_likelihood(),
        "optimum_theta": result.theta,
        "optimum_z": z(result.theta, result.standard_errors),
        "laplace_fit_s": paper_s,
        "laplace_status": paper.status,
        "laplace_n_used": paper.n_used,
        "laplace_theta": paper.theta,
        "laplace_z": z(paper.theta, paper.standard_errors),
        "fit_time_ratio": fit_s / paper_s,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-score", type=int, default=1000, help="draws for (a)")
    parser.add_argument("--n-fit", type=int, default=1000, help="demonstrations for (b)")
    parser.add_argument("--k", type=int, default=70, help="steps per lane change")
    parser.add_argument("--multiple", type=float, default=1.0, help="theta* scale")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--curvature", default=None, help="irl.optimum.curvature of (b)")
    parser.add_argument(
        "--compare-curvature", default=None, help="fit (b) again with this curvature"
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch threads {torch.get_num_threads()}, os.cpu_count() {os.cpu_count()}")
    tick = time.perf_counter()
    world = well_specified_draws(max(args.n_score, args.n_fit), args.k, args.multiple, args.seed)
    out = {
        "threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "k": args.k,
        "multiple": args.multiple,
        "theta_star": world["theta"].tolist(),
        "scenarios_not_strict_or_not_converged": world["n_not_used"],
        "plan_theta_star_s": world["plan_s"],
    }
    print(f"theta* {[round(v, 4) for v in out['theta_star']]}; plans at theta* "
          f"{world['plan_s']:.1f} s, {world['n_not_used']} of {world['n_scenarios']} "
          "scenarios not a converged strict maximum")  # fmt: skip
    out.update(score_at_truth(world, args.n_score))
    print(f"(a) score at the truth, max |mean| / SE over the weights: optimum "
          f"{out['optimum_score_z']:.2f} (n = {out['score_n']}), paper "
          f"{out['demonstration_score_z']:.2f} (n = {out['demonstration_score_n']}, "
          f"{out['demonstration_not_negative_definite']} draws not negative definite)")  # fmt: skip
    print("    per weight, optimum:", [round(v, 2) for v in out["optimum_score_z_per_weight"]])
    print(
        "    per weight, paper:  ", [round(v, 2) for v in out["demonstration_score_z_per_weight"]]
    )
    if args.n_fit > 0:
        out.update(fit_speed(world, args.n_fit, args.curvature))
        print(f"(b) fit on {out['optimum_fit_n']} demonstrations: optimum "
              f"{out['optimum_fit_s']:.1f} s (planning {out['optimum_planning_s']:.1f}, "
              f"derivatives {out['optimum_derivatives_s']:.1f}, likelihood "
              f"{out['optimum_likelihood_s']:.1f}), {out['optimum_status']}; paper "
              f"{out['laplace_fit_s']:.2f} s; ratio {out['fit_time_ratio']:.0f}")  # fmt: skip
        for s in out["optimum_starts"]:
            print("    start", s)
        if args.compare_curvature:
            other = fit_speed(world, args.n_fit, args.compare_curvature)
            se = [abs(v) if v else math.nan for v in out["optimum_standard_errors"]]
            pairs = zip(out["optimum_theta"], other["optimum_theta"], se, strict=True)
            shift = [abs(a - b) / s for a, b, s in pairs if math.isfinite(s)] or [math.nan]
            out["compared"] = {
                **{k: v for k, v in other.items() if k.startswith("optimum_")},
                "time_ratio": other["optimum_fit_s"] / out["optimum_fit_s"],
                "max_theta_difference_se": max(shift),
            }
            print(f"    {other['optimum_curvature']}: {other['optimum_fit_s']:.1f} s, "
                  f"{other['optimum_iterations']} iterations ({out['optimum_curvature']}: "
                  f"{out['optimum_fit_s']:.1f} s, {out['optimum_iterations']}), ratio "
                  f"{out['compared']['time_ratio']:.2f}; estimates differ by at most "
                  f"{max(shift):.3f} standard errors")  # fmt: skip
        print(f"    log-likelihood at the fit {out['optimum_log_likelihood']:.2f}, at theta* "
              f"with its plans {out['optimum_log_likelihood_at_truth']:.2f}")  # fmt: skip
        print("    theta* ", [round(v, 3) for v in out["theta_star"]])
        print("    optimum", [round(v, 3) for v in out["optimum_theta"]], "z",
              [None if v is None else round(v, 2) for v in out["optimum_z"]])  # fmt: skip
        print("    paper  ", [round(v, 3) for v in out["laplace_theta"]], "z",
              [None if v is None else round(v, 2) for v in out["laplace_z"]])  # fmt: skip
    out["total_s"] = time.perf_counter() - tick
    print(f"total {out['total_s']:.1f} s")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
