"""Study: recovery of a known theta* by both estimators as N grows (docs/method/optimum.md).

    python benchmarks/study_optimum_recovery.py [--n 250 500 1000] [--seeds 5] [--k 70]
                                                [--extra-start uniform|none] [--threads 1]
                                                [--curvature NAME] [--json PATH]

The world of ``bench_optimum.py`` (hand-made lane changes, seven features, theta* at the
paper's scale for the direction (0.5, 1, 1, 0.5, 1, 0.5, 1), one exact draw per scenario from
the Laplace model at the planner's optimum), drawn afresh for every (N, seed): world seed =
1000 * seed + N. Each replicate fits the paper's likelihood (``fit_irl``) and the one at the
optimum started from it (``fit_optimum``) on the same draws, as the pipeline does.

Reported per N and estimator, per weight: the mean of (estimate - theta*) / SE over the seeds
(the bias in standard errors; the SE is each fit's own), the mean relative error |estimate -
theta*| / theta*, and the coverage of the 95 % Wald interval (|z| < 1.96; a weight at its
bound 0 has no SE and counts as not covered). A consistent estimator has bias within about one
SE that does not grow with N; a biased one has |bias / SE| growing like sqrt(N).

``--json`` is rewritten after every replicate and read back at the start, so a study that is
stopped resumes from the replicates it has (same arguments).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_optimum import well_specified_draws  # noqa: E402

from unpred.irl import fit_irl  # noqa: E402
from unpred.irl.optimum import OptimumConfig, fit_optimum  # noqa: E402
from unpred.reward.features import FEATURE_NAMES  # noqa: E402

ESTIMATORS = ("demonstration", "optimum")


def replicate(n: int, seed: int, k: int, extra_start: str, curvature: str | None = None) -> dict:
    """Both fits on one fresh world of n scenarios."""
    tick = time.perf_counter()
    world = well_specified_draws(n, k, 1.0, 1000 * seed + n)
    draws, scene = world["draws"], world["scene"]
    ok = draws.negative_definite
    world_s = time.perf_counter() - tick
    tick = time.perf_counter()
    paper = fit_irl(draws.G[ok], draws.Hs[ok], feature_names=FEATURE_NAMES)
    paper_s = time.perf_counter() - tick
    tick = time.perf_counter()
    options = {"extra_start": extra_start}
    if curvature is not None:
        options["curvature"] = curvature
    settings = OptimumConfig(**options)
    ours = fit_optimum(
        scene, FEATURE_NAMES, world["config"], world["normaliser"],
        torch.as_tensor(paper.theta, dtype=torch.float64).clamp_min(0.0), settings,
    )  # fmt: skip
    ours_s = time.perf_counter() - tick
    return {
        "n": n,
        "seed": seed,
        "n_drawn": len(scene),
        "theta_star": world["theta"].tolist(),
        "demonstration": _fit_summary(paper, paper_s),
        "optimum": {
            **_fit_summary(ours, ours_s),
            "n_switched": ours.n_switched,
            "n_cold_differs": ours.n_cold_differs,
            "curvature": settings.curvature,
            "timing": ours.timing,
        },
        "world_s": world_s,
    }


def _fit_summary(result, seconds: float) -> dict:
    return {
        "theta": result.theta,
        "standard_errors": result.standard_errors,
        "status": result.status,
        "n_used": result.n_used,
        "log_likelihood": result.log_likelihood,
        "seconds": seconds,
    }


def summarise(replicates: list[dict]) -> list[dict]:
    """One row per (N, estimator): bias / SE, relative error and coverage per weight."""
    rows = []
    for n in sorted({r["n"] for r in replicates}):
        of_n = [r for r in replicates if r["n"] == n]
        for name in ESTIMATORS:
            star = np.array([r["theta_star"] for r in of_n])
            est = np.array([r[name]["theta"] for r in of_n], dtype=float)
            se = np.array(
                [[math.nan if s is None else s for s in r[name]["standard_errors"]] for r in of_n],
                dtype=float,
            )
            z = (est - star) / se
            covered = np.where(np.isfinite(z), np.abs(z) < 1.959964, False)
            rows.append(
                {
                    "n": n,
                    "estimator": name,
                    "seeds": len(of_n),
                    "bias_over_se": np.nanmean(z, 0).tolist(),
                    "max_abs_bias_over_se": float(np.nanmax(np.abs(np.nanmean(z, 0)))),
                    "relative_error": np.mean(np.abs(est - star) / star, 0).tolist(),
                    "coverage_95": covered.mean(0).tolist(),
                    "mean_coverage_95": float(covered.mean()),
                    "mean_seconds": float(np.mean([r[name]["seconds"] for r in of_n])),
                    "statuses": sorted({r[name]["status"] for r in of_n}),
                }
            )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, nargs="+", default=[250, 500, 1000])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--k", type=int, default=70)
    parser.add_argument("--extra-start", default="uniform", choices=("uniform", "none"))
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--curvature", default=None, help="irl.optimum.curvature")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch threads {torch.get_num_threads()}, os.cpu_count() {os.cpu_count()}")
    done: list[dict] = []
    if args.json is not None and args.json.is_file():
        done = json.loads(args.json.read_text())["replicates"]
        curvature = args.curvature or OptimumConfig().curvature
        other = {r["optimum"].get("curvature") for r in done} - {curvature}
        if other:
            found = sorted(map(str, other))
            sys.exit(f"{args.json}: replicates fitted with curvature {found}, not "
                     f"{curvature}; give another --json")  # fmt: skip
        print(f"resuming: {len(done)} replicates in {args.json}")
    for seed in range(args.seeds):
        for n in args.n:
            if any(r["n"] == n and r["seed"] == seed for r in done):
                continue
            r = replicate(n, seed, args.k, args.extra_start, args.curvature)
            done.append(r)
            paper_s, ours = r["demonstration"]["seconds"], r["optimum"]
            print(f"N {n} seed {seed}: paper {paper_s:.1f} s, optimum {ours['seconds']:.1f} s "
                  f"({ours['status']})", flush=True)  # fmt: skip
            if args.json is not None:
                out = {
                    "threads": torch.get_num_threads(),
                    "cpu_count": os.cpu_count(),
                    "args": {k: str(v) for k, v in vars(args).items()},
                    "summary": summarise(done),
                    "replicates": done,
                }
                tmp = args.json.with_suffix(".tmp")
                tmp.write_text(json.dumps(out, indent=1))
                tmp.replace(args.json)
    names = list(FEATURE_NAMES)
    for row in summarise(done):
        print(f"N {row['n']:5d} {row['estimator']:>13} ({row['seeds']} seeds): "
              f"max |bias|/SE {row['max_abs_bias_over_se']:.2f}, coverage "
              f"{row['mean_coverage_95']:.2f}, {row['mean_seconds']:.1f} s")  # fmt: skip
        bias = [round(v, 2) for v in row["bias_over_se"]]
        print("      bias/SE ", dict(zip(names, bias, strict=True)))


if __name__ == "__main__":
    main()
