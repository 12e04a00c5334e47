"""Benchmark: the whole data stage on one NGSIM-size period of the synthetic world.

A real NGSIM period has about 1.5 million rows. This generates one synthetic period of that
size in NGSIM's 18-column format (in a child process, so its memory does not count), then
times, in this process, what ``python -m unpred.data.prepare`` does to it: reading through the
NGSIM reader, smoothing, lane-change detection and scenario extraction. Targets: under 2
minutes and under 4 GB. Printed: rows, lane changes, scenarios, seconds per stage, peak RSS,
torch's thread count.

    .venv/bin/python benchmarks/bench_prepare.py [--duration-s 930] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import logging
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from unpred.data.extract import build_scenarios
from unpred.data.lane_changes import find_lane_changes
from unpred.data.readers.ngsim import read_ngsim
from unpred.data.report import DataReport
from unpred.data.smoothing import smooth_tracks


def generate_period(out: Path, duration_s: float, seed: int) -> Path:
    """One congested period (t2, the densest) of about 1.5 M rows at the default 930 s."""
    subprocess.run(
        [
            sys.executable,
            "-m",
            "unpred.data.synthetic",
            "--out",
            str(out),
            "--seed",
            str(seed),
            "--duration-s",
            str(duration_s),
            "--periods",
            "t2",
        ],
        check=True,
    )
    return out / "trajectories-t2.txt"


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration-s", type=float, default=930.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None, help="also write the results to this file")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)

    with tempfile.TemporaryDirectory() as tmp:
        path = generate_period(Path(tmp), args.duration_s, args.seed)
        report = DataReport()
        seconds = {}
        start = time.perf_counter()
        tracks = read_ngsim(path, dataset="synthetic", period="t2", report=report)
        seconds["read"] = time.perf_counter() - start
        start = time.perf_counter()
        tracks = smooth_tracks(tracks, smoothing_s=0.5)
        seconds["smooth"] = time.perf_counter() - start
        start = time.perf_counter()
        changes = find_lane_changes(tracks, debounce_s=1.0, report=report)
        seconds["lane_changes"] = time.perf_counter() - start
        start = time.perf_counter()
        scenarios = build_scenarios(tracks, changes, report=report)
        seconds["extract"] = time.perf_counter() - start

    results = {
        "rows": len(tracks),
        "lane_changes": len(changes),
        "scenarios": {split: len(batch) for split, batch in scenarios.items()},
        "seconds": seconds,
        "total_seconds": sum(seconds.values()),
        "peak_rss_mb": peak_rss_mb(),
        "torch_threads": torch.get_num_threads(),
        "targets": {"total_seconds": 120.0, "peak_rss_mb": 4096.0},
    }
    print(
        f"rows {results['rows']:,}, lane changes {len(changes)}, scenarios {results['scenarios']}"
    )
    for stage, s in seconds.items():
        print(f"  {stage:>13}: {s:6.2f} s")
    print(f"  {'total':>13}: {results['total_seconds']:6.2f} s (target < 120 s)")
    print(
        f"peak RSS {results['peak_rss_mb']:.0f} MB (target < 4096 MB), "
        f"torch threads {torch.get_num_threads()}"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
