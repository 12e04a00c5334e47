"""Benchmark: the two-stage interval's plans (a test set planned under many bootstrap weight
vectors of two rewards) by today's planner, by the former one, and warm-started.

    python benchmarks/bench_two_stage.py [--n 100] [--resamples 20] [--spread 0.2] [--threads 1]
        [--json PATH] [--skip-former] [--loop]

All variants run in this process on the same ``--n`` scenes (``bench_planner.realistic_scenes``)
and the same weights: two rewards, the baseline (5 features) and the unpredictability-aware
one (7 features, ``bench_planner.fitted_reward``'s normaliser and THETA), and ``--resamples``
weight vectors of each, every weight scaled by an independent log-normal factor (sd
``--spread``, 0.2, in the log), as a bootstrap of theta spreads them. Each variant stacks the
scenes once per weight vector and plans them in one call with per-scenario weights
(``plan(..., theta=...)``, what ``unpred.experiments.two_stage`` does), and turns the MEEs of
the two rewards' plans into the two-stage intervals of the mean and median MEE difference
(``unpred.evaluation.two_stage_intervals``):

- ``former``: the planner as it was before preconditioning (``bench_planner.FORMER``), from
  the neutral start (``initial_speed``);
- ``cold``: the current planner (defaults) from the neutral start, what the two-stage
  bootstrap runs;
- ``warm``: the current planner from the plans under the fitted weights (``plan(..., init=)``,
  ``precondition_after`` = ``--warm-precondition-after``);
- ``continued``: damped Newton from the plans under the fitted weights, the planner where it
  falls short (``unpred.planning.continuation``, ``two_stage.plans: continued``);
- ``linearised``: the plans under the fitted weights moved by their first-order change
  du*/dtheta (theta_b - theta) (``two_stage.plans: linearised``): no optimisation.

Prints and writes seconds per resample of each, ``two_stage_speedup`` (former / cold: the
two-stage plans now against before), ``warm_start_speedup`` (cold / warm),
``continued_speedup`` (cold / continued), ``linearised_speedup`` (cold / linearised), and for each
pair how far the plans end apart (the largest gap; how many are more than 1 cm apart, i.e. in
another local optimum) and how far the intervals' ends and points move. A warm start keeps a
plan in the fitted plan's local optimum where the neutral start under the resampled weights
leads to another (pass or fall back, early or late), so it changes what the bootstrap
resamples; the benchmark says by how much. ``--loop`` also times one planner call per weight
vector against the batched cold call.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from dataclasses import replace
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_planner import FORMER, THETA, fitted_reward, realistic_scenes  # noqa: E402

from unpred.data.scenarios import ScenarioBatch  # noqa: E402
from unpred.evaluation.metrics import mean_euclidean_error  # noqa: E402
from unpred.evaluation.two_stage_intervals import two_stage_intervals  # noqa: E402
from unpred.planning.continuation import continued_plans, linearised_plans  # noqa: E402
from unpred.planning.planner import PlannerConfig, plan  # noqa: E402
from unpred.reward.dynamics import rollout  # noqa: E402
from unpred.reward.features import BASELINE_FEATURES  # noqa: E402
from unpred.reward.linear import LinearReward  # noqa: E402

WARM_PRECONDITION_AFTER = 0
"""A warm start is in its basin already: it needs no plain L-BFGS iterations to find one."""


def rewards(scenes: ScenarioBatch) -> dict[str, LinearReward]:
    """The baseline and the unpredictability-aware reward, sharing one fitted normaliser."""
    full = fitted_reward(scenes)
    theta = torch.tensor(THETA[: len(BASELINE_FEATURES)], dtype=torch.float64)
    baseline = LinearReward(theta, BASELINE_FEATURES, full.config, full.normaliser)
    return {"baseline": baseline, "unpredictability": full}


def plans_under_weights(
    scenes: ScenarioBatch,
    reward: LinearReward,
    thetas: torch.Tensor,
    config: PlannerConfig,
    init: torch.Tensor | None,
    continued: bool = False,
):
    """One call: the scenes stacked once per weight vector of ``thetas`` (B, p); returns the
    PlanResult of B * N rows, weight vector major, and the stacked scenes."""
    stacked = ScenarioBatch.concat([scenes] * len(thetas))
    warm = None if init is None else init.repeat(len(thetas), 1, 1)
    weights = thetas.repeat_interleave(len(scenes), 0)
    if continued:
        return continued_plans(stacked, reward, config, warm, theta=weights), stacked
    out = plan(stacked, reward, config, theta=weights, init=warm)
    return out, stacked


def linearised_variant(scenes, models, thetas, fitted):
    """What ``run_variant`` returns, for the linearised plans (timed: the sensitivities too)."""
    resampled, states, seconds, converged = {}, {}, 0.0, []
    for name, reward in models.items():
        start = time.perf_counter()
        actions, ok = linearised_plans(scenes, reward, fitted[name].actions, thetas[name])
        b, n = actions.shape[:2]
        x0 = scenes.ego_states[:, 0].repeat(b, 1)
        rolled = torch.cat([x0[:, None], rollout(x0, actions.reshape(b * n, -1, 2))], dim=1)
        seconds += time.perf_counter() - start
        truth = scenes.ego_states.repeat(b, 1, 1)
        resampled[name] = mean_euclidean_error(rolled, truth).view(b, n)
        states[name] = rolled
        converged.append(ok.repeat(b))
    return fitted, resampled, states, seconds, torch.cat(converged)


def run_variant(scenes, models, thetas, config, fitted=None, warm=False, continued=False):
    """Fitted and resampled plans of both models under ``config``; their MEEs and timing.

    ``fitted``: model -> PlanResult under the fitted weights, planned here if None; ``warm``:
    start the resampled plans from the fitted ones (``continued``: preconditioned by the
    Hessian there, ``unpred.planning.continuation``). Only the resampled plans are timed (the
    fitted plans exist before the two-stage bootstrap runs).
    """
    fitted = dict(fitted or {m: plan(scenes, r, config) for m, r in models.items()})
    resampled, states, seconds, converged = {}, {}, 0.0, []
    for name, reward in models.items():
        init = fitted[name].actions if warm or continued else None
        start = time.perf_counter()
        out, stacked = plans_under_weights(scenes, reward, thetas[name], config, init, continued)
        seconds += time.perf_counter() - start
        mee = mean_euclidean_error(out.states, stacked.ego_states).view(len(thetas[name]), -1)
        resampled[name] = mee
        states[name] = out.states
        converged.append(out.converged)
    return fitted, resampled, states, seconds, torch.cat(converged)


def intervals(scenes, fitted, resampled):
    """Two-stage intervals (mean and median) of MEE_baseline - MEE_unpredictability."""
    point = {
        m: mean_euclidean_error(fitted[m].states, scenes.ego_states)
        for m in ("baseline", "unpredictability")
    }
    diff = resampled["baseline"] - resampled["unpredictability"]
    return two_stage_intervals(diff, point["baseline"] - point["unpredictability"], seed=0)


def interval_shift(a: dict, b: dict) -> float:
    """The largest move of an interval end or point between two results of ``intervals``."""
    keys = ("point", "ci_low", "ci_high")
    return max(abs(a[s][k] - b[s][k]) for s in a for k in keys)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=100)
    parser.add_argument("--resamples", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--spread", type=float, default=0.2, help="sd of the log of the weights' factors"
    )
    parser.add_argument("--skip-former", action="store_true", help="leave out the former planner")
    parser.add_argument("--loop", action="store_true", help="also time one call per vector")
    parser.add_argument(
        "--warm-precondition-after",
        type=int,
        default=WARM_PRECONDITION_AFTER,
        help="planner.precondition_after of the warm starts",
    )
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    logging.getLogger("unpred").setLevel(logging.ERROR)

    scenes = realistic_scenes(args.n)
    models = rewards(scenes)
    gen = torch.Generator().manual_seed(0)
    thetas = {
        name: reward.theta[None]
        * torch.exp(
            args.spread
            * torch.randn(args.resamples, len(reward.theta), generator=gen, dtype=torch.float64)
        )
        for name, reward in models.items()
    }
    config = PlannerConfig()
    plan(
        scenes.select(slice(0, 2)),
        models["unpredictability"],
        replace(config, precondition_after=1),
    )

    cold = run_variant(scenes, models, thetas, config)
    warm_config = replace(config, precondition_after=args.warm_precondition_after)
    warm = run_variant(scenes, models, thetas, warm_config, fitted=cold[0], warm=True)
    continued = run_variant(scenes, models, thetas, config, fitted=cold[0], continued=True)
    linear = linearised_variant(scenes, models, thetas, cold[0])
    per_resample = {
        "cold": cold[3] / args.resamples,
        "warm": warm[3] / args.resamples,
        "continued": continued[3] / args.resamples,
        "linearised": linear[3] / args.resamples,
    }

    def plan_gaps(a, b) -> torch.Tensor:
        return torch.cat([(a[2][m] - b[2][m])[..., :2].norm(dim=-1).amax(dim=1) for m in models])

    gaps = plan_gaps(warm, cold)
    continued_gaps = plan_gaps(continued, cold)
    continued_warm_gaps = plan_gaps(continued, warm)
    linear_gaps = plan_gaps(linear, continued)
    runs = {
        "cold": intervals(scenes, cold[0], cold[1]),
        "warm": intervals(scenes, warm[0], warm[1]),
        "continued": intervals(scenes, continued[0], continued[1]),
        "linearised": intervals(scenes, linear[0], linear[1]),
    }
    out = {
        "n": args.n,
        "resamples": args.resamples,
        "spread": args.spread,
        "plans_per_variant": int(gaps.numel()),
        "threads": torch.get_num_threads(),
        "warm_precondition_after": args.warm_precondition_after,
        "cold_s_per_resample": per_resample["cold"],
        "warm_s_per_resample": per_resample["warm"],
        "warm_start_speedup": per_resample["cold"] / per_resample["warm"],
        "warm_vs_cold_max_gap_m": float(gaps.max()),
        "warm_vs_cold_median_gap_m": float(gaps.median()),
        "warm_vs_cold_plans_apart_over_1cm": int((gaps > 0.01).sum()),
        "warm_vs_cold_interval_shift_m": interval_shift(runs["cold"], runs["warm"]),
        "continued_s_per_resample": per_resample["continued"],
        "continued_speedup": per_resample["cold"] / per_resample["continued"],
        "continued_vs_cold_max_gap_m": float(continued_gaps.max()),
        "continued_vs_cold_median_gap_m": float(continued_gaps.median()),
        "continued_vs_cold_plans_apart_over_1cm": int((continued_gaps > 0.01).sum()),
        "continued_vs_cold_interval_shift_m": interval_shift(runs["cold"], runs["continued"]),
        "continued_vs_warm_max_gap_m": float(continued_warm_gaps.max()),
        "linearised_s_per_resample": per_resample["linearised"],
        "linearised_speedup": per_resample["cold"] / per_resample["linearised"],
        "linearised_vs_continued_max_gap_m": float(linear_gaps.max()),
        "linearised_vs_continued_median_gap_m": float(linear_gaps.median()),
        "linearised_vs_continued_plans_apart_over_1cm": int((linear_gaps > 0.01).sum()),
        "linearised_vs_cold_interval_shift_m": interval_shift(runs["cold"], runs["linearised"]),
        "linearised_strict_maxima": float(linear[4].double().mean()),
        "cold_converged": float(cold[4].double().mean()),
        "warm_converged": float(warm[4].double().mean()),
        "continued_converged": float(continued[4].double().mean()),
    }
    if not args.skip_former:
        former = run_variant(scenes, models, thetas, replace(config, **FORMER))
        per_resample["former"] = former[3] / args.resamples
        runs["former"] = intervals(scenes, former[0], former[1])
        former_gaps = torch.cat(
            [(former[2][m] - cold[2][m])[..., :2].norm(dim=-1).amax(dim=1) for m in models]
        )
        out.update(
            former_s_per_resample=per_resample["former"],
            two_stage_speedup=per_resample["former"] / per_resample["cold"],
            former_vs_cold_max_gap_m=float(former_gaps.max()),
            former_vs_cold_median_gap_m=float(former_gaps.median()),
            former_vs_cold_plans_apart_over_1cm=int((former_gaps > 0.01).sum()),
            former_vs_cold_interval_shift_m=interval_shift(runs["former"], runs["cold"]),
            former_converged=float(former[4].double().mean()),
        )
    if args.loop:
        reward = models["unpredictability"]
        start = time.perf_counter()
        for t in thetas["unpredictability"]:
            plan(scenes, replace(reward, theta=t), config)
        loop_s = (time.perf_counter() - start) / args.resamples
        start = time.perf_counter()
        plans_under_weights(scenes, reward, thetas["unpredictability"], config, None)
        batch_s = (time.perf_counter() - start) / args.resamples
        out.update(loop_s_per_resample=loop_s, batched_speedup_over_loop=loop_s / batch_s)
    out["intervals"] = runs
    for key, value in out.items():
        if key != "intervals":
            print(f"{key:36s} {value}")
    for variant, result in runs.items():
        for statistic, stats in result.items():
            print(
                f"{variant:10s} {statistic:6s} point {stats['point']:+.6f} m, 95 % CI "
                f"[{stats['ci_low']:+.6f}, {stats['ci_high']:+.6f}]"
            )
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
