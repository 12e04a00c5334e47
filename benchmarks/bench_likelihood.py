"""Benchmark: one Laplace log-likelihood value + gradient against one batched Cholesky.

    python benchmarks/bench_likelihood.py [--n 200] [--k 70] [--source real|random]
                                          [--device cpu] [--repeat 10] [--threads 1]
                                          [--json PATH]

Both run in this process on the same N combined Hessians A = -(sum_j theta_j H_j) + theta_r I
(D = 2K = 140, p = 7 features). ``--source real`` (default) takes the per-feature G and H_j of
the seven features at hand-made lane changes (tests/scenario_factory.py) from
``unpred.reward.derivatives.feature_derivatives``; ``--source random`` draws G ~ N(0, 1) and
H_j = -X X^T / D with X (D, 20), low rank and negative semidefinite, plus -2 on the diagonal
entries of the action the feature acts on (like phi_v, phi_a). theta = 1; theta_r is twice the
smallest value making every A positive definite, so every factorisation runs to completion
(a failing Cholesky stops early and would flatter the timing).

Prints the best of ``--repeat`` interleaved wall times of each, their ratio and
torch.get_num_threads(); ``--json`` writes them, the ratio under ``likelihood_over_cholesky``
(target <= 5). It also times what one Newton iteration of the IRL fit evaluates: the factors
at a point (``laplace_point``) and from them the gradient with the Hessian's cheap first term
or with the full Hessian (``laplace_derivatives``), under ``point_s``,
``gradient_fractional_s`` and ``gradient_full_hessian_s``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

from unpred.irl import combine, laplace_value_and_grad, smallest_regulariser
from unpred.irl.likelihood import laplace_derivatives, laplace_point

F64 = torch.float64


def random_derivatives(
    n: int, k: int, p: int = 7, seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor]:
    """G (n, p, 2K) and negative semidefinite Hs (n, p, 2K, 2K)."""
    gen = torch.Generator().manual_seed(seed)
    d = 2 * k
    G = torch.randn(n, p, d, generator=gen, dtype=F64)
    Hs = torch.empty(n, p, d, d, dtype=F64)
    for j in range(p):
        X = torch.randn(n, d, 20, generator=gen, dtype=F64)
        Hs[:, j] = -(X @ X.mT) / d
        Hs[:, j].diagonal(dim1=-2, dim2=-1)[j % 2 :: 2] -= 2.0
    return G, Hs


def real_derivatives(n: int, k: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """G, Hs of the 7 features at the human actions of n hand-made lane changes."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from scenario_factory import lane_change_batch

    from unpred.reward.derivatives import feature_derivatives
    from unpred.reward.dynamics import rollout
    from unpred.reward.features import (
        FEATURE_NAMES,
        FeatureConfig,
        FeatureNormaliser,
        compute_features,
    )

    scene = lane_change_batch(n=n, k=k, seed=seed)
    config = FeatureConfig()
    states = rollout(scene.ego_states[:, 0], scene.ego_actions)
    normaliser = FeatureNormaliser.fit(compute_features(states, scene.ego_actions, scene, config))
    return feature_derivatives(scene, scene.ego_actions, config, normaliser, FEATURE_NAMES)


def best_times(fns: dict, repeat: int, device: torch.device) -> dict[str, float]:
    """Best wall time of each function, the runs interleaved so that load from other processes
    on the machine hits both alike."""
    for fn in fns.values():
        fn()  # warm-up (allocations, kernels)
    best = {name: float("inf") for name in fns}
    for _ in range(repeat):
        for name, fn in fns.items():
            if device.type == "cuda":
                torch.cuda.synchronize()
            start = time.perf_counter()
            fn()
            if device.type == "cuda":
                torch.cuda.synchronize()
            best[name] = min(best[name], time.perf_counter() - start)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=200)
    parser.add_argument("--k", type=int, default=70)
    parser.add_argument("--source", choices=("real", "random"), default="real")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeat", type=int, default=10)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: default)")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)

    build = real_derivatives if args.source == "real" else random_derivatives
    G, Hs = (t.to(device) for t in build(args.n, args.k))
    theta = torch.ones(G.shape[1], dtype=F64, device=device)
    theta_r = 2.0 * smallest_regulariser(theta, G, Hs)
    _, A = combine(theta, G, Hs, theta_r)
    ev = laplace_value_and_grad(theta, G, Hs, theta_r)
    assert ev.all_ok, "every A must factor for a fair timing"

    point = laplace_point(theta, G, Hs, theta_r)
    times = best_times(
        {
            "likelihood": lambda: laplace_value_and_grad(theta, G, Hs, theta_r),
            "cholesky": lambda: torch.linalg.cholesky_ex(A),
            "point": lambda: laplace_point(theta, G, Hs, theta_r),
            "fractional": lambda: laplace_derivatives(point, G, Hs, "fractional"),
            "full": lambda: laplace_derivatives(point, G, Hs, "full"),
        },
        args.repeat,
        device,
    )
    t_like, t_chol = times["likelihood"], times["cholesky"]
    result = {
        "n": args.n,
        "d": 2 * args.k,
        "p": G.shape[1],
        "source": args.source,
        "device": str(device),
        "threads": torch.get_num_threads(),
        "theta_r": theta_r,
        "likelihood_and_gradient_s": t_like,
        "cholesky_s": t_chol,
        "likelihood_over_cholesky": t_like / t_chol,
        "point_s": times["point"],
        "gradient_fractional_s": times["fractional"],
        "gradient_full_hessian_s": times["full"],
    }
    print(
        f"N={args.n} D={2 * args.k} p={G.shape[1]} ({args.source} derivatives, {device}, "
        f"{torch.get_num_threads()} threads)\n"
        f"  likelihood + gradient: {t_like * 1e3:8.2f} ms\n"
        f"  batched Cholesky:      {t_chol * 1e3:8.2f} ms\n"
        f"  ratio:                 {t_like / t_chol:8.2f}  (target <= 5)\n"
        f"  factors at a point:    {times['point'] * 1e3:8.2f} ms\n"
        f"  + gradient, 1st term:  {times['fractional'] * 1e3:8.2f} ms\n"
        f"  + gradient, Hessian:   {times['full'] * 1e3:8.2f} ms"
    )
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
