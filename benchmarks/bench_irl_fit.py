"""Benchmark: one IRL fit (``unpred.irl.fit_irl``) by the Newton solver against L-BFGS-B.

    python benchmarks/bench_irl_fit.py [--source synthetic|run|factory] [--run-dir DIR]
                                       [--n 552] [--features 7] [--threads 1] [--repeat 2]
                                       [--skip-reference] [--json PATH]

Both solvers (``IRLConfig.solver`` = "newton", the default, and "lbfgsb", the earlier one)
fit the same G, Hs in this process, with every other setting at its default. The
demonstrations (at most ``--n``, D = 2K = 140) are the training lane changes of:
- ``--source synthetic`` (default): the default synthetic world (unpred.data.synthetic),
  generated into a temporary folder, read, smoothed and cut into scenarios as ``prepare``
  does; z is the generator's erratic labels (the ``labels`` z source, ``reward.label_z_m``),
  since the observed z needs a trained predictor;
- ``--source run``: a run folder of train.py (``--run-dir``), its ``z/scenarios-train.pt``
  (the observed z) and the feature settings of its ``run_config.yaml``;
- ``--source factory``: hand-made lane changes (tests/scenario_factory.py), a harder fit:
  the start needs Levine's regulariser for some of them and three weights end at 0.
G, Hs of the first ``--features`` features (5: the baseline, 7: with phi_pz, phi_fz) come
from ``unpred.reward.derivatives.feature_derivatives`` with a normaliser fitted on them.

With 7 features it also times the fit as the main job runs it (``irl.warm_start=nested``):
the 5-feature baseline first, then the 7-feature fit started from the baseline's weights with
0 on phi_pz, phi_fz (:func:`unpred.irl.warm_start.nested_start`).

Prints torch.get_num_threads(), os.cpu_count(), the wall and CPU seconds of each fit (the
best of ``--repeat`` for Newton, one L-BFGS-B fit), their ratio, max |theta_newton -
theta_lbfgsb| (absolute and relative to max |theta|), the log-likelihoods and both results'
status, iterations and KKT residual. ``--json`` writes them: ``demonstration_fit_s`` is the
wall time of the 7-feature fit as the main job runs it (nested start; target <= 10 s on ~550
demonstrations, one thread), ``demonstration_fit_cold_s`` the same fit from all ones,
``baseline_fit_s`` the 5-feature fit it starts from, ``lbfgsb_fit_s`` L-BFGS-B from all ones.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from omegaconf import OmegaConf

from unpred.data.extract import build_scenarios
from unpred.data.lane_changes import find_lane_changes
from unpred.data.readers.ngsim import read_ngsim
from unpred.data.report import DataReport
from unpred.data.scenarios import ScenarioBatch
from unpred.data.smoothing import smooth_tracks
from unpred.data.synthetic import SyntheticConfig, generate_world
from unpred.irl import IRLConfig, IRLResult, fit_irl
from unpred.irl.warm_start import nested_start
from unpred.pipeline.models import RewardConfig
from unpred.reward.derivatives import feature_derivatives
from unpred.reward.dynamics import rollout
from unpred.reward.features import (
    BASELINE_FEATURES,
    FEATURE_NAMES,
    FeatureConfig,
    FeatureNormaliser,
    compute_features,
)
from unpred.unpredictability.sources import erratic_labels, labelled_z
from unpred.utils.options import build

F64 = torch.float64


def synthetic_train(periods: tuple[str, ...] = ("t0", "t1", "t2")) -> ScenarioBatch:
    """Training scenarios of the default synthetic world, z from its erratic labels."""
    report = DataReport()
    with tempfile.TemporaryDirectory() as folder:
        generate_world(folder, SyntheticConfig(), periods=periods)
        tables = [
            read_ngsim(
                Path(folder) / f"trajectories-{p}.txt",
                dataset="synthetic",
                period=p,
                report=report,
                timezone="UTC",
            )
            for p in periods
        ]
        erratic = erratic_labels(folder, periods)
    tracks = smooth_tracks(pd.concat(tables, ignore_index=True), smoothing_s=0.5)
    changes = find_lane_changes(tracks, report=report)
    train = build_scenarios(tracks, changes, report=report)["train"]
    return train.with_z(labelled_z(train, erratic, RewardConfig().label_z_m))


def run_train(run_dir: Path) -> tuple[ScenarioBatch, FeatureConfig]:
    """Training scenarios (observed z) and feature settings of a train.py run folder."""
    cfg = OmegaConf.to_container(OmegaConf.load(run_dir / "run_config.yaml"), resolve=True)
    train, _ = ScenarioBatch.load(run_dir / "z" / "scenarios-train.pt")
    return train, build(FeatureConfig, cfg["features"], "features")


def factory_train(n: int) -> ScenarioBatch:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from scenario_factory import lane_change_batch

    return lane_change_batch(n=n, k=70, seed=0)


def derivatives(
    scenes: ScenarioBatch, config: FeatureConfig, features: tuple[str, ...]
) -> tuple[torch.Tensor, torch.Tensor]:
    """G (N, p, D), Hs (N, p, D, D) at the demonstrated actions, normaliser fitted on them."""
    states = rollout(scenes.ego_states[:, 0], scenes.ego_actions)
    normaliser = FeatureNormaliser.fit(compute_features(states, scenes.ego_actions, scenes, config))
    return feature_derivatives(scenes, scenes.ego_actions, config, normaliser, features)


def timed_fit(
    G: torch.Tensor, Hs: torch.Tensor, config: IRLConfig, names: list[str], repeat: int = 1
) -> tuple[IRLResult, float, float]:
    """(result, wall seconds, CPU seconds of this process) of a fit: the best of ``repeat``."""
    best_wall, best_cpu = math.inf, math.inf
    for _ in range(repeat):
        wall, cpu = time.perf_counter(), time.process_time()
        result = fit_irl(G, Hs, config, names)
        best_wall = min(best_wall, time.perf_counter() - wall)
        best_cpu = min(best_cpu, time.process_time() - cpu)
    return result, best_wall, best_cpu


def summary(result: IRLResult) -> dict:
    return {
        "status": result.status,
        "iterations": result.iterations,
        "outer_iterations": result.outer_iterations,
        "kkt_residual_scaled": result.kkt_residual_scaled,
        "log_likelihood": result.log_likelihood,
        "regularisation": result.regularisation,
        "theta": result.theta,
    }


def nested_fits(
    G: torch.Tensor, Hs: torch.Tensor, names: list[str], repeat: int, cold: IRLResult
) -> dict:
    """The 7-feature fit as the main job runs it: the baseline (first 5 features) from all
    ones, then all 7 from the baseline's weights (best of ``repeat`` for each)."""
    base_names = [n for n in names if n in BASELINE_FEATURES]
    base_columns = [names.index(n) for n in base_names]
    Gb, Hb = G[:, base_columns].contiguous(), Hs[:, base_columns].contiguous()
    base, base_s, _ = timed_fit(Gb, Hb, IRLConfig(), base_names, repeat)
    _, start = nested_start(names, {"baseline": (base_names, base.to_dict())})
    warm, warm_s, warm_cpu = timed_fit(G, Hs, IRLConfig(theta_init=start), names, repeat)
    diff = float(np.abs(np.array(warm.theta) - np.array(cold.theta)).max())
    relative = diff / (float(np.abs(np.array(cold.theta)).max()) or 1.0)
    print(
        f"  baseline (5 features): {base_s:7.2f} s wall; {base.status}, {base.iterations} "
        f"iterations\n"
        f"  newton from the baseline (the main job's fit): {warm_s:7.2f} s wall, "
        f"{warm_cpu:7.2f} s CPU; {warm.status}, {warm.iterations} iterations, "
        f"{warm.outer_iterations} AL rounds, KKT {warm.kkt_residual_scaled:.2g}; "
        f"max |theta - theta_cold| = {diff:.3g} ({relative:.2g} of max |theta|)"
    )
    return {
        "demonstration_fit_s": warm_s,
        "demonstration_fit_cpu_s": warm_cpu,
        "baseline_fit_s": base_s,
        "nested": summary(warm),
        "nested_vs_cold_theta_relative": relative,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", choices=("synthetic", "run", "factory"), default="synthetic")
    parser.add_argument("--run-dir", type=Path, help="a train.py run folder (--source run)")
    parser.add_argument("--n", type=int, default=552, help="at most this many demonstrations")
    parser.add_argument("--features", type=int, choices=(5, 7), default=7)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeat", type=int, default=2, help="Newton fits (best time kept)")
    parser.add_argument("--skip-reference", action="store_true", help="no L-BFGS-B fit")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    config = FeatureConfig()
    if args.source == "synthetic":
        scenes = synthetic_train()
    elif args.source == "run":
        if args.run_dir is None:
            parser.error("--source run needs --run-dir")
        scenes, config = run_train(args.run_dir)
    else:
        scenes = factory_train(args.n)
    scenes = scenes.select(slice(0, args.n))
    features = FEATURE_NAMES[: args.features]
    G, Hs = derivatives(scenes, config, features)
    names = list(features)
    print(
        f"{args.source}: N={G.shape[0]} D={G.shape[2]} p={G.shape[1]}; "
        f"torch.get_num_threads()={torch.get_num_threads()}, os.cpu_count()={os.cpu_count()}"
    )

    new, new_s, new_cpu = timed_fit(G, Hs, IRLConfig(solver="newton"), names, args.repeat)
    out = {
        "source": args.source,
        "n": G.shape[0],
        "d": G.shape[2],
        "p": G.shape[1],
        "threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "demonstration_fit_s": new_s,
        "demonstration_fit_cold_s": new_s,
        "demonstration_fit_cpu_s": new_cpu,
        "newton": summary(new),
    }
    print(
        f"  newton from all ones:  {new_s:7.2f} s wall, {new_cpu:7.2f} s CPU; {new.status}, "
        f"{new.iterations} iterations, {new.outer_iterations} AL rounds, "
        f"KKT {new.kkt_residual_scaled:.2g}, log-likelihood {new.log_likelihood:.10g}"
    )
    if args.features == 7:
        out.update(nested_fits(G, Hs, names, args.repeat, new))
    if not args.skip_reference:
        old, old_s, old_cpu = timed_fit(G, Hs, IRLConfig(solver="lbfgsb"), names)
        theta_new, theta_old = np.array(new.theta), np.array(old.theta)
        diff = float(np.abs(theta_new - theta_old).max())
        relative = diff / (float(np.abs(theta_old).max()) or 1.0)
        out.update(
            lbfgsb_fit_s=old_s,
            lbfgsb_fit_cpu_s=old_cpu,
            lbfgsb_over_newton=old_s / new_s,
            max_abs_theta_difference=diff,
            max_theta_difference_relative=relative,
            log_likelihood_difference=new.log_likelihood - old.log_likelihood,
            lbfgsb=summary(old),
        )
        print(
            f"  lbfgsb:  {old_s:7.2f} s wall, {old_cpu:7.2f} s CPU; {old.status}, "
            f"{old.iterations} iterations, {old.outer_iterations} AL rounds, "
            f"KKT {old.kkt_residual_scaled:.2g}, log-likelihood {old.log_likelihood:.10g}\n"
            f"  ratio (lbfgsb / newton): {old_s / new_s:.2f} wall, {old_cpu / new_cpu:.2f} CPU\n"
            f"  max |theta_newton - theta_lbfgsb| = {diff:.3g} ({relative:.2g} of max |theta|), "
            f"log-likelihood difference {new.log_likelihood - old.log_likelihood:.3g}"
        )
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
