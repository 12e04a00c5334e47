"""Benchmark: the linearised bootstrap of theta against the refitting bootstrap.

    python benchmarks/bench_irl_bootstrap.py [--n 300] [--k 70] [--refits 3]
                                             [--resamples 2000] [--threads 1] [--json PATH]

Both run in this process on the same demonstrations: G, Hs of the seven features at the human
actions of ``--n`` hand-made lane changes (``bench_likelihood.real_derivatives``), fitted once
by ``fit_irl``. The reference refits the IRL on ``--refits`` resamples
(``unpred.irl.uncertainty.bootstrap_theta``, warm-started); the fast path takes
``--resamples`` one-step resamples (``linearised_bootstrap``). Prints seconds per resample of
each, their ratio, the full-fit time and torch.get_num_threads(); ``--json`` writes them.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_likelihood import real_derivatives  # noqa: E402

from unpred.irl import IRLConfig, fit_irl  # noqa: E402
from unpred.irl.uncertainty import bootstrap_theta, linearised_bootstrap  # noqa: E402
from unpred.reward.features import FEATURE_NAMES  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=300)
    parser.add_argument("--k", type=int, default=70)
    parser.add_argument("--refits", type=int, default=3)
    parser.add_argument("--resamples", type=int, default=2000)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    G, Hs = real_derivatives(args.n, args.k)
    names = list(FEATURE_NAMES)
    start = time.perf_counter()
    fit = fit_irl(G, Hs, IRLConfig(), names)
    fit_s = time.perf_counter() - start

    start = time.perf_counter()
    refit = bootstrap_theta(G, Hs, IRLConfig(), names, fit.theta, n_resamples=args.refits)
    refit_s = (time.perf_counter() - start) / args.refits
    start = time.perf_counter()
    fast = linearised_bootstrap(G, Hs, fit, n_resamples=args.resamples)
    fast_s = (time.perf_counter() - start) / args.resamples

    out = {
        "n": args.n,
        "threads": torch.get_num_threads(),
        "fit_status": fit.status,
        "full_fit_s": fit_s,
        "refit_s_per_resample": refit_s,
        "linearised_s_per_resample": fast_s,
        "speedup_per_resample": refit_s / fast_s,
        "refits_accepted": refit.n_accepted,
        "se_information": fit.standard_errors,
        "se_linearised": fast.se,
    }
    print(
        f"torch threads {out['threads']}; N = {args.n}, p = {len(names)}, D = {2 * args.k}; "
        f"full fit {fit_s:.1f} s ({fit.status})\n"
        f"refit bootstrap      {refit_s:9.3f} s per resample ({args.refits} resamples)\n"
        f"linearised bootstrap {fast_s:9.2e} s per resample ({args.resamples} resamples)\n"
        f"ratio {refit_s / fast_s:.3g}x per resample"
    )
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=2, default=str) + "\n")


if __name__ == "__main__":
    main()
