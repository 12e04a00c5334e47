"""Benchmark: the README's main job end to end, from nothing, with each stage's share.

Runs ``train.py`` and then ``evaluate.py`` (in this process, through their functions) on the
default synthetic world in a fresh temporary folder: the world is generated, the predictor
trained, z computed, every reward learned, train and test planned, tables and figures
written. Target (JSON key ``main_job_s``): at most 300 s on the 2-core machine. Extra Hydra
overrides can be given (e.g. ``experiment=tiny`` for a quick check of the harness itself).
``--keep DIR`` runs in DIR instead (its ``run`` and ``data`` folders stay, e.g. for the README's
figures); DIR must not hold a run yet, so that nothing is reused.

    .venv/bin/python benchmarks/bench_pipeline.py [OVERRIDE ...] [--json out.json] [--keep DIR]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

from unpred.jobs import evaluate_job, train_job
from unpred.pipeline import cache
from unpred.utils.cli import CONF_DIR, to_plain

TARGET_SECONDS = 300.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("overrides", nargs="*", help="Hydra overrides for train.py")
    parser.add_argument("--json", default=None, help="also write the results to this file")
    parser.add_argument("--keep", default=None, help="run in this new folder and keep it")
    args = parser.parse_args()

    if args.keep and Path(args.keep).exists() and any(Path(args.keep).iterdir()):
        sys.exit(f"--keep {args.keep}: the folder is not empty (a run there would be reused)")
    keep = (
        contextlib.nullcontext(str(Path(args.keep).resolve()))
        if args.keep
        else tempfile.TemporaryDirectory()
    )
    with keep as tmp:
        overrides = [f"run_dir={tmp}/run", f"paths.data_dir={tmp}/data", *args.overrides]
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            train_cfg = to_plain(compose("train", overrides=overrides))
            eval_cfg = to_plain(compose("evaluate", overrides=[f"run_dir={tmp}/run"]))
        cache.STAGE_LOG.clear()
        start = time.perf_counter()
        train_job(train_cfg)
        train_seconds = time.perf_counter() - start
        evaluate_job(eval_cfg)
        total = time.perf_counter() - start

    stages = [
        {"stage": stage, "action": action, "seconds": seconds, "share": seconds / total}
        for stage, action, _, seconds in cache.STAGE_LOG
    ]
    results = {
        "main_job_s": total,
        "total_seconds": total,
        "train_seconds": train_seconds,
        "evaluate_seconds": total - train_seconds,
        "stages": stages,
        "torch_threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "target_seconds": TARGET_SECONDS,
        "overrides": args.overrides,
    }
    print(
        f"\nmain job: {total:.0f} s (train {train_seconds:.0f} s, "
        f"evaluate {total - train_seconds:.0f} s; target <= {TARGET_SECONDS:.0f} s), "
        f"torch threads {torch.get_num_threads()}"
    )
    for row in stages:
        share = 100 * row["share"]
        print(f"  {row['stage']:<22} {row['action']:<10} {row['seconds']:7.1f} s  {share:5.1f} %")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
