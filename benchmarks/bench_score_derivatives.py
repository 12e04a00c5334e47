"""Benchmark: the third derivatives the score at the optimum needs, by one reverse pass
against p forward passes.

    python benchmarks/bench_score_derivatives.py [--n 128] [--k 70] [--threads 1] [--json PATH]

On ``--n`` hand-made lane changes of K steps (``bench_derivatives.make_scenarios``) with the
seven features at fixed weights, the score needs tr(M T[s_k]) for the p = 7 sensitivities s_k
and one symmetric M per scenario. Reference: ``hessian_directional_derivatives`` (T[s_k] by
forward mode through the Hessian assembly, p directions) contracted with M. Fast path:
``hessian_contraction_gradient`` (c = grad_u tr(M H_R(u)), one reverse pass) dotted with s_k.
Both run in this process on the same inputs; printed: seconds of each, their ratio
(``score_derivatives_speedup``) and the largest relative difference.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_derivatives import make_scenarios  # noqa: E402

from unpred.reward.dynamics import rollout  # noqa: E402
from unpred.reward.features import (  # noqa: E402
    FEATURE_NAMES,
    FeatureConfig,
    FeatureNormaliser,
    compute_features,
)
from unpred.reward.hessian_derivative import (  # noqa: E402
    hessian_contraction_gradient,
    hessian_directional_derivatives,
)

THETA = (0.5, 1.0, 1.0, 0.5, 1.0, 0.5, 1.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=128)
    parser.add_argument("--k", type=int, default=70)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch threads {torch.get_num_threads()}, os.cpu_count() {os.cpu_count()}")
    scene = make_scenarios(args.n, args.k)
    config = FeatureConfig()
    actions = scene.ego_actions
    states = rollout(scene.ego_states[:, 0], actions)
    normaliser = FeatureNormaliser.fit(compute_features(states, actions, scene, config))
    theta = torch.tensor(THETA, dtype=torch.float64)
    gen = torch.Generator().manual_seed(0)
    d = 2 * args.k
    weights = torch.randn(args.n, d, d, generator=gen, dtype=torch.float64)
    weights = weights + weights.mT
    directions = torch.randn(args.n, len(THETA), d, generator=gen, dtype=torch.float64)
    common = (theta, config, normaliser, FEATURE_NAMES)

    tick = time.perf_counter()
    T = hessian_directional_derivatives(scene, actions, directions, *common)
    reference = torch.einsum("nij,nmij->nm", weights, T)
    reference_s = time.perf_counter() - tick
    del T
    tick = time.perf_counter()
    c = hessian_contraction_gradient(scene, actions, weights, *common)
    fast = torch.einsum("nd,nmd->nm", c, directions)
    fast_s = time.perf_counter() - tick
    diff = float((fast - reference).abs().max() / reference.abs().max())
    out = {
        "threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "n": args.n,
        "k": args.k,
        "directions": len(THETA),
        "reference_s": reference_s,
        "fast_s": fast_s,
        "score_derivatives_speedup": reference_s / fast_s,
        "max_relative_difference": diff,
    }
    ratio = out["score_derivatives_speedup"]
    print(f"{args.n} scenarios, K = {args.k}, p = {len(THETA)}: forward passes "
          f"{reference_s:.2f} s, one reverse pass {fast_s:.2f} s, ratio {ratio:.1f}; "
          f"largest relative difference {diff:.1e}")  # fmt: skip
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
