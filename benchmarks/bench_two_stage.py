"""Benchmark: planning a test set under many bootstrap weight vectors in one batch, against one
planner call per weight vector.

    python benchmarks/bench_two_stage.py [--n 100] [--resamples 20] [--threads 1] [--json PATH]

Both run in this process on the same ``--n`` scenes (``bench_planner.realistic_scenes``) and the
same ``--resamples`` weight vectors (the 7-feature reward of ``bench_planner.fitted_reward``,
each weight scaled by an independent log-normal factor, as a bootstrap of theta spreads them).
The fast path stacks the scenes once per weight vector and plans them in one call with
per-scenario weights (``plan(..., theta=...)``, what ``unpred.experiments.two_stage`` does); the
reference calls the planner once per weight vector. Prints seconds per resample of each, their
ratio, how many plans differ by more than 1 cm between the two (and the largest gap) and
torch.get_num_threads().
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
from bench_planner import fitted_reward, realistic_scenes  # noqa: E402

from unpred.data.scenarios import ScenarioBatch  # noqa: E402
from unpred.planning.planner import PlannerConfig, plan  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=100)
    parser.add_argument("--resamples", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    logging.getLogger("unpred").setLevel(logging.ERROR)

    scenes = realistic_scenes(args.n)
    reward = fitted_reward(scenes)
    gen = torch.Generator().manual_seed(0)
    factors = torch.exp(0.2 * torch.randn(args.resamples, 7, generator=gen, dtype=torch.float64))
    thetas = reward.theta[None] * factors  # (B, 7)
    config = PlannerConfig()

    start = time.perf_counter()
    looped = [plan(scenes, replace(reward, theta=t), config).states for t in thetas]
    loop_s = (time.perf_counter() - start) / args.resamples

    start = time.perf_counter()
    stacked = ScenarioBatch.concat([scenes] * args.resamples)
    batched = plan(stacked, reward, config, theta=thetas.repeat_interleave(args.n, dim=0))
    batch_s = (time.perf_counter() - start) / args.resamples

    per_plan = (batched.states - torch.cat(looped))[..., :2].norm(dim=-1).amax(dim=1)
    gap = per_plan.max().item()
    # Rounding differs between the two (a row-wise product against a matrix product), and a
    # plan near a fork of the reward (pass a car or fall back) can end in the other local
    # optimum; count those.
    forked = int((per_plan > 0.01).sum())
    out = {
        "n": args.n,
        "resamples": args.resamples,
        "threads": torch.get_num_threads(),
        "loop_s_per_resample": loop_s,
        "batched_s_per_resample": batch_s,
        "speedup": loop_s / batch_s,
        "max_position_gap_m": gap,
        "plans_apart_over_1cm": forked,
        "batched_converged": float(batched.converged.double().mean()),
    }
    print(
        f"{args.resamples} weight vectors x {args.n} scenes, {out['threads']} thread(s): "
        f"one call per vector {loop_s:.3f} s/resample, batched {batch_s:.3f} s/resample "
        f"({out['speedup']:.1f}x); {forked} of {len(per_plan)} plans more than 1 cm apart "
        f"(largest {gap:.2e} m)"
    )
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
