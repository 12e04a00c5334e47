"""Benchmark: the outer iterations of the fit at the optimum, per solver setting, on the same
well-specified draws.

    python benchmarks/bench_optimum_outer.py [--n 60] [--max-iter 12] [--seed 7] [--k 70]
                                             [--threads 1] [--json PATH]

The world of ``bench_optimum.py`` (``well_specified_draws``: hand-made lane changes, seven
features, one exact draw per scenario from the Laplace model at the planner's optimum of
theta*), ``--n`` scenarios. The paper's fit on the draws is the start; from it, one start
(``extra_start=none``, no branch rounds, no cold check) runs ``--max-iter`` outer iterations
with each setting below, one after the other in this process:

- ``fisher_secant``, line searches from twice the last accepted length (the default,
  ``step_growth=2``);
- ``fisher_secant`` with every line search from the full step (``step_growth=null``, the
  reference);
- ``bhhh_secant`` (the scores' outer product as curvature, ``step_growth=2``).

Printed per setting: seconds (planning, derivatives, likelihood), and per iteration the
log-likelihood, the scoring step in standard errors, the accepted step length and the trials
(each trial re-plans every scenario); then the time ratios to the reference. ``--json`` writes
every figure.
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
from bench_optimum import well_specified_draws  # noqa: E402

from unpred.irl import fit_irl  # noqa: E402
from unpred.irl.optimum import OptimumConfig, fit_optimum  # noqa: E402
from unpred.reward.features import FEATURE_NAMES  # noqa: E402

SETTINGS = {
    "fisher_secant": {"curvature": "fisher_secant"},
    "fisher_secant_full_steps": {"curvature": "fisher_secant", "step_growth": None},
    "bhhh_secant": {"curvature": "bhhh_secant"},
}
REFERENCE = "fisher_secant_full_steps"
HISTORY_KEYS = ("iteration", "log_likelihood", "step_se", "step_length", "trials", "n_switched")


def run(world: dict, start: torch.Tensor, max_iter: int, options: dict) -> dict:
    settings = OptimumConfig(
        extra_start="none", branch_rounds=0, cold_check=False, max_iter=max_iter, **options
    )
    tick = time.perf_counter()
    result = fit_optimum(
        world["scene"], FEATURE_NAMES, world["config"], world["normaliser"], start, settings
    )
    return {
        "seconds": time.perf_counter() - tick,
        "timing": result.timing,
        "status": result.status,
        "theta": result.theta,
        "log_likelihood": result.log_likelihood,
        "trials": sum(h.get("trials", 0) for h in result.history),
        "history": [{k: h.get(k) for k in HISTORY_KEYS} for h in result.history],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=60)
    parser.add_argument("--max-iter", type=int, default=12)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--k", type=int, default=70)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch threads {torch.get_num_threads()}, os.cpu_count() {os.cpu_count()}")
    world = well_specified_draws(args.n, args.k, 1.0, args.seed)
    draws = world["draws"]
    ok = draws.negative_definite
    paper = fit_irl(draws.G[ok], draws.Hs[ok], feature_names=FEATURE_NAMES)
    start = torch.as_tensor(paper.theta, dtype=torch.float64).clamp_min(0.0)
    out = {
        "threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "n": args.n,
        "max_iter": args.max_iter,
        "theta_star": world["theta"].tolist(),
        "start": start.tolist(),
        "runs": {},
    }
    for name, options in SETTINGS.items():
        r = run(world, start, args.max_iter, options)
        out["runs"][name] = r
        t = r["timing"]
        print(f"{name}: {r['seconds']:.1f} s (planning {t['planning']:.1f}, derivatives "
              f"{t['derivatives']:.1f}, likelihood {t['likelihood']:.1f}), {r['trials']} "
              f"trials, log-likelihood {r['log_likelihood']:.1f}, {r['status']}")  # fmt: skip
        for h in r["history"]:
            print("   ", {k: round(v, 4) if isinstance(v, float) else v for k, v in h.items()})
    reference = out["runs"][REFERENCE]["seconds"]
    out["time_ratio_to_reference"] = {
        name: r["seconds"] / reference for name, r in out["runs"].items()
    }
    print("time / reference:", {k: round(v, 2) for k, v in out["time_ratio_to_reference"].items()})
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
